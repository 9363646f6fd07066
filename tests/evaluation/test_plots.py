"""The lab's figures: each function writes a 150 dpi PNG of its size that decodes, is not
blank and shows the data's colours; matplotlib stays out of the robot process."""

from __future__ import annotations

import ast
import math
import subprocess
import sys
import tomllib
from pathlib import Path
from types import SimpleNamespace

import cv2
import numpy as np
import pytest
from fakes.synthetic_maps import office
from fakes.worlds import SMALL_WORLD

from edgeloc.errors import EdgelocError
from edgeloc.evaluation import report_plot as rp
from edgeloc.evaluation.campaign import CaseResult
from edgeloc.evaluation.forged import Row
from edgeloc.evaluation.simjob import SimOptions, SimReport, StopError
from edgeloc.sim.world import parse_world

PACKAGE = Path(rp.__file__).resolve().parents[1]


def read_png(path: Path, size: tuple[float, float]) -> np.ndarray:
    """The PNG as BGR, after checking it decodes, has ``size`` inches at 150 dpi and is
    not blank."""
    img = cv2.imread(str(path), cv2.IMREAD_COLOR)
    assert img is not None, f"{path} does not decode"
    assert img.shape[:2] == (round(size[1] * rp.DPI), round(size[0] * rp.DPI))
    assert img.std() > 20  # more than a blank page
    return img


def pixels_of(img: np.ndarray, colour: str, tol: int = 4) -> int:
    """How many pixels have ``colour`` ("#rrggbb"), within ``tol`` per channel."""
    rgb = np.array([int(colour[i : i + 2], 16) for i in (1, 3, 5)])
    bgr = rgb[::-1]
    return int(np.all(np.abs(img.astype(int) - bgr) <= tol, axis=2).sum())


# --------------------------------------------------------------------------- the extra


def test_matplotlib_is_imported_only_inside_the_plotting_functions():
    """Only in report_plot, and there only inside functions (or for the type checker):
    importing any module of the package, the robot's included, cannot load matplotlib."""
    offenders = []
    for path in sorted(PACKAGE.rglob("*.py")):
        tree = ast.parse(path.read_text(encoding="utf-8"))
        allowed = {
            id(n)
            for block in ast.walk(tree)
            if isinstance(block, ast.FunctionDef)
            or (isinstance(block, ast.If) and ast.unparse(block.test) == "TYPE_CHECKING")
            for n in ast.walk(block)
        }
        for node in ast.walk(tree):
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                names = [node.module or ""]
            else:
                continue
            if not any(n.split(".")[0] == "matplotlib" for n in names):
                continue
            if path.name != "report_plot.py" or id(node) not in allowed:
                offenders.append(f"{path.relative_to(PACKAGE.parent)}:{node.lineno}")
    assert not offenders, f"matplotlib imported where the robot could load it: {offenders}"


def test_the_robot_process_modules_do_not_load_matplotlib():
    """Everything `edgeloc run` can import (the command, runtime, drivers, formats, core)
    in a fresh interpreter: matplotlib is not among the loaded modules."""
    code = """
import importlib, pkgutil, sys
import edgeloc.cli.commands.run
for pkg in ("edgeloc.runtime", "edgeloc.drivers", "edgeloc.formats", "edgeloc.core"):
    mod = importlib.import_module(pkg)
    for info in pkgutil.walk_packages(mod.__path__, pkg + "."):
        try:
            importlib.import_module(info.name)
        except ImportError as exc:  # an optional binding that is not installed
            if (exc.name or "").startswith("edgeloc"):
                raise
print(sorted(m for m in sys.modules if m.split(".")[0] == "matplotlib"))
"""
    proc = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=120, check=False
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert proc.stdout.strip().splitlines()[-1] == "[]"


@pytest.mark.slow
def test_the_robot_child_of_the_bench_holds_no_matplotlib(tmp_path):
    """The bench's robot-only process (what `edgeloc run` holds, fed from a recording)."""
    from edgeloc.evaluation import bench_robot
    from edgeloc.runtime import config

    bench_robot.record_inputs(config.defaults(), tmp_path, 0.5)
    code = (
        "import sys; from edgeloc.evaluation.bench_robot import robot_child; "
        f"robot_child({str(tmp_path)!r}); "
        "print(sorted(m for m in sys.modules if m.split('.')[0] == 'matplotlib'))"
    )
    proc = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=300, check=False
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert proc.stdout.strip().splitlines()[-1] == "[]"


def test_without_matplotlib_the_error_names_the_extra(tmp_path, monkeypatch):
    for name in ("matplotlib", "matplotlib.figure", "matplotlib.backends"):
        monkeypatch.setitem(sys.modules, name, None)
    monkeypatch.setitem(sys.modules, "matplotlib.backends.backend_agg", None)
    with pytest.raises(EdgelocError, match=r"pip install 'edgeloc\[plot\]'"):
        rp.plot_experiment(experiment_result(), tmp_path / "x.png")


def test_a_plot_is_a_png(tmp_path):
    with pytest.raises(EdgelocError, match=r"x\.jpg: plots are written as PNG"):
        rp.plot_experiment(experiment_result(), tmp_path / "x.jpg")
    with pytest.raises(EdgelocError, match="could not write the plot"):
        rp.plot_experiment(experiment_result(), tmp_path / "no-such-dir" / "x.png")


# --------------------------------------------------------------------------- experiment


def experiment_result(big: float = 0.02) -> dict:
    """Two conditions, two runs, three waypoints; one stop of ``amcl*`` has error ``big``."""
    per = {
        "amcl": [[r, w, 0.02 + 0.01 * w + 0.002 * r] for r in (0, 1) for w in range(3)],
        "amcl*": [[r, w, big if (r, w) == (1, 2) else 0.03] for r in (0, 1) for w in range(3)],
    }
    stats = {
        n: {
            "mean_m": float(np.mean([e for *_, e in rows])),
            "sd_m": float(np.std([e for *_, e in rows], ddof=1)),
            "max_m": max(e for *_, e in rows),
            "n": len(rows),
        }
        for n, rows in per.items()
    }
    return {"conditions": stats, "per_waypoint": per, "runs": 2, "seed": 0, "details": {}}


def test_experiment_figure_shows_both_conditions_beside_the_paper(tmp_path):
    out = tmp_path / "exp.png"
    rp.plot_experiment(experiment_result(big=0.9), out)  # 90 cm: above the Fig. 7 cap
    img = read_png(out, rp.EXPERIMENT_SIZE)
    assert pixels_of(img, rp.CONDITION_COLOURS["amcl"]) > 500  # our bar and markers
    assert pixels_of(img, rp.CONDITION_COLOURS["amcl*"]) > 500
    assert pixels_of(img, rp.CONDITION_COLOURS["amcl+qr"]) == 0  # not run: not drawn


# --------------------------------------------------------------------------- sim


def sim_report() -> tuple[object, SimReport]:
    world = parse_world(tomllib.loads(SMALL_WORLD), source="small")
    t = np.arange(0.0, 10.0, 0.5)
    true = np.column_stack([0.15 * t, 0.02 * t, 0 * t])
    est = true + np.array([0.03, -0.02, 0.0])
    track = [(ti, *a, *b) for ti, a, b in zip(t, true, est, strict=True)]
    stops = [
        StopError(0, 0, 5.0, (0.75, 0.1, 0.0), (0.78, 0.08, 0.0), 0.036, 0.1),
        StopError(0, 1, 9.5, (1.42, 0.19, 0.0), (1.45, 0.17, 0.0), 0.036, 0.1),
    ]
    fixes = [(1.4, 0.1, 0.0, "fuse"), (1.5, 0.0, 0.0, "confirm"), (1.0, 0.4, 0.0, "reject")]
    report = SimReport(SimOptions(seed=3), stops, track, fixes, True, 10.0)
    report.loop = {"fixes": 3, "decisions": {"fuse": 1, "confirm": 1, "reject": 1}}
    return world, report


def test_sim_figure_shows_map_paths_and_landmarks(tmp_path):
    world, report = sim_report()
    out = tmp_path / "sim.png"
    rp.plot_sim_run(world, report, out)
    img = read_png(out, rp.SIM_SIZE)
    assert pixels_of(img, rp.LANDMARK) > 20  # the landmark's square
    assert pixels_of(img, rp.TRUTH) > 50  # the true path
    assert pixels_of(img, rp.ESTIMATE) > 50  # the estimate and the error over time


# --------------------------------------------------------------------------- replay


def replay_result(n: int = 200) -> tuple[object, SimpleNamespace, np.ndarray]:
    grid = office()
    s = np.linspace(0.0, 1.0, n)
    truth = np.column_stack([1.0 + 4.0 * s, 1.5 + 0.5 * np.sin(6 * s), 0 * s])
    poses = truth + np.column_stack([0.03 * np.cos(40 * s), 0.02 * np.sin(30 * s), 0 * s])
    result = SimpleNamespace(
        times=100.0 + 0.2 * np.arange(n),
        poses=poses,
        particles=np.where(np.arange(n) < 20, 2000, 500),
        events=[{"scan": 120, "event": "kidnap", "x": 0.0, "y": 0.0}],
        cpu_s_per_update=0.0012,
    )
    return grid, result, truth


def test_replay_figure_with_and_without_truth(tmp_path):
    grid, result, truth = replay_result()
    out = tmp_path / "replay.png"
    rp.plot_replay(grid, result, out, truth, title="synthetic")
    img = read_png(out, rp.REPLAY_SIZE)
    assert pixels_of(img, rp.TRUTH) > 100
    assert pixels_of(img, rp.LANDMARK) > 50  # the particle count
    rp.plot_replay(grid, result, out)  # no truth: the error panel says so
    img = read_png(out, rp.REPLAY_SIZE)
    assert pixels_of(img, rp.TRUTH) == 0


# --------------------------------------------------------------------------- detect


def test_annotated_image_keeps_its_size_and_outlines_each_code(tmp_path):
    image = np.full((240, 320, 3), 128, np.uint8)
    good = {
        "payload": "5010502050260000",
        "corners": [[40, 60], [120, 60], [120, 140], [40, 140]],
        "landmark": {"x": 1.0},
        "camera": {"xyz_m": [0.1, -0.2, 1.8], "rpy_deg": [0.5, -0.3, 90.0], "range_m": 1.82},
    }
    bad = {
        "payload": "https://example.com/x",
        "corners": [[200, 80], [280, 80], [280, 160], [200, 160]],
        "landmark": {"error": "not 17 digits"},
    }
    out = tmp_path / "ann.png"
    rp.annotate_detections(image, [good], out, {"x": 1.0, "y": 2.0, "yaw_deg": 45.0})
    img = read_png(out, (320 / rp.DPI, 240 / rp.DPI))
    assert pixels_of(img, rp.PASS) > 100 and pixels_of(img, rp.FAIL) == 0
    assert pixels_of(img[50:150, 30:130], rp.PASS) > 100  # along the code's outline
    rp.annotate_detections(image, [good, bad], out)
    img = read_png(out, (320 / rp.DPI, 240 / rp.DPI))
    assert pixels_of(img[70:170, 190:290], rp.FAIL) > 100


# --------------------------------------------------------------------------- campaign


def case_result(spec: str, max_error_m: float, *, survived: bool = True) -> CaseResult:
    return CaseResult(
        spec=spec, camera="landmarks", wire=False, survived=survived, error="", sim_s=20.0,
        wall_s=5.0, max_error_m=max_error_m, final_error_m=0.02, degraded_s=2.0,
        recovery_s=0.5, max_tick_ms=12.0, blocked_ticks=0, stale_s=0.0, held_when_stale=True,
        evidence="sick state stale", bounded=max_error_m <= 0.5,
    )  # fmt: skip


def test_campaign_figure_colours_failed_cases_red(tmp_path):
    out = tmp_path / "campaign.png"
    ok = [case_result("(none)", 0.05), case_result("silent:sick=10s@8", 0.12)]
    rp.plot_campaign(ok, 0.5, out)
    img = read_png(out, rp.CAMPAIGN_SIZE)
    assert pixels_of(img, rp.PASS) > 1000 and pixels_of(img, rp.FAIL) == 0
    rp.plot_campaign([*ok, case_result("kidnap@10", math.inf, survived=False)], 0.5, out)
    assert pixels_of(read_png(out, rp.CAMPAIGN_SIZE), rp.FAIL) > 1000


# --------------------------------------------------------------------------- forged


def forged_row(case: str, kind: str, deviation_m: float, passed: bool) -> Row:
    kidnap = kind == "kidnap"
    return Row(
        case=case, seed=0, kind=kind, seen_s=3.0, vision_rejections={"payload": 4},
        decisions={"reject": 7}, code_used=0, deviation_m=math.nan if kidnap else deviation_m,
        deviation_deg=math.nan if kidnap else 0.5, max_error_m=0.05, baseline_max_error_m=0.04,
        recovered=passed, recovery_s=0.4 if kidnap else None,
        recovery_after_fix_s=0.1 if kidnap else None, passed=passed,
    )  # fmt: skip


def test_forged_figure_shows_deviation_and_recovery_against_their_bounds(tmp_path):
    out = tmp_path / "forged.png"
    rows = [
        forged_row("URL", "rogue", 0.0, True),
        forged_row("off by 30 cm", "rogue", 0.25, False),
        forged_row("kidnapped", "kidnap", math.nan, True),
    ]
    rp.plot_forged(rows, out)
    img = read_png(out, rp.FORGED_SIZE)
    assert pixels_of(img, rp.FAIL) > 1000  # the 25 cm bar
    rp.plot_forged(rows[:1], out)  # no kidnap case: its panel says so
    assert pixels_of(read_png(out, rp.FORGED_SIZE), rp.FAIL) == 0
