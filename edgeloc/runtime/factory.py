"""Config → objects: the one place that knows how sections map onto constructors."""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import numpy as np

from edgeloc.core.geometry import se3_from_xyz_rpy
from edgeloc.runtime.config import Config
from edgeloc.runtime.settings.robot import CameraSettings, RobotSettings
from edgeloc.runtime.settings.runtime import LandmarkSettings


def T_base_camera(cfg: Config) -> np.ndarray:
    """4x4 pose of ``camera_rgb_optical`` in ``base_link`` from ``[robot]``."""
    robot: RobotSettings = cfg.get(RobotSettings)
    return se3_from_xyz_rpy(robot.camera_xyz, [math.radians(a) for a in robot.camera_rpy])


def site_key(cfg: Config) -> bytes | None:
    lm: LandmarkSettings = cfg.get(LandmarkSettings)
    if not lm.site_key_file:
        return None
    from edgeloc.runtime.keys import read_site_key

    return read_site_key(lm.site_key_file)


def make_vision(cfg: Config, mode: str | None = None) -> Any:
    """The vision pipeline from ``[vision]``, ``[camera]``, ``[robot]``, ``[landmarks]``."""
    from dataclasses import replace

    from edgeloc.core.depth import CameraModel
    from edgeloc.core.vision import VisionPipeline, VisionSettings

    params: VisionSettings = cfg.get(VisionSettings)
    if mode is not None:
        params = replace(params, mode=mode)
    return VisionPipeline(
        params,
        CameraModel.from_settings(cfg.get(CameraSettings)),
        T_base_camera(cfg),
        site_key=site_key(cfg),
        require_signed=cfg.get(LandmarkSettings).require_signed,
    )


def make_fusion(
    cfg: Config,
    policy: str | None,
    rng: np.random.Generator,
    ready: Callable[[], bool] | None = None,
) -> Any:
    """The landmark fusion policy, or None for ``off`` (AMCL alone); fixes are deferred
    while ``ready()`` is False (the Kalman filter's import, :mod:`edgeloc.runtime.warmup`)."""
    from edgeloc.runtime.fusion_adapter import make_policy

    return make_policy(cfg, policy, rng, ready)


def make_robot_fusion(cfg: Config, rng: np.random.Generator) -> tuple[Any, Any]:
    """``(fusion, warm)``: the configured fusion policy for a robot process, whose Kalman
    filter modules (filterpy loads scipy, ~2 s here) import on a worker thread ``warm``
    while the loop already runs; fixes wait for them instead of the first pose.
    ``(None, None)`` for policy ``off``: nothing to import."""
    from edgeloc.core.fusion import FusionSettings
    from edgeloc.runtime.warmup import FUSION_MODULES, BackgroundImport

    if cfg.get(FusionSettings).policy == "off":
        return None, None
    warm = BackgroundImport(FUSION_MODULES).start()
    return make_fusion(cfg, None, rng, ready=warm.ready), warm


def make_localizer(cfg: Config, grid: Any, rng: np.random.Generator, fusion: Any = None) -> Any:
    """The localization stack on ``grid``: AMCL from ``[amcl]``, the odometry check from
    ``[odometry_check]``, landmark fixes through ``fusion`` (None: AMCL alone)."""
    from edgeloc.core.amcl import AmclSettings
    from edgeloc.runtime.localizer import LocalizationStack
    from edgeloc.runtime.settings.odometry_check import OdometryCheckSettings

    return LocalizationStack(
        grid,
        cfg.get(AmclSettings),
        rng,
        fusion=fusion,
        odometry_check=cfg.get(OdometryCheckSettings),
    )


def make_observers(cfg: Config, grid: Any, requests: Any) -> list[Any]:
    """The loop's observers the config switches on (each imported only when enabled): they
    see every tick (:class:`~edgeloc.runtime.telemetry.TickView`) on the map ``grid`` and may
    ask for a new pose through ``requests``
    (:class:`~edgeloc.runtime.telemetry.PoseRequests`)."""
    observers: list[Any] = []
    from edgeloc.runtime.ros2 import Ros2Settings, make_node

    if cfg.get(Ros2Settings).enabled:
        observers.append(make_node(cfg.get(Ros2Settings), grid, requests))
    from edgeloc.runtime.view.settings import ViewSettings

    if cfg.get(ViewSettings).enabled:
        from edgeloc.runtime.view.server import live_view

        observers.append(live_view(cfg, grid, requests))
    from edgeloc.runtime.record import RecordSettings, make_recorder

    if cfg.get(RecordSettings).enabled:
        observers.insert(0, make_recorder(cfg, grid))
    return observers
