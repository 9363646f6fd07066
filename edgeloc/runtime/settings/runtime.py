"""[loop], [state], [output], [landmarks]: the service itself."""

from __future__ import annotations

from dataclasses import dataclass

from edgeloc.schema import Invalid, key, section


@section("loop", "The fixed-rate localization loop")
@dataclass(frozen=True)
class LoopSettings:
    rate_hz: float = key(
        10.0,
        "control tick: poll devices, AMCL, fusion, publish",
        unit="Hz",
        minimum=1.0,
        maximum=100.0,
    )
    camera_max_hz: float = key(
        30.0, "most camera frames processed per second", unit="Hz", minimum=0.0, maximum=60.0
    )
    camera_budget: float = key(
        0.6,
        "share of a tick that may be used before camera work is dropped for that tick",
        minimum=0.1,
        maximum=1.0,
    )
    stale_pose_s: float = key(
        1.0,
        "localization older than this is stale: the base is stopped until it recovers",
        unit="s",
        minimum=0.1,
    )
    device_stale_s: float = key(
        1.0, "a device silent this long is reported stale", unit="s", minimum=0.1
    )
    reconnect_initial_s: float = key(
        0.5, "first reconnect delay after a device failure", unit="s", minimum=0.01
    )
    reconnect_max_s: float = key(
        10.0, "longest reconnect delay (bounded back-off)", unit="s", minimum=0.1
    )
    seed: int = key(0, "seed of the localizer's random generator (reproducible runs)", minimum=0)

    def check(self) -> None:
        if self.reconnect_initial_s > self.reconnect_max_s:
            raise Invalid("reconnect_initial_s", "must not exceed reconnect_max_s")


@section("state", "Persistent state (the last good pose) on the state partition")
@dataclass(frozen=True)
class StateSettings:
    directory: str = key(
        "",
        "where pose.json lives; empty = $STATE_DIRECTORY (systemd) or ./state",
    )
    save_interval_s: float = key(
        30.0, "shortest time between two pose saves", unit="s", minimum=1.0
    )
    save_min_move_m: float = key(0.25, "save only after moving this far", unit="m", minimum=0.0)
    save_min_turn_deg: float = key(11.5, "... or turning this much", unit="deg", minimum=0.0)
    restore_sigma_xy: float = key(
        0.3, "added to a restored pose's position std dev", unit="m", minimum=0.0
    )
    restore_sigma_yaw_deg: float = key(
        10.0, "added to a restored pose's yaw std dev", unit="deg", minimum=0.0
    )


@section("output", "Where the pose goes (JSON lines, one per tick)")
@dataclass(frozen=True)
class OutputSettings:
    targets: tuple[str, ...] = key(
        ("-",), "'-' = stdout, a file path, or udp://HOST:PORT (several allowed)"
    )
    robot_id: str = key("robot", "name of this robot in telemetry keys")
    zenoh: bool = key(False, "also publish on Zenoh (needs the fleet extra)")
    zenoh_connect: tuple[str, ...] = key(
        (), "Zenoh endpoints to connect to, e.g. tcp/10.0.0.5:7447"
    )
    zenoh_key_prefix: str = key("edgeloc", "Zenoh key = <prefix>/<robot_id>/pose")


@section("landmarks", "Which landmark codes are trusted")
@dataclass(frozen=True)
class LandmarkSettings:
    require_signed: bool = key(
        False, "accept only signed (v2) codes whose MAC matches the site key"
    )
    site_key_file: str = key("", "file with the site key for signed codes (mode 600/640)")
    size_m: float = key(
        0.21, "printed symbol size, for the plausibility check", unit="m", minimum=0.02, maximum=2.0
    )
    registry: str = key(
        "",
        "CSV of the site's installed codes (x,y,z,roll,pitch,yaw[,size_cm], as landmark sheet "
        "--batch reads): any other code is rejected; empty = /etc/edgeloc/landmarks.csv if it "
        "exists (the robot service); off = none",
    )
    registry_gate_chi2: float = key(
        16.27,
        "a listed code whose robot fix is farther than this Mahalanobis² from the estimate "
        "(its covariance plus the fix's) is rejected (chi² 3 dof: 16.27 = 99.9 %)",
        minimum=0.1,
    )
    registry_corroborate_s: float = key(
        10.0,
        "…unless a different listed code implies the same correction within this long "
        "(a kidnapped robot, not a moved code)",
        unit="s",
        minimum=0.0,
    )

    def check(self) -> None:
        if self.require_signed and not self.site_key_file:
            raise Invalid("require_signed", "needs site_key_file to verify the codes")


@section("start", "How the service starts: initial belief and readiness")
@dataclass(frozen=True)
class StartSettings:
    initial_pose: tuple[float, ...] = key(
        (),
        "x, y, yaw to start from; empty = the saved pose, or global localization without one",
        unit="m, m, deg",
    )
    initial_sigma: tuple[float, float, float] = key(
        (0.25, 0.25, 10.0), "std dev around initial_pose", unit="m, m, deg", minimum=0.0
    )
    ready_timeout_s: float = key(
        20.0,
        "report READY to systemd after all devices are up, or after this long (degraded)",
        unit="s",
        minimum=0.0,
    )

    def check(self) -> None:
        if self.initial_pose and len(self.initial_pose) != 3:
            raise Invalid(
                "initial_pose",
                f"expected x, y, yaw or nothing, got {len(self.initial_pose)} values",
            )
