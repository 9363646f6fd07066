"""AMCL building blocks against hand-computed values, then the filter on synthetic maps."""

from __future__ import annotations

import math

import numpy as np
import pytest
from fakes.synthetic_maps import office, scan_at, two_laser_scans

from edgeloc.core import kld, resample
from edgeloc.core.amcl import Amcl, AmclSettings, best_cluster_estimate, sample_free_poses
from edgeloc.core.map import OCCUPIED, OccupancyMap
from edgeloc.core.motion_model import decompose, noise_std, sample_motion
from edgeloc.core.sensor_model import (
    LikelihoodField,
    RangeScan,
    beam_endpoints,
    subsample_indices,
)

# ----------------------------------------------------------------------------- motion


def test_decompose_forward_left_turn():
    # From (0,0,0) to (1,1,pi/2): turn 45° left, drive sqrt(2), turn another 45°.
    rot1, trans, rot2 = decompose([0, 0, 0], [1, 1, math.pi / 2])
    assert (rot1, trans, rot2) == pytest.approx((math.pi / 4, math.sqrt(2), math.pi / 4))


def test_decompose_is_in_the_old_pose_frame_and_ignores_tiny_moves():
    rot1, trans, rot2 = decompose([2, 3, math.pi / 2], [2, 4, math.pi / 2])
    assert (rot1, trans, rot2) == pytest.approx((0.0, 1.0, 0.0))
    assert decompose([0, 0, 0], [0.001, 0.001, 0.3]) == pytest.approx(
        (0.0, math.hypot(1e-3, 1e-3), 0.3)
    )


def test_noise_std_hand_values_and_backwards_motion():
    # rot1 = 0.1, trans = 0.5, rot2 = -0.2, alphas (0.1, 0.2, 0.3, 0.4):
    s1, st, s2 = noise_std(0.1, 0.5, -0.2, (0.1, 0.2, 0.3, 0.4))
    assert s1 == pytest.approx(math.sqrt(0.1 * 0.01 + 0.2 * 0.25))
    assert st == pytest.approx(math.sqrt(0.3 * 0.25 + 0.4 * (0.01 + 0.04)))
    assert s2 == pytest.approx(math.sqrt(0.1 * 0.04 + 0.2 * 0.25))
    # Driving straight backwards is rot1 = pi, which must not count as a half turn.
    back = noise_std(math.pi, 0.5, -math.pi, (1.0, 0.0, 0.0, 0.0))
    assert back == pytest.approx((0.0, 0.0, 0.0), abs=1e-12)


def test_sample_motion_noise_free_is_exact_and_noise_has_the_model_spread():
    rng = np.random.default_rng(0)
    start = np.array([[1.0, 2.0, math.pi / 2]])
    moved = sample_motion(start, [0, 0, 0], [1, 0, 0], (0, 0, 0, 0), rng)
    assert moved[0] == pytest.approx([1.0, 3.0, math.pi / 2])
    many = sample_motion(np.zeros((20000, 3)), [0, 0, 0], [1, 0, 0], (0, 0, 0.04, 0), rng)
    assert many[:, 0].mean() == pytest.approx(1.0, abs=0.005)
    assert many[:, 0].std() == pytest.approx(0.2, rel=0.03)  # sqrt(0.04 · 1²)
    assert np.all(many[:, 2] == 0.0)


# ----------------------------------------------------------------------------- sensor


def _wall_map() -> OccupancyMap:
    occ = np.zeros((100, 100), dtype=np.int8)
    occ[:, 60] = OCCUPIED  # wall: cells at x ∈ [3.0, 3.05), centres x = 3.025
    return OccupancyMap(occ, 0.05)


def test_beam_log_likelihood_hand_values():
    model = LikelihoodField(
        _wall_map(), z_hit=0.5, z_rand=0.5, sigma_hit=0.2, max_dist=2.0, range_max=10.0
    )
    d = np.array([0.0, 0.2, 5.0])
    expected = np.log(0.5 * np.exp(-(np.minimum(d, 2.0) ** 2) / 0.08) + 0.05)
    assert model.beam_log_likelihood(d, 10.0) == pytest.approx(expected)


def test_subsampling_and_invalid_beams():
    assert subsample_indices(361, 5).tolist() == [0, 90, 180, 270, 360]
    assert subsample_indices(3, 60).tolist() == [0, 1, 2]
    scan = RangeScan(np.array([1.0, np.nan, 30.0, 0.0, 2.0]), 0.0, math.pi / 2, 10.0)
    ends = beam_endpoints(scan, 60)
    assert ends == pytest.approx(np.array([[1.0, 0.0], [2.0, 0.0]]), abs=1e-6)  # 4π/2 = 2π


def test_mount_pose_moves_the_end_points():
    scan = RangeScan(np.array([1.0]), 0.0, 0.0, 10.0, mount=(-0.25, 0.0, math.pi))
    assert beam_endpoints(scan, 60) == pytest.approx(np.array([[-1.25, 0.0]]), abs=1e-6)


def test_log_likelihood_of_poses_against_a_wall():
    grid = _wall_map()
    model = LikelihoodField(grid, z_hit=0.5, z_rand=0.5, sigma_hit=0.2, max_dist=2.0)
    # One beam straight ahead, 2.0 m. From x = 1.025 it ends on the wall's cell centre.
    scan = RangeScan(np.array([2.0]), 0.0, 0.0, 10.0)
    prepared = [(scan, beam_endpoints(scan, 60))]
    poses = np.array([[1.025, 2.5, 0.0], [0.925, 2.5, 0.0], [1.025, 2.5, math.pi], [1.0, 6.0, 0]])
    ll, beams = model.log_likelihood(poses, prepared)
    assert beams == 1
    hit = math.log(0.5 + 0.05)
    off = math.log(0.5 * math.exp(-(0.1**2) / 0.08) + 0.05)
    flat = math.log(0.5 * math.exp(-(2.0**2) / 0.08) + 0.05)
    # The third looks backwards (3 m from the wall, clipped to max_dist); the fourth sits
    # off the map (y = 6 m): end point off the map and the pose penalised.
    assert ll[:3] == pytest.approx([hit, off, flat], abs=1e-5)
    assert ll[3] == pytest.approx(flat - 10.0, abs=1e-5)


# ----------------------------------------------------------------------------- resampling, KLD


def test_low_variance_keeps_proportions_exactly():
    rng = np.random.default_rng(3)
    idx = resample.low_variance([0.5, 0.25, 0.25, 0.0], 8, rng)
    assert np.bincount(idx, minlength=4).tolist() == [4, 2, 2, 0]


def test_normalise_log_weights_handles_huge_and_infinite_values():
    w = resample.normalise_log_weights([-1000.0, -1000.0 + math.log(3), -np.inf])
    assert w == pytest.approx([0.25, 0.75, 0.0])
    assert resample.effective_sample_size([1, 1, 1, 1]) == pytest.approx(4.0)


def test_kld_bound_hand_value():
    # k = 11, err = 0.05, z = 0.99 (quantile 2.3263):
    q = 2.3263478740408408
    b = 2 / (9 * 10)
    expected = math.ceil(10 / 0.1 * (1 - b + math.sqrt(b) * q) ** 3)
    assert kld.kld_bound(11, 0.05, 0.99) == expected
    assert kld.kld_bound(1, 0.05, 0.99) == 1


def test_kld_count_stops_when_bins_are_covered():
    keys = np.zeros(1000, dtype=np.int64)  # all samples in one bin
    assert kld.kld_count(keys, 0.05, 0.99, 50, 1000) == 50
    spread = np.arange(1000)  # every sample a new bin: never satisfied
    assert kld.kld_count(spread, 0.05, 0.99, 50, 1000) == 1000
    assert (
        kld.bin_keys(np.array([[0.1, 0.1, 0.0], [0.2, 0.3, 0.05]]), 0.5, math.radians(10)).tolist()[
            0
        ]
        == kld.bin_keys(np.array([[0.2, 0.3, 0.05]]), 0.5, math.radians(10)).tolist()[0]
    )


# ----------------------------------------------------------------------------- clustering


def test_estimate_is_the_heavier_cluster_with_its_covariance():
    rng = np.random.default_rng(1)
    a = np.column_stack([rng.normal(1, 0.05, 300), rng.normal(1, 0.05, 300), np.full(300, 0.1)])
    b = np.column_stack([rng.normal(5, 0.05, 200), rng.normal(5, 0.05, 200), np.full(200, -1.0)])
    poses = np.concatenate([a, b])
    weights = np.concatenate([np.full(300, 1.0), np.full(200, 2.0)])  # b heavier: 400 vs 300
    est = best_cluster_estimate(poses, weights / weights.sum(), 0.5)
    assert est.clusters == 2
    assert est.weight == pytest.approx(400 / 700)
    assert est.pose == pytest.approx([b[:, 0].mean(), b[:, 1].mean(), -1.0], abs=1e-9)
    assert est.covariance[0, 0] == pytest.approx(b[:, 0].var(), rel=1e-6)


def test_estimate_heading_does_not_average_opposite_modes():
    poses = np.array([[0, 0, 3.1], [0, 0, -3.1], [0, 0, 3.0], [0, 0, 0.0]])
    est = best_cluster_estimate(poses, np.array([0.3, 0.3, 0.3, 0.1]), 0.5)
    assert abs(abs(est.pose[2]) - math.pi) < 0.05  # wraps across ±pi, ignores the 0 rad one


# ----------------------------------------------------------------------------- the filter


def test_params_reject_contradictions():
    from edgeloc.schema import Invalid

    with pytest.raises(Invalid, match="min_particles"):
        AmclSettings(min_particles=600, max_particles=500).check()
    with pytest.raises(Invalid, match="recovery_alpha_fast"):
        AmclSettings(recovery_alpha_slow=0.1, recovery_alpha_fast=0.05).check()


def test_free_poses_lie_in_free_cells():
    grid = office()
    poses = sample_free_poses(grid, 500, np.random.default_rng(0))
    assert np.all(grid.occupancy_at(poses[:, :2]) == 0)


def test_update_thresholds_gate_the_filter():
    grid = office()
    rng = np.random.default_rng(2)
    amcl = Amcl(grid, AmclSettings(min_particles=200, max_particles=200), rng)
    pose = np.array([3.0, 3.0, 0.0])
    amcl.reset(pose, np.diag([0.01, 0.01, 0.001]))
    scan = [scan_at(grid, pose)]
    assert amcl.update(pose, scan)  # first update is forced
    assert not amcl.update(pose + np.array([0.1, 0, 0]), scan)  # below update_min_d (0.15 m)
    assert not amcl.update(pose + np.array([0, 0, math.radians(4)]), scan)  # below 5°
    assert amcl.update(pose + np.array([0, 0, math.radians(6)]), scan)  # above update_min_a
    amcl.request_update()
    assert amcl.update(pose + np.array([0, 0, math.radians(6)]), scan)
    assert amcl.stats.updates == 3


def test_tracks_from_a_known_pose_with_two_lasers():
    grid = office()
    rng = np.random.default_rng(4)
    amcl = Amcl(grid, AmclSettings(min_particles=300, max_particles=1000), rng)
    truth = np.array([[1.0 + 0.3 * i, 1.0, 0.0] for i in range(12)])
    amcl.reset(truth[0] + [0.2, -0.15, 0.08])
    errors = []
    for pose in truth:
        scans = two_laser_scans(grid, pose, rng)
        amcl.update(pose, scans)
        errors.append(float(np.hypot(*(amcl.pose_at(pose)[:2] - pose[:2]))))
    assert errors[0] < 0.12  # one update already pulls 25 cm of error in
    assert max(errors[4:]) < 0.1
    assert np.mean(errors[4:]) < 0.04
    assert amcl.particles.shape[0] == 300  # KLD shrank to min_particles once converged


def test_global_localization_finds_the_pose():
    grid = office()
    rng = np.random.default_rng(5)
    params = AmclSettings(min_particles=300, max_particles=3000, update_min_d=0.2)
    amcl = Amcl(grid, params, rng)  # starts spread over the whole map
    truth = np.array([[8.0 + 0.2 * i, 6.0 - 0.1 * i, -0.5] for i in range(15)])
    for pose in truth:
        scans = [scan_at(grid, pose, (0, 0, 0), 181, 2 * math.pi * 180 / 181, 20, 0.01, rng)]
        amcl.update(pose, scans)
    err = np.hypot(*(amcl.estimate.pose[:2] - truth[-1][:2]))
    assert err < 0.1
    assert amcl.particles.shape[0] < 3000


def test_resampling_waits_for_the_effective_sample_size():
    grid = office()
    pose = np.array([3.0, 3.0, 0.0])
    blind = [RangeScan(np.full(10, np.nan), 0.0, 0.1, 10.0)]  # no return: weights stay
    amcl = Amcl(grid, AmclSettings(min_particles=200, max_particles=200), np.random.default_rng(5))
    amcl.reset(pose, np.diag([0.01, 0.01, 0.001]))
    assert amcl.update(pose, blind)
    assert resample.effective_sample_size(amcl.weights) == pytest.approx(200)
    assert amcl.stats.resamples == 0  # uniform weights: nothing to resample
    # A wide cloud against a real scan: the weights degenerate and the filter resamples.
    amcl.reset(pose, np.diag([1.0, 1.0, 0.3]))
    amcl.request_update()
    assert amcl.update(pose, [scan_at(grid, pose)])
    assert amcl.stats.resamples == 1
    assert np.all(amcl.weights == amcl.weights[0])  # resampled: equal weights again
    # resample_ess_ratio = 1 is the old rule: every update resamples, even uniform weights.
    always = Amcl(
        grid,
        AmclSettings(min_particles=200, max_particles=200, resample_ess_ratio=1.0),
        np.random.default_rng(5),
    )
    always.reset(pose, np.diag([0.01, 0.01, 0.001]))
    assert always.update(pose, blind)
    assert always.stats.resamples == 1
