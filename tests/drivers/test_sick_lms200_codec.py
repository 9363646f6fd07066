"""SICK LMS200 codec: reference vectors byte for byte, a real scan, framing, hunting, fuzz."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from edgeloc.drivers import sick_lms200_codec as codec
from edgeloc.drivers.sick_lms200 import decode  # the contract import path
from edgeloc.drivers.sick_lms200_codec import (
    Ack,
    Nak,
    Scan,
    Telegram,
    crc16,
    encode_baud,
    encode_read_config,
    encode_request_scan,
    encode_setup_mode,
    encode_start_stream,
    encode_status_request,
    encode_stop_stream,
    encode_type_request,
    encode_variant,
)
from edgeloc.errors import FrameError

# A real 361-value B0 telegram recorded from an LMS (DTU usick.cpp), mm units, status 0x10.
REAL_SCAN = bytes.fromhex(
    "02 80 d6 02 b0 69 41 cb 08 cb 08 c2 08 c2 08 c3 08 ba 08 b9 08 b0 08 9e 08 89 08 62 08"
    "44 08 21 08 13 08 f8 07 e9 07 e9 07 e2 07 e7 07 e8 07 e5 07 f0 07 e8 07 e8 07 ea 07 e3"
    "07 e3 07 e5 07 d0 07 c2 07 b8 07 c3 07 44 07 32 07 20 07 1f 07 17 07 01 07 2b 07 55 07"
    "5f 07 57 07 43 07 58 07 15 08 b8 08 c2 08 ab 08 44 08 ed 07 a7 07 5e 07 1c 07 d4 06 86"
    "06 82 06 cb 06 11 09 1b 09 24 09 2d 09 36 09 36 09 3f 09 3f 09 d5 08 34 08 f3 07 07 08"
    "05 08 15 08 1d 08 1a 08 2b 08 15 08 16 08 15 08 09 08 fb 07 d8 07 02 08 ec 07 c7 07 7f"
    "07 90 07 a1 12 75 12 37 10 20 0f e9 0e a5 0e 65 0e 30 0e fc 0d cb 0d 9b 0d 72 0d 3e 0d"
    "11 0d e0 0c b3 0c 93 0c 67 0c 42 0c 25 0c 3d 0c 3e 0c 06 0c ec 0b d9 0b f6 0b f2 0b 0a"
    "0c 17 0c 32 0c 43 0c 5e 0c 79 0c 6d 0c 51 0c 3c 0c 30 0c 31 0c 3f 0c 75 0c cc 0c 0f 0d"
    "1c 0d 89 0d d6 0d 0a 0c c6 0b c9 0d d3 0d cf 0d be 0d a3 0d 93 0d 87 0d 10 0d 6e 0d 92"
    "0d a5 0d ac 0d ac 0d a9 0d 73 0d 6c 0d 60 0d 63 0d 5c 0d 4d 0d 45 0d 36 0d 1c 0d 13 0d"
    "d6 0c d5 0c 18 0d 1c 0d 16 0d 1c 0d f1 0c e9 0c e2 0c dc 0c e5 0c d2 0c cd 0c e6 0c d2"
    "0c d8 0c d0 0c db 0c d7 0c e1 0c d5 0c d7 0c dc 0c db 0c d9 0c e4 0c e4 0c e6 0c e2 0c"
    "e8 0c e8 0c ec 0c fb 0c ed 0c f1 0c f6 0c fd 0c 03 0d 07 0d 0a 0d 1d 0d 1e 0d 27 0d 36"
    "0d 44 0d 3c 0d 37 0d 41 0d 4a 0d 54 0d 62 0d 5b 0d 62 0d 77 0d 76 0a 71 0a 83 0a 82 0a"
    "81 0a 80 0a 81 0a 82 0a 72 0a 92 0a 98 0d b1 0c bc 0c 26 0c 89 0b 20 0b 3d 0b a8 0b af"
    "0b b4 0b c0 0b c6 0b d0 0b da 0b e2 0b e8 0b ed 0b f8 0b 0a 0c 03 0c 0f 0c 35 0c 41 0c"
    "39 0c 28 0c f2 0b b7 0b 5a 0e cf 0d 92 0b b9 08 45 08 43 08 ab 08 26 0b 4f 0b 83 0b 30"
    "0c 7f 0d 37 11 68 0f 70 0b 41 0b 7a 22 65 22 63 22 58 22 49 22 43 22 3e 22 33 22 2c 22"
    "25 22 1d 22 15 22 15 22 18 22 07 22 05 22 00 22 ff 21 fd 21 f8 21 f1 21 e3 21 e0 21 d9"
    "21 d2 21 d7 21 cb 21 d0 21 da 21 cf 21 cf 21 d0 21 cb 21 ca 21 c2 21 c2 21 b9 21 b9 21"
    "b4 21 b0 21 af 21 9e 21 97 21 98 21 a4 21 a1 21 9c 21 c2 21 c3 21 bf 21 bf 21 c1 21 b4"
    "21 b8 21 bf 21 c3 21 bd 21 c8 21 ca 21 c0 21 d0 21 d1 21 c5 21 ca 21 d1 21 f0 21 32 22"
    "2f 22 2b 22 2f 22 2a 22 2f 22 2f 22 4f 22 5d 22 5e 22 70 22 86 22 b5 22 cc 22 1c 23 3c"
    "05 48 05 d4 21 2f 23 fe 22 c0 22 2b 23 3c 05 3a 05 33 05 33 05 28 05 1e 05 1b 23 b1 22"
    "d7 22 18 05 10 64 47"
)

# (encoder output, reference telegram) from docs/protocols/sick-lms200.md §3
VECTORS = [
    (encode_setup_mode(), "02 00 0A 00 20 00 53 49 43 4B 5F 4C 4D 53 BE C5"),
    (encode_start_stream(), "02 00 02 00 20 24 34 08"),
    (encode_stop_stream(), "02 00 02 00 20 25 35 08"),
    (codec.encode_reply(codec.MODE_REPLY, b"\x00"), "02 80 03 00 A0 00 10 16 0A"),
    (codec.encode_reply(codec.MODE_REPLY, b"\x00", address=1), "02 81 03 00 A0 00 10 36 1A"),
    (encode_status_request(), "02 00 01 00 31 15 12"),
    (encode_request_scan(), "02 00 02 00 30 01 31 18"),
    (encode_baud(9600), "02 00 02 00 20 42 52 08"),
    (encode_baud(19200), "02 00 02 00 20 41 51 08"),
    (encode_baud(38400), "02 00 02 00 20 40 50 08"),
    (encode_baud(500000), "02 00 02 00 20 48 58 08"),
    (encode_variant(180, 0.5), "02 00 05 00 3B B4 00 32 00 3B 1F"),
    (
        codec.encode_reply(codec.VARIANT, bytes.fromhex("01 B4 00 32 00")),
        "02 80 07 00 BB 01 B4 00 32 00 10 03 9D",
    ),
    (encode_variant(100, 1.0), "02 00 05 00 3B 64 00 64 00 1D 0F"),
    (encode_variant(100, 0.5), "02 00 05 00 3B 64 00 32 00 B1 59"),
    (encode_variant(100, 0.25), "02 00 05 00 3B 64 00 19 00 E7 72"),
    (encode_variant(180, 1.0), "02 00 05 00 3B B4 00 64 00 97 49"),
    (encode_type_request(), "02 00 01 00 3A 1E 12"),
    (encode_read_config(), "02 00 01 00 74 50 12"),
    (codec.frame(bytes.fromhex("45 01 00")), "02 00 03 00 45 01 00 A6 D2"),
    (codec.frame(bytes.fromhex("41 00")), "02 00 02 00 41 00 D2 69"),
]


@pytest.mark.parametrize(("encoded", "expected"), VECTORS, ids=[v[1][12:20] for v in VECTORS])
def test_reference_vectors_byte_for_byte(encoded: bytes, expected: str) -> None:
    assert encoded == bytes.fromhex(expected)
    assert crc16(encoded[:-2]) == int.from_bytes(encoded[-2:], "little")


def test_real_scan_decodes_exactly() -> None:
    assert len(REAL_SCAN) == 732
    assert crc16(REAL_SCAN[:-2]) == 0x4764 == codec.crc16_reference(REAL_SCAN[:-2])
    used, scan = decode(REAL_SCAN)
    assert used == 732 and isinstance(scan, Scan)
    assert scan.count == 361 and scan.units_mm and scan.status == 0x10 and scan.ok
    assert (scan.angle_deg, scan.resolution_deg) == (180, 0.5)
    assert scan.raw[:4].tolist() == [0x08CB, 0x08CB, 0x08C2, 0x08C2]
    assert scan.raw[-2:].tolist() == [0x22D7, 0x0518]
    assert scan.ranges.dtype == np.float32 and scan.ranges.shape == (361,)
    assert scan.ranges[0] == pytest.approx(2.251)
    # in the 8 m modes bit 13 is the field-A flag: 0x22D7 is 727 mm with field A set
    assert scan.ranges[-2] == pytest.approx(0.727) and scan.flags()[-2] == 1
    assert scan.ranges[-1] == pytest.approx(1.304)
    _, wide = decode(REAL_SCAN, distance_bits=15)  # in the 32 m modes it is 8.919 m
    assert wide.ranges[-2] == pytest.approx(8.919)
    np.testing.assert_allclose(
        scan.angles[[0, 180, 360]], np.radians([-90.0, 0.0, 90.0]), atol=1e-6
    )


def test_scan_encode_decode_round_trip_with_indices_and_invalid_codes() -> None:
    raw = np.array([1000, 0x1FFF, 0x1FF7, 0x1FF6, 0, 2500], dtype=np.uint16)
    raw = np.concatenate([raw, np.full(95, 1234, np.uint16)])  # 101 values: 100°/1°
    telegram = codec.encode_scan(raw, units_mm=False, indices=(7, 200))
    assert len(telegram) == 2 * 101 + 12
    used, scan = decode(telegram)
    assert used == len(telegram)
    assert (scan.angle_deg, scan.resolution_deg) == (100, 1.0)
    assert (scan.scan_index, scan.telegram_index) == (7, 200)
    assert not scan.units_mm
    np.testing.assert_array_equal(scan.raw, raw)
    r = scan.ranges
    assert r[0] == pytest.approx(10.0) and r[3] == pytest.approx(81.82) and r[5] == 25.0
    assert np.isnan(r[1]) and np.isnan(r[2]) and np.isnan(r[4])
    np.testing.assert_allclose(scan.angles[[0, -1]], np.radians([-50.0, 50.0]), atol=1e-6)


@pytest.mark.parametrize(
    ("angle", "res", "before_ms"),
    # the mean beam time before the end of the sweep (the LMS sends when it ends): the
    # mirror turns at 75 Hz, 0.5 deg interlaces 2 turns, 0.25 deg 4
    [(180, 1.0, 3.333), (180, 0.5, 10.0), (100, 1.0, 1.852), (100, 0.25, 21.852)],
)
def test_a_scan_was_measured_before_it_was_sent(angle: int, res: float, before_ms: float) -> None:
    raw = np.full(codec.value_count(angle, res), 1000, np.uint16)
    _, scan = decode(codec.encode_scan(raw, units_mm=True))
    sent = replace(scan, stamp=50.0)
    assert (sent.stamp - sent.measured_at) * 1e3 == pytest.approx(before_ms, abs=1e-3)


@pytest.mark.parametrize(
    ("angle", "res", "first", "last"),
    [(180, 1.0, -90, 90), (180, 0.5, -90, 90), (100, 1.0, -50, 50), (100, 0.25, -50, 50)],
)
def test_scan_angles_per_variant(angle: int, res: float, first: float, last: float) -> None:
    count = codec.value_count(angle, res)
    angles = codec.scan_angles(count)
    assert angles.size == count and not angles.flags.writeable
    np.testing.assert_allclose(np.degrees(angles[[0, -1]]), [first, last], atol=1e-4)
    np.testing.assert_allclose(np.diff(np.degrees(angles)), res, atol=1e-4)


MESSAGES = [
    (REAL_SCAN, Scan),
    (bytes.fromhex("02 80 03 00 A0 00 10 16 0A"), Telegram),
    (bytes.fromhex("02 80 07 00 BB 01 B4 00 32 00 10 03 9D"), Telegram),
    (codec.encode_reply(codec.STATUS, bytes(152)), Telegram),
]


def decode_all(stream: bytes, *, chunk: int | None = None) -> tuple[list, int]:
    """Feed ``stream`` in chunks like a driver; returns messages and dropped byte count."""
    buf = bytearray()
    out, dropped, errors = [], 0, 0
    pieces = (
        [stream] if chunk is None else [stream[i : i + chunk] for i in range(0, len(stream), chunk)]
    )
    for piece in pieces:
        buf += piece
        while buf:
            try:
                used, msg = decode(buf)
            except FrameError as exc:
                used, msg = exc.consumed, None
                errors += 1
            if used == 0:
                break
            if msg is None:
                dropped += used
            else:
                out.append(msg)
            del buf[:used]
    return out, dropped


@pytest.mark.parametrize(("telegram", "kind"), MESSAGES)
def test_each_message_whole_split_and_byte_by_byte(telegram: bytes, kind: type) -> None:
    for chunk in (None, len(telegram) // 2 + 1, 1):
        got, dropped = decode_all(telegram, chunk=chunk)
        assert len(got) == 1 and isinstance(got[0], kind) and dropped == 0, chunk
    for cut in range(len(telegram)):
        assert decode(telegram[:cut]) == (0, None) or cut == 0


def test_reply_fields() -> None:
    _, reply = decode(MESSAGES[2][0])
    assert reply.code == codec.VARIANT and reply.ok and reply.data == bytes.fromhex("01B4003200")
    _, mode = decode(MESSAGES[1][0])
    assert mode.code == codec.MODE_REPLY and mode.ok and mode.status == 0x10


def test_ack_and_nak_bytes() -> None:
    stream = b"\x06" + MESSAGES[1][0] + b"\x15" + MESSAGES[1][0]
    got, dropped = decode_all(stream)
    assert [type(m) for m in got] == [Ack, Telegram, Nak, Telegram] and dropped == 0
    assert decode(b"\x06") == (0, None)  # a trailing 06 waits: handshake or garbage?
    assert decode(b"\x06\x41")[1] is None  # 06 followed by garbage is garbage


def test_garbage_before_and_after_is_dropped_and_counted() -> None:
    junk = bytes([0x55, 0x02, 0x33, 0x80, 0x02, 0x80, 0xFF, 0xFF, 0x10])
    got, dropped = decode_all(junk + REAL_SCAN + junk)
    assert [type(m) for m in got] == [Scan]
    assert dropped == 2 * len(junk)


def test_corrupted_frame_then_good_one() -> None:
    bad = bytearray(REAL_SCAN)
    bad[400] ^= 0x40
    with pytest.raises(codec.Lms200ChecksumError) as info:
        decode(bytes(bad))
    assert info.value.consumed == 1 and "CRC" in str(info.value)
    got, _ = decode_all(bytes(bad) + REAL_SCAN)
    assert len(got) == 1 and isinstance(got[0], Scan)
    np.testing.assert_array_equal(got[0].raw, decode(REAL_SCAN)[1].raw)


def test_implausible_headers_are_hunted_past_without_waiting() -> None:
    # length 0x7FFF: not a telegram; unknown reply code 0x55; B0 whose count disagrees with L
    for header in ("02 80 FF 7F", "02 80 03 00 55", "02 80 D6 02 B0 10 00"):
        used, msg = decode(bytes.fromhex(header))
        assert used == 1 and msg is None, header


def test_host_side_decoder() -> None:
    stream = b"\x00\xff" + encode_variant(180, 0.5) + encode_status_request()
    used, msg = codec.decode_host(stream)
    assert (used, msg) == (2, None)
    used, msg = codec.decode_host(stream[2:])
    assert msg == codec.HostTelegram(codec.CMD_VARIANT, bytes.fromhex("B4003200"))
    bad = bytearray(encode_status_request())
    bad[-1] ^= 1
    with pytest.raises(codec.Lms200ChecksumError):
        codec.decode_host(bytes(bad))


def test_status_block_round_trip_and_baud_words() -> None:
    assert [codec.baud_word(b) for b in codec.BAUD_RATES] == [0x8067, 0x8033, 0x8019, 0x8001]
    assert [codec.baud_from_word(w) for w in (0x8067, 0x8033, 0x8019, 0x8001)] == list(
        codec.BAUD_RATES
    )
    status = codec.DeviceStatus("V02.10", 0x25, 0, 6, 100, 0.25, 38400, True, 0, True, True)
    data = codec.encode_status_data(status)
    assert len(data) == 152 and data[115:117] == bytes([0x19, 0x80])  # offset 116 (B1 = 0)
    assert codec.parse_status(data) == status


def test_encoders_reject_what_the_lms_cannot_do() -> None:
    with pytest.raises(ValueError, match="9600"):
        encode_baud(115200)
    with pytest.raises(ValueError, match="8 bytes"):
        encode_setup_mode(b"short")
    with pytest.raises(ValueError, match="32 or 34"):
        codec.encode_write_config(bytes(10))


@settings(max_examples=200, deadline=None)
@given(st.binary(max_size=600))
def test_fast_crc_equals_the_reference(data: bytes) -> None:
    assert crc16(data) == codec.crc16_reference(data)


fragments = st.sampled_from([m[0] for m in MESSAGES[1:]] + [b"\x06", b"\x15", b"\x02\x80"])


@settings(max_examples=300, deadline=None)
@given(st.lists(st.one_of(st.binary(max_size=40), fragments), max_size=12))
def test_fuzz_decode_only_raises_frame_errors_and_always_progresses(parts: list[bytes]) -> None:
    buf = bytearray(b"".join(parts))
    steps = 0
    while buf:
        steps += 1
        assert steps <= 10_000
        try:
            used, _ = decode(buf)
        except FrameError as exc:
            used = exc.consumed
            assert used >= 1
        if used == 0:
            # waiting for more: only ever for a plausible, still incomplete telegram
            assert len(buf) < codec.MAX_FRAME
            assert buf[0] in (codec.STX, codec.ACK, codec.NAK)
            break
        assert 1 <= used <= len(buf)
        del buf[:used]
    # and once the line brings more (anything), it moves on
    if buf:
        tail = bytes(buf) + bytes(codec.MAX_FRAME)
        used = 0
        try:
            used, _ = decode(tail)
        except FrameError as exc:
            used = exc.consumed
        assert used >= 1
