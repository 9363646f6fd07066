"""Unconstrained directions from scan geometry, and the filter along a plain corridor."""

from __future__ import annotations

import math

import numpy as np
import pytest
from fakes.synthetic_maps import add_box, empty_room, scan_at

from edgeloc.core import aperture
from edgeloc.core.amcl import Amcl, AmclSettings
from edgeloc.core.map import OccupancyMap
from edgeloc.core.sensor_model import beam_endpoints


def _ends(walls: list[tuple[str, float]], beams: int = 61, range_max: float = 8.0) -> np.ndarray:
    """End points (base_link) of a 180° scan from the origin against axis-aligned walls
    ``("y", 1.0)`` (the line y = 1) or ``("x", 2.0)``."""
    a = np.linspace(-math.pi / 2, math.pi / 2, beams)
    c, s = np.cos(a), np.sin(a)
    r = np.full(beams, np.inf)
    for axis, at in walls:
        d = c if axis == "x" else s
        with np.errstate(divide="ignore", invalid="ignore"):
            t = np.where(d * at > 0, at / d, np.inf)
        r = np.minimum(r, t)
    ok = r < range_max
    return np.column_stack([r[ok] * c[ok], r[ok] * s[ok]])


def test_normals_of_a_straight_wall_point_across_it():
    ends = _ends([("y", 1.0)])
    n = aperture.surface_normals(ends)
    # Every inner point has both neighbours in line, but for the far ones at a grazing
    # angle, which are more than 1.5 m apart.
    assert ends.shape[0] - 5 <= n.shape[0] <= ends.shape[0] - 2
    assert np.abs(n[:, 1]) == pytest.approx(np.ones(n.shape[0]))
    assert n[:, 0] == pytest.approx(np.zeros(n.shape[0]), abs=1e-9)


def test_a_corridor_leaves_the_along_direction_unconstrained():
    ends = _ends([("y", 1.0), ("y", -1.0)])  # end wall beyond the 8 m range
    info = aperture.scan_information([ends])
    low, high = np.linalg.eigvalsh(info)
    assert low == pytest.approx(0.0, abs=1e-9)
    assert high > 40  # about every beam constrains across
    u = aperture.weak_direction(info, 4.0)
    assert u is not None and u == pytest.approx([1.0, 0.0], abs=1e-9)
    # The robot heading north: the unconstrained direction is the map's y axis.
    rotated = aperture.weak_direction(aperture.scan_information([ends], math.pi / 2), 4.0)
    assert rotated is not None and rotated == pytest.approx([0.0, 1.0], abs=1e-9)


def test_range_noise_does_not_make_corners_along_a_corridor():
    rng = np.random.default_rng(2)
    ends = _ends([("y", 1.0), ("y", -1.0)], beams=181)  # 1° apart: 2 cm on the near wall
    r = np.hypot(ends[:, 0], ends[:, 1])
    noisy = ends * ((r + rng.normal(0.0, 0.01, r.size)) / r)[:, None]
    info = aperture.scan_information([noisy])
    assert np.linalg.eigvalsh(info)[0] < 4.0
    assert aperture.weak_direction(info, 4.0) is not None


def test_a_door_jamb_constrains_along_the_corridor():
    # A corridor wall at y = 1 with a 0.9 m door recess (y = 1.3) from x = 1.0 to 1.9.
    a = np.linspace(0.0, math.pi / 2, 46)[1:-1]
    c, s = np.cos(a), np.sin(a)
    r = 1.0 / s
    x = r * c
    recess = (x > 1.0) & (x < 1.9)
    r = np.where(recess, 1.3 / s, r)
    ends = np.column_stack([r * c, r * s])
    low, _ = np.linalg.eigvalsh(aperture.scan_information([ends]))
    assert low >= 2.0  # the jamb's corners pin the position along the corridor


def test_a_room_corner_constrains_both_directions():
    ends = _ends([("y", 1.0), ("y", -1.0), ("x", 2.0)])  # the end wall 2 m ahead
    info = aperture.scan_information([ends])
    low, high = np.linalg.eigvalsh(info)
    assert low > 10 and high > 20
    assert aperture.weak_direction(info, 4.0) is None
    # Nothing seen at all: neither direction is constrained, and neither is singled out.
    assert aperture.weak_direction(aperture.scan_information([np.zeros((0, 2))]), 4.0) is None


def test_match_along_restores_mean_and_spread_along_one_direction_only():
    rng = np.random.default_rng(1)
    poses = np.column_stack([rng.normal(3.0, 0.1, 500), rng.normal(1.0, 0.02, 500), np.zeros(500)])
    u = np.array([1.0, 0.0])
    mean, var = aperture.along_moments(poses, np.full(500, 1 / 500), u)
    assert mean == pytest.approx(poses[:, 0].mean()) and var == pytest.approx(poses[:, 0].var())
    moved = aperture.match_along(poses, None, u, 5.0, 0.25)
    assert moved[:, 0].mean() == pytest.approx(5.0) and moved[:, 0].std() == pytest.approx(0.5)
    assert moved[:, 1:] == pytest.approx(poses[:, 1:])  # across and heading untouched
    weights = np.linspace(0.0, 1.0, 500)
    weighted = aperture.match_along(poses, weights, u, 5.0, 0.25)
    assert aperture.along_moments(weighted, weights, u) == pytest.approx((5.0, 0.25))


def _corridor() -> OccupancyMap:
    """40 m x 2 m, closed at both ends, nothing inside."""
    occ = empty_room(40.0, 2.0)
    add_box(occ, 0.0, 0.0, 40.0, 0.0)
    return OccupancyMap(occ, 0.05, (0.0, 0.0, 0.0))


def _drive(min_beams: float, seed: int = 3) -> tuple[float, float, float]:
    """Exact odometry 10 m along the middle of the corridor: (along error, along std,
    across std) at the end."""
    grid = _corridor()
    rng = np.random.default_rng(seed)
    amcl = Amcl(grid, AmclSettings(aperture_min_beams=min_beams), rng)
    pose = np.array([12.0, 1.0, 0.0])
    amcl.reset(pose, np.diag([0.01, 0.01, 0.001]))
    for x in np.arange(12.0, 22.0001, 0.15):
        pose = np.array([x, 1.0, 0.0])
        scans = [scan_at(grid, pose, (0.25, 0, 0), 91, math.pi, 8.0)]
        assert all(len(beam_endpoints(s, 60)) > 40 for s in scans)
        amcl.update(pose, scans)
    est = amcl.estimate
    return pose[0] - est.pose[0], math.sqrt(est.covariance[0, 0]), math.sqrt(est.covariance[1, 1])


def test_along_a_corridor_the_cloud_keeps_its_spread_and_does_not_lag():
    err, along, across = _drive(4.0)
    assert abs(err) < 0.1
    assert along > 0.3  # the motion model's spread over 10 m, not centimetres
    assert across < 0.05
    # Without the aperture handling the same run lags behind the robot.
    lag, _, _ = _drive(0.0)
    assert lag > 0.3
