"""edgeloc replay: run the localizer over a recorded CARMEN log or ROS bag as fast as it goes.

A CARMEN log runs through AMCL directly, one update per scan; a bag (ROS 1, ROS 2 sqlite3 or
MCAP, an edgeloc recording or anyone's) through the robot's own loop, vision included where
images were recorded (:mod:`edgeloc.evaluation.bag_devices`). ``--json`` writes the poses,
CPU and error statistics; ``--plot`` draws the map with the estimated path against the
truth, the error over distance and the particle count.
"""

from __future__ import annotations

import argparse
import math
import sys
from typing import Any

from edgeloc.cli import exitcodes
from edgeloc.cli.options import add_json_option, add_plot_option, add_pose_option, pose_radians
from edgeloc.cli.output import write_json

HELP = (
    "localize through a CARMEN laser log or a ROS bag on a map; poses, CPU and error "
    "statistics as JSON"
)
CARMEN_ONLY = ("odom_noise", "odom_bias", "odom_calibration", "boxes", "kidnap", "max_lines")


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "log",
        metavar="LOG",
        help="CARMEN log (.log or .log.gz), or a bag: ROS 1 .bag, ROS 2 bag directory, "
        ".mcap or .db3",
    )
    p.add_argument("--map", metavar="MAP.yaml", help="ROS map_server YAML (default: [map] yaml)")
    add_pose_option(
        p,
        flag="--initial-pose",
        help="start pose in the map, yaw in degrees (default: the first scan's odometry pose)",
    )
    p.add_argument(
        "--global",
        dest="global_start",
        action="store_true",
        help="start with particles over the whole map instead (global localization)",
    )
    p.add_argument(
        "--odom-noise",
        type=int,
        metavar="SEED",
        help="corrupt the odometry first with the simulator's error model ([sim_odometry]), "
        "for logs whose odometry is already corrected",
    )
    p.add_argument(
        "--odom-bias",
        type=_bias,
        metavar="SCALE,TURN,DRIFT",
        help="systematic odometry errors to inject with the simulator's error model: "
        "distance scale, turn scale, heading drift in deg/m (e.g. 0.03,0.01,3.0); with "
        "--odom-noise they replace [sim_odometry]'s, alone they are the only error",
    )
    p.add_argument(
        "--odom-calibration",
        choices=("on", "off"),
        help="learn and correct the odometry's systematic errors (default: "
        "[odom_calibration] enabled); off still learns them, for the JSON",
    )
    p.add_argument(
        "--odom-source",
        choices=("laser", "odom"),
        default="laser",
        help="motion from the laser lines' odometry fields (default) or from ODOM lines",
    )
    p.add_argument("--truth", metavar="FILE", help="CARMEN log or CSV t,x,y,yaw to score against")
    p.add_argument(
        "--boxes",
        type=int,
        default=0,
        metavar="N",
        help="inject about N unmapped furniture-sized boxes into the scans (changed room)",
    )
    p.add_argument(
        "--kidnap",
        nargs=3,
        type=float,
        metavar=("SCAN", "DX", "DY"),
        help="at scan index SCAN move the filter's belief by DX, DY metres (kidnapping test)",
    )
    p.add_argument(
        "--seed", type=int, help="seed of the filter (default: [amcl] random_seed, else 0)"
    )
    p.add_argument("--max-lines", type=int, metavar="N", help="read only the first N log lines")
    bag = p.add_argument_group("bags (topics found by message type unless named)")
    bag.add_argument(
        "--scan-topic",
        action="append",
        default=[],
        metavar="TOPIC",
        help="a sensor_msgs/LaserScan topic (repeatable; default: all of them)",
    )
    bag.add_argument(
        "--odom-topic",
        metavar="TOPIC",
        help="nav_msgs/Odometry topic "
        "(default: /odom or the only one; without one, /tf odom -> base_link)",
    )
    bag.add_argument(
        "--image-topic",
        metavar="TOPIC",
        help="RGB images, CompressedImage or Image (default: found by type)",
    )
    bag.add_argument("--depth-topic", metavar="TOPIC", help="depth Image, 16UC1 mm or 32FC1 m")
    bag.add_argument("--odom-frame", default="odom", help="odometry frame on /tf (default odom)")
    bag.add_argument("--base-frame", default="base_link", help="robot frame (default base_link)")
    bag.add_argument("--no-vision", action="store_true", help="ignore the bag's camera images")
    bag.add_argument(
        "--rate",
        type=float,
        metavar="HZ",
        help="loop rate (default: an edgeloc recording's, else [loop] rate_hz); above the "
        "scan rate every scan gets its own tick",
    )
    bag.add_argument("--max-seconds", type=float, metavar="S", help="replay only the first S s")
    add_json_option(p, "the poses, CPU and error statistics")
    add_plot_option(
        p,
        "the map with the estimated path (and --truth), the error over distance and the "
        "particle count over time",
    )
    p.add_argument("--quiet", action="store_true", help="no progress bar")


class ProgressBar:
    """A one-line progress bar on stderr, redrawn at most every 1 %."""

    def __init__(self, label: str, enabled: bool = True, width: int = 30) -> None:
        self.label = label
        self.enabled = enabled
        self.width = width
        self._shown = -1

    def __call__(self, done: int, total: int) -> None:
        if not self.enabled or total <= 0:
            return
        pct = 100 * done // total
        if pct == self._shown and done != total:
            return
        self._shown = pct
        filled = self.width * done // total
        bar = "#" * filled + "-" * (self.width - filled)
        sys.stderr.write(f"\r{self.label} {pct:3d}% [{bar}] {done}/{total}")
        if done == total:
            sys.stderr.write("\n")
        sys.stderr.flush()


def run(args: argparse.Namespace) -> int:
    from dataclasses import replace

    import numpy as np

    from edgeloc.core.amcl import AmclSettings
    from edgeloc.core.odom_calibration import OdomCalibrationSettings
    from edgeloc.evaluation import replay
    from edgeloc.formats.carmen import read_log
    from edgeloc.formats.map_files import load_map
    from edgeloc.formats.rosbag import looks_like_bag
    from edgeloc.runtime import config

    cfg = config.load(args.config)
    map_path = args.map or cfg.map.yaml
    grid = load_map(map_path)
    if looks_like_bag(args.log):
        return _run_bag(args, cfg, grid, map_path)
    log = read_log(args.log, args.max_lines)
    logged = np.array(
        [m.laser_pose for m in log.scans if m.laser_pose is not None], dtype=np.float64
    ).reshape(-1, 3)
    boxes: list[replay.Box] = []
    if args.boxes:
        if not len(logged):
            raise replay.LogFormatError(f"{args.log}: --boxes needs laser lines with poses")
        box_rng = np.random.default_rng((args.seed or 0) + 1)
        boxes = replay.place_boxes(grid, logged, args.boxes, box_rng)
        log = replay.inject_boxes(log, boxes)
    noise = None
    if args.odom_noise is not None or args.odom_bias is not None:
        noise = _odometry_noise(cfg, args.odom_noise, args.odom_bias)
    initial = pose_radians(args.initial_pose)
    kidnap = None
    if args.kidnap is not None:
        kidnap = replay.Kidnap(int(args.kidnap[0]), (args.kidnap[1], args.kidnap[2], 0.0))
    params = cfg.get(AmclSettings)
    calibration = cfg.get(OdomCalibrationSettings)
    if args.odom_calibration is not None:
        calibration = replace(calibration, enabled=args.odom_calibration == "on")
    seed = args.seed if args.seed is not None else max(params.random_seed, 0)
    result = replay.replay(
        log,
        grid,
        params,
        np.random.default_rng(seed),
        initial_pose=initial,
        global_start=args.global_start,
        odom_source=args.odom_source,
        odometry_noise=noise,
        kidnap=kidnap,
        progress=ProgressBar("replay", not args.quiet),
        odom_calibration=calibration,
    )
    out: dict[str, object] = {
        "log": str(args.log),
        "map": str(map_path),
        **_trajectory_json(result),
        "random_particles": result.amcl.stats.random_particles,
        "recoveries": result.amcl.stats.recoveries,
        "boxes": [{"pose": list(b.pose), "size": list(b.size)} for b in boxes],
        "odom_calibration": _calibration_json(result),
    }
    truth = None
    if args.truth:
        truth = replay.align_truth(result.times, replay.read_truth(args.truth))
        out["errors"] = replay.error_stats(result.poses, truth)
        out["odometry_errors"] = replay.error_stats(result.odometry, truth)
        if kidnap is not None:
            out["kidnap"] = {
                "scan": kidnap.at,
                "offset_m": math.hypot(kidnap.offset[0], kidnap.offset[1]),
                "recovered_after_m": replay.recovery_distance(result.poses, truth, kidnap.at),
            }
        if args.global_start:
            out["global"] = {
                "converged_after_m": replay.convergence_distance(result.poses, truth),
                "localized_for_good_after_m": replay.recovery_distance(result.poses, truth, 0),
            }
    if args.json:
        write_json(out, args.json, indent=None)  # one line: the poses are long
    summary = (
        f"{len(result.poses)} scans, {result.updates} updates, "
        f"{1000 * result.cpu_s_per_update:.2f} ms CPU/update"
    )
    if "errors" in out:
        e = out["errors"]
        summary += (
            f"; error mean {100 * e['mean_m']:.1f} cm, max {100 * e['max_m']:.1f} cm, "
            f"lost {100 * e['lost_fraction']:.1f} %"
        )
    for key, what, value in (
        ("kidnap", "recovered", "recovered_after_m"),
        ("global", "converged", "converged_after_m"),
    ):
        if key in out:
            summary += f"; {what} after {out[key][value]:.1f} m"  # type: ignore[index]
    print(summary, file=sys.stderr)
    if args.plot:
        from pathlib import Path

        from edgeloc.evaluation.report_plot import plot_replay

        plot_replay(grid, result, args.plot, truth, title=Path(args.log).name)
        print(f"wrote {args.plot}", file=sys.stderr)
    return exitcodes.OK


def _bias(text: str) -> tuple[float, float, float]:
    """``SCALE,TURN,DRIFT`` → three floats."""
    parts = text.split(",")
    try:
        values = tuple(float(p) for p in parts)
    except ValueError:
        values = ()
    if len(values) != 3 or not all(map(math.isfinite, values)):
        raise argparse.ArgumentTypeError(
            f"expected SCALE,TURN,DRIFT (three numbers, e.g. 0.03,0.01,3.0), got {text!r}"
        )
    return values[0], values[1], values[2]


def _trajectory_json(result: Any) -> dict[str, object]:
    """The part of the JSON a CARMEN and a bag replay share: scans, the pose at each, the
    filter's updates and CPU, the particle count."""
    import numpy as np

    n = result.particles
    return {
        "scans": len(result.poses),
        "poses": [
            [float(t), float(p[0]), float(p[1]), float(p[2])]
            for t, p in zip(result.times, result.poses, strict=True)
        ],
        "updates": result.updates,
        "cpu_s_per_update": result.cpu_s_per_update,
        "particles": {
            "final": int(n[-1]) if len(n) else 0,
            "median": int(np.median(n)) if len(n) else 0,
            "max": int(n.max()) if len(n) else 0,
        },
    }


def _calibration_json(result: Any) -> dict[str, object] | None:
    """The learnt odometry errors: final, and after every 10 m of driving."""
    cal = result.calibrator
    if cal is None or result.calibration is None:
        return None
    trajectory = []
    next_m = 0.0
    for row in result.calibration:
        if row[0] >= next_m:
            trajectory.append([round(float(v), 5) for v in row])
            next_m += 10.0
    return {**cal.status(), "distance_m": round(cal.distance_m, 2), "trajectory": trajectory}


def _odometry_noise(cfg: object, seed: int | None, bias: tuple[float, float, float] | None):
    """The simulator's odometry error model with its own seeded generator; ``bias`` replaces
    its systematic errors (and alone, without a seed, is the only error)."""
    from dataclasses import replace

    import numpy as np

    from edgeloc.sim.odometry import SimOdometrySettings, corrupt_odometry

    try:
        params = cfg.get(SimOdometrySettings)  # type: ignore[attr-defined]
    except KeyError:
        params = SimOdometrySettings()
    if seed is None:
        params = SimOdometrySettings.exact()
    if bias is not None:
        params = replace(
            params, scale_error=bias[0], rotation_scale_error=bias[1], heading_drift=bias[2]
        )
    rng = np.random.default_rng(seed or 0)

    def corrupt(poses: np.ndarray, _filter_rng: np.random.Generator) -> np.ndarray:
        return corrupt_odometry(poses, params, rng)

    return corrupt


def _run_bag(args: argparse.Namespace, cfg: Any, grid: Any, map_path: str) -> int:
    """``edgeloc replay BAG``: the robot's loop over the bag."""

    from edgeloc.errors import ConfigError
    from edgeloc.evaluation import bag_devices, replay
    from edgeloc.formats import rosbag

    given = [f"--{name.replace('_', '-')}" for name in CARMEN_ONLY if getattr(args, name)]
    if args.odom_source != "laser":
        given.append("--odom-source")
    if given:
        raise ConfigError(f"{', '.join(given)}: only for CARMEN logs, not bags")
    data = rosbag.read_bag(
        args.log,
        scan_topics=args.scan_topic,
        odom_topic=args.odom_topic,
        image_topic=args.image_topic,
        depth_topic=args.depth_topic,
        odom_frames=(args.odom_frame, args.base_frame),
        camera=not args.no_vision,
        max_seconds=args.max_seconds,
    )
    rate = args.rate
    if rate is None and data.recording is not None:
        rate = 1.0 / float(data.recording["loop_period_s"])
    recorded_map = (data.recording or {}).get("map_sha256")
    map_matches = None if recorded_map is None else recorded_map == rosbag.grid_sha256(grid)
    if map_matches is False:
        print(
            f"edgeloc replay: warning: {map_path} is not the map {args.log} was recorded on "
            "(SHA-256 differs)",
            file=sys.stderr,
        )
    seed = args.seed if args.seed is not None else cfg.loop.seed
    options = bag_devices.BagReplayOptions(
        initial_pose=pose_radians(args.initial_pose),
        global_start=args.global_start,
        seed=seed,
        rate_hz=rate,
        vision=not args.no_vision,
    )
    progress = ProgressBar("replay", not args.quiet)
    result = bag_devices.replay_bag(cfg, data, grid, options, progress=progress)
    for problem in result.problems:
        print(f"edgeloc replay: warning: {problem}", file=sys.stderr)
    sel = data.selection
    out: dict[str, object] = {
        "log": str(args.log),
        "map": str(map_path),
        "bag": {
            "storage": data.storage,
            "edgeloc_recording": data.recording is not None,
            "map_matches_recording": map_matches,
            "scan_topics": list(sel.scans),
            "odometry": sel.odom or f"/tf {sel.odom_frames[0]} -> {sel.odom_frames[1]}",
            "image_topic": sel.rgb,
            "depth_topic": sel.depth,
            "mounts": {
                t: {"pose": [m.x, m.y, m.yaw], "upside_down": m.upside_down, "from": m.source}
                for t, m in result.mounts.items()
            },
            "problems": result.problems,
        },
        **_trajectory_json(result),
        "random_particles": result.random_particles,
        "fixes": result.fixes,
        "loop": {
            k: result.summary[k]
            for k in ("ticks", "camera_frames", "camera_dropped", "detections", "decisions")
        },
    }
    truth = None
    errors: dict[str, float] | None = None
    if args.truth and len(result.poses):
        truth = replay.align_truth(result.times, replay.read_truth(args.truth))
        out["errors"] = errors = replay.error_stats(result.poses, truth)
    if args.json:
        write_json(out, args.json, indent=None)
    summary = (
        f"{len(result.poses)} ticks with scans, {result.updates} updates, "
        f"{1000 * result.cpu_s_per_update:.2f} ms CPU/update, {result.fixes} landmark fixes"
    )
    if errors is not None:
        summary += (
            f"; error mean {100 * errors['mean_m']:.1f} cm, max {100 * errors['max_m']:.1f} cm, "
            f"lost {100 * errors['lost_fraction']:.1f} %"
        )
    print(summary, file=sys.stderr)
    if args.plot and len(result.poses):
        from pathlib import Path

        from edgeloc.evaluation.report_plot import plot_replay

        plot_replay(grid, result, args.plot, truth, title=Path(args.log).name)
        print(f"wrote {args.plot}", file=sys.stderr)
    return exitcodes.OK
