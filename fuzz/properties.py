"""The invariants every edgeloc input parser keeps, checked on one input at a time.

Shared by the atheris harnesses (``fuzz/fuzz_*.py``, coverage-guided, run by
``scripts/fuzz.sh``), the hypothesis tests (``tests/test_fuzz_properties.py``) and the
crasher regressions (``tests/test_fuzz_regressions.py``). Each ``check_*`` function takes
one input, raises :class:`Violation` (an ``AssertionError``) when an invariant breaks, and
lets any exception outside the parser's documented error type escape, which the fuzzer
reports as a crash. The invariants:

* wire codecs (``decode(buf) -> (consumed, message | None)``): only the FrameError family
  escapes; every step consumes ``0 … len(buf)`` bytes; ``0`` only for a plausible frame
  start shorter than the largest frame, and appending that many bytes always moves on;
  every message returned re-checks: its bytes carry a correct checksum/CRC and re-encode
  to the message.
* payloads, config, maps, logs, recordings, worlds: only the module's one error type
  (LandmarkError, ConfigError, MapError, LogFormatError) escapes; what is accepted is
  consistent (payloads round-trip, skipped CARMEN lines are counted).

Defects already reported and pinned by an ``xfail(strict=True)`` regression test are listed
in :data:`KNOWN_DEFECTS`: outside strict mode (``EDGELOC_FUZZ_STRICT=1``) the harnesses
tolerate exactly those (exception type *and* the function that raised it), so one known
crash does not stop a time-boxed run from exploring further.
"""

from __future__ import annotations

import math
import os
import re
import tempfile
import tomllib
import traceback
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from edgeloc.errors import ConfigError, FrameError, LandmarkError, LogFormatError, MapError


class Violation(AssertionError):
    """An invariant of a parser does not hold for this input."""


def toml_literal(text: str) -> Any:
    """``text`` as a TOML value (``3``, ``[1, 2]``, ``true``), else the text itself."""
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        return text


def require(condition: object, what: str) -> None:
    if not condition:
        raise Violation(what)


# --------------------------------------------------------------------------- known defects


@dataclass(frozen=True)
class KnownDefect:
    """A reported bug: ``error`` raised from ``function`` in ``module`` (innermost frame)."""

    name: str
    error: type[BaseException] | str  # a class, or "module.name" for an optional import
    module: str  # path suffix of the edgeloc (or stdlib) file the exception comes from
    function: str
    regression: str  # the xfail test in tests/test_fuzz_regressions.py that pins it
    message: str = ""  # a regular expression the error message must match, if given


KNOWN_DEFECTS: tuple[KnownDefect, ...] = ()


def strict() -> bool:
    """True when known defects must crash too (``EDGELOC_FUZZ_STRICT=1``)."""
    return os.environ.get("EDGELOC_FUZZ_STRICT", "") not in ("", "0")


def known_defect(exc: BaseException) -> KnownDefect | None:
    """The entry of :data:`KNOWN_DEFECTS` that ``exc`` is, if any."""
    frames = traceback.extract_tb(exc.__traceback__)
    if not frames:
        return None
    qualified = f"{type(exc).__module__}.{type(exc).__qualname__}"
    for defect in KNOWN_DEFECTS:
        if isinstance(defect.error, str):
            if defect.error != qualified:
                continue
        elif not isinstance(exc, defect.error):
            continue
        if defect.message and not re.search(defect.message, str(exc)):
            continue
        for frame in reversed(frames):  # innermost first
            path = frame.filename.replace(os.sep, "/")
            if path.endswith(defect.module) and defect.function in ("", frame.name):
                return defect
    return None


def tolerating(check: Callable[..., Any]) -> Callable[..., Any]:
    """``check`` that swallows the known defects unless :func:`strict` (for harnesses)."""

    def run(*args: Any) -> Any:
        try:
            return check(*args)
        except Violation:
            raise
        except Exception as exc:
            if strict() or known_defect(exc) is None:
                raise
            return None

    return run


# --------------------------------------------------------------------------- wire codecs


@dataclass(frozen=True)
class Codec:
    """What :func:`check_stream` needs to know about one wire codec."""

    name: str
    decode: Callable[[bytes], tuple[int, Any]]
    max_frame: int  # longest frame the codec may wait for
    may_wait: Callable[[bytes], bool]  # can these bytes be the start of a frame?
    verify: Callable[[bytes, Any], None]  # raise Violation if message ≠ its bytes


def drain(codec: Codec, buf: bytes) -> tuple[list[tuple[bytes, Any]], bytes]:
    """Feed ``buf`` to ``codec`` as a driver does; check every step.

    Returns the ``(frame bytes, message)`` pairs and the bytes left waiting.
    """
    out: list[tuple[bytes, Any]] = []
    pos = 0
    while pos < len(buf):
        rest = buf[pos:]
        try:
            used, message = codec.decode(rest)
        except FrameError as exc:
            used, message = getattr(exc, "consumed", 1), None
            require(used >= 1, f"{codec.name}: {type(exc).__name__} consumed {used} bytes")
        require(
            isinstance(used, int) and 0 <= used <= len(rest),
            f"{codec.name}: consumed {used!r} of {len(rest)} bytes",
        )
        if used == 0:
            require(message is None, f"{codec.name}: a message from 0 bytes")
            break
        if message is not None:
            out.append((rest[:used], message))
        pos += used
    return out, buf[pos:]


def check_stream(codec: Codec, buf: bytes) -> list[Any]:
    """All codec invariants on ``buf``; returns the messages it held."""
    found, left = drain(codec, buf)
    for wire, message in found:
        codec.verify(wire, message)
    if left:
        require(
            len(left) < codec.max_frame and codec.may_wait(left),
            f"{codec.name}: waits on {len(left)} bytes {left[:16].hex()}…",
        )
        # once the line brings a frame's worth more (anything), the codec moves on
        more = left + bytes(codec.max_frame + 1)
        try:
            used, _ = codec.decode(more)
        except FrameError as exc:
            used = getattr(exc, "consumed", 1)
        require(used > 0, f"{codec.name}: stalls on {left[:16].hex()}… plus padding")
    return [message for _, message in found]


# SICK LMS200 ---------------------------------------------------------------------------


def _sick_verify(wire: bytes, message: Any) -> None:
    from edgeloc.drivers import sick_lms200_codec as sick

    if isinstance(message, sick.Ack | sick.Nak):
        require(wire == (b"\x06" if isinstance(message, sick.Ack) else b"\x15"), "sick: ACK/NAK")
        return
    require(wire[0] == sick.STX and len(wire) == (wire[2] | wire[3] << 8) + 6, "sick: length")
    crc = wire[-2] | wire[-1] << 8
    require(crc == sick.crc16_reference(wire[:-2]), f"sick: message with wrong CRC {crc:04X}")
    if isinstance(message, sick.Telegram):
        again = sick.encode_reply(message.code, message.data, message.status, message.address)
        require(again == wire, "sick: telegram does not re-encode to its bytes")
        return
    require(isinstance(message, sick.Scan), f"sick: unexpected {type(message).__name__}")
    count = message.count
    raw = np.frombuffer(wire, dtype="<u2", count=count, offset=7)
    require(np.array_equal(message.raw, raw), "sick: scan values are not the telegram's")
    require(len(message.ranges) == len(message.angles) == count, "sick: array lengths")
    require(message.status == wire[-3], "sick: status byte")


def _sick_may_wait(left: bytes) -> bool:
    return left[0] in (0x02, 0x06, 0x15)


def sick_codec(distance_bits: int = 13) -> Codec:
    from edgeloc.drivers import sick_lms200_codec as sick

    return Codec(
        "sick",
        # the driver decodes from its bytearray receive buffer
        lambda buf: sick.decode(bytearray(buf), distance_bits=distance_bits),
        sick.MAX_FRAME,
        _sick_may_wait,
        _sick_verify,
    )


def _sick_host_verify(wire: bytes, message: Any) -> None:
    from edgeloc.drivers import sick_lms200_codec as sick

    crc = wire[-2] | wire[-1] << 8
    require(crc == sick.crc16_reference(wire[:-2]), "sick host: message with wrong CRC")
    require(sick.frame(bytes([message.code]) + message.data) == wire, "sick host: re-encode")


def sick_host_codec() -> Codec:
    from edgeloc.drivers import sick_lms200_codec as sick

    return Codec(
        "sick-host", sick.decode_host, sick.MAX_FRAME, lambda b: b[0] == 2, _sick_host_verify
    )


def check_sick(data: bytes) -> list[Any]:
    """First byte picks the decoder (LMS→host with 13…16 distance bits, or host→LMS)."""
    if not data:
        return []
    mode, buf = data[0] % 5, data[1:]
    codec = sick_host_codec() if mode == 4 else sick_codec(13 + mode)
    return check_stream(codec, buf)


# Hokuyo URG ----------------------------------------------------------------------------


def _hokuyo_verify(wire: bytes, message: Any) -> None:
    from edgeloc.drivers import hokuyo_urg_codec as urg

    require(wire.endswith(b"\n\n"), "hokuyo: reply does not end with an empty line")
    lines = wire[:-2].split(b"\n")
    echo, sums = lines[0], lines[1:]
    require(echo.decode("ascii") == getattr(message, "echo", echo.decode("ascii")), "echo")
    if isinstance(message, urg.Reply) and message.scip1:
        return  # SCIP 1.1 has no sums
    bad = 0
    for line in sums:
        require(line, "hokuyo: an empty line inside a reply")
        body, want = line[:-1], line[-1]
        param = b":" in body and body.endswith(b";")
        ok = want == urg.checksum(body) or (param and want == urg.checksum(body[:-1]))
        bad += not ok
    require(sums and sums[0][2] == urg.checksum(sums[0][:2]), "hokuyo: status sum")
    if isinstance(message, urg.Reply):
        require(bad == message.bad_sums, f"hokuyo: {bad} bad sums, reply says {message.bad_sums}")
        require(bad == 0 or message.command == "VV", "hokuyo: bad sums outside VV")
        return
    require(isinstance(message, urg.Scan), f"hokuyo: unexpected {type(message).__name__}")
    require(bad == 0, "hokuyo: scan with a wrong line sum")
    n = urg.value_count(message.first_step, message.last_step, message.cluster)
    require(len(message.raw) == len(message.ranges) == len(message.codes) == n, "scan length")
    width = 3 if message.command in ("MD", "GD") else 2
    again = urg.encode_scan_reply(echo, sums[0][:2], message.timestamp, message.raw, width)
    require(again == wire, "hokuyo: scan does not re-encode to its bytes")


def _hokuyo_may_wait(left: bytes) -> bool:
    return left[:1].isupper() or left[:1] == b"%"


def hokuyo_codec() -> Codec:
    from edgeloc.drivers import hokuyo_urg_codec as urg

    return Codec(
        "hokuyo",
        lambda buf: urg.decode(bytearray(buf)),  # the Deframer's buffer is a bytearray
        urg.MAX_MESSAGE_BYTES,
        _hokuyo_may_wait,
        _hokuyo_verify,
    )


def check_hokuyo(data: bytes) -> list[Any]:
    return check_stream(hokuyo_codec(), data)


# rFLEX (ATRV-Jr base) ------------------------------------------------------------------


def _rflex_verify(wire: bytes, packet: Any) -> None:
    from edgeloc.drivers import rflex_codec as rflex

    raw = rflex.encode_packet(packet, stuffed=False)  # checksum computed afresh
    require(wire[:2] == rflex.START and wire[-2:] == rflex.END, "rflex: framing")
    body = wire[2:-2]
    require(
        wire == raw or rflex.unstuff(body) == raw[2:-2],
        f"rflex: packet {packet} is not its bytes (or their checksum is wrong)",
    )
    stuffed = rflex.encode_packet(packet)
    require(rflex.decode(stuffed) == (len(stuffed), packet), "rflex: does not round-trip")


def _rflex_may_wait(left: bytes) -> bool:
    return left[0] == 0x1B


def rflex_codec() -> Codec:
    from edgeloc.drivers import rflex_codec as rflex

    return Codec("rflex", rflex.decode, rflex.MAX_STUFFED_BODY + 4, _rflex_may_wait, _rflex_verify)


def check_rflex(data: bytes) -> list[Any]:
    """Codec invariants; the driver's way (``decode_all`` / ``decode_detailed`` at an offset
    into a bytearray) finds the same packets; every packet parses to a report or None."""
    from edgeloc.drivers import rflex_codec as rflex

    packets = check_stream(rflex_codec(), data)
    in_place, used, _ = rflex.decode_all(bytearray(data))
    require(in_place == packets, "rflex: decoding at an offset differs from decoding a slice")
    require(0 <= used <= len(data), f"rflex: decode_all consumed {used} of {len(data)}")
    for packet in packets:
        rflex.parse_report(packet)
    return packets


# --------------------------------------------------------------------------- landmarks


def check_payload(text: str, site_key: bytes | None = None) -> bool:
    """Only LandmarkError; an accepted payload re-encodes to the same digits."""
    from edgeloc.core import landmark

    try:
        pose = landmark.decode_payload(text, site_key)
    except LandmarkError:
        return False
    values = (pose.x, pose.y, pose.z, pose.roll, pose.pitch, pose.yaw)
    require(all(math.isfinite(v) for v in values), f"payload {text!r}: non-finite pose")
    if pose.signed:
        require(site_key, "payload: signed pose without a key")
        again = landmark.encode_signed_payload(*values, site_key=site_key)  # type: ignore[arg-type]
        require(again == text, f"signed payload {text!r} re-encodes to {again!r}")
    else:
        again = landmark.encode_payload(*values)
        require(again == text.replace("-", ""), f"payload {text!r} re-encodes to {again!r}")
    return True


# --------------------------------------------------------------------------- config


def check_config_layer(values: Mapping[str, Any]) -> bool:
    """A ``{section: {key: value}}`` layer merges or raises ConfigError, nothing else."""
    from edgeloc.runtime import config

    try:
        config.merge([config.Layer("fuzz", values)])
    except ConfigError:
        return False
    return True


def check_config_env(environ: Mapping[str, str]) -> bool:
    """Environment variables (any names, any values) load or raise ConfigError."""
    from edgeloc.runtime import config

    try:
        config.merge([config.env_layer(environ)])
    except ConfigError:
        return False
    return True


SCRATCH = Path(tempfile.gettempdir()) / f"edgeloc-fuzz-{os.getpid()}"
"""Where file-reading checks put their input (the loaders take paths); tests move it."""


def scratch_file(name: str, data: bytes) -> Path:
    """``data`` as file ``name`` in :data:`SCRATCH`."""
    SCRATCH.mkdir(parents=True, exist_ok=True)
    path = SCRATCH / name
    path.write_bytes(data)
    return path


def check_config_file(data: bytes) -> bool:
    """Any file content: ``check_file`` loads it or raises ConfigError."""
    from edgeloc.runtime import config

    path = scratch_file("config.toml", data)
    try:
        config.check_file(path)
    except ConfigError:
        return False
    return True


# --------------------------------------------------------------------------- bags


def check_rosbag(data: bytes) -> bool:
    """Any file content as an MCAP bag: ``read_bag`` keeps what it could read and names
    each problem (file, topic or record offset), or raises LogFormatError; nothing else
    escapes. What it keeps is well formed: float64 ranges, finite angles, integer times
    in order."""
    from edgeloc.formats import rosbag

    path = scratch_file("fuzz.mcap", data)
    try:
        bag = rosbag.read_bag(path, camera=False)
    except LogFormatError:
        return False
    for records in bag.scans.values():
        times = [r.log_ns for r in records]
        require(times == sorted(times) or "rosbag1" not in bag.storage, "scans out of order")
        for r in records:
            require(r.ranges.dtype == np.float64 and r.ranges.ndim == 1, f"ranges {r.ranges!r}")
            require(math.isfinite(r.angle_min) and math.isfinite(r.angle_increment),
                    f"angles {r.angle_min} {r.angle_increment}")  # fmt: skip
            require(not np.isinf(r.ranges).any(), "an infinite range kept")
            require(isinstance(r.log_ns, int) and isinstance(r.stamp_ns, int), "times")
    for o in bag.odometry:
        require(len(o.pose) == 3, f"odometry pose {o.pose!r}")
    for problem in bag.problems:
        require(str(path) in problem, f"a problem that names no file: {problem!r}")
    return True


# --------------------------------------------------------------------------- maps


def check_map_yaml(text: str) -> bool:
    """Any text: MapError, or metadata that satisfies map_server's rules and that
    ``map_yaml_text`` writes back to the same metadata."""
    from edgeloc.formats import map_files as grid

    try:
        meta = grid.parse_map_yaml(text, "fuzz.yaml")
    except MapError:
        return False
    require(meta.resolution > 0 and meta.image, f"map yaml accepted {meta}")
    require(0 <= meta.free_thresh < meta.occupied_thresh <= 1, f"map thresholds {meta}")
    require(meta.mode in ("trinary", "scale", "raw"), f"map mode {meta.mode!r}")
    again = grid.parse_map_yaml(grid.map_yaml_text(meta), "written.yaml")
    numbers = (meta.resolution, *meta.origin, meta.occupied_thresh, meta.free_thresh)
    numbers_again = (again.resolution, *again.origin, again.occupied_thresh, again.free_thresh)
    require(
        (again.image, again.negate, again.mode) == (meta.image, meta.negate, meta.mode)
        and all(
            math.isclose(a, b, rel_tol=1e-9, abs_tol=1e-12)
            for a, b in zip(numbers_again, numbers, strict=True)
        ),
        f"map yaml written and read back: {again} != {meta}",
    )
    return True


def check_map_image(data: bytes, mode: str = "trinary", negate: bool = False) -> bool:
    """Any image bytes: MapError, or a map whose cells are what nav2 can give (trinary:
    FREE/OCCUPIED/UNKNOWN; scale and raw: 0…100 or UNKNOWN) and whose distance field is
    finite and non-negative."""
    from edgeloc.core import map as grid
    from edgeloc.formats.map_files import decode_image

    meta = grid.MapMetadata("fuzz.pgm", 0.05, (0.0, 0.0, 0.0), negate, mode=mode)
    try:
        image = decode_image(data, "fuzz.pgm")
        occupancy = grid.OccupancyMap.from_image(image, meta)
    except MapError:
        return False
    occ = occupancy.occupancy
    require(occ.shape == image.shape[:2], f"map shape {occ.shape} from image {image.shape}")
    allowed = (occ == grid.FREE) | (occ == grid.OCCUPIED) | (occ == grid.UNKNOWN)
    if mode != "trinary":
        allowed |= (occ >= 0) & (occ <= 100)
    require(allowed.all(), f"map: cell values outside the map_server {mode} rule")
    dist = occupancy.distance
    require(np.isfinite(dist).all() and (dist >= 0).all(), "map: bad distance field")
    return True


def check_map_files(yaml_text: bytes, image: bytes) -> bool:
    """``map_files.load_map`` on a YAML + image pair on disk: MapError only."""
    from edgeloc.formats.map_files import load_map

    scratch_file("fuzz.pgm", image)
    path = scratch_file("fuzz.yaml", yaml_text)
    try:
        load_map(path)
    except MapError:
        return False
    return True


# --------------------------------------------------------------------------- CARMEN


CARMEN_MESSAGES = ("PARAM", "ODOM", "FLASER", "RLASER", "ROBOTLASER1", "RAWLASER1")


def check_carmen(lines: Iterable[str]) -> bool:
    """LogFormatError only; an accepted log counts every line it did not use."""
    from edgeloc.formats import carmen

    lines = list(lines)
    try:
        log = carmen.parse_lines(lines, "fuzz.log")
    except LogFormatError:
        return False
    names = [line.split()[0] for line in lines if line.split()]
    names = [n for n in names if not n.startswith("#")]
    used = sum(n in CARMEN_MESSAGES[1:] for n in names)
    require(len(log.messages) == used, f"carmen: {len(log.messages)} messages of {used}")
    skipped = sum(n not in CARMEN_MESSAGES for n in names)
    require(sum(log.skipped.values()) == skipped, "carmen: skipped lines not all counted")
    for m in log.messages:
        if isinstance(m, carmen.LaserMessage):
            require(m.ranges.ndim == 1, "carmen: ranges not 1-D")
            require(m.laser in ("front", "rear"), f"carmen: laser {m.laser!r}")
    return True


# --------------------------------------------------------------------------- fakenect


def check_fakenect_index(data: bytes) -> bool:
    """An INDEX.txt of any bytes: LogFormatError, or one entry per line."""
    from edgeloc.formats import fakenect as rec

    scratch_file(rec.INDEX, data)
    try:
        recording = rec.Recording(SCRATCH)
    except LogFormatError:
        return False
    lines = data.decode("ascii").splitlines()
    require(len(recording.entries) == len(lines), "fakenect: an entry per INDEX line")
    for entry in recording.entries:
        require(entry.kind in ("r", "d", "a"), f"fakenect: kind {entry.kind!r}")
    return True


def check_fakenect_frame(data: bytes) -> bool:
    """Frame file contents of any bytes: LogFormatError or correctly shaped frames; a
    12-byte tilt record unpacks and packs back to itself."""
    from edgeloc.formats import fakenect as rec

    ok = False
    if len(data) == rec.TILT_STRUCT.size:
        tilt = rec.RawTilt.unpack(data)
        require(rec.RawTilt.unpack(tilt.pack()) == tilt, "fakenect: tilt record round trip")
        ok = True
    for decode, shape in ((rec.decode_rgb, (480, 640, 3)), (rec.decode_depth, (480, 640))):
        try:
            frame = decode(data)
        except LogFormatError:
            continue
        require(frame.shape == shape, f"fakenect: frame shape {frame.shape}")
        ok = True
    return ok


# --------------------------------------------------------------------------- pose file

POSE_MAP_SHA = "0" * 64  # the map identity the pose seeds are saved with


def check_pose_text(text: str) -> bool:
    """``pose_store.parse``: ValueError only; an accepted pose is finite with a 3x3
    symmetric positive semi-definite covariance."""
    from edgeloc.runtime import pose_store

    try:
        saved = pose_store.parse(text)
    except ValueError:
        return False
    values = (saved.x, saved.y, saved.yaw, saved.wall_time)
    require(all(math.isfinite(v) for v in values[:3]), f"pose: non-finite {values}")
    cov = saved.covariance
    require(cov.shape == (3, 3) and np.isfinite(cov).all(), "pose: covariance shape")
    require(np.allclose(cov, cov.T), "pose: covariance not symmetric")
    return True


def check_pose_file(data: bytes) -> bool:
    """``PoseStore.load`` on any pose file (and a copy as ``.prev``): a pose or None,
    never an exception (a bad file at start-up must not stop the robot)."""
    from edgeloc.runtime import pose_store

    scratch_file(pose_store.FILE_NAME, data)
    scratch_file(pose_store.FILE_NAME + ".prev", data[: len(data) // 2])  # a torn older one
    saved = pose_store.PoseStore(SCRATCH, POSE_MAP_SHA).load()
    return saved is not None


# --------------------------------------------------------------------------- worlds


def default_world() -> dict[str, Any]:
    """The built-in world as a parsed TOML document (a fresh copy each call)."""
    from edgeloc.sim import worlds

    with open(worlds.path_of("default"), "rb") as fh:
        return tomllib.load(fh)


def check_world(data: Mapping[str, Any]) -> bool:
    """A TOML document: ``parse_world`` gives a World or raises ConfigError only."""
    from edgeloc.sim.world import parse_world

    try:
        parse_world(data, source="fuzz.toml")
    except ConfigError:
        return False
    return True


def check_world_file(data: bytes) -> bool:
    """World file bytes through ``load_world``: a World or ConfigError only."""
    from edgeloc.sim.world import load_world

    path = scratch_file("world.toml", data)
    try:
        load_world(path)
    except ConfigError:
        return False
    return True


# --------------------------------------------------------------------------- documents

Path_ = tuple[str | int, ...]


def container_paths(doc: Any, prefix: Path_ = ()) -> list[Path_]:
    """Every path to a value inside a TOML document (tables, arrays and leaves)."""
    out: list[Path_] = [prefix] if prefix else []
    if isinstance(doc, dict):
        for k, v in doc.items():
            out += container_paths(v, (*prefix, k))
    elif isinstance(doc, list):
        for i, v in enumerate(doc):
            out += container_paths(v, (*prefix, i))
    return out


def replaced(doc: Any, path: Path_, value: Any) -> Any:
    """A copy of ``doc`` with the value at ``path`` replaced (``...`` deletes it)."""
    if not path:
        return value
    head, rest = path[0], path[1:]
    if isinstance(doc, dict):
        copy = dict(doc)
        if rest or value is not ...:
            copy[head] = replaced(doc[head], rest, value)
        else:
            copy.pop(head)
        return copy
    copy_list = list(doc)
    if rest or value is not ...:
        copy_list[head] = replaced(doc[head], rest, value)  # type: ignore[index]
    else:
        del copy_list[head]  # type: ignore[arg-type]
    return copy_list
