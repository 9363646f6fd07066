"""The recorder: a loop observer that writes what the robot saw and concluded into bags.

:meth:`Recorder.observe` runs on the loop thread and only copies what is due (the scans, the
odometry, the estimate, decimated camera frames, the particle cloud and status at their
rates) into a bounded queue; when the queue is full the oldest tick is dropped and counted.
The writer thread turns each tick into ROS 2 messages (:mod:`edgeloc.runtime.ros2.convert`)
and appends them to a :class:`~.bag.BagSeries`. A write error (a full disk, a removed
stick) is counted, logged once and stops the recording; the loop never waits for it.

Times: a message's log time is the loop tick that had it, its header stamp the sample's own
time, both on the loop clock anchored to the wall clock at the first tick, in nanoseconds.
Conventions of the bag (topics, frames, /edgeloc/config): :mod:`edgeloc.formats.rosbag`.
"""

from __future__ import annotations

import json
import logging
import math
import queue
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from edgeloc.formats import rosbag as conventions
from edgeloc.runtime.record.bag import BagSeries, Record
from edgeloc.runtime.record.settings import RecordSettings
from edgeloc.runtime.ros2 import convert
from edgeloc.runtime.ros2.typestore import particle_cloud_cdr, serialize, tf_cdr
from edgeloc.runtime.telemetry import TickView

log = logging.getLogger(__name__)

#: [record] rgb_format -> (CompressedImage format, as compressed_image_transport writes it;
#: OpenCV's file suffix)
RGB_FORMATS = {
    "jpeg": ("rgb8; jpeg compressed bgr8", ".jpg"),
    "png": ("rgb8; png compressed bgr8", ".png"),
}
DEFAULT_FRAMES = convert.Frames()


@dataclass(frozen=True)
class _Scan:
    device: str
    stamp_ns: int
    ranges: NDArray[np.float64]
    beams: tuple[float, float, float, float]  # angle_min, angle_increment, range_min, max
    mount: tuple[float, float, float]

    @property
    def layout(self) -> conventions.ScanLayout:
        """Computed on the writer thread (the millimetre check costs the loop nothing)."""
        whole = conventions.whole_steps(self.ranges)
        return conventions.ScanLayout(*self.beams, len(self.ranges), whole)


@dataclass(frozen=True)
class _Frame:
    stamp_ns: int
    rgb: NDArray[np.uint8] | None
    depth: NDArray[Any] | None
    registered: bool


@dataclass(frozen=True)
class _Tick:
    log_ns: int
    pose: tuple[float, float, float] | None = None
    covariance: tuple[float, ...] = ()
    odom: tuple[float, float, float] | None = None
    scans: tuple[_Scan, ...] = ()
    frames: tuple[_Frame, ...] = ()
    fixes: tuple[tuple[int, tuple[float, float, float], tuple[float, ...]], ...] = ()
    particles: tuple[NDArray[np.float64], NDArray[np.float64]] | None = None
    record: Any = None


@dataclass
class RecordCounters:
    ticks: int = 0  # ticks queued
    dropped: int = 0  # ticks pushed out of the full queue
    messages: int = 0
    write_errors: int = 0
    failure: str | None = None  # why recording stopped, if it did
    bags: list[str] = field(default_factory=list)
    deleted: int = 0  # old bags removed for max_files

    def as_dict(self) -> dict[str, Any]:
        return {
            "recording": self.failure is None,
            "ticks": self.ticks,
            "dropped": self.dropped,
            "messages": self.messages,
            "write_errors": self.write_errors,
            "failure": self.failure or "",
            "bags": len(self.bags),
            "deleted": self.deleted,
        }


SeriesFactory = Callable[..., BagSeries]


class Recorder:
    """The ``[record]`` observer (see the module docstring)."""

    def __init__(
        self,
        settings: RecordSettings,
        *,
        config_toml: str,
        grid: Any,
        loop_period_s: float,
        frames: convert.Frames = DEFAULT_FRAMES,
        camera_mount: NDArray[np.float64] | None = None,
        depth_to_rgb: Sequence[float] = (0.0, 0.0, 0.0),
        node_name: str = "edgeloc",
        name: str | None = None,
        series: SeriesFactory = BagSeries,
        wall: Callable[[], float] = time.time,
    ) -> None:
        self.settings = settings
        self.streams = frozenset(settings.topics)
        self.frames = frames
        self.node_name = node_name
        self.counters = RecordCounters()
        self.queue: queue.Queue[_Tick | None] = queue.Queue(maxsize=settings.queue_size)
        self._wall = wall
        self._config = {
            "format": conventions.FORMAT,
            "edgeloc_version": _version(),
            "config_toml": config_toml,
            "map_sha256": conventions.grid_sha256(grid),
            "map": conventions.grid_summary(grid),
            "loop_period_s": loop_period_s,
            "frames": {"map": frames.map, "odom": frames.odom, "base": frames.base},
            "range_steps_per_m": conventions.RANGE_STEPS_PER_M,
        }
        self._statics: dict[str, tuple[str, str, NDArray[np.float64]]] = {}
        if camera_mount is not None:
            self._statics[conventions.RGB_FRAME] = (
                frames.base,
                conventions.RGB_FRAME,
                np.asarray(camera_mount, dtype=np.float64),
            )
            depth = np.eye(4)
            depth[:3, 3] = -np.asarray(depth_to_rgb, dtype=np.float64)  # p_rgb = p_depth - d
            self._statics[conventions.DEPTH_FRAME] = (
                conventions.RGB_FRAME,
                conventions.DEPTH_FRAME,
                depth,
            )
        self._layouts: dict[str, conventions.ScanLayout] = {}
        self._mounts: dict[str, tuple[float, float, float]] = {}
        self._name = name or "edgeloc-" + time.strftime("%Y%m%d-%H%M%S", time.gmtime(wall()))
        self._series_factory = series
        self.series: BagSeries | None = None
        # loop thread state
        self._anchor: tuple[float, int] | None = None  # (loop t of the first tick, its ns)
        self._periods = {
            "rgb": _period(settings.rgb_hz),
            "depth": _period(settings.depth_hz),
            "particles": _period(settings.particles_hz),
            "diagnostics": _period(settings.diagnostics_hz),
        }
        self._due = dict.fromkeys(self._periods, -math.inf)
        self._stopped = threading.Event()  # recording stopped for good (error or close)
        self._thread = threading.Thread(target=self._run, name="edgeloc-record", daemon=True)
        self._thread.start()

    # ------------------------------------------------------------------ the loop thread

    def _ns(self, t: float) -> int:
        assert self._anchor is not None
        t0, ns0 = self._anchor
        return ns0 + round((t - t0) * 1e9)

    def _is_due(self, what: str, t: float) -> bool:
        period = self._periods[what]
        if not (period and what in self.streams) or t + 1e-9 < self._due[what]:
            return False
        following = self._due[what] + period
        self._due[what] = following if following > t else t + period
        return True

    def observe(self, view: TickView) -> None:
        """Copy what is due and queue it; never blocks (the oldest tick gives way)."""
        if self._stopped.is_set():
            return
        if self._anchor is None:
            self._anchor = (view.t, round(view.wall * 1e9))
        s = self.streams
        item: dict[str, Any] = {"log_ns": self._ns(view.t)}
        if "pose" in s:
            item["pose"] = tuple(np.asarray(view.pose, dtype=float).tolist())
            item["covariance"] = tuple(np.asarray(view.covariance, dtype=float).ravel().tolist())
        if view.odom is not None and ("odometry" in s or "pose" in s):
            item["odom"] = tuple(np.asarray(view.odom, dtype=float)[:3].tolist())
        if "scans" in s and view.scans:
            item["scans"] = tuple(self._scan(sample) for sample in view.scans)
        frames, fixes = [], []
        for event in view.vision:
            frame = event.frame
            rgb = frame.rgb.copy() if self._is_due("rgb", frame.t) else None
            depth = None
            if frame.depth is not None and self._is_due("depth", frame.t):
                depth = np.array(frame.depth, copy=True)
            if rgb is not None or depth is not None:
                frames.append(_Frame(self._ns(frame.t), rgb, depth, _registered(frame)))
            fix = getattr(event.result, "fix", None)
            if fix is not None and "fixes" in s:
                pose = tuple(np.asarray(fix.pose, dtype=float).tolist())
                cov = tuple(np.asarray(fix.covariance, dtype=float).ravel().tolist())
                fixes.append((self._ns(frame.t), pose, cov))
        if frames:
            item["frames"] = tuple(frames)
        if fixes:
            item["fixes"] = tuple(fixes)
        if self._is_due("particles", view.t):
            item["particles"] = view.particles()
        if self._is_due("diagnostics", view.t):
            item["record"] = view.record
        self._put(_Tick(**item))

    def _scan(self, sample: Any) -> _Scan:
        scan = sample.scan
        ranges = np.array(scan.ranges, dtype=np.float64, copy=True)
        a0, da, r0, r1 = scan.angle_min, scan.angle_increment, scan.range_min, scan.range_max
        beams = (float(a0), float(da), float(r0), float(r1))
        x, y, yaw = scan.mount
        mount = (float(x), float(y), float(yaw))
        return _Scan(sample.device, self._ns(sample.t), ranges, beams, mount)

    def _put(self, item: _Tick | None) -> None:
        while True:
            try:
                self.queue.put_nowait(item)
                if item is not None:
                    self.counters.ticks += 1
                return
            except queue.Full:
                try:
                    dropped = self.queue.get_nowait()
                    if dropped is not None:
                        self.counters.dropped += 1
                except queue.Empty:
                    pass

    #: the loop's status record shows :meth:`status` under ``counters.record``
    status_key = "record"

    def status(self) -> dict[str, Any]:
        """The recorder's counters (also on the bag's ``/diagnostics``)."""
        return self.counters.as_dict()

    def close(self) -> None:
        """Write what is queued, close the bag (summary, metadata.yaml) and stop."""
        self._put(None)
        self._thread.join(timeout=30.0)
        if self._thread.is_alive():
            log.warning("record: the writer thread did not stop within 30 s")
        self._stopped.set()

    # ------------------------------------------------------------------ the writer thread

    def _run(self) -> None:
        while True:
            item = self.queue.get()
            if item is None:
                break
            if self.counters.failure is not None:
                continue  # stopped: what is still queued is dropped
            try:
                self._write(item)
            except Exception as exc:  # a full disk, a removed stick, a bug: stop, never raise
                self._fail(exc)
        if self.series is not None and self.counters.failure is None:
            try:
                self.series.close()
            except Exception as exc:
                self._fail(exc)

    def _fail(self, exc: BaseException) -> None:
        self.counters.write_errors += 1
        self.counters.failure = f"{type(exc).__name__}: {exc}"
        self._stopped.set()
        where = self.series.current if self.series is not None else self.settings.directory
        log.error("record: recording stopped (%s): %s", where, self.counters.failure)
        if self.series is not None:
            self.series.abort()

    def _series(self) -> BagSeries:
        if self.series is None:
            s = self.settings
            self.series = self._series_factory(
                s.directory,
                self._name,
                max_bytes=s.max_bytes,
                max_files=s.max_files,
                chunk_s=s.chunk_s,
                preamble=self._preamble,
                custom_data={
                    "edgeloc_format": conventions.FORMAT,
                    "edgeloc_map_sha256": self._config["map_sha256"],
                },
            )
        return self.series

    def _preamble(self, log_ns: int) -> list[Record]:
        """What each split starts with, so that it replays alone."""
        config = {**self._config, "origin_ns": self._anchor[1] if self._anchor else log_ns}
        out = [
            Record(
                conventions.CONFIG_TOPIC,
                conventions.STRING,
                log_ns,
                serialize(convert.text(json.dumps(config))),
                latched=True,
            )
        ]
        if self._statics:
            out.append(self._tf_static(log_ns))
        out += [self._layout_record(log_ns, device) for device in self._layouts]
        return out

    def _tf_static(self, log_ns: int) -> Record:
        message = convert.static_transforms(log_ns, list(self._statics.values()))
        return Record(conventions.TF_STATIC, conventions.TF, log_ns, serialize(message), True)

    def _layout_record(self, log_ns: int, device: str) -> Record:
        body = {
            "device": device,
            "topic": conventions.scan_topic(device),
            "mount": list(self._mounts[device]),  # x, y, yaw as float64 (tf_static rounds)
            **self._layouts[device].as_dict(),
        }
        data = serialize(convert.text(json.dumps(body)))
        return Record(conventions.LAYOUT_TOPIC, conventions.STRING, log_ns, data, latched=False)

    def _write(self, item: _Tick) -> None:
        series = self._series()
        before = series.messages
        for record in self._records(item):
            series.write(record)
        self.counters.messages += series.messages - before
        self.counters.bags = [str(p) for p in series.splits]
        self.counters.deleted = len(series.deleted)

    def _records(self, item: _Tick) -> list[Record]:
        out: list[Record] = []
        ns, f = item.log_ns, self.frames
        for scan in item.scans:
            layout = scan.layout
            out += self._new_laser(ns, scan, layout)
            frame = conventions.laser_frame(scan.device)
            message = convert.laser_scan(
                frame,
                scan.stamp_ns,
                scan.ranges,
                layout.angle_min,
                layout.angle_increment,
                layout.range_min,
                layout.range_max,
            )
            topic = conventions.scan_topic(scan.device)
            out.append(Record(topic, conventions.LASER_SCAN, ns, serialize(message)))
        if item.odom is not None and "odometry" in self.streams:
            odom = serialize(convert.odometry(f, ns, item.odom))
            out.append(Record(conventions.ODOM_TOPIC, conventions.ODOMETRY, ns, odom))
        if item.odom is not None:
            sec, nanosec = divmod(ns, 1_000_000_000)
            transforms = []
            if item.pose is not None:  # map -> odom: what puts base_link at the estimate
                transforms.append(
                    (sec, nanosec, f.map, f.odom, *convert.map_to_odom(item.pose, item.odom))
                )
            if "odometry" in self.streams:
                transforms.append((sec, nanosec, f.odom, f.base, *item.odom))
            out.append(Record(conventions.TF_TOPIC, conventions.TF, ns, tf_cdr(transforms)))
        if item.pose is not None:
            cdr = convert.pose_with_covariance_cdr(f.map, ns * 1e-9, item.pose, item.covariance)
            if cdr is not None:
                out.append(Record(conventions.POSE_TOPIC, conventions.POSE_COV, ns, cdr))
        for frame in item.frames:
            out += self._frame_records(ns, frame)
        for stamp_ns, pose, cov in item.fixes:
            cdr = convert.pose_with_covariance_cdr(f.map, stamp_ns * 1e-9, pose, cov)
            if cdr is not None:
                out.append(Record(conventions.FIX_TOPIC, conventions.POSE_COV, ns, cdr))
        if item.particles is not None:
            poses, weights = item.particles
            sec, nanosec = divmod(ns, 1_000_000_000)
            cdr = particle_cloud_cdr(sec, nanosec, f.map, poses, weights)
            out.append(Record(conventions.PARTICLES_TOPIC, conventions.PARTICLE_CLOUD, ns, cdr))
        if item.record is not None:
            cdr = convert.diagnostics_cdr(
                self.node_name, ns * 1e-9, item.record, {}, self.status(), ("record", "bag")
            )
            out.append(Record(conventions.DIAGNOSTICS_TOPIC, conventions.DIAGNOSTICS, ns, cdr))
        return out

    def _new_laser(self, ns: int, scan: _Scan, layout: conventions.ScanLayout) -> list[Record]:
        """A laser seen for the first time (or changed): its mount on ``/tf_static`` and its
        exact layout on ``/edgeloc/scan_layout``."""
        out = []
        frame = conventions.laser_frame(scan.device)
        x, y, yaw = scan.mount
        mount = np.eye(4)
        mount[:2, :2] = [[math.cos(yaw), -math.sin(yaw)], [math.sin(yaw), math.cos(yaw)]]
        mount[:2, 3] = x, y
        known = self._statics.get(frame)
        moved = known is None or not np.array_equal(known[2], mount)
        if moved:
            self._statics[frame] = (self.frames.base, frame, mount)
            self._mounts[scan.device] = scan.mount
            out.append(self._tf_static(ns))
        if moved or self._layouts.get(scan.device) != layout:
            self._layouts[scan.device] = layout
            out.append(self._layout_record(ns, scan.device))
        return out

    def _frame_records(self, ns: int, frame: _Frame) -> list[Record]:
        import cv2

        out = []
        if frame.rgb is not None:
            fmt, suffix = RGB_FORMATS[self.settings.rgb_format]
            params = (
                [cv2.IMWRITE_JPEG_QUALITY, self.settings.jpeg_quality] if suffix == ".jpg" else []
            )
            ok, encoded = cv2.imencode(suffix, cv2.cvtColor(frame.rgb, cv2.COLOR_RGB2BGR), params)
            if not ok:
                raise ValueError(f"cannot encode an RGB frame as {self.settings.rgb_format}")
            message = convert.compressed_image(
                conventions.RGB_FRAME, frame.stamp_ns, fmt, encoded.tobytes()
            )
            out.append(
                Record(conventions.RGB_TOPIC, conventions.COMPRESSED_IMAGE, ns, serialize(message))
            )
        if frame.depth is not None:
            topic, frame_id, pixels = conventions.depth_image(frame.depth, frame.registered)
            message = convert.image(frame_id, frame.stamp_ns, pixels, "16UC1")
            out.append(Record(topic, conventions.IMAGE, ns, serialize(message)))
        return out


def _period(rate_hz: float) -> float:
    return 1.0 / rate_hz if rate_hz > 0 else 0.0


def _registered(frame: Any) -> bool:
    """Whether a frame's depth is in RGB pixels (what the vision pipeline would assume)."""
    if frame.depth_registered is not None:
        return bool(frame.depth_registered)
    return bool(np.issubdtype(np.asarray(frame.depth).dtype, np.floating))


def _version() -> str:
    from edgeloc import __version__

    return __version__
