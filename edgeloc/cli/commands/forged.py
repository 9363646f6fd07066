"""edgeloc forged: the forged-landmark matrix (rogue, malformed and moved codes, kidnapping).

Every case of :mod:`edgeloc.evaluation.forged` is driven with the whole runtime in the
simulator and compared with the same seed without it; the table gives, per case and seed,
the vision rejections of the code, the fusion decisions while it was in view, the frames
whose fix used it, how many of those fixes were fused or reset on (harm), the largest extra
error beside the run without it, and the verdict. ``--registry PATH`` (or ``world``: the
world's own codes) screens the codes against a landmark registry. Runs on ``--jobs``
processes (the same rows for any number). Exits 3 when a case failed.
"""

from __future__ import annotations

import argparse
import tempfile
from dataclasses import replace
from pathlib import Path
from typing import Any

from edgeloc.cli import exitcodes
from edgeloc.cli.options import add_jobs_option, add_json_option, add_plot_option, add_world_option
from edgeloc.cli.output import write_json

HELP = "forged/bad landmark matrix in the simulator: rejections, deviation caused, recovery"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--runs", type=int, default=1, help="seeds per case (0, 1, …; default 1)")
    add_world_option(p, default="default", help="built-in world name or world TOML path")
    p.add_argument(
        "--rogue",
        nargs=2,
        type=float,
        metavar=("X", "Y"),
        help="where the rogue codes hang (default world: 11.75 5.3, short of stop 3; "
        "corridors: 33 3, in the main corridor)",
    )
    p.add_argument(
        "--genuine", help="name of the genuine landmark to move / kidnap to (default H1)"
    )
    p.add_argument(
        "--kidnap-after",
        type=int,
        help="carry the robot off after this stop (0-based; default world: 1, corridors: 2)",
    )
    p.add_argument(
        "--stops",
        type=int,
        default=5,
        help="end each run after this many route stops (default 5; 0 = whole route)",
    )
    p.add_argument(
        "--camera-hz", type=float, default=30.0, help="simulated camera rate (default 30)"
    )
    p.add_argument("--case", action="append", help="run only this case (repeatable)")
    p.add_argument(
        "--candidate",
        action="store_true",
        help="run the proposed fusion fix (laser veto on resets) instead of plain gated",
    )
    p.add_argument(
        "--registry",
        metavar="PATH|world",
        help="screen codes against this landmark registry (CSV as landmark sheet --batch "
        "reads), or 'world' for the world's installed codes (default: [landmarks] registry)",
    )
    add_jobs_option(p, "runs")
    add_json_option(p, "the rows")
    add_plot_option(p, "the deviation each code caused and the kidnap's recovery, with bounds")


def run(args: argparse.Namespace) -> int:
    from edgeloc.errors import ConfigError
    from edgeloc.evaluation import forged
    from edgeloc.runtime.config import load
    from edgeloc.sim.world import load_world

    cfg = load(args.config)
    world = load_world(args.world)
    site = forged.default_site(world)
    if args.genuine is not None:
        names = [lm.name for lm in world.landmarks]
        if args.genuine not in names:
            raise ConfigError(f"no landmark {args.genuine!r}; known: {', '.join(names)}")
        site = replace(site, genuine=names.index(args.genuine))
    if args.rogue is not None:
        site = replace(site, rogue_xy=(args.rogue[0], args.rogue[1]))
    if args.kidnap_after is not None:
        site = replace(site, kidnap_after_stop=args.kidnap_after)
    try:  # before the baseline runs: a world without a ceiling there fails at once
        forged.ceiling_height(world, site.rogue_xy)
    except ValueError:
        raise ConfigError(
            f"world {world.name}: no ceiling over the rogue site {site.rogue_xy}; "
            "give --rogue X Y (a point under the ceiling, on the route)"
        ) from None
    cases = forged.CASES
    if args.case:
        known = {c.name: c for c in cases}
        unknown = [n for n in args.case if n not in known]
        if unknown:
            raise ConfigError(f"no case {unknown[0]!r}; known: {', '.join(known)}")
        cases = tuple(known[n] for n in args.case)
    with tempfile.TemporaryDirectory(prefix="edgeloc-forged-") as tmp:
        registry = args.registry
        if registry == "world":
            from edgeloc.runtime.factory import site_key

            registry = str(Path(tmp) / "registry.csv")
            count = forged.write_world_registry(world, registry, site_key(cfg))
            print(f"registry: the world's {count} codes", flush=True)
        if registry is not None:
            cfg = forged.with_registry(cfg, registry)
        return _run(args, cfg, world, site, cases)


def _run(args: argparse.Namespace, cfg: Any, world: Any, site: Any, cases: Any) -> int:
    from edgeloc.core.fusion import FusionSettings
    from edgeloc.evaluation import forged
    from edgeloc.runtime.settings.runtime import LandmarkSettings

    registry = cfg.get(LandmarkSettings).registry or "none"
    policy = cfg.get(FusionSettings).policy
    print(
        f"forged-landmark matrix on {world.name}: {len(cases)} cases x {args.runs} seed(s), "
        f"fusion {policy + ' + laser veto (candidate)' if args.candidate else policy}, "
        f"registry {registry}, {args.jobs} in parallel",
        flush=True,
    )

    def progress(row: forged.Row) -> None:
        verdict = "ok" if row.passed else "FAILED"
        print(f"  {row.case} (seed {row.seed}): {verdict}", flush=True)

    rows = forged.run_matrix(
        cfg,
        world,
        site,
        cases=cases,
        seeds=range(args.runs),
        stops=args.stops or None,
        camera_hz=args.camera_hz,
        progress=progress,
        candidate=args.candidate,
        jobs=args.jobs,
    )
    print(forged.format_table(rows))
    failed = [r for r in rows if not r.passed]
    print(f"{len(rows) - len(failed)} of {len(rows)} passed")
    if args.json:
        write_json([r.to_json() for r in rows], args.json)
    if args.plot:
        from edgeloc.evaluation.report_plot import plot_forged

        plot_forged(rows, args.plot)
        print(f"wrote {args.plot}")
    return exitcodes.CHECK_FAILED if failed else exitcodes.OK
