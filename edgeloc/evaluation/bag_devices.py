"""A bag played through the robot's own loop: a bag clock and bag devices, like sim_devices.

:class:`BagClock` is the loop clock of a replay: nanoseconds since the bag's start (an
edgeloc recording's first tick), moved by the loop's own ``sleep_until``, so the loop ticks
on the grid it ticked on when it was recorded. :class:`BagBase`, :class:`BagLaser` and
:class:`BagCamera` deliver each message at the tick whose time has reached its log time,
stamped with its header time. :func:`replay_bag` assembles the :class:`~edgeloc.runtime.loop.
Loop` from config exactly as the robot does (localizer, fusion, vision) and runs it to the
bag's end. Notes: docs/recording.md §Replay.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from edgeloc.core.depth import mm_to_metres
from edgeloc.core.sensor_model import RangeScan
from edgeloc.errors import LogFormatError
from edgeloc.formats import rosbag
from edgeloc.runtime.config import Config
from edgeloc.runtime.messages import FrameSample, OdomSample, ScanSample

log = logging.getLogger(__name__)

Progress = Callable[[int, int], None]


class BagClock:
    """Loop seconds since ``origin_ns``; ``sleep_until`` jumps there at once."""

    def __init__(self, origin_ns: int) -> None:
        self.origin_ns = origin_ns
        self.ns = origin_ns

    def now(self) -> float:
        return (self.ns - self.origin_ns) * 1e-9

    def seconds(self, stamp_ns: int) -> float:
        """A bag time on the loop clock."""
        return (stamp_ns - self.origin_ns) * 1e-9

    def sleep_until(self, deadline: float) -> None:
        self.ns = max(self.ns, self.origin_ns + round(deadline * 1e9))


class _Feed:
    """Records in log-time order, handed out once the clock has reached them."""

    def __init__(self, records: Sequence[Any], clock: BagClock) -> None:
        self.records = sorted(records, key=lambda r: r.log_ns)
        self.clock = clock
        self.next = 0

    def due(self) -> list[Any]:
        start, now = self.next, self.clock.ns
        while self.next < len(self.records) and self.records[self.next].log_ns <= now:
            self.next += 1
        return list(self.records[start : self.next])


class BagBase:
    """Odometry from ``nav_msgs/Odometry`` or ``/tf`` odom→base_link."""

    name = "base"

    def __init__(self, records: Sequence[rosbag.OdomRecord], clock: BagClock) -> None:
        self.feed = _Feed(records, clock)
        self.clock = clock
        self.reports = 0

    def poll(self) -> list[OdomSample]:
        out = [
            OdomSample(self.clock.seconds(r.stamp_ns), np.array(r.pose, dtype=np.float64))
            for r in self.feed.due()
        ]
        self.reports += len(out)
        return out

    def link_counters(self) -> dict[str, int]:
        return {"odometry": self.reports}

    def close(self) -> None:
        pass


@dataclass(frozen=True)
class Mount:
    x: float
    y: float
    yaw: float
    upside_down: bool = False  # z down (roll 180°): beams turn clockwise in base_link
    source: str = "config"  # "tf_static" or "config"


class BagLaser:
    """One laser topic as AMCL-ready scans on its mount."""

    def __init__(
        self, name: str, records: Sequence[rosbag.LaserRecord], mount: Mount, clock: BagClock
    ) -> None:
        self.name = name
        self.feed = _Feed(records, clock)
        self.mount = mount
        self.clock = clock
        self.scans = 0

    def poll(self) -> list[ScanSample]:
        out = [self._sample(r) for r in self.feed.due()]
        self.scans += len(out)
        return out

    def _sample(self, r: rosbag.LaserRecord) -> ScanSample:
        ranges, angle_min = r.ranges, r.angle_min
        if self.mount.upside_down:  # seen from above the beams run the other way round
            ranges = ranges[::-1].copy()
            angle_min = -(r.angle_min + r.angle_increment * (len(ranges) - 1))
        m = self.mount
        scan = RangeScan(
            ranges, angle_min, r.angle_increment, r.range_max, (m.x, m.y, m.yaw), r.range_min
        )
        return ScanSample(self.clock.seconds(r.measured_ns), self.name, scan)

    def link_counters(self) -> dict[str, int]:
        return {"scans": self.scans}

    def close(self) -> None:
        pass


class BagCamera:
    """RGB frames (with the depth frame of the same stamp, if any) as the loop's frames.

    Depth units: an edgeloc recording's ``/camera/depth/image_raw`` holds the Kinect's raw
    11-bit values (depth camera pixels); any other 16UC1 image is millimetres and 32FC1
    metres, registered when its frame is the RGB image's.
    """

    name = "camera"

    def __init__(
        self,
        rgb: Sequence[rosbag.ImageRecord],
        depth: Sequence[rosbag.ImageRecord],
        clock: BagClock,
        *,
        raw_depth_topic: str | None = None,
    ) -> None:
        self.feed = _Feed(rgb, clock)
        self.depth = {d.stamp_ns: d for d in depth}
        self.clock = clock
        self.raw_depth_topic = raw_depth_topic
        self.frames = 0
        self.undecodable = 0
        self.without_depth = 0

    def poll(self) -> list[FrameSample]:
        out = []
        for r in self.feed.due():
            try:
                rgb = rosbag.rgb_pixels(r.message)
            except LogFormatError as exc:
                self.undecodable += 1
                log.warning("replay: %s at %d ns skipped: %s", r.topic, r.log_ns, exc)
                continue
            depth, registered = self._depth(r)
            out.append(FrameSample(self.clock.seconds(r.stamp_ns), rgb, depth, registered))
        self.frames += len(out)
        return out

    def _depth(self, rgb: rosbag.ImageRecord) -> tuple[Any, bool | None]:
        d = self.depth.get(rgb.stamp_ns)
        if d is None:
            self.without_depth += 1
            return None, None
        try:
            pixels = rosbag.depth_pixels(d.message)
        except LogFormatError as exc:
            self.undecodable += 1
            log.warning("replay: %s at %d ns: %s; frame without depth", d.topic, d.log_ns, exc)
            return None, None
        if d.topic == self.raw_depth_topic:
            return pixels, False
        registered = d.frame_id == rgb.frame_id
        if pixels.dtype == np.uint16:
            return mm_to_metres(pixels), registered
        return pixels.astype(np.float32), registered

    def link_counters(self) -> dict[str, int]:
        return {
            "frames": self.frames,
            "undecodable": self.undecodable,
            "without_depth": self.without_depth,
        }

    def close(self) -> None:
        pass


# ----------------------------------------------------------------------------- assembling


def device_name(topic: str, recording: bool) -> str:
    """``/sick/scan`` → ``sick`` for edgeloc's own recordings, else the topic as a name."""
    if recording and topic.endswith("/scan") and topic.count("/") == 2:
        return topic.split("/")[1]
    return topic.strip("/").replace("/", "_") or "laser"


def laser_mounts(cfg: Config, data: rosbag.BagData, base_frame: str) -> dict[str, Mount]:
    """Each laser topic's mount: ``/tf_static`` from its scans' frame to ``base_frame``,
    else ``[robot]`` (an edgeloc device by name: sick front, urg rear; else the first
    laser without one front, the second rear). A third laser without a mount is an error
    naming its topic and frame."""
    from edgeloc.runtime.settings.robot import RobotSettings

    robot: RobotSettings = cfg.get(RobotSettings)
    by_config = {
        "front": (robot.front_laser_pose, "[robot] front_laser_pose"),
        "rear": (robot.rear_laser_pose, "[robot] rear_laser_pose"),
    }
    recording = data.recording is not None
    out: dict[str, Mount] = {}
    free = ["front", "rear"]
    missing: list[tuple[str, str]] = []
    for topic in data.selection.scans:
        records = data.scans.get(topic) or []
        frame = records[0].frame_id if records else ""
        found = data.mount(frame, base_frame) if frame else None
        if found is not None:
            x, y, yaw, upside_down = found
            exact = data.recorded_mounts.get(topic)
            if exact is not None and not upside_down and _close(exact, (x, y, yaw)):
                x, y, yaw = exact  # the same mount, without the quaternion's rounding
            out[topic] = Mount(x, y, yaw, upside_down, source="tf_static")
            continue
        missing.append((topic, frame))
    for topic, frame in missing:
        name = device_name(topic, recording)
        slot = {"sick": "front", "urg": "rear"}.get(name) if recording else None
        if slot is None or slot not in free:
            if not free:
                raise LogFormatError(
                    f"{data.source}: topic {topic}: frame {frame or '(none)'!r} has no "
                    f"transform to {base_frame} on /tf_static and [robot] has mounts for two "
                    "lasers only"
                )
            slot = free[0]
        free.remove(slot)
        (x, y, yaw_deg), key = by_config[slot]
        log.info("replay: %s: no /tf_static mount for %r; %s", topic, frame, key)
        out[topic] = Mount(float(x), float(y), math.radians(yaw_deg), source=key)
    return out


def _close(a: Sequence[float], b: Sequence[float]) -> bool:
    return (
        math.hypot(a[0] - b[0], a[1] - b[1]) < 1e-9
        and abs(math.remainder(a[2] - b[2], math.tau)) < 1e-9
    )


@dataclass(frozen=True)
class BagReplayOptions:
    initial_pose: tuple[float, float, float] | None = None  # None: see replay_bag
    initial_covariance: NDArray[np.float64] | None = None  # None: [amcl] initial_pose_sigma
    global_start: bool = False
    seed: int | Sequence[int] = 0
    fusion: str | None = None  # None: [fusion] policy
    rate_hz: float | None = None  # None: [loop] rate_hz
    vision: bool = True  # run vision on the recorded frames (when there are any)


@dataclass
class BagReplayResult:
    times: NDArray[np.float64]  # (N,) epoch seconds of the newest scan of each tick with scans
    poses: NDArray[np.float64]  # (N, 3) the estimate after that tick
    particles: NDArray[np.int64]  # (N,) particle count then
    tick_times: NDArray[np.float64]  # (T,) loop seconds of every tick
    tick_poses: NDArray[np.float64]  # (T, 3)
    updates: int
    cpu_s: float
    summary: dict[str, Any]
    mounts: dict[str, Mount]
    initial_pose: tuple[float, float, float] | None
    fixes: int = 0
    random_particles: int = 0
    problems: list[str] = field(default_factory=list)
    events: list[dict[str, Any]] = field(default_factory=list)  # as ReplayResult's (none yet)

    @property
    def cpu_s_per_update(self) -> float:
        return self.cpu_s / max(self.updates, 1)


class _Collector:
    """Observer: the estimate at every tick and which ticks took scans."""

    def __init__(self, stack: Any) -> None:
        self.stack = stack
        self.ticks: list[tuple[float, float, float, float]] = []
        self.scan_ticks: list[tuple[float, float, float, float]] = []  # scan t, pose
        self.particles: list[int] = []
        self.fixes = 0

    def observe(self, view: Any) -> None:
        x, y, yaw = (float(v) for v in view.pose)
        self.ticks.append((view.t, x, y, yaw))
        if view.scans:
            self.scan_ticks.append((max(s.t for s in view.scans), x, y, yaw))
            self.particles.append(int(self.stack.amcl.particles.shape[0]))
        self.fixes += sum(getattr(e.result, "fix", None) is not None for e in view.vision)

    def close(self) -> None:
        pass


def replay_bag(
    cfg: Config,
    data: rosbag.BagData,
    grid: Any,
    options: BagReplayOptions = BagReplayOptions(),
    progress: Progress | None = None,
) -> BagReplayResult:
    """Run the robot's loop over ``data`` on ``grid``.

    The start: ``options.initial_pose`` (with ``initial_covariance``), else particles over
    the whole map with ``global_start``, else an edgeloc recording's first estimate, else
    the first odometry pose (a corrected log's odometry is the map pose).
    """
    from dataclasses import replace

    from edgeloc.runtime.factory import make_fusion, make_localizer, make_vision
    from edgeloc.runtime.loop import Loop
    from edgeloc.runtime.settings.runtime import LoopSettings
    from edgeloc.runtime.supervisor import Supervised

    if not any(data.scans.values()):
        raise LogFormatError(f"{data.source}: no laser scans to replay")
    loop_params: LoopSettings = cfg.get(LoopSettings)
    if options.rate_hz is not None:
        loop_params = replace(loop_params, rate_hz=options.rate_hz)
    clock = BagClock(data.start_ns)
    rng = np.random.default_rng(options.seed)
    fusion = make_fusion(cfg, options.fusion, rng)
    stack = make_localizer(cfg, grid, rng, fusion)
    initial = _initial_pose(data, options)
    if options.global_start:
        stack.global_localization()
    elif initial is not None:
        stack.set_pose(initial, options.initial_covariance)
    base_frame = data.selection.odom_frames[1]
    mounts = laser_mounts(cfg, data, base_frame)
    recording = data.recording is not None

    def supervised(name: str, device: Any, stale: float = loop_params.device_stale_s) -> Any:
        return Supervised(name, lambda: device, clock, stale_after_s=stale, background=False)

    lasers = [
        supervised(name, BagLaser(name, data.scans[topic], mounts[topic], clock))
        for topic in data.selection.scans
        for name in [device_name(topic, recording)]
    ]
    camera = vision = None
    if options.vision and fusion is not None and data.rgb:
        raw = rosbag.DEPTH_RAW_TOPIC if recording else None
        camera = supervised(
            "camera", BagCamera(data.rgb, data.depth, clock, raw_depth_topic=raw), math.inf
        )  # frames come only where they were recorded: gaps are no fault
        vision = make_vision(cfg)
    collector = _Collector(stack)
    loop = Loop(
        clock,
        stack,
        loop_params,
        base=supervised("base", BagBase(data.odometry, clock)),
        lasers=lasers,
        camera=camera,
        vision=vision,
        observers=[collector],
    )
    end = data.end_ns
    total = max(1, end - clock.ns)
    cpu = 0.0
    try:
        while True:
            t0 = time.process_time()
            loop.tick()
            cpu += time.process_time() - t0
            if progress is not None:
                progress(min(total, clock.ns - data.start_ns), total)
            if clock.ns >= end:  # the last message has been delivered
                break
            loop.rate.wait()
    finally:
        summary = loop.summary()
        loop.close()
    scans = collector.scan_ticks
    ticks = collector.ticks
    amcl = stack.amcl
    return BagReplayResult(
        times=np.array([clock.origin_ns * 1e-9 + s[0] for s in scans], dtype=np.float64),
        poses=np.array([s[1:] for s in scans], dtype=np.float64).reshape(-1, 3),
        particles=np.array(collector.particles, dtype=np.int64),
        tick_times=np.array([t[0] for t in ticks], dtype=np.float64),
        tick_poses=np.array([t[1:] for t in ticks], dtype=np.float64).reshape(-1, 3),
        updates=int(stack.updates),
        cpu_s=cpu,
        summary=summary,
        mounts=mounts,
        initial_pose=initial,
        fixes=collector.fixes,
        random_particles=int(amcl.stats.random_particles),
        problems=list(data.problems),
    )


def _initial_pose(
    data: rosbag.BagData, options: BagReplayOptions
) -> tuple[float, float, float] | None:
    if options.initial_pose is not None:
        return tuple(float(v) for v in options.initial_pose)  # type: ignore[return-value]
    if options.global_start:
        return None
    if data.recording is not None and data.recorded_poses:
        _, x, y, yaw = data.recorded_poses[0]
        return (x, y, yaw)
    if data.odometry:
        return data.odometry[0].pose
    return None
