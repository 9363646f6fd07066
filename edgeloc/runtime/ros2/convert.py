"""What the loop knows, as ROS 2 messages (and ``/initialpose`` back as a pose request).

Pure. Each message has its rosbags object (the reference, and what tests decode against) and,
for those sent periodically, its CDR bytes written directly (``*_cdr``: what the node
sends; equal bytes, tested). The conventions are nav2 amcl's (Jazzy,
``nav2_amcl/src/amcl_node.cpp``): the 6x6 pose covariance carries x/y and yaw/yaw of our
3x3 (the x-yaw and y-yaw terms are left zero, as amcl leaves them); ``map → odom`` is the
pose composed with the inverse of the odometry, stamped ``transform_tolerance`` ahead; an
initial pose is taken in the map frame only (a leading ``/`` ignored), its covariance from
the xx, xy, yx, yy and yaw-yaw entries.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from edgeloc.runtime.ros2 import typestore
from edgeloc.runtime.ros2.typestore import deserialize, msg

# diagnostic_msgs/DiagnosticStatus levels
OK, WARN, ERROR = 0, 1, 2


@dataclass(frozen=True)
class Frames:
    map: str = "map"
    odom: str = "odom"
    base: str = "base_link"


def stamp(wall: float) -> tuple[int, int]:
    """``(sec, nanosec)`` of seconds since the epoch."""
    sec = math.floor(wall)
    return sec, min(round((wall - sec) * 1e9), 999_999_999)  # wall * 1e9 would lose the ns


def ros_time(wall: float) -> Any:
    """``builtin_interfaces/Time`` of seconds since the epoch."""
    return msg("builtin_interfaces/msg/Time")(*stamp(wall))


def header(frame_id: str, wall: float) -> Any:
    return msg("std_msgs/msg/Header")(ros_time(wall), frame_id)


def header_ns(frame_id: str, stamp_ns: int) -> Any:
    """``std_msgs/Header`` stamped to the nanosecond (a float of seconds since the epoch
    holds only about 0.2 µs)."""
    sec, nanosec = divmod(int(stamp_ns), 1_000_000_000)
    return msg("std_msgs/msg/Header")(msg("builtin_interfaces/msg/Time")(sec, nanosec), frame_id)


def quaternion(yaw: float) -> Any:
    return msg("geometry_msgs/msg/Quaternion")(0.0, 0.0, math.sin(0.5 * yaw), math.cos(0.5 * yaw))


def yaw_of(q: Any) -> float:
    """Heading of a quaternion (its rotation about z once roll and pitch are removed)."""
    return math.atan2(2.0 * (q.w * q.z + q.x * q.y), 1.0 - 2.0 * (q.y * q.y + q.z * q.z))


def pose(x: float, y: float, yaw: float) -> Any:
    point = msg("geometry_msgs/msg/Point")(float(x), float(y), 0.0)
    return msg("geometry_msgs/msg/Pose")(point, quaternion(float(yaw)))


def covariance_6x6(cov: NDArray[np.float64]) -> NDArray[np.float64]:
    """Row-major 6x6 over x, y, z, roll, pitch, yaw filled as nav2 amcl fills it."""
    c = np.asarray(cov, dtype=np.float64).reshape(3, 3)
    out = np.zeros(36)
    out[[0, 1, 6, 7]] = c[0, 0], c[0, 1], c[1, 0], c[1, 1]
    out[35] = c[2, 2]
    return out


def pose_with_covariance(
    frame_id: str, wall: float, xyyaw: Sequence[float], cov: NDArray[np.float64]
) -> Any | None:
    """``geometry_msgs/PoseWithCovarianceStamped``, or None when anything is not finite
    (amcl publishes no pose with NaN in it either)."""
    covariance = covariance_6x6(cov)
    if not (np.isfinite(covariance).all() and all(math.isfinite(v) for v in xyyaw)):
        return None
    with_cov = msg("geometry_msgs/msg/PoseWithCovariance")(pose(*xyyaw), covariance)
    return msg("geometry_msgs/msg/PoseWithCovarianceStamped")(header(frame_id, wall), with_cov)


def pose_with_covariance_cdr(
    frame_id: str, wall: float, xyyaw: Sequence[float], cov9: Sequence[float]
) -> bytes | None:
    """The CDR bytes of :func:`pose_with_covariance`, written directly from floats: ``cov9``
    is the 3x3 covariance row by row (``cov.ravel().tolist()``)."""
    x, y, yaw = xyyaw
    c00, c01, _, c10, c11, _, _, _, c22 = cov9
    if not all(map(math.isfinite, (x, y, yaw, c00, c01, c10, c11, c22))):
        return None
    sec, nanosec = stamp(wall)
    return typestore.planar_pose_with_covariance_cdr(
        sec, nanosec, frame_id, x, y, yaw, (c00, c01, c10, c11, c22)
    )


def compose(a: Sequence[float], b: Sequence[float]) -> tuple[float, float, float]:
    """``a ⊕ b`` of two planar poses."""
    c, s = math.cos(a[2]), math.sin(a[2])
    yaw = math.remainder(a[2] + b[2], math.tau)
    return a[0] + c * b[0] - s * b[1], a[1] + s * b[0] + c * b[1], yaw


def inverse(a: Sequence[float]) -> tuple[float, float, float]:
    c, s = math.cos(a[2]), math.sin(a[2])
    return -c * a[0] - s * a[1], s * a[0] - c * a[1], -a[2]


def map_to_odom(base_in_map: Sequence[float], base_in_odom: Sequence[float]) -> tuple[float, ...]:
    """The odom frame in the map frame: what ``map → odom`` must be for ``map → odom →
    base_link`` to put base_link at the estimate."""
    return compose(base_in_map, inverse(base_in_odom))


Planar = tuple[int, int, str, str, float, float, float]  # sec, nanosec, parent, child, x, y, yaw


def planar_transforms(
    frames: Frames,
    wall: float,
    base_in_map: Sequence[float],
    base_in_odom: Sequence[float],
    tolerance_s: float,
    with_odom: bool,
) -> list[Planar]:
    """``map → odom`` (stamped ``tolerance_s`` ahead, as amcl's ``transform_tolerance``),
    and ``odom → base_link`` from the odometry with ``with_odom``."""
    x, y, yaw = map_to_odom(base_in_map, base_in_odom)
    found = [(*stamp(wall + tolerance_s), frames.map, frames.odom, x, y, yaw)]
    if with_odom:
        ox, oy, oyaw = (float(v) for v in base_in_odom[:3])
        found.append((*stamp(wall), frames.odom, frames.base, ox, oy, oyaw))
    return found


def tf_message(
    frames: Frames,
    wall: float,
    base_in_map: Sequence[float],
    base_in_odom: Sequence[float],
    tolerance_s: float,
    with_odom: bool,
) -> Any:
    """``tf2_msgs/TFMessage`` of :func:`planar_transforms`."""
    found = []
    for sec, nanosec, parent, child, x, y, yaw in planar_transforms(
        frames, wall, base_in_map, base_in_odom, tolerance_s, with_odom
    ):
        head = msg("std_msgs/msg/Header")(msg("builtin_interfaces/msg/Time")(sec, nanosec), parent)
        vector = msg("geometry_msgs/msg/Vector3")(x, y, 0.0)
        moved = msg("geometry_msgs/msg/Transform")(vector, quaternion(yaw))
        found.append(msg("geometry_msgs/msg/TransformStamped")(head, child, moved))
    return msg("tf2_msgs/msg/TFMessage")(found)


def tf_cdr(
    frames: Frames,
    wall: float,
    base_in_map: Sequence[float],
    base_in_odom: Sequence[float],
    tolerance_s: float,
    with_odom: bool,
) -> bytes:
    """The CDR bytes of :func:`tf_message`, written directly."""
    return typestore.tf_cdr(
        planar_transforms(frames, wall, base_in_map, base_in_odom, tolerance_s, with_odom)
    )


def occupancy_grid(frame_id: str, wall: float, grid: Any) -> Any:
    """``nav_msgs/OccupancyGrid`` of an :class:`~edgeloc.core.map.OccupancyMap` (its row 0 is
    already the bottom row, as the message wants)."""
    cells = np.ascontiguousarray(grid.occupancy, dtype=np.int8)
    height, width = cells.shape
    info = msg("nav_msgs/msg/MapMetaData")(
        ros_time(wall), float(grid.resolution), width, height, pose(*grid.origin)
    )
    return msg("nav_msgs/msg/OccupancyGrid")(header(frame_id, wall), info, cells.reshape(-1))


# ----------------------------------------------------------------------------- sensors


def laser_scan(
    frame_id: str,
    stamp_ns: int,
    ranges: NDArray[np.float64],
    angle_min: float,
    angle_increment: float,
    range_min: float,
    range_max: float,
) -> Any:
    """``sensor_msgs/LaserScan`` of one scan (ranges in metres; NaN = no return, as REP-117
    allows for a missing measurement). The message's fields are float32."""
    r = np.asarray(ranges, dtype=np.float32)
    angle_max = angle_min + angle_increment * max(len(r) - 1, 0)
    return msg("sensor_msgs/msg/LaserScan")(
        header_ns(frame_id, stamp_ns),
        float(angle_min),
        float(angle_max),
        float(angle_increment),
        0.0,
        0.0,
        float(range_min),
        float(range_max),
        r,
        np.zeros(0, dtype=np.float32),
    )


def odometry(frames: Frames, stamp_ns: int, base_in_odom: Sequence[float]) -> Any:
    """``nav_msgs/Odometry``: base_link in odom (no twist, covariances zero: the base reports
    neither)."""
    x, y, yaw = (float(v) for v in base_in_odom[:3])
    with_cov = msg("geometry_msgs/msg/PoseWithCovariance")(pose(x, y, yaw), np.zeros(36))
    vector = msg("geometry_msgs/msg/Vector3")
    twist = msg("geometry_msgs/msg/Twist")(vector(0.0, 0.0, 0.0), vector(0.0, 0.0, 0.0))
    twist_cov = msg("geometry_msgs/msg/TwistWithCovariance")(twist, np.zeros(36))
    head = header_ns(frames.odom, stamp_ns)
    return msg("nav_msgs/msg/Odometry")(head, frames.base, with_cov, twist_cov)


def quaternion_of_matrix(rotation: Any) -> tuple[float, float, float, float]:
    """``(x, y, z, w)`` of a 3x3 rotation matrix (Shepperd's method, w >= 0)."""
    m = np.asarray(rotation, dtype=np.float64).reshape(3, 3)
    trace = float(np.trace(m))
    if trace > 0.0:
        s = 2.0 * math.sqrt(1.0 + trace)
        w, x = 0.25 * s, (m[2, 1] - m[1, 2]) / s
        y, z = (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s
    elif m[0, 0] > m[1, 1] and m[0, 0] > m[2, 2]:
        s = 2.0 * math.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2])
        w, x = (m[2, 1] - m[1, 2]) / s, 0.25 * s
        y, z = (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s
    elif m[1, 1] > m[2, 2]:
        s = 2.0 * math.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2])
        w, x = (m[0, 2] - m[2, 0]) / s, (m[0, 1] + m[1, 0]) / s
        y, z = 0.25 * s, (m[1, 2] + m[2, 1]) / s
    else:
        s = 2.0 * math.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1])
        w, x = (m[1, 0] - m[0, 1]) / s, (m[0, 2] + m[2, 0]) / s
        y, z = (m[1, 2] + m[2, 1]) / s, 0.25 * s
    if w < 0.0:
        x, y, z, w = -x, -y, -z, -w
    return float(x), float(y), float(z), float(w)


def static_transforms(stamp_ns: int, transforms: Sequence[tuple[str, str, Any]]) -> Any:
    """``tf2_msgs/TFMessage`` for ``/tf_static`` of ``(parent, child, T)`` with ``T`` the
    4x4 pose of ``child`` in ``parent``."""
    found = []
    for parent, child, matrix in transforms:
        t = np.asarray(matrix, dtype=np.float64).reshape(4, 4)
        vector = msg("geometry_msgs/msg/Vector3")(*(float(v) for v in t[:3, 3]))
        rotation = msg("geometry_msgs/msg/Quaternion")(*quaternion_of_matrix(t[:3, :3]))
        moved = msg("geometry_msgs/msg/Transform")(vector, rotation)
        head = header_ns(parent, stamp_ns)
        found.append(msg("geometry_msgs/msg/TransformStamped")(head, child, moved))
    return msg("tf2_msgs/msg/TFMessage")(found)


def compressed_image(frame_id: str, stamp_ns: int, fmt: str, data: bytes) -> Any:
    """``sensor_msgs/CompressedImage`` of already encoded bytes; ``fmt`` as
    compressed_image_transport writes it (``"rgb8; jpeg compressed bgr8"``)."""
    payload = np.frombuffer(data, dtype=np.uint8)
    return msg("sensor_msgs/msg/CompressedImage")(header_ns(frame_id, stamp_ns), fmt, payload)


def image(frame_id: str, stamp_ns: int, pixels: NDArray[Any], encoding: str) -> Any:
    """``sensor_msgs/Image`` of a 2-D (or H x W x C) array, little endian, rows packed."""
    a = np.ascontiguousarray(pixels)
    if a.dtype.byteorder == ">":
        a = a.astype(a.dtype.newbyteorder("<"))
    height, width = a.shape[:2]
    step = a.strides[0]
    data = a.view(np.uint8).reshape(-1)
    return msg("sensor_msgs/msg/Image")(
        header_ns(frame_id, stamp_ns), height, width, encoding, 0, step, data
    )


def text(data: str) -> Any:
    """``std_msgs/String``."""
    return msg("std_msgs/msg/String")(data)


# ----------------------------------------------------------------------------- diagnostics


def _text(value: Any) -> str:
    if value is None:
        return ""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return f"{value:.6g}"
    return str(value)


def key_values(values: Mapping[str, Any], prefix: str = "") -> list[tuple[str, str]]:
    """``(key, value)`` texts of a mapping, nested mappings as ``outer.inner``."""
    out: list[tuple[str, str]] = []
    for k, v in values.items():
        kind = type(v)  # the common exact types first: this runs for every diagnostics sample
        if kind is str:
            out.append((f"{prefix}{k}", v))
        elif kind is int:
            out.append((f"{prefix}{k}", str(v)))
        elif kind is float:
            out.append((f"{prefix}{k}", f"{v:.6g}"))
        elif kind is dict or isinstance(v, Mapping):
            out += key_values(v, f"{prefix}{k}.")
        elif isinstance(v, list | tuple):
            out.append((f"{prefix}{k}", ", ".join(_text(x) for x in v)))
        else:
            out.append((f"{prefix}{k}", _text(v)))
    return out


LOCALIZATION_LEVELS = {"ok": OK, "degraded": WARN, "stale": ERROR, "lost": ERROR}
DEVICE_LEVELS = {"up": OK, "disabled": OK, "opening": WARN, "stale": WARN, "down": ERROR}

Status = tuple[int, str, str, str, list[tuple[str, str]]]  # level, name, message, hw id, values


def diagnostic_statuses(
    node_name: str,
    record: Mapping[str, Any],
    landmarks: Mapping[str, Any],
    interface: Mapping[str, Any],
    interface_label: tuple[str, str] = ("ros2", "rmw_zenoh"),
) -> list[Status]:
    """The statuses of one status record: ``<node>: localization`` (summary, pose and every
    counter), ``<node>: <device>`` for each device (state, health counters, last error),
    ``<node>: landmarks`` (the last fusion decision and counts per decision) and
    ``<node>: ros2`` (this interface's own counters; ``interface_label`` renames it, e.g.
    ``("record", "bag")`` for the recorder's)."""
    summary = str(record.get("status", ""))
    level = LOCALIZATION_LEVELS.get(summary.partition(":")[0], WARN)
    if level == OK and "only" in summary:  # "ok (landmarks + odometry only)"
        level = WARN
    x, y, yaw = record.get("pose", (math.nan,) * 3)
    localization = {
        "localized": record.get("localized"),
        "x_m": x,
        "y_m": y,
        "yaw_deg": math.degrees(yaw),
        "overruns": record.get("overruns"),
        **dict(record.get("counters", {})),
    }
    statuses = [(level, f"{node_name}: localization", summary, node_name, key_values(localization))]
    health = record.get("health", {})
    for device, state in record.get("devices", {}).items():
        values = key_values({"state": state, **dict(health.get(device, {}))})
        level = DEVICE_LEVELS.get(state, WARN)
        statuses.append((level, f"{node_name}: {device}", str(state), device, values))
    decision = str(landmarks.get("last_decision") or "")
    statuses.append((OK, f"{node_name}: landmarks", decision, node_name, key_values(landmarks)))
    interface_values = key_values(interface)
    name, message = interface_label
    statuses.append((OK, f"{node_name}: {name}", message, node_name, interface_values))
    return statuses


def diagnostics(
    node_name: str,
    wall: float,
    record: Mapping[str, Any],
    landmarks: Mapping[str, Any],
    interface: Mapping[str, Any],
) -> Any:
    """``diagnostic_msgs/DiagnosticArray`` of :func:`diagnostic_statuses`."""
    kv, status = msg("diagnostic_msgs/msg/KeyValue"), msg("diagnostic_msgs/msg/DiagnosticStatus")
    statuses = [
        status(level, name, text, hardware_id, [kv(k, v) for k, v in values])
        for level, name, text, hardware_id, values in diagnostic_statuses(
            node_name, record, landmarks, interface
        )
    ]
    return msg("diagnostic_msgs/msg/DiagnosticArray")(header("", wall), statuses)


def diagnostics_cdr(
    node_name: str,
    wall: float,
    record: Mapping[str, Any],
    landmarks: Mapping[str, Any],
    interface: Mapping[str, Any],
    interface_label: tuple[str, str] = ("ros2", "rmw_zenoh"),
) -> bytes:
    """The CDR bytes of :func:`diagnostics`, written directly."""
    statuses = diagnostic_statuses(node_name, record, landmarks, interface, interface_label)
    return typestore.diagnostic_array_cdr(*stamp(wall), "", statuses)


# ----------------------------------------------------------------------------- /initialpose


class IgnoredPose(ValueError):
    """An ``/initialpose`` sample that must not move the robot; ``reason`` is its counter."""

    def __init__(self, reason: str, detail: str) -> None:
        super().__init__(f"{reason}: {detail}")
        self.reason = reason
        self.detail = detail


REASONS = ("undecodable", "wrong_frame", "not_finite", "invalid")


def initial_pose(
    payload: bytes, map_frame: str
) -> tuple[tuple[float, float, float], NDArray[np.float64]]:
    """``(x, y, yaw)`` and the 3x3 covariance asked for by an ``/initialpose`` payload;
    raises :class:`IgnoredPose` (undecodable, wrong_frame, not_finite, invalid)."""
    try:
        request = deserialize(payload, "geometry_msgs/msg/PoseWithCovarianceStamped")
        frame = str(request.header.frame_id)
        p, q = request.pose.pose.position, request.pose.pose.orientation
        c = np.asarray(request.pose.covariance, dtype=np.float64).reshape(36)
        values = [float(v) for v in (p.x, p.y, q.x, q.y, q.z, q.w)]
    except Exception as exc:  # rosbags raises whatever the bytes make it raise
        raise IgnoredPose("undecodable", f"{type(exc).__name__}: {exc}") from exc
    if frame.lstrip("/") != map_frame:
        raise IgnoredPose("wrong_frame", f"frame {frame!r}, expected {map_frame!r}")
    cov = np.array([[c[0], c[1], 0.0], [c[6], c[7], 0.0], [0.0, 0.0, c[35]]])
    if not (all(math.isfinite(v) for v in values) and np.isfinite(cov).all()):
        raise IgnoredPose("not_finite", "NaN or infinity in the pose or its covariance")
    if math.hypot(*values[2:]) < 1e-9:
        raise IgnoredPose("invalid", "zero orientation quaternion")
    return (values[0], values[1], yaw_of(q)), cov
