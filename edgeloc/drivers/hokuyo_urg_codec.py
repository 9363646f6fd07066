"""Hokuyo URG-04LX wire codec: SCIP 2.0 replies and scans ⇄ bytes, pure functions only.

:func:`decode` is the contract: ``decode(buf) -> (consumed, message | None)``. It never
consumes garbage and a message in the same call: ``(n > 0, None)`` means *n* bytes were
dropped (garbage, a bad sum or a malformed frame; :func:`decode_detail` says which),
``(0, None)`` means "need more bytes"; beyond :data:`MAX_MESSAGE_BYTES` it always consumes,
so it never stalls. SCIP 1.1 boot-mode replies decode too (as :class:`Reply`), so the
driver can see it must send ``SCIP2.0``. The format and the sums (both readings of
``KEY:value;sum`` lines are accepted): ``docs/protocols/hokuyo-urg.md`` §2–§4.
"""

from __future__ import annotations

import enum
import math
import re
from collections.abc import Iterable
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray

from edgeloc.errors import FrameError

DEVICE = "hokuyo"

FRONT_STEP = 384  #: AFRT: the step straight ahead (x axis of laser frame)
STEPS_PER_TURN = 1024  #: ARES: 0.3515625° per step
FIRST_MEASURABLE_STEP = 44  #: AMIN
LAST_MEASURABLE_STEP = 725  #: AMAX
MAX_STEP = 768
MIN_VALID_MM = 20  #: DMIN: values below are error codes, not distances
MAX_RANGE_MM = 5600  #: DMAX
SCAN_PERIOD_S = 0.1  #: one turn of the mirror at 600 rpm
TIMESTAMP_MODULUS = 1 << 24  #: the device clock is 24-bit milliseconds
DATA_LINE_CHARS = 64
#: SS bit rates of the RS-232 port (SPEC p16; 38400 not on every model), power-up rate first
SS_RATES = (19200, 38400, 57600, 115200, 250000, 500000, 750000)
#: Longest reply the codec waits for: a full 769-step MD scan is about 2430 bytes.
MAX_MESSAGE_BYTES = 4096
MAX_ECHO_BYTES = 40

LF = 0x0A
SCAN_COMMANDS = ("MD", "MS", "GD", "GS")
_WIDTH = {"MD": 3, "GD": 3, "MS": 2, "GS": 2}

# An echo: SCIP2.0, or one or two capitals (SCIP 1.1 uses one) and digits, then ;string.
_TAG_RE = rb"(?:;[A-Za-z0-9 ._+@]{0,16})?"
_ECHO = re.compile(rb"(?:SCIP2\.0|%?[A-Z]{1,2}[0-9]{0,16})" + _TAG_RE)
_ECHO2 = re.compile(rb"SCIP2\.0|%?[A-Z]{2}")
_ECHO_PARTIAL = re.compile(
    rb"(?:SCI(?:P(?:2(?:\.0?)?)?)?|%[A-Z]{0,2}[0-9]*|[A-Z]{1,2}[0-9]*)(?:;[A-Za-z0-9 ._+@]*)?"
)
_STATUS_CHAR = frozenset(b"0123456789ABCDEFGHIJKLMNOPQRSTUVWXYZ")
_START = re.compile(rb"[A-Z%]")  # every reply starts with a capital (or % for %ST)
_STREAM_ECHO = re.compile(rb"(M[DS])(\d{4})(\d{4})(\d{2})(\d)(\d{2})(?:;(.*))?", re.S)
_SINGLE_ECHO = re.compile(rb"(G[DS])(\d{4})(\d{4})(\d{2})(?:;(.*))?", re.S)


class Fault(enum.Enum):
    """Why :func:`decode_detail` dropped bytes."""

    GARBAGE = "garbage"  #: not the start of a reply (hunting)
    CHECKSUM = "checksum"  #: a whole reply arrived but a line's sum is wrong
    MALFORMED = "malformed"  #: sums fine but the layout is impossible (length, digits)


# ----------------------------------------------------------------------------- messages


@dataclass(frozen=True, slots=True)
class Reply:
    """Any non-scan reply: VV/PP/II/BM/QT/RS/TM/SCIP2.0, MD acknowledgements, errors."""

    echo: str  #: the command line as echoed, e.g. ``"TM1;a"``
    status: str  #: ``"00"`` ok, ``"0E"`` …; one character in SCIP 1.1
    lines: tuple[str, ...] = ()  #: payload lines with their sums stripped
    bad_sums: int = 0  #: payload lines with a wrong sum that were kept (VV quirk)

    @property
    def command(self) -> str:
        """The command the reply answers: ``"VV"``, ``"MD"``, ``"SCIP2.0"``, ``"V"`` …"""
        name = self.echo.split(";", 1)[0]
        if name.startswith("SCIP"):
            return name
        letters = re.match(r"%?[A-Z]{1,2}", name)  # SCIP 1.1 commands are one letter
        return letters.group() if letters else name

    @property
    def scip1(self) -> bool:
        """True for a SCIP 1.1 reply (one-character status, no sums)."""
        return len(self.status) == 1

    def params(self) -> dict[str, str]:
        """``KEY:value`` payload lines as a dict (VV, PP, II)."""
        out = {}
        for line in self.lines:
            k, sep, v = line.partition(":")
            if sep:
                out[k] = v.removesuffix(";")
        return out


@dataclass(frozen=True, slots=True, eq=False)
class Scan:
    """One URG scan (GD/GS, or one MD/MS message).

    Values are per cluster: with ``cluster = c`` the device already reduced each run of
    *c* steps to its smallest valid distance. ``raw`` keeps the device values; ``ranges``
    are metres with NaN where ``raw < 20`` (an error code, kept in ``codes``).
    """

    command: str  #: "MD", "MS", "GD" or "GS"
    first_step: int
    last_step: int
    cluster: int  #: steps merged per value (the wire's 00 and 01 both mean 1)
    skip: int  #: MD/MS scan interval (scans skipped between transmitted ones)
    remaining: int  #: MD/MS scans still to come; 0 on the last one and when unlimited
    timestamp: int  #: device clock at step 0, 24-bit ms as on the wire
    raw: NDArray[np.uint32]  #: distances in mm, or error codes < 20
    ranges: NDArray[np.float32]  #: metres, NaN where the device reports no distance
    codes: NDArray[np.int8]  #: device error code per value, -1 where the range is valid
    tag: str = ""  #: the ``;string`` of the request, echoed back
    device_time_ms: int = -1  #: unwrapped device clock (set by the driver)
    host_time: float = math.nan  #: host monotonic receive time, transmission delay removed
    sensor_time: float = math.nan  #: step-0 time on the host clock via the TM offset
    front_step: int = FRONT_STEP
    steps_per_turn: int = STEPS_PER_TURN

    @property
    def angle_increment(self) -> float:
        """Radians between consecutive values (counter-clockwise positive)."""
        return self.cluster * 2.0 * math.pi / self.steps_per_turn

    @property
    def angle_min(self) -> float:
        """Angle of the first value (centre of its cluster), radians from straight ahead."""
        centre = self.first_step + (self.cluster - 1) / 2.0
        return (centre - self.front_step) * 2.0 * math.pi / self.steps_per_turn

    @property
    def angles(self) -> NDArray[np.float32]:
        """Beam angle of every value, radians, left positive (REP-103)."""
        n = len(self.raw)
        return (self.angle_min + self.angle_increment * np.arange(n)).astype(np.float32)

    @property
    def valid(self) -> NDArray[np.bool_]:
        return self.codes < 0

    @property
    def stamp(self) -> float:
        """Host time the sensor began sending the scan (same meaning as the SICK's)."""
        return self.host_time

    @property
    def measured_at(self) -> float:
        """Host time of the middle step (the scan's mean beam time): step 0's time via the
        TM offset when synchronised, else the sending time less the steps after it (the
        URG sends a scan once its last step is measured)."""
        step_s = SCAN_PERIOD_S / self.steps_per_turn
        middle = (self.first_step + self.last_step) / 2.0
        if math.isfinite(self.sensor_time):
            return self.sensor_time + middle * step_s
        return self.host_time - (self.last_step - middle) * step_s


Message = Reply | Scan


# ---------------------------------------------------------------------- characters, sums


def checksum(body: bytes) -> int:
    """The SCIP sum character (as a byte value) of a line body."""
    return (sum(body) & 0x3F) + 0x30


def with_sum(body: bytes) -> bytes:
    """``body`` followed by its sum character (a complete line without the LF)."""
    return body + bytes((checksum(body),))


def param_line(key: str, value: str) -> bytes:
    """A ``KEY:value;sum`` line as the URG-04LX sends it (sum excludes the ``;``)."""
    body = f"{key}:{value}".encode("latin-1")
    return body + b";" + bytes((checksum(body),))


def encode_values(values: ArrayLike, width: int) -> bytes:
    """Integers → SCIP characters, ``width`` (2, 3 or 4) characters each, big-endian."""
    v = np.asarray(values, dtype=np.int64).ravel()
    if v.size and (v.min() < 0 or v.max() >= 1 << (6 * width)):
        raise ValueError(f"value out of range for {width}-character encoding")
    shifts = 6 * np.arange(width - 1, -1, -1, dtype=np.int64)
    chars = ((v[:, None] >> shifts) & 0x3F) + 0x30
    return chars.astype(np.uint8).tobytes()


def decode_values(chars: bytes | NDArray[np.uint8], width: int) -> NDArray[np.uint32]:
    """SCIP characters → integers, ``width`` characters per value (vectorised).

    Raises :class:`~edgeloc.errors.FrameError` for a length that is not a multiple of
    ``width`` or a character outside the 64-character alphabet ``0x30…0x6F``.
    """
    a = np.frombuffer(chars, dtype=np.uint8) if isinstance(chars, bytes | bytearray) else chars
    if a.size % width:
        raise FrameError(DEVICE, f"{a.size} data characters is not a multiple of {width}")
    six = a - np.uint8(0x30)  # wraps below 0x30 to > 63, caught next
    if six.size and six.max() > 63:
        raise FrameError(DEVICE, "data character outside the SCIP alphabet")
    groups = six.reshape(-1, width).astype(np.uint32)
    if width == 3:  # the hot path: one MD scan
        return (groups[:, 0] << 12) | (groups[:, 1] << 6) | groups[:, 2]
    out = groups[:, 0].copy()
    for i in range(1, width):
        out <<= np.uint32(6)
        out |= groups[:, i]
    return out


def data_block(chars: bytes) -> bytes:
    """Cut an encoded value stream into 64-character lines, each with its sum and LF."""
    parts = []
    for i in range(0, len(chars), DATA_LINE_CHARS):
        parts.append(with_sum(chars[i : i + DATA_LINE_CHARS]) + b"\n")
    return b"".join(parts)


def value_count(first_step: int, last_step: int, cluster: int) -> int:
    """How many values a request returns: ceil(steps / cluster)."""
    c = max(cluster, 1)
    return -(-(last_step - first_step + 1) // c)


def ranges_from_raw(raw: NDArray[np.uint32]) -> tuple[NDArray[np.float32], NDArray[np.int8]]:
    """Device millimetres → (metres with NaN for error codes, codes with -1 for valid)."""
    bad = raw < MIN_VALID_MM
    ranges = raw.astype(np.float32) / np.float32(1000.0)  # correctly rounded mm → m
    ranges[bad] = np.nan
    codes = np.where(bad, raw, -1).astype(np.int8)
    return ranges, codes


# ------------------------------------------------------------------------------ encoders


def _command(body: str, tag: str = "") -> bytes:
    if tag:
        if len(tag) > 16 or not re.fullmatch(r"[A-Za-z0-9 ._+@]*", tag):
            raise ValueError(f"SCIP string {tag!r}: at most 16 of A-Z a-z 0-9 space . _ + @")
        body = f"{body};{tag}"
    return body.encode("ascii") + b"\n"


def encode_scip2() -> bytes:
    """Switch a SCIP 1.1 unit to SCIP 2.0 (answered with ``0E`` if already in 2.0)."""
    return b"SCIP2.0\n"


def encode_vv(tag: str = "") -> bytes:
    """Version information (VEND, PROD, FIRM, PROT, SERI)."""
    return _command("VV", tag)


def encode_pp(tag: str = "") -> bytes:
    """Sensor parameters (MODL, DMIN, DMAX, ARES, AMIN, AMAX, AFRT, SCAN)."""
    return _command("PP", tag)


def encode_ii(tag: str = "") -> bytes:
    """Status (LASR, SCSP, MESM, SBPS, TIME, STAT)."""
    return _command("II", tag)


def encode_bm(tag: str = "") -> bytes:
    """Laser on."""
    return _command("BM", tag)


def encode_qt(tag: str = "") -> bytes:
    """Laser off; stops MD/MS streaming."""
    return _command("QT", tag)


def encode_rs(tag: str = "") -> bytes:
    """Reset: laser off, defaults restored, timer back to 0."""
    return _command("RS", tag)


def encode_ss(baudrate: int, tag: str = "") -> bytes:
    """Set the RS-232 bit rate (one of :data:`SS_RATES`); a USB unit acknowledges it and
    keeps talking as before (the CDC-ACM port has no bit rate)."""
    if baudrate not in SS_RATES:
        raise ValueError(f"SS bit rate {baudrate} is not one of {SS_RATES}")
    return _command(f"SS{baudrate:06d}", tag)


def encode_tm(mode: int, tag: str = "") -> bytes:
    """Time adjust: 0 enter, 1 read the 24-bit clock, 2 leave."""
    if mode not in (0, 1, 2):
        raise ValueError(f"TM mode must be 0, 1 or 2, not {mode}")
    return _command(f"TM{mode}", tag)


def _check_steps(first: int, last: int, cluster: int) -> None:
    if not 0 <= first <= last <= MAX_STEP:
        raise ValueError(f"steps {first}..{last} outside 0..{MAX_STEP} or reversed")
    if not 0 <= cluster <= 99:
        raise ValueError(f"cluster {cluster} outside 0..99")


def encode_md(
    first: int,
    last: int,
    cluster: int = 1,
    skip: int = 0,
    count: int = 0,
    *,
    two_char: bool = False,
    tag: str = "",
) -> bytes:
    """Start streaming (MD 3-character, MS 2-character); ``count`` 0 = until QT."""
    _check_steps(first, last, cluster)
    if not 0 <= skip <= 9 or not 0 <= count <= 99:
        raise ValueError(f"skip {skip} must be 0..9 and count {count} 0..99")
    name = "MS" if two_char else "MD"
    return _command(f"{name}{first:04d}{last:04d}{cluster:02d}{skip:d}{count:02d}", tag)


def encode_gd(
    first: int, last: int, cluster: int = 1, *, two_char: bool = False, tag: str = ""
) -> bytes:
    """One scan (GD 3-character, GS 2-character); the laser must be on (BM)."""
    _check_steps(first, last, cluster)
    name = "GS" if two_char else "GD"
    return _command(f"{name}{first:04d}{last:04d}{cluster:02d}", tag)


def encode_reply(echo: bytes, status: bytes, lines: Iterable[bytes] = ()) -> bytes:
    """A SCIP 2.0 reply (device side): ``lines`` are complete wire lines with their sums."""
    out = [echo, b"\n", with_sum(status), b"\n"]
    for line in lines:
        out += [line, b"\n"]
    out.append(b"\n")
    return b"".join(out)


def encode_scan_reply(
    echo: bytes, status: bytes, timestamp: int, raw: ArrayLike, width: int
) -> bytes:
    """A GD/GS/MD/MS data reply (device side): echo, status, timestamp, data block."""
    ts = with_sum(encode_values([timestamp % TIMESTAMP_MODULUS], 4))
    chars = encode_values(raw, width)
    return b"".join((echo, b"\n", with_sum(status), b"\n", ts, b"\n", data_block(chars), b"\n"))


# ------------------------------------------------------------------------------ decoding


def decode(buf: bytes | bytearray) -> tuple[int, Message | None]:
    """Contract: ``(bytes consumed, complete message or None)``; see the module docstring."""
    consumed, message, _ = decode_detail(buf)
    return consumed, message


def decode_detail(buf: bytes | bytearray) -> tuple[int, Message | None, Fault | None]:
    """Like :func:`decode`, plus why bytes were dropped when the message is None."""
    n = len(buf)
    if n == 0:
        return 0, None, None
    eol = buf.find(b"\n", 0, MAX_ECHO_BYTES + 1)
    if eol < 0:
        partial = n <= MAX_ECHO_BYTES and _ECHO_PARTIAL.fullmatch(buf)
        return (0, None, None) if partial else _hunt(buf)
    if not _ECHO.fullmatch(buf, 0, eol):
        return _hunt(buf)
    st_end = buf.find(b"\n", eol + 1, eol + 5)
    if st_end < 0:
        return (0, None, None) if n - eol - 1 <= 3 else _hunt(buf)
    status = bytes(buf[eol + 1 : st_end])
    if len(status) not in (1, 3) or not all(c in _STATUS_CHAR for c in status[:2]):
        return _hunt(buf)
    if len(status) == 3 and not _ECHO2.match(buf):  # SCIP 2.0 commands have two letters
        return _hunt(buf)
    end = buf.find(b"\n\n", st_end)
    if end < 0:
        return (0, None, None) if n <= MAX_MESSAGE_BYTES else _hunt(buf)
    consumed = end + 2
    echo = bytes(buf[:eol])
    payload = bytes(buf[st_end + 1 : end + 1])  # lines, each with its LF
    if len(status) == 1:  # SCIP 1.1: no sums anywhere
        lines = tuple(p.decode("latin-1") for p in payload.split(b"\n")[:-1])
        return consumed, Reply(echo.decode("ascii"), status.decode("ascii"), lines), None
    if status[2] != checksum(status[:2]):
        return _hunt(buf, Fault.CHECKSUM)
    code = status[:2].decode("ascii")
    name = echo[:2].decode("ascii")
    try:
        if payload and (
            (name in ("MD", "MS") and code == "99") or (name in ("GD", "GS") and code == "00")
        ):
            return consumed, _decode_scan(echo, payload), None
        return consumed, _decode_reply(echo, code, payload), None
    except _Dropped as drop:
        # Hunt inside the bad reply rather than skip it: a lost byte may have merged it
        # with the start of the next one.
        return _hunt(buf, drop.fault)


class _Dropped(Exception):
    def __init__(self, fault: Fault) -> None:
        self.fault = fault


def _hunt(buf: bytes | bytearray, fault: Fault = Fault.GARBAGE) -> tuple[int, None, Fault]:
    """Drop bytes up to the next capital letter (where a reply could start); at least one.

    Trying every capital, not only those after an LF, recovers a reply whose line start
    merged with the tail of a reply cut short (unplug, lost bytes)."""
    m = _START.search(buf, 1)
    return (m.start() if m else len(buf)), None, fault


def _sum_of(body: bytes) -> int:
    return (sum(body) & 0x3F) + 0x30


def _int4(chars: bytes) -> int:
    return (
        ((chars[0] - 0x30) << 18)
        | ((chars[1] - 0x30) << 12)
        | ((chars[2] - 0x30) << 6)
        | (chars[3] - 0x30)
    )


def _decode_scan(echo: bytes, payload: bytes) -> Scan:
    if m := _STREAM_ECHO.fullmatch(echo):
        name, first, last, cluster, skip, remaining, tag = m.groups()
        skip_n, remaining_n = int(skip), int(remaining)
    elif m := _SINGLE_ECHO.fullmatch(echo):
        name, first, last, cluster, tag = m.groups()
        skip_n = remaining_n = 0
    else:
        raise _Dropped(Fault.MALFORMED)
    first_n, last_n, cluster_n = int(first), int(last), max(int(cluster), 1)
    command = name.decode("ascii")
    width = _WIDTH[command]
    if first_n > last_n:
        raise _Dropped(Fault.MALFORMED)
    chars = value_count(first_n, last_n, cluster_n) * width
    full, rest = divmod(chars, DATA_LINE_CHARS)
    # the layout is fixed: timestamp line, `full` 64-char lines, one shorter line
    if len(payload) != 6 + chars + 2 * (full + (rest > 0)):
        raise _Dropped(Fault.MALFORMED)
    arr = np.frombuffer(payload, dtype=np.uint8)
    if payload[5] != LF or _sum_of(payload[:4]) != payload[4]:
        raise _Dropped(Fault.CHECKSUM if payload[5] == LF else Fault.MALFORMED)
    block = arr[6 : 6 + full * (DATA_LINE_CHARS + 2)].reshape(full, DATA_LINE_CHARS + 2)
    tail = arr[6 + full * (DATA_LINE_CHARS + 2) :]
    if (block[:, -1] != LF).any() or (rest and tail[-1] != LF):
        raise _Dropped(Fault.MALFORMED)
    sums = block[:, :DATA_LINE_CHARS].sum(axis=1, dtype=np.int64)
    if (((sums & 0x3F) + 0x30) != block[:, DATA_LINE_CHARS]).any() or (
        rest and _sum_of(tail[:rest].tobytes()) != tail[rest]
    ):
        raise _Dropped(Fault.CHECKSUM)
    data = np.concatenate((block[:, :DATA_LINE_CHARS].ravel(), tail[:rest]))
    try:
        raw = decode_values(data, width)
    except FrameError:
        raise _Dropped(Fault.MALFORMED) from None
    if not all(0x30 <= c <= 0x6F for c in payload[:4]):
        raise _Dropped(Fault.MALFORMED)
    timestamp = _int4(payload[:4])
    ranges, codes = ranges_from_raw(raw)
    for a in (raw, ranges, codes):
        a.flags.writeable = False
    return Scan(
        command=command,
        first_step=first_n,
        last_step=last_n,
        cluster=cluster_n,
        skip=skip_n,
        remaining=remaining_n,
        timestamp=timestamp,
        raw=raw,
        ranges=ranges,
        codes=codes,
        tag=(tag or b"").decode("latin-1"),
        device_time_ms=timestamp,
    )


def _decode_reply(echo: bytes, status: str, payload: bytes) -> Reply:
    lines: list[str] = []
    bad = 0
    for line in payload.split(b"\n")[:-1]:
        body, want = line[:-1], line[-1:]
        if not want:
            raise _Dropped(Fault.MALFORMED)
        param = b":" in body and body.endswith(b";")
        if param:  # KEY:value;sum: the URG-04LX leaves the ';' out of the sum, others not
            ok = want[0] in (checksum(body[:-1]), checksum(body))
            body = body[:-1]
        else:
            ok = want[0] == checksum(body)
        bad += not ok
        lines.append(body.decode("latin-1"))
    command = echo[:2]
    if bad and command != b"VV":  # VV: some units send a wrong SERI sum (urg_c PR #4)
        raise _Dropped(Fault.CHECKSUM)
    return Reply(echo.decode("ascii"), status, tuple(lines), bad)


def decode_time(reply: Reply) -> int:
    """The 24-bit clock value of a ``TM1`` reply, in ms."""
    if reply.command != "TM" or reply.status != "00" or len(reply.lines) != 1:
        raise FrameError(DEVICE, f"not a TM1 time reply: {reply.echo} {reply.status}")
    return int(decode_values(reply.lines[0].encode("latin-1"), 4)[0])


# ------------------------------------------------------------------------- stream helper


@dataclass
class Deframer:
    """Accumulates received bytes and returns complete messages; counts what it drops."""

    buffer: bytearray = field(default_factory=bytearray)
    messages: int = 0
    dropped_bytes: int = 0
    checksum_errors: int = 0
    malformed: int = 0

    def feed(self, data: bytes) -> list[Message]:
        """Add ``data``; return every message now complete (in order)."""
        self.buffer += data
        out: list[Message] = []
        while self.buffer:
            consumed, message, fault = decode_detail(self.buffer)
            if consumed == 0:
                break
            del self.buffer[:consumed]
            if message is not None:
                self.messages += 1
                out.append(message)
                continue
            self.dropped_bytes += consumed
            if fault is Fault.CHECKSUM:
                self.checksum_errors += 1
            elif fault is Fault.MALFORMED:
                self.malformed += 1
        return out

    def clear(self) -> None:
        """Forget buffered bytes (after a reconnect: a half reply must not join the next)."""
        self.buffer.clear()


def status_text(status: str) -> str:
    """Human meaning of a SCIP 2.0 status code, for error messages."""
    return _STATUS_TEXT.get(status, "hardware trouble" if "50" <= status <= "97" else "error")


_STATUS_TEXT = {
    "00": "ok",
    "99": "data follows",
    "0A": "cannot create reply",
    "0B": "buffer shortage or command repeated",
    "0C": "insufficient parameters",
    "0D": "undefined command",
    "0E": "undefined command (or already in SCIP 2.0 / in time-adjust mode)",
    "0F": "insufficient parameters",
    "0G": "string longer than 16 characters",
    "0H": "invalid characters in string",
    "0I": "firmware-update mode",
    "10": "laser is off",
}
