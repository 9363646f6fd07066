"""atheris harness: Hokuyo URG SCIP 1.1/2.0 replies and scans (``fuzz.sh --only hokuyo``)."""

from __future__ import annotations

import harness
import properties

if __name__ == "__main__":
    harness.run(properties.check_hokuyo, ["edgeloc.drivers.hokuyo_urg_codec"])
