"""The ROS 2 message types on the wire: definitions, RIHS01 type hashes, CDR bytes.

rosbags' ROS 2 Jazzy typestore (pure Python) holds the standard messages; nav2_msgs' particle
cloud is added from its ``.msg`` definitions (navigation2, ``nav2_msgs/msg``). Type hashes are
REP-2011's RIHS01 as rosbags computes them from the definitions. Payloads are CDR, little
endian, with their 4-byte encapsulation header (``00 01 00 00``), as rmw_zenoh's type support
writes them. The messages sent periodically are also written straight from numbers
(:func:`planar_pose_with_covariance_cdr`, :func:`tf_cdr`, :func:`particle_cloud_cdr`,
:func:`diagnostic_array_cdr`): building rosbags' objects costs several times the CPU (one
object per particle for the cloud), more than the interface's budget. The fixed layouts are
one ``struct`` format each, made once per frame id (the always-zero fields are pad bytes).
Their bytes are the ones rosbags writes for the same messages (tested).
"""

from __future__ import annotations

import functools
import math
import struct
from typing import Any

import numpy as np
from numpy.typing import NDArray
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

DISTRIBUTION = "jazzy"

NAV2_MSGS = {
    "nav2_msgs/msg/Particle": "geometry_msgs/Pose pose\nfloat64 weight\n",
    "nav2_msgs/msg/ParticleCloud": "std_msgs/Header header\nParticle[] particles\n",
}

CDR_LE_HEADER = b"\x00\x01\x00\x00"


@functools.cache
def typestore() -> Any:
    """rosbags' Jazzy typestore with nav2_msgs' particle cloud registered."""
    store = get_typestore(Stores.ROS2_JAZZY)
    found: dict[str, Any] = {}
    for msgtype, definition in NAV2_MSGS.items():
        found |= get_types_from_msg(definition, msgtype)
    store.register(found)
    return store


def msg(msgtype: str) -> Any:
    """The message class of ``msgtype`` (``"geometry_msgs/msg/Pose"``)."""
    return typestore().types[msgtype]


@functools.cache
def type_hash(msgtype: str) -> str:
    """``RIHS01_<sha256 hex>`` of ``msgtype`` (REP-2011)."""
    return str(typestore().hash_rihs01(msgtype))


def serialize(message: Any) -> bytes:
    """CDR bytes (little endian, encapsulation header first) of a rosbags message."""
    return bytes(typestore().serialize_cdr(message, message.__msgtype__))


def deserialize(data: bytes, msgtype: str) -> Any:
    """The message back from its CDR bytes (rosbags raises on malformed data)."""
    return typestore().deserialize_cdr(data, msgtype)


def _string_fields(offset: int, text: str) -> tuple[int, str, bytes]:
    """A CDR string at ``offset`` (counted from the end of the encapsulation header): the
    offset after it, its struct format (alignment, length, bytes with the NUL) and bytes."""
    data = text.encode() + b"\x00"
    pad = -offset % 4
    return offset + pad + 4 + len(data), f"{pad}xI{len(data)}s", data


def _pad(offset: int, size: int) -> tuple[int, str]:
    pad = -offset % size
    return offset + pad, f"{pad}x"


# Planar poses as CDR writes them: z, roll and pitch parts are zero bytes (+0.0) in the
# format, so only x, y, the quaternion's z and w (and the covariance's five non-zero terms
# of nav2 amcl's 6x6) are packed.
_PLANAR_POSE = "dd24xdd"  # position x, y, z; orientation x, y, z, w
_AMCL_COVARIANCE = "dd32xdd216xd"  # [0], [1], [6], [7], [35] of the row-major 6x6


@functools.lru_cache(maxsize=64)
def _pose_with_covariance_layout(frame_id: str) -> tuple[struct.Struct, bytes]:
    """``PoseWithCovarianceStamped`` in ``frame_id``: encapsulation, stamp, frame id, then
    the planar pose and amcl's covariance terms 8-aligned."""
    offset, string, frame = _string_fields(8, frame_id)
    offset, pad = _pad(offset, 8)
    fmt = f"<4siI{string}{pad}{_PLANAR_POSE}{_AMCL_COVARIANCE}"
    return struct.Struct(fmt), frame


def planar_pose_with_covariance_cdr(
    sec: int,
    nanosec: int,
    frame_id: str,
    x: float,
    y: float,
    yaw: float,
    cov: tuple[float, float, float, float, float],
) -> bytes:
    """``geometry_msgs/msg/PoseWithCovarianceStamped`` of a planar pose whose 6x6 covariance
    is zero but for ``cov`` = xx, xy, yx, yy, yaw-yaw (nav2 amcl's)."""
    layout, frame = _pose_with_covariance_layout(frame_id)
    half = 0.5 * yaw
    return layout.pack(
        CDR_LE_HEADER, sec, nanosec, len(frame), frame, x, y, math.sin(half), math.cos(half), *cov
    )


def pose_with_covariance_cdr(
    sec: int, nanosec: int, frame_id: str, x: float, y: float, yaw: float, covariance: Any
) -> bytes:
    """``geometry_msgs/msg/PoseWithCovarianceStamped`` of a planar pose and the row-major
    6x6 ``covariance`` (36 values)."""
    out = _header_cdr(sec, nanosec, frame_id)
    _align(out, 8)
    half = 0.5 * yaw
    out += _POSE_COV.pack(x, y, 0.0, 0.0, 0.0, math.sin(half), math.cos(half), *covariance)
    return bytes(out)


@functools.lru_cache(maxsize=64)
def _tf_layout(pairs: tuple[tuple[str, str], ...]) -> tuple[struct.Struct, tuple[Any, ...]]:
    """``TFMessage`` of planar transforms between ``pairs`` of (parent, child) frames: the
    struct and, per transform, its constant fields (the frame ids' lengths and bytes)."""
    fmt, offset, constants = ["<4sI"], 4, []
    for parent, child in pairs:
        offset, pad = _pad(offset, 4)
        offset += 8  # stamp
        offset, parent_fmt, parent_bytes = _string_fields(offset, parent)
        offset, child_fmt, child_bytes = _string_fields(offset, child)
        offset, pad8 = _pad(offset, 8)
        offset += 56  # translation 3, rotation 4
        fmt.append(f"{pad}iI{parent_fmt}{child_fmt}{pad8}dd8x16xdd")
        constants.append((len(parent_bytes), parent_bytes, len(child_bytes), child_bytes))
    return struct.Struct("".join(fmt)), tuple(constants)


def tf_cdr(transforms: Any) -> bytes:
    """``tf2_msgs/msg/TFMessage`` of ``(sec, nanosec, parent, child, x, y, yaw)`` planar
    transforms."""
    layout, constants = _tf_layout(tuple((t[2], t[3]) for t in transforms))
    values: list[Any] = [CDR_LE_HEADER, len(transforms)]
    for (sec, nanosec, _, _, x, y, yaw), (n_parent, parent, n_child, child) in zip(
        transforms, constants, strict=True
    ):
        half = 0.5 * yaw
        values += (sec, nanosec, n_parent, parent, n_child, child, x, y)
        values += (math.sin(half), math.cos(half))
    return layout.pack(*values)


_U32 = tuple(struct.Struct(f"<{pad}xI") for pad in range(4))  # by the padding before it


def diagnostic_array_cdr(sec: int, nanosec: int, frame_id: str, statuses: Any) -> bytes:
    """``diagnostic_msgs/msg/DiagnosticArray`` of ``(level, name, message, hardware_id,
    [(key, value), ...])`` statuses."""
    texts = [frame_id]
    for _, name, message, hardware_id, values in statuses:
        texts += (name, message, hardware_id)
        for key_value in values:
            texts += key_value
    joined = "\x00".join(texts)
    if joined.count("\x00") != len(texts) - 1:  # a NUL inside a text: one by one
        encoded = iter([t.encode() for t in texts])
    else:  # one encode for them all (a sample carries a hundred short texts)
        encoded = iter(joined.encode().split(b"\x00"))
    parts = [CDR_LE_HEADER, _STAMP.pack(sec, nanosec)]
    append, u32 = parts.append, _U32
    offset = 8  # from the end of the encapsulation header

    def strings(count: int) -> None:
        nonlocal offset
        for _ in range(count):
            data = next(encoded)
            pad = -offset % 4
            append(u32[pad].pack(len(data) + 1))
            append(data)
            append(b"\x00")
            offset += pad + 5 + len(data)

    def length(n: int) -> None:
        nonlocal offset
        pad = -offset % 4
        append(u32[pad].pack(n))
        offset += pad + 4

    strings(1)
    length(len(statuses))
    for level, _, _, _, values in statuses:
        append(bytes((level,)))
        offset += 1
        strings(3)
        length(len(values))
        strings(2 * len(values))
    return b"".join(parts)


_STAMP = struct.Struct("<iI")


def _header_cdr(sec: int, nanosec: int, frame_id: str) -> bytearray:
    """Encapsulation + ``std_msgs/Header``: CDR aligns each primitive to its size, counted
    from the end of the encapsulation header."""
    frame = frame_id.encode() + b"\x00"
    out = bytearray(CDR_LE_HEADER)
    out += struct.pack("<iII", sec, nanosec, len(frame))
    out += frame
    return out


def _align(out: bytearray, size: int) -> None:
    out += b"\x00" * (-(len(out) - len(CDR_LE_HEADER)) % size)


_POSE_COV = struct.Struct("<43d")  # position 3, orientation 4, covariance 36


def particle_cloud_cdr(
    sec: int, nanosec: int, frame_id: str, poses: NDArray[np.float64], weights: NDArray[np.float64]
) -> bytes:
    """``nav2_msgs/msg/ParticleCloud`` of ``poses`` ``(N, 3)`` x, y, yaw in ``frame_id``
    and their ``weights``: each particle is its pose (position, orientation quaternion) and
    weight, eight float64."""
    poses = np.asarray(poses, dtype=np.float64).reshape(-1, 3)
    n = len(poses)
    half = 0.5 * poses[:, 2]
    particles = np.zeros((n, 8), dtype="<f8")
    particles[:, 0] = poses[:, 0]
    particles[:, 1] = poses[:, 1]
    particles[:, 5] = np.sin(half)
    particles[:, 6] = np.cos(half)
    particles[:, 7] = np.asarray(weights, dtype=np.float64).reshape(n)
    out = _header_cdr(sec, nanosec, frame_id)
    _align(out, 4)
    out += struct.pack("<I", n)
    if n:
        _align(out, 8)
        out += particles.tobytes()
    return bytes(out)
