"""Hokuyo URG-04LX codec: reference vectors byte for byte, splitting, hunting, fuzzing."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from edgeloc.drivers import hokuyo_urg_codec as codec
from edgeloc.drivers.hokuyo_urg import decode  # the contract import path
from edgeloc.drivers.hokuyo_urg_codec import Deframer, Fault, Reply, Scan, decode_detail
from edgeloc.errors import FrameError

# ------------------------------------------------------------------ reference vectors (§3.1)

SUMS = [
    ("00", "P"),
    ("99", "b"),
    ("01", "Q"),
    ("02", "R"),
    ("0E", "e"),
    ("10", "Q"),
    ("VEND:Hokuyo Automatic Co.,Ltd.", "["),
    ("PROD:SOKUIKI Sensor URG-04LX", "["),
    ("FIRM:3.1.00(18/Jan./2007)", "`"),
    ("PROT:SCIP 2.0", "N"),
    ("SERI:H0614967", "V"),
    ("MODL:URG-04LX(Hokuyo Automatic Co.,Ltd.)", "N"),
    ("DMIN:20", "4"),
    ("DMAX:5600", "_"),
    ("ARES:1024", "\\"),
    ("AMIN:44", "7"),
    ("AMAX:725", "o"),
    ("AFRT:384", "6"),
    ("SCAN:600", "e"),
    ("LASR:OFF", "7"),
    ("MESM:IDLE", ":"),
    ("TIME:081615", "N"),
    ("STAT:Sensor works well.", "8"),
    ("SCSP:Initial(600[rpm])<-Default setting by user", "A"),
    ("SBPS:19200[bps]<-Default setting by user", "A"),
]


def test_checksum_reference_vectors() -> None:
    got = [(body, chr(codec.checksum(body.encode()))) for body, _ in SUMS]
    assert got == SUMS


def test_parameter_line_sum_excludes_semicolon() -> None:
    assert codec.param_line("VEND", "Hokuyo Automatic Co.,Ltd.") == (
        b"VEND:Hokuyo Automatic Co.,Ltd.;["
    )


def test_character_encodings() -> None:
    for value, width, chars in (
        (1234, 2, b"CB"),
        (5432, 3, b"1Dh"),
        (16_000_000, 4, b"m2@0"),
        (4095, 2, b"oo"),
    ):
        assert codec.encode_values([value], width) == chars
        assert codec.decode_values(chars, width).tolist() == [value]


def test_decode_values_rejects_bad_input() -> None:
    with pytest.raises(FrameError):
        codec.decode_values(b"0CB1", 3)
    with pytest.raises(FrameError):
        codec.decode_values(b"0C\x7f", 3)


GD = b"GD0384038501\n00P\n00?Xg\n0CB1DhB\n\n"
GS = b"GS0384038501\n00P\n00?Xg\nCBooS\n\n"
MD_ACK = b"MD0384038501002\n00P\n\n"
MD_1 = b"MD0384038501001\n99b\n00A<M\n0CB1DhB\n\n"
MD_0 = b"MD0384038501000\n99b\n00B`2\n0CB1DhB\n\n"
TM1 = b"TM1\n00P\nm2@0?\n\n"
VV = (
    b"VV\n00P\nVEND:Hokuyo Automatic Co.,Ltd.;[\nPROD:SOKUIKI Sensor URG-04LX;[\n"
    b"FIRM:3.1.00(18/Jan./2007);`\nPROT:SCIP 2.0;N\nSERI:H0614967;V\n\n"
)
SCIP1_SWITCH = b"SCIP2.0\n0\n\n"


def test_gd_vector() -> None:
    n, scan = decode(GD)
    assert n == len(GD)
    assert isinstance(scan, Scan)
    assert (scan.command, scan.first_step, scan.last_step, scan.cluster) == ("GD", 384, 385, 1)
    assert scan.timestamp == 1000
    assert scan.raw.tolist() == [1234, 5432]
    assert scan.ranges.dtype == np.float32
    np.testing.assert_allclose(scan.ranges, [1.234, 5.432], rtol=1e-6)
    assert scan.codes.tolist() == [-1, -1]
    assert scan.angle_min == 0.0
    assert scan.angle_increment == pytest.approx(2 * math.pi / 1024)


def test_a_scan_was_measured_at_its_middle_step() -> None:
    _, scan = decode(GD)  # steps 384-385: the middle at 384.5 steps after step 0
    step = 0.1 / 1024  # 600 rpm
    synced = dataclasses.replace(scan, host_time=20.0, sensor_time=19.9)
    assert synced.measured_at == pytest.approx(19.9 + 384.5 * step, abs=1e-12)
    # without the TM offset: the sending time less the half step after the middle
    unsynced = dataclasses.replace(scan, host_time=20.0)
    assert unsynced.measured_at == pytest.approx(20.0 - 0.5 * step, abs=1e-12)


def test_gs_vector() -> None:
    n, scan = decode(GS)
    assert n == len(GS) and isinstance(scan, Scan)
    assert scan.raw.tolist() == [1234, 4095]


def test_md_vectors_remaining_count() -> None:
    n, ack = decode(MD_ACK)
    assert n == len(MD_ACK)
    assert ack == Reply("MD0384038501002", "00")
    scans = [decode(MD_1)[1], decode(MD_0)[1]]
    assert [s.remaining for s in scans] == [1, 0]  # type: ignore[union-attr]
    assert [s.timestamp for s in scans] == [1100, 1200]  # type: ignore[union-attr]
    assert all(s.raw.tolist() == [1234, 5432] for s in scans)  # type: ignore[union-attr]


def test_tm1_vector() -> None:
    _, reply = decode(TM1)
    assert isinstance(reply, Reply)
    assert codec.decode_time(reply) == 16_000_000


def test_vv_vector_params() -> None:
    n, reply = decode(VV)
    assert n == len(VV) and isinstance(reply, Reply)
    assert reply.params()["SERI"] == "H0614967"
    assert reply.params()["PROT"] == "SCIP 2.0"
    assert reply.bad_sums == 0


def test_param_sum_including_semicolon_accepted() -> None:
    body = b"DMIN:20;"
    frame = b"PP\n00P\n" + body + bytes((codec.checksum(body),)) + b"\n\n"
    _, reply = decode(frame)
    assert isinstance(reply, Reply) and reply.params() == {"DMIN": "20"} and not reply.bad_sums


def test_vv_bad_serial_sum_tolerated_other_replies_not() -> None:
    bad_vv = VV.replace(b"H0614967;V", b"H0614967;!")
    _, reply = decode(bad_vv)
    assert isinstance(reply, Reply) and reply.bad_sums == 1
    assert reply.params()["SERI"] == "H0614967"
    bad_pp = b"PP\n00P\nDMIN:20;5\n\n"
    assert decode_detail(bad_pp)[1:] == (None, Fault.CHECKSUM)
    out, d = _feed_all([bad_pp])
    assert out == [] and d.checksum_errors == 1 and d.dropped_bytes == len(bad_pp)


def test_scip1_reply() -> None:
    n, reply = decode(SCIP1_SWITCH)
    assert n == len(SCIP1_SWITCH)
    assert isinstance(reply, Reply) and reply.scip1 and reply.status == "0"
    assert reply.command == "SCIP2.0"
    _, g = decode(b"G04472501\n0\nCBCB\n\n")
    assert isinstance(g, Reply) and g.command == "G" and g.lines == ("CBCB",)


# ------------------------------------------------------------------------------ encoders


def test_encoders_byte_exact() -> None:
    assert codec.encode_scip2() == b"SCIP2.0\n"
    assert codec.encode_vv() == b"VV\n"
    assert codec.encode_pp() == b"PP\n"
    assert codec.encode_ii() == b"II\n"
    assert codec.encode_bm() == b"BM\n"
    assert codec.encode_qt() == b"QT\n"
    assert codec.encode_rs() == b"RS\n"
    assert codec.encode_tm(1, tag="a") == b"TM1;a\n"
    assert codec.encode_md(384, 385, 1, 0, 2) == b"MD0384038501002\n"
    assert codec.encode_md(44, 725, 3, 1, 0, two_char=True) == b"MS0044072503100\n"
    assert codec.encode_gd(44, 725, 1) == b"GD0044072501\n"
    assert codec.encode_gd(384, 385, two_char=True) == b"GS0384038501\n"


def test_encoders_reject_bad_arguments() -> None:
    for call in (
        lambda: codec.encode_md(10, 5),
        lambda: codec.encode_md(0, 769),
        lambda: codec.encode_md(0, 10, skip=10),
        lambda: codec.encode_tm(3),
        lambda: codec.encode_vv(tag="x" * 17),
        lambda: codec.encode_vv(tag="bad;char"),
    ):
        with pytest.raises(ValueError):
            call()


def test_scan_reply_round_trip_682_values_splits_values_across_lines() -> None:
    raw = np.arange(682, dtype=np.int64) * 7 + 20
    raw[[0, 5, 600]] = [0, 7, 19]  # error codes
    frame = codec.encode_scan_reply(b"GD0044072501", b"00", 11_149_560, raw, 3)
    lines = frame.split(b"\n")
    assert [len(x) for x in lines[3:35]] == [65] * 31 + [63]  # 31 full lines + 62 chars + sum
    assert len(frame) == 2134  # the real capture's size
    n, scan = decode(frame)
    assert n == len(frame) and isinstance(scan, Scan)
    assert scan.raw.tolist() == raw.tolist()
    assert scan.timestamp == 11_149_560
    assert np.isnan(scan.ranges[[0, 5, 600]]).all()
    assert scan.codes[[0, 5, 600]].tolist() == [0, 7, 19]
    assert (scan.codes[1:5] == -1).all()
    assert len(scan.angles) == 682
    assert scan.angles[0] == pytest.approx((44 - 384) * 2 * math.pi / 1024, abs=1e-6)
    assert not scan.ranges.flags.writeable


def test_cluster_count_and_angles() -> None:
    raw = np.full(228, 1000)  # ceil(682 / 3)
    frame = codec.encode_scan_reply(b"MD0044072503100", b"99", 0, raw, 3)
    _, scan = decode(frame)
    assert isinstance(scan, Scan) and scan.cluster == 3 and scan.skip == 1
    assert scan.angle_increment == pytest.approx(3 * 2 * math.pi / 1024)
    assert scan.angle_min == pytest.approx((45 - 384) * 2 * math.pi / 1024)


def test_wrong_value_count_is_malformed() -> None:
    frame = codec.encode_scan_reply(b"GD0044072501", b"00", 0, np.full(10, 500), 3)
    assert decode_detail(frame)[1:] == (None, Fault.MALFORMED)
    out, d = _feed_all([frame])
    assert out == [] and d.malformed == 1 and d.dropped_bytes == len(frame)


# --------------------------------------------------------------- split, garbage, corruption

VECTORS = [GD, GS, MD_ACK, MD_1, MD_0, TM1, VV, SCIP1_SWITCH]


def _feed_all(chunks: list[bytes]) -> tuple[list[object], Deframer]:
    d = Deframer()
    out: list[object] = []
    for chunk in chunks:
        out += d.feed(chunk)
    return out, d


def _summary(message: object) -> object:
    if isinstance(message, Scan):
        return ("scan", message.command, message.timestamp, message.raw.tolist())
    return message


@pytest.mark.parametrize("frame", VECTORS)
def test_each_message_whole_split_and_bytewise(frame: bytes) -> None:
    # the pure function reports "need more" on every proper prefix
    for i in range(len(frame)):
        assert decode(frame[:i]) == (0, None)
    half = len(frame) // 2
    for chunks in (
        [frame],
        [frame[:half], frame[half:]],
        [frame[i : i + 1] for i in range(len(frame))],
    ):
        out, d = _feed_all(chunks)
        assert [_summary(m) for m in out] == [_summary(decode(frame)[1])]
        assert d.dropped_bytes == 0 and not d.buffer


def test_garbage_before_and_after() -> None:
    garbage = b"\x00\xff garbage 0fa0dG\n99b\nzz"
    for frame in VECTORS:
        out, d = _feed_all([garbage + frame + b"\x13\x37" + frame + b"\nxx"])
        assert [_summary(m) for m in out] == [_summary(decode(frame)[1])] * 2, frame
        assert d.dropped_bytes == len(garbage) + 2 + 3, frame
        assert not d.buffer  # "xx" cannot start a reply


def test_garbage_without_newline_before_message() -> None:
    out, d = _feed_all([b"\xfe\xfe" + GD])
    assert len(out) == 1 and d.dropped_bytes == 2


def test_corrupted_then_good_counts_checksum_error() -> None:
    bad = MD_1.replace(b"0CB1DhB", b"0CB1DiB")
    out, d = _feed_all([bad + MD_0])
    assert [m.remaining for m in out] == [0]  # type: ignore[attr-defined]
    assert d.checksum_errors == 1
    assert d.dropped_bytes == len(bad)


def test_truncated_scan_then_good() -> None:
    """A scan cut short (unplug) must not swallow the next message."""
    out, d = _feed_all([MD_1[:25] + MD_0])
    assert [m.remaining for m in out] == [0]  # type: ignore[attr-defined]
    assert d.dropped_bytes > 0


def test_joining_mid_stream() -> None:
    raw = np.arange(682) + 100
    frame = codec.encode_scan_reply(b"MD0044072501000", b"99", 5, raw, 3)
    out, d = _feed_all([frame[700:] + frame])
    assert len(out) == 1 and out[0].raw.tolist() == raw.tolist()  # type: ignore[attr-defined]
    assert d.dropped_bytes == len(frame) - 700


def test_never_waits_beyond_max_message() -> None:
    buf = b"MD0044072501000\n99b\n" + b"0" * (codec.MAX_MESSAGE_BYTES + 10)
    n, message = decode(buf)
    assert n > 0 and message is None


# ------------------------------------------------------------------------------ fuzzing


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=600))
def test_fuzz_random_bytes(data: bytes) -> None:
    _check_progress(data)


@settings(max_examples=200, deadline=None)
@given(
    st.lists(st.sampled_from(VECTORS), min_size=1, max_size=4),
    st.lists(st.tuples(st.integers(0, 10_000), st.integers(0, 255)), max_size=6),
    st.lists(st.integers(0, 10_000), max_size=4),
)
def test_fuzz_mutated_streams(frames: list[bytes], flips: list, cuts: list[int]) -> None:
    stream = bytearray(b"".join(frames))
    for pos, value in flips:
        stream[pos % len(stream)] = value
    for pos in sorted(cuts, reverse=True):
        del stream[pos % max(len(stream), 1) : pos % max(len(stream), 1) + 3]
    messages = _check_progress(bytes(stream))
    assert len(messages) <= len(frames)


def _check_progress(data: bytes) -> list[object]:
    """decode never raises, always consumes something once the buffer is big enough,
    and a full pass ends with at most one message's worth of unconsumed bytes."""
    buf = data
    messages = []
    while buf:
        try:
            n, message = decode(buf)
        except FrameError:  # allowed by the contract, though this codec never raises
            n, message = 1, None
        assert 0 <= n <= len(buf)
        if n == 0:
            assert len(buf) <= codec.MAX_MESSAGE_BYTES
            break
        if message is not None:
            messages.append(message)
        buf = buf[n:]
    padded = buf + b"\n\n" + b"\x00" * (codec.MAX_MESSAGE_BYTES + 1)
    while padded:  # with more bytes the leftover always drains: no stall
        n, _ = decode(padded)
        assert n > 0
        padded = padded[n:]
    return messages
