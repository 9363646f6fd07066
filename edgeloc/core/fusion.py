"""What a landmark fix does to AMCL: the paper's reset, our gated fusion, the particles'
landmark likelihood, or nothing.

:meth:`LandmarkFusion.apply` Kalman-filters a :class:`LandmarkFix` (robot pose and covariance
from one camera frame's codes), then applies ``[fusion] policy``: ``paper`` resets AMCL to the
fix every time; ``gated`` (default) confirms, fuses, resets on evidence or rejects it by a
Mahalanobis gate and laser checks; ``particles`` skips the Kalman filter and weighs every
particle by the fix's likelihood (:mod:`edgeloc.core.landmark_model`), tempered for frames of
the same code, injecting particles at the fix when the cloud has none there and the lasers
agree; ``off`` ignores it. Every decision is returned as a :class:`FusionDecision` with its
reason, logged on ``edgeloc.fusion`` and counted in :attr:`LandmarkFusion.counts`. The
policies and why: docs/localization.md §Landmark fusion.
"""

from __future__ import annotations

import logging
import math
from collections import Counter, deque
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray

from edgeloc.core import landmark_model
from edgeloc.core.amcl import Amcl, gaussian_poses, pose_between
from edgeloc.core.geometry import (
    angle_diff,
    information_weighted_mean,
    se2_between,
    se2_compose,
    se2_inverse,
)
from edgeloc.core.kalman import FixFilter, KalmanSettings
from edgeloc.core.landmark_model import CodeView, ModelSigmas
from edgeloc.core.resample import effective_sample_size
from edgeloc.core.sensor_model import RangeScan
from edgeloc.schema import key, section

Array = NDArray[np.float64]
log = logging.getLogger("edgeloc.fusion")
#: codes whose last weighing the particles policy remembers (a site has a few hundred)
_WEIGHED_CODES = 512


@section("fusion", "How landmark fixes correct AMCL (policy and its gate)")
@dataclass(frozen=True)
class FusionSettings:
    policy: str = key(
        "gated",
        "paper: reset AMCL at every fix; gated: Mahalanobis gate, fuse or reset on evidence; "
        "particles: weigh the particles by each fix's likelihood, inject at the fix; "
        "off: ignore fixes",
        choices=("gated", "paper", "particles", "off"),
    )
    gate_chi2: float = key(11.34, "Mahalanobis² gate (chi² with 3 dof: 11.34 = 99 %)", minimum=0.1)
    paper_sigma: tuple[float, float, float] = key(
        (0.05, 0.05, 2.0), "paper policy: std of the re-initialised cloud", unit="m, m, deg"
    )
    reset_sigma: tuple[float, float, float] = key(
        (0.10, 0.10, 5.0), "gated reset: minimum std of the re-initialised cloud", unit="m, m, deg"
    )
    min_fix_sigma: tuple[float, float, float] = key(
        (0.03, 0.03, 1.0),
        "floor on a filtered fix's std (landmark placement and camera calibration error)",
        unit="m, m, deg",
    )
    reset_codes: int = key(2, "this many codes agreeing in one fix justify a reset", minimum=1)
    reset_consecutive: int = key(
        3, "this many consecutive agreeing inconsistent fixes justify a reset", minimum=1
    )
    agree_distance: float = key(
        0.3, "two corrections agree within this distance…", unit="m", minimum=0.0
    )
    agree_angle: float = key(10.0, "…and this angle", unit="deg", minimum=0.0)
    reset_fit_margin: float = key(
        0.3,
        "laser fit (mean log-likelihood per beam) at the fix must beat AMCL's by this much",
        minimum=0.0,
    )
    reset_veto_margin: float = key(
        0.02,
        "no reset (whatever agrees) when the laser fits worse at the fix than at AMCL's pose "
        "by more than this: a forged or moved code agrees with itself frame after frame. "
        "Not 0: in a symmetric room the fix fits 0.01 worse than AMCL's twin (placement "
        "error) and the twin stayed a lap; 0.05 cost 3 mm mean in the default world",
        minimum=0.0,
    )
    fuse_veto_margin: float = key(
        0.1,
        "a consistent fix is not fused when the laser fits worse at it than at AMCL's pose by "
        "more than this (mean log-likelihood per beam): a code 30 cm off passes the gate "
        "while AMCL is unsure along a corridor, but puts the walls in the wrong places",
        minimum=0.0,
    )
    min_effective_share: float = key(
        0.1,
        "after fusing, redraw particles from the fused Gaussian when fewer than this share "
        "of them remain effective",
        minimum=0.0,
        maximum=1.0,
    )
    redraw_share: float = key(
        0.5, "share of the particles redrawn in that case", minimum=0.0, maximum=1.0
    )
    landmark_sigma: tuple[float, float] = key(
        (0.03, 1.0),
        "particles: a code's placement error against its payload (position per axis, heading), "
        "carried to the robot by the geometry: the heading error times the distance to the code",
        unit="m, deg",
    )
    tilt_sigma: float = key(
        0.3,
        "particles: error of the camera's line of sight (the robot's roll/pitch on the floor, "
        "the mount's calibration); moves a code by range x this, more when seen obliquely",
        unit="deg",
        minimum=0.0,
    )
    outlier_chi2: float = key(
        16.0,
        "particles: the mixture's outlier term; particles further than this Mahalanobis² from "
        "the fix all weigh the same, so one bad fix cannot empty the cloud",
        minimum=0.1,
    )
    weigh_interval_s: float = key(
        10.0,
        "particles: frames of a code are one measurement over this long (its placement error "
        "is the same in every frame): a fix weighs with the exponent time since that code last "
        "weighed / this + distance driven since / weigh_distance, at most 1",
        unit="s",
        minimum=0.01,
    )
    weigh_distance: float = key(
        1.0, "particles: …and over this much driving", unit="m", minimum=0.01
    )
    weigh_veto_margin: float = key(
        0.1,
        "particles: a fix is rejected when the laser fits worse at it than at AMCL's pose by "
        "more than this (mean log-likelihood per beam): a forged or moved code must not drag "
        "the cloud",
        minimum=0.0,
    )
    inject_support: float = key(
        0.01,
        "particles: inject particles at the fix when less than this share of the weight lies "
        "within gate_chi2 of it…",
        minimum=0.0,
        maximum=1.0,
    )
    inject_fit_margin: float = key(
        0.02,
        "particles: …and the laser fits at the fix at least as well as at AMCL's pose, less "
        "this (mean log-likelihood per beam; as reset_veto_margin: a symmetric room's twin "
        "fits 0.01 better than the fix)",
        minimum=0.0,
    )
    inject_share: float = key(
        0.1,
        "particles: share of the particles an injection replaces (the lightest), drawn from "
        "the fix's Gaussian",
        minimum=0.0,
        maximum=1.0,
    )
    inject_interval_s: float = key(
        1.0, "particles: at most one injection in this long", unit="s", minimum=0.0
    )


@dataclass(frozen=True)
class LandmarkFix:
    """Robot pose from the ceiling codes of one camera frame."""

    pose: tuple[float, float, float]
    covariance: Array  # 3x3
    codes: int  # how many codes agreed in this fix
    t: float
    payloads: tuple[str, ...] = ()  # the codes, for the particles policy's tempering
    views: tuple[CodeView, ...] = ()  # where each code was seen from (particles policy)


@dataclass(frozen=True)
class FusionDecision:
    t: float
    action: str  # "confirm", "fuse", "reset", "weigh", "inject", "reject", "ignore"
    reason: str
    mahalanobis2: float
    fix: Array
    amcl: Array


def _diag_var(sigma: tuple[float, float, float]) -> Array:
    return np.diag([sigma[0] ** 2, sigma[1] ** 2, math.radians(sigma[2]) ** 2])


def mahalanobis2(a: ArrayLike, cov_a: ArrayLike, b: ArrayLike, cov_b: ArrayLike) -> float:
    """Squared Mahalanobis distance of pose ``b - a`` (yaw wrapped) under ``cov_a + cov_b``."""
    a, b = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
    d = b - a
    d[2] = float(angle_diff(b[2], a[2]))
    s = np.asarray(cov_a, dtype=np.float64) + np.asarray(cov_b, dtype=np.float64)
    return float(d @ np.linalg.solve(s, d))


def pose_log_likelihood(particles: Array, mean: ArrayLike, cov: ArrayLike) -> Array:
    """Gaussian log-likelihood (up to a constant) of a pose measurement at each particle."""
    m = np.asarray(mean, dtype=np.float64)
    d = particles - m
    d[:, 2] = angle_diff(particles[:, 2], m[2])
    info = np.linalg.inv(np.asarray(cov, dtype=np.float64))
    return -0.5 * np.einsum("ni,ij,nj->n", d, info, d)


def _laser_fits(
    amcl: Amcl, z: Array, current: Array, scans: list[RangeScan] | None
) -> Array | None:
    """Mean beam log-likelihood of the scans at the fix and at AMCL's pose (None without)."""
    return amcl.fit(np.stack([z, current]), scans) if scans else None


def _fits_worse(fit: Array | None, margin: float) -> bool:
    """The laser fits worse at the fix than at AMCL's pose by more than ``margin``."""
    return fit is not None and bool(fit[0] < fit[1] - margin)


def _at_last_update(amcl: Amcl, z: Array, current: Array) -> Array:
    """The fix ``z`` (taken where AMCL now says ``current``) moved back to where the
    particles sit: at AMCL's last filter update."""
    return se2_compose(z, se2_inverse(se2_between(amcl.estimate.pose, current)))


@dataclass
class _Pending:
    """Inconsistent fixes waiting for corroboration, as map-frame corrections."""

    corrections: list[Array] = field(default_factory=list)


class LandmarkFusion:
    """Applies landmark fixes to an :class:`Amcl` according to :class:`FusionSettings`."""

    def __init__(
        self, params: FusionSettings, kalman: KalmanSettings, rng: np.random.Generator
    ) -> None:
        self.params = params
        self.filter = FixFilter(kalman)
        self.rng = rng
        self.counts: Counter[str] = Counter()
        # The recent decisions for reports; bounded, since a service runs for months.
        self.decisions: deque[FusionDecision] = deque(maxlen=1000)
        self._pending = _Pending()
        self._last_odom: Array | None = None
        # the floor on a fix's variances, once (they are settings)
        self._variance_floor = np.diag(_diag_var(params.min_fix_sigma)).copy()
        # particles policy: its model's error sources, and per code when and where (odometry)
        # it last weighed the particles (bounded: a site has a few hundred codes)
        self._sigmas = ModelSigmas(
            placement_xy_m=params.landmark_sigma[0],
            placement_yaw_rad=math.radians(params.landmark_sigma[1]),
            tilt_rad=math.radians(params.tilt_sigma),
        )
        self._weighed: dict[str, tuple[float, Array]] = {}
        self._last_inject = -math.inf

    def _decide(
        self,
        t: float,
        action: str,
        reason: str,
        d2: float,
        fix: Array,
        amcl: Array,
        detail: str = "",
    ) -> FusionDecision:
        # Counted by reason without its figures, so the counter stays bounded for months.
        full = f"{reason} ({detail})" if detail else reason
        decision = FusionDecision(t, action, full, d2, fix, amcl)
        self.counts[action] += 1
        self.counts[f"{action}: {reason}"] += 1
        self.decisions.append(decision)
        log.debug(
            "t=%.2f %s (%s) d2=%.1f fix=(%.2f, %.2f, %.1f°) amcl=(%.2f, %.2f, %.1f°)",
            t, action, full, d2, fix[0], fix[1], math.degrees(fix[2]),
            amcl[0], amcl[1], math.degrees(amcl[2]),
        )  # fmt: skip
        return decision

    def apply(
        self,
        amcl: Amcl,
        fix: LandmarkFix,
        odom: ArrayLike,
        scans: list[RangeScan] | None = None,
    ) -> FusionDecision:
        """Feed one fix taken at odometry pose ``odom``; ``scans`` enable the laser-fit test."""
        odom = np.asarray(odom, dtype=np.float64)
        if self.params.policy == "particles":
            # The particle filter is the filter: every frame's raw fix goes to the particles.
            return self._particles(amcl, fix, odom, scans)
        motion = None if self._last_odom is None else pose_between(self._last_odom, odom)
        self._last_odom = odom
        filtered = self.filter.update(fix.pose, fix.covariance, fix.t, motion)
        z = filtered.pose
        # The filter's covariance shrinks with every frame as if their errors were
        # independent; a code's placement error is not, so gate and fuse with one fix's
        # covariance (floored at the placement/calibration error).
        r = np.array(fix.covariance, dtype=np.float64)
        np.fill_diagonal(r, np.maximum(r.diagonal(), self._variance_floor))
        current = amcl.pose_at(odom)
        policy = self.params.policy
        if policy == "off":
            return self._decide(fix.t, "ignore", "policy off", math.nan, z, current)
        if policy == "paper":
            amcl.reset(z, _diag_var(self.params.paper_sigma))
            amcl.move_to(odom)
            return self._decide(fix.t, "reset", "paper: every fix", math.nan, z, current)
        est = amcl.estimate
        d2 = mahalanobis2(current, est.covariance, z, r)
        if d2 <= self.params.gate_chi2:
            self._pending.corrections.clear()
            if np.trace(est.covariance[:2, :2]) <= np.trace(r[:2, :2]):
                return self._decide(
                    fix.t, "confirm", "consistent, AMCL already more certain", d2, z, current
                )
            fit = _laser_fits(amcl, z, current, scans)
            if _fits_worse(fit, self.params.fuse_veto_margin):
                reason = "consistent, but the laser fits worse at the fix"
                detail = f"{fit[0]:.2f} vs {fit[1]:.2f}"
                return self._decide(fix.t, "reject", reason, d2, z, current, detail)
            self._fuse(amcl, current, est.covariance, z, r)
            return self._decide(fix.t, "fuse", "consistent", d2, z, current)
        reason = self._reset_evidence(amcl, fix, z, current, scans)
        if reason is None:
            return self._decide(
                fix.t, "reject", "inconsistent, no evidence AMCL is lost", d2, z, current
            )
        self._pending.corrections.clear()
        cov = r + _diag_var(self.params.reset_sigma)
        amcl.reset(z, cov)
        amcl.move_to(odom)
        return self._decide(fix.t, "reset", reason, d2, z, current)

    def _fuse(self, amcl: Amcl, current: Array, p: Array, z: Array, r: Array) -> None:
        back = _at_last_update(amcl, z, current)
        amcl.reweight(pose_log_likelihood(amcl.particles, back, r))
        n = amcl.particles.shape[0]
        if effective_sample_size(amcl.weights) < self.params.min_effective_share * n:
            mean, cov = information_weighted_mean(
                np.stack([amcl.estimate.pose, back]), np.stack([p + 1e-9 * np.eye(3), r])
            )
            k = int(self.params.redraw_share * n)
            amcl.inject(gaussian_poses(mean, cov, k, self.rng))

    def _reset_evidence(
        self,
        amcl: Amcl,
        fix: LandmarkFix,
        z: Array,
        current: Array,
        scans: list[RangeScan] | None,
    ) -> str | None:
        p = self.params
        fit = _laser_fits(amcl, z, current, scans)
        if _fits_worse(fit, p.reset_veto_margin):
            # The laser says AMCL is right where it is: one code seen at 30 Hz "agrees"
            # with itself three times in 0.1 s, so agreement alone is no evidence.
            self._pending.corrections.clear()
            return None
        if fix.codes >= p.reset_codes:
            return f"{fix.codes} codes agree"
        correction = se2_compose(z, se2_inverse(current))  # map-frame: AMCL pose → fix
        pending = self._pending.corrections
        if pending:
            last = pending[-1]
            agree = math.hypot(
                correction[0] - last[0], correction[1] - last[1]
            ) <= p.agree_distance and abs(
                float(angle_diff(correction[2], last[2]))
            ) <= math.radians(p.agree_angle)
            if not agree:
                pending.clear()
        pending.append(correction)
        if len(pending) >= p.reset_consecutive:
            return f"{len(pending)} consecutive fixes agree"
        if fit is not None and fit[0] > fit[1] + p.reset_fit_margin:
            return "laser fits better at the fix"
        return None

    # ------------------------------------------------------------------ particles policy

    def _particles(
        self, amcl: Amcl, fix: LandmarkFix, odom: Array, scans: list[RangeScan] | None
    ) -> FusionDecision:
        p = self.params
        z = np.asarray(fix.pose, dtype=np.float64)
        r = landmark_model.observation_covariance(fix.covariance, fix.views, self._sigmas)
        current = amcl.pose_at(odom)
        est = amcl.estimate
        d2 = mahalanobis2(current, est.covariance, z, r)
        fit = _laser_fits(amcl, z, current, scans)
        if _fits_worse(fit, p.weigh_veto_margin):
            reason = "the laser fits worse at the fix"
            detail = f"{fit[0]:.2f} vs {fit[1]:.2f}"
            return self._decide(fix.t, "reject", reason, d2, z, current, detail)
        exponent = self._exponent(fix, odom)
        if exponent <= 0.0:
            return self._decide(
                fix.t, "ignore", "that code weighed at this very time", d2, z, current
            )
        m2 = landmark_model.mahalanobis2(amcl.particles_at(odom), z, r)
        support = float(amcl.weights @ (m2 <= p.gate_chi2))
        injected = 0
        if support < p.inject_support:
            injected = self._inject(amcl, fix.t, z, r, current, fit)
            if injected:
                m2 = landmark_model.mahalanobis2(amcl.particles_at(odom), z, r)
        amcl.reweight(landmark_model.log_likelihood(m2, p.outlier_chi2, exponent))
        self._remember(fix, odom)
        detail = f"exponent {exponent:.2f}, support {support:.3f}"
        if injected:
            reason = "no particles at the fix, the laser fits as well there"
            return self._decide(
                fix.t, "inject", reason, d2, z, current, f"{injected} particles, {detail}"
            )
        if support < p.inject_support:
            if fit is None:
                why = "no scans"
            elif _fits_worse(fit, p.inject_fit_margin):
                why = "the laser fits better at AMCL's pose"
            else:
                why = "injected a moment ago"
            return self._decide(
                fix.t, "weigh", f"no particles at the fix, not injected: {why}", d2, z, current,
                detail,
            )  # fmt: skip
        return self._decide(fix.t, "weigh", "landmark likelihood", d2, z, current, detail)

    def _exponent(self, fix: LandmarkFix, odom: Array) -> float:
        """How much of a measurement this fix still is: the mean over its codes of the time
        and driving since each last weighed the particles, in units of ``weigh_interval_s`` /
        ``weigh_distance``, each at most 1 (a code never weighed: 1)."""
        p = self.params
        shares = []
        for code in fix.payloads or ("",):
            last = self._weighed.get(code)
            if last is None:
                shares.append(1.0)
                continue
            t, where = last
            moved = math.hypot(odom[0] - where[0], odom[1] - where[1])
            shares.append(min(1.0, (fix.t - t) / p.weigh_interval_s + moved / p.weigh_distance))
        return max(0.0, float(np.mean(shares)))

    def _remember(self, fix: LandmarkFix, odom: Array) -> None:
        for code in fix.payloads or ("",):
            self._weighed.pop(code, None)
            self._weighed[code] = (fix.t, odom.copy())
        while len(self._weighed) > _WEIGHED_CODES:
            self._weighed.pop(next(iter(self._weighed)))

    def _inject_due(self, t: float) -> bool:
        return t - self._last_inject >= self.params.inject_interval_s

    def _inject(
        self, amcl: Amcl, t: float, z: Array, r: Array, current: Array, fit: Array | None
    ) -> int:
        """Replace the lightest ``inject_share`` of the particles by draws around the fix when
        the laser fits there at least as well as at AMCL's pose; returns how many."""
        p = self.params
        if fit is None or _fits_worse(fit, p.inject_fit_margin) or not self._inject_due(t):
            return 0
        k = int(p.inject_share * amcl.particles.shape[0])
        if k == 0:
            return 0
        back = _at_last_update(amcl, z, current)
        amcl.inject(gaussian_poses(back, r, k, self.rng))
        self._last_inject = t
        return k
