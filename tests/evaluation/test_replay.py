"""Replay, map building, boxes and scoring; the real log only as a short slice."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from fakes.data import FREIBURG_LOG
from fakes.synthetic_maps import office

from edgeloc.core.amcl import AmclSettings
from edgeloc.core.map import OCCUPIED
from edgeloc.errors import MapError
from edgeloc.evaluation import replay as R
from edgeloc.formats.carmen import CarmenLog, LaserMessage, read_log
from edgeloc.formats.map_files import load_map, save_map

FREIBURG = str(FREIBURG_LOG)
SLICE = 1500  # lines: 327 scans, 32 m of driving


def _synthetic_log(grid, poses) -> CarmenLog:
    log = CarmenLog("synthetic")
    inc = math.radians(1.0)
    for i, p in enumerate(poses):
        r = grid.cast_rays(p, -math.pi / 2 + inc * np.arange(181), 13.0, step=0.01)
        log.messages.append(
            LaserMessage(
                float(i), "FLASER", "front", r, -math.pi / 2, inc, 30.0, tuple(p), tuple(p)
            )
        )
    return log


def test_build_map_puts_walls_where_they_are(tmp_path):
    grid = office()
    poses = np.array([[1.0 + 0.2 * i, 1.5, 0.0] for i in range(20)])
    built = R.build_map(_synthetic_log(grid, poses))
    # The inner wall's west face is at x = 6.0; the built map has it within a cell.
    row = built.world_to_cell([[0.0, 2.0]])[0, 0]
    cols = np.flatnonzero(built.occupancy[row] == OCCUPIED)
    xs = built.cell_to_world(np.column_stack([np.full(cols.size, row), cols]))[:, 0]
    assert np.min(np.abs(xs - 6.0)) <= 0.05
    assert built.occupancy_at([[3.0, 1.5]])[0] == 0  # driven through: free
    path = save_map(built, tmp_path / "m.yaml")
    again = load_map(path)
    assert np.array_equal(again.occupancy, built.occupancy)
    assert again.origin == pytest.approx(built.origin)


def test_load_map_errors_name_the_file(tmp_path):
    (tmp_path / "m.yaml").write_text("image: gone.pgm\nresolution: 0.05\norigin: [0, 0, 0]\n")
    with pytest.raises(MapError, match="image: cannot read"):
        load_map(tmp_path / "m.yaml")
    with pytest.raises(MapError, match="cannot read"):
        load_map(tmp_path / "nothing.yaml")


def test_ray_box_ranges_hand_values():
    box = R.Box((2.0, 0.0, 0.0), (1.0, 1.0))  # x ∈ [1.5, 2.5], y ∈ [-0.5, 0.5]
    origins = np.array([[0.0, 0.0]])
    angles = np.array([[0.0, math.pi / 2, math.atan2(0.4, 1.5)]])
    r = R.ray_box_ranges(origins, angles, [box])[0]
    assert r[0] == pytest.approx(1.5)
    assert r[1] == math.inf
    assert r[2] == pytest.approx(math.hypot(1.5, 0.4))
    rotated = R.Box((2.0, 0.0, math.pi / 4), (1.0, 1.0))  # a diamond: corner at x = 2 - 0.707
    assert R.ray_box_ranges(origins, angles[:, :1], [rotated])[0, 0] == pytest.approx(
        2.0 - math.sqrt(0.5)
    )


def test_inject_boxes_shortens_only_the_beams_that_hit():
    grid = office()
    log = _synthetic_log(grid, np.array([[1.0, 1.5, 0.0]]))
    box = R.Box((3.0, 1.5, 0.0), (0.4, 0.4))
    changed = R.inject_boxes(log, [box]).scans[0]
    original = log.scans[0]
    ahead = 90  # beam index 90 looks along +x
    assert changed.ranges[ahead] == pytest.approx(1.8, abs=1e-6)
    assert changed.ranges[0] == original.ranges[0]
    boxes = R.place_boxes(
        grid, np.array([[1.0 + 0.5 * i, 1.5, 0.0] for i in range(8)]), 3, np.random.default_rng(0)
    )
    assert len(boxes) == 3


def test_error_stats_and_recovery_distance_hand_values():
    truth = np.column_stack([np.arange(6.0), np.zeros(6), np.zeros(6)])
    poses = truth.copy()
    poses[1:3, 1] = 1.0  # lost (1 m off) at scans 1 and 2, then fine
    poses[5, 2] = math.radians(10)
    e = R.error_stats(poses, truth)
    assert e["mean_m"] == pytest.approx(2 / 6)
    assert e["max_m"] == pytest.approx(1.0)
    assert e["lost_fraction"] == pytest.approx(2 / 6)
    assert e["mean_yaw_deg"] == pytest.approx(10 / 6)
    # Lost from scan 1 until scan 2; good again at scan 3: 2 m driven from scan 1.
    assert R.recovery_distance(poses, truth, since=1) == pytest.approx(2.0)


def test_convergence_distance_ignores_later_excursions():
    truth = np.column_stack([np.arange(30.0), np.zeros(30), np.zeros(30)])  # 1 m a scan
    poses = truth.copy()
    poses[:4, 1] = 5.0  # globally wrong for scans 0-3
    poses[20, 1] = 1.0  # a tracking excursion much later
    assert R.convergence_distance(poses, truth, hold_m=10.0) == pytest.approx(4.0)
    assert R.recovery_distance(poses, truth, since=0) == pytest.approx(21.0)  # "for good"
    # Good for less than hold_m before the next bad scan does not count as converged.
    poses[8, 1] = 1.0
    assert R.convergence_distance(poses, truth, hold_m=10.0) == pytest.approx(9.0)
    poses[:, 1] = 5.0
    assert R.convergence_distance(poses, truth) == math.inf


def test_truth_from_csv_and_alignment(tmp_path):
    csv = tmp_path / "t.csv"
    csv.write_text("t,x,y,yaw\n0,0,0,0\n10,10,0,0.2\n")
    truth = R.read_truth(csv)
    aligned = R.align_truth(np.array([2.5, 5.0, 7.5]), truth)
    assert aligned == pytest.approx(np.array([[2.5, 0, 0.05], [5.0, 0, 0.1], [7.5, 0, 0.15]]))


def _simple_odometry_noise(poses: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    # Test-only drift model: 2 % scale error and 0.5°/m heading drift, plus jitter.
    from edgeloc.core.geometry import se2_between, se2_compose

    steps = se2_between(poses[:-1], poses[1:])
    dist = np.hypot(steps[:, 0], steps[:, 1])
    steps[:, :2] *= 1.02
    steps[:, 2] += math.radians(0.5) * dist + rng.normal(0, 0.002, len(steps))
    out = [poses[0]]
    for s in steps:
        out.append(se2_compose(out[-1], s))
    return np.array(out)


def test_replay_a_real_log_slice_with_noisy_odometry():
    log = read_log(FREIBURG, max_lines=SLICE)
    grid = R.build_map(log)
    truth = np.array([m.robot_pose for m in log.scans])
    params = AmclSettings(min_particles=300, max_particles=1000)
    res = R.replay(
        log, grid, params, np.random.default_rng(0), odometry_noise=_simple_odometry_noise
    )
    e = R.error_stats(res.poses, truth)
    odom = R.error_stats(res.odometry, truth)
    assert odom["max_m"] > 0.4  # the noise is real
    assert e["mean_m"] < 0.06
    assert e["lost_fraction"] == 0.0
    assert 50 < res.updates < len(truth)
    assert res.cpu_s_per_update > 0


def test_replay_command_writes_the_json_contract(tmp_path):
    from edgeloc.cli.main import main

    grid = R.build_map(read_log(FREIBURG, max_lines=600))
    yaml = save_map(grid, tmp_path / "f.yaml")
    out = tmp_path / "r.json"
    code = main(
        ["replay", FREIBURG, "--map", str(yaml), "--truth", FREIBURG, "--max-lines", "600",
         "--json", str(out), "--quiet"]
    )  # fmt: skip
    assert code == 0
    data = json.loads(out.read_text())
    assert {"poses", "updates", "cpu_s_per_update", "errors"} <= set(data)
    assert set(data["errors"]) >= {"mean_m", "sd_m", "max_m", "mean_yaw_deg", "lost_fraction"}
    assert len(data["poses"]) == data["scans"] and len(data["poses"][0]) == 4
    assert data["errors"]["mean_m"] < 0.06


def test_map_build_command_writes_yaml_and_pgm(tmp_path):
    from edgeloc.cli.main import main

    out = tmp_path / "built.yaml"
    assert main(["map", "build", FREIBURG, "-o", str(out), "--max-lines", "400", "--quiet"]) == 0
    grid = load_map(out)
    assert (tmp_path / "built.pgm").is_file()
    assert grid.resolution == 0.05
    assert (grid.occupancy == OCCUPIED).sum() > 500


def test_replay_learns_an_injected_odometry_bias(tmp_path):
    from edgeloc.cli.main import main

    grid = R.build_map(read_log(FREIBURG, max_lines=SLICE))
    yaml = save_map(grid, tmp_path / "f.yaml")
    out = tmp_path / "r.json"
    code = main(
        ["replay", FREIBURG, "--map", str(yaml), "--truth", FREIBURG, "--max-lines", str(SLICE),
         "--odom-bias", "0.03,0.0,3.0", "--odom-calibration", "on", "--seed", "1",
         "--json", str(out), "--quiet"]
    )  # fmt: skip
    assert code == 0
    data = json.loads(out.read_text())
    cal = data["odom_calibration"]
    assert cal["enabled"] is True and cal["segments"] >= 5
    assert 1.0 < cal["heading_drift"] <= 5.0  # learning towards the injected 3 deg/m
    assert cal["trajectory"][0] == [0.0, 0.0, 0.0, 0.0]
    assert data["odometry_errors"]["max_m"] > 0.5  # the bias is real
    assert data["errors"]["mean_m"] < 0.06


def test_odom_bias_must_be_three_numbers(capsys):
    from edgeloc.cli.main import main

    with pytest.raises(SystemExit):
        main(["replay", FREIBURG, "--odom-bias", "0.03,3.0"])
    assert "SCALE,TURN,DRIFT" in capsys.readouterr().err
