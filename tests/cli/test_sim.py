"""``edgeloc sim`` end to end on a small world: the whole loop, the report and the plot."""

import json
import math

import pytest
from fakes.worlds import SMALL_WORLD

from edgeloc.cli.main import main


def test_sim_runs_the_whole_loop_and_reports(tmp_path, capsys):
    world = tmp_path / "small.toml"
    world.write_text(SMALL_WORLD)
    out, plot = tmp_path / "run.json", tmp_path / "run.png"
    argv = ["sim", "--world", str(world), "--seed", "5", "--json", str(out), "--plot", str(plot)]
    assert main(argv) == 0
    text = capsys.readouterr().out
    assert "fusion gated" in text and "error at the 2 stops" in text
    report = json.loads(out.read_text())
    assert report["finished"] and report["options"]["seed"] == 5
    assert [s["waypoint"] for s in report["stops"]] == [0, 1]
    first = report["stops"][0]
    assert math.dist(first["true_pose"][:2], (1.5, 0.0)) < 0.1  # it drove by its estimate
    assert report["errors"]["max_m"] < 0.10  # localized all the way
    assert report["loop"]["fixes"] > 0  # the code above waypoint 1 was seen and used
    assert report["loop"]["decisions"].get("fuse", 0) > 0
    assert report["loop"]["overruns"] == 0
    assert plot.stat().st_size > 5000


def test_sim_off_policy_runs_without_camera(tmp_path, capsys):
    world = tmp_path / "small.toml"
    world.write_text(SMALL_WORLD)
    out = tmp_path / "run.json"
    assert main(["sim", "--world", str(world), "--fusion", "off", "--json", str(out)]) == 0
    report = json.loads(out.read_text())
    assert report["loop"]["camera_frames"] == 0 and report["sim"]["frames_rendered"] == 0
    assert report["errors"]["n"] == 2


def test_sim_global_start_in_a_symmetric_room_localizes_at_the_first_code(tmp_path):
    # A plain rectangle: the lasers alone cannot tell the robot from its 180° twin (seed 1
    # takes the twin and drives to the mirrored stop 0); the code over stop 0, seen on the
    # way there, can: three frames that agree, and the lasers fit as well there.
    import filterpy.kalman  # noqa: F401  imported already, so no fix waits for it

    world = tmp_path / "small.toml"
    world.write_text(SMALL_WORLD)

    def run(*extra: str) -> dict:
        out = tmp_path / "run.json"
        argv = ["sim", "--world", str(world), "--global", "--seed", "1", "--laps", "2"]
        assert main([*argv, "--json", str(out), *extra]) == 0
        return json.loads(out.read_text())

    alone = run("--fusion", "off")
    assert alone["options"]["global_start"] is True
    assert min(s["error_m"] for s in alone["stops"]) > 2.5  # the twin, for good
    with_code = run()
    assert "defer" not in with_code["loop"]["decisions"]
    assert max(s["error_m"] for s in with_code["stops"]) < 0.1  # the code put it right
    assert with_code["loop"]["decisions"]["reset"] == 1


def test_sim_over_the_wire_runs_the_real_drivers(tmp_path):
    """--wire: real SICK/URG/base drivers over pyserial to emulators fed by the scenario."""
    from edgeloc.evaluation.simjob import SimOptions, build
    from edgeloc.runtime import config

    world = tmp_path / "small.toml"
    world.write_text(SMALL_WORLD)
    run = build(config.defaults(), SimOptions(fusion="off", world=str(world), wire=True))
    try:
        while run.scenario.now < 4.0:
            record = run.loop.tick()
            run.loop.rate.wait()
        drivers = {d.name: d.driver for d in (*run.loop.lasers, run.loop.base)}
        assert type(drivers["sick"].driver).__name__ == "Lms200"
        assert type(drivers["urg"].driver).__name__ == "HokuyoUrg"
        assert type(drivers["base"].driver).__name__ == "AtrvBase"
        assert record["devices"] == {"sick": "up", "urg": "up", "base": "up"}
        true = run.scenario.true_pose
        # Tracking while driving at 0.5 m/s; wire odometry (10 Hz reports) lags by 0.1-0.4 s.
        assert math.dist(record["pose"][:2], true[:2]) < 0.3
        assert run.scenario.true_pose[0] > 0.5  # the robot really drove
        assert drivers["sick"].driver.counters.checksum_errors == 0
    finally:
        run.loop.close()


def test_sim_faults_option(tmp_path, capsys):
    world = tmp_path / "small.toml"
    world.write_text(SMALL_WORLD)
    out = tmp_path / "run.json"
    argv = ["sim", "--world", str(world), "--fusion", "off", "--json", str(out)]
    assert main([*argv, "--faults", "silent:sick=3s@2,odom_jump=0.2;0;5@4"]) == 0
    assert "faults silent:sick=3s@2" in capsys.readouterr().out
    report = json.loads(out.read_text())
    assert report["finished"] and report["errors"]["max_m"] < 0.3
    assert main([*argv, "--faults", "nonsense=1"]) == 1
    assert "nonsense" in capsys.readouterr().err


def test_sim_view_serves_the_live_view_and_paces_to_real_time(tmp_path, capsys, monkeypatch):
    import edgeloc.evaluation.simjob as simjob

    world = tmp_path / "small.toml"
    world.write_text(SMALL_WORLD)
    monkeypatch.setenv("EDGELOC_VIEW__PORT", "0")  # any free port
    argv = ["sim", "--world", str(world), "--fusion", "off", "--view"]
    assert main([*argv, "--speed", "40"]) == 0
    assert "live view: http://127.0.0.1:" in capsys.readouterr().err  # the URL, logged

    class Paced(Exception):
        pass

    def run_sim(cfg, options, **_):
        raise Paced(options.speed, cfg.view.enabled)

    monkeypatch.setattr(simjob, "run_sim", run_sim)
    with pytest.raises(Paced) as paced:
        main(argv)
    assert paced.value.args == (1.0, True)  # real time unless --speed says otherwise
