"""edgeloc: onboard indoor localization with AMCL and self-contained ceiling QR landmarks."""

__version__ = "0.1.0"
