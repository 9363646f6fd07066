"""The localization stack the loop drives: AMCL, plus landmark fixes through the fusion policy.

:class:`LocalizationStack` takes odometry (``on_odometry``), scans (``on_scans``) and vision
results (``on_vision``) and answers :meth:`~LocalizationStack.pose`: the AMCL estimate
carried forward with odometry. Odometry passes :class:`OdometryGuard` first, so AMCL never
sees a jump no base can make; scans and fixes are matched at the odometry of the moment
they were taken (:class:`~edgeloc.core.odom_history.OdometryHistory`); without scans the
particles still follow the odometry, and while odometry is late the scans are matched at it
carried on at its last velocity. Why: docs/localization.md §Localizer and §Scan time.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Sequence
from dataclasses import replace
from typing import Any, Protocol

import numpy as np

from edgeloc.core.amcl import Amcl, AmclSettings, pose_between, pose_compose
from edgeloc.core.geometry import se2_compose, se2_inverse
from edgeloc.core.map import OccupancyMap
from edgeloc.core.odom_calibration import (
    OdomCalibrationSettings,
    OdometryCalibrator,
    OdometryErrors,
)
from edgeloc.core.odom_history import OdometryHistory
from edgeloc.core.sensor_model import RangeScan
from edgeloc.runtime.messages import OdomSample, ScanSample
from edgeloc.runtime.settings.odometry_check import OdometryCheckSettings

log = logging.getLogger(__name__)

#: the laser fit (AMCL's mean beam likelihood) of an update below this share of its running
#: average is a poor fit: the scans disagree with where AMCL thinks the robot is (after a
#: kidnapping, or a map that no longer matches). Counted, never acted on here.
POOR_FIT_SHARE = 0.2
FIT_AVERAGE_ALPHA = 0.05  # running average over ~20 good updates
#: a rejected odometry step is replaced by the last velocity over at most this long
EXTRAPOLATE_MAX_S = 1.0
#: no odometry for this long while scans come (a base whose line is down): the scans are
#: matched at the odometry carried on at its last velocity, for at most EXTRAPOLATE_MAX_S
ODOMETRY_LATE_S = 0.15  # 1.5 report periods of the rFLEX base
#: no scan for this long: odometry alone moves the particles (docs/localization.md §Localizer)
PREDICT_AFTER_S = 0.5
#: scans older than this are no evidence for the fusion policy's laser test
SCAN_MAX_AGE_S = 0.5
#: the scan of a prediction: no returns, so AMCL moves the particles and weighs nothing
NO_RETURNS = RangeScan(np.full(1, np.nan), 0.0, 0.0, 1.0)


class FusionPolicy(Protocol):
    """Decides what a landmark fix does to the particle filter; returns the decision name."""

    def apply(self, amcl: Amcl, fix: Any, t: float, odom: np.ndarray, scans: list[Any]) -> str: ...

    def counters(self) -> dict[str, int]: ...


class OdometryGuard:
    """Raw odometry poses in, guarded poses out: implausible steps are taken out.

    The guarded pose is ``offset ∘ raw``; a rejected step moves ``offset`` so that the
    guarded pose advances at the last plausible step's velocity instead, over the interval
    but at most :data:`EXTRAPOLATE_MAX_S` (a jump after a gap in the reports, such as a
    reconnected controller whose counters restarted: the loop holds the base once the
    odometry has been silent that long), and every later step is the raw one again.
    A step is judged over the interval since the previous report, so the catch-up a
    reconnected base reports (the motion made while its line was down) is plausible
    motion, and the same step within one report period while connected is a jump.
    """

    def __init__(self, check: OdometryCheckSettings | None = None) -> None:
        self.check = check or OdometryCheckSettings()
        self._max_turn = math.radians(self.check.max_turn_rate)
        self._slack_yaw = math.radians(self.check.slack_deg)
        self.offset = np.zeros(3)
        self.jumps = 0
        self.last_jump: np.ndarray | None = None  # the rejected step (robot frame)
        self._raw: np.ndarray | None = None
        self._t: float | None = None
        self._guarded: np.ndarray | None = None
        self._step = np.zeros(3)  # the last plausible step and its interval
        self._step_dt = 0.0

    def plausible(self, step: np.ndarray, dt: float) -> bool:
        c = self.check
        dt = max(dt, c.min_interval_s)
        reach = c.margin * c.max_speed * dt + c.slack_m
        turn = c.margin * self._max_turn * dt + self._slack_yaw
        return math.hypot(step[0], step[1]) <= reach and abs(step[2]) <= turn

    def carried_on(self, guarded: np.ndarray, dt: float) -> np.ndarray:
        """``guarded`` moved on by the last plausible velocity for ``dt`` seconds (at most
        :data:`EXTRAPOLATE_MAX_S`): where the base is while its reports are missing, or
        instead of a rejected jump."""
        scale = min(dt, EXTRAPOLATE_MAX_S) / self._step_dt if self._step_dt > 0 else 0.0
        return se2_compose(guarded, self._step * scale)

    def __call__(self, t: float, raw: np.ndarray) -> np.ndarray:
        raw = np.asarray(raw, dtype=np.float64)
        if self._raw is None or self._t is None or self._guarded is None:
            guarded = pose_compose(self.offset, raw)
        else:
            step = pose_between(self._raw, raw)
            dt = t - self._t
            if not self.check.enabled or self.plausible(step, dt):
                guarded = pose_compose(self.offset, raw)
                self._step, self._step_dt = step, dt
            else:
                self.jumps += 1
                self.last_jump = step
                guarded = self.carried_on(self._guarded, dt)
                self.offset = se2_compose(guarded, se2_inverse(raw))
                log.warning(
                    "odometry jump of %.2f m / %.0f° in %.2f s ignored",
                    math.hypot(step[0], step[1]),
                    math.degrees(step[2]),
                    dt,
                )
        self._raw, self._t, self._guarded = raw, t, guarded
        return guarded


class LocalizationStack:
    def __init__(
        self,
        grid: OccupancyMap,
        params: AmclSettings,
        rng: np.random.Generator,
        *,
        fusion: FusionPolicy | None = None,
        lost_sigma_m: float = 1.0,
        odometry_check: OdometryCheckSettings | None = None,
        odom_calibration: OdomCalibrationSettings | None = None,
    ) -> None:
        self.amcl = Amcl(grid, params, rng)
        self.odometry_guard = OdometryGuard(odometry_check)
        # guarded odometry is corrected by the learnt systematic errors before AMCL sees it
        self.calibration = OdometryCalibrator(
            odom_calibration or OdomCalibrationSettings(enabled=False)
        )
        self.fusion = fusion
        self.lost_sigma_m = lost_sigma_m
        self.odom: np.ndarray | None = None
        self.odom_t: float | None = None
        self.history = OdometryHistory()  # guarded, corrected poses: scans and frames' odometry
        self.carried: np.ndarray | None = None  # the odometry carried on while reports are late
        self.late_odometry = 0  # scan updates matched at carried-on odometry
        self.last_scans: list[Any] = []
        self.last_scans_t: float | None = None
        self._newest: dict[str, ScanSample] = {}  # each laser's newest scan, for the fusion
        self.updates = 0
        self.predictions = 0  # odometry-only steps while no scan came
        self.poor_fits = 0  # updates whose laser fit fell below POOR_FIT_SHARE of the average
        self._fit_average = math.nan

    # ------------------------------------------------------------------ initial belief

    def set_pose(self, pose: Sequence[float], covariance: np.ndarray | None = None) -> None:
        """Start from a known pose (the operator's, or the restored one)."""
        self.amcl.reset(np.asarray(pose, dtype=np.float64), covariance)
        self.calibration.restart()
        if self.odom is not None:
            self.amcl.move_to(self.odom)

    def global_localization(self) -> None:
        self.amcl.global_localization()
        self.calibration.restart()

    def saved_calibration(self) -> tuple[OdometryErrors, OdometryErrors]:
        """The learnt odometry errors and their sigmas, to save with the pose."""
        return self.calibration.errors, self.calibration.sigma()

    def restore_calibration(self, errors: OdometryErrors, sigma: OdometryErrors) -> None:
        """Start from the odometry errors saved with the pose."""
        self.calibration.restore(errors, sigma)

    def particles(self) -> tuple[np.ndarray, np.ndarray]:
        """The particle cloud, moved by the odometry since the last update: ``(N, 3)`` map
        poses and their ``(N,)`` weights (copies)."""
        poses = self.amcl.particles if self.odom is None else self.amcl.particles_at(self.odom)
        return poses.copy(), self.amcl.weights.copy()

    # ------------------------------------------------------------------ inputs

    def on_odometry(self, sample: OdomSample) -> None:
        pose = self.calibration.correct(self.odometry_guard(sample.t, sample.pose))
        if self.odom is None:
            self.amcl.move_to(pose)
        self.odom = pose
        self.odom_t = sample.t
        self.history.add(sample.t, pose)
        # A late report (a reconnected base's catch-up) replaces the carried-on pose: AMCL
        # then moves by the difference, so the motion is neither lost nor counted twice.
        self.carried = None
        if self._scans_overdue(sample.t):
            self.predictions += int(self.amcl.update(pose, [NO_RETURNS]))

    def _scans_overdue(self, t: float) -> bool:
        return self.last_scans_t is not None and t - self.last_scans_t > PREDICT_AFTER_S

    def on_scans(self, t: float, scans: Sequence[ScanSample]) -> bool:
        if self.odom is None:
            return False
        if self._scans_overdue(t):
            self.amcl.request_update()  # back after a silence: correct at once
        # Matched where the base was when the newest scan was measured; an older scan of the
        # other laser is seen from where the base was at its own time (its mount moved by
        # the odometry between the two). Docs: docs/localization.md §Scan time.
        measured = max(s.t for s in scans)
        self.last_scans_t = t
        self._newest.update((s.device, s) for s in scans)
        if self.odom_t is not None and measured - self.odom_t > ODOMETRY_LATE_S:
            odom = self.carried = self.odometry_guard.carried_on(self.odom, measured - self.odom_t)
            self.late_odometry += 1
            self.last_scans = [s.scan for s in scans]
        else:
            odom = self._odom_at(measured)
            self.last_scans = [self._seen_from(odom, s) for s in scans]
        ran = self.amcl.update(odom, self.last_scans)
        self.updates += int(ran)
        if ran:
            self._judge_fit(self.amcl.last_fit)
            self._teach_calibration()
        return ran

    def _odom_at(self, t: float) -> np.ndarray:
        """The odometry pose at time ``t`` (a scan's or a frame's): looked up in the history,
        the newest after it."""
        assert self.odom is not None
        pose = self.history.at(t)
        return self.odom if pose is None else pose

    def _seen_from(self, odom: np.ndarray, sample: ScanSample) -> RangeScan:
        """``sample``'s scan with its mount where the laser was at the scan's time, in
        ``base_link`` at odometry pose ``odom``."""
        moved = pose_between(odom, self._odom_at(sample.t))
        if not moved.any():
            return sample.scan
        x, y, yaw = se2_compose(moved, sample.scan.mount).tolist()
        return replace(sample.scan, mount=(x, y, yaw))

    def _teach_calibration(self) -> None:
        """The filter's estimate after a correction is the calibration's reference."""
        if self.odom is not None and self.carried is None:
            self.calibration.reference(self.amcl.pose_at(self.odom), self.amcl.estimate.covariance)

    def _judge_fit(self, fit: float) -> None:
        if not math.isfinite(fit):
            return
        average = self._fit_average
        if math.isfinite(average) and fit < POOR_FIT_SHARE * average:
            self.poor_fits += 1  # kept out of the average: it would learn the bad fit
            return
        self._fit_average = (
            fit if math.isnan(average) else average + FIT_AVERAGE_ALPHA * (fit - average)
        )

    def on_vision(self, t: float, result: Any) -> str | None:
        fix = getattr(result, "fix", None)
        if fix is None or self.fusion is None or self.odom is None:
            return None
        # at the odometry of the frame's time: a fix is where the robot was then
        odom = self._odom_now if self.carried is not None else self._odom_at(t)
        # The laser test sees every laser's newest scan (one alone may not tell a pose 30 cm
        # along the robot's path from the right one), each from where the base was then.
        scans = [
            self._seen_from(odom, s)
            for s in self._newest.values()
            if abs(t - s.t) <= SCAN_MAX_AGE_S
        ]
        decision = self.fusion.apply(self.amcl, fix, t, odom, scans)
        if decision in ("fuse", "reset", "confirm", "weigh", "inject"):
            self._teach_calibration()
        return decision

    @property
    def _odom_now(self) -> np.ndarray | None:
        """The odometry pose now: carried on while reports are late, else the last one."""
        return self.odom if self.carried is None else self.carried

    # ------------------------------------------------------------------ outputs

    def pose(self) -> tuple[np.ndarray, np.ndarray]:
        est = self.amcl.estimate
        odom = self._odom_now
        pose = est.pose if odom is None else self.amcl.pose_at(odom)
        return pose, est.covariance

    def status(self) -> dict[str, Any]:
        est = self.amcl.estimate
        sigma = math.sqrt(max(0.0, 0.5 * (est.covariance[0, 0] + est.covariance[1, 1])))
        out: dict[str, Any] = {
            "particles": int(est.particles),
            "clusters": int(est.clusters),
            "sigma_xy_m": round(sigma, 4),
            "updates": self.updates,
            "predictions": self.predictions,
            "late_odometry": self.late_odometry,
            "lost": sigma > self.lost_sigma_m,
            "random_fraction": round(self.amcl.random_fraction, 4),
            "odometry_jumps": self.odometry_guard.jumps,
            "laser_fit": round(float(self.amcl.last_fit), 4)
            if math.isfinite(self.amcl.last_fit)
            else None,
            "poor_fits": self.poor_fits,
            # the kidnap test (edgeloc.core.kidnap): recovering now, and how often it began
            "recovering": self.amcl.lost,
            "recoveries": self.amcl.stats.recoveries,
            "odom_calibration": self.calibration.status(),
        }
        if self.fusion is not None:
            out["fusion"] = self.fusion.counters()
        return out
