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


#: where the robot service looks for the site's landmark registry when none is configured
DEFAULT_REGISTRY = "/etc/edgeloc/landmarks.csv"


def registry_path(cfg: Config, default: str | None = DEFAULT_REGISTRY) -> str | None:
    """The registry file ``[landmarks] registry`` names (None: no registry): an empty
    setting means ``default`` if that file exists; a named file must exist."""
    from pathlib import Path

    from edgeloc.errors import ConfigError

    setting = cfg.get(LandmarkSettings).registry.strip()
    if setting == "off":
        return None
    if not setting:
        return default if default is not None and Path(default).is_file() else None
    if not Path(setting).is_file():
        raise ConfigError(f"[landmarks] registry: {setting}: no such file")
    return setting


def make_registry_screen(cfg: Config, default: str | None = DEFAULT_REGISTRY) -> Any:
    """The registry screen (:class:`~edgeloc.core.registry.RegistryScreen`) from
    ``[landmarks]`` (its gate) and ``[fusion]`` (the fix floor, what agrees), or None
    without a registry. A broken file is a ConfigError naming the file and line."""
    path = registry_path(cfg, default)
    if path is None:
        return None
    from edgeloc.core.fusion import FusionSettings
    from edgeloc.core.registry import LandmarkRegistry, ListedCode, RegistryScreen
    from edgeloc.core.robot_fix import fuse, plain_average
    from edgeloc.core.vision import VisionSettings
    from edgeloc.formats.sheet import read_landmark_table

    codes = [
        ListedCode(*r.pose[:3], *(math.radians(a) for a in r.pose[3:]), line=r.line)
        for r in read_landmark_table(path)
    ]
    lm: LandmarkSettings = cfg.get(LandmarkSettings)
    fusion: FusionSettings = cfg.get(FusionSettings)
    sx, sy, syaw = fusion.min_fix_sigma
    return RegistryScreen(
        LandmarkRegistry(codes, path),
        gate_chi2=lm.registry_gate_chi2,
        fix_floor=(sx**2, sy**2, math.radians(syaw) ** 2),
        corroborate_s=lm.registry_corroborate_s,
        agree_m=fusion.agree_distance,
        agree_rad=math.radians(fusion.agree_angle),
        combine=plain_average if cfg.get(VisionSettings).mode == "paper" else fuse,
    )


def screened_vision(
    vision: Any, screen: Any, stack: Any, now: Callable[[], float], cfg: Config | None = None
) -> Any:
    """``vision`` whose results pass ``screen`` against ``stack``'s estimate and scans
    (``vision`` itself when either is None); the laser margin from ``cfg``'s ``[fusion]``."""
    if vision is None or screen is None:
        return vision
    from edgeloc.core.fusion import FusionSettings
    from edgeloc.runtime.localizer import SCAN_MAX_AGE_S
    from edgeloc.runtime.registry_vision import ScreenedVision, laser_preference

    margin = (cfg.get(FusionSettings) if cfg is not None else FusionSettings()).reset_fit_margin
    prefer = laser_preference(stack, margin, SCAN_MAX_AGE_S, now)
    return ScreenedVision(vision, screen, stack.pose, now, prefer)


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
    ``[odometry_check]``, its calibration from ``[odom_calibration]``, landmark fixes through
    ``fusion`` (None: AMCL alone)."""
    from edgeloc.core.amcl import AmclSettings
    from edgeloc.core.odom_calibration import OdomCalibrationSettings
    from edgeloc.runtime.localizer import LocalizationStack
    from edgeloc.runtime.settings.odometry_check import OdometryCheckSettings

    return LocalizationStack(
        grid,
        cfg.get(AmclSettings),
        rng,
        fusion=fusion,
        odometry_check=cfg.get(OdometryCheckSettings),
        odom_calibration=cfg.get(OdomCalibrationSettings),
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
