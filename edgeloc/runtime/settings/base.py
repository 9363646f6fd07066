"""[base]: the ATRV-Jr base on its rFLEX controller (declared with the driver)."""

from __future__ import annotations

from edgeloc.drivers.atrv_base import BaseParams

SECTIONS = (BaseParams,)
