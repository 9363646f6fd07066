"""The odometry history: the pose at a scan's or a frame's time."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from edgeloc.core.odom_history import OdometryHistory


def test_between_two_reports_the_pose_is_interpolated():
    h = OdometryHistory()
    h.add(1.0, np.array([0.0, 0.0, 0.0]))
    h.add(1.1, np.array([0.05, 0.02, 0.08]))
    np.testing.assert_allclose(h.at(1.025), [0.0125, 0.005, 0.02], atol=1e-12)
    np.testing.assert_allclose(h.at(1.1), [0.05, 0.02, 0.08], atol=1e-12)


def test_yaw_is_interpolated_the_short_way_round():
    h = OdometryHistory()
    h.add(0.0, np.array([0.0, 0.0, math.radians(170)]))
    h.add(0.1, np.array([0.0, 0.0, math.radians(-170)]))  # 20 degrees on, across +-180
    yaw = h.at(0.05)[2]
    assert math.remainder(yaw - math.pi, math.tau) == pytest.approx(0.0, abs=1e-12)


def test_outside_the_reports_the_nearest_is_held_and_an_early_lookup_counted():
    h = OdometryHistory()
    assert h.at(3.0) is None
    h.add(1.0, np.array([1.0, 0.0, 0.0]))
    h.add(2.0, np.array([2.0, 0.0, 0.0]))
    np.testing.assert_allclose(h.at(5.0), [2.0, 0.0, 0.0])
    assert h.outside == 0
    np.testing.assert_allclose(h.at(0.5), [1.0, 0.0, 0.0])
    assert h.outside == 1


def test_a_report_older_than_the_newest_starts_again():
    h = OdometryHistory()
    for k in range(5):
        h.add(10.0 + k, np.array([float(k), 0.0, 0.0]))
    h.add(0.0, np.array([7.0, 0.0, 0.0]))  # a restarted clock
    assert len(h) == 1
    np.testing.assert_allclose(h.at(12.0), [7.0, 0.0, 0.0])


def test_only_the_last_reports_are_kept():
    h = OdometryHistory(capacity=10)
    for k in range(100):
        h.add(0.1 * k, np.array([float(k), 0.0, 0.0]))
    assert 10 <= len(h) <= 20
    np.testing.assert_allclose(h.at(9.85), [98.5, 0.0, 0.0], atol=1e-9)
    np.testing.assert_allclose(h.at(0.0), [100 - len(h), 0.0, 0.0])  # the oldest kept


@settings(max_examples=60, deadline=None)
@given(
    st.lists(
        st.tuples(
            st.floats(0.001, 0.5),
            st.floats(-5, 5),
            st.floats(-5, 5),
            st.floats(-math.pi, math.pi),
        ),
        min_size=1,
        max_size=30,
    ),
    st.floats(0.0, 1.0),
)
def test_a_report_is_found_at_its_time_and_lookups_stay_between_its_neighbours(reports, share):
    h = OdometryHistory()
    t, poses, times = 0.0, [], []
    for dt, x, y, yaw in reports:
        t += dt
        h.add(t, np.array([x, y, yaw]))
        poses.append((x, y, yaw))
        times.append(t)
    for ti, p in zip(times, poses, strict=True):
        got = h.at(ti)
        np.testing.assert_allclose(got[:2], p[:2], atol=1e-9)
        assert math.remainder(got[2] - p[2], math.tau) == pytest.approx(0.0, abs=1e-9)
    if len(times) > 1:  # between two reports: on the segment joining them
        i = len(times) // 2
        tq = times[i - 1] + share * (times[i] - times[i - 1])
        got = h.at(tq)
        lo = np.minimum(poses[i - 1][:2], poses[i][:2]) - 1e-9
        hi = np.maximum(poses[i - 1][:2], poses[i][:2]) + 1e-9
        assert np.all(got[:2] >= lo) and np.all(got[:2] <= hi)
