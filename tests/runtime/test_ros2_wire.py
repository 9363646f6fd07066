"""rmw_zenoh's wire format, pure: key expressions, liveliness tokens, QoS, attachment, type
hashes, CDR payloads and the conversions, checked against examples from public material."""

from __future__ import annotations

import math
import struct

import numpy as np
import pytest

pytest.importorskip("rosbags", reason="the ros2 extra (rosbags) is not installed")
pytest.importorskip("xxhash", reason="the ros2 extra (xxhash) is not installed")

from edgeloc.core.map import OccupancyMap
from edgeloc.runtime.ros2 import convert, typestore
from edgeloc.runtime.ros2.attachment import Attachment, endpoint_gid
from edgeloc.runtime.ros2.names import (
    Durability,
    EntityKind,
    History,
    NodeName,
    Qos,
    Reliability,
    dds_type_name,
    fully_qualified,
    name_problem,
    parse_token,
    topic_keyexpr,
)

STRING = "std_msgs/msg/String"
PWCS = "geometry_msgs/msg/PoseWithCovarianceStamped"

# ros2/rmw_zenoh docs/design.md (commit 2feea92b2e423b74ae2a4c0171c56ac851db45af), "Topic and
# Service name mapping to Zenoh key expressions" and "Graph Cache", the demo_nodes_cpp examples:
STRING_HASH = "RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18"
DOC_CHATTER = f"0/chatter/std_msgs::msg::dds_::String_/{STRING_HASH}"
DOC_CHATTER_ROBOT1 = f"0/robot1/chatter/std_msgs::msg::dds_::String_/{STRING_HASH}"
DOC_LISTENER_NODE = "@ros2_lv/2/aac3178e146ba6f1fc6e6a4085e77f21/0/0/NN/%/%/listener"
DOC_LISTENER_SUB = (
    "@ros2_lv/2/aac3178e146ba6f1fc6e6a4085e77f21/0/10/MS/%/%/listener/%chatter/"
    f"std_msgs::msg::dds_::String_/{STRING_HASH}/::,10:,:,:,,"
)
DOC_TALKER_PUB = (
    "@ros2_lv/2/8b20917502ee955ac4476e0266340d5c/0/10/MP/%/%/talker/%chatter/"
    f"std_msgs::msg::dds_::String_/{STRING_HASH}/::,7:,:,:,,"
)
# RosLibRust/roslibrust roslibrust_test/src/ros2.rs (commit 5d98d91fb5f4a2b9df0ad6102ab22e50
# cee065f3), generated from the ROS 2 message definitions: ROS2_HASH of the type.
PWCS_HASH = "RIHS01_26432f9803e43727d3c8f668d1fdb3c630f548af631e2f4e31382371bfea3b6e"


# ----------------------------------------------------------------------------- names


def test_topic_key_expressions_are_the_documented_ones():
    assert topic_keyexpr(0, "/chatter", STRING, STRING_HASH) == DOC_CHATTER
    fq = fully_qualified("/robot1", "chatter")
    assert fq == "/robot1/chatter"
    assert topic_keyexpr(0, fq, STRING, STRING_HASH) == DOC_CHATTER_ROBOT1
    assert fully_qualified("", "amcl_pose") == fully_qualified("/", "amcl_pose") == "/amcl_pose"
    assert fully_qualified("robot1/", "tf") == "/robot1/tf"
    assert fully_qualified("/robot1", "/diagnostics") == "/diagnostics"  # absolute stays
    assert dds_type_name(PWCS) == "geometry_msgs::msg::dds_::PoseWithCovarianceStamped_"


def test_liveliness_tokens_are_the_documented_ones():
    listener = NodeName(2, "aac3178e146ba6f1fc6e6a4085e77f21", 0, "/", "listener")
    assert listener.node_token() == DOC_LISTENER_NODE
    sub = listener.endpoint_token(
        EntityKind.SUBSCRIPTION, 10, "/chatter", STRING, STRING_HASH, Qos(depth=10)
    )
    assert sub == DOC_LISTENER_SUB
    talker = NodeName(2, "8b20917502ee955ac4476e0266340d5c", 0, "", "talker")
    pub = talker.endpoint_token(
        EntityKind.PUBLISHER, 10, "/chatter", STRING, STRING_HASH, Qos(depth=7)
    )
    assert pub == DOC_TALKER_PUB


def test_liveliness_tokens_parse_back():
    node = parse_token(DOC_LISTENER_NODE)
    assert (node.domain_id, node.kind, node.namespace, node.node, node.topic) == (
        2, EntityKind.NODE, "/", "listener", None,
    )  # fmt: skip
    pub = parse_token(DOC_TALKER_PUB)
    assert (pub.kind, pub.entity_id, pub.topic, pub.type_hash) == (
        EntityKind.PUBLISHER, 10, "/chatter", STRING_HASH,
    )  # fmt: skip
    assert pub.dds_type == "std_msgs::msg::dds_::String_" and pub.qos == Qos(depth=7)
    namespaced = NodeName(0, "1f", 0, "/robot1", "edgeloc")
    token = namespaced.endpoint_token(
        EntityKind.PUBLISHER, 3, "/robot1/map", STRING, STRING_HASH, Qos()
    )
    assert "/%/%robot1/edgeloc/%robot1%map/" in token
    assert parse_token(token).namespace == "/robot1"
    assert parse_token(token).topic == "/robot1/map"
    for bad in ("@ros2_lv/0/x", "0/chatter/t/h", DOC_TALKER_PUB.replace("/MP/", "/XX/")):
        with pytest.raises(ValueError):
            parse_token(bad)


def test_qos_compact_form_leaves_rmw_zenoh_defaults_blank():
    # rmw_zenoh qos.cpp defaults: RELIABLE, VOLATILE, KEEP_LAST, depth 42 -> all blank
    assert Qos().keyexpr() == "::,:,:,:,,"
    # nav2 map_server's /map (transient local, depth 1)
    transient = Qos(durability=Durability.TRANSIENT_LOCAL, depth=1)
    assert transient.keyexpr() == ":1:,1:,:,:,,"
    sensor = Qos(reliability=Reliability.BEST_EFFORT, depth=5)
    assert sensor.keyexpr() == "2::,5:,:,:,,"
    keep_all = Qos(Reliability.BEST_EFFORT, Durability.TRANSIENT_LOCAL, History.KEEP_ALL, 10)
    assert keep_all.keyexpr() == "2:1:2,10:,:,:,,"
    for qos in (Qos(), transient, sensor, keep_all):
        assert Qos.parse(qos.keyexpr()) == qos
    with pytest.raises(ValueError):
        Qos.parse("1:2:1,10")  # the pre-1.0 form: no deadline/lifespan/liveliness parts


def test_ros_names_are_checked():
    assert name_problem("edgeloc", "node") is None
    assert name_problem("robot1/arm", "namespace") is None
    for bad in ("9lives", "a b", "a__b", ""):
        assert name_problem(bad, "node")
    assert name_problem("a/b", "node")


# ----------------------------------------------------------------------------- attachment


def test_attachment_layout_is_the_documented_one():
    """rmw_zenoh docs/design.md, "Publishers": 8 bytes sequence number (int64 LE), 8 bytes
    timestamp (ns since the epoch, int64 LE), 1 byte GID length (always 16), 16 bytes GID; the
    same layout as PX4's src/modules/zenoh/rmw_attachment.h (int64, int64, uint8, uint8[16])."""
    gid = bytes(range(16))
    data = Attachment(5, 0x0102030405060708, gid).encode()
    assert len(data) == 33
    assert data.hex() == "0500000000000000080706050403020110" + gid.hex()
    stamp = 1_700_000_000_123_456_789
    assert Attachment(7, stamp, gid).encode() == struct.pack("<qqB", 7, stamp, 16) + gid
    assert Attachment.decode(data) == Attachment(5, 0x0102030405060708, gid)
    with pytest.raises(ValueError, match="33 bytes"):
        Attachment.decode(data[:-1])
    with pytest.raises(ValueError, match="GID length"):
        Attachment.decode(data[:16] + b"\x0f" + gid)
    with pytest.raises(ValueError):
        Attachment(1, 2, b"short").encode()


def test_attachment_is_what_the_zenoh_serializer_writes():
    """rmw_zenoh serializes (int64, int64, std::array<uint8_t, 16>) with zenoh-ext's serializer;
    zenoh-python's z_serialize writes the same format for (Int64, Int64, bytes)."""
    zenoh_ext = pytest.importorskip("zenoh.ext", reason="eclipse-zenoh is not installed")
    gid = bytes(range(100, 116))
    ours = Attachment(-3, 42, gid).encode()
    theirs = zenoh_ext.z_serialize((zenoh_ext.Int64(-3), zenoh_ext.Int64(42), gid)).to_bytes()
    assert ours == theirs


def test_endpoint_gid_is_xxh3_128_of_the_token_low_half_first():
    # XXH3-128 of no bytes is 0x99aa06d3014798d8_6001c324468d497f (xxHash's test vector);
    # rmw_zenoh copies low64 then high64, each in the machine's (little-endian) order.
    assert endpoint_gid("") == bytes.fromhex("7f498d4624c30160d8984701d306aa99")
    assert endpoint_gid(DOC_TALKER_PUB) != endpoint_gid(DOC_LISTENER_SUB)
    assert len(endpoint_gid(DOC_TALKER_PUB)) == 16


# ----------------------------------------------------------------------------- types and CDR


def test_type_hashes_are_jazzys():
    assert typestore.type_hash(STRING) == STRING_HASH
    assert typestore.type_hash(PWCS) == PWCS_HASH
    for msgtype in (
        "tf2_msgs/msg/TFMessage",
        "nav_msgs/msg/OccupancyGrid",
        "diagnostic_msgs/msg/DiagnosticArray",
        "nav2_msgs/msg/ParticleCloud",
    ):
        assert typestore.type_hash(msgtype).startswith("RIHS01_")
        assert len(typestore.type_hash(msgtype)) == len("RIHS01_") + 64


def test_payloads_are_little_endian_cdr_with_the_encapsulation_header():
    message = typestore.msg(STRING)("hello")
    data = typestore.serialize(message)
    # encapsulation CDR_LE (00 01, options 00 00), then the string: length 6 (with NUL)
    assert data == b"\x00\x01\x00\x00" + struct.pack("<I", 6) + b"hello\x00"
    assert typestore.deserialize(data, STRING).data == "hello"


@pytest.mark.parametrize("n", [0, 1, 7])
def test_particle_cloud_bytes_are_what_rosbags_writes(n):
    rng = np.random.default_rng(n)
    poses, weights = rng.normal(size=(n, 3)), rng.random(n)
    ours = typestore.particle_cloud_cdr(12, 345, "map", poses, weights)
    m = typestore.msg
    particles = [
        m("nav2_msgs/msg/Particle")(convert.pose(*p), float(w))
        for p, w in zip(poses, weights, strict=True)
    ]
    header = m("std_msgs/msg/Header")(m("builtin_interfaces/msg/Time")(12, 345), "map")
    reference = typestore.serialize(m("nav2_msgs/msg/ParticleCloud")(header, particles))
    assert ours == reference
    back = typestore.deserialize(ours, "nav2_msgs/msg/ParticleCloud")
    assert len(back.particles) == n
    if n:
        assert math.isclose(convert.yaw_of(back.particles[-1].pose.orientation), poses[-1, 2])


@pytest.mark.parametrize("frame", ["m", "ma", "map", "world", "robot1/map_frame"])
def test_direct_pose_and_tf_bytes_are_what_rosbags_writes(frame):
    cov = np.array([[0.04, 0.01, 0.003], [0.01, 0.09, 0.002], [0.003, 0.002, 0.0025]])
    wall, pose, odom = 1700000123.456789, (1.5, -2.25, -3.0), (0.25, 0.5, 2.5)
    reference = typestore.serialize(convert.pose_with_covariance(frame, wall, pose, cov))
    cov9 = cov.ravel().tolist()
    assert convert.pose_with_covariance_cdr(frame, wall, pose, cov9) == reference
    assert convert.pose_with_covariance_cdr(frame, wall, (0.0, math.inf, 0.0), cov9) is None
    assert convert.pose_with_covariance_cdr(frame, wall, pose, [math.nan] * 9) is None
    frames = convert.Frames(frame, frame + "_odom", "base_link")
    for with_odom in (True, False):
        tf = convert.tf_message(frames, wall, pose, odom, 0.5, with_odom)
        assert convert.tf_cdr(frames, wall, pose, odom, 0.5, with_odom) == typestore.serialize(tf)


# ----------------------------------------------------------------------------- conversions


def test_pose_covariance_is_filled_as_nav2_amcl_fills_it():
    cov = np.array([[0.04, 0.01, 0.003], [0.01, 0.09, 0.002], [0.003, 0.002, 0.0025]])
    message = convert.pose_with_covariance("map", 1700000000.25, (1.0, -2.0, 0.5), cov)
    back = typestore.deserialize(typestore.serialize(message), PWCS)
    assert back.header.frame_id == "map"
    assert (back.header.stamp.sec, back.header.stamp.nanosec) == (1700000000, 250_000_000)
    c = back.pose.covariance.reshape(6, 6)
    assert (c[0, 0], c[0, 1], c[1, 0], c[1, 1], c[5, 5]) == (0.04, 0.01, 0.01, 0.09, 0.0025)
    assert c[0, 5] == c[5, 0] == c[1, 5] == 0.0  # amcl does not carry the x/y-yaw terms
    assert np.count_nonzero(c) == 5
    assert math.isclose(convert.yaw_of(back.pose.pose.orientation), 0.5)
    assert convert.pose_with_covariance("map", 0.0, (math.nan, 0.0, 0.0), cov) is None


def test_map_to_odom_puts_base_link_at_the_estimate():
    base_in_map, base_in_odom = (3.0, 1.0, 1.2), (0.7, -0.4, -0.3)
    map_odom = convert.map_to_odom(base_in_map, base_in_odom)
    assert np.allclose(convert.compose(map_odom, base_in_odom), base_in_map)
    frames = convert.Frames("world", "wheels", "robot")
    tf = convert.tf_message(frames, 100.0, base_in_map, base_in_odom, 1.0, with_odom=True)
    back = typestore.deserialize(typestore.serialize(tf), "tf2_msgs/msg/TFMessage")
    first, second = back.transforms
    assert (first.header.frame_id, first.child_frame_id) == ("world", "wheels")
    assert first.header.stamp.sec == 101  # transform_tolerance ahead
    assert (second.header.frame_id, second.child_frame_id) == ("wheels", "robot")
    assert math.isclose(first.transform.translation.x, map_odom[0])
    alone = convert.tf_message(frames, 100.0, base_in_map, base_in_odom, 0.0, with_odom=False)
    assert len(alone.transforms) == 1


def test_occupancy_grid_keeps_size_resolution_origin_and_row_order():
    cells = np.zeros((3, 4), np.int8)
    cells[0, 1] = 100  # row 0 is the bottom row, as in nav_msgs/OccupancyGrid
    cells[2, 3] = -1
    grid = OccupancyMap(cells, 0.05, (-1.0, 2.0, 0.0))
    message = convert.occupancy_grid("map", 5.0, grid)
    back = typestore.deserialize(typestore.serialize(message), "nav_msgs/msg/OccupancyGrid")
    assert (back.info.width, back.info.height) == (4, 3)
    assert math.isclose(back.info.resolution, 0.05, rel_tol=1e-6)
    assert (back.info.origin.position.x, back.info.origin.position.y) == (-1.0, 2.0)
    assert back.data.tolist() == cells.reshape(-1).tolist()
    assert back.data[1] == 100 and back.data[11] == -1


def test_diagnostics_carry_health_and_counters():
    record = {
        "status": "degraded: urg down",
        "localized": True,
        "pose": [1.0, 2.0, math.pi / 2],
        "overruns": 3,
        "devices": {"sick": "up", "urg": "down"},
        "health": {"urg": {"failures": 4, "error": "no reply"}},
        "counters": {"fixes": 7, "rejections": {"too_far": 2}, "laser_fit": None},
    }
    args = ("edgeloc", 10.25, record, {"last_decision": "fuse"}, {"x": 1, "ignored": {"a": 2}})
    data = typestore.serialize(convert.diagnostics(*args))
    assert convert.diagnostics_cdr(*args) == data  # the direct bytes are rosbags' bytes
    back = typestore.deserialize(data, "diagnostic_msgs/msg/DiagnosticArray")
    by_name = {s.name: s for s in back.status}
    assert set(by_name) == {
        "edgeloc: localization", "edgeloc: sick", "edgeloc: urg", "edgeloc: landmarks",
        "edgeloc: ros2",
    }  # fmt: skip
    loc = by_name["edgeloc: localization"]
    values = {kv.key: kv.value for kv in loc.values}
    assert loc.level == convert.WARN and loc.message == "degraded: urg down"
    assert values["fixes"] == "7" and values["rejections.too_far"] == "2"
    assert values["yaw_deg"] == "90" and values["laser_fit"] == ""
    urg = by_name["edgeloc: urg"]
    assert urg.level == convert.ERROR
    assert {kv.key: kv.value for kv in urg.values} == {
        "state": "down", "failures": "4", "error": "no reply",
    }  # fmt: skip
    assert by_name["edgeloc: sick"].level == convert.OK
    assert by_name["edgeloc: landmarks"].message == "fuse"


def _initial(frame="map", x=1.0, qz=0.0, qw=1.0, cov=None):
    m = typestore.msg
    c = np.zeros(36) if cov is None else cov
    pose = m("geometry_msgs/msg/Pose")(
        m("geometry_msgs/msg/Point")(x, 2.0, 0.0),
        m("geometry_msgs/msg/Quaternion")(0.0, 0.0, qz, qw),
    )
    header = m("std_msgs/msg/Header")(m("builtin_interfaces/msg/Time")(0, 0), frame)
    with_cov = m("geometry_msgs/msg/PoseWithCovariance")(pose, c)
    return typestore.serialize(m(PWCS)(header, with_cov))


def test_initial_pose_is_taken_as_nav2_amcl_takes_it():
    # RViz's "2D Pose Estimate" sends 0.25, 0.25 and 0.0685 on the diagonal
    cov = np.zeros(36)
    cov[[0, 7, 35]] = 0.25, 0.25, 0.06853891909122467
    cov[[1, 6]] = 0.01
    yaw = 0.8
    pose, c3 = convert.initial_pose(
        _initial(qz=math.sin(yaw / 2), qw=math.cos(yaw / 2), cov=cov), "map"
    )
    assert np.allclose(pose, (1.0, 2.0, yaw))
    assert np.allclose(c3, [[0.25, 0.01, 0], [0.01, 0.25, 0], [0, 0, 0.06853891909122467]])
    assert convert.initial_pose(_initial(frame="/map"), "map")[0][0] == 1.0


@pytest.mark.parametrize(
    ("payload", "reason"),
    [
        (b"\x00\x01\x00\x00\x05", "undecodable"),
        (b"", "undecodable"),
        (_initial(frame="odom"), "wrong_frame"),
        (_initial(x=math.nan), "not_finite"),
        (_initial(cov=np.full(36, math.inf)), "not_finite"),
        (_initial(qz=0.0, qw=0.0), "invalid"),
    ],
)
def test_bad_initial_poses_are_ignored_with_their_reason(payload, reason):
    with pytest.raises(convert.IgnoredPose) as caught:
        convert.initial_pose(payload, "map")
    assert caught.value.reason == reason


# ----------------------------------------------------------------------------- [ros2]


def test_ros2_section_is_off_by_default_and_checks_names():
    from edgeloc.errors import ConfigError
    from edgeloc.runtime import config

    cfg = config.defaults()
    assert cfg.ros2.enabled is False and cfg.ros2.connect == ("tcp/localhost:7447",)
    for section, problem in (
        ({"node_name": "my node"}, "node_name"),
        ({"namespace": "/robot 1"}, "namespace"),
        ({"map_frame": "/map"}, "map_frame"),
        ({"odom_frame": "map"}, "base_frame"),
        ({"domain_id": 300}, "domain_id"),
    ):
        with pytest.raises(ConfigError, match=problem):
            config.load(None, environ={}, system_path=None, overrides={"ros2": section})
    ok = config.load(None, environ={}, system_path=None, overrides={"ros2": {"namespace": "r1/"}})
    assert ok.ros2.namespace == "r1/"


# ----------------------------------------------------------------------------- direct CDR writers
# The node writes the periodic messages from precomputed layouts (struct formats per frame id,
# zero fields as pad bytes); each must be byte for byte what rosbags writes.

FRAMES_WITH_NAMESPACES = ["map", "robot1/map", "/robot1/map", "a", "ab", "abc", "ÿ_map", ""]


@pytest.mark.parametrize("frame", FRAMES_WITH_NAMESPACES)
@pytest.mark.parametrize(
    "xyyaw",
    [(0.0, 0.0, 0.0), (-0.0, 1e-300, -math.pi), (1e6, -1e6, 7.5), (1.5, -2.25, -0.0)],
)
def test_planar_pose_bytes_are_what_rosbags_writes(frame, xyyaw):
    cov = np.array([[0.04, -0.01, 0.003], [-0.01, 0.09, 0.002], [0.003, 0.002, 1e-12]])
    for wall in (0.0, 1.0, 1700000123.999999999, 2**31 - 1.5):
        reference = typestore.serialize(convert.pose_with_covariance(frame, wall, xyyaw, cov))
        ours = convert.pose_with_covariance_cdr(frame, wall, xyyaw, cov.ravel().tolist())
        assert ours == reference
        sec, nanosec = convert.stamp(wall)
        six = convert.covariance_6x6(cov)
        assert typestore.pose_with_covariance_cdr(sec, nanosec, frame, *xyyaw, six) == reference


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_no_pose_bytes_with_nan_or_infinity_anywhere(bad):
    pose, cov9 = [1.0, 2.0, 0.5], [0.1, 0.0, 0.0, 0.0, 0.1, 0.0, 0.0, 0.0, 0.1]
    for i in range(3):
        xyyaw = list(pose)
        xyyaw[i] = bad
        assert convert.pose_with_covariance_cdr("map", 5.0, xyyaw, cov9) is None
    for i in (0, 1, 3, 4, 8):  # the terms amcl's 6x6 carries
        c = list(cov9)
        c[i] = bad
        assert convert.pose_with_covariance_cdr("map", 5.0, pose, c) is None
    c = list(cov9)
    c[2] = bad  # x-yaw: not carried (amcl leaves it zero), so not looked at either
    assert convert.pose_with_covariance_cdr("map", 5.0, pose, c) is not None


@pytest.mark.parametrize(
    "frames",
    [
        convert.Frames(),
        convert.Frames("robot1/map", "robot1/odom", "robot1/base_link"),
        convert.Frames("m", "od", "b"),
        convert.Frames("world", "wheels_odometry_frame", "r"),
    ],
)
def test_tf_bytes_are_what_rosbags_writes(frames):
    for wall, tolerance in ((1700000000.5, 1.0), (3.25, 0.0), (0.999999999, 0.1)):
        for pose, odom in (((1.0, -2.0, 3.0), (0.5, 0.25, -3.0)), ((0.0,) * 3, (0.0,) * 3)):
            for with_odom in (True, False):
                args = (frames, wall, pose, odom, tolerance, with_odom)
                reference = typestore.serialize(convert.tf_message(*args))
                assert convert.tf_cdr(*args) == reference


def test_tf_bytes_of_any_number_of_transforms():
    m = typestore.msg
    names = ["map", "odom", "base_link", "laser_front", "l", "camera_rgb_optical_frame"]
    for count in range(5):
        planar = [
            (100 + i, 999_999_999 - i, names[i], names[i + 1], 0.5 * i, -1.5 * i, 0.3 * i - 1)
            for i in range(count)
        ]
        reference = m("tf2_msgs/msg/TFMessage")(
            [
                m("geometry_msgs/msg/TransformStamped")(
                    m("std_msgs/msg/Header")(m("builtin_interfaces/msg/Time")(s, ns), parent),
                    child,
                    m("geometry_msgs/msg/Transform")(
                        m("geometry_msgs/msg/Vector3")(x, y, 0.0), convert.quaternion(yaw)
                    ),
                )
                for s, ns, parent, child, x, y, yaw in planar
            ]
        )
        assert typestore.tf_cdr(planar) == typestore.serialize(reference)


@pytest.mark.parametrize("frame", FRAMES_WITH_NAMESPACES)
@pytest.mark.parametrize("n", [0, 1, 2, 500])
def test_particle_cloud_bytes_with_nan_and_namespaced_frames(frame, n):
    rng = np.random.default_rng(n)
    poses, weights = rng.normal(size=(n, 3)), rng.random(n)
    if n:
        poses[0, 0], weights[-1] = math.nan, math.inf  # written as they are, like rosbags
    m = typestore.msg
    particles = [
        m("nav2_msgs/msg/Particle")(convert.pose(*p), float(w))
        for p, w in zip(poses, weights, strict=True)
    ]
    header = m("std_msgs/msg/Header")(m("builtin_interfaces/msg/Time")(7, 8), frame)
    reference = typestore.serialize(m("nav2_msgs/msg/ParticleCloud")(header, particles))
    assert typestore.particle_cloud_cdr(7, 8, frame, poses, weights) == reference


def _diagnostic_array(sec, nanosec, frame, statuses):
    m = typestore.msg
    kv, status = m("diagnostic_msgs/msg/KeyValue"), m("diagnostic_msgs/msg/DiagnosticStatus")
    header = m("std_msgs/msg/Header")(m("builtin_interfaces/msg/Time")(sec, nanosec), frame)
    return m("diagnostic_msgs/msg/DiagnosticArray")(
        header,
        [status(lv, name, text, hw, [kv(k, v) for k, v in values])
         for lv, name, text, hw, values in statuses],
    )  # fmt: skip


@pytest.mark.parametrize(
    "statuses",
    [
        [],
        [(0, "", "", "", [])],
        [(2, "a", "bc", "def", [("", ""), ("k", "nan"), ("key", "inf, -inf, nan")])],
        [(1, "robot1/edgeloc: sick", "stale", "sick", [("e", "ümlaut → ok")]) for _ in range(3)],
        [(0, "with\x00nul", "x", "y", [("k\x00", "v")]), (1, "z", "", "w", [("a", "b")])],
    ],
)
def test_diagnostics_bytes_are_what_rosbags_writes(statuses):
    for frame in ("", "map", "robot1/base"):
        reference = typestore.serialize(_diagnostic_array(12, 34, frame, statuses))
        assert typestore.diagnostic_array_cdr(12, 34, frame, statuses) == reference


def test_diagnostics_of_a_record_with_nan_and_nested_counters():
    record = {
        "status": "lost",
        "localized": False,
        "pose": [math.nan, 0.0, math.nan],
        "overruns": None,
        "devices": {"sick": "opening"},
        "health": {"sick": {"error": "timeout", "rates": (1.5, math.nan, 2)}},
        "counters": {"a": {"b": {"c": np.float64(0.25)}}, "flag": True, "n": np.int64(3)},
    }
    args = ("edgeloc", 0.5, record, {"last_decision": ""}, {"routers": 0, "errors": 0})
    assert convert.diagnostics_cdr(*args) == typestore.serialize(convert.diagnostics(*args))
    values = dict(convert.diagnostic_statuses(*args[:1], *args[2:])[0][4])
    assert values["x_m"] == "nan" and values["a.b.c"] == "0.25" and values["n"] == "3"
    assert values["flag"] == "true" and values["overruns"] == ""


def test_attachment_encode_without_an_object_is_the_same_bytes():
    from edgeloc.runtime.ros2 import attachment

    gid = bytes(range(16))
    for seq, stamp in ((1, 0), (2**63 - 1, -1), (7, 1_700_000_000_123_456_789)):
        assert attachment.encode(seq, stamp, gid) == Attachment(seq, stamp, gid).encode()
