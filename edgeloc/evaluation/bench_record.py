"""``edgeloc bench``: what recording (``[record]``, its defaults) adds to the loop's CPU.

The simulated loop (gated fusion, camera near landmarks) runs the same simulated seconds
twice, the second time with the recorder writing a bag into a temporary directory. The
figure is the recorder's CPU per simulated second: its ``observe`` on the loop thread plus
its writer thread (from ``/proc``), which is the share of one core it takes when the robot
runs in real time; beside it, the loop's own ticks per simulated second without it.
"""

from __future__ import annotations

import tempfile
import time
from dataclasses import replace
from pathlib import Path
from typing import Any


def recording_figures(cfg: Any, sim_seconds: float) -> dict[str, float]:
    from edgeloc.evaluation.bench_outputs import _thread_cpu_ns
    from edgeloc.evaluation.simjob import SimOptions, build
    from edgeloc.runtime.record import RecordSettings, make_recorder

    def run_loop(directory: str | None) -> dict[str, float]:
        run = build(cfg, SimOptions(fusion="gated", camera="landmarks"))
        existing = set(_thread_cpu_ns())
        recorder, observe_cpu = None, [0.0]
        if directory is not None:
            settings = replace(cfg.get(RecordSettings), enabled=True, directory=directory)
            recorder = make_recorder(cfg, run.stack.amcl.grid, settings)
            observe = recorder.observe

            def timed(view: Any) -> None:
                t0 = time.thread_time()
                observe(view)
                observe_cpu[0] += time.thread_time() - t0

            recorder.observe = timed  # type: ignore[method-assign]
            run.loop.observers.append(recorder)
        tick_cpu, threads0 = 0.0, _thread_cpu_ns()
        try:
            while run.scenario.now < sim_seconds and not run.scenario.route_done:
                t0 = time.thread_time()
                run.loop.tick()
                tick_cpu += time.thread_time() - t0
                run.loop.rate.wait()
            seconds = run.scenario.now
        finally:
            run.loop.close()  # the recorder writes what is queued and closes its bag
        threads1 = _thread_cpu_ns()
        writer_ns = sum(
            ns - threads0.get(tid, (name, 0))[1]
            for tid, (name, ns) in threads1.items()
            if tid not in existing
        )
        status = recorder.status() if recorder is not None else {}
        return {
            "loop_pct": 100.0 * (tick_cpu - observe_cpu[0]) / seconds,
            "recorder_pct": 100.0 * (observe_cpu[0] + writer_ns * 1e-9) / seconds,
            "observe_us": 1e6 * observe_cpu[0] / max(1, status.get("ticks", 1)),
            "messages": float(status.get("messages", 0)),
            "dropped": float(status.get("dropped", 0)),
        }

    without = run_loop(None)
    with tempfile.TemporaryDirectory() as tmp:
        with_recorder = run_loop(tmp)
        bag_bytes = sum(p.stat().st_size for p in Path(tmp).rglob("*") if p.is_file())
    return {
        "record_added_cpu_pct": with_recorder["recorder_pct"],
        "record_observe_us_per_tick": with_recorder["observe_us"],
        "record_baseline_loop_cpu_pct": without["loop_pct"],
        "record_loop_cpu_pct": with_recorder["loop_pct"],
        "record_messages": with_recorder["messages"],
        "record_dropped": with_recorder["dropped"],
        "record_mb_per_min": bag_bytes / 1e6 * 60.0 / sim_seconds,
    }
