"""atheris harness: bag files (MCAP) as ``edgeloc replay`` reads them (``read_bag``).

Input: the bytes of an MCAP file. Seeds (``fuzz/corpus/rosbag/``): a small bag that rosbags
wrote (a laser, odometry, a mount), the same cut inside its chunk, and one with its summary
cut off; ``python fuzz/fuzz_rosbag.py --seeds`` rewrites them.
"""

from __future__ import annotations

import hashlib
import math
import shutil
import sys
import tempfile
from pathlib import Path

import harness
import properties

CORPUS = Path(__file__).resolve().parent / "corpus" / "rosbag"


def check(data: bytes) -> bool:
    return properties.check_rosbag(data)


def small_bag() -> bytes:
    """An MCAP bag written by rosbags: /tf_static, three LaserScans, three Odometry."""
    import numpy as np
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS2_JAZZY)
    T = store.types

    def header(ns: int, frame: str):
        return T["std_msgs/msg/Header"](T["builtin_interfaces/msg/Time"](ns // 10**9, ns % 10**9),
                                        frame)  # fmt: skip

    def quat(yaw: float):
        return T["geometry_msgs/msg/Quaternion"](0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2))

    v3, z36 = T["geometry_msgs/msg/Vector3"], np.zeros(36)
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "bag"
        with Writer(path, version=9, storage_plugin=StoragePlugin.MCAP) as w:
            tf_c = w.add_connection("/tf_static", "tf2_msgs/msg/TFMessage", typestore=store)
            scan_c = w.add_connection("/scan", "sensor_msgs/msg/LaserScan", typestore=store)
            odom_c = w.add_connection("/odom", "nav_msgs/msg/Odometry", typestore=store)
            mount = T["geometry_msgs/msg/Transform"](v3(0.25, 0.0, 0.0), quat(0.0))
            tf = T["geometry_msgs/msg/TransformStamped"](header(0, "base_link"), "laser", mount)
            w.write(tf_c, 0, store.serialize_cdr(T["tf2_msgs/msg/TFMessage"]([tf]), tf_c.msgtype))
            for k in range(3):
                ns = 10**9 + k * 10**8
                ranges = np.array([1.0, 2.0, math.nan, 3.5], dtype=np.float32) + k
                scan = T["sensor_msgs/msg/LaserScan"](header(ns, "laser"), -0.3, 0.3, 0.2, 0.0,
                                                      0.0, 0.05, 8.0, ranges,
                                                      np.zeros(0, np.float32))  # fmt: skip
                w.write(scan_c, ns, store.serialize_cdr(scan, scan_c.msgtype))
                point = T["geometry_msgs/msg/Point"](0.1 * k, 0.0, 0.0)
                twist = T["geometry_msgs/msg/Twist"](v3(0.0, 0.0, 0.0), v3(0.0, 0.0, 0.0))
                odom = T["nav_msgs/msg/Odometry"](
                    header(ns, "odom"), "base_link",
                    T["geometry_msgs/msg/PoseWithCovariance"](
                        T["geometry_msgs/msg/Pose"](point, quat(0.0)), z36),
                    T["geometry_msgs/msg/TwistWithCovariance"](twist, z36),
                )  # fmt: skip
                w.write(odom_c, ns, store.serialize_cdr(odom, odom_c.msgtype))
        return next(path.glob("*.mcap")).read_bytes()


def seeds() -> list[bytes]:
    import struct

    whole = small_bag()
    at, records = 8, []  # (offset, opcode, end) of the top-level records
    while at + 9 <= len(whole):
        op, length = whole[at], struct.unpack_from("<Q", whole, at + 1)[0]
        records.append((at, op, at + 9 + length))
        at += 9 + length
    chunk_at, _, chunk_end = next(r for r in records if r[1] == 0x06)
    data_end = next(r[0] for r in records if r[1] == 0x0F)
    return [whole, whole[: (chunk_at + chunk_end) // 2], whole[:data_end]]


def write_seeds() -> None:
    shutil.rmtree(CORPUS, ignore_errors=True)
    CORPUS.mkdir(parents=True)
    for seed in seeds():
        (CORPUS / hashlib.sha1(seed).hexdigest()[:16]).write_bytes(seed)


if __name__ == "__main__":
    if sys.argv[1:] == ["--seeds"]:
        write_seeds()
    else:
        harness.run(check, ["edgeloc.formats.rosbag", "edgeloc.formats.mcap_scan"])
