"""The corridors world: long plain corridors, sparse codes, a drivable 13-stop route."""

from __future__ import annotations

import math

import numpy as np
import pytest

from edgeloc.sim import worlds
from edgeloc.sim.floorplan import rasterize
from edgeloc.sim.scenario import Scenario, drive_route
from edgeloc.sim.world import load_world

CORRIDORS = load_world("corridors")


def test_built_in_and_its_layout():
    assert "corridors" in worlds.names()
    ceilings = {c.name: c for c in CORRIDORS.ceilings}
    assert set(ceilings) == {"lobby", "main_corridor", "spine", "dead_end"}
    for name, (length, width) in {
        "main_corridor": (40.0, 2.0),
        "spine": (20.0, 3.0),
        "dead_end": (23.0, 1.8),
    }.items():
        xy = np.array(ceilings[name].polygon)
        span = sorted(xy.max(axis=0) - xy.min(axis=0))
        assert span == pytest.approx([width, length])
    # Few features: seven boxes in all, one of them in the 40 m main corridor.
    assert len(CORRIDORS.boxes) == 7
    in_main = [b for b in CORRIDORS.boxes if 9.0 < b.center[0] < 49.0 and 2.0 < b.center[1] < 4.0]
    assert [b.name for b in in_main] == ["main_extinguisher"]


def test_codes_are_sparse():
    xy = np.array([lm.true_pose[:2] for lm in CORRIDORS.landmarks])
    assert len(xy) == 6
    d = np.hypot(*(xy[:, None, :] - xy[None, :, :]).transpose(2, 0, 1))
    np.fill_diagonal(d, np.inf)
    nearest = d.min(axis=1)
    assert nearest.min() > 8.0 and nearest.max() < 16.0
    for lm in CORRIDORS.landmarks:  # a few cm and about a degree off their payload
        assert 0.0 < math.hypot(lm.error[0], lm.error[1]) < 0.05


def test_changed_variant_adds_what_the_map_does_not_have():
    changed = load_world("corridors", changes=("changed",))
    added = {b.name for b in changed.boxes} - {b.name for b in CORRIDORS.boxes}
    assert added == {"cart", "person_spine", "person_dead_end", "person_lobby"}
    assert changed.unchanged().boxes == CORRIDORS.boxes
    plain, busy = rasterize(CORRIDORS), rasterize(changed)
    assert np.count_nonzero(busy.cells == 100) > np.count_nonzero(plain.cells == 100)


def test_route_is_drivable_and_stops_at_all_13_waypoints():
    sc = Scenario(CORRIDORS, seed=0, lasers={})
    result = drive_route(sc, max_time=900)
    assert result.finished and len(result.stops) == 13
    for stop in result.stops:
        assert math.dist(stop.true_pose[:2], CORRIDORS.route[stop.waypoint].at) < 0.05
    seen = {CORRIDORS.landmarks[i].name for s in result.stops for i in s.landmarks_in_view}
    assert seen <= {lm.name for lm in CORRIDORS.landmarks}
