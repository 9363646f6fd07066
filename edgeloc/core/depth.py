"""Kinect depth: raw 11-bit disparity ⇄ metres.

Two models are in common use (see ``shared/reference/kinect-freenect.md`` §4); the
simulator renders with the configured one and the vision code inverts the same one::

    tangent         z = a * tan(r / b + c)        a, b, c = 0.1236, 2842.5, 1.1863
    inverse_linear  z = 1 / (a * r + b)           a, b    = -0.0030711016, 3.3309495161

Raw 2047 means "no reading" and becomes NaN, as do values whose model output is not a
plausible range (non-positive or beyond ``MAX_RANGE_M``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

RAW_NO_DATA = 2047
MAX_RANGE_M = 10.0


@dataclass(frozen=True)
class DisparityModel:
    """Raw disparity ⇄ metres conversion with its coefficients."""

    kind: str = "tangent"
    coefficients: tuple[float, float, float] = (0.1236, 2842.5, 1.1863)

    def __post_init__(self) -> None:
        if self.kind not in ("tangent", "inverse_linear"):
            raise ValueError(f"unknown disparity model {self.kind!r}")

    def to_metres(self, raw: ArrayLike) -> NDArray[np.float32]:
        """Raw 11-bit values → metres (float32), NaN where there is no valid reading."""
        r = np.asarray(raw)
        rf = r.astype(np.float32)
        a, b, c = (np.float32(v) for v in self.coefficients)
        with np.errstate(divide="ignore", invalid="ignore"):
            if self.kind == "tangent":
                z = a * np.tan(rf / b + c)
            else:
                z = np.float32(1.0) / (a * rf + b)
        bad = (r >= RAW_NO_DATA) | ~(z > 0) | (z > MAX_RANGE_M)
        return np.where(bad, np.float32(np.nan), z).astype(np.float32, copy=False)

    def to_raw(self, metres: ArrayLike) -> NDArray[np.uint16]:
        """Metres → the nearest raw value (what the sensor would report); NaN → 2047."""
        z = np.asarray(metres, dtype=np.float64)
        a, b, c = self.coefficients
        with np.errstate(divide="ignore", invalid="ignore"):
            if self.kind == "tangent":
                r = (np.arctan(z / a) - c) * b
            else:
                r = (1.0 / z - b) / a
        r = np.rint(r)
        bad = ~np.isfinite(r) | (r < 0) | (r >= RAW_NO_DATA) | ~(z > 0)
        return np.where(bad, RAW_NO_DATA, r).astype(np.uint16)

    def step_at(self, metres: float) -> float:
        """Depth quantisation (metres per raw count) at range ``metres``."""
        r = float(self.to_raw(np.array([metres]))[0])
        z0, z1 = self.to_metres(np.array([r, r + 1]))
        return float(z1 - z0)
