"""Odometry plausibility: a jump no skid-steer base can make is counted and kept from AMCL."""

import math

import numpy as np
import pytest

from edgeloc.core.amcl import AmclSettings
from edgeloc.core.map import OccupancyMap
from edgeloc.runtime import config
from edgeloc.runtime.localizer import LocalizationStack, OdometryGuard
from edgeloc.runtime.messages import OdomSample
from edgeloc.runtime.settings.odometry_check import OdometryCheckSettings


def drive(guard, poses, dt=0.1):
    return [guard(k * dt, np.asarray(p, dtype=float)) for k, p in enumerate(poses)]


def test_plausible_steps_pass_unchanged():
    guard = OdometryGuard()
    poses = [(0.05 * k, 0.0, 0.02 * k) for k in range(10)]  # 0.5 m/s, 11 deg/s
    out = drive(guard, poses)
    np.testing.assert_allclose(out, poses, atol=1e-12)
    assert guard.jumps == 0


def test_a_jump_is_counted_and_replaced_by_the_last_step():
    guard = OdometryGuard()
    raw = [(0.05 * k, 0.0, 0.0) for k in range(5)]
    raw += [(0.05 * k + 0.5, 0.0, math.radians(15)) for k in range(5, 10)]  # jump at k = 5
    out = np.array(drive(guard, raw))
    assert guard.jumps == 1
    jump = [0.5 + 0.05, 0.0, math.radians(15)]
    np.testing.assert_allclose(guard.last_jump, jump, atol=0.02)
    # the guarded track goes on at 0.05 m per report and keeps its heading
    np.testing.assert_allclose(np.diff(out[:, 0])[:4], 0.05, atol=1e-12)
    np.testing.assert_allclose(out[5], [0.25, 0.0, 0.0], atol=1e-12)
    # later steps are the raw ones again (turned by the jump's 15 deg, seen in the odom frame)
    step = np.hypot(*(out[9, :2] - out[8, :2]))
    assert step == pytest.approx(0.05) and out[9, 2] == pytest.approx(0.0)


def test_limits_scale_with_the_interval():
    check = OdometryCheckSettings(
        max_speed=1.0, max_turn_rate=90.0, margin=1.5, slack_m=0.05, slack_deg=3.0
    )
    guard = OdometryGuard(check)
    assert guard.plausible(np.array([0.19, 0.0, 0.0]), 0.1)  # 1.5 * 1.0 * 0.1 + 0.05 = 0.2
    assert not guard.plausible(np.array([0.21, 0.0, 0.0]), 0.1)
    assert guard.plausible(np.array([2.0, 0.0, 0.0]), 2.0)  # a 2 s gap in the reports
    assert not guard.plausible(np.array([0.0, 0.0, math.radians(20)]), 0.1)  # > 16.5 deg
    assert guard.plausible(np.array([0.0, 0.0, math.radians(16)]), 0.1)
    # receive times bunched up (or going back): judged over one report period at least
    assert guard.plausible(np.array([0.19, 0.0, 0.0]), 0.0)
    assert not guard.plausible(np.array([0.21, 0.0, 0.0]), -1.0)


def test_default_limits_catch_the_campaign_jumps_but_not_a_bunched_turn():
    guard = OdometryGuard()
    assert not guard.plausible(np.array([0.5, 0.0, math.radians(15)]), 0.1)  # odom_jump
    assert not guard.plausible(np.array([-0.3, 0.2, math.radians(-10)]), 0.1)  # the soak's
    assert guard.plausible(np.array([0.01, 0.0, math.radians(-16)]), 0.09)  # seen on the wire


def test_disabled_check_passes_everything():
    guard = OdometryGuard(OdometryCheckSettings(enabled=False))
    out = drive(guard, [(0, 0, 0), (3.0, 0, 0)])
    assert guard.jumps == 0 and out[1][0] == 3.0


def test_config_section_is_registered():
    cfg = config.defaults()
    assert cfg.get(OdometryCheckSettings) == OdometryCheckSettings()


def test_a_jump_does_not_move_the_estimate():
    occ = np.zeros((80, 80), dtype=np.int8)
    occ[[0, -1], :] = 100
    occ[:, [0, -1]] = 100
    grid = OccupancyMap(occ, 0.1)
    params = AmclSettings(max_particles=200, min_particles=100)
    stack = LocalizationStack(grid, params, np.random.default_rng(0))
    stack.on_odometry(OdomSample(0.0, np.zeros(3)))
    stack.set_pose((4.0, 4.0, 0.0), np.diag([1e-4, 1e-4, 1e-5]))
    for k in range(1, 4):
        stack.on_odometry(OdomSample(0.1 * k, np.array([0.03 * k, 0.0, 0.0])))
    before = stack.pose()[0]
    stack.on_odometry(OdomSample(0.4, np.array([0.09 + 0.03 + 0.8, 0.4, 0.5])))  # a glitch
    after = stack.pose()[0]
    assert stack.status()["odometry_jumps"] == 1
    np.testing.assert_allclose(after[:2] - before[:2], [0.03, 0.0], atol=0.005)
    assert after[2] == pytest.approx(before[2], abs=1e-3)


def test_a_jump_after_a_gap_extrapolates_the_last_velocity_for_at_most_a_second():
    guard = OdometryGuard()
    drive(guard, [(0.05 * k, 0.0, 0.0) for k in range(5)])  # 0.5 m/s until t = 0.4
    after_gap = guard(1.6, np.array([-7.0, 3.0, 1.0]))  # a restarted controller, 1.2 s later
    assert guard.jumps == 1
    np.testing.assert_allclose(after_gap, [0.2 + 0.5 * 1.0, 0.0, 0.0], atol=1e-9)


def test_a_catch_up_after_a_reconnect_is_motion_and_a_connected_teleport_is_not():
    # The real driver over the rFLEX emulator: the line is unplugged for 0.8 s while the
    # robot drives at 0.5 m/s. The first report after the reconnect holds that motion; the
    # guard judges it over the gap since the last report and lets it through.
    import serial

    from edgeloc.clock import SimClock
    from edgeloc.drivers.atrv_base import AtrvBase, BaseSettings, Odometry
    from edgeloc.sim.emulators import urlhandler

    urlhandler.register_url_handlers()
    clock = SimClock(1000.0)
    url = "rflex://guard-catchup?noise=0&failsafe=0&unplug_every=2&replug_after=0.8"

    def factory(u: str, **kw: object) -> serial.SerialBase:
        return serial.serial_for_url(u, clock=clock, **kw)

    guard = OdometryGuard()
    guarded = np.zeros(3)
    teleport = np.zeros(3)  # added to the raw pose from 4.5 s: a jump while connected
    with AtrvBase(
        BaseSettings(port=url, release_brake=True), clock=clock, serial_factory=factory
    ) as base:
        line = urlhandler.device(url)
        assert line is not None
        start = clock.now()
        while clock.now() - start < 5.0:
            clock.advance(0.01)
            base.set_velocity(0.5, 0.0)
            if clock.now() - start >= 4.5:
                teleport = np.array([0.6, 0.0, 0.0])
            for m in base.poll():
                if isinstance(m, Odometry):
                    guarded = guard(m.stamp, np.array([m.x, m.y, m.yaw]) + teleport)
            if clock.now() - start < 4.4:
                truth_x = float(line.emulator.true_pose[0])  # type: ignore[attr-defined]
                pose_before_teleport = guarded.copy()
        assert base.counters.reconnects == 1
    # the catch-up was integrated: the guarded pose followed the truth through the reconnect
    assert guard.jumps == 1  # only the teleport
    assert pose_before_teleport[0] == pytest.approx(truth_x, abs=0.1)
    assert guard.last_jump is not None and guard.last_jump[0] == pytest.approx(0.65, abs=0.06)
    # the teleport was taken out: the guarded pose went on at the robot's speed
    assert guarded[0] == pytest.approx(truth_x + 0.5 * 0.6, abs=0.12)


def test_a_catch_up_over_the_gap_passes_but_the_same_step_while_connected_does_not():
    # 0.5 m/s, then the line is down for 1.5 s: the first report after it moved 0.75 m
    track = [(0.05 * k, 0.0, 0.0) for k in range(5)]
    guard = OdometryGuard()
    drive(guard, track)
    caught_up = guard(0.4 + 1.5, np.array([0.2 + 0.75, 0.0, 0.0]))
    assert guard.jumps == 0 and caught_up[0] == pytest.approx(0.95)
    teleport = OdometryGuard()
    drive(teleport, track)
    held = teleport(0.5, np.array([0.2 + 0.75, 0.0, 0.0]))  # 0.75 m in one report period
    assert teleport.jumps == 1 and held[0] == pytest.approx(0.25)


def test_while_odometry_is_late_the_scans_are_matched_where_the_base_has_got_to():
    # A corridor 8 m long along x with a cross wall at its end: the lasers see how far the
    # robot is. The base reports at 10 Hz at 0.5 m/s, then its line is down for 0.8 s while
    # the lasers go on; the first report after it carries the 0.4 m driven meanwhile.
    from fakes.synthetic_maps import add_box, empty_room, scan_at

    from edgeloc.runtime.messages import ScanSample

    occ = empty_room(8.0, 2.0)
    add_box(occ, 4.0, 0.0, 4.05, 1.0)  # a half wall: x is observable
    grid = OccupancyMap(occ, 0.05)
    params = AmclSettings(max_particles=300, min_particles=300, random_seed=1)
    stack = LocalizationStack(grid, params, np.random.default_rng(1))
    start = np.array([1.0, 1.5, 0.0])
    stack.on_odometry(OdomSample(0.0, np.zeros(3)))
    stack.set_pose(start, np.diag([1e-4, 1e-4, 1e-5]))

    def scans(t: float) -> list[ScanSample]:
        truth = start + np.array([0.5 * t, 0.0, 0.0])
        s = scan_at(grid, truth, beams=121, fov=2 * math.pi * 120 / 121, range_max=8.0)
        return [ScanSample(t, "sick", s)]

    errors = []
    for k in range(1, 41):  # 4 s; odometry missing from 2.0 s to 2.8 s
        t = 0.1 * k
        if not 2.0 < t < 2.85:
            stack.on_odometry(OdomSample(t, np.array([0.5 * t, 0.0, 0.0])))
        stack.on_scans(t, scans(t))
        errors.append(abs(stack.pose()[0][0] - (start[0] + 0.5 * t)))
    gap = errors[20:28]
    assert stack.status()["late_odometry"] >= 5
    assert max(gap) < 0.06  # carried on, not frozen (frozen: 0.4 m behind by 2.8 s)
    assert max(errors[28:]) < 0.04  # the catch-up is not counted on top
    assert stack.odometry_guard.jumps == 0
