"""The particles policy's landmark observation model: geometry, covariance, likelihood."""

from __future__ import annotations

import math

import numpy as np
import pytest

from edgeloc.core.landmark_model import (
    CodeView,
    ModelSigmas,
    code_covariance,
    code_view,
    log_likelihood,
    mahalanobis2,
    observation_covariance,
)

SIGMAS = ModelSigmas(placement_xy_m=0.03, placement_yaw_rad=math.radians(1.0), tilt_rad=0.005)


def test_code_view_hand_values():
    # A code 2.3 m above a camera 0.7 m up, 1.5 m ahead of a robot facing +y.
    view = code_view((1.0, 2.0, math.pi / 2), (1.0, 3.5, 3.0), (0.0, 0.0, 0.7))
    assert (view.offset_x, view.offset_y) == pytest.approx((0.0, -1.5))
    assert view.range_m == pytest.approx(math.hypot(1.5, 2.3))
    assert view.view_rad == pytest.approx(math.atan2(1.5, 2.3))
    # The camera's own offset on the robot counts for the line of sight, not the offset.
    ahead = code_view((0.0, 0.0, 0.0), (1.0, 0.0, 2.7), (1.0, 0.0, 0.7))
    assert (ahead.offset_x, ahead.range_m, ahead.view_rad) == pytest.approx((-1.0, 2.0, 0.0))


def test_placement_heading_error_moves_the_robot_by_the_distance_across():
    # Tilt off: the heading error alone turns the robot about the code.
    sigmas = ModelSigmas(0.0, math.radians(1.0), 0.0)
    cov = code_covariance(CodeView(2.0, 0.0, 2.0, 0.0), sigmas)
    lever = 2.0 * math.radians(1.0)
    assert math.sqrt(cov[1, 1]) == pytest.approx(lever)  # across the offset
    assert cov[0, 0] == pytest.approx(0.0, abs=1e-12)  # not along it
    assert cov[1, 2] == pytest.approx(2.0 * math.radians(1.0) ** 2)  # same error, correlated


def test_covariance_grows_with_range_and_viewing_angle():
    def sigma_xy(d: float, h: float = 2.0) -> tuple[float, float]:
        view = CodeView(d, 0.0, math.hypot(d, h), math.atan2(d, h))
        cov = code_covariance(view, SIGMAS)
        return math.sqrt(cov[0, 0]), math.sqrt(cov[1, 1])  # along, across the offset

    near, mid, far = sigma_xy(0.2), sigma_xy(1.5), sigma_xy(3.0)
    assert near[0] < mid[0] < far[0] and near[1] < mid[1] < far[1]
    # Along the line of sight the tilt term is r ε / cos(view): at 3 m out, 2 m up,
    # sqrt(0.03² + (3.6 · 0.005 / 0.555)²).
    r, cos_view = math.hypot(3.0, 2.0), 2.0 / math.hypot(3.0, 2.0)
    assert far[0] == pytest.approx(math.hypot(0.03, r * 0.005 / cos_view))
    # The same range seen more obliquely (a lower code further out) is worse along.
    steep = code_covariance(CodeView(1.0, 0.0, 3.0, math.asin(1.0 / 3.0)), SIGMAS)
    oblique = code_covariance(CodeView(2.9, 0.0, 3.0, math.asin(2.9 / 3.0)), SIGMAS)
    assert oblique[0, 0] > steep[0, 0]


def test_two_codes_combine_as_independent_measurements():
    fix_cov = np.diag([1e-6, 1e-6, 1e-8])
    view = CodeView(0.0, 0.0, 2.0, 0.0)
    one = observation_covariance(fix_cov, [view], SIGMAS)
    two = observation_covariance(fix_cov, [view, view], SIGMAS)
    model = one - fix_cov
    assert two - fix_cov == pytest.approx(model / 2.0)
    # Without views the code is taken as seen from straight below (no lever, no tilt).
    bare = observation_covariance(fix_cov, [], SIGMAS)
    assert bare[0, 0] == pytest.approx(1e-6 + 0.03**2)


def test_likelihood_peaks_at_the_fix_and_has_an_outlier_floor():
    cov = np.diag([0.05**2, 0.05**2, math.radians(2.0) ** 2])
    fix = np.array([3.0, 3.0, 0.3])
    xs = np.linspace(2.5, 3.5, 101)
    poses = np.column_stack([xs, np.full_like(xs, 3.0), np.full_like(xs, 0.3)])
    ll = log_likelihood(mahalanobis2(poses, fix, cov), outlier_d2=16.0)
    assert xs[int(np.argmax(ll))] == pytest.approx(3.0)
    # Beyond the outlier distance every pose scores about the same: log(exp(-8)).
    far = log_likelihood(np.array([100.0, 1e6]), 16.0)
    assert far == pytest.approx([-8.0, -8.0], abs=1e-6)
    assert np.all(np.isfinite(far))
    # Tempering scales the log-likelihood.
    assert log_likelihood(np.array([4.0]), 16.0, 0.25) == pytest.approx(
        0.25 * np.logaddexp(-2.0, -8.0)
    )


def test_mahalanobis_wraps_yaw():
    cov = np.eye(3) * 0.01
    d2 = mahalanobis2(np.array([[0.0, 0.0, math.pi - 0.05]]), [0.0, 0.0, -math.pi + 0.05], cov)
    assert d2 == pytest.approx([0.1**2 / 0.01])
