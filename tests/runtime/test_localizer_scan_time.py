"""Scans and landmark fixes are matched at the odometry of the moment they were taken."""

import math

import numpy as np
import pytest
from fakes.synthetic_maps import add_box, empty_room, scan_at

from edgeloc.core.amcl import AmclSettings
from edgeloc.core.geometry import se2_compose, se2_inverse
from edgeloc.core.map import OccupancyMap
from edgeloc.runtime.localizer import LocalizationStack
from edgeloc.runtime.messages import OdomSample, ScanSample

TURN = math.radians(45)  # rad/s
SPEED = 0.3  # m/s
SCAN_AGE = 0.07  # s: a URG scan's mean beam time, a tick before the loop sees it


def room() -> OccupancyMap:
    occ = empty_room(6.0, 4.0)
    add_box(occ, 1.0, 1.0, 1.6, 1.4)
    add_box(occ, 4.0, 2.6, 4.3, 3.4)
    add_box(occ, 2.5, 0.0, 2.6, 0.8)
    return OccupancyMap(occ, 0.05)


def truth_at(t: float) -> np.ndarray:
    """An arc: 0.3 m/s, turning 45 deg/s, from (2, 2) heading east."""
    yaw = TURN * t
    r = SPEED / TURN
    return np.array([2.0 + r * math.sin(yaw), 2.0 + r * (1.0 - math.cos(yaw)), yaw])


def heading_errors(stamp_offset: float) -> np.ndarray:
    """Heading errors over 4 s of the arc; the loop sees each scan SCAN_AGE after it was
    measured, stamped ``stamp_offset`` after its measurement (0: the true time)."""
    grid = room()
    params = AmclSettings(max_particles=400, min_particles=400, random_seed=2)
    stack = LocalizationStack(grid, params, np.random.default_rng(2))
    stack.on_odometry(OdomSample(0.0, np.zeros(3)))
    stack.set_pose(truth_at(0.0), np.diag([1e-4, 1e-4, 1e-5]))
    origin = truth_at(0.0)
    errors = []
    for k in range(1, 41):
        t = 0.1 * k
        odom = se2_compose(se2_inverse(origin), truth_at(t))  # perfect odometry
        stack.on_odometry(OdomSample(t, odom))
        measured = t - SCAN_AGE
        scan = scan_at(grid, truth_at(measured), beams=181, fov=math.radians(270), range_max=6.0)
        stack.on_scans(t, [ScanSample(measured + stamp_offset, "urg", scan)])
        errors.append(math.remainder(stack.pose()[0][2] - truth_at(t)[2], math.tau))
    return np.abs(np.array(errors[10:]))


def test_a_turning_robots_scans_do_not_pull_its_heading_back():
    matched_at_their_time = heading_errors(0.0)
    # the old behaviour: a scan stamped as if measured when the loop saw it
    matched_now = heading_errors(SCAN_AGE)
    assert np.median(matched_at_their_time) < math.radians(0.5)
    assert np.median(matched_now) > math.radians(1.5)  # TURN * SCAN_AGE = 3.2 deg


def test_an_older_scan_of_the_other_laser_is_seen_from_where_the_base_was():
    grid = room()
    stack = LocalizationStack(grid, AmclSettings(), np.random.default_rng(0))
    for k in range(3):  # driving 0.3 m/s along x, turning 45 deg/s
        t = 0.1 * k
        stack.on_odometry(OdomSample(t, np.array([SPEED * t, 0.0, TURN * t])))
    mount = (0.2, 0.0, 0.0)
    newest = ScanSample(0.2, "sick", scan_at(grid, truth_at(0.2), mount))
    older = ScanSample(0.15, "urg", scan_at(grid, truth_at(0.15), mount))
    stack.on_scans(0.2, [newest, older])
    seen_newest, seen_older = stack.last_scans
    assert seen_newest is newest.scan  # the reference: unchanged
    # the base 50 ms earlier was 1.5 cm back and 2.25 deg less turned, in the odom frame
    base_then = np.array([SPEED * 0.15, 0.0, TURN * 0.15])
    base_now = np.array([SPEED * 0.2, 0.0, TURN * 0.2])
    expected = se2_compose(se2_compose(se2_inverse(base_now), base_then), np.array(mount))
    np.testing.assert_allclose(seen_older.mount, expected, atol=1e-12)
    assert seen_older.mount[2] == pytest.approx(-TURN * 0.05, abs=1e-12)


class RecordingPolicy:
    """A fusion policy that only notes the odometry it is given with each fix."""

    def __init__(self) -> None:
        self.odometry: list[np.ndarray] = []
        self.scans: list[list] = []

    def apply(self, amcl, fix, t, odom, scans) -> str:
        self.odometry.append(np.asarray(odom).copy())
        self.scans.append(list(scans))
        return "ignore"

    def counters(self) -> dict[str, int]:
        return {}


def test_a_fix_is_given_the_odometry_of_its_frames_time():
    from types import SimpleNamespace

    policy = RecordingPolicy()
    stack = LocalizationStack(room(), AmclSettings(), np.random.default_rng(0), fusion=policy)
    for k in range(4):
        stack.on_odometry(OdomSample(0.1 * k, np.array([0.05 * k, 0.0, 0.0])))
    stack.on_vision(0.17, SimpleNamespace(fix=object()))  # a frame 0.13 s old at t = 0.3
    np.testing.assert_allclose(policy.odometry[-1], [0.085, 0.0, 0.0], atol=1e-12)


def test_the_laser_test_of_a_fix_sees_every_lasers_newest_scan_from_the_frames_time():
    # The SICK comes every other tick, the URG every tick: a fix between them is judged
    # against both, each seen from where the base was at the frame's time; a scan older
    # than SCAN_MAX_AGE_S is left out.
    from types import SimpleNamespace

    grid = room()
    policy = RecordingPolicy()
    stack = LocalizationStack(grid, AmclSettings(), np.random.default_rng(0), fusion=policy)
    for k in range(6):
        stack.on_odometry(OdomSample(0.1 * k, np.array([0.05 * k, 0.0, 0.0])))
    mount = (0.2, 0.0, 0.0)
    stack.on_scans(0.4, [ScanSample(0.35, "sick", scan_at(grid, truth_at(0.35), mount))])
    stack.on_scans(0.5, [ScanSample(0.45, "urg", scan_at(grid, truth_at(0.45), mount))])
    stack.on_vision(0.5, SimpleNamespace(fix=object()))  # frame at 0.5 s: odometry 0.25 m
    sick, urg = policy.scans[-1]
    np.testing.assert_allclose(sick.mount, (0.2 - 0.075, 0.0, 0.0), atol=1e-12)  # 0.15 s back
    np.testing.assert_allclose(urg.mount, (0.2 - 0.025, 0.0, 0.0), atol=1e-12)  # 0.05 s back
    stack.on_vision(0.9, SimpleNamespace(fix=object()))  # the SICK's scan is 0.55 s old
    assert [s.mount[0] for s in policy.scans[-1]] == pytest.approx([0.2 - 0.025])
