"""iRobot/RWI ATRV-Jr base over rFLEX: :class:`AtrvBase`, a
:class:`~edgeloc.drivers.driver.Driver` reporting odometry, battery and brake (and sonar).

``AtrvBase(BaseSettings(...), clock=MONOTONIC)`` opens the port and sends the start-up
sequence (``docs/protocols/rflex-atrvjr.md`` §9), leaving the brake set unless
``release_brake``; a port that cannot be opened raises
:class:`~edgeloc.errors.DeviceUnavailable`. :meth:`AtrvBase.poll` never blocks and never
raises for a vanished or silent base: it reconnects under back-off and counts it in
:attr:`AtrvBase.counters`. :meth:`AtrvBase.set_velocity` commands the base; a command
watchdog in ``poll()`` stops it when the caller falls silent, and :meth:`AtrvBase.close`
(also on an exception inside the driver) stops, brakes and switches the reports off.
The pure parts are here too: :class:`OdometryIntegrator` (wrap-safe counter differences,
mid-point heading) and :func:`velocity_commands` (the controller's quirks,
``docs/protocols/rflex-atrvjr.md`` §5). :func:`decode` is the codec's
(:mod:`edgeloc.drivers.rflex_codec`). Odometry calibration, the quirks and the safety
design: ``docs/drivers.md`` (ATRV-Jr base).
"""

from __future__ import annotations

import contextlib
import logging
import math
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import serial

from edgeloc.clock import MONOTONIC, Backoff, Clock, sleep_for
from edgeloc.drivers import rflex_codec as rflex
from edgeloc.drivers.driver import Driver, close_on_error
from edgeloc.drivers.rflex_codec import decode
from edgeloc.drivers.serial_link import LinkCounters, SerialFactory, SerialLink
from edgeloc.errors import DeviceError, DeviceTimeout, Disconnected
from edgeloc.schema import Invalid, key, section

if TYPE_CHECKING:
    import numpy as np
    from numpy.typing import NDArray

__all__ = [
    "AtrvBase",
    "BaseCounters",
    "BaseSettings",
    "BaseStatus",
    "Odometry",
    "OdometryIntegrator",
    "SonarScan",
    "decode",
    "velocity_commands",
]

log = logging.getLogger(__name__)

DEVICE = "base"


@section("base", "iRobot/RWI ATRV-Jr base on the rFLEX controller (odometry, velocity, battery)")
@dataclass(frozen=True)
class BaseSettings:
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
    watchdog_timeout_s: float = key(
        0.5, "stop the base when no velocity command arrived for this long", unit="s", minimum=0.05
    )
    release_brake: bool = key(
        False, "release the brake at start-up (otherwise only on an explicit request)"
    )
    report_period_s: float = key(
        0.1, "period of the controller's odometry reports", unit="s", minimum=0.01, maximum=10.0
    )
    status_period_s: float = key(
        1.0, "how often battery voltage and brake state are requested", unit="s", minimum=0.05
    )
    report_timeout_s: float = key(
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
        if self.report_timeout_s <= self.report_period_s:
            raise Invalid(
                "report_timeout_s",
                f"must exceed report_period_s ({self.report_period_s} s), "
                f"got {self.report_timeout_s}",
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
        self.restarts = 0  # reconnects after which the controller had restarted
        self.reset()

    def reset(self) -> None:
        """Start a new ``odom`` frame at the next report pair."""
        self.x = self.y = self.yaw = 0.0
        self.travelled = self.turned = 0.0
        self._distance: int | None = None  # latest axis-0 counter
        self._velocity = 0
        self._last: tuple[int, int] | None = None  # counters at the last integration
        self._last_time: int | None = None  # the controller's timestamp at the last pair
        self._resuming = False  # the next pair follows a reconnect

    def rebase(self) -> None:
        """Keep the pose but take the next report pair as the new counter baseline."""
        self._distance = None
        self._last = None

    def resume(self) -> None:
        """Keep the pose and the counter baseline across a reconnect of the link.

        A controller that stayed powered kept counting while the line was down: the next
        report pair's difference is the motion made meanwhile, integrated as one step.
        A controller that restarted (its device time went back) restarted its counters
        too: that pair becomes the new baseline (:meth:`rebase`), the motion is lost.
        """
        self._distance = None
        self._resuming = self._last is not None

    def feed(self, report: rflex.SystemReport, stamp: float) -> Odometry | None:
        if report.axis == rflex.AXIS_TRANSLATION:
            self._distance = report.position
            self._velocity = report.velocity
            return None
        if report.axis != rflex.AXIS_ROTATION or self._distance is None:
            return None
        distance, bearing = self._distance, report.position
        if self._resuming:
            self._resuming = False
            if self._last_time is not None and report.timestamp < self._last_time:
                self.restarts += 1
                log.warning("odometry: the controller restarted while disconnected")
                self._last = None
        if self._last is not None:
            dd = rflex.counter_delta(distance, self._last[0]) / self.distance_conversion
            dth = rflex.counter_delta(bearing, self._last[1]) / self.angle_conversion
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
        self._last_time = report.timestamp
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


def battery_volts(report: rflex.StatusReport, power_offset: float) -> float:
    """Volts from the raw centivolts (0 stays 0: the controller has no reading)."""
    return 0.0 if report.battery_raw == 0 else report.battery_raw / 100.0 + power_offset


def sonar_scan(report: rflex.SonarReport, params: BaseSettings, stamp: float) -> SonarScan:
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
    params: BaseSettings,
    *,
    previous: tuple[float, float] = (0.0, 0.0),
) -> bytes:
    """The two MOT_AXIS_SET_DIR packets for ``v`` (m/s) and ``w`` (rad/s, + = CCW).

    Speeds are clamped to ``max_speed``/``max_rotation``; the acceleration field is the
    configured acceleration, or the deceleration when the axis stops, slows down or
    reverses relative to ``previous`` (the last command). The quirks: ``docs/drivers.md``.
    """
    if not (math.isfinite(v) and math.isfinite(w)):
        raise ValueError(f"velocity must be finite, got v={v}, w={w}")
    max_w = math.radians(params.max_rotation)
    v = max(-params.max_speed, min(params.max_speed, v))
    w = max(-max_w, min(max_w, w))
    dconv, aconv = params.distance_conversion, params.angle_conversion

    def slowing(new: float, old: float) -> bool:
        return new == 0.0 or abs(new) < abs(old) or new * old < 0.0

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
    return b"".join(rflex.encode_packet(p, stuffed=params.stuff_commands) for p in packets)


# --------------------------------------------------------------------------- driver

INIT_GAP_S = 0.005  # between start-up packets: the controller may lose back-to-back commands
RECONNECT_INITIAL_S = 0.1  # first back-off after the port vanished
RECONNECT_MAX_S = 2.0  # longest back-off


@dataclass
class BaseCounters(LinkCounters):
    """Link counters plus what the base driver itself counts."""

    frame_errors: int = 0  # packets dropped for length/escape problems (not checksum)
    odometry: int = 0
    status: int = 0
    sonar: int = 0
    glitches: int = 0
    restarts: int = 0  # reconnects to a controller that had restarted (its motion lost)
    velocity_commands: int = 0
    watchdog_stops: int = 0


class AtrvBase(Driver[BaseSettings, Message]):
    """The ATRV-Jr base: a context manager; :meth:`poll` every loop tick.

    Opening sends the start-up sequence (motion defaults, periodic odometry reports for
    both axes, a status request, sonar on if configured, a zero-velocity command, and the
    brake *set* unless ``release_brake``). :meth:`poll` never blocks and never raises for
    a vanished or silent port: it reconnects under bounded exponential back-off, re-sends
    the start-up sequence, and counts what happened in :attr:`counters`. (The start-up
    packets go out :data:`INIT_GAP_S` apart, so the one poll that reconnects takes about
    30 ms: Player found the controller loses commands sent back to back.) The watchdog and
    the stop-and-brake on close: ``docs/drivers.md``.

    :raises DeviceUnavailable: the port cannot be opened (from the constructor).
    """

    counters: BaseCounters

    def __init__(
        self,
        settings: BaseSettings,
        *,
        clock: Clock = MONOTONIC,
        serial_factory: SerialFactory = serial.serial_for_url,
    ) -> None:
        self._closed = True  # until the end of __init__: close() has nothing to undo
        super().__init__(settings, clock=clock)
        self.counters = BaseCounters()
        self._odometry = OdometryIntegrator(
            settings.distance_conversion, settings.angle_conversion, settings.glitch_distance
        )
        self._buf = bytearray()
        self._pending: deque[Message] = deque()
        self._commanded = (0.0, 0.0)
        self._last_command: float | None = None
        self._last_stop: float | None = None
        self._brake_wanted = not settings.release_brake
        self._sonar_on = settings.sonar
        self._last_report = clock.now()
        self._next_status = clock.now()
        self.last_odometry: Odometry | None = None
        self.last_status: BaseStatus | None = None
        self.last_error: DeviceError | None = None
        self._backoff = Backoff(RECONNECT_INITIAL_S, RECONNECT_MAX_S, clock)
        self._link = SerialLink(
            settings.port, settings.baud, DEVICE, clock=clock, serial_factory=serial_factory
        )
        self.device = self._link.device
        with close_on_error(self._link):
            self._initialize(clock.now())
        self._closed = False

    # -- public ------------------------------------------------------------------------------

    @property
    def connected(self) -> bool:
        return self._link.is_open

    @property
    def brake(self) -> bool | None:
        """The brake as the controller last reported it (None before the first status)."""
        return None if self.last_status is None else self.last_status.brake

    @property
    def battery(self) -> float | None:
        """Battery volts last reported (None before the first status)."""
        return None if self.last_status is None else self.last_status.battery

    def poll(self) -> list[Message]:
        """Messages completed since the last call (never blocks)."""
        self._require_open()
        try:
            now = self.clock.now()
            if not self._link.is_open:
                self._reconnect(now)
            if self._link.is_open:
                try:
                    self._buf += self._link.read_available()
                except Disconnected as exc:
                    self._lost(exc)
            messages = list(self._pending)
            self._pending.clear()
            messages += self._ingest(now)
            self._housekeeping(now)
            return messages
        except BaseException:
            self._emergency_stop()
            raise

    def read(self, timeout: float) -> Message:
        """The next message, waiting up to ``timeout`` s.

        :raises DeviceTimeout: nothing arrived in time (silent base, unplugged cable).
        """
        deadline = self.clock.now() + timeout
        while True:
            messages = self.poll()
            if messages:
                self._pending.extend(messages[1:])
                return messages[0]
            left = deadline - self.clock.now()
            if left <= 0:
                self.counters.timeouts += 1
                cause = f"no report within {timeout:.2f} s"
                if self.last_error is not None:
                    cause += f" (last problem: {self.last_error.cause})"
                raise DeviceTimeout(self.device, cause)
            try:
                if self._link.is_open:
                    self._buf += self._link.read_some(min(left, 0.05))
                else:
                    sleep_for(self.clock, min(left, max(self._backoff.wait_left(), 0.01)))
            except Disconnected as exc:
                self._lost(exc)
            except BaseException:
                self._emergency_stop()
                raise

    def set_velocity(self, v: float, w: float) -> None:
        """Command ``v`` m/s forward and ``w`` rad/s counter-clockwise (both clamped).

        Call at the loop rate: after ``watchdog_timeout_s`` without a call the driver stops
        the base itself. A command while the port is down is dropped (the controller's
        failsafe holds the robot) but still counts for the watchdog.

        :raises ValueError: ``v`` or ``w`` is not finite.
        """
        self._require_open()
        wire = velocity_commands(v, w, self.settings, previous=self._commanded)
        self._commanded = (v, w)
        self._last_command = self.clock.now()
        self._last_stop = None
        self.counters.velocity_commands += 1
        self._send(wire)

    def stop(self) -> None:
        """Command zero velocity (a command like any other: it feeds the watchdog)."""
        self.set_velocity(0.0, 0.0)

    def set_brake(self, on: bool) -> None:
        """Set (True) or release (False) the brake; setting it stops the base first."""
        self._require_open()
        self._brake_wanted = on
        if on:
            self._send(velocity_commands(0.0, 0.0, self.settings, previous=self._commanded))
            self._commanded = (0.0, 0.0)
        self._send(self._encode(rflex.brake_set() if on else rflex.brake_release()))

    def set_sonar(self, on: bool) -> None:
        """Start or stop the sonar ring (reports come back as :class:`SonarScan`)."""
        self._require_open()
        self._sonar_on = on
        self._send(self._encode(rflex.sonar_run(on)))

    def close(self) -> None:
        """Stop, brake, switch reports off and close the port (idempotent, never raises
        for a port that is already gone)."""
        if self._closed:
            return
        self._closed = True
        if self._link.is_open:
            try:
                self._send_sequence(self._shutdown_packets())
            except DeviceError as exc:
                log.warning("%s: could not stop and brake on close: %s", self.device, exc)
        self._link.close()

    def __del__(self) -> None:
        if not getattr(self, "_closed", True):
            with contextlib.suppress(Exception):  # interpreter shutdown: nobody to tell
                self.close()

    # -- start-up, shutdown ----------------------------------------------------------------

    def _encode(self, packet: rflex.Packet) -> bytes:
        return rflex.encode_packet(packet, stuffed=self.settings.stuff_commands)

    def _startup_packets(self) -> list[bytes]:
        p = self.settings
        packets = [
            self._encode(rflex.set_defaults()),
            self._encode(rflex.report_request(round(p.report_period_s * 1e6), rflex.BOTH_AXES)),
            self._encode(rflex.status_request()),
        ]
        if self._sonar_on:
            packets.append(self._encode(rflex.sonar_run(True)))
        packets.append(velocity_commands(0.0, 0.0, p, previous=self._commanded))
        packets.append(
            self._encode(rflex.brake_set() if self._brake_wanted else rflex.brake_release())
        )
        return packets

    def _shutdown_packets(self) -> list[bytes]:
        packets = [
            velocity_commands(0.0, 0.0, self.settings, previous=self._commanded),
            self._encode(rflex.brake_set()),
        ]
        if self._sonar_on:
            packets.append(self._encode(rflex.sonar_run(False)))
        packets.append(self._encode(rflex.report_request(0, 0)))
        return packets

    def _initialize(self, now: float, *, reconnect: bool = False) -> None:
        self._buf.clear()
        if reconnect:
            self._odometry.resume()  # the counters kept counting: catch up (or restart)
        else:
            self._odometry.rebase()
        self._send_sequence(self._startup_packets())
        self._commanded = (0.0, 0.0)
        self._last_report = now
        self._next_status = now + self.settings.status_period_s

    def _send_sequence(self, packets: Sequence[bytes]) -> None:
        for i, wire in enumerate(packets):
            if i:
                sleep_for(self.clock, INIT_GAP_S)
            self._link.write(wire)
            self.counters.bytes_out += len(wire)

    def _emergency_stop(self) -> None:
        """Best effort stop and brake on an unexpected exception path (never raises)."""
        if self._closed or not self._link.is_open:
            return
        try:
            for wire in self._shutdown_packets()[:2]:
                self._link.write(wire)
        except DeviceError as exc:
            log.warning("%s: emergency stop failed: %s", self.device, exc)

    # -- I/O ---------------------------------------------------------------------------------

    def _require_open(self) -> None:
        if self._closed:
            raise Disconnected(self.device, "driver is closed")

    def _send(self, wire: bytes) -> None:
        if not self._link.is_open:
            return
        try:
            self._link.write(wire)
            self.counters.bytes_out += len(wire)
        except Disconnected as exc:
            self._lost(exc)

    def _lost(self, exc: DeviceError) -> None:
        self.last_error = exc
        self.counters.disconnects += 1
        self._link.close()
        self._buf.clear()
        self._backoff.failed()
        log.warning("%s: %s; reconnecting", self.device, exc.cause)

    def _reconnect(self, now: float) -> None:
        if not self._backoff.ready():
            return
        try:
            self._link.open()
            self._initialize(now, reconnect=True)
        except DeviceError as exc:
            self._link.close()
            self.last_error = exc
            delay = self._backoff.failed()
            log.debug("%s: reconnect failed (%s), next try in %.1f s", self.device, exc, delay)
            return
        self._backoff.succeeded()
        self.counters.reconnects += 1
        log.info("%s: reconnected", self.device)

    def _ingest(self, now: float) -> list[Message]:
        buf = self._buf
        messages: list[Message] = []
        pos = 0
        for pos, step in rflex.iter_decoded(buf):
            if step.packet is None:
                if step.error == "checksum":
                    self.counters.checksum_errors += 1
                elif step.error != "garbage":
                    self.counters.frame_errors += 1
                self.counters.dropped_bytes += step.consumed
                continue
            self.counters.frames += 1
            # the packet's last byte arrived before everything still behind it in the read
            stamp = now - self._link.transmission_delay(len(buf) - pos)
            message = self._message(step.packet, now, stamp)
            if message is not None:
                messages.append(message)
        self.counters.bytes_in += pos
        del buf[:pos]
        return messages

    def _message(self, packet: rflex.Packet, now: float, stamp: float) -> Message | None:
        report = rflex.parse_report(packet)
        if isinstance(report, rflex.SystemReport):
            self._last_report = now
            self.last_error = None  # reports flow again
            odometry = self._odometry.feed(report, stamp)
            self.counters.glitches = self._odometry.glitches
            self.counters.restarts = self._odometry.restarts
            if odometry is not None:
                self.counters.odometry += 1
                self.last_odometry = odometry
            return odometry
        if isinstance(report, rflex.StatusReport):
            status = BaseStatus(
                battery_volts(report, self.settings.power_offset),
                report.brake,
                report.timestamp,
                stamp,
            )
            self.counters.status += 1
            self.last_status = status
            return status
        if isinstance(report, rflex.SonarReport) and self._sonar_on:
            self.counters.sonar += 1
            return sonar_scan(report, self.settings, stamp)
        return None

    def _housekeeping(self, now: float) -> None:
        if not self._link.is_open:
            return
        p = self.settings
        if now >= self._next_status:
            self._next_status = now + p.status_period_s
            self._send(self._encode(rflex.status_request()))
        stale = self._last_command is not None and now - self._last_command > p.watchdog_timeout_s
        if stale and (self._last_stop is None or now - self._last_stop >= p.watchdog_timeout_s):
            if self._commanded != (0.0, 0.0):
                self.counters.watchdog_stops += 1
                log.warning("%s: no velocity command for %.2f s: stopping", self.device,
                            now - self._last_command)  # fmt: skip
            self._send(velocity_commands(0.0, 0.0, p, previous=self._commanded))
            self._commanded = (0.0, 0.0)
            self._last_stop = now
        if self._link.is_open and now - self._last_report > p.report_timeout_s:
            self.counters.timeouts += 1
            silence = DeviceTimeout(
                self.device, f"no odometry report for {now - self._last_report:.1f} s"
            )
            log.warning("%s: %s; reopening", self.device, silence.cause)
            self._link.close()
            self._backoff.succeeded()  # reopen right away, back off only if that fails
            self._reconnect(now)
            self.last_error = silence
            self._last_report = now
