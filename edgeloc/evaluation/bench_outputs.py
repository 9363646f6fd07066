"""The bench's output rows: the CPU the ROS 2 interface and the live view add to the loop,
each measured beside the same loop without it, in the same run."""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
import time
from pathlib import Path
from typing import Any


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
    """The ROS 2 interface's CPU at 10 Hz pose + 2 Hz particles (the other ``[ros2]`` keys,
    the burst period among them, at their defaults), beside the loop without it, in the
    same run: the simulated loop (gated fusion, camera near landmarks) paced at real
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
