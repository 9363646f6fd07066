"""SICK LMS200 driver: finds the baud, configures the scanner, streams scans, survives faults.

Usage::

    with Lms200("/dev/ttyUSB0", baud=38400, angle=180, resolution=0.5, units="mm") as sick:
        scan = sick.read(timeout=1.0)      # tools: block for the next scan
        scans = sick.poll()                # the runtime loop: never blocks, never raises

Construction opens the port and initialises the scanner (blocking, a few seconds at
most; raises :class:`~edgeloc.errors.DeviceUnavailable`, :class:`~edgeloc.errors.
DeviceTimeout` or :class:`~edgeloc.errors.ProtocolError` naming the port and the cause):

1. find the LMS's current baud: at each of the configured rate, 9600, 38400, 19200 and
   500000 Bd send ``20 25`` (stop any stream) and wait for its ``A0`` reply; a valid
   telegram of any kind also proves the rate (a scanner left streaming);
2. switch to the configured baud (``A0`` arrives at the old rate, then the host follows
   and verifies with a ``31`` status request);
3. set the variant (``3B``), then read the configuration (``74``) and only if the unit or
   measuring mode differ enter setup mode and write it (``77``, an EEPROM write);
4. start continuous output (``20 24``).

After that :meth:`Lms200.poll` returns completed scans. A disconnect (USB unplug), a
power-up telegram (the LMS rebooted, back at 9600 Bd) or a stream that stops for
``scan_timeout`` restarts the whole sequence without blocking: the port is reopened under
a bounded exponential :class:`~edgeloc.drivers.serial_link.Backoff` and the steps advance
a little on every ``poll()``. Nothing half-received is ever delivered. ``counters`` counts
every fault for the status line.

Each scan's ``stamp`` is the host time at which the LMS began sending it: the time the
chunk holding its end was read, less the wire time of everything from its first byte to
the end of that chunk at the current baud.
"""

from __future__ import annotations

import contextlib
import logging
import time
from collections import deque
from collections.abc import Callable, Generator, Iterator
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
import serial

from edgeloc.drivers import sick_lms200_codec as codec
from edgeloc.drivers.serial_link import Backoff, LinkCounters, SerialLink
from edgeloc.drivers.sick_lms200_codec import (
    Ack,
    DeviceStatus,
    Message,
    Nak,
    Scan,
    Telegram,
    crc16,
    decode,
    encode_baud,
    encode_errors_request,
    encode_read_config,
    encode_request_scan,
    encode_reset,
    encode_setup_mode,
    encode_start_stream,
    encode_status_request,
    encode_stop_stream,
    encode_type_request,
    encode_variant,
    encode_write_config,
    parse_status,
)
from edgeloc.errors import (
    DeviceError,
    DeviceTimeout,
    DeviceUnavailable,
    Disconnected,
    FrameError,
    ProtocolError,
)
from edgeloc.schema import Invalid, key, section

__all__ = [
    "Ack",
    "DeviceStatus",
    "Lms200",
    "Message",
    "Nak",
    "Scan",
    "SickCounters",
    "SickSettings",
    "Telegram",
    "crc16",
    "decode",
    "encode_baud",
    "encode_errors_request",
    "encode_read_config",
    "encode_request_scan",
    "encode_reset",
    "encode_setup_mode",
    "encode_start_stream",
    "encode_status_request",
    "encode_stop_stream",
    "encode_type_request",
    "encode_variant",
    "encode_write_config",
]

log = logging.getLogger(__name__)

DETECT_ORDER = (9600, 38400, 19200, 500000)
LONGEST_STREAM_FRAME = 812  # a 401-value scan: what may be in flight before a reply
NAK_BACKOFF_S = 0.03
HOST_BYTE_GAP_500K = 60e-6  # the LMS needs ≥ 55 µs between host bytes at 500 kBd
CONFIG_WRITE_TIMEOUT_S = 15.0  # EEPROM write: ≈ 7 s on real units, sicktoolbox waits 15
# measuring mode and unit per configured unit: mm → 32 m range in mm (mode 06), cm → 80 m
MODE_FOR_UNITS = {"mm": (0x06, 1), "cm": (0x00, 0)}


@section("sick", "SICK LMS200 laser scanner on a serial port (RS-232/RS-422)")
@dataclass(frozen=True)
class SickSettings:
    enabled: bool = key(True, "use the SICK LMS200")
    port: str = key(
        "/dev/ttyUSB0",
        "serial port or pyserial URL: /dev/serial/by-id/…, spy://…, rfc2217://…, "
        "or an emulator (lms200://, /dev/pts/N from `edgeloc emulate sick`)",
    )
    baud: int = key(
        38400,
        "session baud the driver switches to (500000 needs RS-422)",
        unit="Bd",
        choices=codec.BAUD_RATES,
    )
    angle: int = key(180, "scan angle", unit="deg", choices=(100, 180))
    resolution: float = key(0.5, "angular resolution", unit="deg", choices=(0.25, 0.5, 1.0))
    units: str = key(
        "mm",
        "distance unit: mm = 1 mm steps up to 32 m (measuring mode 06), "
        "cm = 1 cm steps up to 80 m (mode 00)",
        choices=("mm", "cm"),
    )
    password: str = key("SICK_LMS", "installation-mode password (8 characters)")
    reply_timeout: float = key(
        0.5, "wait for a reply, on top of one telegram's wire time", unit="s", minimum=0.01
    )
    scan_timeout: float = key(
        1.0, "no scan for this long while streaming: re-initialise", unit="s", minimum=0.05
    )
    reconnect_initial: float = key(0.2, "first wait before reopening", unit="s", minimum=0.01)
    reconnect_max: float = key(5.0, "longest wait between reopen attempts", unit="s", minimum=0.01)

    def check(self) -> None:
        if self.angle == 180 and self.resolution == 0.25:
            raise Invalid("resolution", "0.25 needs angle = 100 (the LMS refuses 180°/0.25°)")
        if len(self.password) != 8:
            raise Invalid("password", f"must be 8 characters, got {len(self.password)}")
        if self.reconnect_initial > self.reconnect_max:
            raise Invalid("reconnect_initial", "must not exceed reconnect_max")


@dataclass
class SickCounters(LinkCounters):
    """Link counters plus the LMS's own (``as_dict()`` for status)."""

    scans: int = 0  #: scans delivered
    bad_scans: int = 0  #: scans whose status said error or implausible values
    naks: int = 0  #: host telegrams the LMS rejected (then resent)
    power_ups: int = 0  #: power-on telegrams seen (the LMS rebooted)
    sessions: int = 0  #: initialisations started
    config_writes: int = 0  #: EEPROM writes (units/measuring mode changed)
    detected_baud: int = 0  #: baud the LMS was found at, last time


Session = Generator[None, None, Any]


class Lms200:
    """A SICK LMS200 streaming scans (see the module docstring)."""

    STARTING = "starting"
    STREAMING = "streaming"
    RECONNECTING = "reconnecting"
    CLOSED = "closed"

    def __init__(
        self,
        port: str,
        *,
        baud: int = 38400,
        angle: int = 180,
        resolution: float = 0.5,
        units: str = "mm",
        password: str = "SICK_LMS",
        reply_timeout: float = 0.5,
        scan_timeout: float = 1.0,
        reconnect_initial: float = 0.2,
        reconnect_max: float = 5.0,
        settle: float = 0.1,
        clock: Callable[[], float] = time.monotonic,
        serial_factory: Callable[..., Any] = serial.serial_for_url,
    ) -> None:
        SickSettings(
            port=port,
            baud=baud,
            angle=angle,
            resolution=resolution,
            units=units,
            password=password,
        ).check()
        if baud not in codec.BAUD_CODES:
            raise ValueError(f"baud {baud}: the LMS200 talks at {codec.BAUD_RATES}")
        if units not in MODE_FOR_UNITS:
            raise ValueError(f"units {units!r}: mm or cm")
        if (angle, resolution) not in codec.VARIANTS:
            raise ValueError(f"no LMS200 variant {angle}°/{resolution}°: {codec.VARIANTS}")
        self.port = port
        self.baud = baud
        self.angle = angle
        self.resolution = resolution
        self.units = units
        self.password = password.encode("ascii")
        self.reply_timeout = reply_timeout
        self.scan_timeout = scan_timeout
        self.settle = settle
        self._clock = clock
        self.counters = SickCounters()
        self.status: DeviceStatus | None = None
        self.state = self.STARTING
        self.last_error = ""
        self._buf = bytearray()
        self._scans: deque[Scan] = deque()
        self._replies: list[Telegram] = []
        self._nak = False
        self._seen_telegram = False
        self._distance_bits = 13
        self._session: Iterator[None] | None = None
        self._last_scan = clock()
        self._backoff = Backoff(reconnect_initial, reconnect_max, clock)
        self.link = SerialLink(port, 9600, "sick", clock=clock, serial_factory=serial_factory)
        self.device = self.link.device
        try:
            self.connect()
        except BaseException:
            self.link.close()
            self.state = self.CLOSED
            raise

    @classmethod
    def from_settings(cls, settings: SickSettings, **kwargs: Any) -> Lms200:
        return cls(
            settings.port,
            baud=settings.baud,
            angle=settings.angle,
            resolution=settings.resolution,
            units=settings.units,
            password=settings.password,
            reply_timeout=settings.reply_timeout,
            scan_timeout=settings.scan_timeout,
            reconnect_initial=settings.reconnect_initial,
            reconnect_max=settings.reconnect_max,
            **kwargs,
        )

    # -- public ------------------------------------------------------------------------------

    def connect(self) -> None:
        """(Re)initialise now, blocking until streaming; raises the cause if it cannot."""
        self.link.open()
        self._start_session()
        while self._session is not None:
            data = self.link.read_some(0.005)
            self._advance(data, self._clock())

    def poll(self) -> list[Scan]:
        """Scans completed since the last call; never blocks, never raises a DeviceError
        (faults are handled here and counted in :attr:`counters`)."""
        self._step(0.0)
        return self._take()

    def read(self, timeout: float = 1.0) -> Scan:
        """The next scan, waiting up to ``timeout`` s (reconnecting meanwhile if needed)."""
        if self.state == self.CLOSED:
            raise DeviceUnavailable(self.device, "driver is closed")
        deadline = self._clock() + timeout
        while not self._scans:
            left = deadline - self._clock()
            if left <= 0:
                self.counters.timeouts += 1
                why = f" ({self.state}; last error: {self.last_error})" if self.last_error else ""
                raise DeviceTimeout(self.device, f"no scan within {timeout:g} s{why}")
            if self.link.is_open:
                self._step(min(left, 0.01))
            else:
                time.sleep(max(0.0, min(left, self._backoff.wait_left(), 0.05)))
                self._step(0.0)
        self.counters.scans += 1
        return self._scans.popleft()

    def close(self) -> None:
        """Stop the stream (best effort) and close the port; idempotent."""
        if self.state == self.CLOSED:
            return
        if self.link.is_open and self.state == self.STREAMING:
            with contextlib.suppress(DeviceError):  # going away anyway
                self.link.write(encode_stop_stream())
        self.link.close()
        self._session = None
        self.state = self.CLOSED

    def __enter__(self) -> Lms200:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    @property
    def baudrate(self) -> int:
        """The rate the host currently talks at."""
        return self.link.baudrate

    # -- the loop step -----------------------------------------------------------------------

    def _take(self) -> list[Scan]:
        scans = list(self._scans)
        self._scans.clear()
        self.counters.scans += len(scans)
        return scans

    def _step(self, wait: float) -> None:
        if self.state == self.CLOSED:
            return
        try:
            if not self.link.is_open:
                if not self._backoff.ready():
                    return
                self.link.open()
                self.counters.reconnects += 1
                log.info("%s: reopened", self.device)
                self._start_session()
            data = self.link.read_some(wait) if wait > 0 else self.link.read_available()
            self._advance(data, self._clock())
            if self.state == self.STREAMING and self._clock() - self._last_scan > self.scan_timeout:
                self.counters.timeouts += 1
                self._note(f"no scan for {self.scan_timeout:g} s: re-initialising")
                self._start_session()
        except Disconnected as exc:
            self.counters.disconnects += 1
            self._failed(exc)
        except DeviceTimeout as exc:  # the LMS stopped answering during re-initialisation
            self.counters.timeouts += 1
            self._failed(exc)
        except DeviceError as exc:
            self._failed(exc)

    def _failed(self, exc: DeviceError) -> None:
        self._note(exc.cause)
        self.link.close()
        self._buf.clear()  # a half-received scan is never delivered
        self._session = None
        self.state = self.RECONNECTING
        self._backoff.failed()

    def _note(self, message: str) -> None:
        if message != self.last_error:
            log.warning("%s: %s", self.device, message)
        self.last_error = message

    # -- bytes in ----------------------------------------------------------------------------

    def _advance(self, data: bytes, now: float) -> None:
        if data:
            self.counters.bytes_in += len(data)
            self._buf += data
            self._drain(now)
        if self._session is not None:
            try:
                next(self._session)
            except StopIteration:
                self._session = None

    def _drain(self, now: float) -> None:
        buf = self._buf
        while buf:
            try:
                used, message = decode(buf, distance_bits=self._distance_bits)
            except FrameError as exc:
                used, message = int(getattr(exc, "consumed", 1)), None
                self.counters.checksum_errors += 1
                self.counters.dropped_bytes += used
            else:
                if used == 0:
                    break
                if message is None:
                    self.counters.dropped_bytes += used
                else:
                    # wire time from this message's first byte to the last byte read
                    stamp = now - self.link.transmission_delay(len(buf))
                    self._dispatch(message, stamp)
            del buf[:used]

    def _dispatch(self, message: Message, stamp: float) -> None:
        if isinstance(message, Ack):
            return
        if isinstance(message, Nak):
            self.counters.naks += 1
            self._nak = True
            return
        self.counters.frames += 1
        self._seen_telegram = True
        if isinstance(message, Scan):
            if self.state != self.STREAMING:
                return  # a stream still running from before: not ours yet
            self._last_scan = self._clock()
            if not message.ok:
                self.counters.bad_scans += 1
                return
            if message.polluted:
                self._note("front screen polluted (status bit 7)")
            self._scans.append(replace(message, stamp=stamp))
            return
        if message.code == codec.POWER_ON:
            self.counters.power_ups += 1
            if self._session is None or self.state == self.STREAMING:
                self._note("power-up telegram: the LMS restarted, initialising again")
                self._start_session()
            return  # during a session: it has just booted, the session goes on
        if self._session is not None:  # replies matter only to a running session
            self._replies.append(message)

    # -- the initialisation session ----------------------------------------------------------

    def _start_session(self) -> None:
        self.counters.sessions += 1
        self.state = self.STARTING
        self._replies.clear()
        self._session = self._run_session()

    def _run_session(self) -> Session:
        found = yield from self._detect_baud()
        if found is None:
            rates = "/".join(str(b) for b in self._detect_order())
            raise DeviceTimeout(
                self.device,
                f"no answer at {rates} Bd: is the LMS powered, and wired to this port?",
            )
        self.counters.detected_baud = found
        if found != self.baud:
            yield from self._switch_baud(self.baud)
        reply = yield from self._command(
            encode_variant(self.angle, self.resolution), codec.VARIANT, "set variant"
        )
        if not reply.ok:
            raise ProtocolError(
                self.device, f"the LMS refused the {self.angle}°/{self.resolution}° variant"
            )
        yield from self._ensure_units()
        reply = yield from self._command(encode_start_stream(), codec.MODE_REPLY, "start stream")
        if not reply.ok:
            raise ProtocolError(self.device, "the LMS refused continuous output")
        self.state = self.STREAMING
        self._last_scan = self._clock()
        self._backoff.succeeded()
        self.last_error = ""
        log.info(
            "%s: streaming %d°/%g° in %s at %d Bd",
            self.device,
            self.angle,
            self.resolution,
            self.units,
            self.baud,
        )

    def _detect_order(self) -> tuple[int, ...]:
        return (self.baud, *(b for b in DETECT_ORDER if b != self.baud))

    def _detect_baud(self) -> Generator[None, None, int | None]:
        """Find the LMS's rate: a quick pass (an idle LMS answers within milliseconds), then
        a patient one, fastest rate first, long enough for a reply to queue behind a stream
        telegram already on the wire (an LMS left streaming at an unknown rate)."""
        quick = (self._detect_order(), False)
        patient = ((500000, 38400, 19200, 9600), True)
        for rates, wait_long in (quick, patient):
            for rate in rates:
                self.link.set_baudrate(rate)
                self.link.discard_input()
                self._buf.clear()
                self._seen_telegram = False
                wait = (
                    self._reply_wait()
                    if wait_long
                    else self.reply_timeout + self.link.transmission_delay(40)
                )
                reply = yield from self._request(
                    encode_stop_stream(), codec.MODE_REPLY, timeout=wait, retries=0
                )
                if reply is None and (self._seen_telegram or self._partial_frame()):
                    # it talks at this rate, but our reply queued behind its stream
                    reply = yield from self._request(encode_stop_stream(), codec.MODE_REPLY)
                if reply is not None:
                    log.debug("%s: LMS answers at %d Bd", self.device, rate)
                    return rate
        return None

    def _partial_frame(self) -> bool:
        """Whether the buffer holds the plausible start of a telegram still arriving."""
        buf = self._buf
        return len(buf) >= 5 and buf[0] == codec.STX and buf[1] & 0xF0 == codec.REPLY_BIT

    def _switch_baud(self, rate: int) -> Session:
        reply = yield from self._command(encode_baud(rate), codec.MODE_REPLY, f"switch to {rate}")
        if not reply.ok:
            raise ProtocolError(self.device, f"the LMS refused {rate} Bd")
        self.link.set_baudrate(rate)  # the A0 came at the old rate; now follow
        yield from self._pause(self.settle)
        self.link.discard_input()
        self._buf.clear()
        reply = yield from self._command(encode_status_request(), codec.STATUS, f"status at {rate}")
        self.status = parse_status(reply.data)
        if self.status.baudrate != rate:
            raise ProtocolError(
                self.device, f"asked for {rate} Bd, status says {self.status.baudrate}"
            )

    def _ensure_units(self) -> Session:
        reply = yield from self._command(encode_read_config(), codec.CONFIG, "read config")
        block = bytearray(reply.data)
        if len(block) not in (32, 34):
            raise ProtocolError(self.device, f"config block of {len(block)} bytes")
        want_mode, want_unit = MODE_FOR_UNITS[self.units]
        mode_at, unit_at = codec.CONFIG_MODE_OFFSET, codec.CONFIG_UNIT_OFFSET
        if block[mode_at] == want_mode and block[unit_at] == want_unit:
            self._distance_bits = codec.distance_bits_for_mode(want_mode)
            return
        reply = yield from self._command(
            encode_setup_mode(self.password), codec.MODE_REPLY, "enter setup mode"
        )
        if not reply.ok:
            raise ProtocolError(self.device, "setup mode refused: wrong password?")
        block[mode_at], block[unit_at] = want_mode, want_unit
        reply = yield from self._command(
            encode_write_config(bytes(block)),
            codec.CONFIG_WRITTEN,
            "write config",
            timeout=CONFIG_WRITE_TIMEOUT_S,
            retries=0,
        )
        if not reply.ok:
            raise ProtocolError(self.device, "the LMS refused the configuration")
        self.counters.config_writes += 1
        self._distance_bits = codec.distance_bits_for_mode(want_mode)
        yield from self._command(encode_stop_stream(), codec.MODE_REPLY, "leave setup mode")

    def _command(
        self,
        telegram: bytes,
        reply_code: int,
        what: str,
        *,
        timeout: float | None = None,
        retries: int = 2,
    ) -> Generator[None, None, Telegram]:
        reply = yield from self._request(telegram, reply_code, timeout=timeout, retries=retries)
        if reply is None:
            raise DeviceTimeout(self.device, f"no reply to '{what}' at {self.baudrate} Bd")
        return reply

    def _request(
        self,
        telegram: bytes,
        reply_code: int,
        *,
        timeout: float | None = None,
        retries: int = 2,
    ) -> Generator[None, None, Telegram | None]:
        """Send ``telegram`` and wait for the reply ``reply_code`` (None after the retries)."""
        wait = timeout if timeout is not None else self._reply_wait()
        for _ in range(retries + 1):
            self._replies.clear()
            self._nak = False
            gap = HOST_BYTE_GAP_500K if self.link.baudrate == 500000 else 0.0
            self.link.write(telegram, inter_byte_gap=gap)
            self.counters.bytes_out += len(telegram)
            deadline = self._clock() + wait
            while self._clock() < deadline and not self._nak:
                for i, reply in enumerate(self._replies):
                    if reply.code == reply_code:
                        del self._replies[i]
                        return reply
                    if reply.code == codec.NOT_ACKNOWLEDGED:
                        raise ProtocolError(
                            self.device, f"the LMS does not accept command {telegram[4]:02X}"
                        )
                yield
            if self._nak:
                yield from self._pause(NAK_BACKOFF_S)
        return None

    def _pause(self, seconds: float) -> Session:
        until = self._clock() + seconds
        while self._clock() < until:
            yield

    def _reply_wait(self) -> float:
        # a reply may queue behind a stream telegram already on the wire
        return self.reply_timeout + self.link.transmission_delay(LONGEST_STREAM_FRAME + 160)


def _probe(argv: list[str] | None = None) -> int:
    """``python -m edgeloc.drivers.sick_lms200 PORT [--baud B] [--scans N]``."""
    import argparse

    parser = argparse.ArgumentParser(description="print a few SICK LMS200 scans")
    parser.add_argument("port")
    parser.add_argument("--baud", type=int, default=38400)
    parser.add_argument("--scans", type=int, default=5)
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    with Lms200(args.port, baud=args.baud) as sick:
        for _ in range(args.scans):
            scan = sick.read(timeout=3.0)
            valid = scan.ranges[~np.isnan(scan.ranges)]
            low, high = (float(valid.min()), float(valid.max())) if valid.size else (np.nan,) * 2
            print(  # noqa: T201
                f"t={scan.stamp:.3f} {scan.count} values, {valid.size} valid, "
                f"{low:.3f}…{high:.3f} m, status {scan.status:#04x}"
            )
        print(sick.counters.as_dict())  # noqa: T201
    return 0


if __name__ == "__main__":
    raise SystemExit(_probe())
