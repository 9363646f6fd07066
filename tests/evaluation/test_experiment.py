import json

import pytest
from fakes.worlds import SMALL_WORLD

from edgeloc.cli.main import main
from edgeloc.evaluation.experiment import PAPER, run_experiment, table


def test_experiment_json_schema_and_table(tmp_path):
    world = tmp_path / "small.toml"
    world.write_text(SMALL_WORLD)
    result = run_experiment(["amcl", "amcl+qr(paper)"], 1, world=str(world), jobs=1)
    assert set(result["conditions"]) == {"amcl", "amcl+qr(paper)"}
    for name, stats in result["conditions"].items():
        assert set(stats) == {"mean_m", "sd_m", "max_m", "n"}
        assert stats["n"] == 2  # two waypoints in the small world
        rows = result["per_waypoint"][name]
        assert [r[:2] for r in rows] == [[0, 0], [0, 1]]
        assert stats["max_m"] == pytest.approx(max(r[2] for r in rows), abs=1e-4)
    assert result["details"]["amcl+qr(paper)"][0]["decisions"].get("reset", 0) > 0
    text = table(result)
    assert f"{PAPER['amcl'][0] * 100:10.1f}" in text  # the paper's number beside ours


def test_experiment_cli(tmp_path, capsys):
    world = tmp_path / "small.toml"
    world.write_text(SMALL_WORLD)
    out, plot = tmp_path / "exp.json", tmp_path / "exp.png"
    argv = ["experiment", "--world", str(world), "--runs", "1", "--conditions", "amcl", "amcl+qr"]
    argv += ["--jobs", "1", "--json", str(out), "--plot", str(plot)]
    assert main(argv) == 0
    data = json.loads(out.read_text())
    assert set(data["conditions"]) == {"amcl", "amcl+qr"}
    assert plot.stat().st_size > 2000
    assert "condition" in capsys.readouterr().out


def test_worst_seed_is_the_highest_per_seed_mean_and_max():
    from edgeloc.evaluation.experiment import worst_seed

    rows = [[0, 0, 0.02], [0, 1, 0.04], [1, 0, 0.01], [1, 1, 0.09], [2, 0, 0.05], [2, 1, 0.05]]
    # seeds 5, 6, 7: means 3, 5, 5 cm, maxima 4, 9, 5 cm
    worst = worst_seed(rows, seed=5)
    assert worst["max_m"] == 0.09 and worst["max_seed"] == 6
    assert worst["mean_m"] == 0.05 and worst["mean_seed"] in (6, 7)
    assert worst_seed([], 0)["mean_seed"] is None


def test_table_shows_world_worst_seed_and_nees_and_reads_old_documents():
    stats = {"mean_m": 0.03, "sd_m": 0.01, "max_m": 0.12, "n": 26}
    doc = {
        "conditions": {"amcl+qr": stats},
        "worst_seed": {"amcl+qr": {"mean_m": 0.041, "mean_seed": 1, "max_m": 0.12, "max_seed": 0}},
        "consistency": {
            "amcl+qr": {
                "in_band": 0.914,
                "above_band": 0.03,
                "in_band_along": 0.95,
                "in_band_across": 0.9,
                "track_mean_m": 0.018,
                "track_max_m": 0.083,
            }
        },
        "runs": 2,
        "seed": 0,
        "world": "corridors",
    }
    text = table(doc)
    assert "world corridors, 2 seeds from 0" in text
    row = next(line for line in text.splitlines() if line.startswith("amcl+qr"))
    cells = ["amcl+qr", "3.0", "1.0", "12.0", "26", "4.1", "(s1)", "91%", "3%", "95%", "90%"]
    assert row.split()[:12] == [*cells, "1.8/8.3"]
    # A document of the old format (no world, worst seed or consistency) still prints.
    old = table({"conditions": {"amcl": stats}, "runs": 2, "seed": 0})
    assert f"{PAPER['amcl'][0] * 100:10.1f}" in old


def test_seeds_is_the_runs_option():
    from edgeloc.cli.main import build_parser

    args = build_parser().parse_args(["experiment", "--seeds", "4"])
    assert args.runs == 4
    assert build_parser().parse_args(["experiment", "--runs", "3"]).runs == 3


def test_particles_conditions_run_the_particles_policy_beside_the_papers_rows():
    from edgeloc.cli.main import build_parser
    from edgeloc.evaluation.experiment import CONDITIONS, PAPER_ROW_FOR

    assert CONDITIONS["amcl+qr(particles)"] == ("particles", False)
    assert CONDITIONS["amcl+qr*(particles)"] == ("particles", True)
    assert PAPER_ROW_FOR["amcl+qr(particles)"] == "amcl+qr"
    assert PAPER_ROW_FOR["amcl+qr*(particles)"] == "amcl+qr*"
    # The default run includes them.
    default = build_parser().parse_args(["experiment"]).conditions
    assert {"amcl+qr(particles)", "amcl+qr*(particles)"} <= set(default)
    stats = {"mean_m": 0.021, "sd_m": 0.012, "max_m": 0.077, "n": 32}
    names = ["amcl+qr", "amcl+qr*(particles)"]
    doc = {"conditions": dict.fromkeys(names, stats), "runs": 2, "seed": 0}
    lines = table(doc).splitlines()
    rows = [next(line for line in lines if line.split()[0] == n) for n in names]
    # The longest name still leaves the columns aligned, and the paper's row stands beside it.
    assert rows[0].index(" 2.1 ") == rows[1].index(" 2.1 ")
    assert rows[1].split()[:5] == ["amcl+qr*(particles)", "2.1", "1.2", "7.7", "32"]
    assert rows[1].rstrip().endswith(f"{PAPER['amcl+qr*'][0] * 100:10.1f} {5.5:8.1f}         -")
