"""Filter consistency on simulated runs: NEES of the reported covariance against the truth.

Per tick ``e = truth - estimate`` (yaw wrapped) and ``NEES = eᵀ P⁻¹ e`` with the 3x3
covariance the loop reports; a consistent filter keeps it inside the two-sided 95 % band of
χ²(3) on 95 % of ticks. The same along and across the robot's heading (1-D NEES of the
position error projected on that axis, χ²(1) band) shows which direction the filter is
overconfident in: along a plain corridor it is the along-track one. :func:`nees`,
:func:`axis_nees` and :func:`summarise` are pure; :func:`run_with_consistency` drives a
simulator run (as :func:`~edgeloc.evaluation.simjob.run_sim`) and samples every tick.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

Array = NDArray[np.float64]

# Two-sided 95 % bands: the 2.5 % and 97.5 % quantiles of chi-square with 3 and 1 dof.
BAND_3 = (0.216, 9.348)
BAND_1 = (0.00098, 5.024)
_JITTER = 1e-12  # keeps a collapsed (singular) covariance invertible: its NEES stays huge


def pose_errors(truth: ArrayLike, estimate: ArrayLike) -> Array:
    """``truth - estimate`` per row of ``(N, 3)`` poses, yaw wrapped to [-pi, pi)."""
    t = np.atleast_2d(np.asarray(truth, dtype=np.float64))
    e = t - np.atleast_2d(np.asarray(estimate, dtype=np.float64))
    e[:, 2] = (e[:, 2] + math.pi) % (2.0 * math.pi) - math.pi
    return e


def nees(errors: ArrayLike, covariances: ArrayLike) -> Array:
    """``eᵀ P⁻¹ e`` per row: errors ``(N, 3)``, covariances ``(N, 3, 3)``."""
    e = np.atleast_2d(np.asarray(errors, dtype=np.float64))
    p = np.asarray(covariances, dtype=np.float64).reshape(-1, 3, 3) + _JITTER * np.eye(3)
    x = np.linalg.solve(p, e[:, :, None])[:, :, 0]
    return np.einsum("ni,ni->n", e, x)


def axis_nees(errors: ArrayLike, covariances: ArrayLike, heading: ArrayLike) -> tuple[Array, Array]:
    """1-D NEES of the position error along and across ``heading`` (rad), per row."""
    e = np.atleast_2d(np.asarray(errors, dtype=np.float64))
    p = np.asarray(covariances, dtype=np.float64).reshape(-1, 3, 3)
    h = np.asarray(heading, dtype=np.float64).reshape(-1)
    c, s = np.cos(h), np.sin(h)
    out = []
    for ux, uy in ((c, s), (-s, c)):
        err = ux * e[:, 0] + uy * e[:, 1]
        var = ux * ux * p[:, 0, 0] + 2.0 * ux * uy * p[:, 0, 1] + uy * uy * p[:, 1, 1]
        out.append(err * err / (var + _JITTER))
    return out[0], out[1]


def share_in_band(values: ArrayLike, band: tuple[float, float]) -> float:
    """Share of ``values`` within ``[band[0], band[1]]`` (NaN for none)."""
    v = np.asarray(values, dtype=np.float64)
    if v.size == 0:
        return math.nan
    return float(np.mean((v >= band[0]) & (v <= band[1])))


@dataclass
class ConsistencySamples:
    """Truth, estimate and reported covariance at every sampled tick."""

    truth: list[tuple[float, float, float]] = field(default_factory=list)
    estimate: list[tuple[float, float, float]] = field(default_factory=list)
    covariance: list[list[list[float]]] = field(default_factory=list)

    def add(self, truth: ArrayLike, estimate: ArrayLike, covariance: ArrayLike) -> None:
        t, e = np.asarray(truth, dtype=float), np.asarray(estimate, dtype=float)
        self.truth.append((float(t[0]), float(t[1]), float(t[2])))
        self.estimate.append((float(e[0]), float(e[1]), float(e[2])))
        self.covariance.append(np.asarray(covariance, dtype=float).tolist())


def summarise(samples: ConsistencySamples) -> dict[str, Any]:
    """Shares of ticks in band (3-D, along, across), how often the filter is overconfident
    (NEES above the band), the median NEES and the position error over the ticks (mean,
    max); JSON-ready."""
    n = len(samples.truth)
    if n == 0:
        return {"ticks": 0}
    truth = np.asarray(samples.truth)
    est = np.asarray(samples.estimate)
    cov = np.asarray(samples.covariance)
    e = pose_errors(truth, est)
    full = nees(e, cov)
    along, across = axis_nees(e, cov, est[:, 2])
    track = np.hypot(e[:, 0], e[:, 1])  # the position error at every sampled tick
    return {
        "ticks": n,
        "in_band": round(share_in_band(full, BAND_3), 4),
        "in_band_along": round(share_in_band(along, BAND_1), 4),
        "in_band_across": round(share_in_band(across, BAND_1), 4),
        "above_band": round(float(np.mean(full > BAND_3[1])), 4),
        "above_band_along": round(float(np.mean(along > BAND_1[1])), 4),
        "median_nees": round(float(np.median(full)), 3),
        "median_nees_along": round(float(np.median(along)), 3),
        "median_nees_across": round(float(np.median(across)), 3),
        # driving included (the stops are taken standing still)
        "track_mean_m": round(float(track.mean()), 4),
        "track_max_m": round(float(track.max()), 4),
    }


def merge(summaries: list[dict[str, Any]]) -> dict[str, Any]:
    """Tick-weighted means of several runs' :func:`summarise` shares (medians: the worst)."""
    runs = [s for s in summaries if s.get("ticks")]
    if not runs:
        return {"ticks": 0}
    ticks = sum(s["ticks"] for s in runs)
    out: dict[str, Any] = {"ticks": ticks}
    for k in runs[0]:
        if k == "ticks":
            continue
        if k.startswith("median") or k.endswith("_max_m"):
            out[k] = max(s.get(k, math.nan) for s in runs)
        else:
            out[k] = round(sum(s.get(k, math.nan) * s["ticks"] for s in runs) / ticks, 4)
    out["worst_in_band"] = min(s["in_band"] for s in runs)
    return out


def run_with_consistency(cfg: Any, options: Any, every_s: float = 0.0) -> tuple[Any, dict]:
    """:func:`~edgeloc.evaluation.simjob.run_sim` without pacing or hooks, plus the
    consistency of every tick (or one per ``every_s`` of simulated time) while localized.

    Returns the :class:`~edgeloc.evaluation.simjob.SimReport` and :func:`summarise`'s dict.
    """
    import time

    from edgeloc.evaluation.simjob import SimReport, _stop_error, build

    run = build(cfg, options)
    report = SimReport(options)
    samples = ConsistencySamples()
    cpu0, wall0 = time.process_time(), time.monotonic()
    sc = run.scenario
    seen_stops = 0
    last_sample = -math.inf
    try:
        while sc.now < options.max_time_s:
            record = run.loop.tick()
            if record["localized"] and sc.now - last_sample >= every_s:
                samples.add(sc.true_pose, record["pose"], record["cov"])
                last_sample = sc.now
            while seen_stops < len(sc.stops):
                report.stops.append(_stop_error(sc.stops[seen_stops], record["pose"]))
                seen_stops += 1
            if sc.route_done:
                report.finished = True
                break
            run.loop.rate.wait()
    finally:
        report.sim_time_s = sc.now
        report.wall_s = time.monotonic() - wall0
        report.cpu_s = time.process_time() - cpu0
        report.loop = run.loop.summary()
        run.loop.close()
    return report, summarise(samples)
