"""Reading bags for replay: ROS 1, ROS 2 sqlite3 and MCAP, written by rosbags itself; topics
by type or by name; odometry from Odometry or /tf; bad input named and cut where it fails."""

from __future__ import annotations

import math
import struct
import zlib
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("rosbags")
from rosbags.rosbag1 import Writer as Writer1
from rosbags.rosbag2 import StoragePlugin
from rosbags.rosbag2 import Writer as Writer2
from rosbags.typesys import Stores, get_typestore

from edgeloc.errors import LogFormatError
from edgeloc.formats import mcap_scan, rosbag

T0 = 1_600_000_000 * 10**9


def _stamp(T, ns: int):
    return T["builtin_interfaces/msg/Time"](ns // 10**9, ns % 10**9)


def _header(T, ns: int, frame: str, ros1: bool):
    if ros1:
        return T["std_msgs/msg/Header"](0, _stamp(T, ns), frame)
    return T["std_msgs/msg/Header"](_stamp(T, ns), frame)


def _quat(T, yaw: float):
    return T["geometry_msgs/msg/Quaternion"](0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2))


def _messages(T, ros1: bool, n: int = 5, *, odom_from_tf: bool = False, extra: bool = True):
    """``(topic, type, log ns, message)``: a laser, odometry, a static mount, a custom type."""
    out = []
    v3 = T["geometry_msgs/msg/Vector3"]
    mount = T["geometry_msgs/msg/TransformStamped"](
        _header(T, T0, "base_link", ros1),
        "laser",
        T["geometry_msgs/msg/Transform"](v3(0.3, 0.1, 0.0), _quat(T, math.pi)),
    )
    out.append(("/tf_static", "tf2_msgs/msg/TFMessage", T0, T["tf2_msgs/msg/TFMessage"]([mount])))
    for k in range(n):
        ns = T0 + k * 100_000_000
        ranges = np.full(11, 2.0 + k, dtype=np.float32)
        ranges[3] = np.inf
        scan = T["sensor_msgs/msg/LaserScan"](
            _header(T, ns, "laser", ros1), -0.5, 0.5, 0.1, 0.0, 0.0, 0.05, 10.0, ranges,
            np.zeros(0, np.float32),
        )  # fmt: skip
        out.append(("/front/scan", "sensor_msgs/msg/LaserScan", ns, scan))
        pose = T["geometry_msgs/msg/Pose"](T["geometry_msgs/msg/Point"](0.1 * k, 0.0, 0.0),
                                           _quat(T, 0.05 * k))  # fmt: skip
        if odom_from_tf:
            moved = T["geometry_msgs/msg/Transform"](v3(0.1 * k, 0.0, 0.0), _quat(T, 0.05 * k))
            tf = T["geometry_msgs/msg/TransformStamped"](_header(T, ns, "odom", ros1),
                                                         "base_link", moved)  # fmt: skip
            out.append(("/tf", "tf2_msgs/msg/TFMessage", ns, T["tf2_msgs/msg/TFMessage"]([tf])))
        else:
            z = np.zeros(36)
            twist = T["geometry_msgs/msg/Twist"](v3(0.0, 0.0, 0.0), v3(0.0, 0.0, 0.0))
            odom = T["nav_msgs/msg/Odometry"](
                _header(T, ns, "odom", ros1), "base_link",
                T["geometry_msgs/msg/PoseWithCovariance"](pose, z),
                T["geometry_msgs/msg/TwistWithCovariance"](twist, z),
            )  # fmt: skip
            out.append(("/wheel/odom", "nav_msgs/msg/Odometry", ns, odom))
        if extra:  # a topic of a type the replay does not use
            out.append(("/battery", "sensor_msgs/msg/BatteryState", ns, None))
    return out


def write_ros2(path: Path, storage: StoragePlugin, **kw) -> Path:
    store = get_typestore(Stores.ROS2_JAZZY)
    T = store.types
    with Writer2(path, version=9, storage_plugin=storage) as w:
        conns: dict[str, object] = {}
        for topic, msgtype, ns, message in _messages(T, False, **kw):
            if message is None:
                continue
            if topic not in conns:
                conns[topic] = w.add_connection(topic, msgtype, typestore=store)
            w.write(conns[topic], ns, store.serialize_cdr(message, msgtype))
    return path


def write_ros1(path: Path, **kw) -> Path:
    from rosbags.typesys import get_types_from_msg

    store = get_typestore(Stores.ROS1_NOETIC)
    tf = "geometry_msgs/TransformStamped[] transforms"
    store.register(get_types_from_msg(tf, "tf2_msgs/msg/TFMessage"))
    T = store.types
    with Writer1(path) as w:
        conns: dict[str, object] = {}
        for topic, msgtype, ns, message in _messages(T, True, **kw):
            if message is None:
                continue
            if topic not in conns:
                conns[topic] = w.add_connection(topic, msgtype, typestore=store)
            w.write(conns[topic], ns, store.serialize_ros1(message, msgtype))
    return path


@pytest.fixture(params=["rosbag1", "sqlite3", "mcap"])
def any_bag(request, tmp_path) -> Path:
    if request.param == "rosbag1":
        return write_ros1(tmp_path / "run.bag")
    plugin = StoragePlugin.SQLITE3 if request.param == "sqlite3" else StoragePlugin.MCAP
    return write_ros2(tmp_path / "run", plugin)


def test_every_kind_of_bag_reads_into_the_same_records(any_bag):
    data = rosbag.read_bag(any_bag)
    sel = data.selection
    assert sel.scans == ("/front/scan",) and sel.odom == "/wheel/odom"
    assert sel.rgb is None and data.problems == [] and data.recording is None
    scans = data.scans["/front/scan"]
    assert len(scans) == 5 and [s.stamp_ns for s in scans] == [s.log_ns for s in scans]
    assert scans[0].frame_id == "laser" and scans[0].range_max == 10.0
    assert np.isnan(scans[2].ranges[3]) and scans[2].ranges[0] == 4.0  # +inf: no return
    assert scans[0].angle_min == pytest.approx(-0.5) and scans[0].range_min == pytest.approx(0.05)
    assert [o.pose[0] for o in data.odometry] == pytest.approx([0.0, 0.1, 0.2, 0.3, 0.4])
    assert data.odometry[4].pose[2] == pytest.approx(0.2)
    x, y, yaw, upside_down = data.mount("laser", "base_link")
    assert (x, y, abs(yaw), upside_down) == pytest.approx((0.3, 0.1, math.pi, False))
    assert data.start_ns == T0 and data.end_ns == T0 + 400_000_000


def test_a_bare_mcap_or_db3_file_reads_too(tmp_path):
    bag = write_ros2(tmp_path / "run", StoragePlugin.MCAP)
    (mcap,) = bag.glob("*.mcap")
    assert len(rosbag.read_bag(mcap).scans["/front/scan"]) == 5
    (bag / "metadata.yaml").unlink()  # the directory of a bag whose writer never closed
    assert len(rosbag.read_bag(bag).scans["/front/scan"]) == 5


def test_odometry_from_tf_when_there_is_no_odometry_topic(tmp_path):
    bag = write_ros2(tmp_path / "run", StoragePlugin.MCAP, odom_from_tf=True)
    data = rosbag.read_bag(bag)
    assert data.selection.odom is None
    assert [o.pose[0] for o in data.odometry] == pytest.approx([0.0, 0.1, 0.2, 0.3, 0.4])
    with pytest.raises(LogFormatError, match=r"/tf has no odom -> base_footprint transform"):
        rosbag.read_bag(bag, odom_frames=("odom", "base_footprint"))


def test_named_topics_override_the_choice_by_type_and_bad_names_are_errors(tmp_path):
    bag = write_ros2(tmp_path / "run", StoragePlugin.SQLITE3)
    data = rosbag.read_bag(bag, scan_topics=["/front/scan"], odom_topic="/wheel/odom")
    assert data.selection.scans == ("/front/scan",)
    with pytest.raises(
        LogFormatError, match=r"--scan-topic /scan: no such topic \(of that type: /front/scan\)"
    ):
        rosbag.read_bag(bag, scan_topics=["/scan"])
    with pytest.raises(
        LogFormatError, match=r"--odom-topic /front/scan: is sensor_msgs/msg/LaserScan"
    ):
        rosbag.read_bag(bag, odom_topic="/front/scan")
    topics = {"/front/scan": rosbag.LASER_SCAN}
    with pytest.raises(LogFormatError, match="no odometry"):
        rosbag.select_topics(topics, "x.bag")
    with pytest.raises(LogFormatError, match="no sensor_msgs/LaserScan topic"):
        rosbag.select_topics({"/odom": rosbag.ODOMETRY}, "x.bag")


def test_camera_topics_are_found_by_type():
    topics = {
        "/scan": rosbag.LASER_SCAN,
        "/odom": rosbag.ODOMETRY,
        "/camera/color/image_raw": rosbag.IMAGE,
        "/camera/depth/image_rect_raw": rosbag.IMAGE,
        "/camera/aligned_depth_to_color/image_raw": rosbag.IMAGE,
        "/camera/depth_registered/image_raw": rosbag.IMAGE,
    }
    sel = rosbag.select_topics(topics, "x")
    assert (sel.rgb, sel.depth) == ("/camera/color/image_raw", "/camera/depth_registered/image_raw")
    assert rosbag.select_topics(topics, "x", camera=False).rgb is None


def test_an_undecodable_message_ends_the_reading_there_naming_its_topic(tmp_path):
    store = get_typestore(Stores.ROS2_JAZZY)
    bag = tmp_path / "bad"
    with Writer2(bag, version=9, storage_plugin=StoragePlugin.MCAP) as w:
        conns: dict[str, object] = {}
        for topic, msgtype, ns, message in _messages(store.types, False, n=6, extra=False):
            if topic not in conns:
                conns[topic] = w.add_connection(topic, msgtype, typestore=store)
            data = store.serialize_cdr(message, msgtype)
            if topic == "/front/scan" and ns == T0 + 300_000_000:
                data = data[:40]  # cut inside the ranges
            w.write(conns[topic], ns, data)
    data = rosbag.read_bag(bag)
    (problem,) = data.problems
    assert "topic /front/scan (sensor_msgs/msg/LaserScan)" in problem
    assert f"log time {T0 + 300_000_000} ns cannot be decoded" in problem
    assert len(data.scans["/front/scan"]) == 3  # everything before it


def test_missing_bags_and_non_bags_are_clear_errors(tmp_path):
    with pytest.raises(LogFormatError, match="no such bag"):
        rosbag.read_bag(tmp_path / "nothing.mcap")
    (tmp_path / "empty").mkdir()
    with pytest.raises(LogFormatError, match="not a bag"):
        rosbag.read_bag(tmp_path / "empty")
    (tmp_path / "junk.bag").write_bytes(b"#ROSBAG V2.0\n" + b"\x00" * 20)
    with pytest.raises(LogFormatError, match=r"junk\.bag: cannot read the bag"):
        rosbag.read_bag(tmp_path / "junk.bag")


# ----------------------------------------------------------------------------- cut MCAP files


def _records(path: Path) -> list[tuple[int, int, int]]:
    """(offset, opcode, length) of the top-level records."""
    data = path.read_bytes()
    out, i = [], 8
    while i + 9 <= len(data):
        op, length = data[i], struct.unpack_from("<Q", data, i + 1)[0]
        out.append((i, op, length))
        if op == mcap_scan.OP_FOOTER:
            break
        i += 9 + length
    return out


def test_mcap_scan_reads_a_whole_file_like_rosbags(tmp_path):
    bag = write_ros2(tmp_path / "run", StoragePlugin.MCAP, n=3)
    (mcap,) = bag.glob("*.mcap")
    scan = mcap_scan.Scan(mcap)
    items = list(scan)
    assert scan.problem is None and scan.complete and scan.chunks == 1
    topics = {i.topic for i in items if isinstance(i, mcap_scan.Channel)}
    assert topics == {"/tf_static", "/front/scan", "/wheel/odom"}
    assert sum(isinstance(i, mcap_scan.Message) for i in items) == 7


def test_a_corrupt_chunk_is_named_with_its_offset(tmp_path):
    bag = write_ros2(tmp_path / "run", StoragePlugin.MCAP, n=3)
    (mcap,) = bag.glob("*.mcap")
    (chunk_at, _, _), *_ = [r for r in _records(mcap) if r[1] == mcap_scan.OP_CHUNK]
    data = bytearray(mcap.read_bytes())
    # a CRC over the records, then one of the record bytes changed
    body_at = chunk_at + 9
    size = struct.unpack_from("<Q", data, body_at + 16)[0]
    clen = struct.unpack_from("<I", data, body_at + 28)[0]
    records_at = body_at + 32 + clen + 8
    struct.pack_into(
        "<I", data, body_at + 24, zlib.crc32(bytes(data[records_at : records_at + size]))
    )
    data[records_at + size - 3] ^= 0xFF
    mcap.write_bytes(bytes(data))
    (bag / "metadata.yaml").unlink()
    scan = mcap_scan.Scan(mcap)
    assert list(scan) == []
    assert scan.problem == f"{mcap}: chunk record at offset {chunk_at}: CRC mismatch: " \
        "the chunk's bytes changed after it was written"  # fmt: skip
    mcap.write_bytes(bytes(data[: chunk_at + 9 + 60]))  # and then the power went
    with pytest.raises(LogFormatError, match="no sensor_msgs/LaserScan"):
        rosbag.read_bag(mcap)  # nothing usable before the bad chunk


def test_mcap_scan_stops_at_a_cut_record_and_at_garbage(tmp_path):
    path = tmp_path / "x.mcap"
    path.write_bytes(b"not mcap")
    scan = mcap_scan.Scan(path)
    assert list(scan) == [] and "not an MCAP file" in scan.problem
    path.write_bytes(mcap_scan.MAGIC + b"\x06" + struct.pack("<Q", 1 << 40))
    assert list(scan) == [] and "implausible length" in scan.problem
    path.write_bytes(mcap_scan.MAGIC + b"\x03" + struct.pack("<Q", 5) + b"\x01\x00\xff\xff")
    assert list(scan) == [] and "schema record at offset 8: cut short: 4 of 5 bytes" in scan.problem


# ----------------------------------------------------------------------------- conversions


def test_images_decode_to_rgb_and_depth_arrays():
    import cv2

    T = get_typestore(Stores.ROS2_JAZZY).types
    head = _header(T, T0, "cam", False)
    rgb = np.zeros((4, 6, 3), dtype=np.uint8)
    rgb[..., 0] = 200  # red
    _, png = cv2.imencode(".png", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
    compressed = T["sensor_msgs/msg/CompressedImage"](head, "png", np.frombuffer(png, np.uint8))
    np.testing.assert_array_equal(rosbag.rgb_pixels(compressed), rgb)
    bgr = T["sensor_msgs/msg/Image"](head, 4, 6, "bgr8", 0, 20, np.zeros(80, np.uint8))
    bgr.data[:18] = np.tile([0, 0, 200], 6)
    assert tuple(rosbag.rgb_pixels(bgr)[0, 0]) == (200, 0, 0)  # padded rows (step 20)
    depth = np.arange(24, dtype=">u2").reshape(4, 6)
    big = T["sensor_msgs/msg/Image"](
        head, 4, 6, "16UC1", 1, 12, np.frombuffer(depth.tobytes(), np.uint8)
    )
    np.testing.assert_array_equal(rosbag.depth_pixels(big), depth.astype(np.uint16))
    with pytest.raises(LogFormatError, match="'yuv422' is not supported"):
        rosbag.rgb_pixels(
            T["sensor_msgs/msg/Image"](head, 1, 1, "yuv422", 0, 2, np.zeros(2, np.uint8))
        )
    with pytest.raises(LogFormatError, match="does not decode"):
        rosbag.rgb_pixels(T["sensor_msgs/msg/CompressedImage"](head, "jpeg", np.ones(9, np.uint8)))
    short = T["sensor_msgs/msg/Image"](head, 4, 6, "16UC1", 0, 12, np.zeros(10, np.uint8))
    with pytest.raises(LogFormatError, match="10 bytes"):
        rosbag.depth_pixels(short)


def test_depth_is_recorded_losslessly_in_16uc1():
    raw = np.array([[0, 700, 2047]], dtype=np.uint16)
    assert rosbag.depth_image(raw, False)[:2] == (rosbag.DEPTH_RAW_TOPIC, rosbag.DEPTH_FRAME)
    metres = np.array([[np.nan, 0.7004, 4.0]], dtype=np.float32)
    topic, frame, mm = rosbag.depth_image(metres, True)
    assert (topic, frame) == (rosbag.DEPTH_REGISTERED_TOPIC, rosbag.RGB_FRAME)
    np.testing.assert_array_equal(mm, [[0, 700, 4000]])


def test_whole_millimetres_survive_float32():
    r = np.array([0.001, 1.234, 8.183, 80.99, np.nan])
    assert rosbag.whole_steps(r)
    np.testing.assert_array_equal(rosbag.restore_steps(r.astype(np.float32).astype(float)), r)
    assert not rosbag.whole_steps(np.array([1.2345]))
