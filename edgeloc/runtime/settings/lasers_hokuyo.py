"""[hokuyo]: the Hokuyo URG-04LX laser (declared next to its driver)."""

from __future__ import annotations

from edgeloc.drivers.hokuyo_urg import UrgParams

SECTIONS = (UrgParams,)
