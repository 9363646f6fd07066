"""The fault campaign: each fault of a matrix → one simulated run → what the loop did.

:func:`run_case` drives the whole loop tick by tick with one fault spec injected and returns a
:class:`CaseResult`: tick times (less the host's run-queue wait), error against the truth,
time degraded, whether the base was held when stale, recovery time, and the evidence the
published status shows (:func:`evidence`); :func:`run_matrix` runs many. What is measured and
when a case passes: docs/faults.md §The campaign.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from typing import Any

from edgeloc.evaluation import faults as faultspec
from edgeloc.evaluation.simjob import SimOptions, build
from edgeloc.runtime.config import Config

#: (spec, camera render mode) of the full matrix; the camera stall needs a camera that is
#: expected to deliver every frame (with "landmarks" rendering it is never stale).
MATRIX: tuple[tuple[str, str], ...] = (
    ("", "landmarks"),
    ("garble:sick=1%", "landmarks"),
    ("garble:sick=10%", "landmarks"),
    ("garble:urg=10%", "landmarks"),
    ("garble:base=1%", "landmarks"),
    ("drop:sick=0.1%", "landmarks"),
    ("drop:urg=1%", "landmarks"),
    ("unplug:sick=every20s/2s", "landmarks"),
    ("unplug:urg=every15s/2s", "landmarks"),
    ("unplug:base=every20s/1s", "landmarks"),
    ("silent:sick=10s@8", "landmarks"),
    ("silent:sick=6s@8,silent:urg=6s@8", "landmarks"),
    ("silent:sick=5s@8,silent:urg=5s@8,camera_stall=5s@8", "always"),
    ("silent:odometry=5s@8", "landmarks"),
    ("camera_stall=8s@6", "always"),
    ("nan_depth=0.6", "landmarks"),
    ("nan_depth=0.95", "landmarks"),
    ("odom_jump@10", "landmarks"),
    ("kidnap@10", "landmarks"),
    ("cpu:amcl=30ms", "landmarks"),
    ("cpu:vision=40ms", "landmarks"),
    ("cpu:devices=120ms@8", "landmarks"),
)
QUICK_WIRE = ("garble:sick=10%", "drop:urg=1%", "unplug:urg=every15s/2s")


@dataclass
class Observation:
    """Per-tick measurements of one run (kept small: scalars and sets)."""

    period_s: float
    warmup_s: float
    ticks: int = 0
    max_tick_s: float = 0.0
    blocked_ticks: int = 0
    max_error_m: float = 0.0
    final_error_m: float = math.nan
    degraded_ticks: int = 0
    stale_ticks: int = 0
    stale_unheld: int = 0
    errors: list[tuple[float, float, bool]] = field(default_factory=list)  # t, error, localized
    states: set[tuple[str, str]] = field(default_factory=set)
    summaries: set[str] = field(default_factory=set)
    health: dict[str, dict[str, Any]] = field(default_factory=dict)  # the last record's
    counters: dict[str, Any] = field(default_factory=dict)  # the last record's
    lost_ticks: int = 0
    max_lag_s: float = 0.0  # how late a tick started after its slot (loop clock)
    max_wall_tick_s: float = 0.0  # including the time the host kept the loop off the CPU
    overran_ticks: int = 0  # ticks longer than a period on the loop's clock

    def link_counters(self, device: str) -> dict[str, int]:
        """The integer counters the status record shows for ``device`` (cumulative: the
        supervisor sums them over every driver instance)."""
        return {k: int(v) for k, v in self.health.get(device, {}).items() if isinstance(v, int)}


@dataclass(frozen=True)
class CaseResult:
    spec: str
    camera: str
    wire: bool
    survived: bool
    error: str
    sim_s: float
    wall_s: float
    max_error_m: float
    final_error_m: float
    degraded_s: float
    recovery_s: float | None
    max_tick_ms: float
    blocked_ticks: int
    stale_s: float
    held_when_stale: bool
    evidence: str
    bounded: bool

    overload: bool = False  # the injected load alone exceeds a period: ticks overrun
    overran_ticks: int = 0  # ticks longer than a period on the loop's clock
    overruns_reported: int = 0  # overruns the status record counted
    max_lag_ms: float = 0.0  # latest start of a tick after its slot (loop clock)
    lag_bounded: bool = True  # every tick started within one period of its slot
    max_wall_tick_ms: float = 0.0  # the longest tick with the host's CPU contention in it
    counters: dict[str, Any] = field(default_factory=dict)  # the last record's loop counters

    @property
    def paced(self) -> bool:
        """No tick blocked; or, under a load that makes ticks overrun by construction,
        every overrun reported in the record and the lag dropped, not accumulated."""
        if not self.overload:
            return self.blocked_ticks == 0
        return self.overruns_reported >= self.overran_ticks and self.lag_bounded

    @property
    def ok(self) -> bool:
        return (
            self.survived
            and self.paced
            and self.held_when_stale
            and bool(self.evidence)
            and self.bounded
        )

    def to_json(self) -> dict[str, Any]:
        out = dict(self.__dict__)
        out["ok"] = self.ok
        out["paced"] = self.paced
        for k in ("recovery_s", "max_error_m", "final_error_m"):
            v = out[k]
            out[k] = None if v is None or not math.isfinite(v) else round(v, 3)
        return out


def run_case(
    cfg: Config,
    spec: str,
    *,
    world: Any = None,
    options: SimOptions | None = None,
    duration_s: float = 40.0,
    bound_m: float = 0.5,
    warmup_s: float = 3.0,
    perf: Callable[[], float] = time.perf_counter,
) -> CaseResult:
    """One run of ``duration_s`` simulated seconds (or one lap) with ``spec`` injected."""
    base_options = options or SimOptions(seed=1)
    opts, schedule, injection = faultspec.prepare(spec, base_options)
    opts = replace(opts, max_time_s=duration_s)
    wall0 = time.monotonic()
    run = build(cfg, opts, world)
    schedule(run.scenario)
    if injection.stage_delay is not None and not opts.wire:
        _charge_the_clock(injection.stage_delay, run.clock)
    obs = Observation(run.loop.period, warmup_s)
    survived, error = True, ""
    clock, rate = run.loop.clock, run.loop.rate
    try:
        while run.scenario.now < duration_s and not run.scenario.route_done:
            c0 = clock.now()
            lag = c0 - (rate.start + rate.slot * rate.period)
            t0, q0 = perf(), runqueue_wait_s()
            record = run.loop.tick()
            wall = perf() - t0
            if run.scenario.now >= warmup_s:
                obs.max_wall_tick_s = max(obs.max_wall_tick_s, wall)
            _observe(obs, run, record, wall - (runqueue_wait_s() - q0), clock.now() - c0, lag)
            run.loop.rate.wait()
    except Exception as exc:  # the campaign's question is exactly whether this happens
        survived, error = False, f"{type(exc).__name__}: {exc}"
    finally:
        summary = run.loop.summary()
        run.loop.close()
    end = max((f.end for f in injection.plan.faults), default=-math.inf)
    context = _Context(spec, opts, run.scenario.now, summary, injection, end, bound_m, wall0)
    return _result(context, obs, survived, error)


def runqueue_wait_s() -> float:
    """Seconds this thread has spent runnable but waiting for a CPU (Linux; 0 elsewhere)."""
    try:
        with open("/proc/thread-self/schedstat") as fh:
            return int(fh.read().split()[1]) * 1e-9
    except (OSError, IndexError, ValueError):
        return 0.0


def _charge_the_clock(delay: faultspec.StageDelay, clock: Any) -> None:
    """Make an injected stage delay cost simulated time too (the world moves on while the
    CPU is busy), so the loop's clock, its fixed rate and its overrun count see it."""
    wall = delay.sleep

    def sleep(seconds: float) -> None:
        wall(seconds)
        clock.sleep_until(clock.now() + seconds)

    delay.sleep = sleep


def _observe(
    obs: Observation,
    run: Any,
    record: dict[str, Any],
    tick_s: float,
    clock_s: float = 0.0,
    lag_s: float = 0.0,
) -> None:
    t = run.scenario.now
    obs.ticks += 1
    true = run.scenario.true_pose
    err = math.hypot(record["pose"][0] - true[0], record["pose"][1] - true[1])
    obs.final_error_m = err
    obs.max_error_m = max(obs.max_error_m, err)
    if t >= obs.warmup_s:  # devices still opening at the start are no fault
        for name, state in record["devices"].items():
            obs.states.add((name, state))
        obs.summaries.add(record["status"].split(":")[0])
    obs.health = record.get("health", {})
    obs.counters = record.get("counters", {})
    stale = record["status"].startswith("stale")
    obs.overran_ticks += clock_s > obs.period_s + 1e-9
    if t >= obs.warmup_s:
        obs.max_tick_s = max(obs.max_tick_s, tick_s, clock_s)
        obs.blocked_ticks += max(tick_s, clock_s) > obs.period_s
        obs.max_lag_s = max(obs.max_lag_s, lag_s)
        obs.degraded_ticks += record["status"] != "ok"
    obs.lost_ticks += record["status"].startswith("lost")
    if stale:
        obs.stale_ticks += 1
        base = run.loop.base_control
        if base is not None and not getattr(base, "held", True):
            obs.stale_unheld += 1
    obs.errors.append((t, err, bool(record["localized"])))


@dataclass(frozen=True)
class _Context:
    spec: str
    opts: SimOptions
    sim_s: float
    summary: dict[str, Any]
    injection: faultspec.Injection
    end: float
    bound_m: float
    wall0: float


def _result(c: _Context, obs: Observation, survived: bool, error: str) -> CaseResult:
    spec, opts, sim_s, summary, injection = c.spec, c.opts, c.sim_s, c.summary, c.injection
    end, bound_m, wall0 = c.end, c.bound_m, c.wall0
    errors = obs.errors
    start = min((f.at for f in injection.plan.faults), default=0.0)
    bad = [t for t, e, loc in errors if t >= start and (e > bound_m or not loc)]
    if not injection.plan.faults:
        recovery: float | None = 0.0
    elif not math.isfinite(end):
        recovery = None
    elif bad and errors and bad[-1] >= errors[-1][0] - 1e-9:
        recovery = math.inf
    else:
        recovery = max(0.0, bad[-1] - end) if bad else 0.0
    cpu_load = sum(float(f.value) for f in injection.plan.faults if f.name == "cpu")
    kidnapped = any(f.name == "kidnap" for f in injection.plan.faults)
    # the ticks after the last bad one (where the recovery time ends)
    last_bad = bad[-1] if bad else -math.inf
    after = [e for t, e, _ in errors if t > last_bad] if kidnapped else []
    bounded = (
        recovery is not None and math.isfinite(recovery) and max(after, default=0.0) <= bound_m
        if kidnapped
        else obs.max_error_m <= bound_m
    )
    return CaseResult(
        spec=spec or "(none)",
        camera=opts.camera,
        wire=opts.wire,
        survived=survived,
        error=error,
        sim_s=round(sim_s, 2),
        wall_s=round(time.monotonic() - wall0, 2),
        max_error_m=obs.max_error_m,
        final_error_m=obs.final_error_m,
        degraded_s=round(obs.degraded_ticks * obs.period_s, 2),
        recovery_s=recovery,
        max_tick_ms=round(obs.max_tick_s * 1e3, 1),
        blocked_ticks=obs.blocked_ticks,
        stale_s=round(obs.stale_ticks * obs.period_s, 2),
        held_when_stale=obs.stale_unheld == 0,
        evidence="; ".join(evidence(injection.plan, obs, summary)),
        bounded=bounded,
        overload=cpu_load >= obs.period_s,
        overran_ticks=obs.overran_ticks,
        overruns_reported=int(summary.get("overruns", 0)),
        max_lag_ms=round(obs.max_lag_s * 1e3, 1),
        lag_bounded=obs.max_lag_s < obs.period_s,
        max_wall_tick_ms=round(obs.max_wall_tick_s * 1e3, 1),
        counters=dict(obs.counters),
    )


def evidence(plan: faultspec.FaultPlan, obs: Observation, summary: dict[str, Any]) -> list[str]:
    """For each fault of ``plan``, where it shows in the status ("" items dropped): device
    states, loop counters, stage timings, driver link counters. An empty list for a plan
    with faults means some fault left no trace."""
    if not plan.faults:
        return ["(no fault)"]
    found: list[str] = []
    for f in plan.faults:
        item = _evidence_of(f, obs, summary)
        if not item:
            return []
        found.append(item)
    return found


def _counter(obs: Observation, summary: dict[str, Any], name: str) -> int:
    """A loop counter as the last status record (else the loop summary) shows it."""
    return int(obs.counters.get(name, summary.get(name, 0)) or 0)


def _evidence_of(f: faultspec.Fault, obs: Observation, summary: dict[str, Any]) -> str:
    """Where fault ``f`` shows in what the loop published: the status records (device
    states, each device's health and link counters, the loop's counters) and
    ``loop.summary()`` (stage timings, decisions). "" if it shows nowhere."""
    device = {"odometry": "base"}.get(f.target, f.target)
    states = sorted(s for n, s in obs.states if n == device and s != "up")
    state = f"{device} state {'/'.join(states)}" if states else ""
    link = obs.link_counters(device)
    if f.name in ("garble", "drop"):
        keys = ("checksum_errors", "dropped_bytes", "timeouts", "bad_scans", "frame_errors")
        hits = {k: link[k] for k in keys if link.get(k)}
        if hits:
            return f"{device} " + " ".join(f"{k}={v}" for k, v in hits.items())
        # a garbled line may keep the driver from ever opening: then the state, failures
        # and error text are what shows (the failed instance's counters died with it)
        if state and link.get("failures"):
            return f"{state}, failures={link['failures']}"
        return ""
    if f.name == "unplug" or (f.name == "silent" and f.value == "always"):
        parts = [state] if state else []
        if link.get("disconnects") or link.get("timeouts") or link.get("failures"):
            parts.append(f"disconnects={link.get('disconnects', 0)}")
        return ", ".join(parts)
    if f.name == "silent":
        if state:
            return state
        stalled = link.get("stalled", 0)
        return f"{device} stalled={stalled}" if stalled else ""
    if f.name == "cpu":
        stage = summary.get("stages", {}).get(f.target, {})
        worst = float(stage.get("max_ms", 0.0))
        if worst < 1e3 * f.value * 0.9:
            return ""
        overruns = _counter(obs, summary, "overruns")
        return f"{f.target} stage max {worst:.0f} ms" + (
            f", overruns={overruns}" if overruns else ""
        )
    if f.name == "odom_jump":
        jumps = _counter(obs, summary, "odometry_jumps")
        return f"odometry_jumps={jumps}" if jumps else ""
    if f.name == "kidnap":
        parts = [s for s in ("lost", "stale") if s in obs.summaries]
        resets = summary.get("decisions", {}).get("reset", 0)
        if resets:
            parts.append(f"resets={resets}")
        poor = _counter(obs, summary, "poor_fits")
        if poor:
            parts.append(f"poor_fits={poor}")
        recoveries = _counter(obs, summary, "recoveries")
        if recoveries:
            parts.append(f"recoveries={recoveries}")
        return "status " + ", ".join(parts) if parts else ""
    if f.name == "nan_depth":
        names = ("depth_holes", "depth_fallbacks", "pnp_fallbacks")
        hits = {k: _counter(obs, summary, k) for k in names}
        return " ".join(f"{k}={v}" for k, v in hits.items() if v)
    return ""


def run_matrix(
    cfg: Config,
    cases: Sequence[tuple[str, str]],
    *,
    world: Any = None,
    seed: int = 1,
    duration_s: float = 40.0,
    wire_duration_s: float = 20.0,
    bound_m: float = 0.5,
    progress: Callable[[CaseResult], None] | None = None,
    jobs: int = 1,
) -> list[CaseResult]:
    """Every (spec, camera) case, one run each, on ``jobs`` processes (:mod:`.parallel`),
    in the order of ``cases``; wire cases run ``wire_duration_s``. ``progress`` sees each
    result as it finishes. ``jobs`` changes only what measures the host (:data:`TIMINGS`)."""
    from edgeloc.evaluation.parallel import run_cases

    def job(spec: str, camera: str) -> _Job:
        duration = case_duration(faultspec.parse(spec), duration_s, wire_duration_s)
        return _Job(cfg, spec, camera, world, seed, duration, bound_m)

    return run_cases(_run_job, [job(s, c) for s, c in cases], jobs, progress)


#: The CaseResult fields that measure the host (wall time, tick times), not the loop.
TIMINGS = ("wall_s", "max_tick_ms", "max_wall_tick_ms")


@dataclass(frozen=True)
class _Job:
    """One case of :func:`run_matrix`, as a worker process receives it."""

    cfg: Config
    spec: str
    camera: str
    world: Any
    seed: int
    duration_s: float
    bound_m: float


def _run_job(job: _Job) -> CaseResult:
    return run_case(
        job.cfg,
        job.spec,
        world=job.world,
        options=SimOptions(seed=job.seed, camera=job.camera),
        duration_s=job.duration_s,
        bound_m=job.bound_m,
    )


#: a replugged device needs this long to be back (a SICK's baud scan takes seconds)
REPLUG_RECOVERY_S = 8.0


def case_duration(plan: faultspec.FaultPlan, duration_s: float, wire_duration_s: float) -> float:
    """How long a case runs: ``wire_duration_s`` on the (real-time) serial wire, but long
    enough for every unplugging to happen once and the device to come back."""
    if not plan.needs_wire:
        return duration_s
    replug = [
        f.value[0] + f.value[1] + REPLUG_RECOVERY_S for f in plan.faults if f.name == "unplug"
    ]
    return max([wire_duration_s, *replug])


def quick_cases() -> list[tuple[str, str]]:
    """The matrix with the slow wire cases cut to three (for ``--quick``)."""
    return [(s, c) for s, c in MATRIX if not faultspec.parse(s).needs_wire or s in QUICK_WIRE]


HEADER = ("fault", "ok", "max err", "degraded", "recovery", "max tick", "held", "status shows")


def table_rows(results: Sequence[CaseResult]) -> list[tuple[str, ...]]:
    rows = []
    for r in results:
        if r.recovery_s is None:
            recovery = "on"
        elif not math.isfinite(r.recovery_s):
            recovery = "never"
        else:
            recovery = f"{r.recovery_s:.1f} s"
        blocked = f" ({r.blocked_ticks} >1 tick)" if r.blocked_ticks else ""
        if r.overload:  # overruns by construction: reported, and no lag accumulated?
            blocked = (
                f" (overload: {r.overran_ticks} overran, {r.overruns_reported} reported,"
                f" lag <= {r.max_lag_ms:.0f} ms)"
            )
        stale = f" ({r.stale_s:.1f} s stale)" if r.stale_s else ""
        rows.append(
            (
                r.spec + (" [wire]" if r.wire else ""),
                "ok" if r.ok else "FAIL" + ("" if r.survived else f" (died: {r.error})"),
                f"{r.max_error_m * 100:.0f} cm",
                f"{r.degraded_s:.1f} s",
                recovery,
                f"{r.max_tick_ms:.0f} ms{blocked}",
                ("yes" if r.held_when_stale else "NO") + stale,
                r.evidence or "NOTHING",
            )
        )
    return rows


def format_table(results: Sequence[CaseResult]) -> str:
    """A Markdown table of the results."""
    rows = [HEADER, *table_rows(results)]
    lines = ["| " + " | ".join(HEADER) + " |", "|" + "---|" * len(HEADER)]
    lines += ["| " + " | ".join(r) + " |" for r in rows[1:]]
    return "\n".join(lines)


# --------------------------------------------------------------------------- soak

#: the soak's rotating faults (scenario faults only: the soak runs in accelerated time)
SOAK_FAULTS = (
    "silent:sick=20s@{t}",
    "odom_jump@{t}",
    "silent:urg=20s@{t}",
    "camera_stall=30s@{t}",
    "silent:sick=5s@{t},silent:urg=5s@{t}",
    "silent:odometry=5s@{t}",
    "odom_jump=-0.3;0.2;-10@{t}",
)


def soak_spec(hours: float, every_s: float = 180.0) -> str:
    """A fault every ``every_s`` simulated seconds, rotating through :data:`SOAK_FAULTS`,
    plus depth losing 30 % from the middle of the run on."""
    total = hours * 3600.0
    items = [
        SOAK_FAULTS[i % len(SOAK_FAULTS)].format(t=f"{t:.0f}")
        for i, t in enumerate(_times(every_s, total - every_s, every_s))
    ]
    items.append(f"nan_depth=0.3@{total / 2:.0f}")
    return ",".join(items)


def _times(start: float, stop: float, step: float) -> list[float]:
    out, t = [], start
    while t <= stop:
        out.append(t)
        t += step
    return out


def process_resources() -> dict[str, int]:
    """Resident memory (kB), open file descriptors and threads of this process (Linux)."""
    import os
    import threading

    status: dict[str, str] = {}
    try:
        with open("/proc/self/status") as fh:
            for line in fh:
                name, _, value = line.partition(":")
                status[name] = value.strip()
        fds = len(os.listdir("/proc/self/fd"))
    except OSError:  # not Linux: fall back to what resource offers
        import resource

        return {
            "rss_kb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss,
            "fds": -1,
            "threads": threading.active_count(),
        }
    return {
        "rss_kb": int(status.get("VmRSS", "0 kB").split()[0]),
        "fds": fds,
        "threads": int(status.get("Threads", "0")),
    }


@dataclass
class SoakReport:
    hours: float
    spec: str
    sim_s: float = 0.0
    wall_s: float = 0.0
    cpu_s: float = 0.0
    laps: list[dict[str, Any]] = field(default_factory=list)
    # before building the run, after it, after each lap, at the end
    resources: list[dict[str, Any]] = field(default_factory=list)
    loop: dict[str, Any] = field(default_factory=dict)
    survived: bool = True
    error: str = ""
    max_tick_ms: float = 0.0
    stale_unheld: int = 0
    rss_growth_kb_per_h: float = math.nan
    kill_test: dict[str, Any] = field(default_factory=dict)

    def to_json(self) -> dict[str, Any]:
        return dict(self.__dict__)


def soak(
    cfg: Config,
    hours: float = 2.0,
    *,
    seed: int = 1,
    every_s: float = 180.0,
    world: Any = None,
    progress: Callable[[dict[str, Any]], None] | None = None,
) -> SoakReport:
    """Drive laps of the route for ``hours`` simulated hours with faults every ``every_s``;
    per lap: error statistics at the stops and the process's resources."""
    import numpy as np

    total = hours * 3600.0
    spec = soak_spec(hours, every_s)
    report = SoakReport(hours, spec)
    report.resources.append({"t": 0.0, "before_build": True, **process_resources()})
    # Enough laps for any route (a lap takes more than 10 s); the follower holds every
    # target of every lap, so not absurdly many.
    laps = int(total / 10.0) + 1
    opts, schedule, _ = faultspec.prepare(
        spec, SimOptions(seed=seed, laps=laps, camera="landmarks", max_time_s=total)
    )
    wall0, cpu0 = time.monotonic(), time.process_time()
    run = build(cfg, opts, world)
    schedule(run.scenario)
    sc = run.scenario
    report.resources.append({"t": 0.0, **process_resources()})
    lap_errors: list[float] = []
    seen, lap = 0, 0
    try:
        while sc.now < total:
            t0 = time.perf_counter()
            record = run.loop.tick()
            if sc.now >= 3.0:
                report.max_tick_ms = max(report.max_tick_ms, 1e3 * (time.perf_counter() - t0))
            if record["status"].startswith("stale") and not run.loop.base_control.held:
                report.stale_unheld += 1
            while seen < len(sc.stops):
                stop = sc.stops[seen]
                seen += 1
                if stop.lap != lap:
                    _close_lap(report, lap, lap_errors, sc.now, progress)
                    lap, lap_errors = stop.lap, []
                est = record["pose"]
                dx, dy = est[0] - stop.true_pose[0], est[1] - stop.true_pose[1]
                lap_errors.append(math.hypot(dx, dy))
            run.loop.rate.wait()
    except Exception as exc:
        report.survived, report.error = False, f"{type(exc).__name__}: {exc}"
    finally:
        report.loop = run.loop.summary()
        run.loop.close()
    if lap_errors:
        _close_lap(report, lap, lap_errors, sc.now, progress)
    report.sim_s = round(sc.now, 1)
    report.wall_s = round(time.monotonic() - wall0, 1)
    report.cpu_s = round(time.process_time() - cpu0, 1)
    means = np.array([lp["mean_m"] for lp in report.laps])
    report.loop["lap_mean_sd_m"] = float(means.std()) if means.size else math.nan
    report.resources.append({"t": report.sim_s, "end": True, **process_resources()})
    report.rss_growth_kb_per_h = _rss_slope(report.resources)
    return report


def _rss_slope(resources: Sequence[dict[str, Any]]) -> float:
    """Least-squares RSS growth (kB per simulated hour) from the second lap on (the first
    lap still loads code and fills caches)."""
    import numpy as np

    laps = [r for r in resources if not r.get("before_build") and r["t"] > 0][1:]
    if len(laps) < 3:
        return math.nan
    t = np.array([r["t"] for r in laps]) / 3600.0
    rss = np.array([r["rss_kb"] for r in laps], dtype=float)
    return float(np.polyfit(t, rss, 1)[0])


def _close_lap(
    report: SoakReport,
    lap: int,
    errors: list[float],
    now: float,
    progress: Callable[[dict[str, Any]], None] | None,
) -> None:
    import numpy as np

    e = np.array(errors)
    entry = {
        "lap": lap,
        "t": round(now, 1),
        "stops": int(e.size),
        "mean_m": round(float(e.mean()), 4),
        "max_m": round(float(e.max()), 4),
    }
    report.laps.append(entry)
    report.resources.append({"t": round(now, 1), **process_resources()})
    if progress is not None:
        progress({**entry, **report.resources[-1]})


# --------------------------------------------------------------------------- kill -9

_WRITER = """
import sys
import numpy as np
from edgeloc.runtime.pose_store import PoseStore
store = PoseStore(sys.argv[1], "soak", min_interval_s=0.0)
cov = np.diag([0.01, 0.01, 0.001])
i = 0
print("ready", flush=True)
while True:
    i += 1
    store.save((i * 1e-3, -i * 1e-3, 0.1), cov, float(i))
"""


def kill_test(directory: str, kills: int = 10, seed: int = 1) -> dict[str, Any]:
    """Start a child that saves the pose file as fast as it can, SIGKILL it at a random
    moment (seeded), and check the file: it must exist and parse, every time."""
    import os
    import signal
    import subprocess
    import sys

    import numpy as np

    from edgeloc.runtime import pose_store

    rng = np.random.default_rng(seed)
    path = os.path.join(directory, pose_store.FILE_NAME)
    results = []
    for _ in range(kills):
        delay = float(rng.uniform(0.05, 0.5))
        child = subprocess.Popen(
            [sys.executable, "-c", _WRITER, directory], stdout=subprocess.PIPE, text=True
        )
        assert child.stdout is not None
        child.stdout.readline()  # imports done: now it is writing
        time.sleep(delay)
        child.send_signal(signal.SIGKILL)
        child.wait()
        child.stdout.close()
        try:
            with open(path) as fh:
                saved = pose_store.parse(fh.read())
            results.append({"delay_s": round(delay, 3), "intact": True, "x": saved.x})
        except (OSError, ValueError) as exc:
            results.append({"delay_s": round(delay, 3), "intact": False, "error": str(exc)})
    return {
        "kills": kills,
        "intact": sum(r["intact"] for r in results),
        "runs": results,
    }
