"""The particles policy: landmark likelihood on the particles, tempering, injection, vetoes."""

from __future__ import annotations

import math

import numpy as np
import pytest
from fakes.synthetic_maps import office, scan_at

from edgeloc.core.amcl import Amcl, AmclSettings
from edgeloc.core.fusion import FusionSettings, LandmarkFix, LandmarkFusion
from edgeloc.core.kalman import KalmanSettings
from edgeloc.core.landmark_model import CodeView
from edgeloc.core.resample import effective_sample_size

TRUTH = np.array([3.0, 3.0, 0.3])
# what the vision reports for one code seen from nearly below: a few millimetres
VISION_COV = np.diag([0.003**2, 0.003**2, math.radians(0.2) ** 2])
BELOW = (CodeView(0.1, 0.0, 2.0, 0.05),)


def _fusion(**kw) -> LandmarkFusion:
    return LandmarkFusion(
        FusionSettings(policy="particles", **kw), KalmanSettings(), np.random.default_rng(9)
    )


def _fix(pose, t=0.0, payloads=("A",)) -> LandmarkFix:
    return LandmarkFix(tuple(pose), VISION_COV, len(payloads), t, payloads, BELOW)


def _amcl(cov, n: int = 2000, seed: int = 3) -> tuple[Amcl, list]:
    grid = office()
    amcl = Amcl(grid, AmclSettings(min_particles=n, max_particles=n), np.random.default_rng(seed))
    amcl.reset(TRUTH, cov)
    return amcl, [scan_at(grid, TRUTH)]


def _converged() -> tuple[Amcl, list]:
    amcl, scans = _amcl(np.diag([0.01**2, 0.01**2, 0.002]), n=500)
    for _ in range(3):
        amcl.request_update()
        amcl.update(TRUTH, scans)
    return amcl, scans


def test_a_genuine_fix_pulls_an_uncertain_cloud_to_it():
    amcl, scans = _amcl(np.diag([0.15**2, 0.15**2, 0.05**2]))
    fusion = _fusion()
    fix = TRUTH + np.array([0.05, -0.03, 0.0])
    before = amcl.estimate.pose.copy()
    decision = fusion.apply(amcl, _fix(fix), TRUTH, scans)
    assert decision.action == "weigh"
    assert decision.reason.startswith("landmark likelihood (exponent 1.00, support ")
    after = amcl.estimate
    # The model's σ is ~3 cm against the cloud's 15: the estimate lands near the fix.
    assert np.hypot(*(after.pose[:2] - fix[:2])) < 0.02
    assert np.hypot(*(before[:2] - fix[:2])) > 0.04
    assert math.sqrt(after.covariance[0, 0]) < 0.05
    assert fusion.counts["weigh"] == 1 and fusion.counts["weigh: landmark likelihood"] == 1


def test_a_forged_fix_30_cm_off_the_lasers_contradict_does_not_move_a_converged_cloud():
    amcl, scans = _converged()
    before = amcl.estimate.pose.copy()
    fusion = _fusion()
    forged = TRUTH + np.array([0.3, 0.0, 0.0])
    for i in range(60):  # two seconds of a code under the camera
        fusion.apply(amcl, _fix(forged, t=i / 30.0), TRUTH, scans)
    moved = np.hypot(*(amcl.estimate.pose[:2] - before[:2]))
    assert moved < 0.03
    assert fusion.counts["reject: the laser fits worse at the fix"] == 60
    assert fusion.counts["weigh"] == 0 and fusion.counts["inject"] == 0
    assert fusion.decisions[-1].reason.startswith("the laser fits worse at the fix (")


def test_a_global_cloud_converges_to_the_fix_at_once():
    grid = office()
    amcl = Amcl(
        grid, AmclSettings(min_particles=2000, max_particles=2000), np.random.default_rng(5)
    )
    scans = [scan_at(grid, TRUTH)]
    assert min(amcl.particles[:, 0].std(), amcl.particles[:, 1].std()) > 1.5  # all over
    fusion = _fusion()
    decision = fusion.apply(amcl, _fix(TRUTH), TRUTH, scans)
    assert decision.action == "inject"
    assert decision.reason.startswith("no particles at the fix, the laser fits as well there (")
    est = amcl.estimate
    assert np.hypot(*(est.pose[:2] - TRUTH[:2])) < 0.03
    assert abs(est.pose[2] - TRUTH[2]) < math.radians(2.0)
    # A bounded share: inject_share of the particles, the lightest ones.
    near = np.hypot(*(amcl.particles[:, :2] - TRUTH[:2]).T) < 0.15
    assert 200 <= near.sum() < 260
    assert fusion.counts["inject"] == 1


def test_an_outlier_fix_without_scans_does_not_zero_the_weights():
    amcl, _ = _converged()
    before = amcl.estimate.pose.copy()
    ess_before = effective_sample_size(amcl.weights)
    fusion = _fusion()
    wild = TRUTH + np.array([4.0, 2.5, 1.0])  # a misread: far from every particle
    decision = fusion.apply(amcl, _fix(wild), TRUTH, None)
    assert decision.action == "weigh"
    assert fusion.counts["weigh: no particles at the fix, not injected: no scans"] == 1
    w = amcl.weights
    assert np.all(np.isfinite(w)) and w.sum() == pytest.approx(1.0)
    # Every particle sits beyond the outlier term: the weights keep their shape.
    assert effective_sample_size(w) == pytest.approx(ess_before, rel=0.05)
    assert amcl.estimate.pose == pytest.approx(before, abs=0.005)


def test_frames_of_the_same_code_are_tempered_and_a_new_code_is_not():
    amcl, _ = _amcl(np.diag([0.15**2, 0.15**2, 0.05**2]))
    fusion = _fusion(weigh_interval_s=10.0, weigh_distance=1.0)
    fix = TRUTH + np.array([0.05, 0.0, 0.0])
    log_w0 = np.log(amcl.weights)
    fusion.apply(amcl, _fix(fix, t=0.0), TRUTH)
    first = np.log(amcl.weights) - log_w0
    for i in range(1, 31):  # one more second at 30 Hz, standing still
        fusion.apply(amcl, _fix(fix, t=i / 30.0), TRUTH)
    total = np.log(amcl.weights) - log_w0
    # The first frame weighs fully; the next 30 add 30 x (1/30 s) / 10 s = 0.1 of it.
    slope = np.polyfit(first - first.mean(), total - total.mean(), 1)[0]
    assert slope == pytest.approx(1.1, abs=0.01)
    details = [d.reason for d in fusion.decisions]
    assert "exponent 1.00" in details[0]
    assert "exponent 0.00" in details[1]
    # Another code's placement error is its own: it weighs fully at once.
    decision = fusion.apply(amcl, _fix(fix, t=1.05, payloads=("B",)), TRUTH)
    assert "exponent 1.00" in decision.reason


def test_driving_renews_a_code_faster_than_standing():
    amcl, _ = _amcl(np.diag([0.15**2, 0.15**2, 0.05**2]))
    fusion = _fusion(weigh_interval_s=10.0, weigh_distance=1.0)
    fusion.apply(amcl, _fix(TRUTH, t=0.0), TRUTH)
    # 0.5 s later, 0.3 m further: 0.05 + 0.3 of a measurement.
    moved = TRUTH + np.array([0.3, 0.0, 0.0])
    decision = fusion.apply(amcl, _fix(moved, t=0.5), moved)
    assert "exponent 0.35" in decision.reason


def test_an_injection_waits_for_inject_interval_s():
    grid = office()
    amcl = Amcl(
        grid, AmclSettings(min_particles=1000, max_particles=1000), np.random.default_rng(2)
    )
    wrong = TRUTH + np.array([1.2, 0.8, 0.0])  # kidnapped: the belief 1.4 m away
    amcl.reset(wrong, np.diag([0.01**2, 0.01**2, 0.002]))
    scans = [scan_at(grid, TRUTH)]
    # One particle per injection, and an outlier term so wide that the fix hardly favours it:
    # the cloud keeps having no support at the fix.
    fusion = _fusion(inject_share=0.001, inject_interval_s=1.0, outlier_chi2=0.1)
    actions = [fusion.apply(amcl, _fix(TRUTH, t=t), wrong, scans).action for t in (0.0, 0.5, 1.0)]
    assert actions == ["inject", "weigh", "inject"]
    why = "weigh: no particles at the fix, not injected: injected a moment ago"
    assert fusion.counts[why] == 1
    assert fusion.counts["inject"] == 2
