"""The fusion adapter: RobotFix → LandmarkFix, and the code geometry of the particles policy."""

from __future__ import annotations

import math

import numpy as np
import pytest
from fakes.synthetic_maps import office, scan_at

from edgeloc.core.amcl import Amcl, AmclSettings
from edgeloc.core.landmark import encode_payload
from edgeloc.core.robot_fix import RobotFix
from edgeloc.runtime.config import defaults
from edgeloc.runtime.fusion_adapter import CodeViews, make_policy

TRUTH = np.array([3.0, 3.0, 0.3])


def test_code_views_from_the_payload_and_the_camera_mount():
    payload = encode_payload(3.5, 3.0, 3.0, 0.0, 0.0, 0.0)
    views = CodeViews((0.0, 0.0, 0.7), None)((3.0, 3.0, 0.0), (payload, "not a code"))
    assert len(views) == 1  # a payload it cannot decode is left out
    view = views[0]
    assert (view.offset_x, view.offset_y) == pytest.approx((-0.5, 0.0))
    assert view.range_m == pytest.approx(math.hypot(0.5, 2.3))
    assert view.view_rad == pytest.approx(math.atan2(0.5, 2.3))


def test_only_the_particles_policy_gets_code_views():
    assert make_policy(defaults(), "gated", np.random.default_rng(0)).views is None
    policy = make_policy(defaults(), "particles", np.random.default_rng(0))
    assert policy.views is not None
    assert policy.views.camera_xyz == pytest.approx((0.0, 0.0, 0.70))  # [robot] camera_xyz
    grid = office()
    amcl = Amcl(grid, AmclSettings(min_particles=500, max_particles=500), np.random.default_rng(1))
    amcl.reset(TRUTH, np.diag([0.15**2, 0.15**2, 0.05**2]))
    payload = encode_payload(3.0, 3.5, 2.8, 0.0, 0.0, 0.0)
    fix = RobotFix(TRUTH, np.diag([1e-6, 1e-6, 1e-8]), (payload,), 0, 0, 0)
    assert policy.apply(amcl, fix, 0.0, TRUTH, [scan_at(grid, TRUTH)]) == "weigh"
    assert policy.counters()["weigh: landmark likelihood"] == 1
    assert np.hypot(*(amcl.estimate.pose[:2] - TRUTH[:2])) < 0.03
