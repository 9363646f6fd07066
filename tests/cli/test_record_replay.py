"""``edgeloc record run`` and ``edgeloc replay BAG`` from the command line."""

from __future__ import annotations

import json

import pytest

pytest.importorskip("rosbags")
from fakes.worlds import SMALL_WORLD

from edgeloc.cli.main import main


@pytest.fixture
def sim_files(tmp_path):
    from edgeloc.sim.floorplan import rasterize, write_map_server
    from edgeloc.sim.world import load_world

    world = tmp_path / "small.toml"
    world.write_text(SMALL_WORLD)
    write_map_server(rasterize(load_world(str(world))), tmp_path / "map.yaml")
    cfg = tmp_path / "edgeloc.toml"
    cfg.write_text("[record]\nrgb_hz = 30.0\n[loop]\ncamera_budget = 1.0\n")
    return world, tmp_path / "map.yaml", cfg


def test_record_run_sim_then_replay_the_bag(tmp_path, sim_files, capsys):
    world, map_yaml, cfg = sim_files
    args = ["--config", str(cfg), "record", "run", str(tmp_path / "bags"), "--seconds", "4"]
    assert main([*args, "--sim", "--world", str(world)]) == 0
    captured = capsys.readouterr()
    (bag,) = captured.out.split()
    assert "write_errors 0" in captured.err
    out = tmp_path / "replay.json"
    code = main(["--config", str(cfg), "replay", bag, "--map", str(map_yaml), "--json",
                 str(out), "--quiet"])  # fmt: skip
    assert code == 0
    result = json.loads(out.read_text())
    assert result["bag"]["edgeloc_recording"] and result["bag"]["map_matches_recording"]
    assert result["bag"]["scan_topics"] == ["/sick/scan", "/urg/scan"]
    assert result["bag"]["image_topic"] == "/camera/rgb/image_raw/compressed"
    assert result["loop"]["ticks"] == 40 and result["fixes"] > 0
    assert "landmark fixes" in capsys.readouterr().err


def test_replay_of_a_bag_refuses_carmen_only_options_and_names_bad_topics(
    tmp_path, sim_files, capsys
):
    world, map_yaml, cfg = sim_files
    args = ["--config", str(cfg), "record", "run", str(tmp_path / "bags"), "--seconds", "1"]
    assert main([*args, "--sim", "--world", str(world)]) == 0
    (bag,) = capsys.readouterr().out.split()
    replay = ["--config", str(cfg), "replay", bag, "--map", str(map_yaml), "--quiet"]
    assert main([*replay, "--boxes", "3"]) == 1
    assert "--boxes: only for CARMEN logs" in capsys.readouterr().err
    assert main([*replay, "--scan-topic", "/scan"]) == 1
    assert "--scan-topic /scan: no such topic (of that type: /sick/scan, /urg/scan)" in (
        capsys.readouterr().err
    )


def test_record_run_needs_seconds_and_record_kinect_frames(tmp_path, capsys):
    assert main(["record", "run", str(tmp_path / "x"), "--sim"]) == 1
    assert "--seconds" in capsys.readouterr().err
    assert main(["record", "kinect", str(tmp_path / "y"), "--sim"]) == 1
    assert "--frames" in capsys.readouterr().err
