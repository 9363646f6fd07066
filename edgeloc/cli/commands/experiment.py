"""edgeloc experiment: the paper's experiment on the simulated robot (its Fig. 6 table).

Runs every condition on ``--seeds N`` seeds (``--runs`` is the old name) on ``--jobs``
processes (the same results for any number) and prints the mean, the worst seed and the
filter's consistency (NEES) per condition;
``--from-json`` re-reads the document of an earlier run instead of running it (for the
table and ``--plot``). Exits 3 when a run did not finish its route within the time limit:
its figures are then not comparable with the paper's, though the table and the JSON are
still written.
"""

from __future__ import annotations

import argparse
import math
from typing import Any

from edgeloc.cli import exitcodes
from edgeloc.cli.options import add_jobs_option, add_json_option, add_plot_option, add_world_option
from edgeloc.cli.output import write_json

HELP = "the paper's experiment: AMCL vs AMCL+QR, static and changed, ours vs the paper's policy"

# The keys of edgeloc.evaluation.experiment.CONDITIONS (a test keeps them equal), spelled
# out so that building the parser does not import the experiment and numpy with it.
CONDITIONS = (
    "amcl",
    "amcl+qr",
    "amcl*",
    "amcl+qr*",
    "amcl+qr(paper)",
    "amcl+qr*(paper)",
    "amcl+qr(particles)",
    "amcl+qr*(particles)",
)


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--seeds",
        "--runs",
        dest="runs",
        type=int,
        default=2,
        metavar="N",
        help="runs per condition, seeds --seed … --seed+N-1 (default 2, as the paper; "
        "--runs is the old name)",
    )
    p.add_argument(
        "--conditions",
        nargs="+",
        choices=list(CONDITIONS),
        default=list(CONDITIONS),
        metavar="NAME",
        help=f"subset of: {', '.join(CONDITIONS)}",
    )
    p.add_argument("--seed", type=int, default=0, help="seed of run 0 (run r uses seed + r)")
    add_world_option(p)
    add_jobs_option(p, "simulations")
    add_json_option(p)
    p.add_argument(
        "--from-json",
        metavar="FILE",
        help="do not run: read an earlier run's --json document (for the table and --plot)",
    )
    add_plot_option(p, "Fig. 6 (mean ± σ beside the paper's) and Fig. 7 (every stop)")


def run(args: argparse.Namespace) -> int:
    if args.from_json:
        result = _read_result(args.from_json)
    else:
        result = _run(args)
    from edgeloc.evaluation.experiment import table

    print(table(result))
    if args.json:
        write_json(result, args.json)
    if args.plot:
        from edgeloc.evaluation.report_plot import plot_experiment

        plot_experiment(result, args.plot)
        print(f"wrote {args.plot}")
    unfinished = [c for c, runs in result["details"].items() for d in runs if not d["finished"]]
    return exitcodes.CHECK_FAILED if unfinished else exitcodes.OK


def _run(args: argparse.Namespace) -> dict[str, Any]:
    import sys

    from edgeloc.errors import ConfigError
    from edgeloc.evaluation.experiment import run_experiment

    if args.runs < 1:
        raise ConfigError("--seeds must be at least 1")
    print(
        f"edgeloc experiment: {len(args.conditions)} conditions x {args.runs} seeds on world "
        f"{args.world or 'default'}, {args.jobs} in parallel",
        flush=True,
    )
    return run_experiment(
        args.conditions,
        args.runs,
        seed=args.seed,
        world=args.world,
        config_path=args.config,
        jobs=args.jobs,
        progress=lambda line: print(line, file=sys.stderr, flush=True),
    )


def _read_result(path: str) -> dict[str, Any]:
    import json

    from edgeloc.errors import EdgelocError

    try:
        with open(path, encoding="utf-8") as fh:
            result = json.load(fh)
    except (OSError, ValueError) as exc:
        raise EdgelocError(f"{path}: cannot read the experiment's JSON ({exc})") from exc
    keys = ("conditions", "per_waypoint", "details")
    if not isinstance(result, dict) or any(k not in result for k in keys):
        raise EdgelocError(f"{path}: not an `edgeloc experiment --json` document (needs {keys})")
    for stats in result["conditions"].values():  # NaN was written as null
        stats.update({k: math.nan for k, v in stats.items() if v is None})
    return result
