"""edgeloc sim [render|map]: the main job on the simulated robot, its camera, its map.

``edgeloc sim`` runs the whole runtime (the same loop as ``edgeloc run``: AMCL on both
lasers and odometry, the vision pipeline, the fusion policy) against the simulated robot
driving the world's route, steering by its own estimate, and reports the error at every
waypoint stop, with a JSON report and a plot. Exits 3 when the route was not finished
within ``--max-time``.
"""

from __future__ import annotations

import argparse
import math
from typing import Any

from edgeloc.cli import exitcodes
from edgeloc.cli.options import add_json_option, add_pose_option, add_world_option, pose_radians
from edgeloc.cli.output import write_json

HELP = "the whole system on the simulated robot (or: render its camera, write its map)"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "action",
        nargs="?",
        choices=("render", "map"),
        help="render: write what the camera sees at a pose; map: write the world's "
        "occupancy map (map_server YAML + PGM); none: drive the route",
    )
    add_world_option(p)
    p.add_argument("--changed", action="store_true", help="switch on the 'changed' variant")
    p.add_argument("--seed", type=int, help="seed of every random source ([sim] seed)")
    p.add_argument("--laps", type=int, default=1, help="laps of the route to drive (default 1)")
    p.add_argument(
        "--global",
        dest="global_start",
        action="store_true",
        help="start with no pose (global localization), as a robot with no saved pose",
    )
    p.add_argument(
        "--fusion",
        choices=("gated", "paper", "particles", "off"),
        help="landmark fusion policy ([fusion] policy; off = AMCL alone, no camera)",
    )
    p.add_argument(
        "--speed",
        type=float,
        help="pace the run at this multiple of real time (default: as fast as possible)",
    )
    p.add_argument(
        "--wire",
        action="store_true",
        help="run the real SICK, URG and base drivers over their protocol emulators",
    )
    p.add_argument(
        "--camera",
        choices=("landmarks", "always"),
        default="landmarks",
        help="render camera frames always, or only when a code is fully in view (default; "
        "no other frame could yield a fix)",
    )
    p.add_argument(
        "--max-time", type=float, default=3600.0, help="simulated seconds before giving up"
    )
    p.add_argument(
        "--faults",
        metavar="SPEC",
        help="inject faults, e.g. 'garble:sick=1%%,kidnap@120,cpu:vision=20ms' "
        "(grammar: edgeloc.evaluation.faults; serial faults imply --wire)",
    )
    p.add_argument(
        "--ros2",
        action="store_true",
        help="join a ROS 2 graph as an rmw_zenoh node ([ros2] enabled; router at [ros2] connect)",
    )
    p.add_argument(
        "--view",
        action="store_true",
        help="serve the live view ([view] enabled; its URL is logged) and drive at real-time "
        "speed unless --speed says otherwise",
    )
    add_json_option(p, "the report (or frame info)")
    p.add_argument(
        "--plot",
        metavar="PNG",
        help="draw the map with the true (green) and estimated (red) paths, landmarks, "
        "fixes and the error over time",
    )
    add_pose_option(p, help="render: robot pose in the map (m, m, degrees)")
    p.add_argument(
        "--under-landmark",
        type=int,
        metavar="K",
        help="render: stand the robot with its camera under landmark K (0-based)",
    )
    p.add_argument("-o", "--output", metavar="FILE", help="render: PNG to write; map: YAML")
    p.add_argument("--depth", metavar="NPY", help="render: also write the raw 11-bit depth")


def run(args: argparse.Namespace) -> int:
    from edgeloc.errors import ConfigError
    from edgeloc.runtime import config

    overrides: dict[str, dict[str, Any]] = {}
    if args.ros2:
        overrides["ros2"] = {"enabled": True}
    if args.view:
        overrides["view"] = {"enabled": True}
    cfg = config.load(args.config, overrides=overrides)
    sim = cfg.sim
    world_name = args.world or sim.world
    changed = args.changed or sim.changed
    seed = sim.seed if args.seed is None else args.seed
    if args.laps < 1:
        raise ConfigError("--laps must be at least 1")
    if args.action == "render":
        return _render(args, cfg, world_name, changed, seed)
    if args.action == "map":
        return _write_map(args, world_name)
    return _drive(args, cfg, world_name, changed, seed)


def _world(name: str, changed: bool, cfg: Any = None):
    from edgeloc.runtime.factory import site_key
    from edgeloc.sim.world import load_world

    key = site_key(cfg) if cfg is not None else None
    return load_world(name, changes=("changed",) if changed else (), site_key=key)


# --------------------------------------------------------------------------- drive


def _drive(args: argparse.Namespace, cfg: Any, world_name: str, changed: bool, seed: int) -> int:
    import sys

    from edgeloc.evaluation.simjob import SimOptions, run_sim

    options = SimOptions(
        fusion=args.fusion,
        laps=args.laps,
        changed=changed,
        world=world_name,
        seed=seed,
        speed=1.0 if args.view and args.speed is None else args.speed,  # a person watches
        camera=args.camera,
        wire=args.wire,
        max_time_s=args.max_time,
        global_start=args.global_start,
    )
    schedule = None
    if args.faults:
        from edgeloc.evaluation.faults import apply

        options, schedule = apply(args.faults, options)
    policy = args.fusion or cfg.fusion.policy
    print(
        f"edgeloc sim: world {world_name!r}{' (changed)' if changed else ''}, seed {seed}, "
        f"{args.laps} lap(s), fusion {policy}, "
        f"{'real drivers over emulators' if options.wire else 'simulated devices'}"
        + (f", faults {args.faults}" if args.faults else ""),
        flush=True,
    )
    live = sys.stdout.isatty()

    def progress(p: dict[str, Any]) -> None:
        line = (
            f"wp {p['waypoint'] + 1:>2} lap {p['lap'] + 1}  error {p['error_m'] * 100:5.1f} cm"
            f"  mean {p['mean_m'] * 100:5.1f} cm  fixes {p['fixes']:>5}  t {p['sim_t']:6.1f} s"
            f"  cpu {p['cpu_s']:6.1f} s  {p['status']}"
        )
        print(("\r" + line) if live else line, end="" if live else "\n", flush=True)

    report = run_sim(cfg, options, progress=progress, schedule=schedule)
    if live:
        print()
    stats = report.error_stats()
    speedup = report.sim_time_s / max(report.wall_s, 1e-9)
    print(
        f"simulated {report.sim_time_s:.0f} s in {report.wall_s:.1f} s ({speedup:.1f}x real "
        f"time); {report.loop['ticks']} ticks, {report.loop['overruns']} overruns, "
        f"{report.loop['fixes']} landmark fixes {report.loop['decisions']}"
    )
    if stats["n"]:
        print(
            f"error at the {stats['n']} stops: mean {stats['mean_m'] * 100:.1f} cm, "
            f"sd {stats['sd_m'] * 100:.1f} cm, max {stats['max_m'] * 100:.1f} cm"
        )
    if not report.finished:
        print("route NOT finished within the time limit")
    if args.json:
        write_json(report.to_json(), args.json)
    if args.plot:
        from edgeloc.evaluation.report_plot import plot_sim_run

        plot_sim_run(_world(world_name, changed), report, args.plot)
        print(f"wrote {args.plot}")
    return exitcodes.OK if report.finished else exitcodes.CHECK_FAILED


def _pose_json(pose: Any) -> dict[str, float]:
    return {"x": float(pose[0]), "y": float(pose[1]), "yaw_deg": math.degrees(float(pose[2]))}


# --------------------------------------------------------------------------- render


def _render(args: argparse.Namespace, cfg: Any, world_name: str, changed: bool, seed: int) -> int:
    import cv2
    import numpy as np

    from edgeloc.errors import ConfigError
    from edgeloc.sim.scenario import Scenario

    if (args.pose is None) == (args.under_landmark is None):
        raise ConfigError("sim render needs exactly one of --pose X Y YAW or --under-landmark K")
    if not args.output:
        raise ConfigError("sim render needs -o FRAME.png")
    world = _world(world_name, changed, cfg)
    from edgeloc.evaluation.simjob import sensor_mounts, sim_camera_model
    from edgeloc.sim.robot import pose_under_landmark

    mounts = sensor_mounts(cfg)
    pose = pose_radians(args.pose)
    if pose is None:
        pose = pose_under_landmark(world, world.landmark_index(args.under_landmark), mounts)
    scenario = Scenario(
        world,
        seed=seed,
        mounts=mounts,
        start=pose,
        autopilot=False,
        lasers={},
        camera_model=sim_camera_model(cfg),
    )
    frame = scenario.camera_frame()
    assert frame is not None  # no dropout injected
    if not cv2.imwrite(args.output, cv2.cvtColor(frame.rgb, cv2.COLOR_RGB2BGR)):
        raise ConfigError(f"{args.output}: could not write the image (is it .png?)")
    print(f"wrote {args.output}")
    if args.depth:
        np.save(args.depth, frame.depth_raw)
        print(f"wrote {args.depth}")
    info = frame.info
    names = [lm.name for lm in world.landmarks]
    for c in info.codes:
        print(
            f"landmark {c.index} {names[c.index]} payload {c.payload} at {c.distance_m:.2f} m"
            f"{'' if c.fully_in_view else ' (partly out of view)'}"
        )
    if not info.codes:
        print("no landmark in view")
    if args.json:
        write_json(
            {
                "world": world.name,
                "changed": changed,
                "seed": seed,
                "robot_pose": _pose_json(pose),
                "T_map_camera": scenario.T_map_camera().tolist(),
                "light_in_view": info.light_in_view,
                "exposure_s": info.exposure_s,
                "gain": info.gain,
                "landmarks": [
                    {
                        "index": c.index,
                        "name": names[c.index],
                        "payload": c.payload,
                        "corners_px": np.asarray(c.corners).tolist(),
                        "fully_in_view": c.fully_in_view,
                        "distance_m": c.distance_m,
                        "true_pose": _pose_json(world.landmarks[c.index].true_pose),
                    }
                    for c in info.codes
                ],
            },
            args.json,
        )
    return exitcodes.OK


# --------------------------------------------------------------------------- map


def _write_map(args: argparse.Namespace, world_name: str) -> int:
    from edgeloc.errors import ConfigError
    from edgeloc.sim.floorplan import write_world_map

    if not args.output:
        raise ConfigError("sim map needs -o MAP.yaml")
    world = _world(world_name, False)
    yaml_path, pgm_path = write_world_map(world, args.output)
    print(f"wrote {yaml_path} and {pgm_path} (the world as mapped, without changes)")
    return exitcodes.OK
