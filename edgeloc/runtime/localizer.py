"""The localization stack the loop drives: AMCL, plus landmark fixes through the fusion policy.

Holds the latest odometry, feeds AMCL the newest scans, hands every vision fix to the
configured fusion policy (``off``, ``paper`` or ``gated``) and answers the current pose:
the AMCL estimate carried forward with odometry since its last update.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Sequence
from typing import Any, Protocol

import numpy as np

from edgeloc.core.amcl import Amcl, AmclParams
from edgeloc.core.map import OccupancyMap
from edgeloc.runtime.messages import OdomSample, ScanSample

log = logging.getLogger(__name__)


class FusionPolicy(Protocol):
    """Decides what a landmark fix does to the particle filter; returns the decision name."""

    def apply(self, amcl: Amcl, fix: Any, t: float, odom: np.ndarray, scans: list[Any]) -> str: ...

    def counters(self) -> dict[str, int]: ...


class LocalizationStack:
    def __init__(
        self,
        grid: OccupancyMap,
        params: AmclParams,
        rng: np.random.Generator,
        *,
        fusion: FusionPolicy | None = None,
        lost_sigma_m: float = 1.0,
    ) -> None:
        self.amcl = Amcl(grid, params, rng)
        self.fusion = fusion
        self.lost_sigma_m = lost_sigma_m
        self.odom: np.ndarray | None = None
        self.odom_t: float | None = None
        self.last_scans: list[Any] = []
        self.updates = 0

    # ------------------------------------------------------------------ initial belief

    def set_pose(self, pose: Sequence[float], covariance: np.ndarray | None = None) -> None:
        """Start from a known pose (the operator's, or the restored one)."""
        self.amcl.reset(np.asarray(pose, dtype=np.float64), covariance)
        if self.odom is not None:
            self.amcl.move_to(self.odom)

    def global_localization(self) -> None:
        self.amcl.global_localization()

    def inflate(self, sigma_xy: float, sigma_yaw: float) -> None:
        """Widen the belief (e.g. after running without lasers for a while)."""
        pose, cov = self.pose()
        self.set_pose(pose, cov + np.diag([sigma_xy**2, sigma_xy**2, sigma_yaw**2]))

    # ------------------------------------------------------------------ inputs

    def on_odometry(self, sample: OdomSample) -> None:
        if self.odom is None:
            self.amcl.move_to(sample.pose)
        self.odom = sample.pose
        self.odom_t = sample.t

    def on_scans(self, t: float, scans: Sequence[ScanSample]) -> bool:
        if self.odom is None:
            return False
        self.last_scans = [s.scan for s in scans]
        ran = self.amcl.update(self.odom, self.last_scans)
        self.updates += int(ran)
        return ran

    def on_vision(self, t: float, result: Any) -> str | None:
        fix = getattr(result, "fix", None)
        if fix is None or self.fusion is None or self.odom is None:
            return None
        return self.fusion.apply(self.amcl, fix, t, self.odom, self.last_scans)

    # ------------------------------------------------------------------ outputs

    def pose(self) -> tuple[np.ndarray, np.ndarray]:
        est = self.amcl.estimate
        pose = est.pose if self.odom is None else self.amcl.pose_at(self.odom)
        return pose, est.covariance

    def status(self) -> dict[str, Any]:
        est = self.amcl.estimate
        sigma = math.sqrt(max(0.0, 0.5 * (est.covariance[0, 0] + est.covariance[1, 1])))
        out: dict[str, Any] = {
            "particles": int(est.particles),
            "clusters": int(est.clusters),
            "sigma_xy_m": round(sigma, 4),
            "updates": self.updates,
            "lost": sigma > self.lost_sigma_m,
            "random_fraction": round(self.amcl.random_fraction, 4),
        }
        if self.fusion is not None:
            out["fusion"] = self.fusion.counters()
        return out
