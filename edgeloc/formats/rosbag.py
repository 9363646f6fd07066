"""ROS bags: reading ROS 1 bags, ROS 2 bags (sqlite3, MCAP) and cut MCAP files for replay,
and the conventions of the bags edgeloc records.

:func:`open_bag` reads with rosbags' ``AnyReader`` (type definitions from the bag, else ROS 2
Jazzy's); an MCAP file rosbags refuses (no footer: cut by a power loss) is read record by
record with :mod:`edgeloc.formats.mcap_scan`. :func:`read_bag` picks the topics a replay
needs by message type (lasers, odometry or ``/tf`` odom→base_link, camera), or those named,
and converts them into plain records: metres, radians, nanoseconds. Anything that cannot be
read — a cut chunk, an undecodable message — ends the reading there: what came before is
kept and :attr:`BagData.problems` names the topic, or the chunk and its offset. Bad choices
(a named topic missing or of the wrong type, no odometry at all) raise
:class:`~edgeloc.errors.LogFormatError` naming the topic. Details: docs/recording.md.
"""

from __future__ import annotations

import hashlib
import json
import math
from collections.abc import Collection, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from edgeloc.errors import LogFormatError

# ----------------------------------------------------------------------------- conventions

FORMAT = "edgeloc-recording/1"
CONFIG_TOPIC = "/edgeloc/config"  # std_msgs/String, JSON: config, map SHA-256, origin ...
LAYOUT_TOPIC = "/edgeloc/scan_layout"  # std_msgs/String, JSON: a laser's exact float64 layout
TF_TOPIC, TF_STATIC = "/tf", "/tf_static"
ODOM_TOPIC = "/odom"
POSE_TOPIC = "/amcl_pose"
FIX_TOPIC = "/landmark_fix"
PARTICLES_TOPIC = "/particle_cloud"
DIAGNOSTICS_TOPIC = "/diagnostics"
RGB_TOPIC = "/camera/rgb/image_raw/compressed"
DEPTH_RAW_TOPIC = "/camera/depth/image_raw"  # the Kinect's raw 11-bit values, depth camera
DEPTH_REGISTERED_TOPIC = "/camera/depth_registered/image_raw"  # millimetres, RGB pixels
RGB_FRAME = "camera_rgb_optical_frame"
DEPTH_FRAME = "camera_depth_optical_frame"
RANGE_STEPS_PER_M = 1000  # edgeloc's lasers (and the simulator) measure whole millimetres

LASER_SCAN = "sensor_msgs/msg/LaserScan"
ODOMETRY = "nav_msgs/msg/Odometry"
TF = "tf2_msgs/msg/TFMessage"
COMPRESSED_IMAGE = "sensor_msgs/msg/CompressedImage"
IMAGE = "sensor_msgs/msg/Image"
STRING = "std_msgs/msg/String"
POSE_COV = "geometry_msgs/msg/PoseWithCovarianceStamped"
PARTICLE_CLOUD = "nav2_msgs/msg/ParticleCloud"
DIAGNOSTICS = "diagnostic_msgs/msg/DiagnosticArray"


def scan_topic(device: str) -> str:
    return f"/{device}/scan"


def laser_frame(device: str) -> str:
    return f"{device}_laser"


@dataclass(frozen=True)
class ScanLayout:
    """A laser's beam layout as float64 (LaserScan holds float32) and whether every range
    is a whole millimetre (then the float32 ranges round back exactly)."""

    angle_min: float
    angle_increment: float
    range_min: float
    range_max: float
    count: int
    whole_steps: bool

    def as_dict(self) -> dict[str, Any]:
        return dict(self.__dict__)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> ScanLayout:
        return cls(
            float(d["angle_min"]),
            float(d["angle_increment"]),
            float(d["range_min"]),
            float(d["range_max"]),
            int(d["count"]),
            bool(d["whole_steps"]),
        )


def restore_steps(ranges: NDArray[np.float64]) -> NDArray[np.float64]:
    """Ranges back on the millimetre grid they were measured on: ``mm / 1000`` as the
    drivers compute it (a correctly rounded division gives the same float64 every time)."""
    return np.round(ranges * RANGE_STEPS_PER_M) / RANGE_STEPS_PER_M


def whole_steps(ranges: NDArray[np.float64]) -> bool:
    """Whether the float32 copies of ``ranges`` round back to exactly these values."""
    r = np.asarray(ranges, dtype=np.float64)
    back = restore_steps(r.astype(np.float32).astype(np.float64))
    return bool(np.array_equal(back, r, equal_nan=True))


def grid_sha256(grid: Any) -> str:
    """SHA-256 of an occupancy grid as the localizer uses it: its int8 cells row by row
    (row 0 at the bottom), then its shape, resolution and origin as text."""
    h = hashlib.sha256(np.ascontiguousarray(grid.occupancy, dtype=np.int8).tobytes())
    h.update(repr((grid.occupancy.shape, float(grid.resolution), tuple(grid.origin))).encode())
    return h.hexdigest()


def grid_summary(grid: Any) -> dict[str, Any]:
    height, width = grid.occupancy.shape
    return {
        "width": int(width),
        "height": int(height),
        "resolution": float(grid.resolution),
        "origin": [float(v) for v in grid.origin],
    }


def depth_image(depth: NDArray[Any], registered: bool) -> tuple[str, str, NDArray[np.uint16]]:
    """``(topic, frame_id, 16UC1 pixels)`` of a frame's depth: raw 11-bit values unchanged
    (depth camera), registered millimetres unchanged, metres as millimetres (NaN → 0)."""
    d = np.asarray(depth)
    if np.issubdtype(d.dtype, np.floating):
        mm = np.where(np.isfinite(d) & (d > 0), np.round(d * 1000.0), 0.0)
        return DEPTH_REGISTERED_TOPIC, RGB_FRAME, mm.clip(0, 65535).astype(np.uint16)
    if registered:
        return DEPTH_REGISTERED_TOPIC, RGB_FRAME, d.astype(np.uint16)
    return DEPTH_RAW_TOPIC, DEPTH_FRAME, d.astype(np.uint16)


# ----------------------------------------------------------------------------- reading


@dataclass(frozen=True, eq=False)
class BagMessage:
    topic: str
    msgtype: str
    log_ns: int
    message: Any


def _jazzy() -> Any:
    from rosbags.typesys import Stores, get_typestore

    return get_typestore(Stores.ROS2_JAZZY)


class Bag:
    """An open bag: :attr:`topics` (name → type) and :meth:`messages` in log-time order.
    Reading stops at the first thing that cannot be read; :attr:`problems` says what."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self.problems: list[str] = []
        self.storage = ""
        self._reader: Any = None
        self._scan_file: Path | None = None
        self._scan_items: list[Any] | None = None
        self.topics: dict[str, str] = {}
        self._open()

    # ------------------------------------------------------------------ opening

    def _open(self) -> None:
        p = self.path
        if not p.exists():
            raise LogFormatError(f"{p}: no such bag")
        target = p
        if p.is_dir() and not (p / "metadata.yaml").exists():
            found = sorted(p.glob("*.mcap"))
            if not found:
                raise LogFormatError(f"{p}: not a bag (no metadata.yaml, no .mcap file)")
            if len(found) > 1:
                raise LogFormatError(
                    f"{p}: {len(found)} .mcap files and no metadata.yaml; name one of them"
                )
            target = found[0]
        try:
            from rosbags.highlevel import AnyReader
        except ImportError as exc:
            raise LogFormatError(
                f"{p}: reading bags needs rosbags (pip install 'edgeloc[ros2]')"
            ) from exc
        try:
            reader = AnyReader([target], default_typestore=_jazzy())
            reader.open()
        except Exception as exc:  # rosbags raises its own errors, and some plain ones
            if target.suffix == ".mcap":
                self._open_scan(target, f"{type(exc).__name__}: {exc}")
                return
            raise LogFormatError(f"{p}: cannot read the bag ({type(exc).__name__}: {exc})") from exc
        self._reader = reader
        self.storage = "rosbag1" if not reader.is2 else f"rosbag2 {_storage_of(target)}"
        self.topics = {c.topic: c.msgtype for c in reader.connections}

    def _open_scan(self, path: Path, why: str) -> None:
        """A cut MCAP file: read its complete records (rosbags refused it: ``why``)."""
        from edgeloc.formats import mcap_scan

        scan = mcap_scan.Scan(path)
        items = list(scan)
        if scan.problem is not None:
            self.problems.append(scan.problem + "; replaying what came before")
        self.storage = f"mcap, read record by record ({why})"
        self._scan_file = path
        self._scan_items = items
        schemas = {i.id: i for i in items if isinstance(i, mcap_scan.Schema)}
        self._channels = {i.id: i for i in items if isinstance(i, mcap_scan.Channel)}
        self._store = _store_from_schemas(schemas.values())
        self._schema_of = {
            c.id: (schemas[c.schema_id].name if c.schema_id in schemas else "")
            for c in self._channels.values()
        }
        self.topics = {c.topic: self._schema_of[c.id] for c in self._channels.values()}

    # ------------------------------------------------------------------ messages

    def messages(self, topics: Collection[str]) -> Iterator[BagMessage]:
        """The messages of ``topics`` in the bag's order (log time for indexed bags)."""
        if self._reader is not None:
            yield from self._reader_messages(set(topics))
        else:
            yield from self._scan_messages(set(topics))

    def _reader_messages(self, topics: set[str]) -> Iterator[BagMessage]:
        reader = self._reader
        connections = [c for c in reader.connections if c.topic in topics]
        if not connections:
            return
        where = "the first message"
        try:
            for conn, log_ns, raw in reader.messages(connections=connections):
                where = f"the message after log time {log_ns} ns"
                try:
                    message = reader.deserialize(raw, conn.msgtype)
                except Exception as exc:
                    self.problems.append(
                        f"{self.path}: topic {conn.topic} ({conn.msgtype}): message at log time "
                        f"{log_ns} ns cannot be decoded ({exc}); replaying what came before"
                    )
                    return
                yield BagMessage(conn.topic, conn.msgtype, int(log_ns), message)
        except Exception as exc:  # a corrupt chunk or index met while iterating
            self.problems.append(
                f"{self.path}: cannot read {where} ({type(exc).__name__}: {exc}); "
                "replaying what came before"
            )

    def _scan_messages(self, topics: set[str]) -> Iterator[BagMessage]:
        from edgeloc.formats import mcap_scan

        assert self._scan_items is not None
        for item in self._scan_items:
            if not isinstance(item, mcap_scan.Message):
                continue
            channel = self._channels.get(item.channel_id)
            if channel is None:
                self.problems.append(
                    f"{self._scan_file}: a message on channel {item.channel_id}, which no "
                    "channel record declared; replaying what came before"
                )
                return
            if channel.topic not in topics:
                continue
            msgtype = self._schema_of[channel.id]
            try:
                message = self._store.deserialize_cdr(item.data, msgtype)
            except Exception as exc:
                self.problems.append(
                    f"{self._scan_file}: topic {channel.topic} ({msgtype or 'no schema'}): "
                    f"message at log time {item.log_time} ns cannot be decoded ({exc}); "
                    "replaying what came before"
                )
                return
            yield BagMessage(channel.topic, msgtype, item.log_time, message)

    def close(self) -> None:
        if self._reader is not None:
            self._reader.close()
            self._reader = None

    def __enter__(self) -> Bag:
        return self

    def __exit__(self, *_exc: object) -> None:
        self.close()


def _storage_of(path: Path) -> str:
    if path.suffix in (".mcap", ".db3"):
        return "mcap" if path.suffix == ".mcap" else "sqlite3"
    try:
        text = (path / "metadata.yaml").read_text(encoding="utf-8")
    except OSError:
        return ""
    return "mcap" if "storage_identifier: mcap" in text else "sqlite3"


def _store_from_schemas(schemas: Any) -> Any:
    """A typestore with the bag's own ``ros2msg`` definitions over Jazzy's."""
    from rosbags.typesys import get_types_from_msg

    store = _jazzy()
    for schema in schemas:
        if schema.encoding != "ros2msg" or schema.name in store.fielddefs:
            continue
        try:
            store.register(get_types_from_msg(schema.data.decode("utf-8"), schema.name))
        except Exception:  # left unknown: its messages will fail to decode, and say so
            continue
    return store


def open_bag(path: str | Path) -> Bag:
    return Bag(path)


BAG_SUFFIXES = (".bag", ".mcap", ".db3")


def looks_like_bag(path: str | Path) -> bool:
    """A ROS 1 bag, a ROS 2 bag directory or storage file (not a CARMEN log)."""
    p = Path(path)
    return p.is_dir() or p.suffix.lower() in BAG_SUFFIXES


# ----------------------------------------------------------------------------- records


@dataclass(frozen=True, eq=False)
class LaserRecord:
    """One scan: ranges in metres (NaN = no return) at ``angle_min + i·angle_increment``."""

    log_ns: int
    stamp_ns: int
    topic: str
    frame_id: str
    ranges: NDArray[np.float64]
    angle_min: float
    angle_increment: float
    range_min: float
    range_max: float
    time_increment: float = 0.0  # s between beams; the stamp is the first beam's (ROS)

    @property
    def measured_ns(self) -> int:
        """When the scan was measured: its mean beam time (the stamp itself when the
        message gives no beam timing, as edgeloc's own recordings, stamped so)."""
        sweep = self.time_increment * max(len(self.ranges) - 1, 0)
        return self.stamp_ns + round(0.5e9 * sweep) if math.isfinite(sweep) else self.stamp_ns


@dataclass(frozen=True)
class OdomRecord:
    log_ns: int
    stamp_ns: int
    pose: tuple[float, float, float]  # base_link in odom


@dataclass(frozen=True, eq=False)
class ImageRecord:
    """A camera image, decoded on demand (:func:`rgb_pixels`, :func:`depth_pixels`)."""

    log_ns: int
    stamp_ns: int
    topic: str
    frame_id: str
    message: Any


Transform = tuple[str, NDArray[np.float64]]  # parent frame, 4x4 pose of the child in it


def stamp_ns(header: Any) -> int:
    return int(header.stamp.sec) * 1_000_000_000 + int(header.stamp.nanosec)


def frame_name(frame_id: str) -> str:
    return frame_id.lstrip("/")


def yaw_of(q: Any) -> float:
    return math.atan2(2.0 * (q.w * q.z + q.x * q.y), 1.0 - 2.0 * (q.y * q.y + q.z * q.z))


def matrix_of(transform: Any) -> NDArray[np.float64]:
    """4x4 of a ``geometry_msgs/Transform``."""
    q, v = transform.rotation, transform.translation
    x, y, z, w = q.x, q.y, q.z, q.w
    n = math.sqrt(x * x + y * y + z * z + w * w) or 1.0
    x, y, z, w = x / n, y / n, z / n, w / n
    t = np.eye(4)
    t[:3, :3] = [
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ]
    t[:3, 3] = v.x, v.y, v.z
    return t


def laser_record(
    message: Any, topic: str, log_ns: int, layout: ScanLayout | None = None
) -> LaserRecord:
    """A ``sensor_msgs/LaserScan`` as a record; ``layout`` (an edgeloc recording's) puts
    back the float64 values behind the message's float32 fields."""
    ranges = np.asarray(message.ranges, dtype=np.float64)
    ranges = np.where(np.isfinite(ranges), ranges, np.nan)
    angle_min, increment = float(message.angle_min), float(message.angle_increment)
    range_min, range_max = float(message.range_min), float(message.range_max)
    if (
        layout is not None
        and layout.count == len(ranges)
        and _same32(
            (angle_min, increment, range_min, range_max),
            (layout.angle_min, layout.angle_increment, layout.range_min, layout.range_max),
        )
    ):
        angle_min, increment = layout.angle_min, layout.angle_increment
        range_min, range_max = layout.range_min, layout.range_max
        if layout.whole_steps:
            ranges = restore_steps(ranges)
    if len(ranges) and not (math.isfinite(angle_min) and math.isfinite(increment)):
        raise LogFormatError(f"topic {topic}: scan at {log_ns} ns has non-finite angles")
    return LaserRecord(
        log_ns,
        stamp_ns(message.header),
        topic,
        frame_name(message.header.frame_id),
        ranges,
        angle_min,
        increment,
        range_min,
        range_max,
        float(message.time_increment),
    )


def _same32(a: Sequence[float], b: Sequence[float]) -> bool:
    return bool(np.array_equal(np.float32(a), np.float32(b)))


def odom_record(message: Any, log_ns: int) -> OdomRecord:
    p = message.pose.pose
    pose = (float(p.position.x), float(p.position.y), yaw_of(p.orientation))
    return OdomRecord(log_ns, stamp_ns(message.header), pose)


def rgb_pixels(message: Any) -> NDArray[np.uint8]:
    """(H, W, 3) R, G, B of a ``CompressedImage`` (JPEG, PNG) or an ``Image`` (rgb8,
    bgr8, mono8); raises :class:`LogFormatError` for anything else."""
    import cv2

    if hasattr(message, "format"):
        data = np.asarray(message.data, dtype=np.uint8)
        decoded = cv2.imdecode(data, cv2.IMREAD_COLOR) if data.size else None
        if decoded is None:
            raise LogFormatError(f"a compressed image ({message.format!r}) does not decode")
        return cv2.cvtColor(decoded, cv2.COLOR_BGR2RGB)
    pixels = _image_array(message)
    encoding = str(message.encoding).lower()
    if encoding == "rgb8":
        return pixels
    if encoding == "bgr8":
        return np.ascontiguousarray(pixels[..., ::-1])
    if encoding == "mono8":
        return np.repeat(pixels[..., None], 3, axis=2)
    raise LogFormatError(f"image encoding {message.encoding!r} is not rgb8, bgr8 or mono8")


def depth_pixels(message: Any) -> NDArray[Any]:
    """An ``Image``'s depth: 16UC1 as uint16, 32FC1 as float32 metres."""
    encoding = str(message.encoding).upper()
    if encoding not in ("16UC1", "MONO16", "32FC1"):
        raise LogFormatError(f"depth encoding {message.encoding!r} is not 16UC1 or 32FC1")
    return _image_array(message)


_DTYPES = {
    "rgb8": ("u1", 3),
    "bgr8": ("u1", 3),
    "mono8": ("u1", 1),
    "16uc1": ("u2", 1),
    "mono16": ("u2", 1),
    "32fc1": ("f4", 1),
}


def _image_array(message: Any) -> NDArray[Any]:
    encoding = str(message.encoding).lower()
    if encoding not in _DTYPES:
        raise LogFormatError(f"image encoding {message.encoding!r} is not supported")
    kind, channels = _DTYPES[encoding]
    dtype = np.dtype(("<" if not message.is_bigendian else ">") + kind)
    h, w, step = int(message.height), int(message.width), int(message.step)
    row = w * channels * dtype.itemsize
    data = np.asarray(message.data, dtype=np.uint8)
    if step < row or data.size < h * step:
        raise LogFormatError(f"image {w}x{h} {encoding}: {data.size} bytes, step {step}")
    rows = data[: h * step].reshape(h, step)[:, :row]
    out = (
        np.ascontiguousarray(rows).view(dtype).reshape((h, w, channels) if channels > 1 else (h, w))
    )
    return out.astype(dtype.newbyteorder("="), copy=False)


# ----------------------------------------------------------------------------- choosing topics


@dataclass(frozen=True)
class Selection:
    """The topics a replay reads."""

    scans: tuple[str, ...]
    odom: str | None  # nav_msgs/Odometry; None = from /tf
    odom_frames: tuple[str, str]  # (odom, base_link) for odometry from /tf
    rgb: str | None
    depth: str | None

    def topics(self) -> set[str]:
        out = set(self.scans) | {TF_STATIC, CONFIG_TOPIC, LAYOUT_TOPIC, POSE_TOPIC}
        out |= {t for t in (self.odom, self.rgb, self.depth) if t}
        if self.odom is None:
            out.add(TF_TOPIC)
        return out


IMAGE_TYPES = (COMPRESSED_IMAGE, IMAGE)


def select_topics(
    topics: dict[str, str],
    source: str,
    *,
    scan_topics: Sequence[str] = (),
    odom_topic: str | None = None,
    image_topic: str | None = None,
    depth_topic: str | None = None,
    odom_frames: tuple[str, str] = ("odom", "base_link"),
    camera: bool = True,
) -> Selection:
    """The lasers, the odometry and the camera of a bag: those named, else found by type
    (every LaserScan; the Odometry topic, ``/odom`` first, else ``/tf``; the compressed
    RGB images, else an rgb/color Image topic; a depth Image topic, registered first)."""

    def named(topic: str, flag: str, types: Sequence[str]) -> str:
        if topic not in topics:
            have = ", ".join(t for t, m in sorted(topics.items()) if m in types) or "none"
            raise LogFormatError(f"{source}: {flag} {topic}: no such topic (of that type: {have})")
        if topics[topic] not in types:
            raise LogFormatError(
                f"{source}: {flag} {topic}: is {topics[topic]}, not {' or '.join(types)}"
            )
        return topic

    by_type: dict[str, list[str]] = {}
    for topic, msgtype in sorted(topics.items()):
        by_type.setdefault(msgtype, []).append(topic)
    if scan_topics:
        scans = tuple(named(t, "--scan-topic", (LASER_SCAN,)) for t in scan_topics)
    else:
        scans = tuple(by_type.get(LASER_SCAN, ()))
    if not scans:
        raise LogFormatError(f"{source}: no sensor_msgs/LaserScan topic to localize with")
    if odom_topic:
        odom: str | None = named(odom_topic, "--odom-topic", (ODOMETRY,))
    else:
        candidates = by_type.get(ODOMETRY, [])
        odom = ODOM_TOPIC if ODOM_TOPIC in candidates else (candidates[0] if candidates else None)
    if odom is None and TF_TOPIC not in topics:
        raise LogFormatError(f"{source}: no odometry: no nav_msgs/Odometry topic and no /tf")
    rgb = depth = None
    if image_topic:
        rgb = named(image_topic, "--image-topic", IMAGE_TYPES)
    elif camera:
        compressed = by_type.get(COMPRESSED_IMAGE, [])
        raw = [
            t for t in by_type.get(IMAGE, []) if ("rgb" in t or "color" in t) and "depth" not in t
        ]
        rgb = RGB_TOPIC if RGB_TOPIC in compressed else next(iter(compressed + raw), None)
    if depth_topic:
        depth = named(depth_topic, "--depth-topic", (IMAGE,))
    elif camera and rgb is not None:
        images = [t for t in by_type.get(IMAGE, []) if "depth" in t]
        registered = [t for t in images if "registered" in t]
        depth = next(iter(registered + images), None)
    return Selection(scans, odom, odom_frames, rgb, depth)


# ----------------------------------------------------------------------------- the whole bag


@dataclass
class BagData:
    """What a replay needs from a bag, in log-time order per stream."""

    source: str
    storage: str
    topics: dict[str, str]
    selection: Selection
    scans: dict[str, list[LaserRecord]] = field(default_factory=dict)
    odometry: list[OdomRecord] = field(default_factory=list)
    rgb: list[ImageRecord] = field(default_factory=list)
    depth: list[ImageRecord] = field(default_factory=list)
    static: dict[str, Transform] = field(default_factory=dict)  # child -> (parent, T)
    recording: dict[str, Any] | None = None  # an edgeloc recording's /edgeloc/config
    recorded_poses: list[tuple[int, float, float, float]] = field(default_factory=list)
    #: an edgeloc recording's laser mounts as float64 (/tf_static's quaternions round them)
    recorded_mounts: dict[str, tuple[float, float, float]] = field(default_factory=dict)
    problems: list[str] = field(default_factory=list)

    @property
    def start_ns(self) -> int:
        """The loop's time zero: an edgeloc recording's first tick, else the first message."""
        if self.recording and "origin_ns" in self.recording:
            return int(self.recording["origin_ns"])
        firsts = [s[0].log_ns for s in self.scans.values() if s]
        firsts += [self.odometry[0].log_ns] if self.odometry else []
        return min(firsts) if firsts else 0

    @property
    def end_ns(self) -> int:
        lasts = [s[-1].log_ns for s in self.scans.values() if s]
        lasts += [self.odometry[-1].log_ns] if self.odometry else []
        return max(lasts) if lasts else self.start_ns

    def mount(self, frame: str, base: str) -> tuple[float, float, float, bool] | None:
        """``(x, y, yaw, upside_down)`` of ``frame`` in ``base`` from ``/tf_static`` (the
        chain of static transforms up to ``base``), or None when it does not reach it."""
        t, current, seen = np.eye(4), frame_name(frame), set()
        while current != base:
            if current in seen or current not in self.static:
                return None
            seen.add(current)
            parent, step = self.static[current]
            t = step @ t
            current = parent
        x, y = float(t[0, 3]), float(t[1, 3])
        upside_down = bool(t[2, 2] < 0.0)  # z axis pointing down: beams turn the other way
        yaw = math.atan2(t[1, 0], t[0, 0])
        return x, y, yaw, upside_down


def read_bag(
    path: str | Path,
    *,
    scan_topics: Sequence[str] = (),
    odom_topic: str | None = None,
    image_topic: str | None = None,
    depth_topic: str | None = None,
    odom_frames: tuple[str, str] = ("odom", "base_link"),
    camera: bool = True,
    max_seconds: float | None = None,
) -> BagData:
    """Read what a replay needs from the bag at ``path`` (see the module docstring);
    ``max_seconds`` stops after that much of the bag."""
    with open_bag(path) as bag:
        selection = select_topics(
            bag.topics,
            str(path),
            scan_topics=scan_topics,
            odom_topic=odom_topic,
            image_topic=image_topic,
            depth_topic=depth_topic,
            odom_frames=odom_frames,
            camera=camera,
        )
        data = BagData(str(path), bag.storage, dict(bag.topics), selection)
        layouts: dict[str, ScanLayout] = {}
        odom_frame, base_frame = odom_frames
        limit: int | None = None
        first: int | None = None
        for m in bag.messages(selection.topics()):
            if first is None:
                first = m.log_ns
                limit = None if max_seconds is None else first + round(max_seconds * 1e9)
            if limit is not None and m.log_ns > limit:
                break
            try:
                _take(data, m, layouts, odom_frame, base_frame)
            except LogFormatError as exc:
                data.problems.append(f"{path}: topic {m.topic}: {exc}; replaying what came before")
                break
            except Exception as exc:  # a message of the right type with fields out of shape
                data.problems.append(
                    f"{path}: topic {m.topic}: message at log time {m.log_ns} ns: "
                    f"{type(exc).__name__}: {exc}; replaying what came before"
                )
                break
        data.problems = bag.problems + data.problems
    for topic in selection.scans:
        data.scans.setdefault(topic, [])
    if selection.odom is None and not data.odometry and any(data.scans.values()):
        raise LogFormatError(
            f"{path}: {TF_TOPIC} has no {odom_frame} -> {base_frame} transform "
            "(name the frames, or the odometry topic with --odom-topic)"
        )
    return data


def _take(
    data: BagData, m: BagMessage, layouts: dict[str, ScanLayout], odom: str, base: str
) -> None:
    sel = data.selection
    if m.topic in sel.scans:
        record = laser_record(m.message, m.topic, m.log_ns, layouts.get(m.topic))
        data.scans.setdefault(m.topic, []).append(record)
    elif m.topic == sel.odom:
        data.odometry.append(odom_record(m.message, m.log_ns))
    elif m.topic == TF_TOPIC and m.msgtype == TF:
        for tf in m.message.transforms:
            parent, child = frame_name(tf.header.frame_id), frame_name(tf.child_frame_id)
            if parent == odom and child == base:
                t = tf.transform
                pose = (float(t.translation.x), float(t.translation.y), yaw_of(t.rotation))
                data.odometry.append(OdomRecord(m.log_ns, stamp_ns(tf.header), pose))
    elif m.topic == TF_STATIC and m.msgtype == TF:
        for tf in m.message.transforms:
            child = frame_name(tf.child_frame_id)
            data.static[child] = (frame_name(tf.header.frame_id), matrix_of(tf.transform))
    elif m.topic in (sel.rgb, sel.depth):
        images = data.rgb if m.topic == sel.rgb else data.depth
        header = m.message.header
        images.append(
            ImageRecord(m.log_ns, stamp_ns(header), m.topic, frame_name(header.frame_id), m.message)
        )
    elif m.topic == CONFIG_TOPIC and m.msgtype == STRING:
        body = json.loads(m.message.data)
        if isinstance(body, dict) and body.get("format") == FORMAT and data.recording is None:
            data.recording = body
    elif m.topic == LAYOUT_TOPIC and m.msgtype == STRING and data.recording is not None:
        body = json.loads(m.message.data)
        layouts[str(body["topic"])] = ScanLayout.from_dict(body)
        if "mount" in body:
            x, y, yaw = (float(v) for v in body["mount"])
            data.recorded_mounts[str(body["topic"])] = (x, y, yaw)
    elif m.topic == POSE_TOPIC and m.msgtype == POSE_COV:
        p = m.message.pose.pose
        data.recorded_poses.append(
            (m.log_ns, float(p.position.x), float(p.position.y), yaw_of(p.orientation))
        )
