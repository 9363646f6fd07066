"""[record]: the run recorded as a ROS 2 bag in MCAP storage (docs/recording.md)."""

from __future__ import annotations

from dataclasses import dataclass

from edgeloc.schema import Invalid, key, section

#: what can be recorded, by ``topics`` name (docs/recording.md lists the ROS topics)
STREAMS = (
    "scans",  # sensor_msgs/LaserScan per laser
    "odometry",  # nav_msgs/Odometry and odom -> base_link on /tf
    "rgb",  # sensor_msgs/CompressedImage
    "depth",  # sensor_msgs/Image 16UC1
    "pose",  # /amcl_pose and map -> odom on /tf
    "particles",  # nav2_msgs/ParticleCloud
    "fixes",  # /landmark_fix
    "diagnostics",  # diagnostic_msgs/DiagnosticArray
)


@section("record", "Recording the run as a ROS 2 bag (MCAP) for replay and for ros2 bag/Foxglove")
@dataclass(frozen=True)
class RecordSettings:
    enabled: bool = key(False, "record every run into a new bag under directory")
    directory: str = key(
        "recordings", "where the bags go (one directory per bag, named by start time)"
    )
    topics: tuple[str, ...] = key(
        STREAMS,
        "what to record: " + ", ".join(STREAMS) + " (/tf_static and /edgeloc/config always)",
    )
    rgb_hz: float = key(
        2.0,
        "RGB frames per second, decimated from those vision ran on",
        unit="Hz",
        minimum=0.0,
        maximum=60.0,
    )
    depth_hz: float = key(
        2.0,
        "depth frames per second (decimated likewise)",
        unit="Hz",
        minimum=0.0,
        maximum=60.0,
    )
    rgb_format: str = key(
        "jpeg", "RGB compression: jpeg (small) or png (lossless)", choices=("jpeg", "png")
    )
    jpeg_quality: int = key(90, "JPEG quality", minimum=10, maximum=100)
    particles_hz: float = key(
        1.0, "particle clouds per second; 0 = none", unit="Hz", minimum=0.0, maximum=50.0
    )
    diagnostics_hz: float = key(
        1.0, "diagnostics per second; 0 = none", unit="Hz", minimum=0.0, maximum=50.0
    )
    max_bytes: int = key(
        1 << 30,
        "a bag this large is closed and the next one started",
        unit="B",
        minimum=1 << 16,
    )
    max_files: int = key(
        8, "bags kept in directory (the oldest are deleted); 0 = keep all", minimum=0
    )
    chunk_s: float = key(
        2.0,
        "longest time before buffered messages are written out and synced: what a power cut "
        "may lose",
        unit="s",
        minimum=0.1,
    )
    queue_size: int = key(
        256,
        "ticks buffered for the writer thread; when full the oldest is dropped (counted)",
        minimum=4,
    )

    def check(self) -> None:
        unknown = [t for t in self.topics if t not in STREAMS]
        if unknown:
            raise Invalid("topics", f"unknown {', '.join(unknown)}; known: {', '.join(STREAMS)}")
        if not self.directory:
            raise Invalid("directory", "must name a directory")
