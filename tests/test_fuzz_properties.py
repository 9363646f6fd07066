"""Property tests for every input edgeloc parses: codecs, payloads, config, maps, logs.

The invariants live in ``fuzz/properties.py`` (shared with the atheris harnesses that
``make fuzz`` runs); here hypothesis feeds them structured inputs: valid frames, mutated
frames, garbage, arbitrary documents. Defects already reported (``KNOWN_DEFECTS``, each
pinned by a strict xfail in ``test_fuzz_regressions.py``) are tolerated by
:func:`tolerating` exactly as in the harnesses, so this file stays green while they are
open and checks everything else. The driver helpers' own codec fuzz tests cover progress
on random bytes; what is added here is that every message decoded from any stream
re-checks (checksum/CRC, re-encoding) and that mutated streams keep the contract.
"""

from __future__ import annotations

import importlib.util
import math
import re
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from edgeloc.core import landmark
from edgeloc.drivers import hokuyo_urg_codec as urg
from edgeloc.drivers import rflex_codec as rflex
from edgeloc.drivers import sick_lms200_codec as sick
from edgeloc.formats import fakenect as rec
from edgeloc.runtime import config

FUZZ = Path(__file__).resolve().parents[1] / "fuzz"


def _load_properties() -> Any:
    spec = importlib.util.spec_from_file_location("edgeloc_fuzz_properties", FUZZ / "properties.py")
    assert spec and spec.loader
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module
    spec.loader.exec_module(module)
    return module


P = _load_properties()
SITE_KEY = b"test-site-key"

# Per-call cost differs by orders of magnitude: codecs run ~10k inputs/s, the world parser
# ~50, so example counts are set per test to keep the file near 10 s of CPU.
FAST = settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
MEDIUM = settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
SLOW = settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])


@pytest.fixture(autouse=True, scope="module")
def _scratch(tmp_path_factory: pytest.TempPathFactory) -> Iterator[None]:
    before = P.SCRATCH
    P.SCRATCH = tmp_path_factory.mktemp("fuzz-scratch")
    yield
    P.SCRATCH = before


def check(name: str, *args: Any) -> Any:
    """Run ``properties.<name>`` tolerating only the known, pinned defects."""
    return P.tolerating(getattr(P, name))(*args)


def mutate(stream: bytes, edits: list[tuple[int, int, int]]) -> bytes:
    """Apply (position, kind, byte) edits: 0 overwrite, 1 insert, 2 delete 1-3 bytes."""
    out = bytearray(stream)
    for pos, kind, value in edits:
        if not out:
            out.append(value)
            continue
        i = pos % len(out)
        if kind == 0:
            out[i] = value
        elif kind == 1:
            out.insert(i, value)
        else:
            del out[i : i + 1 + value % 3]
    return bytes(out)


edits = st.lists(
    st.tuples(st.integers(0, 1 << 16), st.integers(0, 2), st.integers(0, 255)), max_size=5
)
garbage = st.binary(max_size=24)


# ------------------------------------------------------------------------------ SICK


@st.composite
def sick_telegrams(draw: st.DrawFn) -> bytes:
    if draw(st.booleans()):
        count = draw(st.sampled_from([1, 101, 181, 201, 361, 401]))
        rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
        raw = rng.integers(0, 1 << draw(st.sampled_from([13, 16])), size=count)
        indices = draw(st.none() | st.tuples(st.integers(0, 255), st.integers(0, 255)))
        return sick.encode_scan(
            np.array(raw, dtype=np.uint16),
            units_mm=draw(st.booleans()),
            status=draw(st.integers(0, 255)),
            indices=indices,
            partial_index=draw(st.integers(0, 3)),
        )
    code = draw(st.sampled_from(sorted(sick.REPLY_CODES - {sick.SCAN})))
    data = draw(st.binary(max_size=40))
    return sick.encode_reply(code, data, draw(st.integers(0, 255)), draw(st.integers(0, 15)))


sick_parts = st.lists(
    st.one_of(sick_telegrams(), garbage, st.sampled_from([b"\x06", b"\x15", b"\x02\x80"])),
    max_size=6,
)


@FAST
@given(sick_parts, edits, st.integers(13, 16))
def test_sick_every_decoded_telegram_has_a_valid_crc_and_re_encodes(parts, edit, bits) -> None:
    stream = mutate(b"".join(parts), edit)
    P.check_stream(P.sick_codec(bits), stream)


@FAST
@given(st.lists(sick_telegrams(), min_size=1, max_size=4))
def test_sick_clean_stream_yields_every_telegram(telegrams) -> None:
    got = P.check_stream(P.sick_codec(), b"".join(telegrams))
    assert len(got) == len(telegrams)


@FAST
@given(st.lists(st.binary(max_size=30), max_size=4), edits)
def test_sick_host_side_decoder_keeps_the_contract(datas, edit) -> None:
    stream = b"".join(sick.frame(bytes([0x30]) + d) for d in datas)
    P.check_stream(P.sick_host_codec(), mutate(stream, edit))


# ------------------------------------------------------------------------------ Hokuyo


@st.composite
def hokuyo_replies(draw: st.DrawFn) -> bytes:
    kind = draw(st.sampled_from(["MD", "MS", "GD", "GS", "VV", "TM"]))
    if kind in ("VV", "TM"):
        if kind == "TM":
            ts = draw(st.integers(0, (1 << 24) - 1))
            return urg.encode_reply(b"TM1", b"00", [urg.with_sum(urg.encode_values([ts], 4))])
        values = draw(st.lists(st.from_regex(r"[A-Za-z0-9 .()]{0,20}", fullmatch=True), max_size=3))
        lines = [urg.param_line(f"K{i:03d}", v) for i, v in enumerate(values)]
        return urg.encode_reply(b"VV", b"00", lines)
    first = draw(st.integers(0, 768))
    last = draw(st.integers(first, min(768, first + 300)))
    cluster = draw(st.integers(0, 99))
    n = urg.value_count(first, last, cluster)
    width = 3 if kind in ("MD", "GD") else 2
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    raw = rng.integers(0, 1 << (6 * width), size=n)
    if kind in ("MD", "MS"):
        echo = f"{kind}{first:04d}{last:04d}{cluster:02d}{draw(st.integers(0, 9))}"
        echo += f"{draw(st.integers(0, 99)):02d}"
        status = b"99"
    else:
        echo, status = f"{kind}{first:04d}{last:04d}{cluster:02d}", b"00"
    ts = draw(st.integers(0, (1 << 24) - 1))
    return urg.encode_scan_reply(echo.encode(), status, ts, raw, width)


@MEDIUM
@given(st.lists(st.one_of(hokuyo_replies(), garbage), max_size=4), edits)
def test_hokuyo_every_decoded_reply_has_valid_sums_and_scans_re_encode(parts, edit) -> None:
    P.check_stream(P.hokuyo_codec(), mutate(b"".join(parts), edit))


@MEDIUM
@given(st.lists(hokuyo_replies(), min_size=1, max_size=3))
def test_hokuyo_clean_stream_yields_every_reply(replies) -> None:
    assert len(P.check_stream(P.hokuyo_codec(), b"".join(replies))) == len(replies)


# ------------------------------------------------------------------------------ rFLEX

packets = st.builds(
    rflex.Packet,
    port=st.integers(0, 255),
    opcode=st.integers(0, 255),
    data=st.binary(max_size=40) | st.binary(min_size=25, max_size=40).map(lambda b: b"\x1b|" + b),
    id=st.integers(0, 255),
)
rflex_frames = st.tuples(packets, st.booleans()).map(
    lambda ps: rflex.encode_packet(ps[0], stuffed=ps[1])
)


@FAST
@given(st.lists(st.one_of(rflex_frames, garbage), max_size=5), edits)
def test_rflex_every_decoded_packet_has_a_valid_checksum(parts, edit) -> None:
    for packet in P.check_rflex(mutate(b"".join(parts), edit)):
        assert isinstance(packet, rflex.Packet)


@FAST
@given(st.lists(packets, min_size=1, max_size=4), st.booleans())
def test_rflex_clean_stream_yields_every_packet(items, stuffed) -> None:
    stream = b"".join(rflex.encode_packet(p, stuffed=stuffed) for p in items)
    assert P.check_rflex(stream) == items


# ------------------------------------------------------------------------------ payloads

v1_digits = st.tuples(
    st.integers(0, 9999), st.integers(0, 9999), st.integers(0, 9999), st.integers(0, 63999)
)


@FAST
@given(st.text(max_size=40), st.none() | st.just(SITE_KEY))
def test_payload_arbitrary_text_raises_only_landmark_error(text, key) -> None:
    check("check_payload", text, key)


@FAST
@given(v1_digits, st.booleans(), edits)
def test_payload_v1_round_trips_and_mutations_are_rejected_or_consistent(d, dashed, edit) -> None:
    text = (
        f"{d[0]:04d}-{d[1]:04d}-{d[2]:04d}-{d[3]:05d}"
        if dashed
        else "".join(f"{v:0{w}d}" for v, w in zip(d, (4, 4, 4, 5), strict=True))
    )
    assert check("check_payload", text, None) is True
    pose = landmark.decode_payload(text)
    assert pose.x == pytest.approx(d[0] / 10 - 500) and pose.yaw == pytest.approx(
        math.radians(9 * (d[3] % 40))
    )
    check("check_payload", mutate(text.encode(), edit).decode("latin-1"), None)


@FAST
@given(
    st.integers(0, 99999),
    st.integers(0, 99999),
    st.integers(0, 99999),
    st.integers(0, 3599),
    st.integers(0, 359),
    st.integers(0, 359),
    edits,
)
def test_payload_signed_round_trips_only_with_its_key(x, y, z, yaw, pitch, roll, edit) -> None:
    pose = (x / 100 - 500, y / 100 - 500, z / 100 - 500)
    angles = (math.radians(roll), math.radians(pitch), math.radians(yaw / 10))
    text = landmark.encode_signed_payload(*pose, *angles, site_key=SITE_KEY)
    assert check("check_payload", text, SITE_KEY) is True
    assert check("check_payload", text, b"another site") is False
    assert check("check_payload", text, None) is False
    mutated = mutate(text.encode(), edit).decode("latin-1")
    assert check("check_payload", mutated, SITE_KEY) is (mutated == text)


# ------------------------------------------------------------------------------ config

SECTIONS = config.all_sections()
KEYS = [(name, k.name) for name, spec in SECTIONS.items() for k in spec.keys]
toml_scalars = (
    st.integers(-(1 << 63), (1 << 63) - 1)
    | st.integers()
    | st.floats()
    | st.booleans()
    | st.text(max_size=12)
)
toml_values = st.recursive(
    toml_scalars,
    lambda inner: st.lists(inner, max_size=7) | st.dictionaries(st.text(max_size=6), inner),
    max_leaves=12,
)
names = st.text(max_size=12)


@MEDIUM
@given(
    st.dictionaries(
        st.sampled_from(sorted(SECTIONS)) | names,
        st.dictionaries(names, toml_values, max_size=3) | toml_values,
        max_size=3,
    )
)
def test_config_arbitrary_layers_raise_only_config_error(values) -> None:
    check("check_config_layer", values)


@MEDIUM
@given(st.lists(st.tuples(st.sampled_from(KEYS), toml_values), min_size=1, max_size=4))
def test_config_any_value_for_a_real_key_raises_only_config_error(items) -> None:
    values: dict[str, dict[str, Any]] = {}
    for (sect, key), value in items:
        values.setdefault(sect, {})[key] = value
    check("check_config_layer", values)


env_names = st.sampled_from(KEYS).map(lambda sk: f"EDGELOC_{sk[0].upper()}__{sk[1].upper()}")


@MEDIUM
@given(st.dictionaries(env_names | names.map("EDGELOC_".__add__), st.text(max_size=30)))
def test_config_arbitrary_environment_raises_only_config_error(environ) -> None:
    check("check_config_env", environ)


DEFAULT_TOML = config.defaults().to_toml(with_docs=False)


@SLOW
@given(st.binary(max_size=200) | st.text(max_size=200).map(str.encode), edits)
def test_config_arbitrary_files_raise_only_config_error(data, edit) -> None:
    check("check_config_file", data)
    check("check_config_file", mutate(DEFAULT_TOML.encode(), edit))


def test_config_the_effective_defaults_load_back() -> None:
    assert P.check_config_file(DEFAULT_TOML.encode()) is True


# ------------------------------------------------------------------------------ maps

yaml_keys = st.sampled_from(
    ["image", "resolution", "origin", "negate", "occupied_thresh", "free_thresh", "mode"]
)
number_text = (
    st.floats().map(repr)
    | st.integers().map(str)
    | st.sampled_from(["nan", "inf", "-inf", "1e999", "0x10", "true", "1_0"])
)
yaml_values = st.one_of(
    number_text,
    st.lists(number_text, max_size=4).map(lambda v: "[" + ", ".join(v) + "]"),
    st.text(max_size=10),
    st.sampled_from(["lab.pgm", "'lab.pgm'", "trinary", "scale", "raw", "[]", "1", "0"]),
    st.sampled_from(['"lab#2.pgm"', "Raw", "yes", "1e-08", '"0.05"', "\n- 1\n- 2\n- 3"]),
)
yaml_docs = st.lists(
    st.tuples(yaml_keys | names, st.sampled_from([": ", ":", " : "]), yaml_values),
    max_size=8,
).map(lambda items: "\n".join(f"{k}{sep}{v}" for k, sep, v in items))


@FAST
@given(yaml_docs | st.text(max_size=80))
def test_map_yaml_arbitrary_text_raises_only_map_error(text) -> None:
    check("check_map_yaml", text)


def _encode(image: np.ndarray, ext: str) -> bytes:
    import cv2

    return cv2.imencode(ext, image)[1].tobytes()


@st.composite
def map_images(draw: st.DrawFn) -> bytes:
    h, w = draw(st.integers(1, 12)), draw(st.integers(1, 12))
    channels = draw(st.sampled_from([1, 3, 4]))
    dtype = draw(st.sampled_from([np.uint8, np.uint16]))
    shape = (h, w) if channels == 1 else (h, w, channels)
    top = 255 if dtype is np.uint8 else 65535
    seed = draw(st.integers(0, 2**32 - 1))
    image = np.random.default_rng(seed).integers(0, top + 1, size=shape).astype(dtype)
    ext = ".png" if channels == 4 or draw(st.booleans()) else ".pgm"
    if ext == ".pgm" and channels != 1:
        image = image[..., 0]
    return _encode(image, ext)


@MEDIUM
@given(map_images(), edits, st.sampled_from(["trinary", "scale", "raw"]), st.booleans())
def test_map_image_bytes_give_map_error_or_a_valid_grid(data, edit, mode, negate) -> None:
    check("check_map_image", data, mode, negate)
    check("check_map_image", mutate(data, edit), mode, negate)


@FAST
@given(st.binary(max_size=64))
def test_map_image_garbage_raises_only_map_error(data) -> None:
    check("check_map_image", data)


@SLOW
@given(yaml_docs.map(lambda t: "image: fuzz.pgm\n" + t), map_images() | st.binary(max_size=40))
def test_load_map_files_raise_only_map_error(text, image) -> None:
    check("check_map_files", text.encode(), image)


# ------------------------------------------------------------------------------ CARMEN

carmen_tokens = (
    st.sampled_from([*P.CARMEN_MESSAGES, "SYNC", "NEFF", "#", "host"])
    | number_text
    | st.integers(0, 20).map(str)
    | st.text(max_size=6)
)
carmen_lines = st.lists(carmen_tokens, max_size=30).map(" ".join)
carmen_logs = st.lists(carmen_lines | st.text(max_size=40), max_size=6)
REAL_LINES = [
    "ODOM 1.0 2.0 0.5 0.3 0.1 0 10.5 host 10.6",
    "FLASER 3 1.0 2.0 81.91 1.1 2.1 0.6 1.0 2.0 0.5 11.0 host 11.1",
    "RAWLASER1 0 -1.5708 3.1416 0.0174 30.0 0.01 0 2 1 2 2 9 9 13.0 host 13.1",
    "ROBOTLASER1 0 -1.5708 3.1416 0.0174 30.0 0.01 0 3 1 2 3 0 "
    "4 5 0.1 4.1 5.1 0.2 0.3 0.0 0.5 0.5 0.2 12.0 host 12.1",
]


@FAST
@given(carmen_logs)
def test_carmen_arbitrary_lines_raise_only_log_format_error_or_are_counted(lines) -> None:
    check("check_carmen", lines)


@FAST
@given(st.lists(st.tuples(st.sampled_from(REAL_LINES), edits), min_size=1, max_size=4))
def test_carmen_mutated_real_lines(items) -> None:
    lines = [mutate(line.encode(), edit).decode("latin-1") for line, edit in items]
    check("check_carmen", lines)


def test_carmen_real_lines_are_all_used() -> None:
    assert P.check_carmen([*REAL_LINES, "SYNC 1 host 2", "# comment", ""]) is True


# ------------------------------------------------------------------------------ fakenect

entry_names = st.builds(
    rec.entry_name,
    st.sampled_from("rda"),
    st.floats(0, 4e9, allow_nan=False),
    st.integers(0, 2**32 - 1),
)


@MEDIUM
@given(st.lists(entry_names, max_size=5), edits, st.binary(max_size=40))
def test_fakenect_index_raises_only_log_format_error(lines, edit, junk) -> None:
    text = "".join(line + "\n" for line in lines).encode()
    assert check("check_fakenect_index", text) is True
    check("check_fakenect_index", mutate(text, edit))
    check("check_fakenect_index", junk)


@FAST
@given(st.sampled_from("rda"), st.floats(0, 4e9, allow_nan=False), st.integers(0, 2**33))
def test_fakenect_entry_names_parse_back(kind, time, timestamp) -> None:
    entry = rec.parse_entry(rec.entry_name(kind, time, timestamp))
    assert entry.kind == kind and entry.timestamp == timestamp & 0xFFFFFFFF
    assert entry.time == pytest.approx(time, abs=1e-6)


@FAST
@given(st.binary(max_size=64))
def test_fakenect_frame_and_tilt_files_raise_only_log_format_error(data) -> None:
    check("check_fakenect_frame", data)


def test_fakenect_full_frames_decode_to_their_shapes() -> None:
    assert P.check_fakenect_frame(rec.RGB_HEADER + bytes(rec.RGB_BYTES)) is True
    assert P.check_fakenect_frame(rec.DEPTH_HEADER + bytes(rec.DEPTH_BYTES)) is True


# ------------------------------------------------------------------------------ pose file

POSE_SEED = (FUZZ / "corpus" / "pose").iterdir()
POSE_TEXT = next(f.read_bytes()[1:] for f in POSE_SEED if f.read_bytes()[:1] == b"\0").decode()
json_values = st.recursive(
    st.none() | st.booleans() | st.integers() | st.floats() | st.text(max_size=8),
    lambda inner: st.lists(inner, max_size=10) | st.dictionaries(st.text(max_size=8), inner),
    max_leaves=15,
)


def test_pose_seed_is_accepted() -> None:
    assert P.check_pose_text(POSE_TEXT) is True
    assert P.check_pose_file(POSE_TEXT.encode()) is True


@FAST
@given(st.sampled_from(["x", "y", "yaw", "covariance", "map_sha256", "wall_time", "version"]),
       json_values | st.just(...))  # fmt: skip
def test_pose_any_field_value_is_rejected_with_value_error_or_consistent(field, value) -> None:
    import json

    record = json.loads(POSE_TEXT)
    if value is ...:
        del record[field]
    else:
        record[field] = value
    check("check_pose_text", json.dumps(record))


@FAST
@given(edits)
def test_pose_torn_or_corrupt_files_are_ignored_never_raised(edit) -> None:
    data = mutate(POSE_TEXT.encode(), edit)
    check("check_pose_text", data.decode("utf-8", "replace"))
    check("check_pose_file", data)
    check("check_pose_file", POSE_TEXT.encode()[: len(data) % len(POSE_TEXT)])


# ------------------------------------------------------------------------------ worlds

BOX_WORLD = (FUZZ / "corpus" / "world" / "df3e2aed40d17f80").read_bytes()[1:]


@pytest.fixture(scope="module")
def box_world() -> dict[str, Any]:
    import tomllib

    return tomllib.loads(BOX_WORLD.decode())


def test_world_seed_is_valid() -> None:
    assert P.check_world_file(BOX_WORLD) is True


@SLOW
@given(st.data())
def test_world_any_single_change_raises_only_config_error(box_world, data) -> None:
    doc = box_world
    path = data.draw(st.sampled_from(P.container_paths(doc)))
    value = data.draw(st.just(...) | toml_values)
    check("check_world", P.replaced(doc, path, value))


@SLOW
@given(st.binary(max_size=80) | st.text(max_size=80).map(str.encode), edits)
def test_world_files_raise_only_config_error(data, edit) -> None:
    check("check_world_file", data)
    check("check_world_file", mutate(BOX_WORLD, edit))


# ------------------------------------------------------------------------------ bags

ROSBAG_SEEDS = sorted((FUZZ / "corpus" / "rosbag").iterdir()) if importlib.util.find_spec(
    "rosbags"
) else []  # fmt: skip


@pytest.mark.skipif(not ROSBAG_SEEDS, reason="needs rosbags (the ros2 extra)")
@MEDIUM
@given(st.sampled_from(ROSBAG_SEEDS or [FUZZ]), edits, st.integers(0, 1 << 16) | st.none())
def test_rosbag_mutated_and_cut_bags_keep_what_they_can_and_name_the_rest(seed, edit, cut):
    data = mutate(seed.read_bytes(), edit)
    check("check_rosbag", data if cut is None else data[: cut % (len(data) + 1)])


@pytest.mark.skipif(not ROSBAG_SEEDS, reason="needs rosbags (the ros2 extra)")
def test_rosbag_seeds_read_and_a_cut_one_names_its_offset(tmp_path) -> None:
    results = [check("check_rosbag", p.read_bytes()) for p in ROSBAG_SEEDS]
    assert results.count(True) == 2  # the whole bag, and the one without its summary


# ------------------------------------------------------------------------------ upkeep


def test_the_drivers_decode_with_the_fuzzed_codecs() -> None:
    from edgeloc.drivers import atrv_base, hokuyo_urg, sick_lms200

    assert sick_lms200.decode is sick.decode
    assert hokuyo_urg.decode is urg.decode
    # the base driver's decoding loop is the codec's (rflex.iter_decoded, as decode_all)
    assert atrv_base.decode is rflex.decode and atrv_base.rflex is rflex


def test_every_known_defect_is_pinned_by_a_regression_test() -> None:
    regressions = (Path(__file__).parent / "test_fuzz_regressions.py").read_text()
    for defect in P.KNOWN_DEFECTS:
        assert re.search(rf"def {defect.regression}\(", regressions), defect.name
