"""iRobot/RWI ATRV-Jr base over rFLEX: odometry, battery, brake, velocity, optional sonar.

The wire codec lives in :mod:`edgeloc.drivers.rflex_codec` (re-exported here:
:func:`decode`, :class:`Packet`, the ``encode_*`` functions); this module holds the
parameters, the typed messages, the pure odometry and velocity maths and the driver.

Odometry
--------
The controller reports no wheel encoders, only two cumulative 32-bit counters per
``MOT_SYSTEM_REPORT``: axis 0 *distance* and axis 1 *bearing*, in ticks. The driver takes
wrap-safe signed differences of consecutive counters, converts them with
``distance_conversion`` (ticks per metre) and ``angle_conversion`` (ticks per radian) and
integrates ``x, y, yaw`` in the ``odom`` frame (origin and yaw 0 where the first complete
report pair arrived), using the mid-point heading of each step. A step longer than
``glitch_distance`` is skipped and counted, as the ROS drivers do.

Conversion constants: the sources disagree (90810/37000 in Player's ATRV-Jr config and
David Lu's ROS driver; 93810/38500 and later 90000/36000 in the UMass fork after wheel
changes; 87462.73/36277.67 in CARMEN). The default here is **90810 ticks/m and 37000
ticks/rad**, the only pair two independent drivers agree on. They change with tyre wear
and wheel swaps, so calibrate each robot:

1. *Distance*: mark the floor, drive straight ~5 m (``edgeloc`` teleop or any velocity
   source), measure the true distance ``D`` with a tape. The probe
   (``python -m edgeloc.drivers.atrv_base PORT``) prints the raw distance counter; take
   ``Δticks`` between start and end. Set ``distance_conversion = Δticks / D``.
   Equivalently: new = old × (odometry distance ÷ true distance).
2. *Angle*: spin in place exactly 360° (align a floor mark, count full turns — several
   turns average out the error), read ``Δticks`` of the bearing counter and set
   ``angle_conversion = Δticks / (2π · turns)``, or new = old × (odometry turn ÷ true turn).
   Skid steering slips more on carpet than on tiles: calibrate on the floor you run on.

Velocity commands
-----------------
Every command is two ``MOT_AXIS_SET_DIR`` packets (translation, then rotation) with the
speed magnitude in ticks/s, an acceleration in ticks/s² and a direction byte (1 = v ≥ 0).
The controller ramps to the target at that acceleration; the driver picks the configured
deceleration instead when the new target is slower than (or opposite to) the last one.
Quirks handled: a translational speed of 0 is ignored by the controller (it keeps the last
non-zero speed), so the driver sends 1 tick/s to stop; the direction comes from the float
sign, not the truncated integer (a −0.5e-5 m/s command is "backwards 1 tick/s"); and
Player's nudge of rotational speeds with a ``1B`` byte is applied when ``nudge_escape``.

Safety
------
* Command watchdog: if no velocity command arrived for ``watchdog_timeout`` (0.5 s), the
  driver sends a stop (and repeats it every timeout while the caller stays silent). The
  check runs inside :meth:`AtrvBase.poll`, driven by the injected clock: the runtime calls
  ``poll()`` every tick anyway, so no extra thread is needed, nothing races the serial
  port, and tests drive it with a fake clock. If the caller stalls so badly that even
  ``poll()`` stops, the controller's own failsafe halts the robot.
* :meth:`AtrvBase.close` (also on ``with`` exit, on any exception raised while the driver
  is in use, and from ``__del__``) stops both axes, sets the brake and switches the
  reports off. The brake is released only when asked (``release_brake`` or
  :meth:`AtrvBase.set_brake`).
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

from edgeloc.drivers import rflex_codec as rflex
from edgeloc.drivers.rflex_codec import (
    Packet,
    SonarReport,
    StatusReport,
    SystemReport,
    counter_delta,
    decode,
    decode_detailed,
    encode_axis_velocity,
    encode_brake_release,
    encode_brake_set,
    encode_dio_report_request,
    encode_packet,
    encode_report_request,
    encode_set_defaults,
    encode_sonar_run,
    encode_status_request,
    parse_report,
)
from edgeloc.schema import Invalid, key, section

if TYPE_CHECKING:
    import numpy as np
    from numpy.typing import NDArray

__all__ = [
    "BaseParams",
    "BaseStatus",
    "Odometry",
    "OdometryIntegrator",
    "Packet",
    "SonarScan",
    "bench_decode",
    "decode",
    "decode_detailed",
    "encode_axis_velocity",
    "encode_brake_release",
    "encode_brake_set",
    "encode_dio_report_request",
    "encode_packet",
    "encode_report_request",
    "encode_set_defaults",
    "encode_sonar_run",
    "encode_status_request",
    "velocity_commands",
]

log = logging.getLogger(__name__)

DEVICE = "base"


@section("base", "iRobot/RWI ATRV-Jr base on the rFLEX controller (odometry, velocity, battery)")
@dataclass(frozen=True)
class BaseParams:
    enabled: bool = key(True, "use the base; false runs without odometry")
    port: str = key(
        "/dev/ttyR0",
        "serial port or pyserial URL (/dev/serial/by-id/…, spy://…, rflex://… emulator)",
    )
    baud: int = key(115200, "line speed (the rFLEX runs 115200 8N1)", unit="Bd", minimum=1200)
    distance_conversion: float = key(
        90810.0,
        "odometry ticks per metre of travel (Player/ROS ATRV-Jr value; calibrate: drive 5 m)",
        unit="ticks/m",
        minimum=1.0,
    )
    angle_conversion: float = key(
        37000.0,
        "odometry ticks per radian of turn (Player/ROS ATRV-Jr value; calibrate: spin 360°)",
        unit="ticks/rad",
        minimum=1.0,
    )
    max_speed: float = key(1.0, "largest translational speed sent", unit="m/s", minimum=0.0)
    max_rotation: float = key(90.0, "largest rotational speed sent", unit="deg/s", minimum=0.0)
    acceleration: float = key(
        0.7, "translational acceleration the controller ramps with", unit="m/s²", minimum=0.01
    )
    deceleration: float = key(
        1.0, "translational deceleration (slowing, reversing, stopping)", unit="m/s²", minimum=0.01
    )
    rot_acceleration: float = key(150.0, "rotational acceleration", unit="deg/s²", minimum=0.5)
    rot_deceleration: float = key(150.0, "rotational deceleration", unit="deg/s²", minimum=0.5)
    trans_torque: int = key(30000, "translational torque limit (controller units)", minimum=0)
    rot_torque: int = key(35000, "rotational torque limit (controller units)", minimum=0)
    watchdog_timeout: float = key(
        0.5, "stop the base when no velocity command arrived for this long", unit="s", minimum=0.05
    )
    release_brake: bool = key(
        False, "release the brake at start-up (otherwise only on an explicit request)"
    )
    report_period: float = key(
        0.1, "period of the controller's odometry reports", unit="s", minimum=0.01, maximum=10.0
    )
    status_period: float = key(
        1.0, "how often battery voltage and brake state are requested", unit="s", minimum=0.05
    )
    report_timeout: float = key(
        1.0,
        "no report for this long means the base went silent (reconnect)",
        unit="s",
        minimum=0.1,
    )
    power_offset: float = key(
        1.2, "added to the reported battery voltage (ATRV-Jr: 1.2 V)", unit="V"
    )
    glitch_distance: float = key(
        50.0, "skip an odometry step longer than this (counter glitch)", unit="m", minimum=0.1
    )
    stuff_commands: bool = key(
        True, "escape 1B/7C bytes in what the driver sends (the protocol's rule)"
    )
    nudge_escape: bool = key(
        True, "also avoid 1B bytes in rotational speeds (Player's hardware work-around)"
    )
    sonar: bool = key(False, "run the sonar ring and report its ranges")
    sonar_range_conversion: float = key(
        1476.0, "sonar ticks per metre (ATRV-Jr: 1.476 per mm)", unit="ticks/m", minimum=1.0
    )
    sonar_max_range: int = key(
        3000, "sonar readings at or above this many ticks mean no echo", minimum=1
    )

    def check(self) -> None:
        if self.report_timeout <= self.report_period:
            raise Invalid(
                "report_timeout",
                f"must exceed report_period ({self.report_period} s), got {self.report_timeout}",
            )


# --------------------------------------------------------------------------- messages


@dataclass(frozen=True, slots=True)
class Odometry:
    """Integrated odometry in the ``odom`` frame (REP-105), from one report pair.

    ``x, y, yaw`` (m, m, rad; yaw wrapped to [-π, π)) accumulate from the first report;
    ``travelled`` (signed metres) and ``turned`` (unwrapped radians) are the totals since
    then, handy for calibration. ``v``/``w`` are the controller's measured velocities.
    ``distance_counter``/``bearing_counter`` are the raw ticks, ``device_time`` the
    controller's timestamp and ``stamp`` the host receive time (injected clock, corrected
    for the time the packet took on the wire).
    """

    x: float
    y: float
    yaw: float
    v: float
    w: float
    travelled: float
    turned: float
    distance_counter: int
    bearing_counter: int
    device_time: int
    stamp: float


@dataclass(frozen=True, slots=True)
class BaseStatus:
    """Battery voltage (V, 0.0 while the controller reports 0) and brake state."""

    battery: float
    brake: bool
    device_time: int
    stamp: float


@dataclass(frozen=True, slots=True)
class SonarScan:
    """One sonar report: sonar ids (bank·16 + index) and ranges (m, NaN = no echo)."""

    ids: tuple[int, ...]
    ranges: NDArray[np.float32]
    device_time: int
    stamp: float


Message = Odometry | BaseStatus | SonarScan


# --------------------------------------------------------------------------- odometry


class OdometryIntegrator:
    """Pure odometry from the distance/bearing counters (no I/O, no clock).

    Feed every :class:`SystemReport`; an :class:`Odometry` comes back on each axis-1
    (bearing) report once both axes have been seen, as the reference drivers publish.
    """

    def __init__(
        self, distance_conversion: float, angle_conversion: float, glitch_distance: float = 50.0
    ) -> None:
        self.distance_conversion = distance_conversion
        self.angle_conversion = angle_conversion
        self.glitch_distance = glitch_distance
        self.glitches = 0
        self.reset()

    def reset(self) -> None:
        """Start a new ``odom`` frame at the next report pair."""
        self.x = self.y = self.yaw = 0.0
        self.travelled = self.turned = 0.0
        self._distance: int | None = None  # latest axis-0 counter
        self._velocity = 0
        self._last: tuple[int, int] | None = None  # counters at the last integration

    def feed(self, report: SystemReport, stamp: float) -> Odometry | None:
        if report.axis == rflex.AXIS_TRANSLATION:
            self._distance = report.position
            self._velocity = report.velocity
            return None
        if report.axis != rflex.AXIS_ROTATION or self._distance is None:
            return None
        distance, bearing = self._distance, report.position
        if self._last is not None:
            dd = counter_delta(distance, self._last[0]) / self.distance_conversion
            dth = counter_delta(bearing, self._last[1]) / self.angle_conversion
            if abs(dd) > self.glitch_distance:
                self.glitches += 1
                log.warning("odometry glitch: %.1f m in one report, step skipped", dd)
            else:
                heading = self.yaw + 0.5 * dth
                self.x += dd * math.cos(heading)
                self.y += dd * math.sin(heading)
                self.yaw = _wrap(self.yaw + dth)
                self.travelled += dd
                self.turned += dth
        self._last = (distance, bearing)
        return Odometry(
            x=self.x,
            y=self.y,
            yaw=self.yaw,
            v=self._velocity / self.distance_conversion,
            w=report.velocity / self.angle_conversion,
            travelled=self.travelled,
            turned=self.turned,
            distance_counter=distance,
            bearing_counter=bearing,
            device_time=report.timestamp,
            stamp=stamp,
        )


def _wrap(angle: float) -> float:
    return (angle + math.pi) % (2.0 * math.pi) - math.pi


def battery_volts(report: StatusReport, power_offset: float) -> float:
    """Volts from the raw centivolts (0 stays 0: the controller has no reading)."""
    return 0.0 if report.battery_raw == 0 else report.battery_raw / 100.0 + power_offset


def sonar_scan(report: SonarReport, params: BaseParams, stamp: float) -> SonarScan:
    """Sonar report in metres (readings at or above ``sonar_max_range`` become NaN)."""
    import numpy as np  # only when sonar is on: keeps the config loader light

    ids = tuple(i for i, _ in report.readings)
    raw = np.fromiter((r for _, r in report.readings), dtype=np.float32, count=len(ids))
    ranges = np.where(raw >= params.sonar_max_range, np.nan, raw / params.sonar_range_conversion)
    return SonarScan(ids, ranges.astype(np.float32), report.timestamp, stamp)


# --------------------------------------------------------------------------- commands


def _ticks(value: float, conversion: float) -> int:
    return min(int(abs(value) * conversion), 0xFFFFFFFF)


def velocity_commands(
    v: float,
    w: float,
    params: BaseParams,
    *,
    previous: tuple[float, float] = (0.0, 0.0),
) -> bytes:
    """The two MOT_AXIS_SET_DIR packets for ``v`` (m/s) and ``w`` (rad/s, + = CCW).

    Speeds are clamped to ``max_speed``/``max_rotation``; the acceleration field is the
    configured acceleration, or the deceleration when the axis slows down or reverses
    relative to ``previous`` (the last command). See the module docstring for the quirks.
    """
    if not (math.isfinite(v) and math.isfinite(w)):
        raise ValueError(f"velocity must be finite, got v={v}, w={w}")
    max_w = math.radians(params.max_rotation)
    v = max(-params.max_speed, min(params.max_speed, v))
    w = max(-max_w, min(max_w, w))
    dconv, aconv = params.distance_conversion, params.angle_conversion

    def slowing(new: float, old: float) -> bool:
        return abs(new) < abs(old) or new * old < 0.0

    trans_acc = params.deceleration if slowing(v, previous[0]) else params.acceleration
    rot_acc = params.rot_deceleration if slowing(w, previous[1]) else params.rot_acceleration
    # Quirk: the controller ignores 0 on the translational axis; 1 tick/s does stop it.
    trans_speed = max(1, _ticks(v, dconv))
    rot_speed = _ticks(w, aconv)
    if params.nudge_escape:
        rot_speed = rflex.nudge_escape(rot_speed)
    packets = (
        rflex.axis_velocity_packet(
            rflex.AXIS_TRANSLATION,
            trans_speed,
            _ticks(trans_acc, dconv),
            params.trans_torque,
            v >= 0.0,
        ),
        rflex.axis_velocity_packet(
            rflex.AXIS_ROTATION,
            rot_speed,
            _ticks(math.radians(rot_acc), aconv),
            params.rot_torque,
            w >= 0.0,
        ),
    )
    return b"".join(encode_packet(p, stuffed=params.stuff_commands) for p in packets)


# --------------------------------------------------------------------------- benchmark


def bench_decode(packets: int = 20_000) -> float:
    """Microseconds per packet for decoding a stream of odometry/status reports.

    The stream mixes the two 34-byte axis reports (one with a stuffed position) and a
    status reply, as the base sends them, and is decoded with :func:`rflex.decode_all`
    (the driver's path), parsing each packet into its report.
    """
    import time

    one = (
        rflex.encode_system_report(SystemReport(0, 136215, 45405, 0, 0, 1))
        + rflex.encode_system_report(SystemReport(1, 0x001B7C00, -7000, 0, 0, 2))
        + rflex.encode_status_reply(StatusReport(3, 2530, True))
    )
    stream = one * (packets // 3)
    start = time.perf_counter()
    found, _, _ = rflex.decode_all(stream)
    for packet in found:
        parse_report(packet)
    elapsed = time.perf_counter() - start
    return elapsed / len(found) * 1e6
