"""The landmark fusion policy, built from ``[fusion]`` and ``[kalman]``, fed vision fixes.

For the ``particles`` policy the adapter also tells the fusion where each code of a fix was
seen from (:class:`~edgeloc.core.landmark_model.CodeView`): the code's map position from its
payload, the camera's from ``[robot] camera_xyz``.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import replace
from typing import Any

import numpy as np

from edgeloc.core.amcl import Amcl
from edgeloc.core.fusion import FusionSettings, LandmarkFix, LandmarkFusion
from edgeloc.core.kalman import KalmanSettings
from edgeloc.core.landmark import decode_payload
from edgeloc.core.landmark_model import CodeView, code_view
from edgeloc.errors import LandmarkError
from edgeloc.runtime.config import Config

#: decoded code positions kept (a site has a few hundred codes; a frame sees a few)
CODE_CACHE = 256


class CodeViews:
    """Payload → the code's map position (decoded once), and the :class:`CodeView` of a fix."""

    def __init__(self, camera_xyz: tuple[float, float, float], site_key: bytes | None) -> None:
        self.camera_xyz = np.asarray(camera_xyz, dtype=np.float64)
        self.site_key = site_key
        self._positions: dict[str, np.ndarray | None] = {}

    def position(self, payload: str) -> np.ndarray | None:
        if payload not in self._positions:
            try:
                pose = decode_payload(payload, self.site_key)
                position: np.ndarray | None = np.array([pose.x, pose.y, pose.z])
            except LandmarkError:  # the vision decoded it; a code it cannot is left out here
                position = None
            if len(self._positions) >= CODE_CACHE:
                self._positions.pop(next(iter(self._positions)))
            self._positions[payload] = position
        return self._positions[payload]

    def __call__(
        self, pose: tuple[float, float, float], payloads: tuple[str, ...]
    ) -> tuple[CodeView, ...]:
        views: list[CodeView] = []
        for payload in payloads:
            position = self.position(payload)
            if position is not None:
                views.append(code_view(pose, position, self.camera_xyz))
        return tuple(views)


class FusionPolicyAdapter:
    """Turns the vision pipeline's fused ``RobotFix`` into a fusion ``LandmarkFix``."""

    def __init__(
        self,
        fusion: LandmarkFusion,
        ready: Callable[[], bool] | None = None,
        views: CodeViews | None = None,
    ) -> None:
        self.fusion = fusion
        self.last = None
        # False while the Kalman filter's modules still load (edgeloc.runtime.warmup)
        self.ready = ready
        self.deferred = 0
        self.views = views

    @property
    def policy(self) -> str:
        return self.fusion.params.policy

    def apply(self, amcl: Amcl, fix: Any, t: float, odom: np.ndarray, scans: list[Any]) -> str:
        if self.ready is not None and not self.ready():
            self.deferred += 1
            return "defer"
        pose = (float(fix.pose[0]), float(fix.pose[1]), float(fix.pose[2]))
        payloads = tuple(fix.payloads)
        landmark_fix = LandmarkFix(
            pose=pose,
            covariance=np.asarray(fix.covariance, dtype=np.float64),
            codes=len(payloads),
            t=t,
            payloads=payloads,
            views=self.views(pose, payloads) if self.views is not None else (),
        )
        self.last = self.fusion.apply(amcl, landmark_fix, odom, scans or None)
        return self.last.action

    def counters(self) -> dict[str, int]:
        out = dict(self.fusion.counts)
        if self.deferred:
            out["defer"] = self.deferred
        return out


def make_policy(
    cfg: Config,
    policy: str | None,
    rng: np.random.Generator,
    ready: Callable[[], bool] | None = None,
) -> Any:
    """``None`` for policy ``off`` (AMCL alone, no camera work); else the adapter.
    ``ready``: fixes are deferred while it says False (see :mod:`edgeloc.runtime.warmup`)."""
    params: FusionSettings = cfg.get(FusionSettings)
    if policy is not None:
        params = replace(params, policy=policy)
    if params.policy == "off":
        return None
    views = None
    if params.policy == "particles":
        from edgeloc.runtime.factory import site_key
        from edgeloc.runtime.settings.robot import RobotSettings

        views = CodeViews(cfg.get(RobotSettings).camera_xyz, site_key(cfg))
    fusion = LandmarkFusion(params, cfg.get(KalmanSettings), rng)
    return FusionPolicyAdapter(fusion, ready, views)
