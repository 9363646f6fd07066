# ruff: noqa: T201 -- a hand-run report printer
"""Hand-run: the bench's vision cases, timed and optionally profiled.

    .venv/bin/python scripts/bench_vision.py [--profile CASE] [--frames N]

Renders the bench frames once (cached in .cache/bench_frames.npz, git-ignored), pins to one
core, prints ms per frame of each case; ``--profile one_code`` prints the cProfile top.
"""

from __future__ import annotations

import argparse
import cProfile
import pstats
import time
from pathlib import Path

import numpy as np

CACHE = Path(__file__).resolve().parent.parent / ".cache" / "bench_frames.npz"


def frames(n: int):
    from edgeloc.evaluation.bench import _frames
    from edgeloc.runtime import config

    if CACHE.exists():
        z = np.load(CACHE)
        if len(z["wr"]) >= n:
            w = list(zip(z["wr"][:n], z["wd"][:n], strict=True))
            o = list(zip(z["nr"][:n], z["nd"][:n], strict=True))
            return w, o
    w, o = _frames(config.defaults(), n)
    CACHE.parent.mkdir(exist_ok=True)
    np.savez(
        CACHE,
        wr=np.stack([f[0] for f in w]),
        wd=np.stack([f[1] for f in w]),
        nr=np.stack([f[0] for f in o]),
        nd=np.stack([f[1] for f in o]),
    )
    return w, o


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--profile", choices=("one_code", "no_code"))
    ap.add_argument("--frames", type=int, default=20)
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--sort", default="tottime")
    a = ap.parse_args()
    from edgeloc.core.depth import CameraModel
    from edgeloc.core.vision import VisionPipeline, VisionSettings
    from edgeloc.evaluation.bench import pin_to_one_core
    from edgeloc.evaluation.bench_vision import bench_pipeline
    from edgeloc.runtime import config
    from edgeloc.runtime.factory import T_base_camera

    pin_to_one_core()
    cfg = config.defaults()
    cam, tbc = CameraModel.from_settings(cfg.camera), T_base_camera(cfg)
    with_code, without = frames(a.frames)
    if a.profile:
        fr = with_code if a.profile == "one_code" else without
        pipe = VisionPipeline(VisionSettings(), cam, tbc)
        prof = cProfile.Profile()
        prof.enable()
        for _ in range(a.repeat * 4):
            pipe.reset()
            for rgb, d in fr:
                pipe.process(rgb, d)
        prof.disable()
        pstats.Stats(prof).sort_stats(a.sort).print_stats(45)
        return
    clock = time.process_time
    for name, fr, params in (
        ("no_code", without, VisionSettings()),
        ("one_code_tracking", with_code, VisionSettings()),
        ("one_code_full_frame", with_code, VisionSettings(tracker=False)),
    ):
        ms = bench_pipeline(fr, clock, cam, tbc, params, a.repeat)
        print(f"{name:<22} {ms:7.3f} ms/frame")


if __name__ == "__main__":
    main()
