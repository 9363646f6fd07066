"""edgeloc sim [render|map]: drive the simulated robot, look through its camera, or write its map.

``edgeloc sim`` drives the route of the world in the simulator and reports, at each
waypoint stop, the true pose against what raw wheel odometry believes. It does not
localize yet: the numbers are the drift the localizer will have to correct.
"""

from __future__ import annotations

import argparse
import json
import math
import time
from pathlib import Path
from typing import Any

HELP = "simulate the robot in a world: drive the route, render the camera, or write the map"

NOT_WIRED = "localization not wired in yet: raw odometry only"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "action",
        nargs="?",
        choices=("render", "map"),
        help="render: write what the camera sees at a pose; map: write the world's "
        "occupancy map (map_server YAML + PGM); none: drive the route",
    )
    p.add_argument("--world", help="built-in world name or world TOML path ([sim] world)")
    p.add_argument("--changed", action="store_true", help="switch on the 'changed' variant")
    p.add_argument("--seed", type=int, help="seed of every random source ([sim] seed)")
    p.add_argument("--laps", type=int, default=1, help="laps of the route to drive (default 1)")
    p.add_argument("--json", metavar="OUT", help="write the report (or frame info) as JSON")
    p.add_argument(
        "--plot",
        metavar="PNG",
        help="drive: draw the map with the true path (green), raw odometry (red), "
        "landmarks (blue) and the stops",
    )
    p.add_argument(
        "--pose",
        nargs=3,
        type=float,
        metavar=("X", "Y", "YAW"),
        help="render: robot pose in the map (m, m, degrees)",
    )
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

    cfg = config.load(args.config)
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


def _world(name: str, changed: bool):
    from edgeloc.sim.world import load_world

    return load_world(name, changes=("changed",) if changed else ())


def _mounts(cfg: Any):
    from edgeloc.sim.robot import SensorMounts

    r = cfg.robot
    return SensorMounts.from_degrees(
        r.front_laser_pose, r.rear_laser_pose, r.camera_xyz, r.camera_rpy
    )


def _scenario(cfg: Any, world: Any, seed: int, laps: int):
    from edgeloc.sim.camera import CameraModel
    from edgeloc.sim.scenario import Scenario, default_lasers

    return Scenario(
        world,
        seed=seed,
        mounts=_mounts(cfg),
        base=cfg.sim_base,
        odometry=cfg.sim_odometry,
        lasers=default_lasers(cfg.sim),
        step=cfg.sim.step,
        laps=laps,
        camera_model=CameraModel.from_section(cfg.camera),
    )


# --------------------------------------------------------------------------- drive


def _drive(args: argparse.Namespace, cfg: Any, world_name: str, changed: bool, seed: int) -> int:
    from edgeloc.sim.scenario import drive_route

    world = _world(world_name, changed)
    scenario = _scenario(cfg, world, seed, args.laps)
    names = [lm.name for lm in world.landmarks]
    print(
        f"edgeloc sim: world {world.name!r}{' (changed)' if changed else ''}, seed {seed}, "
        f"{args.laps} lap(s) of {len(world.route)} waypoints"
    )
    print(NOT_WIRED)
    print(
        f"{'wp':>3} {'lap':>3} {'t [s]':>7}  {'true x':>7} {'true y':>7} {'yaw°':>6}  "
        f"{'odo drift [m]':>13} {'yaw drift°':>10}  landmarks in view"
    )

    wall0 = time.perf_counter()
    shown = 0
    true_path: list[Any] = []
    odom_path: list[Any] = []

    def report_new_stops(sc: Any) -> None:
        nonlocal shown
        true_path.append(sc.true_pose)
        odom_path.append(sc.odometry_in_map())
        for device in sc.lasers:
            sc.poll_scans(device)
        sc.poll_odometry()
        for stop in sc.stops[shown:]:
            x, y, yaw = stop.true_pose
            seen = ", ".join(names[i] for i in stop.landmarks_in_view) or "-"
            print(
                f"{stop.waypoint + 1:>3} {stop.lap + 1:>3} {stop.time:7.1f}  {x:7.2f} {y:7.2f} "
                f"{math.degrees(yaw):6.1f}  {stop.drift:13.3f} "
                f"{math.degrees(stop.yaw_drift):10.1f}  {seen}",
                flush=True,
            )
        shown = len(sc.stops)

    result = drive_route(scenario, on_tick=report_new_stops, max_time=3600.0 * args.laps)
    wall = time.perf_counter() - wall0
    counts = ", ".join(f"{d} {n}" for d, n in result.scan_counts.items())
    drifts = [s.drift for s in result.stops]
    print(
        f"simulated {result.duration:.0f} s in {wall:.1f} s "
        f"({result.duration / max(wall, 1e-9):.0f}x real time); laser scans: {counts}; "
        f"wheel slips: {scenario.wheel_slips}"
    )
    if drifts:
        print(
            f"raw odometry drift at the stops: mean {sum(drifts) / len(drifts):.3f} m, "
            f"max {max(drifts):.3f} m ({NOT_WIRED})"
        )
    if not result.finished:
        print("route NOT finished within the time limit")
    if args.plot:
        plot_run(world, true_path, odom_path, result.stops, args.plot)
        print(f"wrote {args.plot}")
    if args.json:
        report = {
            "world": world.name,
            "changed": changed,
            "applied_changes": list(world.applied),
            "seed": seed,
            "laps": args.laps,
            "note": NOT_WIRED,
            "finished": result.finished,
            "sim_duration_s": result.duration,
            "wall_s": wall,
            "scan_counts": dict(result.scan_counts),
            "wheel_slips": scenario.wheel_slips,
            "stops": [
                {
                    "waypoint": s.waypoint + 1,
                    "lap": s.lap + 1,
                    "time_s": s.time,
                    "true_pose": _pose_json(s.true_pose),
                    "odometry_pose": _pose_json(s.odometry_in_map),
                    "odometry_drift_m": s.drift,
                    "odometry_yaw_drift_deg": math.degrees(s.yaw_drift),
                    "landmarks_in_view": [names[i] for i in s.landmarks_in_view],
                }
                for s in result.stops
            ],
        }
        _write_json(args.json, report)
    return 0 if result.finished else 1


def plot_run(world: Any, true_path: Any, odom_path: Any, stops: Any, path: str) -> None:
    """PNG of the unchanged map (changed furniture in grey), true and odometry paths."""
    import cv2
    import numpy as np

    from edgeloc.errors import ConfigError
    from edgeloc.sim.floorplan import rasterize, to_pgm_pixels

    scale = 2  # image pixels per map cell
    grid = rasterize(world.unchanged())
    truth = rasterize(world)
    img = cv2.cvtColor(to_pgm_pixels(grid), cv2.COLOR_GRAY2BGR)
    changed = (truth.cells[::-1] == 100) & (grid.cells[::-1] != 100)
    img[changed] = (150, 150, 150)
    img = cv2.resize(img, None, fx=scale, fy=scale, interpolation=cv2.INTER_NEAREST)
    rows = grid.cells.shape[0]

    def px(xy: Any) -> Any:
        xy = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
        c = (xy[:, 0] - grid.origin[0]) / grid.resolution * scale
        r = (rows - (xy[:, 1] - grid.origin[1]) / grid.resolution) * scale
        return np.round(np.column_stack([c, r])).astype(np.int32)

    for poses, colour in ((odom_path, (40, 40, 220)), (true_path, (40, 160, 40))):
        if len(poses) > 1:
            cv2.polylines(img, [px(np.array(poses)[:, :2])], False, colour, 2, cv2.LINE_AA)
    for lm in world.landmarks:
        ((c, r),) = px(lm.true_pose[:2])
        cv2.rectangle(img, (c - 3, r - 3), (c + 3, r + 3), (200, 90, 20), -1)
    for stop in stops:
        ((c, r),) = px(stop.true_pose[:2])
        cv2.circle(img, (c, r), 5, (0, 110, 0), 2)
        cv2.putText(
            img, str(stop.waypoint + 1), (c + 6, r - 6), cv2.FONT_HERSHEY_SIMPLEX, 0.45,
            (0, 0, 0), 1, cv2.LINE_AA,
        )  # fmt: skip
    cv2.putText(
        img, NOT_WIRED, (10, img.shape[0] - 10), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (0, 0, 200), 1,
        cv2.LINE_AA,
    )  # fmt: skip
    if not cv2.imwrite(path, img):
        raise ConfigError(f"{path}: could not write the plot (is it .png?)")


def _pose_json(pose: Any) -> dict[str, float]:
    return {"x": float(pose[0]), "y": float(pose[1]), "yaw_deg": math.degrees(float(pose[2]))}


def _write_json(path: str, data: Any) -> None:
    Path(path).write_text(json.dumps(data, indent=2) + "\n", encoding="utf-8")
    print(f"wrote {path}")


# --------------------------------------------------------------------------- render


def _render(args: argparse.Namespace, cfg: Any, world_name: str, changed: bool, seed: int) -> int:
    import cv2
    import numpy as np

    from edgeloc.errors import ConfigError
    from edgeloc.sim.camera import CameraModel
    from edgeloc.sim.scenario import Scenario

    if (args.pose is None) == (args.under_landmark is None):
        raise ConfigError("sim render needs exactly one of --pose X Y YAW or --under-landmark K")
    if not args.output:
        raise ConfigError("sim render needs -o FRAME.png")
    world = _world(world_name, changed)
    mounts = _mounts(cfg)
    if args.pose is not None:
        x, y, yaw_deg = args.pose
        pose = (x, y, math.radians(yaw_deg))
    else:
        pose = pose_under_landmark(world, world.landmark_index(args.under_landmark), mounts)
    scenario = Scenario(
        world,
        seed=seed,
        mounts=mounts,
        start=pose,
        autopilot=False,
        lasers={},
        camera_model=CameraModel.from_section(cfg.camera),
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
        _write_json(
            args.json,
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
        )
    return 0


def pose_under_landmark(world: Any, index: int, mounts: Any) -> tuple[float, float, float]:
    """Robot pose with the camera centre straight below landmark ``index``, facing along
    the landmark's arrow."""
    lx, ly, lyaw = world.landmarks[index].true_pose
    cx, cy = mounts.camera_xyz[0], mounts.camera_xyz[1]
    c, s = math.cos(lyaw), math.sin(lyaw)
    return (lx - (c * cx - s * cy), ly - (s * cx + c * cy), lyaw)


# --------------------------------------------------------------------------- map


def _write_map(args: argparse.Namespace, world_name: str) -> int:
    from edgeloc.errors import ConfigError
    from edgeloc.sim.floorplan import write_world_map

    if not args.output:
        raise ConfigError("sim map needs -o MAP.yaml")
    world = _world(world_name, False)
    yaml_path, pgm_path = write_world_map(world, args.output)
    print(f"wrote {yaml_path} and {pgm_path} (the world as mapped, without changes)")
    return 0
