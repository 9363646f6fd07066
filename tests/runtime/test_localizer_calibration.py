"""The localizer corrects odometry by the learnt errors, shows them in the status record, and
the service saves them with the pose and restores them at start."""

from __future__ import annotations

import math

import numpy as np
import pytest

from edgeloc.clock import SimClock
from edgeloc.core.amcl import AmclSettings
from edgeloc.core.map import OccupancyMap
from edgeloc.core.odom_calibration import OdomCalibrationSettings, OdometryErrors
from edgeloc.runtime import config
from edgeloc.runtime.localizer import LocalizationStack
from edgeloc.runtime.loop import Loop
from edgeloc.runtime.messages import OdomSample
from edgeloc.runtime.pose_store import PoseStore
from edgeloc.runtime.service import _initial_belief
from edgeloc.runtime.settings.runtime import LoopSettings


def room() -> OccupancyMap:
    occ = np.zeros((80, 80), dtype=np.int8)
    occ[[0, -1], :] = 100
    occ[:, [0, -1]] = 100
    return OccupancyMap(occ, 0.1)


def stack(enabled: bool = True) -> LocalizationStack:
    return LocalizationStack(
        room(),
        AmclSettings(max_particles=200, min_particles=100),
        np.random.default_rng(0),
        odom_calibration=OdomCalibrationSettings(enabled=enabled),
    )


def test_odometry_reaches_amcl_corrected_by_the_learnt_errors():
    s = stack()
    s.restore_calibration(OdometryErrors(0.05, 0.0, 0.0), OdometryErrors(0.01, 0.01, 0.1))
    for k in range(11):  # 1 m at 1 m/s, reported 5 % too far
        s.on_odometry(OdomSample(0.1 * k, np.array([0.105 * k, 0.0, 0.0])))
    assert s.odom == pytest.approx([1.0, 0.0, 0.0])
    off = stack(enabled=False)
    off.restore_calibration(OdometryErrors(0.05, 0.0, 0.0), OdometryErrors(0.01, 0.01, 0.1))
    for k in range(11):
        off.on_odometry(OdomSample(0.1 * k, np.array([0.105 * k, 0.0, 0.0])))
    assert off.odom == pytest.approx([1.05, 0.0, 0.0])  # disabled: untouched


def test_the_status_record_shows_the_calibration():
    s = stack()
    s.restore_calibration(OdometryErrors(0.01, 0.02, 1.5), OdometryErrors(0.01, 0.01, 0.1))
    s.set_pose((4.0, 4.0, 0.0), np.diag([1e-4, 1e-4, 1e-5]))
    loop = Loop(SimClock(), s, LoopSettings())
    record = loop.tick()
    shown = record["counters"]["odom_calibration"]
    assert shown["scale_error"] == 0.01 and shown["heading_drift"] == 1.5
    assert shown["enabled"] is True and shown["segments"] == 0
    assert loop.summary()["odom_calibration"] == shown


def test_the_service_saves_and_restores_the_calibration(tmp_path):
    cfg = config.defaults()
    learnt = stack()
    learnt.restore_calibration(OdometryErrors(0.03, 0.01, 3.0), OdometryErrors(0.002, 0.004, 0.1))
    PoseStore(tmp_path, "map", calibration=learnt.saved_calibration).save(
        (4.0, 4.0, 0.5), np.diag([1e-3, 1e-3, 1e-4]), now=0.0
    )
    fresh = stack()
    _initial_belief(cfg, fresh, PoseStore(tmp_path, "map"))
    e = fresh.calibration.errors
    assert (e.scale_error, e.rotation_scale_error, e.heading_drift) == pytest.approx(
        (0.03, 0.01, 3)
    )
    assert fresh.calibration.sigma().heading_drift == pytest.approx(0.1)
    assert fresh.pose()[0] == pytest.approx([4.0, 4.0, 0.5], abs=0.3)
    assert math.isfinite(fresh.status()["sigma_xy_m"])
