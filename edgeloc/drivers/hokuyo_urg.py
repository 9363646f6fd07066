"""Hokuyo URG-04LX driver: :class:`HokuyoUrg`, a :class:`~edgeloc.drivers.driver.Driver`
speaking SCIP 2.0 over any pyserial URL.

``HokuyoUrg(UrgSettings(...), clock=MONOTONIC)`` opens the port and runs the start-up (stop
a stream, leave SCIP 1.1 or time-adjust mode, find and set the RS-232 rate, identify with
VV/PP/II, synchronise the clock with TM, stream with MD; ``docs/protocols/hokuyo-urg.md``
§5), each command tried ``startup_attempts`` times; failures raise
:class:`~edgeloc.errors.DeviceUnavailable`, :class:`~edgeloc.errors.DeviceTimeout` or
:class:`~edgeloc.errors.ProtocolError` naming the device and the command.
:meth:`HokuyoUrg.poll` never blocks and never raises for device trouble: a disconnect or a
stalled stream reopens and restarts under back-off, counted in :attr:`HokuyoUrg.counters`.
Only whole, checksum-clean scans are delivered. :func:`decode` is the codec's.
How it works: ``docs/drivers.md`` (Hokuyo URG-04LX); by hand: ``edgeloc probe hokuyo PORT``.
"""

from __future__ import annotations

import contextlib
import dataclasses
import logging
import math
import statistics
from collections import deque
from collections.abc import Generator
from dataclasses import dataclass

import serial

from edgeloc.clock import MONOTONIC, Backoff, Clock, sleep_for
from edgeloc.drivers import hokuyo_urg_codec as codec
from edgeloc.drivers.driver import Driver, close_on_error
from edgeloc.drivers.hokuyo_urg_codec import decode
from edgeloc.drivers.serial_link import LinkCounters, SerialFactory, SerialLink
from edgeloc.errors import DeviceError, DeviceTimeout, Disconnected, ProtocolError
from edgeloc.schema import Invalid, key, section

__all__ = ["HokuyoUrg", "UrgCounters", "UrgInfo", "UrgSettings", "decode"]

log = logging.getLogger(__name__)

USB_BITS_PER_SECOND = 12_000_000  # USB full speed; the CDC port ignores the baud setting
STALL_REPEATS = 3  # the same timestamp this often = the sensor stalled (hokuyo_node)
INFO_REPLY_BYTES = 320  # the longest start-up reply (II with its SCSP/SBPS texts is ~250)
SCAN_REPLY_BYTES = 2200  # a full MD scan message (2140 bytes) still on its way
PROBE_ATTEMPTS = 2  # QT tries at each other RS-232 rate (the first may meet line junk)
SCAN_PERIOD_S = codec.SCAN_PERIOD_S


@section("hokuyo", "Hokuyo URG-04LX laser (SCIP 2.0; USB CDC-ACM or RS-232)")
@dataclass(frozen=True)
class UrgSettings:
    enabled: bool = key(True, "use this laser")
    port: str = key(
        "/dev/ttyACM0",
        "serial port or pyserial URL (/dev/serial/by-id/…, spy://…, rfc2217://…, urg04lx://)",
    )
    usb: bool = key(
        True, "connected by USB (the sensor ignores the baud rate); false = the RS-232 port "
        "(the sensor is found at any SS rate and switched to baudrate)",
    )  # fmt: skip
    baudrate: int = key(
        19200,
        "line rate (RS-232: one of 19200 38400 57600 115200 250000 500000 750000, "
        "power-up 19200; any value works on USB)",
        unit="bit/s",
        minimum=1200,
    )
    first_step: int = key(44, "first step to measure (44 = -119.5°, 384 = ahead)", minimum=0)
    last_step: int = key(725, "last step to measure (725 = +119.9°)", maximum=768)
    cluster: int = key(
        1, "adjacent steps merged into one value (the sensor keeps the nearest)", minimum=1,
        maximum=99,
    )  # fmt: skip
    skip: int = key(
        0, "scans skipped between transmitted scans (0 = all, 10 Hz)", minimum=0, maximum=9
    )
    scan_count: int = key(
        0, "scans per MD request; 0 = unlimited until QT, else re-issued as it runs out",
        minimum=0, maximum=99,
    )  # fmt: skip
    model: str = key(
        "URG-04LX", "text the PP MODL line must contain (empty = accept any SCIP 2.0 sensor)"
    )
    timeout_s: float = key(
        0.5, "no data for this long while streaming (or 4x as long without an intact scan) "
        "= stalled: reopen and restart", unit="s",
        minimum=0.05,
    )  # fmt: skip
    reply_timeout_s: float = key(
        0.3, "wait this long for each start-up reply", unit="s", minimum=0.01
    )
    startup_attempts: int = key(
        3, "tries per start-up command (a garbled, missing or refused reply is retried)",
        minimum=1, maximum=10,
    )  # fmt: skip
    time_sync_samples: int = key(
        5, "TM1 round trips for the sensor clock offset (median)", minimum=1, maximum=50
    )
    reconnect_initial_s: float = key(0.1, "first reconnect delay", unit="s", minimum=0.001)
    reconnect_max_s: float = key(5.0, "longest reconnect delay (doubling)", unit="s", minimum=0.01)

    def check(self) -> None:
        if self.first_step > self.last_step:
            raise Invalid("first_step", f"{self.first_step} is after last_step {self.last_step}")
        if self.reconnect_initial_s > self.reconnect_max_s:
            raise Invalid("reconnect_initial_s", "must not exceed reconnect_max_s")
        if not self.usb and self.baudrate not in codec.SS_RATES:
            raise Invalid(
                "baudrate",
                f"{self.baudrate} is not an RS-232 rate of the sensor "
                f"({', '.join(map(str, codec.SS_RATES))}); on USB set usb = true",
            )


@dataclass(frozen=True)
class UrgInfo:
    """What the sensor said about itself at start-up (VV, PP, II)."""

    version: dict[str, str]
    parameters: dict[str, str]
    status: dict[str, str]
    scip1_boot: bool  #: it answered in SCIP 1.1 and was switched to 2.0

    @property
    def model(self) -> str:
        return self.parameters.get("MODL", "")

    @property
    def serial(self) -> str:
        return self.version.get("SERI", "")


@dataclass
class UrgCounters(LinkCounters):
    """Link counters plus the URG's own (``frames`` counts every decoded reply)."""

    scans: int = 0
    malformed: int = 0  #: replies with good sums but an impossible layout
    device_errors: int = 0  #: MD refused or interrupted by the sensor (status ≠ 00/99)
    stalls: int = 0  #: the same scan timestamp three times in a row
    stale_replies: int = 0  #: replies nobody was waiting for (e.g. scans during start-up)
    startup_retries: int = 0  #: start-up commands sent again after a bad or missing reply


@dataclass(frozen=True)
class _Exchange:
    """A start-up command's outcome: its reply (None = none before the deadline)."""

    reply: codec.Reply | None
    sent: float
    received: float


@dataclass(frozen=True)
class _Answer:
    """A start-up command answered with an accepted status."""

    reply: codec.Reply
    sent: float
    received: float


Handshake = Generator[bytes, _Exchange, None]


class HokuyoUrg(Driver[UrgSettings, codec.Scan]):
    """A URG-04LX streaming scans. Opens, configures and starts on construction.

    ``clock`` is the host time base every timestamp and wait uses; ``serial_factory``
    replaces :func:`serial.serial_for_url` (tests).
    """

    counters: UrgCounters

    def __init__(
        self,
        settings: UrgSettings,
        *,
        clock: Clock = MONOTONIC,
        serial_factory: SerialFactory = serial.serial_for_url,
    ) -> None:
        super().__init__(settings, clock=clock)
        self.counters = UrgCounters()
        self._deframer = codec.Deframer()
        self._ready: deque[codec.Scan] = deque()
        self._backoff = Backoff(settings.reconnect_initial_s, settings.reconnect_max_s, clock)
        self.info: UrgInfo | None = None
        self.last_error: DeviceError | None = None
        self._handshake: Handshake | None = None
        self._pending: tuple[bytes, float] | None = None  # command line, sent at
        self._streaming = False
        self._offset: float | None = None  # host seconds − sensor seconds
        self._sync_ms = 0
        self._sync_host = 0.0
        self._last_scan_at = 0.0
        self._last_rx_at = 0.0
        self._last_stamp = -1
        self._same_stamp = 0
        self._closed = True  # until the start-up sequence has succeeded
        # with a skip, scans come (skip+1) periods apart: never call that a stall
        self._stall_after = max(settings.timeout_s, 2 * (settings.skip + 1) * SCAN_PERIOD_S)
        self._md = codec.encode_md(
            settings.first_step,
            settings.last_step,
            settings.cluster,
            settings.skip,
            settings.scan_count,
        )
        self._link = SerialLink(
            settings.port,
            settings.baudrate,
            codec.DEVICE,
            clock=clock,
            serial_factory=serial_factory,
        )
        self.device = self._link.device
        with close_on_error(self._link):
            self._start_blocking()
        self._closed = False

    # -- lifecycle -----------------------------------------------------------------------------

    def close(self) -> None:
        """Stop streaming (best effort) and close the port; idempotent."""
        if self._closed:
            return
        self._closed = True
        if self._link.is_open:
            with contextlib.suppress(DeviceError):  # already gone: closing is all that is left
                self._link.write(codec.encode_qt())
        self._link.close()

    @property
    def streaming(self) -> bool:
        return self._streaming

    @property
    def clock_offset(self) -> float | None:
        """Host monotonic seconds minus sensor seconds, from the last TM sync."""
        return self._offset

    # -- scans -----------------------------------------------------------------------------------

    def poll(self) -> list[codec.Scan]:
        """Every scan completed since the last call; never blocks, never raises for faults."""
        self._pump(0.0)
        out = list(self._ready)
        self._ready.clear()
        return out

    def read(self, timeout: float = 1.0) -> codec.Scan:
        """The next scan, waiting up to ``timeout`` s (DeviceTimeout naming the cause)."""
        deadline = self.clock.now() + timeout
        while not self._ready:
            left = deadline - self.clock.now()
            if left <= 0:
                cause = f"no scan within {timeout:g} s"
                if self.last_error is not None:
                    cause += f" (last problem: {self.last_error.cause})"
                raise DeviceTimeout(self.device, cause)
            self._pump(min(left, 0.05))
        return self._ready.popleft()

    # -- the engine ------------------------------------------------------------------------------

    def _pump(self, wait: float) -> None:
        if self._closed:
            raise Disconnected(self.device, "driver is closed")
        if not self._link.is_open:
            self._reconnect()
            if not self._link.is_open:
                if wait > 0:
                    sleep_for(self.clock, min(wait, max(self._backoff.wait_left(), 0.001)))
                return
        try:
            data = self._link.read_some(wait) if wait > 0 else self._link.read_available()
            now = self.clock.now()
            self._receive(data, now)
            self._check_deadlines(now)
        except DeviceError as exc:
            self._lost(exc)

    def _receive(self, data: bytes, now: float) -> None:
        if data:
            self.counters.bytes_in += len(data)
            self._last_rx_at = now
        for message in self._deframer.feed(data):
            self.counters.frames += 1
            self._handle(message, now)
        self.counters.dropped_bytes = self._deframer.dropped_bytes
        self.counters.checksum_errors = self._deframer.checksum_errors
        self.counters.malformed = self._deframer.malformed

    def _handle(self, message: codec.Message, now: float) -> None:
        if self._handshake is not None:
            if (
                isinstance(message, codec.Reply)
                and self._pending is not None
                and message.echo.encode("latin-1") + b"\n" == self._pending[0]
            ):
                self._advance(_Exchange(message, self._pending[1], now))
            else:
                self.counters.stale_replies += 1
            return
        if isinstance(message, codec.Scan):
            self._accept_scan(message, now)
        elif message.command in ("MD", "MS"):
            if message.status != "00":
                self.counters.device_errors += 1
                log.warning(
                    "%s: MD answered %s (%s); re-issuing",
                    self.device,
                    message.status,
                    codec.status_text(message.status),
                )
                self._send(self._md)
        else:
            self.counters.stale_replies += 1

    def _accept_scan(self, scan: codec.Scan, now: float) -> None:
        p = self.settings
        if (scan.first_step, scan.last_step, scan.cluster) != (
            p.first_step,
            p.last_step,
            max(p.cluster, 1),
        ):
            self.counters.stale_replies += 1  # from an earlier request
            return
        if scan.timestamp == self._last_stamp:
            self._same_stamp += 1
            if self._same_stamp >= STALL_REPEATS - 1:
                self.counters.stalls += 1
                raise DeviceTimeout(self.device, f"timestamp stuck at {scan.timestamp} ms")
        else:
            self._same_stamp = 0
        self._last_stamp = scan.timestamp
        self._last_scan_at = now
        wire_bytes = _wire_length(scan)
        delay = (
            wire_bytes * 8 / USB_BITS_PER_SECOND
            if p.usb
            else self._link.transmission_delay(wire_bytes)
        )
        device_ms = self._unwrap(scan.timestamp, now)
        sensor_time = device_ms / 1000.0 + self._offset if self._offset is not None else math.nan
        geometry = {}
        if self.info is not None:
            pp = self.info.parameters
            geometry = {
                "front_step": int(pp.get("AFRT", scan.front_step)),
                "steps_per_turn": int(pp.get("ARES", scan.steps_per_turn)),
            }
        self._ready.append(
            dataclasses.replace(
                scan,
                device_time_ms=device_ms,
                host_time=now - delay,
                sensor_time=sensor_time,
                **geometry,
            )
        )
        self.counters.scans += 1
        if p.scan_count and scan.remaining == 0:
            self._send(self._md)

    def _unwrap(self, stamp: int, now: float) -> int:
        """24-bit sensor ms → ms since the sync epoch: the wrap closest to the host's guess."""
        expected = self._sync_ms + (now - self._sync_host) * 1000.0
        wraps = round((expected - stamp) / codec.TIMESTAMP_MODULUS)
        return stamp + wraps * codec.TIMESTAMP_MODULUS

    def _check_deadlines(self, now: float) -> None:
        if self._handshake is not None and self._pending is not None:
            if now - self._pending[1] > self._reply_wait(self._pending[0]):
                self._advance(_Exchange(None, self._pending[1], now))
        elif self._streaming:
            # Silence means stalled or reset (restart it); bytes that never make a good scan
            # (a very noisy line) only call for a restart after much longer.
            silent = now - self._last_rx_at
            if silent > self._stall_after or now - self._last_scan_at > 4 * self._stall_after:
                self.counters.timeouts += 1
                what = (
                    f"no data for {silent:.2f} s"
                    if silent > self._stall_after
                    else (f"no intact scan for {now - self._last_scan_at:.2f} s")
                )
                raise DeviceTimeout(self.device, f"{what} while streaming")

    def _send(self, command: bytes) -> None:
        self._link.write(command)
        self.counters.bytes_out += len(command)

    def _lost(self, exc: DeviceError) -> None:
        """Close after a failure and let the back-off schedule the next attempt."""
        self.last_error = exc
        if isinstance(exc, Disconnected):
            self.counters.disconnects += 1
        log.warning("%s: %s; reconnecting", self.device, exc.cause)
        self._link.close()
        self._streaming = False
        self._handshake = None
        self._pending = None
        self._deframer.clear()  # a half reply must never join the next connection's bytes
        self._backoff.failed()

    def _reconnect(self) -> None:
        if not self._backoff.ready():
            return
        try:
            self._link.open()
            self._deframer.clear()
            self._begin_handshake()
        except DeviceError as exc:
            self.last_error = exc
            self._link.close()
            self._backoff.failed()

    # -- start-up sequence ---------------------------------------------------------------------

    def _begin_handshake(self) -> None:
        self._streaming = False
        self._handshake = self._startup()
        self._advance(None)

    def _advance(self, exchange: _Exchange | None) -> None:
        """Feed the start-up generator one outcome; send its next command or finish."""
        assert self._handshake is not None
        try:
            command = next(self._handshake) if exchange is None else self._handshake.send(exchange)
        except StopIteration:
            self._handshake = None
            self._pending = None
            self._streaming = True
            self._last_scan_at = self._last_rx_at = self.clock.now()
            self._last_stamp, self._same_stamp = -1, 0
            if self.counters.reconnects or self._backoff.failures:
                self.counters.reconnects += 1
                log.info("%s: reconnected, streaming", self.device)
            self._backoff.succeeded()
            self.last_error = None
            return
        self._send(command)
        self._pending = (command, self.clock.now())

    def _reply_wait(self, command: bytes) -> float:
        """How long to wait for the reply to ``command``: ``reply_timeout_s``, plus on RS-232
        the reply's time on the wire (a QT may also wait behind a scan in flight)."""
        if self.settings.usb:
            return self.settings.reply_timeout_s
        size = SCAN_REPLY_BYTES if command.startswith(b"QT") else INFO_REPLY_BYTES
        return self.settings.reply_timeout_s + self._link.transmission_delay(size)

    def _start_blocking(self) -> None:
        """Run the start-up sequence to the end, waiting on the port (constructor)."""
        self._begin_handshake()
        while self._handshake is not None:
            data = self._link.read_some(0.02)
            now = self.clock.now()
            self._receive(data, now)
            self._check_deadlines(now)
        self._backoff.succeeded()

    def _startup(self) -> Handshake:
        p = self.settings
        reply = yield from self._find_sensor()
        scip1 = reply.scip1
        if scip1:
            # a retry after a lost "0" reply finds the unit already in 2.0: "0E"
            yield from self._ask(
                codec.encode_scip2(), "SCIP2.0", ("0", "0E"),
                hint="firmware before 3.x cannot switch to SCIP 2.0",
            )  # fmt: skip
        elif reply.status == "0E":  # left in time-adjust mode by an earlier crash
            yield from self._ask(codec.encode_tm(2), "TM2", ("00", "03"))
        if scip1 or reply.status != "00":
            yield from self._ask(codec.encode_qt(), "QT", ("00",))
        if not p.usb and self._link.baudrate != p.baudrate:
            yield from self._ask(codec.encode_ss(p.baudrate), "SS", ("00", "03"))
            self._link.set_baudrate(p.baudrate)  # the unit switches once its reply is out
            yield from self._ask(codec.encode_qt(), "QT", ("00",))
        version = (yield from self._ask(codec.encode_vv(), "VV", ("00",))).reply
        if version.bad_sums:
            log.warning("%s: VV reply has %d bad sums (known firmware quirk)", self.device,
                        version.bad_sums)  # fmt: skip
        parameters = (yield from self._ask(codec.encode_pp(), "PP", ("00",))).reply.params()
        status = (yield from self._ask(codec.encode_ii(), "II", ("00",))).reply.params()
        model = parameters.get("MODL", "")
        if p.model and p.model not in model:
            raise ProtocolError(self.device, f"expected a {p.model}, the sensor says {model!r}")
        amin = int(parameters.get("AMIN", 0))
        amax = int(parameters.get("AMAX", 768))
        if not amin <= p.first_step <= p.last_step <= amax:
            raise ProtocolError(
                self.device,
                f"steps {p.first_step}..{p.last_step} outside the measurable {amin}..{amax}",
            )
        self.info = UrgInfo(dict(version.params()), parameters, status, scip1)
        yield from self._time_sync()
        yield from self._ask(self._md, "MD", ("00",))

    def _find_sensor(self) -> Generator[bytes, _Exchange, codec.Reply]:
        """QT until something answers: at ``baudrate``, then (RS-232) at the other rates."""
        p = self.settings
        rates = [p.baudrate]
        if not p.usb:
            rates += [r for r in codec.SS_RATES if r != p.baudrate]
        for i, rate in enumerate(rates):
            if rate != self._link.baudrate:
                self._link.set_baudrate(rate)
            for attempt in range(p.startup_attempts if i == 0 else PROBE_ATTEMPTS):
                if attempt:
                    self.counters.startup_retries += 1
                    self._deframer.clear()
                reply = (yield codec.encode_qt()).reply
                if reply is not None:
                    if rate != p.baudrate:
                        log.info("%s: found at %d Bd, not %d", self.device, rate, p.baudrate)
                    return reply
        if p.usb:
            cause = (
                f"no answer to QT ({p.startup_attempts} × {p.reply_timeout_s:g} s): "
                "powered, right port?"
            )
        else:
            cause = (
                f"no answer to QT at {', '.join(map(str, rates))} Bd: powered, right port, "
                "the RS-232 port (else set usb = true)?"
            )
        self._link.set_baudrate(p.baudrate)
        raise DeviceTimeout(self.device, cause)

    def _ask(
        self, command: bytes, what: str, ok: tuple[str, ...], hint: str = ""
    ) -> Generator[bytes, _Exchange, _Answer]:
        """Send ``command`` until it is answered with a status in ``ok`` (at most
        ``startup_attempts`` times); the error names the device and ``what``."""
        attempts = self.settings.startup_attempts
        last: codec.Reply | None = None
        for attempt in range(attempts):
            if attempt:
                self.counters.startup_retries += 1
                self._deframer.clear()  # a half reply must not swallow the next one
            exchange = yield command
            if exchange.reply is not None and exchange.reply.status in ok:
                return _Answer(exchange.reply, exchange.sent, exchange.received)
            last = exchange.reply or last
        tail = f" ({hint})" if hint else ""
        if last is None:
            raise DeviceTimeout(
                self.device,
                f"no intact reply to {what} in {attempts} attempts "
                f"({round(self._reply_wait(command), 3):g} s each; line noise or a stuck "
                f"sensor?){tail}",
            )
        raise ProtocolError(
            self.device,
            f"{what} answered {last.status} ({codec.status_text(last.status)}) "
            f"in {attempts} attempts{tail}",
        )

    def _time_sync(self) -> Handshake:
        yield from self._ask(codec.encode_tm(0), "TM0", ("00", "02"))
        samples: list[tuple[float, int]] = []
        previous = None
        wraps = 0
        for _ in range(self.settings.time_sync_samples):
            ex = yield from self._ask(codec.encode_tm(1), "TM1", ("00",))
            stamp = codec.decode_time(ex.reply)
            if previous is not None and stamp < previous - codec.TIMESTAMP_MODULUS // 2:
                wraps += 1
            previous = stamp
            samples.append(((ex.sent + ex.received) / 2.0, stamp + wraps * codec.TIMESTAMP_MODULUS))
        yield from self._ask(codec.encode_tm(2), "TM2", ("00", "03"))
        self._offset = statistics.median(host - ms / 1000.0 for host, ms in samples)
        self._sync_host, self._sync_ms = samples[0]


def _wire_length(scan: codec.Scan) -> int:
    """Bytes the scan message took on the wire (for the transmission-delay correction)."""
    width = 3 if scan.command in ("MD", "GD") else 2
    chars = len(scan.raw) * width
    lines = -(-chars // 64)
    echo = 15 if scan.command in ("MD", "MS") else 12
    tag = len(scan.tag) + 1 if scan.tag else 0
    return echo + tag + 1 + 4 + 6 + chars + 2 * lines + 1
