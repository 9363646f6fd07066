"""Odometry self-calibration: the wheels' systematic errors, learnt online and taken out.

:class:`OdometryCalibrator` corrects every odometry pose (:meth:`~OdometryCalibrator.correct`;
when ``enabled``, else it passes it untouched) by the current :class:`OdometryErrors`, in the
simulator's units (``sim.odometry``: distance scale, turn scale, heading drift in deg/m applied
half before and half after each step). It learns them from reference poses
(:meth:`~OdometryCalibrator.reference`: the filter's estimate after a laser update or a
landmark fix) over segments of at least ``min_segment_m``: a three-state Kalman filter with
forgetting over ``memory_m``, its steps capped at ``max_step`` of the limits, segments
disagreeing by more than ``outlier_sigma`` refused, estimates clamped to the limits. Pure: no
I/O, no clock. Method and measurements: docs/odometry-calibration.md.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from edgeloc.schema import key, section

# below this translation (m) a step is a pure rotation (as sim.odometry and AMCL)
_MIN_TRANS = 1e-4
# odometry noise accumulated within a segment besides the systematic errors (random per-report
# noise and slip, per metre driven): keeps long segments from looking exact
_TURN_VAR_PER_M = math.radians(0.5) ** 2
_DIST_VAR_PER_M = 0.01**2


@section("odom_calibration", "Odometry self-calibration from laser matches and landmark fixes")
@dataclass(frozen=True)
class OdomCalibrationSettings:
    enabled: bool = key(
        False,
        "correct the odometry by the learnt systematic errors before the motion model (off: "
        "they are still learnt, shown and saved; on pays in plain corridors and costs ~2 mm "
        "in the furnished default world: docs/odometry-calibration.md)",
    )
    min_segment_m: float = key(
        3.0, "learn only from segments of at least this much driving", unit="m", minimum=0.1
    )
    memory_m: float = key(
        300.0, "evidence fades over this much driving (forgetting)", unit="m", minimum=1.0
    )
    max_step: float = key(
        0.05,
        "one segment moves an estimate by at most this share of its limit (the gain)",
        minimum=0.001,
        maximum=1.0,
    )
    outlier_sigma: float = key(
        3.0, "refuse a segment that disagrees by more than this many sigma", minimum=1.0
    )
    max_scale_error: float = key(
        0.1, "limit of the distance scale error (0.03 = reports 3 % too far)", minimum=0.0,
        maximum=0.5,
    )  # fmt: skip
    max_rotation_scale_error: float = key(
        0.1, "limit of the turn scale error", minimum=0.0, maximum=0.5
    )
    max_heading_drift: float = key(
        5.0, "limit of the heading drift per metre driven", unit="deg/m", minimum=0.0
    )
    reference_sigma_m: float = key(
        0.05, "assumed position error of a reference pose, at least", unit="m", minimum=0.001
    )
    reference_sigma_deg: float = key(
        1.0, "assumed heading error of a reference pose, at least", unit="deg", minimum=0.01
    )
    max_reference_sigma_m: float = key(
        0.25, "no reference while the filter is less sure than this", unit="m", minimum=0.001
    )

    def limits(self) -> np.ndarray:
        """The limits in state units: scale, turn scale, drift in rad/m."""
        return np.array(
            [
                self.max_scale_error,
                self.max_rotation_scale_error,
                math.radians(self.max_heading_drift),
            ]
        )


@dataclass(frozen=True)
class OdometryErrors:
    """Systematic odometry errors, as ``sim.odometry`` applies them."""

    scale_error: float = 0.0  # reported distance / true distance - 1
    rotation_scale_error: float = 0.0  # reported turn / true turn - 1
    heading_drift: float = 0.0  # deg per metre driven, + = to the left

    def as_state(self) -> np.ndarray:
        return np.array(
            [self.scale_error, self.rotation_scale_error, math.radians(self.heading_drift)]
        )

    @classmethod
    def from_state(cls, x: Sequence[float]) -> OdometryErrors:
        return cls(float(x[0]), float(x[1]), math.degrees(float(x[2])))


def decompose(step: Sequence[float]) -> tuple[float, float, float]:
    """``(rot1, trans, rot2)`` of one robot-frame step; backwards is a negative ``trans``."""
    dx, dy, dth = float(step[0]), float(step[1]), float(step[2])
    trans = math.hypot(dx, dy)
    if dx < 0:
        trans, dx, dy = -trans, -dx, -dy
    rot1 = 0.0 if abs(trans) < _MIN_TRANS else math.atan2(dy, dx)
    return rot1, trans, _wrap(dth - rot1)


def correct_step(
    rot1: float, trans: float, rot2: float, errors: OdometryErrors
) -> tuple[float, float, float]:
    """The true step for a reported one: ``sim.odometry.corrupt_increments`` inverted."""
    true_trans = trans / (1.0 + errors.scale_error)
    half_drift = 0.5 * math.radians(errors.heading_drift) * abs(true_trans)
    turn_scale = 1.0 + errors.rotation_scale_error
    return (rot1 - half_drift) / turn_scale, true_trans, (rot2 - half_drift) / turn_scale


def _wrap(a: float) -> float:
    return (a + math.pi) % (2.0 * math.pi) - math.pi


def _compose(pose: np.ndarray, rot1: float, trans: float, rot2: float) -> np.ndarray:
    heading = pose[2] + rot1
    return np.array(
        [
            pose[0] + trans * math.cos(heading),
            pose[1] + trans * math.sin(heading),
            _wrap(pose[2] + rot1 + rot2),
        ]
    )


def _between(a: np.ndarray, b: np.ndarray) -> tuple[float, float, float]:
    c, s = math.cos(a[2]), math.sin(a[2])
    dx, dy = b[0] - a[0], b[1] - a[1]
    return c * dx + s * dy, -s * dx + c * dy, _wrap(b[2] - a[2])


@dataclass
class _Segment:
    reference: np.ndarray  # map pose at the start
    corrected: np.ndarray  # corrected odometry pose at the start
    turn: float = 0.0  # raw reported turn since the start (unwrapped)
    distance: float = 0.0  # raw reported distance since the start


class OdometryCalibrator:
    """Raw (guarded) odometry poses in, corrected ones out; reference poses teach it."""

    def __init__(
        self, settings: OdomCalibrationSettings, initial: OdometryErrors | None = None
    ) -> None:
        self.settings = settings
        self._limits = settings.limits()
        # prior: half the limits is one sigma (an untested wheel can be anywhere inside)
        self._prior = np.diag((0.5 * np.maximum(self._limits, 1e-9)) ** 2)
        self.x = np.zeros(3)
        self.P = self._prior.copy()
        self.segments = 0  # segments learnt from
        self.refused = 0  # segments refused as outliers
        self.garbage = 0  # non-finite odometry or reference poses ignored
        self.distance_m = 0.0  # raw distance seen
        self.errors = OdometryErrors()
        if initial is not None:
            self.restore(initial)
        self._raw: np.ndarray | None = None
        self.corrected: np.ndarray | None = None
        self._segment: _Segment | None = None

    # ------------------------------------------------------------------ correcting

    def correct(self, raw: Sequence[float]) -> np.ndarray:
        """The corrected odometry pose for the raw pose ``raw`` (both in their own frames).

        The first pose passes unchanged; every later step is corrected by the current
        estimates and accumulated. Disabled: ``raw`` itself (the estimates are still learnt,
        to be shown)."""
        pose = np.asarray(raw, dtype=np.float64).reshape(3)
        if not np.all(np.isfinite(pose)):
            self.garbage += 1
            return self.corrected.copy() if self.corrected is not None else pose.copy()
        if self._raw is None or self.corrected is None:
            self._raw, self.corrected = pose.copy(), pose.copy()
            return pose.copy()
        rot1, trans, rot2 = decompose(_between(self._raw, pose))
        self._raw = pose.copy()
        self.distance_m += abs(trans)
        if self._segment is not None:
            self._segment.turn += rot1 + rot2
            self._segment.distance += abs(trans)
        if not self.settings.enabled:  # learn, but pass the raw odometry on untouched
            self.corrected = pose.copy()
            return pose.copy()
        self.corrected = _compose(self.corrected, *correct_step(rot1, trans, rot2, self.errors))
        return self.corrected.copy()

    # ------------------------------------------------------------------ learning

    def restart(self) -> None:
        """The belief was moved from outside (a new pose, global localization): the open
        segment's start is no reference any more."""
        self._segment = None

    def reference(self, pose: Sequence[float], covariance: np.ndarray | None = None) -> bool:
        """Where the robot is (map frame) at the last corrected pose, per the filter.

        Opens a segment, or closes the open one if it is long enough and learns from it;
        True if it learnt. A reference the filter is unsure of (or non-finite) is skipped."""
        if self.corrected is None:
            return False
        ref = np.asarray(pose, dtype=np.float64).reshape(3)
        cov = None if covariance is None else np.asarray(covariance, dtype=np.float64)
        if not np.all(np.isfinite(ref)) or (cov is not None and not np.all(np.isfinite(cov))):
            self.garbage += 1
            return False
        var_xy, var_yaw = self._reference_variance(cov)
        if math.sqrt(var_xy) > self.settings.max_reference_sigma_m:
            return False
        segment = self._segment
        if segment is None:
            self._segment = _Segment(ref.copy(), self.corrected.copy())
            return False
        if segment.distance < self.settings.min_segment_m:
            return False
        self._segment = _Segment(ref.copy(), self.corrected.copy())
        return self._learn(segment, ref, var_xy, var_yaw)

    def _reference_variance(self, cov: np.ndarray | None) -> tuple[float, float]:
        s = self.settings
        var_xy = s.reference_sigma_m**2
        var_yaw = math.radians(s.reference_sigma_deg) ** 2
        if cov is not None and cov.shape == (3, 3):
            var_xy = max(var_xy, 0.5 * float(cov[0, 0] + cov[1, 1]))
            var_yaw = max(var_yaw, float(cov[2, 2]))
        return var_xy, var_yaw

    def _learn(self, seg: _Segment, ref: np.ndarray, var_xy: float, var_yaw: float) -> bool:
        assert self.corrected is not None
        true_distance = seg.distance / (1.0 + self.errors.scale_error)
        applied = 1.0 + self.errors.scale_error if self.settings.enabled else 1.0
        turn_error = _wrap(seg.turn - _wrap(ref[2] - seg.reference[2]))
        true_turn = seg.turn - turn_error
        chord_ref = math.hypot(*(ref[:2] - seg.reference[:2]))
        # the corrected path has the applied scale taken out: put it back for the raw chord
        chord_raw = applied * math.hypot(*(self.corrected[:2] - seg.corrected[:2]))
        z = np.array([chord_raw - chord_ref, turn_error])
        H = np.array([[chord_ref, 0.0, 0.0], [0.0, true_turn, true_distance]])
        R = np.diag(
            [
                2.0 * var_xy + _DIST_VAR_PER_M * true_distance,
                2.0 * var_yaw + _TURN_VAR_PER_M * true_distance,
            ]
        )
        self._forget(true_distance)
        nu = z - H @ self.x
        S = H @ self.P @ H.T + R
        if np.any(np.abs(nu) > self.settings.outlier_sigma * np.sqrt(np.diag(S))):
            self.refused += 1
            return False
        K = self.P @ H.T @ np.linalg.inv(S)
        step = K @ nu
        cap = self.settings.max_step * self._limits
        # a smaller gain than the optimal one, kept consistent (Joseph form)
        ratio = np.abs(step) / np.maximum(cap, 1e-12)
        alpha = min(1.0, 1.0 / float(ratio.max())) if ratio.max() > 0 else 1.0
        K = alpha * K
        A = np.eye(3) - K @ H
        self.P = A @ self.P @ A.T + K @ R @ K.T
        self.P = 0.5 * (self.P + self.P.T)
        self.x = np.clip(self.x + K @ nu, -self._limits, self._limits)
        self.errors = OdometryErrors.from_state(self.x)
        self.segments += 1
        return True

    def _forget(self, distance: float) -> None:
        """Old evidence fades with driving, never beyond the prior."""
        self.P = self.P * math.exp(distance / self.settings.memory_m)
        d = np.sqrt(np.diag(self.P) / np.diag(self._prior))
        shrink = np.where(d > 1.0, 1.0 / np.maximum(d, 1e-12), 1.0)
        self.P = self.P * np.outer(shrink, shrink)

    # ------------------------------------------------------------------ state

    def sigma(self) -> OdometryErrors:
        """One standard deviation of each estimate."""
        return OdometryErrors.from_state(np.sqrt(np.maximum(np.diag(self.P), 0.0)))

    def restore(self, errors: OdometryErrors, sigma: OdometryErrors | None = None) -> None:
        """Start from saved estimates (clamped to the limits; non-finite ones ignored)."""
        x = errors.as_state()
        if not np.all(np.isfinite(x)):
            self.garbage += 1
            return
        self.x = np.clip(x, -self._limits, self._limits)
        self.errors = OdometryErrors.from_state(self.x)
        if sigma is not None:
            s = sigma.as_state()
            if np.all(np.isfinite(s)):
                var = np.minimum(s**2, np.diag(self._prior))
                self.P = np.diag(np.maximum(var, 1e-12))

    def status(self) -> dict[str, float | int | bool]:
        """The estimates and counters, for the status record."""
        e = self.errors
        return {
            "enabled": self.settings.enabled,
            "scale_error": round(e.scale_error, 5),
            "rotation_scale_error": round(e.rotation_scale_error, 5),
            "heading_drift": round(e.heading_drift, 4),
            "segments": self.segments,
            "refused": self.refused,
        }
