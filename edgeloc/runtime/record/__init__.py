"""Recording the robot's run as ROS 2 bags (MCAP storage), for replay and for ROS tools.

``[record]`` (off by default) adds a :class:`~.recorder.Recorder` to the loop's observers:
laser scans, odometry, decimated camera frames, the estimate, particles, landmark fixes and
diagnostics go into size-bounded, rotated bags written by rosbags on a worker thread
(:mod:`.bag`). The effective configuration and the map's SHA-256 are in each bag's
``/edgeloc/config``. Needs the ``ros2`` extra (rosbags). Details: docs/recording.md.
"""

from __future__ import annotations

import math
from typing import Any

from edgeloc.errors import ConfigError
from edgeloc.runtime.record.settings import STREAMS, RecordSettings

__all__ = ["STREAMS", "RecordSettings", "make_recorder"]


def make_recorder(
    cfg: Any, grid: Any, settings: RecordSettings | None = None, **overrides: Any
) -> Any:
    """The ``[record]`` observer (``settings``, default the config's) for a loop on
    ``grid`` configured by ``cfg``; a clear error when the ros2 extra is missing.
    ``overrides`` go to the recorder (tests)."""
    try:
        from edgeloc.runtime.record.recorder import Recorder
    except ImportError as exc:
        raise ConfigError(
            f"record: recording bags needs the ros2 extra ({exc.name} is missing): "
            "pip install 'edgeloc[ros2]'"
        ) from exc
    from edgeloc.core.geometry import se3_from_xyz_rpy
    from edgeloc.runtime.ros2 import Ros2Settings
    from edgeloc.runtime.ros2.convert import Frames
    from edgeloc.runtime.settings.robot import CameraSettings, RobotSettings
    from edgeloc.runtime.settings.runtime import LoopSettings

    robot: RobotSettings = cfg.get(RobotSettings)
    ros2: Ros2Settings = cfg.get(Ros2Settings)
    options: dict[str, Any] = {
        "config_toml": cfg.to_toml(with_docs=False),
        "grid": grid,
        "loop_period_s": 1.0 / cfg.get(LoopSettings).rate_hz,
        "frames": Frames(ros2.map_frame, ros2.odom_frame, ros2.base_frame),
        "camera_mount": se3_from_xyz_rpy(
            robot.camera_xyz, [math.radians(a) for a in robot.camera_rpy]
        ),
        "depth_to_rgb": tuple(cfg.get(CameraSettings).depth_to_rgb),
        "node_name": ros2.node_name,
    }
    return Recorder(settings or cfg.get(RecordSettings), **(options | overrides))
