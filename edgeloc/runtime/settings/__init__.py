"""Every configuration section, registered in one explicit list, :data:`SECTIONS`.

A section is declared next to the code that uses it with :func:`edgeloc.schema.section`
(``[amcl]`` in ``core.amcl``, ``[sick]`` in ``drivers.sick_lms200``, ``[sim]`` in
``sim.params`` ...); the runtime's own sections are declared in this package. The loader
(:mod:`edgeloc.runtime.config`) reads only this list.
"""

from __future__ import annotations

from edgeloc.core.amcl import AmclSettings
from edgeloc.core.fusion import FusionSettings
from edgeloc.core.kalman import KalmanSettings
from edgeloc.core.odom_calibration import OdomCalibrationSettings
from edgeloc.core.vision import VisionSettings
from edgeloc.drivers.atrv_base import BaseSettings
from edgeloc.drivers.hokuyo_urg import UrgSettings
from edgeloc.drivers.kinect import KinectSettings
from edgeloc.drivers.sick_lms200 import SickSettings
from edgeloc.runtime.record.settings import RecordSettings
from edgeloc.runtime.ros2.settings import Ros2Settings
from edgeloc.runtime.settings.localization import MapSettings
from edgeloc.runtime.settings.log import LogSettings
from edgeloc.runtime.settings.odometry_check import OdometryCheckSettings
from edgeloc.runtime.settings.robot import CameraSettings, RobotSettings
from edgeloc.runtime.settings.runtime import (
    LandmarkSettings,
    LoopSettings,
    OutputSettings,
    StartSettings,
    StateSettings,
)
from edgeloc.runtime.view.settings import ViewSettings
from edgeloc.sim.params import SimBaseSettings, SimOdometrySettings, SimSettings

SECTIONS: tuple[type, ...] = (
    AmclSettings,
    BaseSettings,
    CameraSettings,
    FusionSettings,
    UrgSettings,
    KalmanSettings,
    KinectSettings,
    LandmarkSettings,
    LogSettings,
    LoopSettings,
    MapSettings,
    OdometryCheckSettings,
    OdomCalibrationSettings,
    OutputSettings,
    RecordSettings,
    RobotSettings,
    Ros2Settings,
    SickSettings,
    SimSettings,
    SimBaseSettings,
    SimOdometrySettings,
    StartSettings,
    StateSettings,
    ViewSettings,
    VisionSettings,
)

#: Keys that were renamed, ``(section, old key) -> new key``: a file that still uses the old
#: name fails with the new one named. Every duration key ends in ``_s``.
RENAMED_KEYS: dict[tuple[str, str], str] = {
    ("base", "watchdog_timeout"): "watchdog_timeout_s",
    ("base", "report_period"): "report_period_s",
    ("base", "status_period"): "status_period_s",
    ("base", "report_timeout"): "report_timeout_s",
    ("hokuyo", "timeout"): "timeout_s",
    ("hokuyo", "reply_timeout"): "reply_timeout_s",
    ("hokuyo", "reconnect_initial"): "reconnect_initial_s",
    ("hokuyo", "reconnect_max"): "reconnect_max_s",
    ("kalman", "reset_after"): "reset_after_s",
    ("kinect", "restart_backoff_s"): "reconnect_initial_s",
    ("kinect", "restart_backoff_max_s"): "reconnect_max_s",
    ("sick", "reply_timeout"): "reply_timeout_s",
    ("sick", "scan_timeout"): "scan_timeout_s",
    ("sick", "reconnect_initial"): "reconnect_initial_s",
    ("sick", "reconnect_max"): "reconnect_max_s",
    ("sim", "step"): "step_s",
    ("sim_odometry", "period"): "period_s",
}
