"""edgeloc record: a Kinect recording in fakenect format, or a whole run as a ROS 2 bag.

``edgeloc record kinect DIR --frames N [--sim]`` writes fakenect files (INDEX.txt, r-*.ppm,
d-*.pgm, a-*.dump); ``edgeloc record run DIR --seconds N [--sim]`` runs the robot's loop as
``edgeloc run`` does (with ``--sim``, the simulated robot on its route, as fast as it goes)
with ``[record]`` on, into bags under DIR (docs/recording.md).
"""

from __future__ import annotations

import argparse
import sys
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

from edgeloc.cli import exitcodes

HELP = "record Kinect frames as a fakenect recording, or a run of the loop as a ROS 2 bag (MCAP)"

TICK_HZ = 60e6  # the Kinect's frame timestamp counter (libfreenect #681)
LEAD_IN_S = 0.3  # silence after the tilt record so a replaying reader starts both streams
TAIL_S = 0.1  # a closing tilt record this long after the last frame (see kinect_recording)


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "device",
        choices=("kinect", "run"),
        help="kinect: camera frames (fakenect); run: the loop's sensors and estimate (bag)",
    )
    p.add_argument("directory", metavar="DIR", type=Path, help="output directory (created)")
    p.add_argument("--frames", type=int, metavar="N", help="kinect: RGB+depth pairs")
    p.add_argument(
        "--seconds",
        type=float,
        metavar="N",
        help="run: record this long (simulated seconds with --sim)",
    )
    p.add_argument(
        "--sim",
        action="store_true",
        help="the simulator ([sim] world, robot on its route) instead of the real devices",
    )
    p.add_argument("--world", help="run --sim: the simulated world (default: [sim] world)")
    p.add_argument(
        "--timeout",
        type=float,
        default=30.0,
        metavar="S",
        help="live: give up when N frames have not arrived within S seconds (default 30)",
    )


def run(args: argparse.Namespace) -> int:
    from edgeloc.errors import ConfigError
    from edgeloc.runtime import config

    if args.device == "run":
        return _record_run(args)
    if args.frames is None or args.frames < 1:
        raise ConfigError("--frames: must be at least 1")
    cfg = config.load(args.config)
    if args.sim:
        written = _record_sim(cfg, args.directory, args.frames)
    else:
        written = _record_live(cfg, args.directory, args.frames, args.timeout)
    print(f"{args.directory}: {written} frames")
    return exitcodes.OK


def _raw_tilt_up(gravity_expected: tuple[float, float, float]) -> Any:
    """The accelerometer record of a camera facing straight up (819 counts per g)."""
    import numpy as np

    from edgeloc.drivers.kinect import COUNTS_PER_G
    from edgeloc.formats.fakenect import RawTilt

    g = np.asarray(gravity_expected, dtype=np.float64)
    x, y, z = np.rint(g / np.linalg.norm(g) * COUNTS_PER_G).astype(int)
    return RawTilt(int(x), int(y), int(z), 0, 0)


def _record_sim(cfg: Any, directory: Path, frames: int) -> int:
    from edgeloc.formats.fakenect import RecordingWriter

    try:
        from edgeloc.core.depth import CameraModel
        from edgeloc.sim.scenario import Scenario, SimSettings
    except ImportError as exc:
        from edgeloc.errors import ConfigError

        raise ConfigError(f"--sim: the simulator camera is not available ({exc})") from exc
    params = cfg.sim if "sim" in cfg.section_names() else SimSettings()
    scenario = Scenario.from_params(params, camera_model=CameraModel.from_settings(cfg.camera))
    period = 1.0 / 30.0
    ticks = round(TICK_HZ * period)
    start = time.time()
    written = 0
    with RecordingWriter(directory) as writer:
        writer.add_tilt(_raw_tilt_up(cfg.kinect.gravity_expected), 0, start)  # lead-in
        for i in range(frames):
            scenario.advance(period)
            frame = scenario.camera_frame()
            if frame is None:  # a simulated camera dropout: the device sends nothing
                continue
            t = start + LEAD_IN_S + i * period
            writer.add_depth(frame.depth_raw, (i + 1) * ticks, t)
            writer.add_rgb(frame.rgb, (i + 1) * ticks + ticks // 100, t + 0.001)
            written += 1
        end = start + LEAD_IN_S + frames * period + TAIL_S
        writer.add_tilt(_raw_tilt_up(cfg.kinect.gravity_expected), frames * ticks, end)
    return written


def _record_live(cfg: Any, directory: Path, frames: int, timeout: float) -> int:
    from edgeloc.core.depth import CameraModel
    from edgeloc.drivers.kinect import Kinect
    from edgeloc.errors import DeviceError, DeviceTimeout
    from edgeloc.formats.fakenect import RecordingWriter

    # fakenect replays raw 11-bit depth only; conversion is not needed to record.
    settings = replace(cfg.kinect, depth_format="11bit", register=False, queue_frames=8)
    wall_minus_mono = time.time() - time.monotonic()
    written = 0
    last_tilt = None
    last_time, last_stamp = 0.0, 0
    camera = CameraModel.from_settings(cfg.camera)
    with Kinect(settings, camera=camera) as kinect, RecordingWriter(directory) as writer:
        deadline = time.monotonic() + timeout
        while written < frames:
            if time.monotonic() > deadline:
                raise DeviceTimeout(
                    kinect.device, f"only {written} of {frames} frames in {timeout} s"
                )
            try:
                got = kinect.poll()
            except DeviceError as exc:
                print(f"edgeloc record: {exc} (retrying)", file=sys.stderr)
                got = []
            for frame in got[: frames - written]:
                t = frame.received + wall_minus_mono
                tilt = _raw_tilt_of(frame)
                if tilt is not None and tilt != last_tilt:
                    # the first one leads in: a replaying reader then starts both streams
                    lead = LEAD_IN_S if written == 0 else 0.0
                    writer.add_tilt(tilt, frame.depth_timestamp, t - lead)
                    last_tilt = tilt
                writer.add_depth(frame.depth_raw, frame.depth_timestamp, t)
                writer.add_rgb(frame.rgb, frame.rgb_timestamp, t + 0.001)
                written += 1
                last_time, last_stamp = t, frame.depth_timestamp
            time.sleep(0.01)
        if last_tilt is not None:
            writer.add_tilt(last_tilt, last_stamp, last_time + TAIL_S)
    return written


def _raw_tilt_of(frame: Any) -> Any:
    """Back to device counts (what an ``a-`` record stores); None without a reading."""
    from edgeloc.drivers.kinect import COUNTS_PER_G, STANDARD_GRAVITY
    from edgeloc.formats.fakenect import RawTilt

    tilt = frame.tilt
    if tilt is None:
        return None
    counts = [round(a * COUNTS_PER_G / STANDARD_GRAVITY) for a in tilt.accel]
    return RawTilt(*counts, round(tilt.tilt_deg * 2), tilt.status)


def _record_run(args: argparse.Namespace) -> int:
    """The loop with ``[record]`` on for ``--seconds``: the robot's, or the simulated one."""
    from edgeloc.errors import ConfigError
    from edgeloc.runtime import config
    from edgeloc.runtime.logsetup import setup_logging

    if args.seconds is None or not args.seconds > 0:
        raise ConfigError("--seconds: record run needs a positive duration")
    if args.frames is not None:
        raise ConfigError("--frames: only for record kinect")
    overrides = {"record": {"enabled": True, "directory": str(args.directory)}}
    cfg = config.load(args.config, overrides=overrides)
    setup_logging(args.verbose, cfg.log.level, cfg.log.timestamps)
    status = _run_sim(cfg, args) if args.sim else _run_robot(cfg, args.seconds)
    for bag in status["bags"]:
        print(bag)
    counts = ", ".join(f"{k} {status[k]}" for k in ("messages", "dropped", "write_errors"))
    print(f"recorded {counts}", file=sys.stderr)
    if status["failure"]:
        print(f"edgeloc record: recording stopped: {status['failure']}", file=sys.stderr)
        return exitcodes.ERROR
    return exitcodes.OK


def _recorder_status(observers: Any) -> dict[str, Any]:
    from edgeloc.runtime.record.recorder import Recorder

    for observer in observers:
        if isinstance(observer, Recorder):
            return {**observer.status(), "bags": list(observer.counters.bags)}
    raise RuntimeError("the loop has no recorder")  # make_observers adds it with [record]


def _run_sim(cfg: Any, args: argparse.Namespace) -> dict[str, Any]:
    from edgeloc.evaluation.simjob import SimOptions, build

    run = build(cfg, SimOptions(world=args.world))
    observers = list(run.loop.observers)
    try:
        while run.scenario.now < args.seconds and not run.scenario.route_done:
            run.loop.tick()
            run.loop.rate.wait()
    finally:
        run.loop.close()  # the recorder writes what is queued and closes the bag
    return _recorder_status(observers)


def _run_robot(cfg: Any, seconds: float) -> dict[str, Any]:
    """The service's loop (:func:`~edgeloc.runtime.service.build_service`, as ``edgeloc
    run`` builds it) for ``seconds``; Ctrl-C stops it early, the bag closed all the same."""
    from edgeloc.clock import MonotonicClock
    from edgeloc.runtime.service import build_service

    clock = MonotonicClock()
    loop = build_service(cfg, clock)
    observers = list(loop.observers)
    end = clock.now() + seconds
    try:
        while clock.now() < end:
            loop.tick()
            loop.rate.wait()
    finally:
        loop.close()
    return _recorder_status(observers)
