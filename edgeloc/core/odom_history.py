"""The recent odometry, to look up where the base was when a scan or a frame was taken.

A laser scan reaches the loop 20–120 ms after it was taken, and a camera frame up to a tick
later. Matched at the newest odometry instead, a turning robot's scans pull its heading back
by that delay times the turn rate (3° at 50°/s and 60 ms), and a driving one's position back
along its path. nav2's amcl avoids this by looking the odometry up at the scan's stamp in
tf; :class:`OdometryHistory` is that lookup: the last reports, interpolated between two, held
at the oldest and newest outside them.
"""

from __future__ import annotations

import bisect
import math

import numpy as np
from numpy.typing import NDArray

#: reports kept: 5 s at the rFLEX base's 10 Hz, 1 s at 50 Hz
CAPACITY = 50


class OdometryHistory:
    """The last :data:`CAPACITY` odometry poses ``(x, y, yaw)`` by time (seconds, any
    monotonic clock). A report older than the newest starts the history again (a restarted
    replay or clock)."""

    def __init__(self, capacity: int = CAPACITY) -> None:
        self.capacity = capacity
        self._t: list[float] = []
        self._poses: list[tuple[float, float, float]] = []
        self.outside = 0  # lookups before the oldest report kept (held at the oldest)

    def __len__(self) -> int:
        return len(self._t)

    def clear(self) -> None:
        self._t.clear()
        self._poses.clear()

    def add(self, t: float, pose: NDArray[np.float64]) -> None:
        if self._t and t < self._t[-1]:
            self.clear()
        x, y, yaw = (float(v) for v in pose[:3])
        self._t.append(float(t))
        self._poses.append((x, y, yaw))
        if len(self._t) > 2 * self.capacity:  # trimmed in batches: amortised O(1)
            del self._t[: -self.capacity], self._poses[: -self.capacity]

    def at(self, t: float) -> NDArray[np.float64] | None:
        """The pose at time ``t``: interpolated between the reports either side (yaw the
        short way round), the newest after it, the oldest before it; None while empty."""
        times = self._t
        if not times:
            return None
        i = bisect.bisect_right(times, t)
        if i == len(times):
            return np.array(self._poses[-1])
        if i == 0:  # before the oldest report kept
            self.outside += 1
            return np.array(self._poses[0])
        t0, t1 = times[i - 1], times[i]
        (x0, y0, a0), (x1, y1, a1) = self._poses[i - 1], self._poses[i]
        s = (t - t0) / (t1 - t0) if t1 > t0 else 1.0
        turn = math.remainder(a1 - a0, math.tau)
        return np.array((x0 + s * (x1 - x0), y0 + s * (y1 - y0), a0 + s * turn))
