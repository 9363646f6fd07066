"""``edgeloc bench``: CPU per stage on one core, memory and start-up, each beside a baseline
measured in the same run.

Budgets are for an Atom: one Atom core is taken as about 6x slower than one core of the
machine the bench runs on, so "≤ 8 % of one core here" means about half an Atom core.
The bench pins itself to one CPU (``sched_setaffinity``) and tells OpenCV to use one
thread, so the figures are one-core figures.

Memory and start-up are judged on the robot process alone (:func:`robot_figures`): the
simulated loop runs first and its devices' output (odometry, scans, camera frames) is
recorded to a temporary directory with the map; a fresh interpreter then builds what
``edgeloc run`` builds (config, map, AMCL with the fusion policy, vision, every driver
module, supervision, the loop) and runs it on the recording. The simulator's world and
renderer are never built there; its peak RSS (``VmHWM``) and RSS by stage are reported.
The loop's CPU share is measured with the default tracker and, on the very same camera
frames, with the decode-every-frame tracker (:data:`DECODE_EVERY_FRAME`), beside the
landmark fixes, passages and distinct codes each one made.
"""

from __future__ import annotations

import json
import math
import os
import re
import subprocess
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

ATOM_SLOWDOWN = 6.0
BUDGETS = {
    "loop_cpu_share": 0.08,  # of one core here, at 10 Hz lasers + 30 Hz camera
    "rss_mb": 150.0,
    "startup_to_first_pose_s": 2.0,
    "vision_no_code_ms": 1.0,
    "vision_one_code_ms": 2.0,
    "amcl_update_ms": 1.0,
    "ros2_added_cpu_pct": 0.3,  # % of one core here, 10 Hz pose + 2 Hz particles
    "view_added_cpu_pct": 1.0,  # % of one core here, one browser connected
}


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


def amcl_figures() -> dict[str, float]:
    from edgeloc.evaluation.bench_amcl import run_benchmark

    r = run_benchmark(particles=500, updates=200)
    return {
        "amcl_update_ms": r.ms_per_update,
        "amcl_particles": r.particles,
        "amcl_lasers": r.lasers,
        "amcl_beams_per_laser": r.beams_per_laser,
        "amcl_particles_after_convergence": r.particles_after_convergence,
    }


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
    (:data:`DECODE_EVERY_FRAME`) run on the very same frames.

    The baseline pipeline runs inside the loop's vision stage on each frame after ours;
    its CPU is taken out of the loop's figure and its wall time out of the loop's clock
    (so it does not make the loop drop frames), and its result goes nowhere.
    """
    from edgeloc.evaluation.simjob import SimOptions, build
    from edgeloc.runtime.factory import make_vision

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


def view_figures(cfg: Any, sim_seconds: float = 30.0) -> dict[str, float]:
    """The live view's CPU with one client reading its stream, beside the loop without it,
    in the same run: the simulated loop (gated fusion, 30 Hz camera) twice over the same
    seconds, the view paced by simulated time (``rate_hz`` states and ``thumbnail_hz``
    thumbnails per simulated second). The view's figure is its thread's CPU clock plus its
    share of the loop thread (``LiveView.cpu_s``); the loop's, the CPU of its ticks."""
    import tempfile
    from dataclasses import replace

    from edgeloc.evaluation.simjob import SimOptions, build
    from edgeloc.runtime.view.client import ViewClient
    from edgeloc.runtime.view.server import LiveView

    def run_loop(with_view: bool, seconds: float = sim_seconds) -> dict[str, float]:
        run = build(cfg, SimOptions(fusion="gated", camera="always"))
        view = client = None
        if with_view:
            settings = replace(cfg.view, enabled=True, bind="127.0.0.1", port=0, token="")
            view = LiveView(
                settings,
                run.stack.amcl.grid,
                run.loop.pose_requests,
                state_dir=Path(tempfile.gettempdir()),
                clock=run.clock.now,
            )
            run.loop.observers.append(view)
            client = ViewClient(view.port)
            while not view.viewers:
                time.sleep(0.01)
        tick_cpu = 0.0
        try:
            while run.scenario.now < seconds and not run.scenario.route_done:
                t0 = time.thread_time()
                run.loop.tick()
                tick_cpu += time.thread_time() - t0
                run.loop.rate.wait()
            now = run.scenario.now
            view_cpu = view.cpu_s() if view is not None else 0.0
        finally:
            run.loop.close()  # closes the view
            if client is not None:
                client.close()
        out = {"loop_pct": 100.0 * tick_cpu / now, "view_pct": 100.0 * view_cpu / now}
        if client is not None:
            out |= {
                "states": client.counts["state"],
                "thumbs": client.counts["thumb"],
                "kb_per_s": client.bytes / 1024 / now,
            }
        return out

    import importlib

    from edgeloc.runtime.warmup import FUSION_MODULES

    for name in FUSION_MODULES:  # the first fix would import them inside the first run
        importlib.import_module(name)
    without, with_view = run_loop(False), run_loop(True)
    return {
        "view_added_cpu_pct": with_view["view_pct"],
        "view_baseline_loop_cpu_pct": without["loop_pct"],
        "view_loop_cpu_pct": with_view["loop_pct"],  # its ticks, the view's copying included
        "view_client_states": with_view["states"],
        "view_client_thumbs": with_view["thumbs"],
        "view_client_kb_per_s": with_view["kb_per_s"],
    }


# A router (as rmw_zenohd) with one subscriber to every topic of the domain, in a child
# process so that the receiving side's CPU is not counted; prints the samples it got.
_ROS2_GRAPH = r"""
import json, sys, zenoh
conf = zenoh.Config()
for path, value in (("mode", "router"), ("listen/endpoints", [f"tcp/127.0.0.1:{sys.argv[1]}"]),
                    ("scouting/multicast/enabled", False), ("timestamping/enabled", True)):
    conf.insert_json5(path, json.dumps(value))
session = zenoh.open(conf)
counts = {}
def on(sample):
    topic = str(sample.key_expr).split("/")[-3]
    counts[topic] = counts.get(topic, 0) + 1
sub = session.declare_subscriber(sys.argv[2] + "/**", on)
print("ready", flush=True)
sys.stdin.read()
sub.undeclare()
session.close()
print(json.dumps(counts), flush=True)
"""


_ZENOH_THREAD = re.compile(r"(app|acc|tx|rx|net)-\d+")  # zenoh's runtime threads


def _thread_cpu_ns() -> dict[int, tuple[str, int]]:
    """Name and CPU time (ns, ``/proc`` schedstat) of each thread of this process."""
    out: dict[int, tuple[str, int]] = {}
    for tid in os.listdir("/proc/self/task"):
        try:
            with open(f"/proc/self/task/{tid}/comm") as comm:
                name = comm.read().strip()
            with open(f"/proc/self/task/{tid}/schedstat") as stat:
                out[int(tid)] = (name, int(stat.read().split()[0]))
        except (OSError, ValueError, IndexError):
            continue  # the thread has just ended
    return out


def ros2_figures(cfg: Any, sim_seconds: float = 20.0) -> dict[str, float]:
    """The ROS 2 interface's CPU at 10 Hz pose + 2 Hz particles, beside the loop without it,
    in the same run: the simulated loop (gated fusion, camera near landmarks) paced at real
    time over the same simulated seconds twice, the second time with the node publishing to
    a router and subscriber in a child process (whose CPU is not ours). The figure is, per
    second, the CPU of the interface's threads (the node's thread and Zenoh's, from
    ``/proc``) plus the node's ``observe`` on the loop thread; beside it, the loop's own
    ticks without the interface."""
    import socket
    from dataclasses import replace

    from edgeloc.evaluation.simjob import SimOptions, build
    from edgeloc.runtime.ros2 import Ros2Settings, make_node

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    settings = replace(
        cfg.get(Ros2Settings),
        enabled=True,
        pose_rate_hz=10.0,
        particles_rate_hz=2.0,
        connect=(f"tcp/127.0.0.1:{port}",),
        listen=("tcp/127.0.0.1:0",),
    )
    graph = subprocess.Popen(
        [sys.executable, "-c", _ROS2_GRAPH, str(port), str(settings.domain_id)],
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        text=True,
    )

    def run_loop(with_node: bool) -> dict[str, float]:
        run = build(cfg, SimOptions(fusion="gated", camera="landmarks"))
        existing = set(_thread_cpu_ns())
        node, observe_cpu = None, [0.0]
        if with_node:
            node = make_node(settings, run.stack.amcl.grid, run.loop.pose_requests)
            node.ready.wait(10.0)
            observe = node.observe

            def timed(view: Any) -> None:
                t0 = time.thread_time()
                observe(view)
                observe_cpu[0] += time.thread_time() - t0

            node.observe = timed
            run.loop.observers.append(node)
        ticks, tick_cpu = 0, 0.0
        threads0, wall0 = _thread_cpu_ns(), time.monotonic()
        try:
            while run.scenario.now < sim_seconds and not run.scenario.route_done:
                t0 = time.thread_time()
                run.loop.tick()
                tick_cpu += time.thread_time() - t0
                ticks += 1
                run.loop.rate.wait()  # the simulator's share of this thread
                ahead = run.scenario.now - (time.monotonic() - wall0)
                if ahead > 0:
                    time.sleep(ahead)
            wall = time.monotonic() - wall0
            threads1 = _thread_cpu_ns()
            dropped = node.counters.dropped if node is not None else 0
        finally:
            run.loop.close()  # closes the node
        interface_ns = sum(
            ns - threads0.get(tid, (name, 0))[1]
            for tid, (name, ns) in threads1.items()
            if tid not in existing or _ZENOH_THREAD.fullmatch(name)
        )
        return {
            "wall": wall,
            "loop_pct": 100.0 * (tick_cpu - observe_cpu[0]) / wall,
            "threads_pct": 100.0 * interface_ns * 1e-9 / wall,
            "observe_pct": 100.0 * observe_cpu[0] / wall,
            "observe_us": 1e6 * observe_cpu[0] / max(ticks, 1),
            "dropped": dropped,
        }

    try:
        assert graph.stdout is not None and graph.stdout.readline().strip() == "ready"
        without, with_node = run_loop(False), run_loop(True)
        received, _ = graph.communicate("", timeout=30.0)
    finally:
        if graph.poll() is None:
            graph.kill()
            graph.wait()
    counts = json.loads(received.strip().splitlines()[-1])
    return {
        "ros2_added_cpu_pct": with_node["threads_pct"] + with_node["observe_pct"],
        "ros2_threads_cpu_pct": with_node["threads_pct"],
        "ros2_observe_us_per_tick": with_node["observe_us"],
        "ros2_baseline_loop_cpu_pct": without["loop_pct"],
        "ros2_loop_cpu_pct": with_node["loop_pct"],  # the observe share taken out
        "ros2_seconds": with_node["wall"],
        "ros2_samples_received": sum(counts.values()),
        "ros2_amcl_pose_received": counts.get("amcl_pose", 0),
        "ros2_particle_clouds_received": counts.get("particle_cloud", 0),
        "ros2_dropped": with_node["dropped"],
    }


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


# ----------------------------------------------------------------- the robot process alone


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
    cpu0 = time.process_time()
    while clock.now() < inputs["end"]:
        loop.tick()
        loop.rate.wait()
    cpu = time.process_time() - cpu0
    # the peak must include the Kalman filter's modules, however fast the run was
    if warm is not None:
        warm.wait(120.0)
    stages["warm_imports"] = _status_kb("VmRSS") / 1024
    summary = loop.summary()
    loop.close()
    frames_file.close()
    stages["after_run"] = _status_kb("VmRSS") / 1024
    return {
        "robot_rss_mb": _status_kb("VmRSS") / 1024,
        "robot_hwm_mb": _status_kb("VmHWM") / 1024,
        "robot_rss_stages_mb": stages,
        "robot_first_pose_s": first_pose_s,
        "robot_loop_cpu_share": cpu / max(clock.now(), 1e-9),
        "robot_camera_frames": summary["camera_frames"],
        "robot_fixes_deferred": fusion.deferred if fusion is not None else 0,
        "robot_fusion_ready": warm is not None and warm.ready(),
        # the config loader's [sim] sections import these (parameter classes, no world)
        "robot_sim_modules": sorted(m for m in sys.modules if m.startswith("edgeloc.sim")),
        "robot_modules": len(sys.modules),
    }


def robot_figures(cfg: Any, sim_seconds: float = 10.0) -> dict[str, Any]:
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
    """:func:`robot_child` in a fresh interpreter (nothing imported by this one counts)."""
    args = ["-m", "edgeloc.evaluation.bench", "robot-child", str(directory), repr(time.time())]
    out = subprocess.run(
        [sys.executable, *args],
        capture_output=True,
        text=True,
        check=True,
    )
    return json.loads(out.stdout.strip().splitlines()[-1])


def run_bench(cfg: Any, quick: bool = False) -> dict[str, Any]:
    cpu = pin_to_one_core()
    clock = time.process_time
    out: dict[str, Any] = {"pinned_cpu": cpu, "atom_slowdown_assumed": ATOM_SLOWDOWN}
    out.update(vision_figures(cfg, clock))
    out.update(amcl_figures())
    out.update(loop_figures(cfg, 20.0 if quick else 60.0))
    out.update(ros2_figures(cfg, 8.0 if quick else 20.0))
    out.update(view_figures(cfg, 10.0 if quick else 30.0))
    from edgeloc.evaluation.bench_record import recording_figures

    out.update(recording_figures(cfg, 10.0 if quick else 30.0))
    out.update(process_figures(10.0 if quick else 20.0))
    out.update(robot_figures(cfg, 5.0 if quick else 10.0))
    out.update(_driver_figures())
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
    ("AMCL update, 500 p, 2x60 beams (ms)", "amcl_update_ms", "", "", "amcl_update_ms"),
    ("whole loop, share of one core", "loop_cpu_share", "decode every frame",
     "baseline_loop_cpu_share", "loop_cpu_share"),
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
            verdict = f"<= {BUDGETS[budget]:g} {'ok' if ok else 'MISSED'}"
        lines.append(
            f"{name:<37} {ours:9.3f}  {base_name:<18} {base_text:>9} {ratio:>7}  {verdict}"
        )
    b = BUDGETS
    share = r["loop_cpu_share"]
    rss = r.get("robot_hwm_mb", r["rss_mb"])
    start = r.get("robot_first_pose_s", r["startup_to_first_pose_s"])
    lines += [
        "",
        f"budgets (one Atom core assumed {ATOM_SLOWDOWN:g}x slower than one core here):",
        f"  whole loop {share * 100:.1f} % of one core (budget "
        f"{b['loop_cpu_share'] * 100:.0f} %) = {share * ATOM_SLOWDOWN * 100:.0f} % of an Atom core",
        f"  robot process: {rss:.0f} MB peak RSS (budget {b['rss_mb']:.0f}), start-up to "
        f"the first pose {start:.2f} s (budget {b['startup_to_first_pose_s']:.0f} s)",
        f"  vision {r['no_code_ms']:.2f} ms no code (budget {b['vision_no_code_ms']}),"
        f" {r['one_code_tracking_ms']:.2f} ms one code (budget {b['vision_one_code_ms']}),"
        f" AMCL {r['amcl_update_ms']:.2f} ms (budget {b['amcl_update_ms']})",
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
    return "\n".join(lines)


def within_budget(r: dict[str, Any]) -> dict[str, bool]:
    measured = {
        "loop_cpu_share": r["loop_cpu_share"],
        "rss_mb": r.get("robot_hwm_mb", r["rss_mb"]),  # the robot's own process
        "startup_to_first_pose_s": r.get("robot_first_pose_s", r["startup_to_first_pose_s"]),
        "vision_no_code_ms": r["no_code_ms"],
        "vision_one_code_ms": r["one_code_tracking_ms"],
        "amcl_update_ms": r["amcl_update_ms"],
        "ros2_added_cpu_pct": r.get("ros2_added_cpu_pct", math.inf),
        "view_added_cpu_pct": r.get("view_added_cpu_pct", math.inf),
    }
    return {k: v <= BUDGETS[k] for k, v in measured.items()}


if __name__ == "__main__":  # the robot-only child of robot_figures
    if len(sys.argv) == 4 and sys.argv[1] == "robot-child":
        sys.stdout.write(json.dumps(robot_child(sys.argv[2], float(sys.argv[3]))) + "\n")
