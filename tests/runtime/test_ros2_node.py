"""The ROS 2 node over real Zenoh sessions on loopback: a router (as rmw_zenohd) on a free port,
the node, and a second session that plays the rest of the ROS 2 graph and decodes everything
with rosbags. Then ``edgeloc sim --ros2`` end to end."""

from __future__ import annotations

import json
import math
import socket
import threading
import time
from collections import defaultdict
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import replace
from types import SimpleNamespace
from typing import Any

import numpy as np
import pytest

pytest.importorskip("zenoh", reason="the ros2 extra (eclipse-zenoh) is not installed")
pytest.importorskip("rosbags", reason="the ros2 extra (rosbags) is not installed")
pytest.importorskip("xxhash", reason="the ros2 extra (xxhash) is not installed")

import zenoh
from zenoh import ext

from edgeloc.core.map import OccupancyMap
from edgeloc.core.robot_fix import RobotFix
from edgeloc.runtime.messages import FrameSample
from edgeloc.runtime.ros2 import convert, typestore
from edgeloc.runtime.ros2.attachment import Attachment, endpoint_gid
from edgeloc.runtime.ros2.names import Durability, EntityKind, parse_token
from edgeloc.runtime.ros2.node import INITIALPOSE, PUBLICATIONS, Mailbox, Ros2Node
from edgeloc.runtime.ros2.settings import Ros2Settings
from edgeloc.runtime.telemetry import PoseRequests, TickView, VisionEvent

# Zenoh keeps a process-wide async runtime (threads, eventfds) after its sessions close; each
# test checks instead that the node's own thread is gone.
pytestmark = pytest.mark.leaks_ok

PWCS = "geometry_msgs/msg/PoseWithCovarianceStamped"


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def zconf(mode: str, listen: list[str], connect: list[str] = ()) -> Any:  # type: ignore[assignment]
    conf = zenoh.Config()
    for path, value in (
        ("mode", mode),
        ("listen/endpoints", listen),
        ("connect/endpoints", list(connect)),
        ("scouting/multicast/enabled", False),
        ("timestamping/enabled", True),
    ):
        conf.insert_json5(path, json.dumps(value))
    return conf


@contextmanager
def router(port: int) -> Iterator[Any]:
    """A Zenoh router on ``port``, as ``ros2 run rmw_zenoh_cpp rmw_zenohd`` is on 7447."""
    session = zenoh.open(zconf("router", [f"tcp/127.0.0.1:{port}"]))
    try:
        yield session
    finally:
        session.close()


@contextmanager
def peer(port: int) -> Iterator[Any]:
    """Another member of the ROS 2 graph: a peer connected to the router."""
    session = zenoh.open(zconf("peer", ["tcp/127.0.0.1:0"], [f"tcp/127.0.0.1:{port}"]))
    try:
        yield session
    finally:
        session.close()


def settings(port: int, **over: Any) -> Ros2Settings:
    return replace(
        Ros2Settings(),
        enabled=True,
        connect=(f"tcp/127.0.0.1:{port}",),
        listen=("tcp/127.0.0.1:0",),
        **over,
    )


GRID = OccupancyMap(np.arange(12, dtype=np.int8).reshape(3, 4) * 9 - 1, 0.05, (-1.0, 2.0, 0.0))
RECORD = {
    "status": "ok",
    "localized": True,
    "pose": [1.0, 2.0, 0.5],
    "overruns": 0,
    "devices": {"sick": "up", "base": "up"},
    "health": {"sick": {"failures": 2}},
    "counters": {"fixes": 1, "pose_resets": 0},
}


def tick(
    t: float,
    pose: tuple[float, float, float] = (1.0, 2.0, 0.5),
    odom: tuple[float, float, float] | None = (0.4, 0.1, 0.2),
    vision: tuple[VisionEvent, ...] = (),
    particles: int = 50,
) -> TickView:
    rng = np.random.default_rng(int(t * 10))
    cloud = np.asarray(pose) + rng.normal(0.0, 0.05, (particles, 3))
    return TickView(
        t=t,
        wall=time.time(),
        pose=np.array(pose),
        covariance=np.array([[0.04, 0.01, 0.003], [0.01, 0.09, 0.002], [0.003, 0.002, 0.0025]]),
        odom=None if odom is None else np.array(odom),
        scans=(),
        vision=vision,
        record=RECORD,
        particles=lambda: (cloud, np.full(particles, 1.0 / particles)),
    )


def fix_event(t: float, decision: str) -> VisionEvent:
    fix = RobotFix(np.array([1.1, 2.1, 0.45]), np.diag([0.01, 0.01, 0.001]), ("A",), 0.0, 0.0, 0.0)
    frame = FrameSample(t, np.zeros((1, 1, 3), np.uint8), np.zeros((1, 1), np.uint16))
    return VisionEvent(frame, SimpleNamespace(fix=fix), decision)


class Collector:
    """Every sample on the domain, by topic, as (payload, attachment) bytes; subscribed as a
    TRANSIENT_LOCAL rmw_zenoh subscription is (history from late-detected publishers)."""

    def __init__(self, session: Any, domain: int = 0) -> None:
        self.samples: dict[str, list[tuple[bytes, bytes | None]]] = defaultdict(list)
        self.lock = threading.Lock()
        self.sub = ext.declare_advanced_subscriber(
            session,
            f"{domain}/**",
            self._on,
            history=ext.HistoryConfig(detect_late_publishers=True, max_samples=1),
            subscriber_detection=True,
        )

    def _on(self, sample: Any) -> None:
        topic = str(sample.key_expr).split("/")[-3]
        attachment = sample.attachment.to_bytes() if sample.attachment is not None else None
        with self.lock:
            self.samples[topic].append((sample.payload.to_bytes(), attachment))

    def decoded(self, topic: str) -> list[Any]:
        with self.lock:
            got = list(self.samples[topic])
        return [typestore.deserialize(p, PUBLICATIONS[topic].msgtype) for p, _ in got]

    def close(self) -> None:
        self.sub.undeclare()


def wait_for(condition: Callable[[], bool], timeout: float = 10.0, feed: Any = None) -> None:
    deadline = time.monotonic() + timeout
    t = 100.0
    while not condition():
        assert time.monotonic() < deadline, "timed out"
        if feed is not None:
            t += 0.1
            feed.observe(tick(t))
        time.sleep(0.02)


@contextmanager
def running(node: Ros2Node) -> Iterator[Ros2Node]:
    try:
        yield node
    finally:
        node.close()
        assert not node._thread.is_alive()


# ----------------------------------------------------------------------------- the topics


def test_every_topic_decodes_into_the_right_type_and_values():
    port = free_port()
    requests = PoseRequests()
    with router(port), peer(port) as graph:
        collector = Collector(graph)
        with running(Ros2Node(settings(port), GRID, requests)) as node:
            assert node.ready.wait(10.0), node.failure
            wait_for(lambda: collector.samples["map"], 10.0)  # the cache answers history
            before = time.time()
            for i in range(12):  # 10 Hz ticks: pose every tick, particles at 2 Hz
                events = (fix_event(i * 0.1 - 0.05, "fuse"),) if i == 3 else ()
                node.observe(tick(i * 0.1, vision=events))
                time.sleep(0.1)
            wait_for(lambda: len(collector.samples["amcl_pose"]) >= 12, 5.0)
            wait_for(lambda: collector.samples["diagnostics"] and collector.samples["tf"], 5.0)
        collector.close()

    poses = collector.decoded("amcl_pose")
    assert len(poses) == 12
    p = poses[-1]
    assert p.header.frame_id == "map" and p.header.stamp.sec >= int(before)
    assert (p.pose.pose.position.x, p.pose.pose.position.y) == (1.0, 2.0)
    assert math.isclose(convert.yaw_of(p.pose.pose.orientation), 0.5)
    c = p.pose.covariance.reshape(6, 6)  # row-major over x, y, z, roll, pitch, yaw
    assert (c[0, 0], c[0, 1], c[1, 1], c[5, 5]) == (0.04, 0.01, 0.09, 0.0025)

    tf = collector.decoded("tf")[-1]
    map_odom, odom_base = tf.transforms
    assert (map_odom.header.frame_id, map_odom.child_frame_id) == ("map", "odom")
    assert (odom_base.header.frame_id, odom_base.child_frame_id) == ("odom", "base_link")
    expected = convert.map_to_odom((1.0, 2.0, 0.5), (0.4, 0.1, 0.2))
    assert math.isclose(map_odom.transform.translation.x, expected[0])
    stamp = map_odom.header.stamp.sec + map_odom.header.stamp.nanosec * 1e-9
    assert stamp - (p.header.stamp.sec + p.header.stamp.nanosec * 1e-9) == pytest.approx(1.0)

    clouds = collector.decoded("particle_cloud")
    assert 2 <= len(clouds) <= 3  # 1.2 s of ticks at 2 Hz
    assert clouds[-1].header.frame_id == "map" and len(clouds[-1].particles) == 50
    assert sum(q.weight for q in clouds[-1].particles) == pytest.approx(1.0)

    grid = collector.decoded("map")[0]
    assert (grid.info.width, grid.info.height, grid.header.frame_id) == (4, 3, "map")
    assert grid.info.resolution == pytest.approx(0.05)
    assert (grid.info.origin.position.x, grid.info.origin.position.y) == (-1.0, 2.0)
    assert grid.data.tolist() == GRID.occupancy.reshape(-1).tolist()

    diagnostics = collector.decoded("diagnostics")[-1]
    names = {s.name for s in diagnostics.status}
    assert names == {
        "edgeloc: localization", "edgeloc: sick", "edgeloc: base", "edgeloc: landmarks",
        "edgeloc: ros2",
    }  # fmt: skip
    sick = next(s for s in diagnostics.status if s.name == "edgeloc: sick")
    assert {kv.key: kv.value for kv in sick.values} == {"state": "up", "failures": "2"}

    fixes = collector.decoded("landmark_fix")
    assert len(fixes) == 1 and fixes[0].pose.pose.position.x == pytest.approx(1.1)
    assert fixes[0].pose.covariance[0] == pytest.approx(0.01)
    landmarks = next(s for s in diagnostics.status if s.name == "edgeloc: landmarks")
    assert landmarks.message == "fuse"

    # every sample carries rmw_zenoh's attachment: 1, 2, 3 ... and the publisher's GID
    with collector.lock:
        attachments = [Attachment.decode(a) for _, a in collector.samples["amcl_pose"]]
    assert [a.sequence_number for a in attachments] == list(range(1, 13))
    assert {a.gid for a in attachments} == {endpoint_gid(node.tokens["amcl_pose"])}
    assert all(abs(a.source_timestamp_ns * 1e-9 - time.time()) < 30 for a in attachments)
    assert node.counters.dropped == 0 and node.counters.errors == 0


def test_liveliness_tokens_follow_the_documented_grammar():
    """The tokens another ROS 2 node sees, against the grammar of rmw_zenoh docs/design.md
    ("Graph Cache", e.g. ``@ros2_lv/2/aac3178e146ba6f1fc6e6a4085e77f21/0/0/NN/%/%/listener``)."""
    port = free_port()
    node = Ros2Node(settings(port, namespace="/robot1", domain_id=3), GRID, PoseRequests())
    with router(port), peer(port) as graph, running(node):
        assert node.ready.wait(10.0), node.failure
        tokens: set[str] = set()

        def all_seen() -> bool:
            replies = graph.liveliness().get("@ros2_lv/3/**", timeout=1.0)
            tokens.update(str(r.ok.key_expr) for r in replies if r.ok is not None)
            return len(tokens) >= 1 + len(PUBLICATIONS) + 1

        wait_for(all_seen, 15.0)
        zid = str(node.session.zid())
    parsed = [parse_token(t) for t in sorted(set(tokens))]
    assert {p.zid for p in parsed} == {zid} and {p.domain_id for p in parsed} == {3}
    assert all((p.namespace, p.node, p.enclave) == ("/robot1", "edgeloc", "/") for p in parsed)
    nodes = [p for p in parsed if p.kind is EntityKind.NODE]
    assert len(nodes) == 1 and f"@ros2_lv/3/{zid}/0/0/NN/%/%robot1/edgeloc" in tokens
    pubs = {p.topic: p for p in parsed if p.kind is EntityKind.PUBLISHER}
    assert set(pubs) == {f"/robot1/{name}" for name in PUBLICATIONS}
    assert pubs["/robot1/map"].qos.durability is Durability.TRANSIENT_LOCAL
    assert pubs["/robot1/map"].dds_type == "nav_msgs::msg::dds_::OccupancyGrid_"
    assert pubs["/robot1/amcl_pose"].type_hash == typestore.type_hash(PWCS)
    grid_hash = typestore.type_hash("nav_msgs/msg/OccupancyGrid")
    assert (  # as map_server's in a Nav2 graph, namespaced: transient local, depth 1
        f"@ros2_lv/3/{zid}/0/4/MP/%/%robot1/edgeloc/%robot1%map/"
        f"nav_msgs::msg::dds_::OccupancyGrid_/{grid_hash}/:1:,1:,:,:,,"
    ) in tokens
    (sub,) = [p for p in parsed if p.kind is EntityKind.SUBSCRIPTION]
    assert sub.topic == "/robot1/initialpose" and sub.qos == INITIALPOSE.qos
    assert node.keyexprs["amcl_pose"] == (
        f"3/robot1/amcl_pose/geometry_msgs::msg::dds_::PoseWithCovarianceStamped_/"
        f"{typestore.type_hash(PWCS)}"
    )


# ----------------------------------------------------------------------------- /initialpose


def initial_pose_payload(
    frame: str = "map", x: float = 3.0, y: float = -1.0, yaw: float = 0.4, sigma: float = 0.5
) -> bytes:
    m = typestore.msg
    cov = np.zeros(36)
    cov[[0, 7, 35]] = sigma**2, sigma**2, 0.0685
    pose = m("geometry_msgs/msg/Pose")(
        m("geometry_msgs/msg/Point")(x, y, 0.0),
        m("geometry_msgs/msg/Quaternion")(0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2)),
    )
    header = m("std_msgs/msg/Header")(m("builtin_interfaces/msg/Time")(0, 0), frame)
    return typestore.serialize(
        m(PWCS)(header, m("geometry_msgs/msg/PoseWithCovariance")(pose, cov))
    )


def test_initialpose_from_another_session_good_and_bad():
    port = free_port()
    requests = PoseRequests()
    with router(port), peer(port) as graph:
        collector = Collector(graph)
        with running(Ros2Node(settings(port), GRID, requests)) as node:
            assert node.ready.wait(10.0), node.failure
            publisher = graph.declare_publisher(node.keyexprs["initialpose"])
            good = initial_pose_payload()
            # until the subscription is matched samples go nowhere: repeat the good one
            wait_for(lambda: publisher.put(good) or node.counters.initialpose_applied, 10.0)
            time.sleep(0.5)  # the repeats still on their way land too
            request = requests.take()
            applied = node.counters.initialpose_applied
            bad = [
                initial_pose_payload(frame="odom"),  # wrong frame
                initial_pose_payload(x=math.nan),  # NaN
                b"\x00\x01\x00\x00garbage",  # undecodable
                b"",
            ]
            for payload in bad:
                publisher.put(payload)
            wait_for(lambda: sum(node.counters.initialpose_ignored.values()) == 4, 5.0)
            assert requests.take() is None  # none of them reached the loop
            assert node.counters.initialpose_applied == applied
            node.observe(tick(1.0))  # diagnostics go out with the counts
            wait_for(lambda: collector.samples["diagnostics"], 5.0)
            publisher.undeclare()
        collector.close()
    assert request is not None and request.source == "ros2 /initialpose"
    assert np.allclose(request.pose, (3.0, -1.0, 0.4))
    assert np.allclose(request.covariance, np.diag([0.25, 0.25, 0.0685]))
    assert dict(node.counters.initialpose_ignored) == {
        "wrong_frame": 1, "not_finite": 1, "undecodable": 2,
    }  # fmt: skip
    assert requests.refused == 0  # nothing bad reached the loop
    ros2 = next(s for s in collector.decoded("diagnostics")[-1].status if s.name == "edgeloc: ros2")
    values = {kv.key: kv.value for kv in ros2.values}
    assert values["initialpose_ignored.wrong_frame"] == "1"
    assert values["initialpose_ignored.undecodable"] == "2"
    assert int(values["initialpose_applied"]) >= 1 and values["routers"] == "1"


# ----------------------------------------------------------------------------- the router


def test_router_absent_then_appearing_never_delays_a_tick():
    port = free_port()  # nothing listens there yet
    t0 = time.perf_counter()
    node = Ros2Node(settings(port), GRID, PoseRequests())
    assert time.perf_counter() - t0 < 0.1  # the session opens on the node's thread
    with running(node):
        took, t = [], 0.0
        for _ in range(40):
            t += 0.1
            start = time.perf_counter()
            node.observe(tick(t))
            took.append(time.perf_counter() - start)
            time.sleep(0.02)
        # Waiting for the router would take Zenoh's connect retries, a second or more. The
        # median is the call's own cost; the worst is wall time, so a loaded host can
        # preempt one call for a few ms (6.2 ms seen in CI): bounded at 100 ms.
        took.sort()
        assert took[len(took) // 2] < 0.005, f"observe took {took[20] * 1000:.1f} ms (median)"
        assert took[-1] < 0.1, f"observe took {took[-1] * 1000:.1f} ms without a router"
        assert node.failure is None
        with router(port), peer(port) as graph:
            collector = Collector(graph)
            wait_for(lambda: len(collector.samples["amcl_pose"]) >= 3, 20.0, feed=node)
            wait_for(lambda: collector.samples["map"], 10.0)
            collector.close()
    assert node.counters.errors == 0


def test_a_node_that_cannot_start_leaves_the_loop_alone(caplog):
    def no_session(config: Any) -> Any:
        raise RuntimeError("listen endpoint in use")

    node = Ros2Node(settings(free_port()), GRID, PoseRequests(), open_session=no_session)
    with running(node):
        for i in range(40):  # more than the queue holds: the oldest give way
            node.observe(tick(i * 0.1))
        deadline = time.monotonic() + 5.0
        while node.failure is None and time.monotonic() < deadline:
            time.sleep(0.01)
    assert node.failure == "RuntimeError: listen endpoint in use"
    assert "cannot start the node" in caplog.text and not node.ready.is_set()


def test_the_factory_makes_the_node_only_when_enabled():
    from edgeloc.runtime import config
    from edgeloc.runtime.factory import make_observers

    assert make_observers(config.defaults(), GRID, PoseRequests()) == []
    port = free_port()
    overrides = {"ros2": {"enabled": True, "connect": [f"tcp/127.0.0.1:{port}"],
                          "listen": ["tcp/127.0.0.1:0"], "node_name": "lab"}}  # fmt: skip
    cfg = config.load(None, environ={}, system_path=None, overrides=overrides)
    (node,) = make_observers(cfg, GRID, PoseRequests())
    with running(node):
        assert isinstance(node, Ros2Node) and node.ready.wait(10.0)
        assert node.tokens[""].endswith("/NN/%/%/lab")


def test_map_is_transient_local_for_a_late_subscriber():
    """rmw_zenoh: a TRANSIENT_LOCAL publisher is an advanced publisher with a cache of its
    depth; a TRANSIENT_LOCAL subscription (RViz's map display) queries it when it starts."""
    port = free_port()
    with router(port), running(Ros2Node(settings(port), GRID, PoseRequests())) as node:
        assert node.ready.wait(10.0), node.failure
        node.observe(tick(0.0))
        time.sleep(1.0)  # the map and a pose went out with nobody listening
        with peer(port) as late:
            maps: list[Any] = []
            poses: list[Any] = []
            subs = [
                ext.declare_advanced_subscriber(
                    late,
                    node.keyexprs[name],
                    lambda s, out=out: out.append(s.payload.to_bytes()),
                    history=ext.HistoryConfig(detect_late_publishers=True, max_samples=1),
                    recovery=ext.RecoveryConfig(periodic_queries=None, heartbeat=True),
                    subscriber_detection=True,
                )
                for name, out in (("map", maps), ("amcl_pose", poses))
            ]
            volatile: list[Any] = []
            plain = late.declare_subscriber(node.keyexprs["map"], volatile.append)
            wait_for(lambda: maps and poses, 10.0)
            for sub in subs:
                sub.undeclare()
            plain.undeclare()
    grid = typestore.deserialize(maps[0], "nav_msgs/msg/OccupancyGrid")
    assert (grid.info.width, grid.info.height) == (4, 3)
    assert typestore.deserialize(poses[0], PWCS).pose.pose.position.x == 1.0
    assert volatile == []  # a volatile subscriber gets only what is published after it


# ----------------------------------------------------------------------------- edgeloc sim


def test_edgeloc_sim_ros2_publishes_every_topic_and_initialpose_moves_the_estimate(tmp_path):
    from fakes.worlds import SMALL_WORLD

    from edgeloc.cli.main import main
    from edgeloc.runtime.ros2.names import topic_keyexpr

    world = tmp_path / "small.toml"
    world.write_text(SMALL_WORLD)
    port = free_port()
    config = tmp_path / "ros2.toml"
    config.write_text(f'[ros2]\nconnect = ["tcp/127.0.0.1:{port}"]\nlisten = ["tcp/127.0.0.1:0"]\n')
    report = tmp_path / "run.json"
    asked: dict[str, Any] = {}
    with router(port), peer(port) as graph:
        collector = Collector(graph)
        key = topic_keyexpr(0, "/initialpose", PWCS, typestore.type_hash(PWCS))
        publisher = graph.declare_publisher(key)

        def set_pose_once_localized() -> None:
            deadline = time.monotonic() + 20.0
            while len(collector.samples["amcl_pose"]) < 5 and time.monotonic() < deadline:
                time.sleep(0.02)
            with collector.lock:
                count = len(collector.samples["amcl_pose"])
            last = collector.decoded("amcl_pose")[-1].pose.pose
            target = (last.position.x, last.position.y + 0.5, convert.yaw_of(last.orientation))
            asked.update(target=target, after=count)
            publisher.put(initial_pose_payload(x=target[0], y=target[1], yaw=target[2], sigma=0.03))

        helper = threading.Thread(target=set_pose_once_localized)
        helper.start()
        argv = ["sim", "--world", str(world), "--seed", "5", "--speed", "2", "--ros2"]
        rc = main(["--config", str(config), *argv, "--json", str(report)])
        helper.join()
        publisher.undeclare()
        collector.close()
    assert rc == 0
    for topic, spec in PUBLICATIONS.items():
        decoded = collector.decoded(topic)
        assert decoded, f"nothing decoded on {topic}"
        assert all(m.__msgtype__ == spec.msgtype for m in decoded)
    grid = collector.decoded("map")[0]
    assert grid.info.width > 50 and grid.info.resolution == pytest.approx(0.05)
    assert len(collector.decoded("particle_cloud")[-1].particles) >= 100
    assert collector.decoded("tf")[-1].transforms[0].child_frame_id == "odom"
    loop = json.loads(report.read_text())["loop"]
    assert loop["pose_resets"] == 1
    after = collector.decoded("amcl_pose")[asked["after"] :]
    x, y, _ = asked["target"]
    nearest = min(math.hypot(p.pose.pose.position.x - x, p.pose.pose.position.y - y) for p in after)
    assert nearest < 0.15, f"the estimate never came within {nearest:.2f} m of /initialpose"


# ----------------------------------------------------------------------------- hand-over and bursts


def test_mailbox_hands_everything_over_at_once_and_drops_the_oldest():
    box = Mailbox(3)
    assert box.take(timeout=0.0) == []  # nothing put, no wake-up pending
    for i in range(2):
        box.put(i)
    assert box.take() == [0, 1]
    assert box.take(timeout=0.0) == []  # one wake-up for both
    for i in range(5):
        box.put(i)
    assert box.dropped == 2
    assert box.take() == [2, 3, 4]  # the newest kept, oldest first


def test_mailbox_put_while_the_taker_works_wakes_it_again():
    box = Mailbox(4)
    box.put("a")
    assert box.take() == ["a"]
    box.put("b")  # after the take: a new wake-up
    assert box.take() == ["b"]


def test_mailbox_items_put_without_a_wake_up_go_with_the_next_one():
    box = Mailbox(4)
    box.put("a", wake=False)
    box.put("b", wake=False)
    box.put("c")
    assert box.take() == ["a", "b", "c"]
    box.put("d", wake=False)
    assert box.take(timeout=0.0) == ["d"]  # or when the taker stops waiting


@pytest.mark.parametrize("period", [0.0, 1.0])
def test_every_tick_is_published_whatever_the_burst_period(period):
    """Bursts change when samples leave, not which: every pose, in order, numbered 1, 2, 3
    (with 1 s bursts the later ticks go out when the loop stops ticking: the fallback)."""
    port = free_port()
    with router(port), peer(port) as graph:
        collector = Collector(graph)
        node = Ros2Node(settings(port, publish_period_s=period), GRID, PoseRequests())
        with running(node):
            assert node.ready.wait(10.0), node.failure
            # the map (from the node's cache) arriving says the route to us is up: a pose
            # sent before that could be lost on a loaded host (seen once, period 0)
            wait_for(lambda: collector.samples["map"], 10.0)
            for i in range(8):
                node.observe(tick(i * 0.1, pose=(float(i), 2.0, 0.5)))
            wait_for(lambda: len(collector.samples["amcl_pose"]) >= 8, 10.0)
        collector.close()
    poses = collector.decoded("amcl_pose")
    assert [p.pose.pose.position.x for p in poses] == [float(i) for i in range(8)]
    with collector.lock:
        sequence = [Attachment.decode(a).sequence_number for _, a in collector.samples["tf"]]
    assert sequence == list(range(1, 9))
    assert node.counters.dropped == 0 and node.counters.errors == 0
