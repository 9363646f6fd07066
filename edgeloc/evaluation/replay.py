"""Running the localizer over a recorded CARMEN log, and building maps from logs.

:func:`build_map` ray-traces every scan at its corrected pose into an occupancy grid;
:func:`inject_boxes` cuts the beams at unmapped boxes (a changed environment); :func:`replay`
runs one AMCL update per scan and returns one pose per scan, its odometry corrected by the
learnt systematic errors when given ``[odom_calibration]`` (docs/odometry-calibration.md).
Notes: docs/replay.md.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from edgeloc.core.amcl import Amcl, AmclSettings
from edgeloc.core.geometry import angle_diff, se2_between, se2_compose
from edgeloc.core.map import (
    FREE,
    OCCUPIED,
    UNKNOWN,
    OccupancyMap,
)
from edgeloc.core.odom_calibration import OdomCalibrationSettings, OdometryCalibrator
from edgeloc.core.sensor_model import RangeScan
from edgeloc.errors import LogFormatError
from edgeloc.formats.carmen import CarmenLog, LaserMessage, Odometry, read_log

Array = NDArray[np.float64]
OdometryNoise = Callable[[Array, np.random.Generator], Array]
Progress = Callable[[int, int], None]

LOST_M = 0.5  # an estimate this far from the truth counts as lost

# ------------------------------------------------------------------------------- map files


def scan_range_max(log: CarmenLog, msg: LaserMessage) -> float:
    return msg.range_max if msg.range_max is not None else log.laser_max(msg.laser)


def laser_mount(msg: LaserMessage) -> tuple[float, float, float]:
    """Laser pose on the robot, from the two poses a laser line carries (0 if unknown)."""
    if msg.laser_pose is None or msg.robot_pose is None:
        return (0.0, 0.0, 0.0)
    m = se2_between(msg.robot_pose, msg.laser_pose)
    return (float(m[0]), float(m[1]), float(m[2]))


def world_beams(
    log: CarmenLog, msgs: Sequence[LaserMessage], max_range: float
) -> tuple[Array, Array, Array]:
    """Laser origins ``(S, 2)``, beam directions ``(S, B)`` and ranges ``(S, B)`` (NaN =
    unusable) of scans with equal beam counts, at their logged laser poses."""
    origins = np.array([m.laser_pose for m in msgs], dtype=np.float64)
    ranges = np.stack([m.ranges for m in msgs]).astype(np.float64)
    inc = np.array([m.angle_increment for m in msgs])[:, None]
    start = np.array([m.angle_min for m in msgs])[:, None]
    angles = origins[:, 2:3] + start + inc * np.arange(ranges.shape[1])[None, :]
    rmax = np.array([min(scan_range_max(log, m), max_range) for m in msgs])[:, None]
    ranges = np.where((ranges > 0.0) & (ranges < rmax), ranges, np.nan)
    return origins[:, :2], angles, ranges


# ------------------------------------------------------------------------------- map building


def build_map(
    log: CarmenLog,
    resolution: float = 0.05,
    max_range: float = 30.0,
    min_hits: int = 2,
    hit_ratio: float = 0.25,
    free_stop: float = 0.1,
    margin: float = 1.0,
    chunk: int = 40,
    progress: Progress | None = None,
) -> OccupancyMap:
    """Occupancy grid from the scans of ``log`` at their logged (corrected) laser poses.

    Beams longer than ``max_range`` or without a return are left out.
    """
    msgs = [m for m in log.scans if m.laser_pose is not None]
    if not msgs:
        raise LogFormatError(f"{log.source}: no laser line with a pose to build a map from")
    by_count: dict[int, list[LaserMessage]] = {}
    for m in msgs:
        by_count.setdefault(len(m.ranges), []).append(m)
    lo = np.array([np.inf, np.inf])
    hi = -lo
    for group in by_count.values():
        for i in range(0, len(group), 500):
            origins, angles, ranges = world_beams(log, group[i : i + 500], max_range)
            ex = origins[:, 0:1] + ranges * np.cos(angles)
            ey = origins[:, 1:2] + ranges * np.sin(angles)
            pts = np.concatenate(
                [np.stack([ex[np.isfinite(ex)], ey[np.isfinite(ey)]], axis=1), origins]
            )
            lo = np.minimum(lo, pts.min(axis=0))
            hi = np.maximum(hi, pts.max(axis=0))
    origin = np.floor((lo - margin) / resolution) * resolution
    w, h = (np.ceil((hi + margin - origin) / resolution)).astype(int)
    hits = np.zeros(h * w, dtype=np.int64)
    passes = np.zeros(h * w, dtype=np.int64)
    inv = 1.0 / resolution
    done = 0
    for group in by_count.values():
        for i in range(0, len(group), chunk):
            origins, angles, ranges = world_beams(log, group[i : i + chunk], max_range)
            ok = np.isfinite(ranges)
            o = np.broadcast_to(origins[:, None, :], (*ranges.shape, 2))[ok]
            a, r = angles[ok], ranges[ok]
            c, s = np.cos(a), np.sin(a)
            ec = np.floor((o[:, 0] + r * c - origin[0]) * inv).astype(np.int64)
            er = np.floor((o[:, 1] + r * s - origin[1]) * inv).astype(np.int64)
            hits += np.bincount(er * w + ec, minlength=h * w)
            # Free space: points along each beam every half cell, stopping free_stop short
            # of the end point, so pose noise does not erase the near face of a wall
            # (which would move walls away from where they were seen, biasing poses).
            steps = np.floor((r - free_stop) * 2.0 * inv).astype(np.int64).clip(0)
            beam = np.repeat(np.arange(r.size), steps)
            first = np.cumsum(steps) - steps
            k = np.arange(beam.size) - np.repeat(first, steps)
            t = (k + 0.5) * (0.5 * resolution)
            pc = np.floor((o[beam, 0] + t * c[beam] - origin[0]) * inv).astype(np.int64)
            pr = np.floor((o[beam, 1] + t * s[beam] - origin[1]) * inv).astype(np.int64)
            passes += np.bincount(pr * w + pc, minlength=h * w)
            done += len(group[i : i + chunk])
            if progress:
                progress(done, len(msgs))
    occ = np.full(h * w, UNKNOWN, dtype=np.int8)
    occ[passes > 0] = FREE
    seen = hits + passes
    occ[(hits >= min_hits) & (hits >= hit_ratio * seen)] = OCCUPIED
    return OccupancyMap(occ.reshape(h, w), resolution, (float(origin[0]), float(origin[1]), 0.0))


# ------------------------------------------------------------------------------- boxes


@dataclass(frozen=True)
class Box:
    """A rectangle ``size`` (length, width) centred at ``pose`` (x, y, yaw) in the map."""

    pose: tuple[float, float, float]
    size: tuple[float, float]


def place_boxes(
    grid: OccupancyMap, path: Array, n: int, rng: np.random.Generator, clearance: float = 0.6
) -> list[Box]:
    """``n`` furniture-sized boxes (0.4–1.2 m sides) in free space 0.8–3 m beside the path,
    none closer than ``clearance`` to any path pose (the robot must not drive through)."""
    boxes: list[Box] = []
    xy = path[:, :2]
    for _ in range(200 * max(n, 1)):
        if len(boxes) >= n:
            break
        base = path[rng.integers(0, len(path))]
        side = rng.choice([-1.0, 1.0]) * rng.uniform(0.8, 3.0)
        along = rng.uniform(-1.0, 1.0)
        c = se2_compose(base, np.array([along, side, 0.0]))
        size = (float(rng.uniform(0.4, 1.2)), float(rng.uniform(0.4, 1.2)))
        radius = 0.5 * math.hypot(*size)
        if np.min(np.hypot(*(xy - c[:2]).T)) < radius + clearance:
            continue
        if grid.occupancy_at(c[None, :2])[0] != FREE:
            continue
        if any(math.hypot(c[0] - b.pose[0], c[1] - b.pose[1]) < radius + 0.8 for b in boxes):
            continue
        boxes.append(Box((float(c[0]), float(c[1]), float(rng.uniform(-math.pi, math.pi))), size))
    return boxes


def ray_box_ranges(origins: Array, angles: Array, boxes: Sequence[Box]) -> Array:
    """Distance along each ray ``(S, B)`` from ``origins`` ``(S, 2)`` to the nearest box
    (``inf`` when it misses every box). Slab test in each box's own frame."""
    best = np.full(angles.shape, np.inf)
    for box in boxes:
        bx, by, byaw = box.pose
        hx, hy = box.size[0] / 2, box.size[1] / 2
        c, s = math.cos(byaw), math.sin(byaw)
        ox = c * (origins[:, 0:1] - bx) + s * (origins[:, 1:2] - by)
        oy = -s * (origins[:, 0:1] - bx) + c * (origins[:, 1:2] - by)
        da = angles - byaw
        dx, dy = np.cos(da), np.sin(da)
        with np.errstate(divide="ignore", invalid="ignore"):
            tx1, tx2 = (-hx - ox) / dx, (hx - ox) / dx
            ty1, ty2 = (-hy - oy) / dy, (hy - oy) / dy
        t_near = np.maximum(np.minimum(tx1, tx2), np.minimum(ty1, ty2))
        t_far = np.minimum(np.maximum(tx1, tx2), np.maximum(ty1, ty2))
        hit = (t_far >= np.maximum(t_near, 0.0)) & (t_near > 0.0)
        best = np.where(hit & (t_near < best), t_near, best)
    return best


def inject_boxes(log: CarmenLog, boxes: Sequence[Box]) -> CarmenLog:
    """A copy of ``log`` whose scans see ``boxes`` (from the logged laser poses)."""
    out = CarmenLog(log.source, [], dict(log.params), log.skipped.copy())
    for m in log.messages:
        if isinstance(m, LaserMessage) and m.laser_pose is not None and boxes:
            origins, angles, _ = world_beams(log, [m], math.inf)
            cut = ray_box_ranges(origins, angles, boxes)[0]
            ranges = np.where(cut < m.ranges, cut, m.ranges)
            m = LaserMessage(
                m.t, m.kind, m.laser, ranges, m.angle_min, m.angle_increment, m.range_max,
                m.laser_pose, m.robot_pose,
            )  # fmt: skip
        out.messages.append(m)
    return out


# ------------------------------------------------------------------------------- truth


def read_truth(path: str | Path) -> Array:
    """Truth poses ``(M, 4)`` ``t, x, y, yaw``: from a CARMEN log's laser lines (their
    robot pose, else laser pose) or from a CSV with a ``t,x,y,yaw`` header (yaw radians)."""
    p = Path(path)
    head = p.read_bytes()[:2] if p.is_file() else b""
    if p.suffix.lower() == ".csv" or (head and head != b"\x1f\x8b" and _looks_csv(p)):
        return _read_truth_csv(p)
    log = read_log(p)
    rows = [
        (m.t, *(m.robot_pose or m.laser_pose))
        for m in log.scans
        if (m.robot_pose or m.laser_pose) is not None
    ]
    if not rows:
        raise LogFormatError(f"{p}: no laser line with a pose to take as truth")
    return np.array(rows, dtype=np.float64)


def _looks_csv(p: Path) -> bool:
    with open(p, encoding="utf-8", errors="replace") as fh:
        first = fh.readline().replace(" ", "").lower()
    return first.startswith("t,x,y,yaw")


def _read_truth_csv(p: Path) -> Array:
    try:
        data = np.loadtxt(p, delimiter=",", skiprows=1, ndmin=2)
    except ValueError as exc:
        raise LogFormatError(f"{p}: not a t,x,y,yaw CSV ({exc})") from exc
    if data.shape[1] != 4:
        raise LogFormatError(f"{p}: expected 4 columns t,x,y,yaw, got {data.shape[1]}")
    return data


def align_truth(times: Array, truth: Array) -> Array:
    """Truth ``(N, 3)`` at each scan: row by row when the counts match, else interpolated
    in time (yaw unwrapped)."""
    if len(truth) == len(times):
        return truth[:, 1:4].copy()
    t = truth[:, 0]
    if np.any(np.diff(t) <= 0):
        raise LogFormatError("truth times are not increasing and its rows do not match the scans")
    yaw = np.unwrap(truth[:, 3])
    out = np.column_stack(
        [
            np.interp(times, t, truth[:, 1]),
            np.interp(times, t, truth[:, 2]),
            np.interp(times, t, yaw),
        ]
    )
    out[:, 2] = angle_diff(out[:, 2], 0.0)
    return out


def error_stats(poses: Array, truth: Array) -> dict[str, float]:
    """Position/heading error of ``poses`` ``(N, 3)`` against ``truth`` ``(N, 3)``."""
    d = np.hypot(poses[:, 0] - truth[:, 0], poses[:, 1] - truth[:, 1])
    yaw = np.abs(angle_diff(poses[:, 2], truth[:, 2]))
    return {
        "mean_m": float(d.mean()),
        "sd_m": float(d.std()),
        "max_m": float(d.max()),
        "p95_m": float(np.percentile(d, 95)),
        "mean_yaw_deg": float(np.degrees(yaw.mean())),
        "lost_fraction": float(np.mean(d > LOST_M)),
    }


# ------------------------------------------------------------------------------- replay


@dataclass(frozen=True)
class Kidnap:
    """Move the filter's belief by ``offset`` (x, y in metres, yaw rad) at scan ``at``."""

    at: int
    offset: tuple[float, float, float]


@dataclass
class ReplayResult:
    times: Array
    poses: Array  # (N, 3), one per laser scan in log order
    odometry: Array  # (N, 3) the odometry given (after any noise, before calibration)
    updates: int
    cpu_s: float
    particles: NDArray[np.int64]  # count after each scan
    updated: NDArray[np.bool_]  # whether the filter ran at each scan
    amcl: Amcl
    events: list[dict[str, float | int | str]] = field(default_factory=list)
    #: (N, 4) after each scan: raw distance driven (m), scale error, turn scale error,
    #: heading drift (deg/m) as learnt; None without calibration
    calibration: Array | None = None
    calibrator: OdometryCalibrator | None = None

    @property
    def cpu_s_per_update(self) -> float:
        return self.cpu_s / max(self.updates, 1)


def scan_odometry(log: CarmenLog, source: str) -> Array:
    """Odometry pose at every laser scan: its own odometry field (``laser``) or the last
    ``ODOM`` line before it (``odom``)."""
    rows: list[tuple[float, float, float]] = []
    last: tuple[float, float, float] | None = None
    for m in log.messages:
        if isinstance(m, Odometry):
            last = m.pose
        elif source == "laser":
            if m.robot_pose is None:
                raise LogFormatError(
                    f"{log.source}: {m.kind} lines carry no odometry; use --odom-source odom"
                )
            rows.append(m.robot_pose)
        else:
            if last is None:
                last = (0.0, 0.0, 0.0)  # scans before the first ODOM: robot at rest
            rows.append(last)
    return np.array(rows, dtype=np.float64).reshape(-1, 3)


def replay(
    log: CarmenLog,
    grid: OccupancyMap,
    params: AmclSettings,
    rng: np.random.Generator,
    *,
    initial_pose: Sequence[float] | None = None,
    global_start: bool = False,
    odom_source: str = "laser",
    odometry_noise: OdometryNoise | None = None,
    kidnap: Kidnap | None = None,
    progress: Progress | None = None,
    clock: Callable[[], float] = time.process_time,
    odom_calibration: OdomCalibrationSettings | None = None,
) -> ReplayResult:
    """Localize through ``log``: the pose estimate at every laser scan.

    ``initial_pose`` defaults to the first scan's odometry pose (for corrected logs that is
    the map pose); ``global_start`` spreads the particles over the whole map instead.
    ``odometry_noise(poses, rng)`` replaces the odometry sequence first; with
    ``odom_calibration`` each pose is then corrected by the errors learnt from the filter's
    estimates so far (learnt but not applied if that section is disabled). The CPU time
    counts the filter calls (update and pose output), not log parsing.
    """
    msgs = log.scans
    if not msgs:
        raise LogFormatError(f"{log.source}: no laser scans to replay")
    odom = scan_odometry(log, odom_source)
    if odometry_noise is not None:
        odom = odometry_noise(odom, rng)
    amcl = Amcl(grid, params, rng)
    if not global_start:
        start = odom[0] if initial_pose is None else np.asarray(initial_pose, dtype=np.float64)
        amcl.reset(start)
    latest: dict[str, RangeScan] = {}
    latest_t: dict[str, float] = {}
    poses = np.empty((len(msgs), 3))
    counts = np.empty(len(msgs), dtype=np.int64)
    updated = np.zeros(len(msgs), dtype=bool)
    events: list[dict[str, float | int | str]] = []
    calibrator = None if odom_calibration is None else OdometryCalibrator(odom_calibration)
    learnt = None if calibrator is None else np.zeros((len(msgs), 4))
    cpu = 0.0
    for i, m in enumerate(msgs):
        scan = RangeScan(
            m.ranges, m.angle_min, m.angle_increment, scan_range_max(log, m), laser_mount(m)
        )
        latest[m.laser], latest_t[m.laser] = scan, m.t
        fed = odom[i] if calibrator is None else calibrator.correct(odom[i])
        if kidnap is not None and i == kidnap.at:
            moved = se2_compose(amcl.pose_at(fed), np.asarray(kidnap.offset))
            amcl.reset(moved, np.diag([0.01, 0.01, 0.001]))
            if calibrator is not None:
                calibrator.restart()
            events.append({"scan": i, "event": "kidnap", "x": moved[0], "y": moved[1]})
        # Use each laser's most recent scan if it is from the last second.
        scans = [s for k, s in latest.items() if m.t - latest_t[k] <= 1.0]
        t0 = clock()
        updated[i] = amcl.update(fed, scans)
        poses[i] = amcl.pose_at(fed)
        if calibrator is not None and learnt is not None:
            if updated[i]:
                calibrator.reference(poses[i], amcl.estimate.covariance)
            e = calibrator.errors
            learnt[i] = (
                calibrator.distance_m,
                e.scale_error,
                e.rotation_scale_error,
                e.heading_drift,
            )
        cpu += clock() - t0
        counts[i] = amcl.particles.shape[0]
        if progress:
            progress(i + 1, len(msgs))
    times = np.array([m.t for m in msgs])
    result = ReplayResult(times, poses, odom, amcl.stats.updates, cpu, counts, updated, amcl)
    result.events, result.calibration, result.calibrator = events, learnt, calibrator
    return result


def convergence_distance(
    poses: Array, truth: Array, lost_m: float = LOST_M, hold_m: float = 10.0
) -> float:
    """Metres driven (along the truth) until the error first fell below ``lost_m`` and
    stayed there for the next ``hold_m`` metres; ``inf`` if it never did. Unlike
    :func:`recovery_distance`, a later excursion of the tracking does not count."""
    d = np.hypot(poses[:, 0] - truth[:, 0], poses[:, 1] - truth[:, 1])
    driven = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(truth[:, :2], axis=0).T))])
    bad = d > lost_m
    n = len(d)
    # the next bad scan at or after each scan (n if none), and the driving until it
    next_bad = np.minimum.accumulate(np.where(bad, np.arange(n), n)[::-1])[::-1]
    ahead = driven[np.minimum(next_bad, n - 1)] - driven
    held = np.flatnonzero(~bad & ((next_bad == n) | (ahead >= hold_m)))
    return float(driven[held[0]]) if held.size else math.inf


def recovery_distance(poses: Array, truth: Array, since: int, lost_m: float = LOST_M) -> float:
    """Metres driven (along the truth) from scan ``since`` until the error fell below
    ``lost_m`` for good; ``inf`` if it never did."""
    d = np.hypot(poses[:, 0] - truth[:, 0], poses[:, 1] - truth[:, 1])
    bad = np.flatnonzero(d[since:] > lost_m)
    if bad.size == 0:
        return 0.0
    last_bad = since + int(bad[-1])
    if last_bad == len(d) - 1:
        return math.inf
    steps = np.hypot(*np.diff(truth[since : last_bad + 2, :2], axis=0).T)
    return float(steps.sum())
