"""``edgeloc bench``: the report table, the budget verdicts, and the robot-only process."""

import json
import math

import pytest

from edgeloc.evaluation import bench, bench_outputs, bench_robot
from edgeloc.runtime import config


def figures(**over: float) -> dict:
    r = {key: 1.0 for _, key, _, base, _ in bench.ROWS for key in (key, base) if key}
    r.update(
        threshold_ms=1.0,
        threshold_naive_ms=50.0,
        one_code_tracking_ms=2.5,
        paper_one_code_ms=5.0,
        loop_cpu_share=0.03,
        baseline_loop_cpu_share=0.045,
        robot_loop_cpu_share=0.035,
        robot_hwm_mb=140.0,
        rss_mb=210.0,
        startup_to_first_pose_s=2.5,
        robot_first_pose_s=0.4,
        amcl_particles_after_convergence=100,
        robot_rss_stages_mb={"python": 26.0, "numpy": 29.0, "hwm_before_run": 99.0, "run": 40.0},
    )
    r.update(over)
    return r


def test_table_shows_baselines_ratios_and_verdicts():
    text = bench.table(figures())
    rows = {line[:37].strip(): line for line in text.splitlines()}
    assert "50.0x" in rows["threshold, integral image (ms)"]
    tracking = rows["image -> robot pose, tracking (ms)"]
    assert "2.0x" in tracking and "<= 1 MISSED" in tracking
    loop = rows["whole loop, share of one core"]
    assert "decode every frame" in loop and "1.5x" in loop
    robot = rows["whole loop, robot process"]  # the budget is judged on the robot process
    assert "sim-subtracted" in robot and "<= 0.04 ok" in robot
    assert "<= 150 ok" in rows["peak RSS, robot process (MB)"]
    assert "budget" not in rows["peak RSS incl. simulator (MB)"][-12:]
    assert "robot RSS by stage (MB): python +26, numpy +3, run +11" in text


def test_the_rss_budget_is_judged_on_the_robot_process():
    assert bench.within_budget(figures())["rss_mb"]  # 140 MB robot, 210 with the simulator
    assert not bench.within_budget(figures(robot_hwm_mb=151.0))["rss_mb"]
    r = figures()
    del r["robot_hwm_mb"]
    assert not bench.within_budget(r)["rss_mb"]  # no robot figure: the upper bound counts


def test_the_start_up_budget_is_judged_on_the_robot_process():
    assert bench.within_budget(figures())["startup_to_first_pose_s"]  # 0.4 s, sim 2.5 s
    r = figures()
    del r["robot_first_pose_s"]
    assert not bench.within_budget(r)["startup_to_first_pose_s"]


def test_the_loop_budget_is_judged_on_the_robot_process():
    assert bench.within_budget(figures())["loop_cpu_share"]  # robot 3.5 %
    assert not bench.within_budget(figures(robot_loop_cpu_share=0.05))["loop_cpu_share"]
    r = figures(loop_cpu_share=0.05)
    del r["robot_loop_cpu_share"]
    assert not bench.within_budget(r)["loop_cpu_share"]  # no robot figure: the sim's counts


def test_every_budget_line_says_the_host_load_it_ran_under():
    load = {"load_1m": 0.42, "load_1m_start": 0.3, "steal_pct": 1.5, "probe_ms": 12.25}
    r = figures(host_load={name: load for name in set(bench.BUDGET_MEASUREMENT.values())})
    text = bench.table(r)
    budget_lines = [line for line in text.splitlines() if "<= " in line or "(budget" in line]
    assert budget_lines
    assert all("[load 0.42, steal 1.5 %, probe 12.2 ms]" in line for line in budget_lines)
    # an older record without the probe still reads
    del load["probe_ms"]
    assert "[load 0.42, steal 1.5 %]" in bench.table(r)


def test_host_load_is_measured_around_a_figure():
    out: dict = {}
    got = bench.measured(out, "x", lambda: {"figure": 1.0})
    assert got == {"figure": 1.0} and out["figure"] == 1.0
    load = out["host_load"]["x"]
    assert set(load) == {"load_1m", "load_1m_start", "steal_pct", "probe_ms"}
    assert load["load_1m"] >= 0 and (math.isnan(load["steal_pct"]) or load["steal_pct"] >= 0)
    assert 0.1 < load["probe_ms"] < 10_000


def test_the_speed_probe_times_a_fixed_workload_in_cpu_time():
    clock = iter([0.0, 0.030, 1.0, 1.020, 2.0, 2.025]).__next__  # passes of 30, 20, 25 ms
    assert bench.speed_probe_ms(3, clock) == pytest.approx(20.0)  # the least disturbed


def test_rows_skip_missing_figures():
    r = figures()
    del r["decode_sick_us"]
    assert "SICK scan decode" not in bench.table(r)


@pytest.mark.slow
def test_robot_process_runs_the_runtime_without_the_simulator(tmp_path):
    cfg = config.defaults()
    rec = bench_robot.record_inputs(cfg, tmp_path, 0.5)
    assert rec["frames"] >= 10 and (tmp_path / "map.yaml").exists()
    r = bench_robot.run_robot_child(tmp_path)
    json.dumps(r)  # what the child prints
    assert r["robot_camera_frames"] >= 5  # the first frames wait for the warm-up
    # only the [sim] parameter classes the config loader declares: no world, no renderer
    assert set(r["robot_sim_modules"]) <= {"edgeloc.sim", "edgeloc.sim.params"}
    # the peak without the recording can sit below the current RSS with it
    assert r["robot_hwm_with_recording_mb"] >= r["robot_rss_mb"] > 30.0
    assert r["robot_hwm_mb"] > 30.0
    assert list(r["robot_rss_stages_mb"])[:3] == ["python", "numpy", "cv2_zxing"]
    assert math.isfinite(r["robot_first_pose_s"]) and r["robot_loop_cpu_share"] > 0


@pytest.mark.slow
def test_the_live_view_figure_is_measured_beside_the_loop_without_it():
    r = bench_outputs.view_figures(config.defaults(), sim_seconds=1.5)
    assert 0 < r["view_added_cpu_pct"] < 100 and r["view_baseline_loop_cpu_pct"] > 0
    assert r["view_client_states"] >= 3 and r["view_client_thumbs"] >= 1  # one client served
    row = next(line for line in bench.table(figures(**r)).splitlines() if "live view" in line)
    assert "loop without it" in row and "<= 1" in row


# Zenoh keeps a process-wide async runtime (threads, eventfds) after its sessions close.
@pytest.mark.slow
@pytest.mark.leaks_ok
def test_the_ros2_figure_is_measured_beside_the_loop_without_it():
    for module in ("zenoh", "rosbags", "xxhash"):
        pytest.importorskip(module, reason="the ros2 extra is not installed")
    r = bench_outputs.ros2_figures(config.defaults(), sim_seconds=1.5)
    assert math.isfinite(r["ros2_added_cpu_pct"]) and r["ros2_baseline_loop_cpu_pct"] > 0
    assert r["ros2_amcl_pose_received"] >= 5 and r["ros2_particle_clouds_received"] >= 1
    row = next(line for line in bench.table(figures(**r)).splitlines() if "ROS 2" in line)
    assert "10 Hz pose + 2 Hz particles" in row and "<= 0.3" in row
