"""SICK LMS200 (LMS2xx) telegram codec: pure functions, bytes ⇄ messages, no I/O.

:func:`decode` is the contract: ``decode(buf) -> (consumed, message | None)`` on LMS→host
bytes; ``(0, None)`` = need more, ``(k > 0, None)`` = ``k`` bytes of garbage dropped, and a
whole telegram with a bad CRC raises :class:`Lms200ChecksumError` (consumed 1). It frames by
length and SICK's own CRC16 (:func:`crc16`), never by delimiters, and hunts past garbage
(``docs/protocols/sick-lms200.md`` §2–§4). :func:`decode_host` does the same for host→LMS
telegrams (the emulator's side); ``encode_*`` build every command the driver sends and every
reply the emulator sends.
"""

from __future__ import annotations

import functools
import math
import re
from dataclasses import dataclass, field

import numpy as np

from edgeloc.errors import ChecksumError, FrameError

STX = 0x02
ACK = 0x06
NAK = 0x15
HOST_ADDRESS = 0x00  # the LMS's address as the host addresses it
REPLY_BIT = 0x80
STATUS_OK = 0x10  # "no error" plus the LMS2xx-xx6 type bits every real reply carries
DEVICE = "sick"

MAX_LENGTH = 1446  # L of a 721-value scan (1452-byte frame), the largest telegram
MAX_FRAME = MAX_LENGTH + 6
MIRROR_HZ = 75.0  # the rotating mirror: one turn per 13.3 ms; finer steps interlace turns

# reply codes
POWER_ON = 0x90
RESET_ACK = 0x91
NOT_ACKNOWLEDGED = 0x92
MODE_REPLY = 0xA0
SCAN = 0xB0
STATUS = 0xB1
ERRORS = 0xB2
TYPE = 0xBA
VARIANT = 0xBB
CONFIG = 0xF4
CONFIG_WRITTEN = 0xF7
REPLY_CODES = frozenset(
    {POWER_ON, RESET_ACK, NOT_ACKNOWLEDGED, MODE_REPLY, SCAN, STATUS, ERRORS, TYPE, VARIANT}
    | {CONFIG, CONFIG_WRITTEN}
)

# host commands
CMD_RESET = 0x10
CMD_MODE = 0x20
CMD_SCAN = 0x30
CMD_STATUS = 0x31
CMD_ERRORS = 0x32
CMD_TYPE = 0x3A
CMD_VARIANT = 0x3B
CMD_READ_CONFIG = 0x74
CMD_WRITE_CONFIG = 0x77

# operating modes (the byte after 0x20)
MODE_SETUP = 0x00
MODE_DIAGNOSTIC = 0x10
MODE_STREAM = 0x24
MODE_MONITOR = 0x25
BAUD_CODES = {9600: 0x42, 19200: 0x41, 38400: 0x40, 500000: 0x48}
BAUD_RATES = tuple(BAUD_CODES)
DEFAULT_PASSWORD = b"SICK_LMS"

VARIANTS = ((100, 1.0), (100, 0.5), (100, 0.25), (180, 1.0), (180, 0.5))
STATUS_DATA_LEN = 152
CONFIG_UNIT_OFFSET = 6
CONFIG_MODE_OFFSET = 5
CONFIG_AVAILABILITY_OFFSET = 4
AVAILABILITY_INDICES = 0x02


# -- CRC -------------------------------------------------------------------------------------


def crc16_reference(data: bytes) -> int:
    """SICK's CRC, one byte at a time exactly as the Telegram Listing prints it."""
    reg = 0
    prev = 0
    for b in data:
        reg = (((reg & 0x7FFF) << 1) ^ 0x8005) if reg & 0x8000 else (reg << 1) & 0xFFFF
        reg ^= (prev << 8) | b
        prev = b
    return reg


@functools.cache
def _crc_table() -> np.ndarray:
    """``table[k, b]`` = contribution of byte ``b`` standing ``k`` bytes before the last.

    The CRC is linear over GF(2): with ``w_i = b_i + x^8·b_{i-1}`` the register ends as
    ``Σ w_i·x^(n-1-i) mod P`` (P = x^16 + x^15 + x^2 + 1), which regroups per byte into
    ``b_j·(1 + x^7)·x^(n-1-j)`` (plus ``b_{n-1}`` itself). Tabulating that per distance
    turns the CRC into one gather and one XOR-reduce.
    """

    def times_x(reg: int) -> int:
        return (((reg & 0x7FFF) << 1) ^ 0x8005) if reg & 0x8000 else (reg << 1) & 0xFFFF

    basis = np.zeros((MAX_FRAME + 1, 8), dtype=np.uint16)
    for bit in range(8):
        # (1 + x^7)·x^bit reduced, then one more factor x per step of distance
        reg = (1 << bit) ^ (1 << (bit + 7))  # degree ≤ 14: already reduced
        for k in range(MAX_FRAME + 1):
            basis[k, bit] = reg
            reg = times_x(reg)
    values = np.arange(256, dtype=np.uint16)
    bits = ((values[:, None] >> np.arange(8, dtype=np.uint16)) & 1).astype(bool)  # (256, 8)
    table = np.zeros((MAX_FRAME + 1, 256), dtype=np.uint16)
    for bit in range(8):
        table ^= np.where(bits[None, :, bit], basis[:, bit : bit + 1], np.uint16(0))
    table.setflags(write=False)
    return table


@functools.cache
def _row_starts(n: int) -> np.ndarray:
    """Flat offsets of the table rows for distances n-1 … 1 (one per byte but the last)."""
    return np.arange(n - 1, 0, -1, dtype=np.intp) * 256


def crc16(data: bytes | bytearray | memoryview) -> int:
    """SICK's CRC16 of ``data`` (STX through the status byte), vectorised."""
    arr = np.frombuffer(data, dtype=np.uint8)
    n = arr.size
    if n < 2:
        return int(arr[0]) if n else 0
    if n > MAX_FRAME:
        return crc16_reference(bytes(data))
    folded = np.bitwise_xor.reduce(_crc_table().ravel().take(_row_starts(n) + arr[:-1]))
    return int(folded) ^ int(arr[-1])


# -- messages --------------------------------------------------------------------------------


@dataclass(frozen=True)
class Ack:
    """The single ``06`` byte: the LMS accepted the last host telegram."""


@dataclass(frozen=True)
class Nak:
    """The single ``15`` byte: the last host telegram had a bad length or CRC."""


@dataclass(frozen=True)
class Telegram:
    """Any LMS→host telegram other than a scan: ``code`` (command + 0x80), ``data`` between
    the code and the status byte, the ``status`` byte and the LMS ``address``."""

    code: int
    data: bytes
    status: int = STATUS_OK
    address: int = 0

    @property
    def ok(self) -> bool:
        """For replies whose first data byte is a result: 0 = success for ``A0``,
        1 = accepted for ``BB``/``F7``."""
        if not self.data:
            return False
        return self.data[0] == (0 if self.code == MODE_REPLY else 1)


@dataclass(frozen=True)
class Scan:
    """One ``B0`` measured-values telegram.

    ``ranges`` are metres (float32), NaN where the LMS reports no valid distance (the
    special codes at the top of the distance field, and 0); ``raw`` are the value words as
    sent, flag bits included; ``angles`` are radians in the sensor frame (0 straight ahead,
    counter-clockwise positive: index 0 is the LMS's 0° = -90°). ``stamp`` is set by the
    driver: host time at which the LMS started sending it (NaN from the bare codec).
    """

    ranges: np.ndarray = field(repr=False, compare=False)
    raw: np.ndarray = field(repr=False, compare=False)
    angles: np.ndarray = field(repr=False, compare=False)
    count: int
    units_mm: bool
    status: int
    partial_index: int = 0
    scan_index: int | None = None
    telegram_index: int | None = None
    distance_bits: int = 13
    stamp: float = math.nan

    @property
    def angle_deg(self) -> int:
        return _variant_for_count(self.count)[0]

    @property
    def resolution_deg(self) -> float:
        return _variant_for_count(self.count)[1]

    @property
    def measured_at(self) -> float:
        """Host time of the scan's mean beam time: ``stamp`` less the time from it to the end
        of the sweep. At 0.5° (0.25°) the LMS measures over 2 (4) mirror turns, interlaced,
        and sends once the last one ends."""
        turns = round(1.0 / self.resolution_deg)
        sweep = self.angle_deg / 360.0
        last_beam = (turns - 1) + sweep
        mean_beam = (turns - 1) / 2.0 + sweep / 2.0
        return self.stamp - (last_beam - mean_beam) / MIRROR_HZ

    @property
    def ok(self) -> bool:
        """False if the status says error/fatal (bits 0-2 ≥ 3) or implausible values (bit 6)."""
        return (self.status & 0x07) < 3 and not self.status & 0x40

    @property
    def polluted(self) -> bool:
        return bool(self.status & 0x80)

    def flags(self) -> np.ndarray:
        """The bits above the distance field of each value (field/dazzle/reflectivity)."""
        return self.raw >> self.distance_bits


Message = Ack | Nak | Telegram | Scan


@dataclass(frozen=True)
class HostTelegram:
    """A host→LMS telegram as the device parses it: ``code`` and ``data`` (no status)."""

    code: int
    data: bytes
    address: int = HOST_ADDRESS


class Lms200FrameError(FrameError):
    """Bytes that cannot be a telegram; ``consumed`` says how many to drop."""

    def __init__(self, cause: str, consumed: int) -> None:
        super().__init__(DEVICE, cause)
        self.consumed = consumed

    def __reduce__(self):
        return (type(self), (self.cause, self.consumed))


class Lms200ChecksumError(ChecksumError):
    """A whole telegram with a wrong CRC; ``consumed`` (1) skips its STX to hunt on."""

    def __init__(self, cause: str, consumed: int) -> None:
        super().__init__(DEVICE, cause)
        self.consumed = consumed

    def __reduce__(self):
        return (type(self), (self.cause, self.consumed))


# -- geometry of a scan ----------------------------------------------------------------------


@functools.cache
def _variant_for_count(count: int) -> tuple[int, float]:
    """(angle°, resolution°) from the number of values: each variant has its own count."""
    for angle, res in (*VARIANTS, (180, 0.25)):
        if round(angle / res) + 1 == count:
            return angle, res
    return 180, 180 / max(count - 1, 1)


@functools.cache
def scan_angles(count: int) -> np.ndarray:
    """Beam angles (radians, sensor frame) of a ``count``-value scan; read-only, shared."""
    angle, res = _variant_for_count(count)
    start = (180 - angle) / 2  # the 100° variant covers 40°…140° of the LMS's 0…180°
    deg = start + res * np.arange(count) - 90.0
    out = np.radians(deg).astype(np.float32)
    out.setflags(write=False)
    return out


def value_count(angle_deg: int, resolution_deg: float) -> int:
    return round(angle_deg / resolution_deg) + 1


# -- decoding --------------------------------------------------------------------------------


# a telegram start (STX + reply address, or STX last in the buffer), or an ACK/NAK that is
# followed by one (or is last): a lone 06/15 inside garbage is data, not a handshake
_START = re.compile(rb"[\x06\x15]?\x02(?:[\x80-\x8f]|\Z)|[\x06\x15]\Z")
_HOST_START = re.compile(rb"\x02(?:\x00|\Z)")


def decode(
    buf: bytes | bytearray | memoryview, *, distance_bits: int = 13
) -> tuple[int, Message | None]:
    """Decode the first LMS→host message in ``buf``.

    Returns ``(consumed, message)``: ``(0, None)`` = need more bytes; ``(k, None)`` with
    ``k > 0`` = ``k`` bytes of garbage dropped; otherwise the message and its length.
    Raises :class:`Lms200ChecksumError` (consumed = 1) for a whole telegram with a bad CRC,
    so the caller counts it and hunts on. ``distance_bits`` is how many low bits of a value
    word are distance in the configured measuring mode (13 for the 8/80 m modes, 14 for
    16 m, 15 for 32 m, 16 for the flag-free ones).
    """
    n = len(buf)
    if n == 0:
        return 0, None
    found = _START.search(buf)
    if found is None:
        return n, None
    if found.start():
        return found.start(), None
    b0 = buf[0]
    if b0 in (ACK, NAK):
        if n == 1:
            return 0, None  # a handshake byte or garbage: what follows decides
        return 1, Ack() if b0 == ACK else Nak()
    if n < 4:
        return 0, None
    length = buf[2] | (buf[3] << 8)
    if length < 2 or length > MAX_LENGTH:
        return 1, None  # implausible length: not a start after all
    if n >= 5 and buf[4] not in REPLY_CODES:
        return 1, None
    if n >= 7 and buf[4] == SCAN:
        count = (buf[5] | (buf[6] << 8)) & 0x03FF
        if length not in (2 * count + 4, 2 * count + 6):
            return 1, None
    total = length + 6
    if n < total:
        return 0, None
    frame = bytes(buf[:total])
    expected = frame[-2] | (frame[-1] << 8)
    actual = crc16(frame[:-2])
    if expected != actual:
        raise Lms200ChecksumError(
            f"telegram {frame[4]:02X} of {total} bytes: CRC {expected:04X}, computed {actual:04X}",
            1,
        )
    code = frame[4]
    address = frame[1] & 0x0F
    status = frame[-3]
    if code == SCAN:
        return total, _scan(frame, length, status, distance_bits)
    return total, Telegram(code, frame[5:-3], status, address)


def _scan(frame: bytes, length: int, status: int, distance_bits: int) -> Scan:
    info = frame[5] | (frame[6] << 8)
    count = info & 0x03FF
    raw = np.frombuffer(frame, dtype="<u2", count=count, offset=7).astype(np.uint16)
    units_mm = (info >> 14) & 0x03 == 1
    mask = (1 << distance_bits) - 1
    distance = raw & np.uint16(mask)
    invalid = (distance >= mask - 8) | (distance == 0)
    ranges = distance.astype(np.float32) * np.float32(0.001 if units_mm else 0.01)
    ranges[invalid] = np.nan
    scan_index = telegram_index = None
    if length == 2 * count + 6:
        scan_index, telegram_index = frame[7 + 2 * count], frame[8 + 2 * count]
    return Scan(
        ranges=ranges,
        raw=raw,
        angles=scan_angles(count),
        count=count,
        units_mm=units_mm,
        status=status,
        partial_index=(info >> 11) & 0x03,
        scan_index=scan_index,
        telegram_index=telegram_index,
        distance_bits=distance_bits,
    )


def decode_host(buf: bytes | bytearray | memoryview) -> tuple[int, HostTelegram | None]:
    """Decode the first host→LMS telegram in ``buf`` (the device side's parser).

    Same contract as :func:`decode`; a bad CRC raises :class:`Lms200ChecksumError` (the
    LMS answers NAK).
    """
    n = len(buf)
    if n == 0:
        return 0, None
    view = bytes(buf)
    found = _HOST_START.search(view)
    if found is None:
        return n, None
    if found.start():
        return found.start(), None
    if n < 4:
        return 0, None
    length = view[2] | (view[3] << 8)
    if length < 1 or length > MAX_LENGTH:
        return 1, None
    total = length + 6
    if n < total:
        return 0, None
    frame = view[:total]
    expected = frame[-2] | (frame[-1] << 8)
    actual = crc16(frame[:-2])
    if expected != actual:
        raise Lms200ChecksumError(
            f"host telegram of {total} bytes: CRC {expected:04X}, computed {actual:04X}", 1
        )
    return total, HostTelegram(frame[4], frame[5:-2])


# -- encoding --------------------------------------------------------------------------------


def frame(payload: bytes, address: int = HOST_ADDRESS) -> bytes:
    """STX, address, length, ``payload`` (code … last byte before the CRC), CRC."""
    if not 1 <= len(payload) <= MAX_LENGTH:
        raise ValueError(f"payload of {len(payload)} bytes does not fit a telegram")
    head = bytes([STX, address, len(payload) & 0xFF, len(payload) >> 8]) + payload
    crc = crc16(head)
    return head + bytes([crc & 0xFF, crc >> 8])


def encode_reset() -> bytes:
    return frame(bytes([CMD_RESET]))


def encode_mode(mode: int, params: bytes = b"") -> bytes:
    return frame(bytes([CMD_MODE, mode]) + params)


def encode_setup_mode(password: bytes = DEFAULT_PASSWORD) -> bytes:
    """Enter installation (setup) mode; needed before :func:`encode_write_config`."""
    if len(password) != 8:
        raise ValueError("the LMS password is exactly 8 bytes")
    return encode_mode(MODE_SETUP, password)


def encode_start_stream() -> bytes:
    """Continuous output of all values (``B0`` telegrams back to back)."""
    return encode_mode(MODE_STREAM)


def encode_stop_stream() -> bytes:
    """Monitoring mode: values only on request (stops a running stream)."""
    return encode_mode(MODE_MONITOR)


def encode_baud(baudrate: int) -> bytes:
    """Switch the session baud (the ``A0`` reply still comes at the old rate)."""
    try:
        return encode_mode(BAUD_CODES[baudrate])
    except KeyError:
        raise ValueError(f"the LMS200 talks at {', '.join(map(str, BAUD_RATES))} Bd") from None


def encode_request_scan() -> bytes:
    return frame(bytes([CMD_SCAN, 0x01]))


def encode_status_request() -> bytes:
    return frame(bytes([CMD_STATUS]))


def encode_errors_request() -> bytes:
    return frame(bytes([CMD_ERRORS]))


def encode_type_request() -> bytes:
    return frame(bytes([CMD_TYPE]))


def encode_variant(angle_deg: int, resolution_deg: float) -> bytes:
    """Scan angle (100/180°) and resolution (0.25/0.5/1°), sent as u16 ° and 1/100 °."""
    centi = round(resolution_deg * 100)
    return frame(
        bytes([CMD_VARIANT]) + angle_deg.to_bytes(2, "little") + centi.to_bytes(2, "little")
    )


def encode_read_config() -> bytes:
    return frame(bytes([CMD_READ_CONFIG]))


def encode_write_config(block: bytes) -> bytes:
    if len(block) not in (32, 34):
        raise ValueError(f"config block must be 32 or 34 bytes, got {len(block)}")
    return frame(bytes([CMD_WRITE_CONFIG]) + block)


# device side (the emulator)


def encode_reply(code: int, data: bytes = b"", status: int = STATUS_OK, address: int = 0) -> bytes:
    """An LMS→host telegram: reply ``code`` (command + 0x80), ``data``, status byte."""
    return frame(bytes([code]) + data + bytes([status]), REPLY_BIT | address)


def encode_scan(
    raw: np.ndarray,
    *,
    units_mm: bool,
    status: int = STATUS_OK,
    indices: tuple[int, int] | None = None,
    partial_index: int = 0,
) -> bytes:
    """A ``B0`` telegram from raw value words (distance in the unit, flags included)."""
    values = np.asarray(raw, dtype="<u2")
    count = values.size
    if not 1 <= count <= 721:
        raise ValueError(f"a scan has 1…721 values, got {count}")
    info = count | (partial_index & 0x03) << 11 | (1 << 14 if units_mm else 0)
    data = info.to_bytes(2, "little") + values.tobytes()
    if indices is not None:
        data += bytes([indices[0] & 0xFF, indices[1] & 0xFF])
    return encode_reply(SCAN, data, status)


# -- reply payloads --------------------------------------------------------------------------


def baud_word(baudrate: int) -> int:
    """How ``B1`` reports a baud rate: ``0x8000 | (1e6 / baud - 1)``."""
    return 0x8000 | (round(1_000_000 / baudrate) - 1)


def baud_from_word(word: int) -> int:
    """The standard rate nearest to what a ``B1`` baud word encodes."""
    approx = 1_000_000 / ((word & 0x7FFF) + 1)
    return min(BAUD_RATES, key=lambda rate: abs(rate - approx))


@dataclass(frozen=True)
class DeviceStatus:
    """The fields of a ``B1`` status telegram the driver uses."""

    software: str
    operating_mode: int
    device_error: int
    measuring_mode: int
    angle_deg: int
    resolution_deg: float
    baudrate: int
    permanent_baud: bool
    address: int
    units_mm: bool
    laser_on: bool


def parse_status(data: bytes) -> DeviceStatus:
    """Parse the data of a ``B1`` telegram (offsets count the ``B1`` byte as 0)."""
    if len(data) < STATUS_DATA_LEN:
        raise Lms200FrameError(f"status telegram has {len(data)} data bytes, not 152", 0)

    def at(offset: int) -> int:
        return data[offset - 1]

    def word(offset: int) -> int:
        return data[offset - 1] | (data[offset] << 8)

    return DeviceStatus(
        software=data[0:7].decode("ascii", "replace").strip(),
        operating_mode=at(8),
        device_error=at(9),
        measuring_mode=at(102),
        angle_deg=word(107),
        resolution_deg=word(109) / 100,
        baudrate=baud_from_word(word(116)),
        permanent_baud=bool(at(119)),
        address=at(120),
        units_mm=at(122) == 1,
        laser_on=bool(at(123)),
    )


def encode_status_data(status: DeviceStatus, boot_prom: str = "V01.02 ") -> bytes:
    """The 152 data bytes of a ``B1`` telegram for ``status`` (the emulator's side)."""
    data = bytearray(STATUS_DATA_LEN)

    def put(offset: int, value: int) -> None:
        data[offset - 1] = value

    def put_word(offset: int, value: int) -> None:
        data[offset - 1 : offset + 1] = value.to_bytes(2, "little")

    data[0:7] = status.software.encode("ascii")[:7].ljust(7)
    put(8, status.operating_mode)
    put(9, status.device_error)
    put(102, status.measuring_mode)
    put_word(107, status.angle_deg)
    put_word(109, round(status.resolution_deg * 100))
    put_word(116, baud_word(status.baudrate))
    put(119, int(status.permanent_baud))
    put(120, status.address)
    put(122, int(status.units_mm))
    put(123, int(status.laser_on))
    data[123:130] = boot_prom.encode("ascii")[:7].ljust(7)
    return bytes(data)


def distance_bits_for_mode(measuring_mode: int) -> int:
    """Distance bits of a value word in measuring mode ``measuring_mode`` (config byte 5)."""
    return {0x03: 14, 0x04: 14, 0x05: 15, 0x06: 15, 0x0F: 16, 0x3F: 16}.get(measuring_mode, 13)
