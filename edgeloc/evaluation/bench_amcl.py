"""AMCL update benchmark: CPU per filter update on a synthetic floor.

:func:`run_benchmark` tracks a path with a fixed particle count (500) and two lasers on a
synthetic floor and returns a :class:`BenchResult`: milliseconds of CPU (the injectable clock,
process time by default) per :meth:`~edgeloc.core.amcl.Amcl.update`, and the count KLD-sampling
settles at. :func:`scaling` repeats that over particle counts and beams per laser (ns per
particle-beam), and :func:`nav2_baseline` times Nav2's own filter through the PyPI ``amcl``
binding (the ``bench`` extra) on the same floor, where it is installed. No side effects
beyond reading the clock; ``edgeloc bench`` calls them. The setting: docs/localization.md
§Benchmark setting.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from edgeloc.core.amcl import Amcl, AmclSettings
from edgeloc.core.geometry import se2_compose
from edgeloc.core.map import FREE, OCCUPIED, OccupancyMap
from edgeloc.core.sensor_model import RangeScan


@dataclass(frozen=True)
class BenchResult:
    particles: int
    lasers: int
    beams_per_laser: int
    updates: int
    ms_per_update: float
    particles_after_convergence: int

    def as_dict(self) -> dict[str, float | int]:
        return dict(self.__dict__)


def bench_map(resolution: float = 0.05) -> OccupancyMap:
    """20 m × 14 m: outer walls, a central block, a few stubs."""
    h, w = round(14 / resolution), round(20 / resolution)
    occ = np.full((h, w), FREE, dtype=np.int8)
    occ[[0, -1], :] = OCCUPIED
    occ[:, [0, -1]] = OCCUPIED

    def box(x0: float, y0: float, x1: float, y1: float) -> None:
        occ[
            round(y0 / resolution) : round(y1 / resolution),
            round(x0 / resolution) : round(x1 / resolution),
        ] = OCCUPIED

    box(3, 3, 17, 11)
    box(0, 6.5, 1.2, 7)
    box(8, 12.5, 8.5, 14)
    box(14, 0, 14.3, 1)
    return OccupancyMap(occ, resolution)


def _scans(grid: OccupancyMap, pose: np.ndarray) -> list[RangeScan]:
    out = []
    for mount, fov, beams, rmax in (
        ((0.25, 0.0, 0.0), math.pi, 181, 30.0),
        ((-0.25, 0.0, math.pi), math.radians(240), 682, 5.6),
    ):
        laser = se2_compose(pose, np.asarray(mount))
        inc = fov / (beams - 1)
        angles = -fov / 2 + inc * np.arange(beams)
        out.append(RangeScan(grid.cast_rays(laser, angles, rmax), -fov / 2, inc, rmax, mount))
    return out


def _path(n: int, step: float) -> np.ndarray:
    """Poses out and back along the southern corridor (y = 1.5 m), ``step`` apart."""
    xs = 1.5 + step * np.arange(n)
    out = np.column_stack([xs, np.full(n, 1.5), np.zeros(n)])
    back = out[::-1].copy()
    back[:, 2] = math.pi
    return np.concatenate([out, back])


def _track(amcl: Amcl, poses: np.ndarray, scans: list[list[RangeScan]], updates: int) -> None:
    for i in range(updates):
        k = i % len(poses)
        amcl.update(poses[k], scans[k])


def run_benchmark(
    particles: int = 500,
    updates: int = 200,
    seed: int = 0,
    clock: Callable[[], float] | None = None,
) -> BenchResult:
    """Time ``updates`` filter updates at a fixed ``particles`` count; also report the
    count KLD-sampling settles at when converged (min_particles 100, max_particles 2000).

    The odometry is exact here (this measures cost, not accuracy).
    """
    import time

    clock = clock or time.process_time
    grid, poses, scans = _floor()
    params = AmclSettings(min_particles=particles, max_particles=particles, laser_max_beams=60)
    amcl = Amcl(grid, params, np.random.default_rng(seed))
    amcl.reset(poses[0], np.diag([0.01, 0.01, 0.002]))
    _track(amcl, poses, scans, 5)  # warm-up: builds the likelihood tables
    start = clock()
    _track(amcl, poses[5:], scans[5:], updates)
    elapsed = clock() - start

    kld_params = replace(params, min_particles=100, max_particles=2000)
    converged = Amcl(grid, kld_params, np.random.default_rng(seed))
    converged.reset(poses[0], np.diag([0.04, 0.04, 0.01]))
    _track(converged, poses, scans, 30)
    return BenchResult(
        particles=particles,
        lasers=len(scans[0]),
        beams_per_laser=params.laser_max_beams,
        updates=updates,
        ms_per_update=1000.0 * elapsed / updates,
        particles_after_convergence=int(converged.particles.shape[0]),
    )


SCALING_PARTICLES = (500, 1000, 2000, 5000, 10000)
SCALING_BEAMS = (30, 60, 120)


@functools.lru_cache(maxsize=1)
def _floor() -> tuple[OccupancyMap, np.ndarray, list[list[RangeScan]]]:
    """The bench's floor, path and scans (ray-cast once: the costly part of a setup)."""
    grid = bench_map()
    poses = _path(40, 0.3)
    return grid, poses, [_scans(grid, p) for p in poses]


def _per_update(
    particles: int, beams: int, clock: Callable[[], float], budget_s: float, seed: int = 0
) -> tuple[float, float, int]:
    """CPU seconds per update, beams scored per update (both lasers, valid beams) and
    updates timed, updating for about ``budget_s`` of CPU (5 to 200 updates)."""
    grid, poses, scans = _floor()
    params = AmclSettings(min_particles=particles, max_particles=particles, laser_max_beams=beams)
    amcl = Amcl(grid, params, np.random.default_rng(seed))
    amcl.reset(poses[0], np.diag([0.01, 0.01, 0.002]))
    _track(amcl, poses, scans, 5)  # warm-up: builds the likelihood tables
    used, done, elapsed, goal = 0, 0, 0.0, 5
    while done < goal:
        k = 5 + done % (len(poses) - 5)
        t0 = clock()
        amcl.update(poses[k], scans[k])
        elapsed += clock() - t0
        used += sum(len(ends) for _, ends in amcl._prepared)
        done += 1
        if done == 3:  # the first three say how many fit the budget
            goal = max(5, min(200, int(budget_s / max(elapsed / 3, 1e-6))))
    return elapsed / done, used / done, done


def scaling(
    particles: tuple[int, ...] = SCALING_PARTICLES,
    beams: tuple[int, ...] = SCALING_BEAMS,
    clock: Callable[[], float] | None = None,
    budget_s: float = 0.3,
    baseline: bool = True,
) -> list[dict[str, float]]:
    """One row per particle count × beams per laser: ms per update and ns per
    particle-beam (CPU per update / (particles × beams scored)), with
    :func:`nav2_baseline` beside them where the binding is installed."""
    import time

    clock = clock or time.process_time
    rows = []
    for n in particles:
        for b in beams:
            per_update, used, updates = _per_update(n, b, clock, budget_s)
            row: dict[str, float] = {
                "particles": n,
                "beams_per_laser": b,
                "beams_scored": round(used, 1),
                "updates": updates,
                "ms_per_update": 1000.0 * per_update,
                "ns_per_particle_beam": 1e9 * per_update / (n * used),
            }
            if baseline:
                nav2 = nav2_baseline(n, b, clock=clock, budget_s=budget_s)
                if nav2.get("available"):
                    row["nav2_ms_per_update"] = nav2["ms_per_update"]
                    row["nav2_ns_per_particle_beam"] = nav2["ns_per_particle_beam"]
            rows.append(row)
    return rows


def nav2_baseline(
    particles: int = 500,
    beams: int = 60,
    clock: Callable[[], float] | None = None,
    budget_s: float = 0.5,
) -> dict[str, Any]:
    """Nav2's AMCL (its C particle filter, through the PyPI ``amcl`` binding, the ``bench``
    extra) on the bench's floor and path: ms per update and ns per particle-beam.

    The binding exposes only Nav2's *beam* model (a ray cast per particle and beam, not the
    likelihood field edgeloc uses), one laser (the SICK, at its mount), and runs the motion
    update, the sensor update and the resampling on every call (no update_min_d). So this
    is the cost of Nav2's own filter code in that configuration, not a like-for-like model.
    ``{"available": False, "reason": ...}`` where the binding is not installed."""
    import time

    try:
        import amcl as nav2  # the PyPI binding of Nav2's nav2_amcl
    except ImportError as exc:
        return {"available": False, "reason": f"amcl binding not installed ({exc})"}
    from edgeloc.core.map import FREE

    clock = clock or time.process_time
    grid, poses, floor_scans = _floor()
    occ = np.where(grid.occupancy == OCCUPIED, 100, np.where(grid.occupancy == FREE, 0, -1))
    ox, oy, _ = grid.origin
    nav_grid = nav2.create_occupancy_grid_from_list(occ.tolist(), grid.resolution, ox, oy)
    motion = nav2.MotionParameters(0.2, 0.2, 0.2, 0.02, 0.0)
    # z_hit, z_short, z_max, z_rand, sigma_hit, lambda_short, chi_outlier, max_beams
    laser = nav2.LaserParameters(0.5, 0.05, 0.05, 0.5, 0.2, 0.1, 0.05, beams)
    filt = nav2.AMCL(particles, particles, 0.0, 0.1, motion, laser, "differential")
    filt.set_map(nav_grid)
    sick = [pair[0] for pair in floor_scans]
    filt.set_laser_pose(nav2.Vector3D(*sick[0].mount))
    filt.set_initial_pose(
        nav2.Vector3D(*poses[0]), nav2.create_diagonal_covariance(0.01, 0.01, 0.002)
    )
    # NaN (no return) as range_max, as a driver reports it to Nav2
    scans = [
        nav2.create_laser_scan_from_list(
            [
                [float(r) if math.isfinite(r) else s.range_max, float(a)]
                for r, a in zip(s.ranges, s.angles(), strict=True)
            ],
            s.range_max,
        )
        for s in sick
    ]
    odom = [nav2.Vector3D(*p) for p in poses]
    for k in range(5):
        filt.update(scans[k], odom[k])
    done, elapsed, goal = 0, 0.0, 3
    while done < goal:  # as _per_update: about budget_s of CPU, 3 to 200 updates
        k = 5 + done % (len(poses) - 5)
        t0 = clock()
        filt.update(scans[k], odom[k])
        elapsed += clock() - t0
        done += 1
        if done == 2:
            goal = max(3, min(200, int(budget_s / max(elapsed / 2, 1e-6))))
    per_update = elapsed / done
    used = min(beams, len(sick[0].ranges))
    return {
        "available": True,
        "model": "beam (ray casting), one laser",
        "particles": particles,
        "beams": used,
        "updates": done,
        "ms_per_update": 1000.0 * per_update,
        "ns_per_particle_beam": 1e9 * per_update / (particles * used),
    }
