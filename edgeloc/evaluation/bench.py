"""``edgeloc bench``: CPU per stage on one core, memory and start-up, each beside a baseline
measured in the same run.

Budgets are for an Atom: one Atom core is taken as about 6x slower than one core of the
machine the bench runs on, so "≤ 8 % of one core here" means about half an Atom core.
The bench pins itself to one CPU (``sched_setaffinity``) and tells OpenCV to use one
thread, so the figures are one-core figures.

Memory and start-up are judged on the robot process alone (``bench_robot``): the simulated
loop's device output is recorded, then a fresh interpreter runs what ``edgeloc run`` builds
on it, without the simulator's world or renderer.
The loop's CPU share is measured with the default tracker and, on the very same camera
frames, with the decode-every-frame tracker (:data:`DECODE_EVERY_FRAME`), beside the
landmark fixes, passages and distinct codes each one made.
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

ATOM_SLOWDOWN = 6.0
BUDGETS = {
    # of one core here, at 10 Hz lasers + 30 Hz camera, judged on the robot process
    "loop_cpu_share": 0.04,
    "rss_mb": 150.0,
    "startup_to_first_pose_s": 0.5,
    "vision_no_code_ms": 0.3,
    "vision_one_code_ms": 1.0,
    "amcl_update_ms": 0.5,
    "ros2_added_cpu_pct": 0.3,  # % of one core here, 10 Hz pose + 2 Hz particles
    "view_added_cpu_pct": 1.0,  # % of one core here, one browser connected
}
#: which measurement (``host_load`` key) each budget's figure comes from
BUDGET_MEASUREMENT = {
    "loop_cpu_share": "robot",
    "rss_mb": "robot",
    "startup_to_first_pose_s": "robot",
    "vision_no_code_ms": "vision",
    "vision_one_code_ms": "vision",
    "amcl_update_ms": "amcl",
    "ros2_added_cpu_pct": "ros2",
    "view_added_cpu_pct": "view",
}


def speed_probe_ms(repeat: int = 3, clock: Callable[[], float] = time.process_time) -> float:
    """CPU milliseconds of one fixed workload (a numpy sort and a Python loop, about what
    the loop mixes), the least of ``repeat``: how fast this host runs now. Load average and
    steal can both look quiet on a host whose CPU time still runs slow (a busy neighbour on
    the same physical core). It tracks the figures: three runs here, the host at three
    speeds, gave a probe of 11.0, 13.0 and 17.1 ms beside an AMCL update of 1.25, 1.58 and
    1.99 ms (0.114-0.121 ms of AMCL per ms of probe)."""
    import numpy as np

    data = np.random.default_rng(0).random(100_000)
    best = math.inf
    for _ in range(repeat):
        t0 = clock()
        np.sort(data)
        acc = 0
        for i in range(50_000):
            acc += i * i
        best = min(best, clock() - t0)
    return 1000.0 * best


class HostLoad:
    """The host's load while a measurement runs: the 1-minute load average at its end
    (``/proc/loadavg``), the share of CPU time the hypervisor stole during it, over
    every CPU (``/proc/stat``, the ``steal`` column), and the :func:`speed_probe_ms` before
    and after it. A figure taken beside other work reads high; these say whether it was."""

    def __init__(self) -> None:
        self._probe_start = speed_probe_ms()
        self._start = self._cpu_jiffies()
        self.start_load = self._load()

    @staticmethod
    def _load() -> float:
        try:
            with open("/proc/loadavg") as f:
                return float(f.read().split()[0])
        except (OSError, ValueError, IndexError):
            return math.nan

    @staticmethod
    def _cpu_jiffies() -> tuple[int, int] | None:
        """(total, steal) jiffies of all CPUs, or None where /proc/stat is missing."""
        try:
            with open("/proc/stat") as f:
                fields = f.readline().split()
        except OSError:
            return None
        if not fields or fields[0] != "cpu":
            return None
        values = [int(v) for v in fields[1:9]]  # user … steal (guest is inside user)
        return sum(values), values[7] if len(values) > 7 else 0

    def stop(self) -> dict[str, float]:
        end, load = self._cpu_jiffies(), self._load()
        steal = math.nan
        if self._start is not None and end is not None and end[0] > self._start[0]:
            steal = 100.0 * (end[1] - self._start[1]) / (end[0] - self._start[0])
        probe = 0.5 * (self._probe_start + speed_probe_ms())
        return {
            "load_1m": load,
            "load_1m_start": self.start_load,
            "steal_pct": steal,
            "probe_ms": probe,
        }


def measured(
    out: dict[str, Any], name: str, figures: Callable[[], dict[str, Any]]
) -> dict[str, Any]:
    """Run ``figures()``, add them to ``out`` and the host's load meanwhile to
    ``out["host_load"][name]``."""
    load = HostLoad()
    got = figures()
    out.update(got)
    out.setdefault("host_load", {})[name] = load.stop()
    return got


def pin_to_one_core() -> int | None:
    try:
        cpu = min(os.sched_getaffinity(0))
        os.sched_setaffinity(0, {cpu})
    except (AttributeError, OSError):
        return None
    import cv2

    cv2.setNumThreads(1)
    return cpu


def _frames(cfg: Any, n: int = 20) -> tuple[list[Any], list[Any]]:
    """Consecutive simulator frames of a robot creeping under a landmark, and of bare ceiling."""
    from edgeloc.evaluation.simjob import sensor_mounts, sim_camera_model
    from edgeloc.sim.robot import pose_under_landmark
    from edgeloc.sim.scenario import Scenario
    from edgeloc.sim.world import load_world

    world = load_world(cfg.sim.world)
    mounts = sensor_mounts(cfg)
    x, y, yaw = pose_under_landmark(world, 7, mounts)  # office O2: no lamp beside it
    bx, by, byaw = _bare_ceiling_pose(world, mounts, sim_camera_model(cfg))
    with_code, without = [], []
    for i in range(n):
        for poses, out in (
            ((x + 0.01 * i, y, yaw), with_code),
            ((bx + 0.01 * i, by, byaw), without),
        ):
            sc = Scenario(
                world, seed=i, mounts=mounts, start=poses, autopilot=False, lasers={},
                camera_model=sim_camera_model(cfg),
            )  # fmt: skip
            frame = sc.camera_frame()
            out.append((frame.rgb, frame.depth_raw))
            if out is without and frame.info.codes:
                raise RuntimeError("bench: the no-code pose sees a landmark")
    return with_code, without


def _bare_ceiling_pose(world: Any, mounts: Any, model: Any) -> tuple[float, float, float]:
    """A waypoint where the camera sees neither a code nor a lamp (the common frame)."""
    from edgeloc.sim.scenario import Scenario

    for wp in world.route:
        pose = (float(wp.at[0]), float(wp.at[1]), 0.0)
        sc = Scenario(
            world, mounts=mounts, start=pose, autopilot=False, lasers={}, camera_model=model
        )
        info = sc.camera_frame().info
        if not info.codes and not info.light_in_view:
            return pose
    raise RuntimeError("bench: no waypoint of the route sees bare ceiling")


def vision_figures(cfg: Any, clock: Callable[[], float]) -> dict[str, float]:
    from edgeloc.core.depth import CameraModel
    from edgeloc.evaluation.bench_vision import run_all
    from edgeloc.runtime.factory import T_base_camera

    with_code, without = _frames(cfg)
    return run_all(
        with_code, without, clock, CameraModel.from_settings(cfg.camera), T_base_camera(cfg)
    )


def amcl_figures() -> dict[str, Any]:
    """The AMCL update at 500 particles x 2 lasers x 60 beams (best of 3 passes of 200
    updates), beside Nav2's own filter through the PyPI ``amcl`` binding where it is
    installed (the ``bench`` extra; its beam model, one laser: see
    :func:`~edgeloc.evaluation.bench_amcl.nav2_baseline`)."""
    from edgeloc.evaluation.bench_amcl import nav2_baseline, run_benchmark

    runs = [run_benchmark(particles=500, updates=200) for _ in range(3)]
    r = min(runs, key=lambda b: b.ms_per_update)
    out: dict[str, Any] = {
        "amcl_update_ms": r.ms_per_update,
        "amcl_particles": r.particles,
        "amcl_lasers": r.lasers,
        "amcl_beams_per_laser": r.beams_per_laser,
        "amcl_particles_after_convergence": r.particles_after_convergence,
    }
    nav2 = nav2_baseline(500, 60)
    if nav2.get("available"):
        out["nav2_amcl_update_ms"] = nav2["ms_per_update"]
        out["nav2_amcl_ns_per_particle_beam"] = nav2["ns_per_particle_beam"]
        out["nav2_amcl_model"] = nav2["model"]
    else:
        out["nav2_amcl_unavailable"] = nav2["reason"]
    return out


def amcl_scaling_figures() -> dict[str, Any]:
    """ns per particle-beam at 500 … 10000 particles x 30, 60, 120 beams per laser, with
    Nav2's filter beside each where the binding is installed (about half a minute)."""
    from edgeloc.evaluation.bench_amcl import scaling

    return {"amcl_scaling": scaling()}


# The session-1 tracker: every tracked code decoded in its crop each frame, the full frame
# scanned every frame while nothing is tracked.
DECODE_EVERY_FRAME = {"verify_every": 1, "search_every": 1}


@dataclass
class _FixCount:
    """Landmark fixes a vision pipeline made on a sequence of frames."""

    fixes: int = 0
    frames: int = 0
    passages: int = 0
    cpu_s: float = 0.0
    last_fixed: dict[str, int] = field(default_factory=dict)

    def add(self, result: Any, cpu_s: float) -> None:
        self.cpu_s += cpu_s
        self.fixes += result.fix is not None
        self.frames += 1
        for o in result.observations:  # a passage: fixed again after 3 s (90 frames) without
            code = o.detection.payload
            self.passages += self.frames - self.last_fixed.get(code, -(10**9)) > 90
            self.last_fixed[code] = self.frames


def loop_figures(cfg: Any, sim_seconds: float = 60.0) -> dict[str, float]:
    """The loop's own CPU per simulated second (simulator and rendering excluded), with the
    camera rendering every frame at 30 Hz and both lasers at their device rates, and the
    landmark fixes it made; beside the same for the decode-every-frame tracker
    (:data:`DECODE_EVERY_FRAME`) run on the very same frames. The filterpy import (the
    robot's warm-up) happens before the run. This is the check beside the robot process's
    own figure (:func:`~edgeloc.evaluation.bench_robot.robot_child`), which the budget judges.

    The baseline pipeline runs inside the loop's vision stage on each frame after ours;
    its CPU is taken out of the loop's figure and its wall time out of the loop's clock
    (so it does not make the loop drop frames), and its result goes nowhere.
    """
    import importlib

    from edgeloc.evaluation.simjob import SimOptions, build
    from edgeloc.runtime.factory import make_vision
    from edgeloc.runtime.warmup import FUSION_MODULES

    for name in FUSION_MODULES:  # the first fix would import them (~1 s) inside the run
        importlib.import_module(name)
    run = build(cfg, SimOptions(fusion="gated", camera="always"))
    ours = run.loop.vision
    base = make_vision(cfg)
    for k, v in DECODE_EVERY_FRAME.items():
        setattr(base._tracker, k, v)
    counts = {"ours": _FixCount(), "base": _FixCount()}
    hidden_wall = 0.0

    def perf() -> float:
        return time.perf_counter() - hidden_wall

    run.loop.perf = perf
    run.loop.timer.perf = perf
    process = ours.process

    def timed(pipeline: Any, name: str, *args: Any, **kwargs: Any) -> tuple[Any, float]:
        w0, t0 = time.perf_counter(), time.process_time()
        result = pipeline(*args, **kwargs)
        counts[name].add(result, time.process_time() - t0)
        return result, time.perf_counter() - w0

    def both(*args: Any, **kwargs: Any) -> Any:
        nonlocal hidden_wall
        # alternate which one sees the frame first (the second finds it in the cache)
        if counts["ours"].frames % 2:
            _, wall = timed(base.process, "base", *args, **kwargs)
            result, _ = timed(process, "ours", *args, **kwargs)
        else:
            result, _ = timed(process, "ours", *args, **kwargs)
            _, wall = timed(base.process, "base", *args, **kwargs)
        hidden_wall += wall
        return result

    ours.process = both
    t0 = time.process_time()
    sim0 = run.clock.sim_cpu_s
    while run.scenario.now < sim_seconds and not run.scenario.route_done:
        run.loop.tick()
        run.loop.rate.wait()
    total = time.process_time() - t0
    sim_cpu = run.clock.sim_cpu_s - sim0
    summary = run.loop.summary()
    run.loop.close()
    now = run.scenario.now
    o, b = counts["ours"], counts["base"]
    loop_cpu = total - sim_cpu - b.cpu_s
    return {
        "loop_cpu_share": loop_cpu / now,
        "baseline_loop_cpu_share": (loop_cpu - o.cpu_s + b.cpu_s) / now,
        "loop_vision_ms_per_frame": 1000.0 * o.cpu_s / max(o.frames, 1),
        "baseline_loop_vision_ms_per_frame": 1000.0 * b.cpu_s / max(b.frames, 1),
        "loop_fixes_per_min": 60.0 * o.fixes / now,
        "baseline_loop_fixes_per_min": 60.0 * b.fixes / now,
        "loop_landmark_passages": o.passages,
        "baseline_loop_landmark_passages": b.passages,
        "loop_codes_fixed": len(o.last_fixed),
        "baseline_loop_codes_fixed": len(b.last_fixed),
        "loop_sim_seconds": now,
        "loop_camera_frames": summary["camera_frames"],
        "loop_ticks": summary["ticks"],
        "loop_overruns": summary["overruns"],
        "sim_cpu_per_sim_s": sim_cpu / now,
        **{f"stage_{k}_mean_ms": v["mean_ms"] for k, v in summary["stages"].items()},
    }


#: the no-code search choices the bench measures in the loop (VisionSettings values)
_BEFORE = {
    "search_every": 1,
    "search_downscale": 1,
    "search_still_diff": 0,
    "search_texture": 0,
    "light_gain_retry": False,
    "light_fallback_every": 2,
}
SEARCH_CHOICES: dict[str, dict[str, int | bool]] = {
    "before: every frame, threshold retry every 2nd": _BEFORE,
    "threshold retry every 4th": {**_BEFORE, "light_fallback_every": 4},
    **{
        f"brightened, then threshold, every {n}{'nd' if n == 2 else 'th'}": {
            **_BEFORE,
            "light_gain_retry": True,
            "light_fallback_every": n,
        }
        for n in (2, 4, 6, 8)
    },
    "brightened + threshold every 6th, search every 2nd frame": {
        **_BEFORE,
        "light_gain_retry": True,
        "light_fallback_every": 6,
        "search_every": 2,
    },
    "brightened + threshold every 6th, downscaled x2 search": {
        **_BEFORE,
        "light_gain_retry": True,
        "light_fallback_every": 6,
        "search_downscale": 2,
    },
    "brightened + threshold every 6th, skip still frames": {
        **_BEFORE,
        "light_gain_retry": True,
        "light_fallback_every": 6,
        "search_still_diff": 24,
    },
    "brightened + threshold every 6th, textured box (contrast 48)": {
        **_BEFORE,
        "light_gain_retry": True,
        "light_fallback_every": 6,
        "search_texture": 48,
    },
}


def _vision_with(cfg: Any, overrides: dict[str, int | bool]) -> Any:
    """The configured vision pipeline with some [vision] keys replaced."""
    from dataclasses import replace

    from edgeloc.core.depth import CameraModel
    from edgeloc.core.vision import VisionPipeline, VisionSettings
    from edgeloc.runtime.factory import T_base_camera, site_key
    from edgeloc.runtime.settings.robot import CameraSettings
    from edgeloc.runtime.settings.runtime import LandmarkSettings

    return VisionPipeline(
        replace(cfg.get(VisionSettings), **overrides),
        CameraModel.from_settings(cfg.get(CameraSettings)),
        T_base_camera(cfg),
        site_key=site_key(cfg),
        require_signed=cfg.get(LandmarkSettings).require_signed,
    )


def search_choice_figures(cfg: Any, sim_seconds: float = 60.0) -> dict[str, Any]:
    """Landmark fixes per minute against vision CPU for each way of searching while no
    code is tracked (:data:`SEARCH_CHOICES`, and the configured default), every one run
    on the very frames the simulated loop processes (gated fusion, camera at 30 Hz; the
    loop's own pipeline decides, the others only count). Order rotates per frame, so no
    choice always sees a frame first."""
    import importlib

    from edgeloc.core.vision import VisionSettings
    from edgeloc.evaluation.simjob import SimOptions, build
    from edgeloc.runtime.warmup import FUSION_MODULES

    for name in FUSION_MODULES:
        importlib.import_module(name)
    run = build(cfg, SimOptions(fusion="gated", camera="always"))
    default = cfg.get(VisionSettings)
    keys = tuple(_BEFORE)
    choices: dict[str, dict[str, int | bool]] = {"default": {}, **SEARCH_CHOICES}
    pipes = {name: _vision_with(cfg, over) for name, over in choices.items()}
    counts = {name: _FixCount() for name in pipes}
    ours = run.loop.vision
    process = ours.process
    names = list(pipes)

    def every(*args: Any, **kwargs: Any) -> Any:
        first = counts["default"].frames % len(names)
        for name in names[first:] + names[:first]:
            t0 = time.process_time()
            result = pipes[name].process(*args, **kwargs)
            counts[name].add(result, time.process_time() - t0)
        return process(*args, **kwargs)

    ours.process = every
    while run.scenario.now < sim_seconds and not run.scenario.route_done:
        run.loop.tick()
        run.loop.rate.wait()
    now = run.scenario.now
    run.loop.close()
    rows = {}
    for name, c in counts.items():
        settings = {k: getattr(pipes[name].params, k) for k in keys}
        rows[name] = {
            "fixes_per_min": 60.0 * c.fixes / now,
            "passages": c.passages,
            "codes": len(c.last_fixed),
            "ms_per_frame": 1000.0 * c.cpu_s / max(c.frames, 1),
            "cpu_pct": 100.0 * c.cpu_s / now,
            "is_default": all(getattr(default, k) == v for k, v in settings.items()),
            **settings,
        }
    return {"search_choices": rows, "search_choices_sim_seconds": now}


_CHILD = r"""
import json, sys, time
t0 = time.monotonic()
from edgeloc.runtime import config
from edgeloc.evaluation.simjob import SimOptions, build
cfg = config.load(None)
run = build(cfg, SimOptions(fusion="gated", camera="always"))
record = run.loop.tick()
first = time.monotonic() - t0
while run.scenario.now < float(sys.argv[1]):
    run.loop.tick(); run.loop.rate.wait()
run.loop.close()
hwm = [l for l in open("/proc/self/status") if l.startswith("VmHWM:")][0].split()[1]
print(json.dumps({"first_pose_s": first, "rss_mb": int(hwm) / 1024}))
"""

# VmHWM, not ru_maxrss: ru_maxrss survives exec, so a child would report the parent's peak.
_BASELINE = r"""
import json, time
t0 = time.monotonic()
import numpy, cv2
hwm = [l for l in open("/proc/self/status") if l.startswith("VmHWM:")][0].split()[1]
print(json.dumps({"import_s": time.monotonic() - t0, "rss_mb": int(hwm) / 1024}))
"""


def process_figures(sim_seconds: float = 20.0) -> dict[str, float]:
    """Start-up to the first pose and peak RSS of a fresh process running the loop in the
    simulator (the renderer and world included, so an upper bound for the robot), beside a
    bare ``import numpy, cv2`` process."""

    def child(code: str, *args: str) -> tuple[dict[str, float], float]:
        t0 = time.monotonic()
        out = subprocess.run(
            [sys.executable, "-c", code, *args], capture_output=True, text=True, check=True
        )
        return json.loads(out.stdout.strip().splitlines()[-1]), time.monotonic() - t0

    base, base_wall = child(_BASELINE)
    run, _ = child(_CHILD, str(sim_seconds))
    interpreter = base_wall - base["import_s"]  # python start-up, outside the child's clock
    return {
        "startup_to_first_pose_s": run["first_pose_s"] + interpreter,
        "rss_mb": run["rss_mb"],
        "baseline_import_numpy_cv2_s": base["import_s"] + interpreter,
        "baseline_rss_numpy_cv2_mb": base["rss_mb"],
    }


def run_bench(cfg: Any, quick: bool = False, amcl_scaling: bool | None = None) -> dict[str, Any]:
    """Every figure; ``out["host_load"]`` holds the host's load during each measurement
    (:class:`HostLoad`), keyed as :data:`BUDGET_MEASUREMENT` names them. The AMCL scaling
    table (about half a minute) runs unless ``quick`` (or ``amcl_scaling`` says)."""
    amcl_scaling = not quick if amcl_scaling is None else amcl_scaling
    cpu = pin_to_one_core()
    clock = time.process_time
    out: dict[str, Any] = {"pinned_cpu": cpu, "atom_slowdown_assumed": ATOM_SLOWDOWN}
    measured(out, "vision", lambda: vision_figures(cfg, clock))
    measured(out, "amcl", amcl_figures)
    if amcl_scaling:
        measured(out, "amcl_scaling", amcl_scaling_figures)
    measured(out, "loop", lambda: loop_figures(cfg, 20.0 if quick else 60.0))
    measured(out, "search_choices", lambda: search_choice_figures(cfg, 20.0 if quick else 60.0))
    from edgeloc.evaluation.bench_outputs import ros2_figures, view_figures
    from edgeloc.evaluation.bench_robot import robot_figures

    measured(out, "ros2", lambda: ros2_figures(cfg, 8.0 if quick else 20.0))
    measured(out, "view", lambda: view_figures(cfg, 10.0 if quick else 30.0))
    from edgeloc.evaluation.bench_record import recording_figures

    measured(out, "record", lambda: recording_figures(cfg, 10.0 if quick else 30.0))
    measured(out, "process", lambda: process_figures(10.0 if quick else 20.0))
    measured(out, "robot", lambda: robot_figures(cfg, 15.0 if quick else 65.0))
    measured(out, "drivers", _driver_figures)
    out["budgets"] = BUDGETS
    return out


def _driver_figures() -> dict[str, float]:
    from edgeloc.evaluation.bench_drivers import rflex_decode_us, sick_decode_us, urg_decode_us

    return {
        "decode_sick_us": float(sick_decode_us()),
        "decode_urg_us": float(urg_decode_us()),
        "decode_rflex_us": float(rflex_decode_us()),
    }


# (label, our figure, baseline label, baseline figure, budget) per table row
ROWS: tuple[tuple[str, str, str, str, str | None], ...] = (
    ("threshold, integral image (ms)", "threshold_ms", "naive window mean",
     "threshold_naive_ms", None),
    ("threshold, downscaled x2 (ms)", "threshold_downscaled_ms", "full size", "threshold_ms", None),
    ("detect, code in view (ms)", "detect_code_ms", "OpenCV QR", "opencv_qr_code_ms", None),
    ("detect, no code (ms)", "detect_no_code_ms", "OpenCV QR", "opencv_qr_no_code_ms", None),
    ("vision, no code (ms)", "no_code_ms", "paper pipeline", "paper_no_code_ms",
     "vision_no_code_ms"),
    ("image -> robot pose, tracking (ms)", "one_code_tracking_ms", "paper pipeline",
     "paper_one_code_ms", "vision_one_code_ms"),
    ("image -> robot pose, full frame (ms)", "one_code_full_frame_ms", "paper pipeline",
     "paper_one_code_ms", None),
    ("AMCL update, 500 p, 2x60 beams (ms)", "amcl_update_ms", "Nav2 (beam, 1x60)",
     "nav2_amcl_update_ms", "amcl_update_ms"),
    ("whole loop, robot process", "robot_loop_cpu_share", "sim-subtracted", "loop_cpu_share",
     "loop_cpu_share"),
    ("whole loop, share of one core", "loop_cpu_share", "decode every frame",
     "baseline_loop_cpu_share", None),
    ("landmark fixes per minute, robot", "robot_fixes_per_min", "sim loop", "loop_fixes_per_min",
     None),
    ("loop vision per frame (ms)", "loop_vision_ms_per_frame", "decode every frame",
     "baseline_loop_vision_ms_per_frame", None),
    ("landmark fixes per minute", "loop_fixes_per_min", "decode every frame",
     "baseline_loop_fixes_per_min", None),
    ("landmark passages fixed", "loop_landmark_passages", "decode every frame",
     "baseline_loop_landmark_passages", None),
    ("distinct codes fixed", "loop_codes_fixed", "decode every frame",
     "baseline_loop_codes_fixed", None),
    ("ROS 2 interface, added CPU (% of one core) at 10 Hz pose + 2 Hz particles",
     "ros2_added_cpu_pct", "loop without it (%)", "ros2_baseline_loop_cpu_pct",
     "ros2_added_cpu_pct"),
    ("live view, added CPU (% of one core)", "view_added_cpu_pct", "loop without it (%)",
     "view_baseline_loop_cpu_pct", "view_added_cpu_pct"),
    ("recording, added CPU (% of one core)", "record_added_cpu_pct", "loop without it (%)",
     "record_baseline_loop_cpu_pct", None),
    ("peak RSS, robot process (MB)", "robot_hwm_mb", "python+numpy+cv2",
     "baseline_rss_numpy_cv2_mb", "rss_mb"),
    ("peak RSS incl. simulator (MB)", "rss_mb", "python+numpy+cv2", "baseline_rss_numpy_cv2_mb",
     None),
    ("start-up to first pose, robot (s)", "robot_first_pose_s", "import numpy+cv2",
     "baseline_import_numpy_cv2_s", "startup_to_first_pose_s"),
    ("start-up to first pose, sim (s)", "startup_to_first_pose_s", "import numpy+cv2",
     "baseline_import_numpy_cv2_s", None),
    ("SICK scan decode (us)", "decode_sick_us", "", "", None),
    ("URG scan decode (us)", "decode_urg_us", "", "", None),
    ("rFLEX packet decode (us)", "decode_rflex_us", "", "", None),
)  # fmt: skip


def table(r: dict[str, Any]) -> str:
    """Every figure beside its same-run baseline, the ratio (baseline / ours) and, where
    the issue sets one, the budget and its verdict."""
    verdicts = within_budget(r)
    head = f"{'figure':<37} {'ours':>9}  {'baseline':<18} {'value':>9} {'ratio':>7}  budget"
    lines = [head]
    for name, ours_key, base_name, base_key, budget in ROWS:
        if ours_key not in r:
            continue
        ours = float(r[ours_key])
        base = float(r[base_key]) if base_key in r else math.nan
        ratio = f"{base / ours:6.1f}x" if base_key in r and ours > 0 else ""
        base_text = f"{base:9.3f}" if base_key in r else ""
        verdict = ""
        if budget is not None:
            ok = verdicts.get(budget)
            verdict = f"<= {BUDGETS[budget]:g} {'ok' if ok else 'MISSED'}{_load_note(r, budget)}"
        lines.append(
            f"{name:<37} {ours:9.3f}  {base_name:<18} {base_text:>9} {ratio:>7}  {verdict}"
        )
    b = BUDGETS
    share = r.get("robot_loop_cpu_share", r["loop_cpu_share"])
    rss = r.get("robot_hwm_mb", r["rss_mb"])
    start = r.get("robot_first_pose_s", r["startup_to_first_pose_s"])
    lines += [
        "",
        f"budgets (one Atom core assumed {ATOM_SLOWDOWN:g}x slower than one core here):",
        f"  whole loop {share * 100:.1f} % of one core (budget "
        f"{b['loop_cpu_share'] * 100:.0f} %) = {share * ATOM_SLOWDOWN * 100:.0f} % of an Atom "
        f"core{_load_note(r, 'loop_cpu_share')}",
        f"  robot process: {rss:.0f} MB peak RSS (budget {b['rss_mb']:.0f}), start-up to "
        f"the first pose {start:.2f} s (budget {b['startup_to_first_pose_s']:g} s)"
        f"{_load_note(r, 'rss_mb')}",
        f"  vision {r['no_code_ms']:.2f} ms no code (budget {b['vision_no_code_ms']}),"
        f" {r['one_code_tracking_ms']:.2f} ms one code (budget {b['vision_one_code_ms']})"
        f"{_load_note(r, 'vision_no_code_ms')}",
        f"  AMCL {r['amcl_update_ms']:.2f} ms (budget {b['amcl_update_ms']})"
        f"{_load_note(r, 'amcl_update_ms')}",
        f"  KLD: {r['amcl_particles_after_convergence']} particles when converged "
        "(min 100, max 2000)",
    ]
    if "robot_rss_stages_mb" in r:
        stages = r["robot_rss_stages_mb"]
        steps, prev = [], 0.0
        for k, v in stages.items():
            if k.startswith("hwm"):
                continue
            steps.append(f"{k} {v - prev:+.0f}")
            prev = v
        lines.append(f"  robot RSS by stage (MB): {', '.join(steps)}")
    per_tick = [
        (k[len("robot_stage_") : -len("_ms_per_tick")], v)
        for k, v in r.items()
        if k.startswith("robot_stage_") and k.endswith("_ms_per_tick")
    ]
    if per_tick:
        parts = [f"{name} {v:.3f}" for name, v in per_tick]
        if "robot_unstaged_ms_per_tick" in r:
            parts.append(f"status/record/other {r['robot_unstaged_ms_per_tick']:.3f}")
        means = [
            f"{k[len('robot_stage_') : -len('_mean_ms')]} {v:.3f}"
            for k, v in r.items()
            if k.startswith("robot_stage_") and k.endswith("_mean_ms")
        ]
        lines += [
            f"  robot loop, ms per tick over {r.get('robot_measured_s', 0):.0f} s after the "
            f"warm-up: {', '.join(parts)}",
            f"  robot loop, mean ms per call: {', '.join(means)}",
        ]
    if "amcl_scaling" in r:
        lines += ["", scaling_table(r)]
    if "search_choices" in r:
        lines += ["", search_choice_table(r)]
    return "\n".join(lines)


def _load_note(r: dict[str, Any], budget: str) -> str:
    """`` [load 0.4, steal 0.1 %]``: the host's load while the budget's figure was taken."""
    return _measurement_note(r, BUDGET_MEASUREMENT.get(budget, ""))


def _measurement_note(r: dict[str, Any], measurement: str) -> str:
    """`` [load 0.4, steal 0.1 %]``: the host's load during one measurement (a
    ``host_load`` key), or nothing where it was not recorded."""
    load = r.get("host_load", {}).get(measurement)
    if not load:
        return ""
    probe = load.get("probe_ms", math.nan)
    speed = "" if math.isnan(probe) else f", probe {probe:.1f} ms"
    return f" [load {load['load_1m']:.2f}, steal {load['steal_pct']:.1f} %{speed}]"


def scaling_table(r: dict[str, Any]) -> str:
    """The AMCL update over particle counts and beams per laser, ns per particle-beam,
    Nav2's filter beside it where measured."""
    note = _measurement_note(r, "amcl_scaling")
    out = [
        f"AMCL scaling (2 lasers; Nav2: its beam model, 1 laser){note}",
        f"{'particles':>9} {'beams/laser':>11} {'ms/update':>10} {'ns/particle-beam':>17}"
        f" {'Nav2 ms':>9} {'Nav2 ns/pb':>11}",
    ]
    for row in r["amcl_scaling"]:
        nav2 = (
            f" {row['nav2_ms_per_update']:9.2f} {row['nav2_ns_per_particle_beam']:11.0f}"
            if "nav2_ms_per_update" in row
            else ""
        )
        out.append(
            f"{row['particles']:>9} {row['beams_per_laser']:>11} {row['ms_per_update']:10.3f}"
            f" {row['ns_per_particle_beam']:17.2f}{nav2}"
        )
    return "\n".join(out)


def search_choice_table(r: dict[str, Any]) -> str:
    """Fixes per minute against vision CPU for each no-code search choice."""
    note = _measurement_note(r, "search_choices")
    out = [
        f"no-code search choices, one loop run of {r['search_choices_sim_seconds']:.0f} s{note}",
        f"{'choice':<44} {'fixes/min':>9} {'passages':>8} {'codes':>5} {'ms/frame':>8}"
        f" {'% core':>6}",
    ]
    for name, row in r["search_choices"].items():
        mark = " *" if row["is_default"] and name != "default" else ""
        out.append(
            f"{name + mark:<44} {row['fixes_per_min']:9.1f} {row['passages']:8d}"
            f" {row['codes']:5d} {row['ms_per_frame']:8.3f} {row['cpu_pct']:6.2f}"
        )
    return "\n".join(out)


def within_budget(r: dict[str, Any]) -> dict[str, bool]:
    measured = {
        "loop_cpu_share": r.get("robot_loop_cpu_share", r["loop_cpu_share"]),  # the robot's
        "rss_mb": r.get("robot_hwm_mb", r["rss_mb"]),  # the robot's own process
        "startup_to_first_pose_s": r.get("robot_first_pose_s", r["startup_to_first_pose_s"]),
        "vision_no_code_ms": r["no_code_ms"],
        "vision_one_code_ms": r["one_code_tracking_ms"],
        "amcl_update_ms": r["amcl_update_ms"],
        "ros2_added_cpu_pct": r.get("ros2_added_cpu_pct", math.inf),
        "view_added_cpu_pct": r.get("view_added_cpu_pct", math.inf),
    }
    return {k: v <= BUDGETS[k] for k, v in measured.items()}
