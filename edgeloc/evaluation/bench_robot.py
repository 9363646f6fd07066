"""The robot process alone: the simulated loop's device output is recorded to a temporary
directory with the map, then a fresh interpreter builds what ``edgeloc run`` builds (config,
map, AMCL with the fusion policy, vision, every driver module, supervision, the loop) and runs
it on the recording, never importing the simulator's world or renderer. It reports peak RSS
(``VmHWM``) and RSS by stage, start-up to the first pose and the loop's CPU share with the
warm-up (the filterpy import) left out."""

from __future__ import annotations

import json
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np


def record_inputs(cfg: Any, directory: Path, sim_seconds: float) -> dict[str, Any]:
    """Run the simulated loop for ``sim_seconds`` and write what its devices delivered to
    ``directory``: the map (map_server YAML + PGM), odometry and scans (pickle), camera
    frames (raw bytes, one after another, never all in memory). The robot-only child
    replays these without importing the simulator."""
    import pickle
    from dataclasses import replace

    from edgeloc.core.map import OccupancyMap
    from edgeloc.evaluation.simjob import SimOptions, build
    from edgeloc.formats.map_files import save_map
    from edgeloc.sim.floorplan import rasterize

    directory.mkdir(parents=True, exist_ok=True)
    run = build(cfg, SimOptions(fusion="gated", camera="always"))
    grid = rasterize(run.scenario.map_world)
    save_map(OccupancyMap(grid.cells, grid.resolution, grid.origin), directory / "map.yaml")
    start = [float(v) for v in run.scenario.true_pose]
    small: dict[str, list[Any]] = {"base": [], **{d.name: [] for d in run.loop.lasers}}
    frames_meta: list[tuple[float, bool | None, tuple[int, ...], tuple[int, ...], str]] = []
    with (directory / "frames.bin").open("wb") as out:

        def recorder(device: Any) -> Callable[[], list[Any]]:
            original = device.poll

            def poll() -> list[Any]:
                got = original()
                if device.name == "camera":
                    for f in got:
                        out.write(np.ascontiguousarray(f.rgb).tobytes())
                        out.write(np.ascontiguousarray(f.depth).tobytes())
                        meta = (f.t, f.depth_registered, f.rgb.shape, f.depth.shape)
                        frames_meta.append((*meta, f.depth.dtype.str))
                    return [replace(f, truth=None) for f in got]
                small[device.name].extend(got)
                return got

            return poll

        for dev in (run.loop.base, *run.loop.lasers, run.loop.camera):
            dev.poll = recorder(dev)
        while run.scenario.now < sim_seconds:
            run.loop.tick()
            run.loop.rate.wait()
        end = run.scenario.now
        run.loop.close()
    inputs = {"start": start, "end": end, "frames": frames_meta, "samples": small}
    with (directory / "inputs.pickle").open("wb") as f:
        pickle.dump(inputs, f)
    return {"frames": len(frames_meta), "sim_seconds": end}


def _status_kb(field_name: str) -> int:
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith(field_name + ":"):
                return int(line.split()[1])
    return 0


class _Recorded:
    """A device that hands back, as their time comes, the samples a recording holds;
    frames are read from the recording's file as they are due (as a driver allocates)."""

    def __init__(self, name: str, clock: Any, samples: list[Any], reader: Any = None) -> None:
        self.name = name
        self.clock = clock
        self.samples = samples
        self.reader = reader
        self.next = 0

    def poll(self) -> list[Any]:
        now = self.clock.now()
        out = []
        while self.next < len(self.samples) and self.samples[self.next][0] <= now + 1e-9:
            item = self.samples[self.next]
            out.append(self.reader(self.next) if self.reader else item[1])
            self.next += 1
        return out

    def hold(self, reason: str) -> None:
        """The base's safety stop (a recording has no wheels to stop)."""

    def release(self) -> None:
        """Counterpart of :meth:`hold`."""

    def close(self) -> None:
        """Nothing to release: the recording's file belongs to the caller."""


def robot_child(directory: str, spawned: float | None = None) -> dict[str, Any]:
    """What ``edgeloc run`` holds, fed from a recording (see :func:`record_inputs`):
    config, map, AMCL with the fusion policy, the vision pipeline, every driver module
    and the device adapters, supervision, the loop. Prints nothing; returns the figures
    (peak and current RSS at each stage, start-up to the first pose, loop CPU).
    ``spawned`` is the wall-clock time the parent started this process, so start-up
    includes the interpreter."""
    t0 = time.monotonic() if spawned is None else time.monotonic() - (time.time() - spawned)
    stages: dict[str, float] = {"python": _status_kb("VmRSS") / 1024}
    import pickle

    import numpy as np

    from edgeloc.clock import SimClock
    from edgeloc.runtime import config

    stages["numpy"] = _status_kb("VmRSS") / 1024
    import cv2  # noqa: F401
    import zxingcpp  # noqa: F401

    stages["cv2_zxing"] = _status_kb("VmRSS") / 1024
    # the modules `edgeloc run` imports with every device enabled
    import edgeloc.drivers.atrv_base
    import edgeloc.drivers.hokuyo_urg
    import edgeloc.drivers.kinect
    import edgeloc.drivers.sick_lms200  # noqa: F401
    from edgeloc.formats.map_files import load_map
    from edgeloc.runtime.devices import BaseControl
    from edgeloc.runtime.factory import make_localizer, make_robot_fusion, make_vision
    from edgeloc.runtime.loop import Loop
    from edgeloc.runtime.messages import FrameSample
    from edgeloc.runtime.supervisor import Supervised

    stages["imports"] = _status_kb("VmRSS") / 1024
    d = Path(directory)
    cfg = config.load(None)
    with (d / "inputs.pickle").open("rb") as f:
        inputs = pickle.load(f)
    # the recorded odometry and scans, held for the whole run: the bench's, not the robot's
    stages["recording"] = _status_kb("VmRSS") / 1024
    grid = load_map(d / "map.yaml")
    rng = np.random.default_rng(cfg.loop.seed)
    stages["map"] = _status_kb("VmRSS") / 1024
    # as `edgeloc run`: filterpy (which loads scipy) imports on a worker thread
    fusion, warm = make_robot_fusion(cfg, rng)
    stages["fusion"] = _status_kb("VmRSS") / 1024
    stack = make_localizer(cfg, grid, rng, fusion)
    stack.set_pose(inputs["start"])
    stages["amcl"] = _status_kb("VmRSS") / 1024
    stages["hwm_before_run"] = _status_kb("VmHWM") / 1024
    vision = make_vision(cfg)
    stages["vision"] = _status_kb("VmRSS") / 1024
    clock = SimClock()
    frames_file = (d / "frames.bin").open("rb")
    meta = inputs["frames"]
    sizes = [
        (int(np.prod(rgb_shape)), int(np.prod(dshape)) * np.dtype(dt).itemsize)
        for _, _, rgb_shape, dshape, dt in meta
    ]
    offsets = np.concatenate([[0], np.cumsum([a + b for a, b in sizes])])

    def read_frame(i: int) -> Any:
        t, registered, rgb_shape, dshape, dt = meta[i]
        frames_file.seek(int(offsets[i]))
        rgb = np.frombuffer(frames_file.read(sizes[i][0]), np.uint8).reshape(rgb_shape)
        depth = np.frombuffer(frames_file.read(sizes[i][1]), dt).reshape(dshape)
        return FrameSample(t, rgb, depth, registered)

    def supervised(name: str, device: Any) -> Supervised:
        return Supervised(name, lambda: device, clock, stale_after_s=cfg.loop.device_stale_s)

    samples = inputs["samples"]
    base = supervised("base", _Recorded("base", clock, [(s.t, s) for s in samples["base"]]))
    lasers = [
        supervised(n, _Recorded(n, clock, [(s.t, s) for s in v]))
        for n, v in samples.items()
        if n != "base"
    ]
    camera = supervised(
        "camera", _Recorded("camera", clock, [(m[0], None) for m in meta], read_frame)
    )

    loop = Loop(
        clock,
        stack,
        cfg.loop,
        base=base,
        base_control=BaseControl(base),
        lasers=lasers,
        camera=camera,
        vision=vision,
    )
    loop.tick()
    first_pose_s = time.monotonic() - t0
    stages["first_tick"] = _status_kb("VmRSS") / 1024
    # As on the robot, at real time while filterpy (scipy) imports on its worker thread:
    # that warm-up is start-up, not the loop's share, and is left out of it.
    wall0, sim0 = time.monotonic(), clock.now()
    half = sim0 + 0.5 * (inputs["end"] - sim0)  # a short recording keeps a measured part
    while warm is not None and not warm.ready() and clock.now() < half:
        loop.tick()
        loop.rate.wait()
        ahead = (clock.now() - sim0) - (time.monotonic() - wall0)
        if ahead > 0:
            time.sleep(ahead)
    warm_up_s = clock.now() - sim0
    warm_up_excluded = warm is None or warm.ready()
    loop.timer.stages.clear()  # the stage means below are the measured part's
    ticks0, fixes0 = loop.counters.ticks, loop.counters.fixes
    start, tick_wall = clock.now(), 0.0
    cpu0 = time.process_time()
    while clock.now() < inputs["end"]:
        w0 = time.perf_counter()
        loop.tick()
        tick_wall += time.perf_counter() - w0
        loop.rate.wait()
    cpu = time.process_time() - cpu0
    measured_s = max(clock.now() - start, 1e-9)
    ticks = max(loop.counters.ticks - ticks0, 1)
    # the peak must include the Kalman filter's modules, however fast the run was
    if warm is not None:
        warm.wait(120.0)
    stages["warm_imports"] = _status_kb("VmRSS") / 1024
    summary = loop.summary()
    loop.close()
    frames_file.close()
    stages["after_run"] = _status_kb("VmRSS") / 1024
    staged_s = sum(v["mean_ms"] * v["n"] for v in summary["stages"].values()) / 1000.0
    recording_mb = stages["recording"] - stages["imports"]
    return {
        "robot_rss_mb": _status_kb("VmRSS") / 1024,
        # the peak without the recording's samples (a driver holds the newest only)
        "robot_hwm_mb": _status_kb("VmHWM") / 1024 - recording_mb,
        "robot_hwm_with_recording_mb": _status_kb("VmHWM") / 1024,
        "robot_recording_mb": recording_mb,
        "robot_rss_stages_mb": stages,
        "robot_first_pose_s": first_pose_s,
        "robot_loop_cpu_share": cpu / measured_s,
        "robot_measured_s": measured_s,
        "robot_warm_up_sim_s": warm_up_s,
        "robot_warm_up_excluded": warm_up_excluded,
        "robot_fixes_per_min": 60.0 * (loop.counters.fixes - fixes0) / measured_s,
        **{f"robot_stage_{k}_mean_ms": v["mean_ms"] for k, v in summary["stages"].items()},
        **{
            f"robot_stage_{k}_ms_per_tick": v["mean_ms"] * v["n"] / ticks
            for k, v in summary["stages"].items()
        },
        # status, record and bookkeeping: the tick's wall time outside every stage
        "robot_unstaged_ms_per_tick": 1000.0 * (tick_wall - staged_s) / ticks,
        "robot_camera_frames": summary["camera_frames"],
        "robot_fixes_deferred": fusion.deferred if fusion is not None else 0,
        "robot_fusion_ready": warm is not None and warm.ready(),
        # the config loader's [sim] sections import these (parameter classes, no world)
        "robot_sim_modules": sorted(m for m in sys.modules if m.startswith("edgeloc.sim")),
        "robot_modules": len(sys.modules),
    }


def robot_figures(cfg: Any, sim_seconds: float = 65.0) -> dict[str, Any]:
    """Peak and current RSS of the robot process without the simulator: the inputs are
    recorded here first, then a fresh child (:func:`robot_child`) runs the real runtime
    on them. ``robot_sim_modules`` lists the simulator modules the child still holds: the
    configuration loader imports the ``[sim]`` parameter classes (no world is built)."""
    import shutil
    import tempfile

    tmp = Path(tempfile.mkdtemp(prefix="edgeloc-bench-"))
    try:
        rec = record_inputs(cfg, tmp, sim_seconds)
        figures = run_robot_child(tmp)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    figures["robot_recorded_frames"] = rec["frames"]
    return figures


def run_robot_child(directory: Path) -> dict[str, Any]:
    """:func:`robot_child` in a fresh interpreter (nothing imported by this one counts).

    Start-up is measured as on an installed robot, where pip has compiled every module:
    edgeloc's bytecode is written first, whatever ``PYTHONDONTWRITEBYTECODE`` says (with
    none cached, compiling the sources adds about half a second)."""
    import compileall
    import os

    import edgeloc

    env = {k: v for k, v in os.environ.items() if k != "PYTHONDONTWRITEBYTECODE"}
    compileall.compile_dir(Path(edgeloc.__file__).parent, quiet=1)
    module = "edgeloc.evaluation.bench_robot"
    args = ["-m", module, "robot-child", str(directory), repr(time.time())]
    out = subprocess.run(
        [sys.executable, *args],
        capture_output=True,
        text=True,
        check=True,
        env=env,
    )
    return json.loads(out.stdout.strip().splitlines()[-1])


if __name__ == "__main__":  # the robot-only child of robot_figures
    if len(sys.argv) == 4 and sys.argv[1] == "robot-child":
        sys.stdout.write(json.dumps(robot_child(sys.argv[2], float(sys.argv[3]))) + "\n")
