"""[sick]: the SICK LMS200 front laser (declared next to its driver)."""

from __future__ import annotations

from edgeloc.drivers.sick_lms200 import SickSettings

SECTIONS = (SickSettings,)
