"""Real drivers behind the loop's interfaces: each adapter opens its driver from config and
turns the driver's messages into :mod:`edgeloc.runtime.messages`, and offers the driver's
link counters (``link_counters()``) for the status.

The drivers know nothing of the runtime; these adapters are the only glue. Each one is
opened through a :class:`~edgeloc.runtime.supervisor.Supervised` wrapper, so a missing or
failing device degrades the loop instead of stopping it.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable
from typing import Any

import numpy as np

from edgeloc.clock import Clock
from edgeloc.runtime.config import Config
from edgeloc.runtime.messages import FrameSample, OdomSample, ScanSample, beam_layout, scan_sample
from edgeloc.runtime.settings.robot import CameraSettings, RobotSettings

log = logging.getLogger(__name__)

SICK_RANGE_MAX_M = 8.183  # mm mode; the LMS codes above it are NaN already
URG_RANGE_MAX_M = 4.095


def _mount(pose_deg: tuple[float, float, float]) -> tuple[float, float, float]:
    x, y, yaw = pose_deg
    return (float(x), float(y), math.radians(yaw))


class LaserAdapter:
    """SICK LMS200 or Hokuyo URG scans as AMCL-ready samples."""

    def __init__(self, name: str, driver: Any, mount: tuple[float, float, float], range_max: float):
        self.name = name
        self.driver = driver
        self.mount = mount
        self.range_max = range_max

    def poll(self) -> list[ScanSample]:
        return [
            scan_sample(
                s.measured_at,
                self.name,
                s.ranges,
                beam_layout(s.angles),
                self.range_max,
                self.mount,
            )
            for s in self.driver.poll()
        ]

    def link_counters(self) -> dict[str, int]:
        return self.driver.counters.as_dict()

    def close(self) -> None:
        self.driver.close()


class BaseAdapter:
    """ATRV-JR odometry; ``hold`` stops and brakes the base (it is never driven from here)."""

    name = "base"

    def __init__(self, driver: Any) -> None:
        self.driver = driver
        self.held = False

    def poll(self) -> list[OdomSample]:
        from edgeloc.drivers.atrv_base import Odometry

        if self.held:
            self.driver.stop()  # keeps the driver's command watchdog satisfied with zero
        return [
            OdomSample(m.stamp, np.array([m.x, m.y, m.yaw]))
            for m in self.driver.poll()
            if isinstance(m, Odometry)
        ]

    def hold(self, reason: str) -> None:
        self.held = True
        self.driver.stop()

    def release(self) -> None:
        self.held = False

    def link_counters(self) -> dict[str, int]:
        return self.driver.counters.as_dict()

    def close(self) -> None:
        self.driver.close()  # the driver stops and brakes the base on close


class BaseControl:
    """``hold``/``release`` for the loop's safety rule, reaching whichever base driver is
    open right now (the supervisor may have reopened it since)."""

    def __init__(self, supervised: Any) -> None:
        self.supervised = supervised

    def hold(self, reason: str) -> None:
        adapter = self.supervised.driver
        if adapter is not None:
            adapter.hold(reason)

    def release(self) -> None:
        adapter = self.supervised.driver
        if adapter is not None:
            adapter.release()


class KinectAdapter:
    """Kinect frames with depth in metres registered to the RGB image."""

    name = "camera"

    def __init__(self, driver: Any) -> None:
        self.driver = driver

    def poll(self) -> list[FrameSample]:
        return [FrameSample(f.received, f.rgb, f.depth_m, True) for f in self.driver.poll()]

    def link_counters(self) -> dict[str, int]:
        return self.driver.counters.as_dict()

    def close(self) -> None:
        self.driver.close()


def openers(cfg: Config, clock: Clock) -> dict[str, Callable[[], Any]]:
    """One opener per enabled device in the config: ``name -> () -> adapter``."""
    robot: RobotSettings = cfg.get(RobotSettings)
    out: dict[str, Callable[[], Any]] = {}
    if cfg.sick.enabled:
        from edgeloc.drivers.sick_lms200 import Lms200

        out["sick"] = lambda: LaserAdapter(
            "sick",
            Lms200(cfg.sick, clock=clock),
            _mount(robot.front_laser_pose),
            SICK_RANGE_MAX_M,
        )
    if cfg.hokuyo.enabled:
        from edgeloc.drivers.hokuyo_urg import HokuyoUrg

        out["urg"] = lambda: LaserAdapter(
            "urg",
            HokuyoUrg(cfg.hokuyo, clock=clock),
            _mount(robot.rear_laser_pose),
            URG_RANGE_MAX_M,
        )
    if cfg.base.enabled:
        from edgeloc.drivers.atrv_base import AtrvBase

        out["base"] = lambda: BaseAdapter(AtrvBase(cfg.base, clock=clock))
    if cfg.kinect.enabled:
        from edgeloc.core.depth import CameraModel
        from edgeloc.drivers.kinect import Kinect

        camera = CameraModel.from_settings(cfg.get(CameraSettings))
        out["camera"] = lambda: KinectAdapter(Kinect(cfg.kinect, clock=clock, camera=camera))
    return out
