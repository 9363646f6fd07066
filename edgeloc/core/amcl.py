"""Adaptive Monte Carlo localization on a 2-D occupancy map, vectorised over particles.

:class:`Amcl` is the filter. :meth:`Amcl.update` takes the odometry pose and the latest scans
of every laser and, once the robot has moved ``update_min_d`` or turned ``update_min_a`` (or
an update is forced), predicts, weighs, resamples when the effective sample size has fallen
(KLD count; augmented-MCL recovery particles only while the kidnap test of
:mod:`~edgeloc.core.kidnap` says the scans see through mapped walls, so a rearranged room
starts none) and estimates the pose and covariance from the heaviest particle cluster;
:meth:`Amcl.pose_at` carries the estimate forward with odometry. Along a direction the
scans do not constrain (a plain corridor, :mod:`~edgeloc.core.aperture`) the scans do not
weigh the particles, so the cloud keeps the spread odometry gives it there.
Randomness comes only from the injected Generator. Design notes: docs/localization.md §AMCL.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from edgeloc.core import aperture, kidnap, kld, resample
from edgeloc.core.geometry import TWO_PI, angle_diff, se2_between, se2_compose, wrap_angle
from edgeloc.core.map import OccupancyMap
from edgeloc.core.motion_model import sample_motion
from edgeloc.core.sensor_model import BeamSkip, LikelihoodField, RangeScan, beam_endpoints
from edgeloc.schema import Invalid, key, section

Array = NDArray[np.float64]

CONVERGED_M = 0.5  # Nav2 pf dist_threshold: the cloud counts as converged within this
CONVERGED_SHARE = 0.95  # … when this share of the weight lies so close
#: while the kidnap test says lost, at least this share of each resampling is recovery
#: particles: a wrong place can fit well enough to stop augmented MCL's injection
LOST_RANDOM_SHARE = 0.1
#: … and it stays lost until the see-through share falls below this share of the threshold
LOST_EXIT_SHARE = 0.5


@section("amcl", "Adaptive Monte Carlo localization (names and meanings follow Nav2 nav2_amcl)")
@dataclass(frozen=True)
class AmclSettings:
    min_particles: int = key(500, "fewest particles KLD-sampling keeps", minimum=1)
    max_particles: int = key(2000, "most particles (also the global-localization count)", minimum=1)
    kld_err: float = key(
        0.05,
        "KLD-sampling: bound on the distance to the true posterior (Nav2 pf_err)",
        minimum=1e-6,
    )
    kld_z: float = key(
        0.99, "KLD-sampling: confidence of that bound (Nav2 pf_z)", minimum=0.5, maximum=0.999999
    )
    kld_bin_xy: float = key(0.5, "KLD histogram bin size in x and y", unit="m", minimum=0.01)
    kld_bin_yaw: float = key(10.0, "KLD histogram bin size in yaw", unit="deg", minimum=0.1)
    update_min_d: float = key(
        0.15,
        "translation that triggers a filter update (Nav2: 0.25; shorter keeps the error the "
        "odometry adds between updates small, and updates cost about 1 ms)",
        unit="m",
        minimum=0.0,
    )
    update_min_a: float = key(
        5.0,
        "rotation that triggers a filter update (Nav2: 0.2 rad = 11.5°)",
        unit="deg",
        minimum=0.0,
    )
    resample_interval: int = key(1, "filter updates between resamplings", minimum=1)
    resample_ess_ratio: float = key(
        0.5,
        "resample only when the effective sample size 1/sum(w^2) is below this share of "
        "the particles (1: at every resample_interval, as Nav2): resampling a cloud whose "
        "weights still differ little only loses its spread",
        minimum=0.0,
        maximum=1.0,
    )
    aperture_min_beams: float = key(
        4.0,
        "a direction that fewer than this many beams' worth of surface normals and corners "
        "constrain (along a plain corridor) keeps the mean and spread odometry predicted, "
        "so the cloud neither drifts there nor claims to know it; 0 disables",
        minimum=0.0,
    )
    recovery_alpha_slow: float = key(
        0.001,
        "augmented MCL: rate of the long-term fit average; 0 disables recovery (as Nav2 "
        "and ROS amcl by default). Random particles go in only while the scans also pass "
        "through mapped walls at the estimate (recovery_see_through), which a rearranged "
        "room cannot cause",
        minimum=0.0,
        maximum=1.0,
    )
    recovery_alpha_fast: float = key(
        0.1, "augmented MCL: rate of the short-term fit average", minimum=0.0, maximum=1.0
    )
    recovery_fit_ratio: float = key(
        0.7,
        "inject random particles only when the short-term fit falls below this share of the "
        "long-term fit (1 = Thrun's rule; lower ignores the dips unmapped obstacles cause)",
        minimum=0.01,
        maximum=1.0,
    )
    global_oversample: int = key(
        10,
        "global localization (no start pose): the first cloud is the max_particles poses "
        "that fit the first scans best out of this many times as many free poses (1: "
        "uniform, as Nav2). Freiburg, ACES, CSAIL logs, seeds 1-6: 15 of 18 converge "
        "within 10 m (1: 13; 50: 14; uniform without the kidnap test: 3)",
        minimum=1,
        maximum=500,
    )
    recovery_see_through: float = key(
        0.3,
        "kidnap test: inject recovery particles only while at least this share of the beams "
        "(averaged over recovery_see_through_updates tests) ends beyond a mapped obstacle "
        "at the estimate. Unmapped carts and people only shorten beams; a wrong pose "
        "lengthens them (simulator, both worlds, static or changed: at most 0.25 at the "
        "truth, 0.29 5 cm off, a median 0.44 at a random pose). 0: plain augmented MCL",
        minimum=0.0,
        maximum=1.0,
    )
    recovery_see_through_updates: int = key(
        5, "kidnap test: filter updates the see-through share is averaged over", minimum=1
    )
    recovery_spot_check_every: int = key(
        10,
        "kidnap test: also run it every this many filter updates while the fit looks "
        "normal (a cloud that converged at a wrong place learns its poor fit as normal; "
        "about 0.4 ms a test); 0: only after a fit drop",
        minimum=0,
    )
    recovery_see_through_margin: float = key(
        0.3,
        "kidnap test: a beam sees through a wall when it crosses an obstacle cell more than "
        "this before its end point (slack for the estimate's own error on grazing beams)",
        unit="m",
        minimum=0.0,
    )
    recovery_oversample: int = key(
        10,
        "recovery draws this many uniform free-space poses per injected particle and keeps "
        "the ones the current scans fit best (1: plain uniform injection, as Nav2)",
        minimum=1,
        maximum=100,
    )
    do_beamskip: bool = key(
        True,
        "beam skipping: leave out the beams that too few particles explain, such as those "
        "that hit unmapped obstacles (Nav2 do_beamskip). Simulator's changed world: 13 cm "
        "mean / 1.1 m max error without, 2-3 cm / 9 cm with; Freiburg 079 (3 seeds, with "
        "and without 10 boxes): mean 3.4-3.9 -> 3.1-3.3 cm",
    )
    beam_skip_distance: float = key(
        0.2,
        "beam skipping: a beam agrees with a particle when its end point lies this close "
        "to a mapped obstacle (Nav2: 0.5; that keeps the beams of furniture standing "
        "within 0.5 m of a wall, which still pulled the changed-world estimate 20 cm off)",
        unit="m",
        minimum=0.0,
    )
    beam_skip_threshold: float = key(
        0.3,
        "beam skipping: use a beam only when more than this share of the particles (by "
        "weight) agree with it",
        minimum=0.0,
        maximum=1.0,
    )
    beam_skip_error_threshold: float = key(
        0.9,
        "beam skipping: when at least this share of the beams would be skipped the cloud "
        "is probably in the wrong place: use every beam",
        minimum=0.0,
        maximum=1.0,
    )
    laser_max_beams: int = key(60, "beams used per laser and update (evenly subsampled)", minimum=1)
    laser_z_hit: float = key(0.5, "likelihood field: weight of the Gaussian hit term", minimum=0.0)
    laser_z_rand: float = key(0.5, "likelihood field: weight of the uniform term", minimum=0.0)
    laser_sigma_hit: float = key(
        0.2, "likelihood field: std of the hit term", unit="m", minimum=1e-3
    )
    laser_likelihood_max_dist: float = key(
        2.0, "distance from obstacles beyond which the field is flat", unit="m", minimum=0.01
    )
    laser_max_range: float = key(
        100.0,
        "range used for the uniform term z_rand/range; -1 uses each scan's own maximum",
        unit="m",
        minimum=-1.0,
    )
    alpha1: float = key(0.2, "rotation noise from rotation (odom_alpha1)", minimum=0.0)
    alpha2: float = key(0.2, "rotation noise from translation (odom_alpha2)", minimum=0.0)
    alpha3: float = key(0.2, "translation noise from translation (odom_alpha3)", minimum=0.0)
    alpha4: float = key(
        0.02,
        "translation noise from rotation (odom_alpha4; Nav2: 0.2, which spreads the cloud "
        "by a metre when odometry reports a sideways jump)",
        minimum=0.0,
    )
    initial_pose_sigma: tuple[float, float, float] = key(
        (0.5, 0.5, 15.0), "std of the initial particle cloud: x, y, yaw", unit="m, m, deg"
    )
    cluster_bin: float = key(
        0.5,
        "cell size for grouping particles into clusters for the estimate",
        unit="m",
        minimum=0.01,
    )
    cluster_keep_ratio: float = key(
        0.02,
        "the cluster of the previous estimate stays the answer while it holds at least this "
        "share of the heaviest cluster's weight (0: always the heaviest)",
        minimum=0.0,
        maximum=1.0,
    )
    random_seed: int = key(-1, "seed of the filter's random generator; -1: from the OS", minimum=-1)

    def check(self) -> None:
        if self.min_particles > self.max_particles:
            raise Invalid(
                "min_particles",
                f"{self.min_particles} exceeds max_particles {self.max_particles}",
            )
        if self.laser_z_hit + self.laser_z_rand <= 0:
            raise Invalid("laser_z_hit", "laser_z_hit + laser_z_rand must be positive")
        if self.do_beamskip and self.beam_skip_distance >= self.laser_likelihood_max_dist:
            raise Invalid(
                "beam_skip_distance",
                f"{self.beam_skip_distance} m must be below laser_likelihood_max_dist "
                f"{self.laser_likelihood_max_dist} m (the field is flat beyond it)",
            )
        if self.laser_max_range == 0:
            raise Invalid("laser_max_range", "must be positive or -1")
        if self.recovery_alpha_slow > 0 and self.recovery_alpha_fast <= self.recovery_alpha_slow:
            raise Invalid(
                "recovery_alpha_fast", "must exceed recovery_alpha_slow (the fast average)"
            )

    @property
    def beam_skip(self) -> BeamSkip | None:
        if not self.do_beamskip:
            return None
        return BeamSkip(
            self.beam_skip_distance, self.beam_skip_threshold, self.beam_skip_error_threshold
        )

    @property
    def alphas(self) -> tuple[float, float, float, float]:
        return (self.alpha1, self.alpha2, self.alpha3, self.alpha4)


@dataclass(frozen=True)
class PoseEstimate:
    """The filter's answer: pose, 3x3 covariance, and how much weight backs it."""

    pose: Array
    covariance: Array
    weight: float
    particles: int
    clusters: int


# --------------------------------------------------------------------------- one pose


def _wrap(a: float) -> float:
    return (a + math.pi) % TWO_PI - math.pi


def pose_between(a: Array, b: Array) -> Array:
    """:func:`~edgeloc.core.geometry.se2_between` of two single poses in plain floats (the
    filter calls it every tick; numpy's per-call overhead is most of the work on 3 values)."""
    ax, ay, at = a.tolist()
    bx, by, bt = b.tolist()
    c, s = math.cos(at), math.sin(at)
    ix, iy, it = -c * ax - s * ay, s * ax - c * ay, _wrap(-at)
    c, s = math.cos(it), math.sin(it)
    return np.array([ix + c * bx - s * by, iy + s * bx + c * by, _wrap(it + bt)])


def pose_compose(a: Array, b: Array) -> Array:
    """:func:`~edgeloc.core.geometry.se2_compose` of two single poses in plain floats."""
    ax, ay, at = a.tolist()
    bx, by, bt = b.tolist()
    c, s = math.cos(at), math.sin(at)
    return np.array([ax + c * bx - s * by, ay + s * bx + c * by, _wrap(at + bt)])


# --------------------------------------------------------------------------- clustering


def cluster_labels(xy: Array, cell: float) -> tuple[NDArray[np.int32], int]:
    """Group points into 8-connected clusters of occupied ``cell``-sized grid cells."""
    import cv2

    ij = np.floor(xy / cell).astype(np.int64)
    lo = ij.min(axis=0)
    ij -= lo
    span = ij.max(axis=0) + 1
    if span[0] * span[1] > 4_000_000:  # very spread cloud: cluster on a coarser grid
        return cluster_labels(xy, cell * 4.0)
    img = np.zeros((int(span[1]) + 2, int(span[0]) + 2), dtype=np.uint8)
    img[ij[:, 1] + 1, ij[:, 0] + 1] = 1
    count, labels = cv2.connectedComponents(img, connectivity=8, ltype=cv2.CV_32S)
    return labels[ij[:, 1] + 1, ij[:, 0] + 1] - 1, count - 1


def weighted_covariance(poses: Array, weights: Array, mean: Array) -> Array:
    """Covariance of ``poses`` about ``mean`` with yaw differences wrapped."""
    d = poses - mean
    yaw = d[:, 2]  # angle_diff(poses[:, 2], mean[2]), in place
    yaw += math.pi
    np.remainder(yaw, TWO_PI, out=yaw)
    yaw -= math.pi
    w = weights / weights.sum()
    return (d * w[:, None]).T @ d


def best_cluster_estimate(
    poses: Array,
    weights: Array,
    cell: float,
    prefer: Array | None = None,
    keep_ratio: float = 0.0,
) -> PoseEstimate:
    """Mean and covariance of the heaviest cluster.

    Clusters are connected groups of occupied ``cell × cell`` cells in x, y. Inside the
    winner, the heading is the weighted mode (16 sectors) refined by the circular mean of
    the particles within ±45° of it, so two opposite headings at one place do not average
    to a sideways one.

    With ``prefer`` (the previous estimate), the cluster holding the particle nearest to
    it stays the answer while its mass is at least ``keep_ratio`` of the heaviest one's:
    a short-lived cluster of recovery particles elsewhere does not make the pose jump.
    """
    # Cell bounds from the coordinate bounds (floor is monotonic), column by column:
    # reductions across the short axis of (N, 2) arrays are slow.
    inv = 1.0 / cell
    x, y = poses[:, 0], poses[:, 1]
    lo_x, lo_y = math.floor(float(x.min()) * inv), math.floor(float(y.min()) * inv)
    span_x = math.floor(float(x.max()) * inv) - lo_x
    span_y = math.floor(float(y.max()) * inv) - lo_y
    if span_x <= 1 and span_y <= 1:
        single = True  # within 2 x 2 cells every occupied cell touches every other
    elif span_x <= 2 and span_y <= 2:
        # Within 3 x 3 cells: one cluster if the middle cell is occupied (all touch it).
        mid_x, mid_y = lo_x + (span_x == 2), lo_y + (span_y == 2)
        single = bool(np.any((np.floor(x * inv) == mid_x) & (np.floor(y * inv) == mid_y)))
    else:
        single = False
    if single:
        p, w, share, count = poses, weights, 1.0, 1
    else:
        labels, count = cluster_labels(poses[:, :2], cell)
        mass = np.bincount(labels, weights=weights, minlength=count)
        best = int(np.argmax(mass))
        if prefer is not None and keep_ratio > 0:
            d2 = (poses[:, 0] - prefer[0]) ** 2 + (poses[:, 1] - prefer[1]) ** 2
            own = int(labels[np.argmin(d2)])
            if mass[own] >= keep_ratio * mass[best]:
                best = own
        members = labels == best
        p, w, share = poses[members], weights[members], float(mass[best] / mass.sum())
    total = w.sum()
    wn = w / total if total > 0 else np.full(len(w), 1.0 / len(w))
    c, sn = np.cos(p[:, 2]), np.sin(p[:, 2])
    mc, ms = float(wn @ c), float(wn @ sn)
    if math.hypot(mc, ms) < 0.9:  # headings spread or split: refine around the mode
        sectors = 16
        width = 2 * math.pi / sectors
        sector = ((p[:, 2] + math.pi) * (1.0 / width)).astype(np.int64) % sectors
        peak = np.argmax(np.bincount(sector, weights=wn, minlength=sectors))
        mode = (peak + 0.5) * width - math.pi
        near = np.abs(angle_diff(p[:, 2], mode)) <= math.pi / 4
        p, wn, c, sn = p[near], wn[near], c[near], sn[near]
        wn = wn / wn.sum() if wn.sum() > 0 else np.full(len(wn), 1.0 / len(wn))
        mc, ms = float(wn @ c), float(wn @ sn)
    mean = np.array([wn @ p[:, 0], wn @ p[:, 1], math.atan2(ms, mc)])
    cov = weighted_covariance(p, wn, mean)
    return PoseEstimate(mean, cov, share, int(poses.shape[0]), count)


# --------------------------------------------------------------------------- the filter


def _converged(poses: Array, weights: Array) -> bool:
    x, y, w = poses[:, 0], poses[:, 1], weights
    # Column by column: reductions across the short axis of (N, 2) arrays are slow.
    off = np.maximum(np.abs(x - w @ x), np.abs(y - w @ y))
    return float(w @ (off <= CONVERGED_M)) >= CONVERGED_SHARE


def sample_free_poses(grid: OccupancyMap, n: int, rng: np.random.Generator) -> Array:
    """``n`` poses uniform over the map's free cells and all headings."""
    if grid.free_cells.size == 0:
        raise ValueError("the map has no free cell to place particles in")
    cells = grid.free_cells[rng.integers(0, grid.free_cells.size, n)]
    w = grid.shape[1]
    rc = np.stack([cells // w, cells % w], axis=1).astype(np.float64)
    rc += rng.random((n, 2)) - 0.5
    xy = grid.cell_to_world(rc)
    return np.column_stack([xy, rng.uniform(-math.pi, math.pi, n)])


def gaussian_poses(mean: ArrayLike, cov: ArrayLike, n: int, rng: np.random.Generator) -> Array:
    """``n`` poses from a Gaussian (yaw wrapped)."""
    m = np.asarray(mean, dtype=np.float64)
    c = np.asarray(cov, dtype=np.float64) + 1e-12 * np.eye(3)  # a zero spread stays valid
    poses = rng.multivariate_normal(m, c, size=n, method="cholesky")
    poses[:, 2] = wrap_angle(poses[:, 2])
    return poses


@dataclass
class AmclStats:
    """Counters for reports and health."""

    updates: int = 0
    resamples: int = 0
    random_particles: int = 0
    resets: int = 0
    beams_skipped: int = 0  # summed over updates
    unconstrained: int = 0  # updates with a direction the scans did not constrain
    beam_skip_fallbacks: int = 0  # updates where skipping would have dropped too many
    recoveries: int = 0  # times the kidnap test started injecting recovery particles


class Amcl:
    """The particle filter (see the module docstring)."""

    def __init__(self, grid: OccupancyMap, params: AmclSettings, rng: np.random.Generator) -> None:
        self.grid = grid
        self.params = params
        self.rng = rng
        self.model = LikelihoodField(
            grid,
            z_hit=params.laser_z_hit,
            z_rand=params.laser_z_rand,
            sigma_hit=params.laser_sigma_hit,
            max_dist=params.laser_likelihood_max_dist,
            range_max=None if params.laser_max_range < 0 else params.laser_max_range,
        )
        self._beam_skip = params.beam_skip
        self.stats = AmclStats()
        self.last_skipped = 0.0  # share of the beams beam skipping left out last update
        self.w_slow = 0.0  # bias-corrected running averages of the fit (see _weigh)
        self.w_fast = 0.0
        self._fit_ema = [0.0, 0.0]
        self._fit_updates = 0
        self.last_fit = math.nan
        # the kidnap test: see-through shares of the recent updates whose fit had dropped
        self._see_through: deque[float] = deque(maxlen=params.recovery_see_through_updates)
        self.last_see_through = math.nan
        self.lost = False  # the kidnap test says the estimate is wrong: recovery is on
        self._informed_start = False  # global start: draw the first cloud from the scans
        self._suspect = False  # the last kidnap test saw through walls
        self._min_a = math.radians(params.update_min_a)
        self._odom_at_update: Array | None = None
        self._force = True
        self._since_resample = 0
        self.particles: Array = np.zeros((0, 3))
        self.weights: Array = np.zeros(0)
        self._uniform = True
        self._estimate: PoseEstimate | None = None
        self._previous: Array | None = None
        self._prepared: list[tuple[RangeScan, NDArray[np.float32]]] = []
        self.weak_direction: Array | None = None  # of the last update (map frame), if any
        # (direction, mean, variance) along it of the predicted cloud, before the scans
        self._prior_along: tuple[Array, float, float] | None = None
        self.global_localization()

    # ----------------------------------------------------------------- initialisation

    def _set(self, particles: Array) -> None:
        self.particles = particles
        self.weights = np.full(particles.shape[0], 1.0 / particles.shape[0])
        self._uniform = True
        self._estimate = None
        self._previous = None
        self._force = True

    def reset(self, pose: ArrayLike, covariance: ArrayLike | None = None, n: int = 0) -> None:
        """Replace the belief by a Gaussian around ``pose`` (default: initial_pose_sigma)."""
        if covariance is None:
            sx, sy, syaw = self.params.initial_pose_sigma
            covariance = np.diag([sx * sx, sy * sy, math.radians(syaw) ** 2])
        count = n or self.params.max_particles
        self._set(gaussian_poses(pose, covariance, count, self.rng))
        self.stats.resets += 1
        self._informed_start = False
        self.lost = False
        self._see_through.clear()

    def global_localization(self) -> None:
        """Spread ``max_particles`` uniformly over free space (pose unknown).

        With recovery on, the first update with scans draws them instead as the best fits
        of ``global_oversample`` times as many free poses, and the filter starts lost:
        recovery particles go in until the scans stop seeing through walls at the estimate.
        """
        self._set(sample_free_poses(self.grid, self.params.max_particles, self.rng))
        self._informed_start = self.lost = self._kidnap_test_on
        self._see_through.clear()

    def request_update(self) -> None:
        """Run the next :meth:`update` even if the robot has not moved."""
        self._force = True

    # ----------------------------------------------------------------- main step

    def update(self, odom: ArrayLike, scans: list[RangeScan]) -> bool:
        """Feed the odometry pose and the latest scans; True when the filter ran."""
        odom = np.asarray(odom, dtype=np.float64)
        if self._odom_at_update is None:
            self._odom_at_update = odom
        delta = pose_between(self._odom_at_update, odom)
        moved = (
            math.hypot(delta[0], delta[1]) >= self.params.update_min_d
            or abs(delta[2]) >= self._min_a
        )
        if not (moved or self._force) or not scans:
            return False
        self.particles = sample_motion(
            self.particles, self._odom_at_update, odom, self.params.alphas, self.rng
        )
        if self._previous is not None:
            self._previous = pose_compose(self._previous, delta)
        self._odom_at_update = odom
        self._force = False
        if self._informed_start:
            self._informed_start = False
            self._prepared = [(s, beam_endpoints(s, self.params.laser_max_beams)) for s in scans]
            if any(len(ends) for _, ends in self._prepared):
                n = self.params.max_particles
                self._set(self._recovery_poses(n, self.params.global_oversample))
                self._force = False
        self._weigh(scans)
        self.stats.updates += 1
        self._since_resample += 1
        self._estimate = None
        due = self._since_resample >= self.params.resample_interval
        if due and (self._ess_low() or self.random_fraction > 0):
            estimate = self.estimate  # from the weighted set, before resampling
            prior = self._prior_along
            injected = self._resample()
            # resampling moves the mean by spread / sqrt(N): undo it (not with recovery
            # particles in the set, which are no draw of the cloud)
            if prior is not None and not injected:
                self.particles = aperture.match_along(self.particles, None, *prior)
            self._estimate = estimate
        return True

    def _ess_low(self) -> bool:
        ratio = self.params.resample_ess_ratio
        if ratio >= 1.0:
            return True
        w = self.weights
        return ratio * w.size * float(w @ w) > 1.0  # ESS = 1 / sum(w^2) < ratio * N

    def _weigh(self, scans: list[RangeScan]) -> None:
        mb = self.params.laser_max_beams
        prepared = [(s, beam_endpoints(s, mb)) for s in scans]
        self._prepared = prepared
        self._find_weak_direction(prepared)
        # Skip beams only on a converged cloud and not while recovery particles go in.
        skip = self._beam_skip
        if skip is not None and not (self.converged and self.random_fraction == 0.0):
            skip = None
        scored = self.model.scan_fit(self.particles, prepared, self.weights, skip)
        if scored.beams == 0:
            return
        self.stats.beams_skipped += scored.skipped
        self.stats.beam_skip_fallbacks += scored.fallback
        self.last_skipped = scored.skipped / scored.beams_all
        loglik = scored.total
        # The fit that augmented MCL watches counts every beam: beam skipping would hide
        # a kidnapping (it keeps just the beams that agree with the wrong place).
        fit = np.exp(scored.total_all / scored.beams_all)
        w_avg = float(self.weights @ fit)
        self.last_fit = w_avg
        a_slow, a_fast = self.params.recovery_alpha_slow, self.params.recovery_alpha_fast
        # Exponential averages started at 0 and divided by (1 - (1 - a)^n), so that the
        # slow one is the plain mean of the fits so far until 1/a updates have passed: a
        # start at the first (poor, unconverged) fit would take ~1/a updates to forget it
        # and hide a kidnapping in that time.
        self._fit_updates += 1
        n = self._fit_updates
        ema = self._fit_ema
        ema[0] += a_slow * (w_avg - ema[0])
        ema[1] += a_fast * (w_avg - ema[1])
        self.w_slow = ema[0] / (1.0 - (1.0 - a_slow) ** n) if a_slow > 0 else w_avg
        self.w_fast = ema[1] / (1.0 - (1.0 - a_fast) ** n) if a_fast > 0 else w_avg
        if self._uniform:
            self.weights = resample.normalise_log_weights(loglik)
        else:
            with np.errstate(divide="ignore"):  # a weight that underflowed to 0 stays 0
                self.weights = resample.normalise_log_weights(np.log(self.weights) + loglik)
        self._uniform = False
        self._judge_lost(prepared)
        if self._prior_along is not None:
            # The scans say nothing along this direction, yet the weights move the cloud
            # there: with the motion model's heading noise, the particles that travelled
            # less drift less across and win, so the cloud lags (1.4 m in 10 m of dead end
            # with exact odometry). Along it the belief stays the predicted one.
            self.particles = aperture.match_along(self.particles, self.weights, *self._prior_along)

    @property
    def _kidnap_test_on(self) -> bool:
        return self.params.recovery_alpha_slow > 0 and self.params.recovery_see_through > 0

    def _judge_lost(self, prepared: list[tuple[RangeScan, NDArray[np.float32]]]) -> None:
        """The kidnap test (:mod:`~edgeloc.core.kidnap`) for :attr:`lost`: run at every
        update while the fit has dropped below ``recovery_fit_ratio`` of its long-term
        average or while lost (recovery particles at a wrong place can fit fairly well and
        still see through walls), and every ``recovery_spot_check_every`` updates
        otherwise (a cloud that converged at a wrong place learns its poor fit as normal);
        after a test that saw through walls, at every update until the window decides."""
        p = self.params
        dropped = (
            p.recovery_alpha_slow > 0
            and self.w_slow > 0
            and self.w_fast < p.recovery_fit_ratio * self.w_slow
        )
        if not self._kidnap_test_on:
            self.lost = dropped  # plain augmented MCL (or no recovery at all)
            return
        every = p.recovery_spot_check_every
        spot = every > 0 and self.stats.updates % every == 0
        if not (dropped or self.lost or spot or self._suspect):
            return
        self._estimate = None  # of the weights just computed
        mounts = [((s.mount[0], s.mount[1]), ends) for s, ends in prepared]
        through, beams = kidnap.see_through(
            self.grid, self.estimate.pose, mounts, p.recovery_see_through_margin
        )
        self._estimate = None
        share = through / beams if beams else 0.0
        self.last_see_through = share
        self._suspect = share >= p.recovery_see_through  # test every update until decided
        window = self._see_through
        window.append(share)
        mean = sum(window) / len(window)
        if self.lost:  # hysteresis: a wrong place can sit just under the threshold
            lost = len(window) < window.maxlen or mean >= LOST_EXIT_SHARE * p.recovery_see_through
        else:
            lost = len(window) == window.maxlen and mean >= p.recovery_see_through
        if lost and not self.lost:
            self.stats.recoveries += 1
        self.lost = lost

    def _find_weak_direction(self, prepared: list[tuple[RangeScan, NDArray[np.float32]]]) -> None:
        """The direction (map frame) the scans leave unconstrained at the cloud's mean, if
        any and if the cloud is one cluster across it: :attr:`weak_direction`."""
        self.weak_direction = None
        self._prior_along = None
        min_beams = self.params.aperture_min_beams
        p, w = self.particles, self.weights
        if min_beams <= 0 or p.shape[0] < 2:
            return
        yaw = math.atan2(float(w @ np.sin(p[:, 2])), float(w @ np.cos(p[:, 2])))
        info = aperture.scan_information([ends for _, ends in prepared], yaw)
        u = aperture.weak_direction(info, min_beams)
        if u is None:
            return
        x, y = p[:, 0], p[:, 1]
        mx, my = float(w @ x), float(w @ y)
        across = np.abs((y - my) * u[0] - (x - mx) * u[1])
        if float(w @ (across <= CONVERGED_M)) >= CONVERGED_SHARE:
            self.weak_direction = u
            self.stats.unconstrained += 1
            self._prior_along = (u, *aperture.along_moments(p, w, u))

    @property
    def converged(self) -> bool:
        """At least 95 % of the weight within 0.5 m of the weighted mean, in x and in y.

        Nav2 asks this of every particle; the share lets the odd outlier of the motion
        noise pass. It gates beam skipping, which would otherwise keep a spread or split
        cloud from rewarding the particles that explain what the others cannot.
        """
        return _converged(self.particles, self.weights)

    @property
    def random_fraction(self) -> float:
        """Share of particles the next resampling replaces with random ones."""
        if not self.lost or self.params.recovery_alpha_slow <= 0 or self.w_slow <= 0:
            return 0.0
        share = max(0.0, 1.0 - self.w_fast / (self.params.recovery_fit_ratio * self.w_slow))
        return max(share, LOST_RANDOM_SHARE) if self._kidnap_test_on else share

    def _resample(self) -> bool:
        """Resample (with recovery particles while :attr:`lost`); True when any went in."""
        p = self.params
        n_max = p.max_particles
        adaptive = p.min_particles < n_max
        idx = resample.low_variance(self.weights, n_max, self.rng)
        if adaptive:  # KLD keeps a prefix: it must be a random subsample, not sorted
            idx = idx[self.rng.permutation(n_max)]
        candidates = self.particles.take(idx, axis=0)
        share = self.random_fraction
        n_random = int(self.rng.binomial(n_max, share)) if share > 0 else 0
        if n_random:
            slots = self.rng.choice(n_max, n_random, replace=False)
            candidates[slots] = self._recovery_poses(n_random)
        n = n_max
        if adaptive:
            keys = kld.bin_keys(candidates, p.kld_bin_xy, math.radians(p.kld_bin_yaw))
            n = kld.kld_count(keys, p.kld_err, p.kld_z, p.min_particles, n_max)
        kept = candidates[:n]
        self.stats.random_particles += int(np.count_nonzero(slots < n)) if n_random else 0
        self.particles = kept
        self.weights = np.full(n, 1.0 / n)
        self._uniform = True
        self._since_resample = 0
        self.stats.resamples += 1
        return n_random > 0

    def _recovery_poses(self, n: int, oversample: int = 0) -> Array:
        """``n`` random free-space poses, the best-fitting of ``recovery_oversample × n``
        (at most 20000; ``oversample`` overrides both)."""
        k = oversample or self.params.recovery_oversample
        if k <= 1 or not self._prepared:
            return sample_free_poses(self.grid, n, self.rng)
        pool = sample_free_poses(self.grid, n * k if oversample else min(n * k, 20_000), self.rng)
        loglik, _ = self.model.log_likelihood(pool, self._prepared)
        return pool[np.argpartition(-loglik, n - 1)[:n]] if n < len(pool) else pool

    # ----------------------------------------------------------------- outputs and hooks

    @property
    def estimate(self) -> PoseEstimate:
        """Best-cluster pose estimate of the current particle set."""
        if self._estimate is None:
            self._estimate = best_cluster_estimate(
                self.particles,
                self.weights,
                self.params.cluster_bin,
                self._previous,
                self.params.cluster_keep_ratio,
            )
            self._previous = self._estimate.pose
        return self._estimate

    def pose_at(self, odom: ArrayLike) -> Array:
        """The estimate carried forward to odometry pose ``odom`` (since the last update)."""
        est = self.estimate.pose
        if self._odom_at_update is None:
            return est.copy()
        return pose_compose(est, pose_between(self._odom_at_update, np.asarray(odom, float)))

    def particles_at(self, odom: ArrayLike) -> Array:
        """The particles carried forward to odometry pose ``odom`` (since the last update),
        without motion noise: what the cloud looks like now."""
        if self._odom_at_update is None:
            return self.particles.copy()
        return se2_compose(self.particles, se2_between(self._odom_at_update, odom))

    def fit(self, poses: ArrayLike, scans: list[RangeScan]) -> Array:
        """Mean beam log-likelihood of arbitrary poses ``(M, 3)`` against ``scans``; the
        end points of scans the last update used are not computed again."""
        mb = self.params.laser_max_beams
        known = {id(scan): ends for scan, ends in self._prepared}
        prepared = [(s, known[id(s)] if id(s) in known else beam_endpoints(s, mb)) for s in scans]
        total, beams = self.model.log_likelihood(
            np.atleast_2d(np.asarray(poses, dtype=np.float64)), prepared
        )
        return total / max(beams, 1)

    def reweight(self, log_likelihood: ArrayLike) -> None:
        """Multiply the weights by ``exp(log_likelihood)`` per particle (a measurement)."""
        with np.errstate(divide="ignore"):
            self.weights = resample.normalise_log_weights(
                np.log(self.weights) + np.asarray(log_likelihood, dtype=np.float64)
            )
        self._uniform = False
        self._estimate = None

    def inject(self, poses: ArrayLike) -> None:
        """Replace the lightest particles by ``poses`` at the mean weight."""
        new = np.asarray(poses, dtype=np.float64).reshape(-1, 3)
        m = min(new.shape[0], self.particles.shape[0])
        if m == 0:
            return
        worst = np.argsort(self.weights)[:m]
        self.particles = self.particles.copy()
        self.particles[worst] = new[:m]
        self.weights = self.weights.copy()
        self.weights[worst] = 1.0 / self.weights.size
        self.weights /= self.weights.sum()
        self._uniform = False
        self._estimate = None

    def move_to(self, odom: ArrayLike) -> None:
        """Anchor the odometry reference at ``odom`` (used after a reset at a known time)."""
        self._odom_at_update = np.asarray(odom, dtype=np.float64)
