"""atheris harness: rFLEX packets of the ATRV-Jr base, stuffed and raw (``--only rflex``)."""

from __future__ import annotations

import harness
import properties

if __name__ == "__main__":
    harness.run(properties.check_rflex, ["edgeloc.drivers.rflex_codec"])
