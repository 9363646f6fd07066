"""Replaying bags through the robot's loop is deterministic and agrees with the CARMEN replay.

(a) A simulated run recorded by the real recorder replays to the very same poses (vision
included: PNG frames, raw depth; ``[loop] camera_budget = 1.0`` and ``camera_max_hz = 12`` so
that no frame is dropped for CPU time or on the edge of the rate limit).
(b) A bag written by rosbags from the Freiburg CARMEN slice replays to the figures of the
CARMEN replay. The loop differs from the CARMEN replay in two documented ways: LaserScan
holds float32 ranges, and the robot's localizer moves the particles by odometry alone after
0.5 s without a scan. Without those two the poses are the same to float noise.
"""

from __future__ import annotations

import math
import shutil
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("rosbags")
from fakes.data import FREIBURG_LOG
from fakes.worlds import SMALL_WORLD
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys import Stores, get_typestore

from edgeloc.core.amcl import AmclSettings
from edgeloc.evaluation import bag_devices as bd
from edgeloc.evaluation import replay as R
from edgeloc.formats import rosbag
from edgeloc.formats.carmen import CarmenLog, LaserMessage, read_log
from edgeloc.runtime import config

SIM_SECONDS = 8.0
SLICE = 600  # lines of the Freiburg log: 101 scans, 23 s, one 0.92 s gap between scans


def _record_sim(tmp_path: Path, seconds: float = SIM_SECONDS, **record):
    from edgeloc.evaluation.simjob import SimOptions, build
    from edgeloc.runtime.settings.runtime import LoopSettings
    from edgeloc.sim.scenario import SimSettings

    world = tmp_path / "small.toml"
    world.write_text(SMALL_WORLD)
    values = {"enabled": True, "directory": str(tmp_path / "bags"), "rgb_hz": 60.0,
              "depth_hz": 60.0, "rgb_format": "png", **record}  # fmt: skip
    overrides = {"record": values, "loop": {"camera_budget": 1.0, "camera_max_hz": 12.0}}
    cfg = config.load(None, environ={}, system_path=None, overrides=overrides)
    run = build(cfg, SimOptions(world=str(world)))
    start = tuple(float(v) for v in run.scenario.true_pose)
    poses = []
    while run.scenario.now < seconds:
        poses.append(run.loop.tick()["pose"])
        run.loop.rate.wait()
    recorder = run.loop.observers[0]
    fixes = run.loop.counters.fixes
    run.loop.close()
    seed = [cfg.get(LoopSettings).seed, cfg.get(SimSettings).seed]
    grid = run.stack.amcl.grid
    return cfg, grid, recorder, np.array(poses), start, seed, fixes


def test_a_recorded_simulated_run_replays_to_the_same_poses(tmp_path):
    cfg, grid, recorder, poses, start, seed, fixes = _record_sim(tmp_path)
    assert fixes > 10  # the camera and the fusion took part
    data = rosbag.read_bag(recorder.counters.bags[0])
    assert data.recording is not None and data.problems == []
    result = bd.replay_bag(cfg, data, grid, bd.BagReplayOptions(initial_pose=start, seed=seed))
    assert result.fixes == fixes and result.summary["camera_dropped"] == 0
    assert {t: m.source for t, m in result.mounts.items()} == {
        "/sick/scan": "tf_static",
        "/urg/scan": "tf_static",
    }
    assert result.tick_poses.shape == poses.shape
    diff = np.abs(result.tick_poses - poses).max()
    assert diff < 1e-9, f"max pose difference {diff}"
    np.testing.assert_allclose(result.tick_times, np.arange(len(poses)) * 0.1, atol=1e-9)


def test_a_cut_recording_replays_up_to_the_cut(tmp_path):
    cfg, grid, recorder, poses, start, seed, _ = _record_sim(tmp_path, 6.0, chunk_s=0.5)
    bag = Path(recorder.counters.bags[0])
    (mcap,) = bag.glob("*.mcap")
    cut = tmp_path / "cut.mcap"
    shutil.copy(mcap, cut)
    cut.write_bytes(cut.read_bytes()[: cut.stat().st_size // 2])
    data = rosbag.read_bag(cut)
    (problem,) = data.problems
    assert "at offset" in problem and "cut short" in problem
    result = bd.replay_bag(cfg, data, grid, bd.BagReplayOptions(initial_pose=start, seed=seed))
    n = len(result.tick_poses)
    assert 5 < n < len(poses)
    assert np.abs(result.tick_poses - poses[:n]).max() < 1e-9  # what was read replays exactly
    assert result.problems == data.problems


# ----------------------------------------------------------------------------- Freiburg


def write_carmen_bag(log: CarmenLog, path: Path) -> Path:
    """The log as a team would convert it with rosbags: LaserScan on /scan, the laser lines'
    odometry on /odom, the laser's mount on /tf_static."""
    store = get_typestore(Stores.ROS2_JAZZY)
    T = store.types

    def stamp(t: float):
        ns = round(t * 1e9)
        return T["builtin_interfaces/msg/Time"](ns // 10**9, ns % 10**9), ns

    def quat(yaw: float):
        return T["geometry_msgs/msg/Quaternion"](0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2))

    v3, z36 = T["geometry_msgs/msg/Vector3"], np.zeros(36)
    with Writer(path, version=9, storage_plugin=StoragePlugin.MCAP) as w:
        scan_c = w.add_connection("/scan", "sensor_msgs/msg/LaserScan", typestore=store)
        odom_c = w.add_connection("/odom", "nav_msgs/msg/Odometry", typestore=store)
        tf_c = w.add_connection("/tf_static", "tf2_msgs/msg/TFMessage", typestore=store)
        first = log.scans[0]
        mx, my, myaw = R.laser_mount(first)
        st, ns = stamp(first.t)
        mount = T["geometry_msgs/msg/Transform"](v3(mx, my, 0.0), quat(myaw))
        tf = T["geometry_msgs/msg/TransformStamped"](T["std_msgs/msg/Header"](st, "base_link"),
                                                     "laser", mount)  # fmt: skip
        w.write(tf_c, ns, store.serialize_cdr(T["tf2_msgs/msg/TFMessage"]([tf]), tf_c.msgtype))
        for m in log.scans:
            st, ns = stamp(m.t)
            x, y, yaw = m.robot_pose
            pose = T["geometry_msgs/msg/Pose"](T["geometry_msgs/msg/Point"](x, y, 0.0), quat(yaw))
            twist = T["geometry_msgs/msg/Twist"](v3(0.0, 0.0, 0.0), v3(0.0, 0.0, 0.0))
            odom = T["nav_msgs/msg/Odometry"](
                T["std_msgs/msg/Header"](st, "odom"), "base_link",
                T["geometry_msgs/msg/PoseWithCovariance"](pose, z36),
                T["geometry_msgs/msg/TwistWithCovariance"](twist, z36),
            )  # fmt: skip
            w.write(odom_c, ns, store.serialize_cdr(odom, odom_c.msgtype))
            n = len(m.ranges)
            scan = T["sensor_msgs/msg/LaserScan"](
                T["std_msgs/msg/Header"](st, "laser"), m.angle_min,
                m.angle_min + m.angle_increment * (n - 1), m.angle_increment, 0.0, 0.0, 0.0,
                R.scan_range_max(log, m), np.asarray(m.ranges, np.float32),
                np.zeros(0, np.float32),
            )  # fmt: skip
            w.write(scan_c, ns, store.serialize_cdr(scan, scan_c.msgtype))
    return path


def _as_float32(log: CarmenLog) -> CarmenLog:
    """The log as LaserScan carries it: float32 ranges and angles."""
    out = CarmenLog(log.source, [], dict(log.params), log.skipped.copy())

    def f32(v: float) -> float:
        return float(np.float32(v))

    for m in log.messages:
        if isinstance(m, LaserMessage):
            range_max = m.range_max if m.range_max is None else f32(m.range_max)
            ranges = m.ranges.astype(np.float32).astype(np.float64)
            angles = f32(m.angle_min), f32(m.angle_increment)
            m = LaserMessage(
                m.t, m.kind, m.laser, ranges, *angles, range_max, m.laser_pose, m.robot_pose
            )
        out.messages.append(m)
    return out


@pytest.fixture(scope="module")
def freiburg(tmp_path_factory):
    log = read_log(FREIBURG_LOG, max_lines=SLICE)
    grid = R.build_map(log)
    bag = write_carmen_bag(log, tmp_path_factory.mktemp("freiburg") / "freiburg")
    cfg = config.load(None, environ={}, system_path=None)
    return log, grid, rosbag.read_bag(bag), cfg


def _bag_replay(freiburg):
    _, grid, data, cfg = freiburg
    # 100 Hz: above the laser's rate, so that each scan has a tick of its own as in CARMEN's
    options = bd.BagReplayOptions(seed=0, fusion="off", rate_hz=100.0)
    return bd.replay_bag(cfg, data, grid, options)


def test_the_freiburg_bag_replays_to_the_figures_of_the_carmen_log(freiburg):
    log, grid, data, cfg = freiburg
    assert data.mount("laser", "base_link") is not None
    carmen = R.replay(log, grid, cfg.get(AmclSettings), np.random.default_rng(0))
    bag = _bag_replay(freiburg)
    np.testing.assert_allclose(bag.times, carmen.times, atol=1e-6)
    truth = R.read_truth(FREIBURG_LOG)
    ours = R.error_stats(bag.poses, R.align_truth(bag.times, truth))
    theirs = R.error_stats(carmen.poses, R.align_truth(carmen.times, truth))
    assert ours["mean_m"] == pytest.approx(theirs["mean_m"], abs=0.005)
    assert ours["max_m"] == pytest.approx(theirs["max_m"], abs=0.01)
    assert ours["mean_yaw_deg"] == pytest.approx(theirs["mean_yaw_deg"], abs=0.2)
    assert ours["lost_fraction"] == theirs["lost_fraction"] == 0.0
    assert np.abs(bag.poses - carmen.poses)[:, :2].max() < 0.05


def test_without_the_two_known_differences_the_poses_are_the_same(freiburg, monkeypatch):
    import edgeloc.runtime.localizer as localizer

    log, grid, _, cfg = freiburg
    monkeypatch.setattr(localizer, "PREDICT_AFTER_S", math.inf)  # no odometry-only steps
    carmen = R.replay(_as_float32(log), grid, cfg.get(AmclSettings), np.random.default_rng(0))
    bag = _bag_replay(freiburg)
    assert bag.updates == carmen.updates
    assert np.abs(bag.poses - carmen.poses).max() < 1e-9


def test_mounts_come_from_the_config_without_tf_static(freiburg, tmp_path):
    _, _, data, cfg = freiburg
    data = rosbag.BagData(data.source, data.storage, data.topics, data.selection,
                          data.scans, data.odometry)  # fmt: skip
    (mount,) = bd.laser_mounts(cfg, data, "base_link").values()
    assert (mount.x, mount.y, mount.yaw, mount.source) == (0.25, 0.0, 0.0,
                                                          "[robot] front_laser_pose")  # fmt: skip


def test_an_upside_down_laser_is_turned_round():
    record = rosbag.LaserRecord(0, 0, "/scan", "laser", np.array([1.0, 2.0, 3.0]), -0.1, 0.1,
                                0.0, 5.0)  # fmt: skip
    clock = bd.BagClock(0)
    laser = bd.BagLaser("l", [record], bd.Mount(0.0, 0.0, 0.0, upside_down=True), clock)
    (sample,) = laser.poll()
    np.testing.assert_array_equal(sample.scan.ranges, [3.0, 2.0, 1.0])
    # beam i of the flipped laser points where beam n-1-i pointed, mirrored: -0.1 + 0.1 i
    np.testing.assert_allclose(sample.scan.angles(), [-0.1, 0.0, 0.1])


def test_a_scan_with_beam_timing_is_matched_at_its_mean_beam_time():
    # ROS stamps a LaserScan at its first beam; 681 beams 97.66 us apart (a URG) were
    # measured on average 33.2 ms later. Without beam timing (edgeloc's own bags) the stamp
    # is the measurement time.
    ranges = np.full(681, 2.0)
    timed = rosbag.LaserRecord(0, 5_000_000_000, "/scan", "laser", ranges, -2.0, 0.006,
                               0.02, 4.0, 0.1 / 1024)  # fmt: skip
    untimed = rosbag.LaserRecord(0, 5_000_000_000, "/scan", "laser", ranges, -2.0, 0.006,
                                 0.02, 4.0)  # fmt: skip
    clock = bd.BagClock(1_000_000_000)
    (a,) = bd.BagLaser("l", [timed], bd.Mount(0.0, 0.0, 0.0), clock).poll()
    (b,) = bd.BagLaser("l", [untimed], bd.Mount(0.0, 0.0, 0.0), clock).poll()
    assert a.t == pytest.approx(4.0 + 340 * 0.1 / 1024, abs=1e-9)
    assert b.t == pytest.approx(4.0, abs=1e-12)
