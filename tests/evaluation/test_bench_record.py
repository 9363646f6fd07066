"""The bench's recording row: the recorder's CPU beside the loop without it."""

from __future__ import annotations

import math

import pytest

from edgeloc.evaluation import bench
from edgeloc.runtime import config

pytest.importorskip("rosbags", reason="the ros2 extra is not installed")


@pytest.mark.slow
def test_the_recording_figure_is_measured_beside_the_loop_without_it():
    from edgeloc.evaluation.bench_record import recording_figures

    r = recording_figures(config.defaults(), sim_seconds=2.0)
    assert 0 < r["record_added_cpu_pct"] < 100 and r["record_baseline_loop_cpu_pct"] > 0
    assert r["record_messages"] > 50 and r["record_dropped"] == 0
    assert math.isfinite(r["record_mb_per_min"]) and r["record_mb_per_min"] > 0
    figures = {k: 1.0 for k in ("record_added_cpu_pct", "record_baseline_loop_cpu_pct")}
    rows = [line for line in bench.table({**_minimal(), **figures}).splitlines()]
    assert any(line.startswith("recording, added CPU") for line in rows)


def _minimal() -> dict[str, float]:
    keys = ("loop_cpu_share", "rss_mb", "startup_to_first_pose_s", "no_code_ms",
            "one_code_tracking_ms", "amcl_update_ms")  # fmt: skip
    return {k: 1.0 for k in keys} | {"amcl_particles_after_convergence": 100}
