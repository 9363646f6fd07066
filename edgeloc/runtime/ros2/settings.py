"""[ros2]: the ROS 2 interface (rmw_zenoh's wire format over Zenoh; docs/ros2.md)."""

from __future__ import annotations

from dataclasses import dataclass

from edgeloc.runtime.ros2.names import name_problem
from edgeloc.schema import Invalid, key, section


@section("ros2", "ROS 2 interface: topics as an rmw_zenoh node (needs the ros2 extra)")
@dataclass(frozen=True)
class Ros2Settings:
    enabled: bool = key(False, "join the ROS 2 graph: publish the pose, map ...; take /initialpose")
    domain_id: int = key(0, "ROS_DOMAIN_ID of the ROS 2 graph to join", minimum=0, maximum=232)
    namespace: str = key("", "ROS namespace of the node and its topics, e.g. /robot1")
    node_name: str = key("edgeloc", "ROS node name")
    map_frame: str = key("map", "fixed frame of the pose, particles, map and /initialpose")
    odom_frame: str = key("odom", "odometry frame")
    base_frame: str = key("base_link", "robot frame")
    publish_tf: bool = key(True, "publish map -> odom on tf (as nav2 amcl's tf_broadcast)")
    publish_odom_tf: bool = key(
        True, "also publish odom -> base_link from the wheel odometry edgeloc reads itself"
    )
    transform_tolerance_s: float = key(
        1.0, "map -> odom is stamped this far ahead (nav2 amcl's transform_tolerance)", unit="s",
        minimum=0.0,
    )  # fmt: skip
    pose_rate_hz: float = key(
        10.0, "amcl_pose and tf per second (at most one per tick)", unit="Hz", minimum=0.1
    )
    particles_rate_hz: float = key(
        2.0, "particle_cloud per second; 0 = never", unit="Hz", minimum=0.0, maximum=50.0
    )
    diagnostics_rate_hz: float = key(
        1.0, "diagnostics per second; 0 = never", unit="Hz", minimum=0.0, maximum=50.0
    )
    publish_period_s: float = key(
        0.5,
        "send what the ticks queued in one burst at most this often (a pose waits up to this "
        "long; each wake-up costs more CPU than its samples); 0 = after every tick",
        unit="s",
        minimum=0.0,
        maximum=1.0,
    )
    map_republish_s: float = key(
        0.0,
        "publish the map again this often, for volatile subscribers; 0 = once "
        "(transient local: late subscribers get it anyway)",
        unit="s",
        minimum=0.0,
    )
    connect: tuple[str, ...] = key(
        ("tcp/localhost:7447",), "Zenoh endpoints to connect to: the router (rmw_zenohd)"
    )
    listen: tuple[str, ...] = key(
        ("tcp/localhost:0",), "Zenoh endpoints to listen on, for peers on this host"
    )

    def check(self) -> None:
        problem = name_problem(self.node_name, "node")
        if problem:
            raise Invalid("node_name", problem)
        inner = self.namespace.strip("/")
        if inner and (problem := name_problem(inner, "namespace")):
            raise Invalid("namespace", problem)
        for name in ("map_frame", "odom_frame", "base_frame"):
            frame = getattr(self, name)
            if not frame or frame.startswith("/") or any(c.isspace() for c in frame):
                raise Invalid(name, f"{frame!r}: a frame id is a non-empty name without a "
                              "leading '/' or spaces")  # fmt: skip
        if len({self.map_frame, self.odom_frame, self.base_frame}) != 3:
            raise Invalid("base_frame", "map, odom and base frames must differ")
