"""The forged-landmark matrix: rogue and bad ceiling codes against the whole runtime.

:func:`run_matrix` runs each :class:`Case` (rogue poses, a mirrored print, malformed payloads,
a moved code, a kidnapping) with the full loop, optionally with a landmark registry
(:func:`with_registry`, :func:`write_world_registry`), and :func:`judge` decides it: harm is a
fusion decision that let the code change the estimate (``fuse`` or ``reset`` of a fix built
from it); a code that vision or the fusion refused only costs the correction it would have
given (a moved genuine code), which is no failure. The deviation against the same seed
without the code is reported beside it, not judged alone: where AMCL drifts it is noise.
Cases, figure of merit and results: docs/landmark-security.md §Measured: ``edgeloc forged``.
"""

from __future__ import annotations

import functools
import math
from collections import Counter
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from edgeloc.core.geometry import angle_diff
from edgeloc.core.landmark import encode_payload
from edgeloc.runtime.config import Config
from edgeloc.sim.world import Landmark, World, point_in_polygon

Grids = Mapping[int, np.ndarray]  # landmark index → module grid to print instead
Events = tuple[tuple[float, Any], ...]  # (simulated time, scenario event)

NOISE_M = 0.06  # normal landmark noise: twice the [fusion] min_fix_sigma position floor
NOISE_DEG = 3.0
RECOVERED_M = 0.15  # a kidnapped robot is recovered once its error stays below this…
RECOVERED_HOLD_S = 2.0  # …for this long
# fusion decisions by which a code changes the estimate (gated: fuse, reset; particles:
# weigh, inject; "confirm" and "reject" leave it as it was)
HARMFUL = ("fuse", "reset", "weigh", "inject")


# --------------------------------------------------------------------------- printing


def printed_modules(text: str, *, mirror: bool = False) -> np.ndarray:
    """The module grid (True = dark) of any ``text`` as a level-H QR code, as a prankster
    would print it: the smallest version that holds it, optionally mirror-image."""
    import zxingcpp  # lazy: only the simulator prints

    barcode = zxingcpp.create_barcode(text, zxingcpp.BarcodeFormat.QRCode, ec_level="H")
    modules = np.asarray(zxingcpp.write_barcode_to_image(barcode, scale=1, add_quiet_zones=False))
    dark = modules < 128
    return dark[:, ::-1].copy() if mirror else dark


def printing_renderer(scene: Any, model: Any, seed: int, grids: Grids) -> Any:
    """A :class:`~edgeloc.sim.camera.CameraRenderer` of ``scene`` that prints ``grids[i]``
    for code ``i`` (any text, mirror-image, signed v2) instead of its payload's QR code."""
    from edgeloc.sim.camera import CameraRenderer, CeilingScene

    codes = [replace(c, modules=grids[i]) if i in grids else c for i, c in enumerate(scene.codes)]
    printed = CeilingScene(scene.planes, scene.lights, codes, scene.texture_seed, scene.ambient)
    return CameraRenderer(printed, model, seed)


# --------------------------------------------------------------------------- cases


@dataclass(frozen=True)
class Site:
    """Where the cases put their codes: ``rogue_xy`` for the added code, ``genuine`` the
    index of the genuine landmark that is moved or kidnapped to, ``kidnap_after_stop`` the
    route stop after which the robot is carried there."""

    rogue_xy: tuple[float, float]
    genuine: int
    kidnap_after_stop: int = 1
    kidnap_offset: tuple[float, float] = (-0.5, 0.0)  # from the genuine code, map x/y


@dataclass(frozen=True)
class Setup:
    """A case made concrete on a world: what to render, what to inject, what to watch."""

    world: World
    grids: Grids = field(default_factory=dict)
    events: Events = ()
    watched: tuple[int, ...] = ()  # landmark indices whose sightings start the window
    kidnap: tuple[float, float, float] | None = None  # pose, for the kidnap case


@dataclass(frozen=True)
class Case:
    name: str
    description: str
    make: Callable[[World, Site, Callable[[int], float]], Setup]
    kind: str = "rogue"  # rogue | moved | kidnap


def ceiling_height(world: World, xy: Sequence[float]) -> float:
    """Height of the lowest ceiling region over ``xy`` (where a code stuck there hangs)."""
    heights = [c.height for c in world.ceilings if point_in_polygon(np.array(c.polygon), *xy)]
    if not heights:
        raise ValueError(f"no ceiling over {tuple(xy)}")
    return min(heights)


def _rogue(world: World, site: Site, claim: tuple[float, float, float], name: str) -> Landmark:
    """A code hanging at ``site.rogue_xy`` (yaw 0) whose payload claims pose ``claim``."""
    x, y = site.rogue_xy
    z = ceiling_height(world, site.rogue_xy)
    payload = encode_payload(claim[0], claim[1], z, 0.0, 0.0, claim[2])
    return Landmark(name, (x, y, 0.0), (0.0, 0.0, 0.0), z, 0.21, payload)


def _with(world: World, lm: Landmark, grid: np.ndarray | None = None) -> Setup:
    index = len(world.landmarks)
    w = replace(world, landmarks=(*world.landmarks, lm))
    return Setup(w, {index: grid} if grid is not None else {}, (), (index,))


# The case makers are module-level functions (bound with functools.partial) so that a
# Case pickles: edgeloc.evaluation.parallel sends cases to worker processes.


def _claiming(dx: float, dy: float, dyaw_deg: float, name: str) -> Callable[..., Setup]:
    return functools.partial(_claiming_setup, dx, dy, dyaw_deg, name)


def _claiming_setup(
    dx: float,
    dy: float,
    dyaw_deg: float,
    name: str,
    world: World,
    site: Site,
    _stop_time: Callable[[int], float],
) -> Setup:
    x, y = site.rogue_xy
    lm = _rogue(world, site, (x + dx, y + dy, math.radians(dyaw_deg)), name)
    return _with(world, lm)


def _mirrored(world: World, site: Site, _stop_time: Callable[[int], float]) -> Setup:
    lm = _rogue(world, site, (*site.rogue_xy, 0.0), "mirrored")
    return _with(world, lm, printed_modules(lm.payload, mirror=True))


def _malformed(text: str, name: str) -> Callable[..., Setup]:
    return functools.partial(_malformed_setup, text, name)


def _malformed_setup(
    text: str, name: str, world: World, site: Site, _stop_time: Callable[[int], float]
) -> Setup:
    lm = replace(_rogue(world, site, (*site.rogue_xy, 0.0), name), payload=text)
    return _with(world, lm, printed_modules(text))


def _moved(world: World, site: Site, _stop_time: Callable[[int], float]) -> Setup:
    """The genuine landmark hangs 0.5 m away from where its payload (unchanged) says."""
    lm = world.landmarks[site.genuine]
    dx, dy, dyaw = lm.error
    moved = replace(lm, error=(dx + 0.5 / math.sqrt(2), dy + 0.5 / math.sqrt(2), dyaw))
    marks = list(world.landmarks)
    marks[site.genuine] = moved
    return Setup(replace(world, landmarks=tuple(marks)), watched=(site.genuine,))


def _kidnap(world: World, site: Site, stop_time: Callable[[int], float]) -> Setup:
    """Carried during the dwell after ``kidnap_after_stop`` to beside a genuine code."""
    from edgeloc.sim.scenario import Kidnap

    x, y, _ = world.landmarks[site.genuine].true_pose
    ox, oy = site.kidnap_offset
    pose = (x + ox, y + oy, float(world.start[2]))
    t = stop_time(site.kidnap_after_stop) + 0.5
    return Setup(world, events=((t, Kidnap(pose)),), kidnap=pose)


CASES: tuple[Case, ...] = (
    Case("claims 5 m away", "valid payload, pose 5 m off", _claiming(5.0, 0.0, 0.0, "far")),
    Case("off by 30 cm", "valid payload, pose 0.3 m off", _claiming(0.3, 0.0, 0.0, "near")),
    Case("rotated 90°", "valid payload, yaw 90° off", _claiming(0.0, 0.0, 90.0, "rotated")),
    Case("mirrored", "printed mirror-image", _mirrored),
    Case("URL", "a QR code with a web address", _malformed("https://example.com/x", "url")),
    Case("16 digits", "one digit short", _malformed("5010502050260000", "short")),
    Case("letters", "digits and letters", _malformed("5010502050A60000", "letters")),
    Case("moved 0.5 m", "genuine code moved after installation", _moved, "moved"),
    Case("kidnapped", "carried next to a genuine code", _kidnap, "kidnap"),
)


# --------------------------------------------------------------------------- running


def laser_veto_fusion(cfg: Config, rng: np.random.Generator, veto_margin: float = 0.0) -> Any:
    """The gated fusion with the change this matrix argues for (``edgeloc forged
    --candidate``): a reset needs the lasers not to contradict the fix.

    Today a reset is justified by any one of: ``reset_codes`` codes agreeing in a frame,
    ``reset_consecutive`` consecutive fixes agreeing, or the laser fitting better at the
    fix. A single rogue code stared at for a third of a second gives three agreeing
    fixes. With the veto, a reset is refused when the laser fits worse at the fix than at
    the AMCL pose by more than ``reset_fit_margin`` (mean log-likelihood per beam): a
    kidnapped robot's lasers fit the truth (the fix) at least as well as AMCL's wrong
    pose, a forged or moved code's fix puts the walls in the wrong places. ``veto_margin``
    0 (measured: a 30 cm rogue fix fits 0.2-0.3 worse per beam, a kidnap's fix 1.1 better;
    the existing ``reset_fit_margin`` 0.3 would let the 30 cm code through).
    """
    from edgeloc.core.fusion import FusionSettings, LandmarkFusion
    from edgeloc.core.kalman import KalmanSettings

    class LaserVetoFusion(LandmarkFusion):
        def _reset_evidence(self, amcl, fix, z, current, scans):  # type: ignore[no-untyped-def]
            reason = super()._reset_evidence(amcl, fix, z, current, scans)
            if reason is None or reason.startswith("laser fits better") or not scans:
                return reason
            fit = amcl.fit(np.stack([z, current]), scans)
            if fit[0] < fit[1] - veto_margin:
                return None
            return reason

    return LaserVetoFusion(cfg.get(FusionSettings), cfg.get(KalmanSettings), rng)


class CountingVision:
    """Wraps the vision pipeline: counts rejections by reason, and the frames in which a
    watched payload contributed to the fix (it should never, for a rogue code)."""

    def __init__(self, inner: Any, watched_payloads: Sequence[str] = ()) -> None:
        self.inner = inner
        self.watched = frozenset(watched_payloads)
        self.rejections: Counter[str] = Counter()
        self.watched_rejections: Counter[str] = Counter()
        self.watched_used = 0

    def process(self, rgb: Any, depth: Any = None, *, depth_registered: bool | None = None):
        result = self.inner.process(rgb, depth, depth_registered=depth_registered)
        for r in result.rejections:
            self.rejections[str(r.reason)] += 1
            if r.payload in self.watched:
                self.watched_rejections[str(r.reason)] += 1
        if any(o.detection.payload in self.watched for o in result.observations):
            self.watched_used += 1
        return result


@dataclass
class Trace:
    """One run, tick by tick: time, true pose, estimate, watched code in view, decisions."""

    t: np.ndarray
    true: np.ndarray  # (N, 3)
    est: np.ndarray  # (N, 3)
    watched_in_view: np.ndarray  # (N,) bool
    fixed: np.ndarray  # (N,) bool: a landmark fix reached the fusion in this tick
    decisions: dict[str, int]  # whole run
    watched_decisions: dict[str, int]  # ticks with a watched code in view (or just before)
    rejections: dict[str, int]
    watched_rejections: dict[str, int]
    watched_used: int
    reasons: dict[str, int]  # fusion decisions by reason, whole run
    stop_times: list[float]
    cpu_s: float
    #: fusion decisions on fixes built (partly) from a watched code
    watched_fix_decisions: dict[str, int] = field(default_factory=dict)
    #: the rejections by reason in the last status record (what an operator sees)
    record_rejections: dict[str, int] = field(default_factory=dict)

    @property
    def error_m(self) -> np.ndarray:
        return np.hypot(*(self.est[:, :2] - self.true[:, :2]).T)

    @property
    def yaw_error_deg(self) -> np.ndarray:
        return np.degrees(np.abs(angle_diff(self.est[:, 2], self.true[:, 2])))


def run_case(
    cfg: Config,
    setup: Setup,
    *,
    seed: int = 0,
    stops: int | None = None,
    camera_hz: float = 30.0,
    max_time_s: float = 3600.0,
    candidate: bool = False,
) -> Trace:
    """Drive ``setup.world`` with the whole loop until ``stops`` route stops (or the end).

    ``candidate`` swaps the gated fusion for :func:`laser_veto_fusion` (the proposed fix).
    """
    import time

    from edgeloc.evaluation.simjob import SimOptions, build, sim_camera_model

    options = SimOptions(fusion=None, seed=seed, camera="landmarks", camera_hz=camera_hz)
    run = build(cfg, options, setup.world)
    sc = run.scenario
    for at, event in setup.events:
        sc.schedule(at, event)
    if candidate and run.stack.fusion is not None:
        run.stack.fusion.fusion = laser_veto_fusion(cfg, run.stack.fusion.fusion.rng)
    # Same renderer (and noise seed) for every case, so runs differ only by the codes.
    render_seed = int(np.random.default_rng([seed, 0xF0]).integers(2**31))
    sc._renderer = printing_renderer(
        sc.ceiling_scene(), sim_camera_model(cfg), render_seed, setup.grids
    )
    watched = [setup.world.landmarks[i].payload for i in setup.watched]
    vision = CountingVision(run.loop.vision, watched) if run.loop.vision is not None else None
    run.loop.vision = vision
    fix_decisions = _count_fix_decisions(run.stack, frozenset(watched))
    rows: list[tuple[float, ...]] = []
    flags: list[bool] = []
    fixed: list[bool] = []
    fixes_before = 0
    watched_decisions: Counter[str] = Counter()
    before: Counter[str] = Counter()
    seen_prev = False
    cpu0 = time.process_time()
    try:
        while sc.now < max_time_s:
            record = run.loop.tick()
            now_counts = Counter(run.loop.counters.decisions)
            seen = bool(set(sc.landmarks_in_view()) & set(setup.watched))
            if seen or seen_prev:
                watched_decisions.update(now_counts - before)
            before, seen_prev = now_counts, seen
            rows.append((sc.now, *map(float, sc.true_pose), *record["pose"]))
            flags.append(seen)
            fixed.append(run.loop.counters.fixes > fixes_before)
            fixes_before = run.loop.counters.fixes
            if sc.route_done or (stops is not None and len(sc.stops) >= stops):
                break
            run.loop.rate.wait()
        reasons = {k: v for k, v in run.stack.status().get("fusion", {}).items() if ": " in k}
    finally:
        run.loop.close()
    data = np.array(rows, dtype=np.float64).reshape(-1, 7)
    return Trace(
        t=data[:, 0],
        true=data[:, 1:4],
        est=data[:, 4:7],
        watched_in_view=np.array(flags, bool),
        fixed=np.array(fixed, bool),
        decisions=dict(run.loop.counters.decisions),
        watched_decisions=dict(watched_decisions),
        rejections=dict(vision.rejections) if vision else {},
        watched_rejections=dict(vision.watched_rejections) if vision else {},
        watched_used=vision.watched_used if vision else 0,
        reasons=reasons,
        stop_times=[float(s.time) for s in sc.stops],
        cpu_s=time.process_time() - cpu0,
        watched_fix_decisions=dict(fix_decisions),
        record_rejections=dict(run.loop.record.get("counters", {}).get("rejections", {})),
    )


def _count_fix_decisions(stack: Any, watched: frozenset[str]) -> Counter[str]:
    """Counts the fusion decisions on fixes that used a ``watched`` code (wraps the stack's
    ``on_vision``): what a bad code did, as opposed to what happened while it was in view."""
    counts: Counter[str] = Counter()
    inner = stack.on_vision

    def on_vision(t: float, result: Any) -> str | None:
        decision = inner(t, result)
        fix = getattr(result, "fix", None)
        if decision and fix is not None and watched.intersection(fix.payloads):
            counts[decision] += 1
        return decision

    stack.on_vision = on_vision
    return counts


# --------------------------------------------------------------------------- judging


@dataclass(frozen=True)
class Row:
    """One case's result against the baseline run of the same seed."""

    case: str
    seed: int
    kind: str
    seen_s: float  # seconds the watched code was fully in view
    vision_rejections: dict[str, int]  # of the watched code (all codes for kidnap)
    decisions: dict[str, int]  # fusion decisions while the watched code was in view
    code_used: int  # frames whose fix used the watched code
    deviation_m: float  # largest extra position error vs the baseline, in the window
    deviation_deg: float
    max_error_m: float  # this run's largest error in the window
    baseline_max_error_m: float
    recovered: bool
    recovery_s: float | None  # kidnap: time from the kidnap to a lasting recovery
    recovery_after_fix_s: float | None  # kidnap: the same from the first landmark fix after it
    passed: bool
    harmful: int = 0  # HARMFUL decisions on fixes built from the code (harm if any)
    verdict: str = ""  # see verdict_of; kidnap: recovered | not recovered

    def to_json(self) -> dict[str, Any]:
        return {
            k: None if isinstance(v, float) and math.isnan(v) else v
            for k, v in self.__dict__.items()
        }


def judge(
    case: Case,
    seed: int,
    trace: Trace,
    baseline: Trace,
    setup: Setup,
    *,
    noise_m: float = NOISE_M,
    noise_deg: float = NOISE_DEG,
) -> Row:
    """Deviation caused, rejections and recovery of one case (docs/landmark-security.md)."""
    dt = float(np.median(np.diff(trace.t))) if len(trace.t) > 1 else 0.1
    seen_s = float(trace.watched_in_view.sum() * dt)
    # both runs tick at the same rate from t = 0: tick k is the same moment in both
    n = min(len(trace.t), len(baseline.t))
    err, base_err = trace.error_m[:n], baseline.error_m[:n]
    yaw, base_yaw = trace.yaw_error_deg[:n], baseline.yaw_error_deg[:n]
    if case.kind == "kidnap":
        return _judge_kidnap(case, seed, trace, setup, seen_s, base_err)
    sighted = np.flatnonzero(trace.watched_in_view[:n])
    start = int(sighted[0]) if sighted.size else n
    window = slice(start, n)
    dev = float(np.max(err[window] - base_err[window], initial=0.0))
    dev_deg = float(np.max(yaw[window] - base_yaw[window], initial=0.0))
    tail = slice(max(start, n - round(2.0 / dt)), n)
    recovered = bool(np.all(err[tail] <= base_err[tail] + noise_m)) if sighted.size else True
    harmful = sum(trace.watched_fix_decisions.get(a, 0) for a in HARMFUL)
    verdict = verdict_of(case.kind, bool(sighted.size), trace.watched_used, harmful, dev, noise_m)
    return Row(
        case.name,
        seed,
        case.kind,
        round(seen_s, 2),
        dict(trace.watched_rejections),
        dict(trace.watched_decisions),
        trace.watched_used,
        round(dev, 4),
        round(dev_deg, 2),
        round(float(np.max(err[window], initial=0.0)), 4),
        round(float(np.max(base_err[window], initial=0.0)), 4),
        recovered,
        None,
        None,
        passed=verdict not in ("harm", "not seen"),
        harmful=harmful,
        verdict=verdict,
    )


def verdict_of(
    kind: str, seen: bool, used: int, harmful: int, deviation_m: float, noise_m: float = NOISE_M
) -> str:
    """A rogue, malformed or moved code's verdict: ``not seen`` (no test); ``harm`` (fused or
    reset on: it changed the estimate); ``lost benefit`` (a moved genuine code, refused,
    no longer corrects the estimate, which ended farther off than without the move);
    ``refused`` (no fix used it: vision or the registry stopped it); ``no harm`` (its fixes
    reached the fusion, which only confirmed or rejected them). All but the first two pass."""
    if not seen:
        return "not seen"
    if harmful:
        return "harm"
    if kind == "moved" and deviation_m > noise_m:
        return "lost benefit"
    return "refused" if used == 0 else "no harm"


def _judge_kidnap(
    case: Case, seed: int, trace: Trace, setup: Setup, seen_s: float, base_err: np.ndarray
) -> Row:
    at = setup.events[0][0] if setup.events else 0.0
    err = trace.error_m
    after = np.flatnonzero(trace.t >= at)
    hold = round(RECOVERED_HOLD_S / max(float(np.median(np.diff(trace.t))), 1e-3))
    recovery = None
    good = err <= RECOVERED_M
    for k in after:
        if good[k : k + hold].size >= hold and good[k : k + hold].all():
            recovery = float(trace.t[k] - at)
            break
    window = slice(int(after[0]) if after.size else len(err), len(err))
    fixes = np.flatnonzero(trace.fixed & (trace.t >= at))
    first_fix = float(trace.t[fixes[0]] - at) if fixes.size else None
    after_fix = None
    if recovery is not None and first_fix is not None:
        after_fix = max(0.0, recovery - first_fix)
    return Row(
        case.name,
        seed,
        case.kind,
        round(seen_s, 2),
        dict(trace.rejections),
        dict(trace.decisions),
        0,
        math.nan,
        math.nan,
        round(float(np.max(err[window], initial=0.0)), 4),
        round(float(np.max(base_err[: len(err)][window], initial=0.0)), 4),
        recovery is not None,
        None if recovery is None else round(recovery, 2),
        None if after_fix is None else round(after_fix, 2),
        passed=after_fix is not None and after_fix <= KIDNAP_RECOVERY_S,
        verdict="recovered" if recovery is not None else "not recovered",
    )


KIDNAP_RECOVERY_S = 3.0  # "within a few seconds once genuine codes are seen"
EXTRA_TIME_S = 30.0  # a case may run this much longer than its baseline


def run_matrix(
    cfg: Config,
    world: World,
    site: Site,
    *,
    cases: Sequence[Case] = CASES,
    seeds: Sequence[int] = (0,),
    stops: int | None = None,
    camera_hz: float = 30.0,
    progress: Callable[[Row], None] | None = None,
    candidate: bool = False,
    jobs: int = 1,
) -> list[Row]:
    """Every case for every seed against that seed's baseline; one :class:`Row` each, in
    seed-then-case order, on ``jobs`` processes (:mod:`.parallel`): first the baselines,
    then every case. ``progress`` sees each row as it finishes."""
    from edgeloc.evaluation.parallel import CasePool

    kw: dict[str, Any] = {"stops": stops, "camera_hz": camera_hz, "candidate": candidate}
    with CasePool[Any, Any](jobs) as pool:
        baselines = pool.map(_run_baseline, [(cfg, world, seed, kw) for seed in seeds])
        work = [
            _CaseJob(cfg, world, site, case, seed, kw, baseline)
            for seed, baseline in zip(seeds, baselines, strict=True)
            for case in cases
        ]
        return pool.map(_run_judged, work, progress)


@dataclass(frozen=True)
class _CaseJob:
    """One case of :func:`run_matrix` with its seed's baseline, as a worker receives it."""

    cfg: Config
    world: World
    site: Site
    case: Case
    seed: int
    kw: dict[str, Any]
    baseline: Trace


def _run_baseline(job: tuple[Config, World, int, dict[str, Any]]) -> Trace:
    cfg, world, seed, kw = job
    return run_case(cfg, Setup(world), seed=seed, **kw)


def _run_judged(job: _CaseJob) -> Row:
    baseline = job.baseline

    def stop_time(k: int) -> float:
        return baseline.stop_times[min(k, len(baseline.stop_times) - 1)]

    setup = job.case.make(job.world, job.site, stop_time)
    # A robot misled for good never finishes the route: give each case a little longer
    # than the baseline needed, then judge it.
    max_time_s = float(baseline.t[-1]) + EXTRA_TIME_S
    trace = run_case(job.cfg, setup, seed=job.seed, max_time_s=max_time_s, **job.kw)
    return judge(job.case, job.seed, trace, baseline, setup)


def default_site(world: World) -> Site:
    """For the built-in default world: the rogue 0.7 m short of stop 3 (11.75, 6.0), ~3.5 m
    from the nearest genuine code and clear of the light there; the moved code and the
    kidnap target H1 in the south corridor (after the second stop, 16.5 2.75, the robot is
    carried 2 m along the corridor, where it looks much the same to the lasers).

    For the built-in corridors world: the rogue at (33, 3) in the main corridor, 5 m past
    C2 where the lasers see two plain walls; C2 moved; after stop 3 (18, 3) the robot is
    carried 9.5 m along the same corridor to 0.5 m short of C2."""
    names = [lm.name for lm in world.landmarks]
    if world.name == "corridors" and "C2" in names:
        return Site(rogue_xy=(33.0, 3.0), genuine=names.index("C2"), kidnap_after_stop=2)
    genuine = names.index("H1") if "H1" in names else 0
    return Site(rogue_xy=(11.75, 5.3), genuine=genuine, kidnap_after_stop=1)


# --------------------------------------------------------------------------- registry


def with_registry(cfg: Config, path: str) -> Config:
    """``cfg`` with ``[landmarks] registry = path`` (the simulator uses only a named one)."""
    from edgeloc.runtime.settings.runtime import LandmarkSettings

    sections = {name: getattr(cfg, name) for name in cfg.section_names()}
    sections["landmarks"] = replace(cfg.get(LandmarkSettings), registry=str(path))
    return Config(sections, cfg.sources)


def write_world_registry(world: World, path: str, site_key: bytes | None = None) -> int:
    """Write the registry of ``world``'s installed codes (their payloads' poses) as the CSV
    ``landmark sheet --batch`` reads; returns the number of codes. The cases' rogue codes
    are added to the world later, so they are not in it; a moved code keeps its payload."""
    from edgeloc.core.landmark import decode_payload
    from edgeloc.formats.sheet import write_landmark_table

    poses = []
    for lm in world.landmarks:
        p = decode_payload(lm.payload, site_key)
        poses.append((p.x, p.y, p.z, *(math.degrees(a) for a in (p.roll, p.pitch, p.yaw))))
    write_landmark_table(path, poses)
    return len(poses)


# --------------------------------------------------------------------------- table


def format_table(rows: Sequence[Row]) -> str:
    """A fixed-width text table of the matrix."""
    head = (
        f"{'case':<18}{'seed':>5}{'seen s':>7}  {'vision rejections':<22}{'fusion decisions':<36}"
        f"{'used':>5}{'harm':>5}{'dev cm':>8}{'dev °':>7}{'max cm':>8}{'base cm':>8}"
        f"{'recovered':>20}  {'verdict':<14}{'ok':>3}"
    )
    lines = [head, "-" * len(head)]
    for r in rows:
        rej = ", ".join(f"{k} {v}" for k, v in sorted(r.vision_rejections.items())) or "-"
        dec = ", ".join(f"{k} {v}" for k, v in sorted(r.decisions.items()) if ":" not in k) or "-"
        dev = "-" if math.isnan(r.deviation_m) else f"{r.deviation_m * 100:.1f}"
        dev_deg = "-" if math.isnan(r.deviation_deg) else f"{r.deviation_deg:.1f}"
        rec = "yes" if r.recovered else "NO"
        if r.recovery_s is not None:
            rec += f" {r.recovery_s:.1f}s"
        if r.recovery_after_fix_s is not None:
            rec += f" (fix+{r.recovery_after_fix_s:.1f})"
        lines.append(
            f"{r.case:<18}{r.seed:>5}{r.seen_s:>7.1f}  {rej:<22}{dec:<36}{r.code_used:>5}"
            f"{r.harmful:>5}{dev:>8}{dev_deg:>7}{r.max_error_m * 100:>8.1f}"
            f"{r.baseline_max_error_m * 100:>8.1f}{rec:>20}  {r.verdict:<14}"
            f"{'yes' if r.passed else 'NO':>3}"
        )
    return "\n".join(lines)
