"""The product: configuration, CLI, the fixed-rate loop, supervision and the service."""
