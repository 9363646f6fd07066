"""The paper's experiment (its §IV) on the simulated robot, plus the paper's own policy.

:func:`run_experiment` drives the world's route once per condition (``amcl``, ``amcl+qr``,
their changed-environment ``*`` variants, the paper's reset policy, the ``particles`` policy)
and run, run ``r`` of every condition with seed ``seed + r``, on ``jobs`` processes
(:mod:`.parallel`: the same document for any ``jobs``, but for the CPU seconds), and returns
the JSON document of ``edgeloc experiment``: statistics over all runs, the worst seed's,
the filter's consistency (NEES, :mod:`.consistency`) and the error at every waypoint stop; an
unknown condition raises :class:`~edgeloc.errors.ConfigError`. :func:`table` formats it.
Conditions: docs/simulator.md §The paper's experiment.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

CONDITIONS: dict[str, tuple[str, bool]] = {
    "amcl": ("off", False),
    "amcl+qr": ("gated", False),
    "amcl*": ("off", True),
    "amcl+qr*": ("gated", True),
    "amcl+qr(paper)": ("paper", False),
    "amcl+qr*(paper)": ("paper", True),
    "amcl+qr(particles)": ("particles", False),
    "amcl+qr*(particles)": ("particles", True),
}

# The paper's Fig. 6 (mean, sigma) and the maxima its text gives, in metres.
PAPER = {
    "amcl": (0.054, 0.028, None),
    "amcl+qr": (0.094, 0.044, None),
    "amcl*": (0.153, 0.135, 0.48),
    "amcl+qr*": (0.099, 0.055, None),
}
# The paper's "AMCL+QR" reset AMCL at every fix: that is our "(paper)" policy rows.
PAPER_ROW_FOR = {
    "amcl": "amcl",
    "amcl*": "amcl*",
    "amcl+qr": "amcl+qr",
    "amcl+qr(paper)": "amcl+qr",
    "amcl+qr*": "amcl+qr*",
    "amcl+qr*(paper)": "amcl+qr*",
    "amcl+qr(particles)": "amcl+qr",
    "amcl+qr*(particles)": "amcl+qr*",
}


@dataclass(frozen=True)
class RunSpec:
    condition: str
    run: int
    seed: int
    world: str | None
    config_path: str | None
    camera: str


RunResult = tuple[str, int, list[tuple[int, float]], dict[str, Any]]


def _run_one(spec: RunSpec) -> RunResult:
    from edgeloc.evaluation.consistency import run_with_consistency
    from edgeloc.evaluation.simjob import SimOptions
    from edgeloc.runtime import config

    cfg = config.load(spec.config_path)
    policy, changed = CONDITIONS[spec.condition]
    report, consistency = run_with_consistency(
        cfg,
        SimOptions(
            fusion=policy,
            changed=changed,
            world=spec.world,
            seed=spec.seed,
            camera=spec.camera,
        ),
    )
    errors = [(s.waypoint, s.error_m) for s in report.stops]
    extra = {
        "finished": report.finished,
        "decisions": report.loop.get("decisions", {}),
        "cpu_s": report.cpu_s,
        "seed": spec.seed,
        "consistency": consistency,
    }
    return spec.condition, spec.run, errors, extra


def run_experiment(
    conditions: Sequence[str],
    runs: int,
    *,
    seed: int = 0,
    world: str | None = None,
    config_path: str | None = None,
    jobs: int = 1,
    camera: str = "landmarks",
    progress: Callable[[str], None] | None = None,
) -> dict[str, Any]:
    """All runs of all ``conditions``; returns the JSON document of ``edgeloc experiment``."""
    unknown = [c for c in conditions if c not in CONDITIONS]
    if unknown:
        from edgeloc.errors import ConfigError

        raise ConfigError(f"unknown condition(s) {unknown}; known: {', '.join(CONDITIONS)}")
    specs = [
        RunSpec(c, r, seed + r, world, config_path, camera) for r in range(runs) for c in conditions
    ]
    from edgeloc.evaluation.parallel import run_cases

    def report(result: RunResult) -> None:
        if progress:
            progress(_describe(result))

    results = run_cases(_run_one, specs, jobs, report)
    per_waypoint: dict[str, list[list[float]]] = {c: [] for c in conditions}
    extras: dict[str, list[dict[str, Any]]] = {c: [] for c in conditions}
    for condition, run, errors, extra in results:
        per_waypoint[condition] += [[run, wp, round(err, 4)] for wp, err in errors]
        extras[condition].append(extra)
    from edgeloc.evaluation.consistency import merge

    return {
        "conditions": {c: _stats([e for _, _, e in per_waypoint[c]]) for c in conditions},
        "worst_seed": {c: worst_seed(per_waypoint[c], seed) for c in conditions},
        "consistency": {c: merge([d["consistency"] for d in extras[c]]) for c in conditions},
        "per_waypoint": per_waypoint,
        "runs": runs,
        "seed": seed,
        "world": world or "default",
        "details": extras,
    }


def worst_seed(rows: Sequence[Sequence[float]], seed: int = 0) -> dict[str, Any]:
    """The worst run of one condition from its ``[run, waypoint, error]`` rows: the highest
    per-run mean (and its seed) and the highest per-run maximum (and its seed)."""
    by_run: dict[int, list[float]] = {}
    for run, _, err in rows:
        by_run.setdefault(int(run), []).append(float(err))
    if not by_run:
        return {"mean_m": math.nan, "mean_seed": None, "max_m": math.nan, "max_seed": None}
    means = {r: float(np.mean(e)) for r, e in by_run.items()}
    maxes = {r: float(np.max(e)) for r, e in by_run.items()}
    worst_mean = max(means, key=lambda r: means[r])
    worst_max = max(maxes, key=lambda r: maxes[r])
    return {
        "mean_m": round(means[worst_mean], 4),
        "mean_seed": seed + worst_mean,
        "max_m": round(maxes[worst_max], 4),
        "max_seed": seed + worst_max,
    }


def _describe(result: RunResult) -> str:
    condition, run, errors, extra = result
    e = np.array([err for _, err in errors])
    mean = f"{e.mean() * 100:.1f} cm" if e.size else "-"
    return (
        f"{condition:>16} run {run}: {len(errors)} stops, mean {mean}, cpu {extra['cpu_s']:.0f} s"
    )


def _stats(errors: Sequence[float]) -> dict[str, Any]:
    e = np.asarray(errors, dtype=np.float64)
    if e.size == 0:
        return {"mean_m": math.nan, "sd_m": math.nan, "max_m": math.nan, "n": 0}
    return {
        "mean_m": round(float(e.mean()), 4),
        "sd_m": round(float(e.std(ddof=1)) if e.size > 1 else 0.0, 4),
        "max_m": round(float(e.max()), 4),
        "n": int(e.size),
    }


def table(result: dict[str, Any]) -> str:
    """The Fig. 6 table (centimetres) with the worst seed, the NEES and the paper's numbers."""
    world = result.get("world", "default")
    worst = result.get("worst_seed", {})
    nees = result.get("consistency", {})
    head = (
        f"{'condition':<19} {'mean':>6} {'sd':>6} {'max':>6} {'n':>4}   "
        f"{'worst seed mean':>15} {'nees ok':>7} {'over':>5} {'along':>6} {'across':>6} "
        f"{'track':>11}"
    )
    head += f"   {'paper mean':>10} {'paper sd':>8} {'paper max':>9}"
    lines = [f"world {world}, {result.get('runs', '?')} seeds from {result.get('seed', 0)}", head]
    for name, s in result["conditions"].items():
        w = worst.get(name)
        worst_text = (
            f"{w['mean_m'] * 100:6.1f} (s{w['mean_seed']})"
            if w and w["mean_seed"] is not None
            else "-"
        )
        c = nees.get(name) or {}
        share = (
            f"{_pct(c.get('in_band'))} {_pct(c.get('above_band'), 5)} "
            f"{_pct(c.get('in_band_along'), 6)} "
            f"{_pct(c.get('in_band_across'), 6)} {_track(c)}"
        )
        line = (
            f"{name:<19} {s['mean_m'] * 100:6.1f} {s['sd_m'] * 100:6.1f} {s['max_m'] * 100:6.1f} "
            f"{s['n']:>4}   {worst_text:>15} {share}"
        )
        paper = PAPER.get(PAPER_ROW_FOR.get(name, ""))
        line += "   " + (
            f"{paper[0] * 100:10.1f} {paper[1] * 100:8.1f} "
            + (f"{paper[2] * 100:9.1f}" if paper[2] is not None else f"{'-':>9}")
            if paper
            else f"{'-':>10} {'-':>8} {'-':>9}"
        )
        lines.append(line)
    lines.append(
        "all in cm; max is the worst seed's max; worst seed mean: the highest per-seed mean "
        "(its seed); nees ok / along / across: share of ticks whose NEES lies in the 95 % "
        "band of chi2(3) / chi2(1) along and across the heading; over: share above the "
        "band (the filter claims more certainty than it has); track: the position error "
        "at every tick while localized, driving included, mean/max (the stops are still)"
    )
    lines.append(
        "the paper's numbers (its building; its AMCL+QR is its reset-at-every-fix policy) "
        "stand beside both our gated rows and the paper-policy rows"
    )
    return "\n".join(lines)


def _track(c: dict[str, Any]) -> str:
    mean, top = c.get("track_mean_m"), c.get("track_max_m")
    if mean is None or top is None or math.isnan(mean):
        return f"{'-':>11}"
    return f"{f'{mean * 100:.1f}/{top * 100:.1f}':>11}"


def _pct(share: float | None, width: int = 7) -> str:
    if share is None or (isinstance(share, float) and math.isnan(share)):
        return f"{'-':>{width}}"
    return f"{share * 100:{width - 1}.0f}%"
