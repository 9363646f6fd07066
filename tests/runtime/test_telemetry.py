"""Observers see each tick; poses asked for from other threads reset the filter at the next
tick as ``[start]`` does, and bad ones are refused and counted without touching it."""

from __future__ import annotations

import math
import threading

import numpy as np
import pytest

from edgeloc.clock import SimClock
from edgeloc.core.amcl import AmclSettings
from edgeloc.core.map import OccupancyMap
from edgeloc.runtime.localizer import LocalizationStack
from edgeloc.runtime.loop import Loop
from edgeloc.runtime.messages import OdomSample
from edgeloc.runtime.settings.runtime import LoopSettings
from edgeloc.runtime.supervisor import Supervised
from edgeloc.runtime.telemetry import PoseRequests, TickView, pose_request_problem

COV = np.diag([0.01, 0.01, 0.001])


class Odometry:
    name = "base"

    def __init__(self, clock: SimClock) -> None:
        self.clock = clock
        self.x = 0.0

    def poll(self) -> list[OdomSample]:
        self.x += 0.01  # 10 cm/s at 10 Hz
        return [OdomSample(self.clock.now(), np.array([self.x, 0.0, 0.0]))]

    def close(self) -> None:
        pass


class Views:
    def __init__(self) -> None:
        self.views: list[TickView] = []
        self.closed = False

    def observe(self, view: TickView) -> None:
        self.views.append(view)

    def close(self) -> None:
        self.closed = True


def room() -> LocalizationStack:
    occ = np.zeros((60, 60), dtype=np.int8)
    occ[[0, -1], :] = 100
    occ[:, [0, -1]] = 100
    grid = OccupancyMap(occ, 0.1)
    settings = AmclSettings(min_particles=200, max_particles=200)
    return LocalizationStack(grid, settings, np.random.default_rng(3))


def rig() -> tuple[Loop, LocalizationStack, Views]:
    clock = SimClock()
    stack = room()
    stack.set_pose((2.0, 2.0, 0.0), COV)
    base = Supervised("base", lambda: Odometry(clock), clock, background=False)
    views = Views()
    loop = Loop(clock, stack, LoopSettings(), base=base, observers=[views])
    return loop, stack, views


def test_observers_get_one_view_per_tick_with_pose_particles_and_record():
    loop, _, views = rig()
    loop.run(lambda: False, max_ticks=3)
    assert len(views.views) == 3
    last = views.views[-1]
    assert last.t == pytest.approx(0.2) and last.record is loop.record
    assert last.pose[0] == pytest.approx(2.03, abs=0.02)  # 3 odometry steps of 1 cm
    assert last.odom is not None and last.odom[0] == pytest.approx(0.03)
    poses, weights = last.particles()
    assert poses.shape == (200, 3) and weights.shape == (200,)
    assert weights.sum() == pytest.approx(1.0)
    assert np.average(poses[:, 0], weights=weights) == pytest.approx(last.pose[0], abs=0.03)
    loop.close()
    assert views.closed


def test_a_requested_pose_resets_the_filter_at_the_next_tick():
    loop, stack, _ = rig()
    loop.run(lambda: False, max_ticks=2)
    assert loop.pose_requests.submit((4.0, 3.0, math.pi / 2), COV, "test") is None
    assert stack.pose()[0][0] == pytest.approx(2.02, abs=0.02)  # not before the tick
    loop.run(lambda: False, max_ticks=1)
    pose, cov = stack.pose()
    assert pose[:2] == pytest.approx([4.0, 3.0], abs=0.05)
    assert pose[2] == pytest.approx(math.pi / 2, abs=0.05)
    assert cov[0, 0] == pytest.approx(0.01, rel=0.5)
    assert loop.record["counters"]["pose_resets"] == 1


@pytest.mark.parametrize(
    ("pose", "cov", "reason"),
    [
        ((math.nan, 0.0, 0.0), COV, "finite"),
        ((1.0, 2.0), COV, "3 finite"),
        ((1.0, 2.0, 0.0), np.full((3, 3), math.inf), "finite 3x3"),
        ((1.0, 2.0, 0.0), np.diag([1.0, -1.0, 1.0]), "positive semi-definite"),
        ((1.0, 2.0, 0.0), np.array([[1, 0.5, 0], [0, 1, 0], [0, 0, 1]]), "symmetric"),
    ],
)
def test_bad_requests_are_refused_counted_and_never_move_the_filter(pose, cov, reason):
    loop, stack, _ = rig()
    loop.run(lambda: False, max_ticks=1)
    moved = stack.pose()[0] + np.array([0.01, 0.0, 0.0])  # where one more step leads
    assert reason in (loop.pose_requests.submit(pose, cov, "test") or "")
    assert pose_request_problem(pose, cov) is not None
    loop.run(lambda: False, max_ticks=1)
    assert stack.pose()[0] == pytest.approx(moved, abs=0.02)
    assert loop.record["counters"]["pose_resets"] == 0
    assert loop.record["counters"]["pose_requests_refused"] == 1


def test_the_newest_request_wins_and_threads_may_submit():
    requests = PoseRequests()
    threads = [
        threading.Thread(target=requests.submit, args=((float(i), 0.0, 0.0), COV, f"t{i}"))
        for i in range(20)
    ]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    taken = requests.take()
    assert taken is not None and requests.take() is None
    assert requests.counts() == {"accepted": 20, "refused": 0, "superseded": 19}
    assert requests.submit((0.0, 0.0, 2.5 * math.pi), COV, "wrap") is None
    assert requests.take().pose[2] == pytest.approx(0.5 * math.pi)  # yaw wrapped to ±π


class Reporting(Views):
    status_key = "record"

    def status(self) -> dict[str, int]:
        return {"messages": 10 * len(self.views)}


def test_an_observer_with_a_status_key_shows_its_counters_in_the_status_record():
    loop, _, _ = rig()
    reporting = Reporting()
    loop.observers.append(reporting)
    loop.run(lambda: False, max_ticks=3)
    # the record of a tick is built before its observers see it: two ticks seen by then
    assert loop.record["counters"]["record"] == {"messages": 20}
    assert "record" not in rig()[0].counters_view()  # no such observer, no key
