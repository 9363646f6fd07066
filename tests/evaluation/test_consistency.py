"""NEES maths on hand-computed vectors, and the summaries the experiment reports."""

from __future__ import annotations

import math

import numpy as np
import pytest

from edgeloc.evaluation.consistency import (
    BAND_1,
    BAND_3,
    ConsistencySamples,
    axis_nees,
    merge,
    nees,
    pose_errors,
    share_in_band,
    summarise,
)


def test_pose_errors_wrap_the_yaw():
    e = pose_errors([[1.0, 2.0, math.pi - 0.1]], [[0.5, 2.5, -math.pi + 0.1]])
    assert e[0] == pytest.approx([0.5, -0.5, -0.2])


def test_nees_of_known_vectors():
    cov = np.diag([1.0, 4.0, 0.01])
    # Each component one sigma off: NEES = 1 + 1 + 1.
    assert nees([[1.0, 2.0, 0.1]], [cov])[0] == pytest.approx(3.0)
    # A correlated covariance: e = (1, 1, 0), P = [[2, 1], [1, 2]] ⊕ 1 → eᵀP⁻¹e = 2/3.
    corr = np.array([[2.0, 1.0, 0.0], [1.0, 2.0, 0.0], [0.0, 0.0, 1.0]])
    assert nees([[1.0, 1.0, 0.0]], [corr])[0] == pytest.approx(2.0 / 3.0)
    # Several rows at once.
    both = nees([[1.0, 2.0, 0.1], [0.0, 0.0, 0.0]], [cov, cov])
    assert both == pytest.approx([3.0, 0.0])


def test_axis_nees_projects_on_the_heading():
    cov = np.diag([0.04, 0.0001, 0.01])  # 20 cm along x, 1 cm along y
    e = [[0.2, 0.01, 0.0]]
    along, across = axis_nees(e, [cov], [0.0])
    assert along[0] == pytest.approx(1.0) and across[0] == pytest.approx(1.0)
    # Heading north: along is y, across is -x.
    along, across = axis_nees(e, [cov], [math.pi / 2])
    assert along[0] == pytest.approx(0.01**2 / 0.0001)
    assert across[0] == pytest.approx(0.2**2 / 0.04)
    # 45°: along = (0.2 + 0.01)/sqrt(2), its variance (0.04 + 0.0001) / 2.
    along, _ = axis_nees(e, [cov], [math.pi / 4])
    assert along[0] == pytest.approx((0.21**2 / 2) / (0.0401 / 2))


def test_share_in_band_counts_both_edges():
    values = [0.1, BAND_3[0], 1.0, BAND_3[1], 20.0]
    assert share_in_band(values, BAND_3) == pytest.approx(3 / 5)
    assert math.isnan(share_in_band([], BAND_1))


def test_summarise_a_consistent_and_an_overconfident_filter():
    rng = np.random.default_rng(0)
    n = 4000
    sigma = np.array([0.1, 0.02, 0.01])
    cov = np.diag(sigma**2)
    truth = np.zeros((n, 3))
    honest = ConsistencySamples()
    proud = ConsistencySamples()
    for err in rng.standard_normal((n, 3)) * sigma:
        honest.add((0.0, 0.0, 0.0), -err, cov)
        proud.add((0.0, 0.0, 0.0), -err, cov / 100.0)  # claims 10x less spread
    good, bad = summarise(honest), summarise(proud)
    assert good["ticks"] == bad["ticks"] == n == len(truth)
    assert good["in_band"] == pytest.approx(0.95, abs=0.015)
    assert good["in_band_along"] == pytest.approx(0.95, abs=0.015)
    assert good["median_nees"] == pytest.approx(2.366, rel=0.05)  # chi2(3) median
    assert bad["in_band"] < 0.1 and bad["above_band"] > 0.9
    # the position error over the ticks: the mean of a 2-D Gaussian's norm, and its largest
    planar = np.hypot(*(rng.standard_normal((2, 200_000)) * sigma[:2, None]))
    assert good["track_mean_m"] == pytest.approx(planar.mean(), rel=0.03)
    assert 2.5 * good["track_mean_m"] < good["track_max_m"] < 0.6
    merged = merge([good, bad])
    assert merged["ticks"] == 2 * n
    assert merged["in_band"] == pytest.approx((good["in_band"] + bad["in_band"]) / 2, abs=1e-4)
    assert merged["worst_in_band"] == bad["in_band"]
    assert merged["track_max_m"] == max(good["track_max_m"], bad["track_max_m"])
    assert summarise(ConsistencySamples()) == {"ticks": 0}
