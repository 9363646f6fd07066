"""The ROS 2 node: an observer of the loop that publishes and subscribes as rmw_zenoh does.

:class:`Ros2Node` sees every tick on the loop thread and only copies what is due (the pose,
the odometry, the particle cloud at its rate, the status record, landmark fixes) into a
bounded drop-oldest :class:`Mailbox`. Its own thread opens the Zenoh session (a router that
is absent or slow never reaches the loop: Zenoh keeps retrying in the background), declares
the publishers, the ``/initialpose`` subscription and their liveliness tokens, publishes the
map once into the transient-local cache, and turns the queued ticks into CDR samples with
rmw_zenoh's attachment, in one burst at most every ``publish_period_s`` (waking it and
Zenoh's transmit thread costs more CPU than the samples do; every tick is still sent, with
its own stamps). ``/initialpose`` samples go through :func:`~.convert.initial_pose`
to :meth:`~edgeloc.runtime.telemetry.PoseRequests.submit`; the ones it ignores are counted
by reason and shown on ``/diagnostics``.
"""

from __future__ import annotations

import contextlib
import json
import logging
import math
import queue
import threading
import time
from collections import Counter, deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import zenoh
from numpy.typing import NDArray
from zenoh import ext

from edgeloc.runtime.ros2 import attachment, convert
from edgeloc.runtime.ros2.attachment import endpoint_gid
from edgeloc.runtime.ros2.names import (
    Durability,
    EntityKind,
    NodeName,
    Qos,
    Reliability,
    fully_qualified,
    normalized_namespace,
    topic_keyexpr,
)
from edgeloc.runtime.ros2.settings import Ros2Settings
from edgeloc.runtime.ros2.typestore import particle_cloud_cdr, serialize, type_hash
from edgeloc.runtime.telemetry import PoseRequests, TickView

log = logging.getLogger(__name__)

#: Ticks the node's thread may fall behind by before the oldest give way: a burst period's
#: worth (up to 1 s) of a fast loop's ticks, and some.
QUEUE_SIZE = 128
#: rmw_zenoh's heartbeat period for RELIABLE + TRANSIENT_LOCAL publishers (sample miss
#: detection, "sporadic": sent only when something was published since the last one).
HEARTBEAT_S = 0.5


@dataclass(frozen=True)
class Topic:
    name: str  # relative to the node's namespace
    msgtype: str
    qos: Qos


_TRANSIENT_1 = Qos(durability=Durability.TRANSIENT_LOCAL, depth=1)
#: What we publish, with the QoS the ROS 2 node that usually publishes it uses.
PUBLICATIONS: dict[str, Topic] = {
    t.name: t
    for t in (
        Topic("amcl_pose", "geometry_msgs/msg/PoseWithCovarianceStamped", _TRANSIENT_1),  # amcl
        Topic("tf", "tf2_msgs/msg/TFMessage", Qos(depth=100)),  # tf2_ros broadcaster
        Topic(  # amcl: SensorDataQoS
            "particle_cloud",
            "nav2_msgs/msg/ParticleCloud",
            Qos(reliability=Reliability.BEST_EFFORT, depth=5),
        ),
        Topic("map", "nav_msgs/msg/OccupancyGrid", _TRANSIENT_1),  # map_server
        Topic("diagnostics", "diagnostic_msgs/msg/DiagnosticArray", Qos(depth=10)),
        Topic("landmark_fix", "geometry_msgs/msg/PoseWithCovarianceStamped", Qos(depth=10)),
    )
}
#: amcl subscribes with the system default QoS (all rmw_zenoh defaults).
INITIALPOSE = Topic("initialpose", "geometry_msgs/msg/PoseWithCovarianceStamped", Qos())
NODE_ID = 0


# ----------------------------------------------------------------------------- queued items


# The queued items are built on the loop thread every tick, so plain slotted dataclasses (a
# frozen one costs three times as much to build); neither side changes one once queued.


@dataclass(slots=True)
class _Fix:
    wall: float
    pose: tuple[float, float, float]
    covariance: tuple[float, ...]  # 3x3 row by row
    decision: str | None


@dataclass(slots=True)
class _Tick:
    """What one tick hands to the node thread: everything due then, so that its samples go
    out together (each wake-up of the node's and Zenoh's threads costs more CPU than the
    samples do)."""

    wall: float
    pose: tuple[float, float, float] | None = None
    covariance: tuple[float, ...] = ()  # 3x3 row by row, with the pose
    odom: tuple[float, float, float] | None = None
    particles: tuple[NDArray[np.float64], NDArray[np.float64]] | None = None
    record: Any = None  # the loop builds a new record every tick; this one is never changed
    fixes: tuple[_Fix, ...] = ()


class Mailbox:
    """The hand-over from the loop thread to the node thread: bounded, drop-oldest (the
    newest pose is the one that matters), never blocking the loop. The node thread sleeps
    until woken and then takes everything at once; a put wakes it only when asked to and
    when it is not already woken (a wake-up costs more CPU than a tick's samples do)."""

    def __init__(self, size: int) -> None:
        self._items: deque[Any] = deque(maxlen=size)
        self._lock = threading.Lock()
        self._wake: queue.SimpleQueue[None] = queue.SimpleQueue()
        self._woken = False
        self.dropped = 0  # items pushed out by newer ones

    def put(self, item: Any, wake: bool = True) -> None:
        with self._lock:
            if len(self._items) == self._items.maxlen:
                self.dropped += 1
            self._items.append(item)
            if not wake or self._woken:
                return
            self._woken = True
        self._wake.put(None)

    def take(self, timeout: float | None = None) -> list[Any]:
        """Everything put since the last take, oldest first, once woken or after
        ``timeout`` seconds (None = wait for a wake-up)."""
        with contextlib.suppress(queue.Empty):
            self._wake.get(timeout=timeout)
        with self._lock:
            self._woken = False
            items = list(self._items)
            self._items.clear()
        return items


@dataclass
class Ros2Counters:
    """What the interface did, for ``/diagnostics`` and the tests."""

    published: Counter[str] = field(default_factory=Counter)
    dropped: int = 0  # queued items pushed out by newer ones (a slow publisher thread)
    errors: int = 0  # publications that raised
    initialpose_applied: int = 0
    initialpose_ignored: Counter[str] = field(default_factory=Counter)  # by reason
    decisions: Counter[str] = field(default_factory=Counter)
    last_decision: str | None = None

    def as_dict(self) -> dict[str, Any]:
        return {
            "published": dict(self.published),
            "dropped": self.dropped,
            "errors": self.errors,
            "initialpose_applied": self.initialpose_applied,
            "initialpose_ignored": {r: self.initialpose_ignored[r] for r in convert.REASONS},
        }


def session_config(settings: Ros2Settings) -> Any:
    """rmw_zenoh's session defaults: a peer that connects to the router, listens on
    loopback for the other nodes of this host, no multicast scouting, gossip to the router
    only, timestamps on (the transient-local cache needs them). Shared memory is off: its
    watchdog threads cost more CPU than our few small samples would save."""
    conf = zenoh.Config()
    for path, value in (
        ("mode", "peer"),
        ("connect/endpoints", list(settings.connect)),
        ("listen/endpoints", list(settings.listen)),
        ("scouting/multicast/enabled", False),
        ("scouting/gossip/target", {"router": ["router", "peer"], "peer": ["router"]}),
        ("timestamping/enabled", True),
        ("transport/shared_memory/enabled", False),
    ):
        conf.insert_json5(path, json.dumps(value))
    return conf


class Ros2Node:
    """The loop's ROS 2 node (see the module docstring); ``open_session`` is ``zenoh.open``
    unless a test injects another."""

    def __init__(
        self,
        settings: Ros2Settings,
        grid: Any,
        requests: PoseRequests,
        *,
        open_session: Callable[[Any], Any] | None = None,
    ) -> None:
        self.settings = settings
        self.frames = convert.Frames(settings.map_frame, settings.odom_frame, settings.base_frame)
        self.grid = grid
        self.requests = requests
        self.counters = Ros2Counters()
        self.mailbox = Mailbox(QUEUE_SIZE)
        self.namespace = normalized_namespace(settings.namespace)
        self.session: Any = None
        self.node: NodeName | None = None
        self.tokens: dict[str, str] = {}  # liveliness key expression by topic ("" = the node)
        self.keyexprs: dict[str, str] = {}
        self.failure: str | None = None  # why the node could not start, if it could not
        self.ready = threading.Event()  # the session is open and every entity declared
        self._publishers: dict[str, Any] = {}
        self._sequence: Counter[str] = Counter()
        self._gids: dict[str, bytes] = {}
        self._entities: list[Any] = []
        self._periods = {
            "burst": settings.publish_period_s,
            "pose": 1.0 / settings.pose_rate_hz,
            "particles": 1.0 / settings.particles_rate_hz if settings.particles_rate_hz else 0.0,
            "diagnostics": 1.0 / settings.diagnostics_rate_hz
            if settings.diagnostics_rate_hz
            else 0.0,
        }
        self._due = dict.fromkeys(self._periods, -math.inf)
        self._open = open_session
        self._thread = threading.Thread(target=self._run, name="edgeloc-ros2", daemon=True)
        self._thread.start()

    # ------------------------------------------------------------------ the loop thread

    def _is_due(self, what: str, t: float) -> bool:
        period = self._periods[what]
        if not period or t + 1e-6 < self._due[what]:
            return False
        following = self._due[what] + period  # on the rate's grid, unless it fell behind
        self._due[what] = following if following > t else t + period
        return True

    def observe(self, view: TickView) -> None:
        """Copy what is due and hand it over; never blocks (the oldest item gives way)."""
        t = view.t
        pose = odom = particles = record = None
        covariance: tuple[float, ...] = ()
        if self._is_due("pose", t):
            pose = tuple(np.asarray(view.pose, dtype=float).tolist())
            covariance = tuple(np.asarray(view.covariance, dtype=float).ravel().tolist())
            if view.odom is not None:
                odom = tuple(np.asarray(view.odom, dtype=float)[:3].tolist())
        if self._is_due("particles", t):
            particles = view.particles()
        if self._is_due("diagnostics", t):
            record = view.record
        fixes: list[_Fix] = []
        for event in view.vision:
            fix = getattr(event.result, "fix", None)
            if fix is not None:
                fixes.append(
                    _Fix(
                        view.wall - (t - event.frame.t),
                        tuple(np.asarray(fix.pose, dtype=float).tolist()),
                        tuple(np.asarray(fix.covariance, dtype=float).ravel().tolist()),
                        event.decision,
                    )
                )
        if pose is not None or particles is not None or record is not None or fixes:
            item = _Tick(view.wall, pose, covariance, odom, particles, record, tuple(fixes))
            # A burst at most every publish_period_s of loop time, started here at the end
            # of a tick: the node's thread then runs while the loop waits for its next one.
            self._put(item, wake=not self._periods["burst"] or self._is_due("burst", t))

    def _put(self, item: Any, wake: bool = True) -> None:
        self.mailbox.put(item, wake)
        self.counters.dropped = self.mailbox.dropped

    def close(self) -> None:
        """Stop the thread; it undeclares every entity and closes the session."""
        self._put(None)
        self._thread.join(timeout=10.0)
        if self._thread.is_alive():
            log.warning("ros2: the node thread did not stop within 10 s")

    # ------------------------------------------------------------------ the node thread

    def _run(self) -> None:
        try:
            self._start()
        except Exception as exc:  # no session, no entities: the loop goes on without ROS 2
            self.failure = f"{type(exc).__name__}: {exc}"
            log.error("ros2: cannot start the node: %s", self.failure)
            self._stop()
            self._drain()
            return
        republish, period = self.settings.map_republish_s, self.settings.publish_period_s
        next_map = time.monotonic() + republish if republish else math.inf
        # Ticks put without a wake-up go out with the next one; if the loop stops ticking,
        # after two periods at the latest.
        fallback = 2.0 * period if period else math.inf
        try:
            while True:
                wait = min(fallback, next_map - time.monotonic())
                for item in self.mailbox.take(None if math.isinf(wait) else max(0.0, wait)):
                    if item is None:
                        return
                    try:
                        self._publish(item)
                    except Exception as exc:  # a broken session must not kill the thread
                        self.counters.errors += 1
                        log.warning("ros2: publishing failed: %s", exc)
                if time.monotonic() >= next_map:
                    self._publish_map()
                    next_map = time.monotonic() + republish
        finally:
            self._stop()

    def _drain(self) -> None:
        while None not in self.mailbox.take():
            pass

    def _start(self) -> None:
        opener = self._open or zenoh.open
        self.session = opener(session_config(self.settings))
        s = self.settings
        self.node = NodeName(s.domain_id, str(self.session.zid()), NODE_ID, self.namespace,
                             s.node_name)  # fmt: skip
        self.tokens[""] = self.node.node_token()
        self._entities.append(self.session.liveliness().declare_token(self.tokens[""]))
        for entity_id, topic in enumerate(PUBLICATIONS.values(), start=1):
            key = self._keyexpr(topic)
            transient = topic.qos.durability is Durability.TRANSIENT_LOCAL
            reliable = topic.qos.reliability is Reliability.RELIABLE
            options: dict[str, Any] = {
                "congestion_control": zenoh.CongestionControl.DROP,
                "reliability": zenoh.Reliability.RELIABLE
                if reliable
                else zenoh.Reliability.BEST_EFFORT,
            }
            if transient:
                options["publisher_detection"] = True
                options["cache"] = ext.CacheConfig(topic.qos.depth)
                if reliable:
                    options["sample_miss_detection"] = ext.MissDetectionConfig(
                        heartbeat=None, sporadic_heartbeat=HEARTBEAT_S
                    )
            publisher = ext.declare_advanced_publisher(self.session, key, **options)
            self._entities.append(publisher)
            self._publishers[topic.name] = publisher
            self._declare_token(topic, EntityKind.PUBLISHER, entity_id)
        sub_id = len(PUBLICATIONS) + 1
        self._entities.append(
            self.session.declare_subscriber(self._keyexpr(INITIALPOSE), self._on_initialpose)
        )
        self._declare_token(INITIALPOSE, EntityKind.SUBSCRIPTION, sub_id)
        self._publish_map()
        self.ready.set()
        log.info(
            "ros2: node %s%s on domain %d, Zenoh session %s, connecting to %s",
            self.namespace.rstrip("/") + "/",
            s.node_name,
            s.domain_id,
            self.node.zid,
            ", ".join(s.connect) or "nothing",
        )

    def _keyexpr(self, topic: Topic) -> str:
        fq = fully_qualified(self.namespace, topic.name)
        key = topic_keyexpr(self.settings.domain_id, fq, topic.msgtype, type_hash(topic.msgtype))
        self.keyexprs[topic.name] = key
        return key

    def _declare_token(self, topic: Topic, kind: EntityKind, entity_id: int) -> None:
        assert self.node is not None
        fq = fully_qualified(self.namespace, topic.name)
        token = self.node.endpoint_token(
            kind, entity_id, fq, topic.msgtype, type_hash(topic.msgtype), topic.qos
        )
        self.tokens[topic.name] = token
        self._gids[topic.name] = endpoint_gid(token)
        self._entities.append(self.session.liveliness().declare_token(token))

    def _stop(self) -> None:
        for entity in reversed(self._entities):
            try:
                entity.undeclare()
            except Exception as exc:  # the session may be gone already
                log.debug("ros2: undeclare failed: %s", exc)
        self._entities.clear()
        if self.session is not None:
            self.session.close()

    # ------------------------------------------------------------------ publishing

    def _put_sample(self, topic: str, payload: bytes) -> None:
        self._sequence[topic] += 1  # the first is 1
        extra = attachment.encode(self._sequence[topic], time.time_ns(), self._gids[topic])
        self._publishers[topic].put(payload, attachment=extra)
        self.counters.published[topic] += 1

    def _publish_map(self) -> None:
        grid = convert.occupancy_grid(self.frames.map, time.time(), self.grid)
        self._put_sample("map", serialize(grid))

    def _publish(self, item: _Tick) -> None:
        s, frames = self.settings, self.frames
        if item.pose is not None:
            cdr = convert.pose_with_covariance_cdr(
                frames.map, item.wall, item.pose, item.covariance
            )
            if cdr is not None:
                self._put_sample("amcl_pose", cdr)
                if s.publish_tf and item.odom is not None:
                    tf = convert.tf_cdr(
                        frames, item.wall, item.pose, item.odom, s.transform_tolerance_s,
                        s.publish_odom_tf,
                    )  # fmt: skip
                    self._put_sample("tf", tf)
        if item.particles is not None:
            poses, weights = item.particles
            cdr = particle_cloud_cdr(*convert.stamp(item.wall), frames.map, poses, weights)
            self._put_sample("particle_cloud", cdr)
        for fix in item.fixes:
            decision = fix.decision or "none"
            self.counters.decisions[decision] += 1
            self.counters.last_decision = decision
            cdr = convert.pose_with_covariance_cdr(frames.map, fix.wall, fix.pose, fix.covariance)
            if cdr is not None:
                self._put_sample("landmark_fix", cdr)
        if item.record is not None:
            cdr = convert.diagnostics_cdr(
                s.node_name, item.wall, item.record, self._landmarks(), self._interface()
            )
            self._put_sample("diagnostics", cdr)

    def _landmarks(self) -> dict[str, Any]:
        c = self.counters
        return {
            "last_decision": c.last_decision or "",
            "fixes": sum(c.decisions.values()),
            "decisions": dict(c.decisions),
        }

    def _interface(self) -> dict[str, Any]:
        routers = len(self.session.info.routers_zid()) if self.session is not None else 0
        return {"routers": routers, "domain_id": self.settings.domain_id,
                **self.counters.as_dict()}  # fmt: skip

    # ------------------------------------------------------------------ /initialpose

    def _on_initialpose(self, sample: Any) -> None:
        """On a Zenoh thread: a good pose becomes a pose request, a bad one a count."""
        try:
            pose, cov = convert.initial_pose(sample.payload.to_bytes(), self.frames.map)
        except convert.IgnoredPose as exc:
            self.counters.initialpose_ignored[exc.reason] += 1
            log.warning("ros2: /initialpose ignored (%s)", exc)
            return
        problem = self.requests.submit(pose, cov, "ros2 /initialpose")
        if problem is not None:
            self.counters.initialpose_ignored["invalid"] += 1
            log.warning("ros2: /initialpose refused: %s", problem)
            return
        self.counters.initialpose_applied += 1
