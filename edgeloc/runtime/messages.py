"""What the loop consumes, whatever produced it (real driver, emulator or simulator).

Adapters (:mod:`edgeloc.runtime.devices`, :mod:`edgeloc.evaluation.sim_devices`) turn each
source's own messages into these, so the loop has one code path for all of them.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from edgeloc.core.sensor_model import RangeScan


@dataclass(frozen=True)
class OdomSample:
    """Dead-reckoned pose of base_link in ``odom`` at time ``t`` (loop clock seconds)."""

    t: float
    pose: NDArray[np.float64] = field(repr=False)


@dataclass(frozen=True)
class ScanSample:
    """One laser scan, ready for AMCL (ranges in metres, NaN = no return, mount set).
    ``t`` is when it was measured: its mean beam time, on the loop's clock (the localizer
    matches it at the odometry of that moment)."""

    t: float
    device: str
    scan: RangeScan = field(repr=False)


@dataclass(frozen=True)
class FrameSample:
    """One RGB + depth frame: rgb (H, W, 3) R,G,B; depth as the source delivered it (raw
    11-bit in depth pixels, registered millimetres, or metres), as ``VisionPipeline.process``
    accepts it."""

    t: float
    rgb: NDArray[np.uint8] = field(repr=False)
    depth: NDArray[Any] = field(repr=False)
    depth_registered: bool | None = None
    truth: Any = field(default=None, repr=False, compare=False)  # simulator only


def beam_layout(angles: ArrayLike) -> tuple[float, float]:
    """``(angle_min, angle_increment)`` of evenly spaced beam angles (radians)."""
    a = np.asarray(angles, dtype=np.float64)
    return float(a[0]), float(a[1] - a[0]) if a.size > 1 else 0.0


def scan_sample(
    t: float,
    device: str,
    ranges: ArrayLike,
    layout: tuple[float, float],
    range_max: float,
    mount: tuple[float, float, float],
) -> ScanSample:
    """A laser's ranges (metres, NaN = no return) as an AMCL-ready sample; ``layout`` is
    :func:`beam_layout` of its beam angles. Real drivers and the simulator both use it."""
    angle_min, increment = layout
    scan = RangeScan(
        ranges=np.asarray(ranges, dtype=np.float64),
        angle_min=angle_min,
        angle_increment=increment,
        range_max=range_max,
        mount=mount,
    )
    return ScanSample(float(t), device, scan)
