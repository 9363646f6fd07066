"""Odometry self-calibration: the simulator's systematic errors are learnt back from
reference poses, bounded and slow, and garbage or outliers cannot push them out."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from edgeloc.core.odom_calibration import (
    OdomCalibrationSettings,
    OdometryCalibrator,
    OdometryErrors,
    correct_step,
)
from edgeloc.sim.odometry import Increments, corrupt_increments, corrupt_odometry
from edgeloc.sim.params import SimOdometrySettings

ON = OdomCalibrationSettings(enabled=True)
BIAS = replace(
    SimOdometrySettings(), scale_error=0.03, rotation_scale_error=0.02, heading_drift=3.0
)


def wander(n: int, rng: np.random.Generator, step: float = 0.05) -> np.ndarray:
    """A true path of ``n`` poses: driving forward with turns both ways."""
    turn = rng.normal(0.0, 0.02, n) + 0.015 * np.sin(np.arange(n) / 250.0)
    yaw = np.cumsum(turn)
    return np.column_stack(
        [np.cumsum(step * np.cos(yaw)), np.cumsum(step * np.sin(yaw)), yaw]
    )  # fmt: skip


def teach(
    cal: OdometryCalibrator,
    truth: np.ndarray,
    odom: np.ndarray,
    rng: np.random.Generator,
    every: int = 4,
    sigma: tuple[float, float] = (0.03, 0.01),
) -> None:
    cov = np.diag([sigma[0] ** 2, sigma[0] ** 2, sigma[1] ** 2])
    for i in range(len(truth)):
        cal.correct(odom[i])
        if i % every == 0:
            noise = rng.normal(0.0, [sigma[0], sigma[0], sigma[1]])
            cal.reference(truth[i] + noise, cov)


def test_correct_step_inverts_the_simulators_systematic_errors():
    rng = np.random.default_rng(3)
    r1, t, r2 = rng.uniform(-0.3, 0.3, 50), rng.uniform(-0.2, 0.2, 50), rng.uniform(-0.3, 0.3, 50)
    exact = replace(SimOdometrySettings.exact(), scale_error=0.04, rotation_scale_error=-0.03,
                    heading_drift=2.5)  # fmt: skip
    out, _ = corrupt_increments(Increments(r1, t, r2), exact, rng)
    errors = OdometryErrors(0.04, -0.03, 2.5)
    for i in range(50):
        got = correct_step(out.rot1[i], out.trans[i], out.rot2[i], errors)
        assert got == pytest.approx((r1[i], t[i], r2[i]), abs=1e-12)


def test_estimates_converge_to_the_simulators_bias():
    rng = np.random.default_rng(1)
    truth = wander(12000, rng)  # 600 m
    odom = corrupt_odometry(truth, BIAS, rng)
    cal = OdometryCalibrator(ON)
    teach(cal, truth, odom, rng)
    e = cal.errors
    assert e.scale_error == pytest.approx(0.03, abs=0.004)
    assert e.rotation_scale_error == pytest.approx(0.02, abs=0.012)
    assert e.heading_drift == pytest.approx(3.0, abs=0.2)
    assert cal.segments > 150 and cal.refused < 0.05 * cal.segments


def test_corrected_odometry_drifts_less_than_the_raw():
    rng = np.random.default_rng(2)
    truth = wander(8000, rng)
    odom = corrupt_odometry(truth, BIAS, rng)
    cal = OdometryCalibrator(ON)
    teach(cal, truth[:6000], odom[:6000], rng)
    # the last 100 m, dead reckoning from a common start: corrected vs raw
    fresh = OdometryCalibrator(ON, initial=cal.errors)
    corrected = np.array([fresh.correct(p) for p in odom[6000:]])

    def drift(track: np.ndarray) -> float:
        rel = track - track[0]
        ref = truth[6000:] - truth[6000]
        # compare shapes in each track's own start frame
        c0, s0 = math.cos(track[0, 2]), math.sin(track[0, 2])
        c1, s1 = math.cos(truth[6000, 2]), math.sin(truth[6000, 2])
        a = np.column_stack([c0 * rel[:, 0] + s0 * rel[:, 1], -s0 * rel[:, 0] + c0 * rel[:, 1]])
        b = np.column_stack([c1 * ref[:, 0] + s1 * ref[:, 1], -s1 * ref[:, 0] + c1 * ref[:, 1]])
        return float(np.hypot(*(a[-1] - b[-1])))

    assert drift(corrected) < 0.3 * drift(odom[6000:])


def test_a_segment_moves_the_estimates_by_at_most_max_step():
    settings = OdomCalibrationSettings(enabled=True, max_step=0.05, min_segment_m=1.0)
    cal = OdometryCalibrator(settings)
    # 2 m straight reported as 2 m with a 10 deg left turn the reference does not see
    cal.correct((0.0, 0.0, 0.0))
    cal.reference((0.0, 0.0, 0.0), None)
    for k in range(1, 41):
        cal.correct((0.05 * k, 0.0, math.radians(0.25) * k))
    assert cal.reference((2.0, 0.0, 0.0), None)
    assert abs(cal.errors.heading_drift) <= 0.05 * settings.max_heading_drift + 1e-9
    assert abs(cal.errors.scale_error) <= 0.05 * settings.max_scale_error + 1e-9
    assert cal.errors.heading_drift > 0  # the right way


def test_outliers_and_garbage_never_push_the_estimates_out_of_bounds():
    settings = ON
    rng = np.random.default_rng(4)
    truth = wander(6000, rng)
    odom = corrupt_odometry(truth, BIAS, rng)
    cal = OdometryCalibrator(settings)
    cov = np.diag([0.03**2, 0.03**2, 0.01**2])
    for i in range(len(truth)):
        raw = odom[i]
        if i % 97 == 0:
            raw = np.array([np.nan, 1.0, np.inf])  # a garbled report
        cal.correct(raw)
        if i % 4:
            continue
        ref = truth[i].copy()
        if i % 40 == 0:
            ref[:2] += rng.uniform(-20.0, 20.0, 2)  # kidnappings, wrong matches
            ref[2] += rng.uniform(-math.pi, math.pi)
        if i % 52 == 0:
            ref[0] = np.nan
        cal.reference(ref, cov)
        x = cal.errors.as_state()
        assert np.all(np.abs(x) <= settings.limits() + 1e-12)
    assert cal.garbage > 0 and cal.refused > 0
    assert cal.errors.heading_drift == pytest.approx(3.0, abs=0.5)
    assert cal.errors.scale_error == pytest.approx(0.03, abs=0.01)


def test_an_unsure_reference_is_no_reference():
    cal = OdometryCalibrator(OdomCalibrationSettings(enabled=True, min_segment_m=1.0))
    cal.correct((0.0, 0.0, 0.0))
    lost = np.diag([4.0, 4.0, 1.0])
    cal.reference((0.0, 0.0, 0.0), lost)
    for k in range(1, 41):
        cal.correct((0.05 * k, 0.0, 0.0))
    assert not cal.reference((1.0, 0.0, 0.5), lost)
    assert cal.segments == 0 and cal._segment is None


def test_restart_drops_the_open_segment():
    cal = OdometryCalibrator(OdomCalibrationSettings(enabled=True, min_segment_m=1.0))
    cal.correct((0.0, 0.0, 0.0))
    cal.reference((0.0, 0.0, 0.0), None)
    for k in range(1, 41):
        cal.correct((0.05 * k, 0.0, 0.0))
    cal.restart()  # e.g. the operator set a new pose 5 m away
    assert not cal.reference((7.0, 0.0, 0.0), None)
    assert cal.segments == 0 and cal.refused == 0


def test_disabled_passes_the_raw_odometry_and_still_learns():
    rng = np.random.default_rng(5)
    truth = wander(4000, rng)
    odom = corrupt_odometry(truth, BIAS, rng)
    cal = OdometryCalibrator(OdomCalibrationSettings(enabled=False))
    cov = np.diag([0.03**2, 0.03**2, 0.01**2])
    for i in range(len(truth)):
        assert np.array_equal(cal.correct(odom[i]), odom[i])
        if i % 4 == 0:
            cal.reference(truth[i], cov)
    assert cal.errors.heading_drift == pytest.approx(3.0, abs=0.4)
    assert cal.status()["enabled"] is False


def test_restore_clamps_to_the_limits_and_ignores_non_finite():
    settings = OdomCalibrationSettings(max_heading_drift=4.0)
    cal = OdometryCalibrator(settings)
    cal.restore(OdometryErrors(0.02, -0.01, 9.0), OdometryErrors(0.001, 0.002, 0.1))
    assert cal.errors.scale_error == pytest.approx(0.02)
    assert cal.errors.heading_drift == pytest.approx(4.0)
    assert cal.sigma().scale_error == pytest.approx(0.001)
    cal.restore(OdometryErrors(math.nan, 0.0, 0.0))
    assert cal.errors.scale_error == pytest.approx(0.02) and cal.garbage == 1
    status = cal.status()
    assert set(status) == {"enabled", "scale_error", "rotation_scale_error", "heading_drift",
                           "segments", "refused"}  # fmt: skip
