# ruff: noqa: T201 -- a hand-run report printer
"""Hand-run: the kidnap test's see-through share along a world's route.

    .venv/bin/python scripts/see_through_survey.py [--world corridors] [--changed] [--seed 1]

Drives the route by the true pose; every 0.5 s prints nothing, at the end the distribution
of :func:`edgeloc.core.kidnap.see_through` over both lasers (60 beams each) at the truth, at
the truth moved 5 cm / 5 cm / 2°, and at a random free pose (docs/localization.md
§Kidnapping). The map is always the world without its changes.
"""

from __future__ import annotations

import argparse
import math

import numpy as np


def main() -> None:
    from edgeloc.core.amcl import sample_free_poses
    from edgeloc.core.geometry import se2_compose
    from edgeloc.core.kidnap import see_through
    from edgeloc.core.map import OccupancyMap
    from edgeloc.core.sensor_model import RangeScan, beam_endpoints
    from edgeloc.sim import world as sim_world
    from edgeloc.sim.floorplan import rasterize
    from edgeloc.sim.scenario import Scenario

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--world", default="default")
    ap.add_argument("--changed", action="store_true")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--margin", type=float, default=0.3)
    args = ap.parse_args()

    plain = sim_world.load_world(args.world)
    g = rasterize(plain)
    grid = OccupancyMap(g.cells, g.resolution, g.origin)
    world = sim_world.load_world(args.world, changes=("changed",)) if args.changed else plain
    sc = Scenario(world, seed=args.seed)
    sc.follow_route(1)
    rng = np.random.default_rng(args.seed)
    latest: dict[str, RangeScan] = {}
    shares: dict[str, list[float]] = {"truth": [], "5 cm, 2° off": [], "random pose": []}
    due = 0.0
    while sc.now < 600 and not sc.route_done:
        sc.advance(0.1)
        for device in ("sick", "urg"):
            polled = sc.poll_scans(device)
            if polled:
                a = polled[-1].angles
                spec = sc.lasers[device]
                latest[device] = RangeScan(
                    polled[-1].ranges, float(a[0]), float(a[1] - a[0]), spec.range_max,
                    sc.mount_of(device),
                )  # fmt: skip
        if sc.now < due or len(latest) < 2:
            continue
        due = sc.now + 0.5
        ends = [((s.mount[0], s.mount[1]), beam_endpoints(s, 60)) for s in latest.values()]
        truth = sc.true_pose
        poses = {
            "truth": truth,
            "5 cm, 2° off": se2_compose(truth, np.array([0.05, -0.05, math.radians(2.0)])),
            "random pose": sample_free_poses(grid, 1, rng)[0],
        }
        for name, pose in poses.items():
            through, beams = see_through(grid, pose, ends, args.margin)
            shares[name].append(through / max(beams, 1))
    label = f"{args.world}{' changed' if args.changed else ''}, seed {args.seed}"
    for name, values in shares.items():
        v = np.array(values)
        print(
            f"{label}, {name}: n={v.size} mean={v.mean():.3f} median={np.median(v):.3f} "
            f"p95={np.percentile(v, 95):.3f} max={v.max():.3f}"
        )


if __name__ == "__main__":
    main()
