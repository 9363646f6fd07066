"""[vision]: the ceiling-landmark pipeline (declared next to the code in edgeloc.core.vision)."""

from __future__ import annotations

from edgeloc.core.vision import VisionParams

SECTIONS = (VisionParams,)
