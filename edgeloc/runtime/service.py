"""``edgeloc run``: the service on the robot, with real devices from the configuration.

:func:`run_service` loads the map and the last pose, opens the devices in the background, runs
the loop, tells systemd ``READY=1`` once every device is up (or after ``ready_timeout_s``,
degraded) and on SIGTERM/SIGINT stops and brakes the base, saves the pose and returns 0.
Start-up and shutdown in full: docs/runtime.md §Service.
"""

from __future__ import annotations

import logging
import math
import os
import signal
import threading
from pathlib import Path
from typing import Any

import numpy as np

from edgeloc.clock import Clock, MonotonicClock
from edgeloc.runtime.config import Config

log = logging.getLogger(__name__)


def state_directory(cfg: Config) -> Path:
    if cfg.state.directory:
        return Path(cfg.state.directory)
    return Path(os.environ.get("STATE_DIRECTORY", "state").split(":")[0])


def build_service(cfg: Config, clock: Clock, notifier: Any = None) -> Any:
    """Everything ``edgeloc run`` needs, assembled and not yet running."""
    from edgeloc.formats.map_files import load_map
    from edgeloc.runtime.devices import BaseControl, openers
    from edgeloc.runtime.factory import (
        make_localizer,
        make_observers,
        make_registry_screen,
        make_robot_fusion,
        make_vision,
        screened_vision,
    )
    from edgeloc.runtime.loop import Loop
    from edgeloc.runtime.outputs import ZenohSink, parse_target
    from edgeloc.runtime.pose_store import PoseStore
    from edgeloc.runtime.supervisor import Supervised
    from edgeloc.runtime.telemetry import PoseRequests

    _register_emulator_ports(cfg)
    grid = load_map(cfg.map.yaml)
    map_id = _map_identity(cfg.map.yaml)
    rng = np.random.default_rng(cfg.loop.seed)
    fusion, _ = make_robot_fusion(cfg, rng)
    stack = make_localizer(cfg, grid, rng, fusion)
    store = PoseStore(
        state_directory(cfg),
        map_id,
        min_interval_s=cfg.state.save_interval_s,
        min_move_m=cfg.state.save_min_move_m,
        min_turn_rad=math.radians(cfg.state.save_min_turn_deg),
        calibration=stack.saved_calibration,
    )
    _initial_belief(cfg, stack, store)

    def supervised(name: str, opener: Any) -> Supervised:
        return Supervised(
            name,
            opener,
            clock,
            stale_after_s=cfg.loop.device_stale_s,
            backoff_initial_s=cfg.loop.reconnect_initial_s,
            backoff_max_s=cfg.loop.reconnect_max_s,
        )

    devices = {n: supervised(n, o) for n, o in openers(cfg, clock).items()}
    lasers = [devices[n] for n in ("sick", "urg") if n in devices]
    camera = devices.get("camera")
    base = devices.get("base")
    sinks = [parse_target(t) for t in cfg.output.targets]
    requests = PoseRequests()
    if cfg.output.zenoh:
        key = f"{cfg.output.zenoh_key_prefix}/{cfg.output.robot_id}/pose"
        sinks.append(ZenohSink(key, connect=cfg.output.zenoh_connect))
    return Loop(
        clock,
        stack,
        cfg.loop,
        base=base,
        base_control=BaseControl(base) if base is not None else None,
        lasers=lasers,
        camera=camera,
        vision=screened_vision(make_vision(cfg), make_registry_screen(cfg), stack, clock.now, cfg)
        if camera is not None and fusion is not None
        else None,
        sinks=sinks,
        observers=make_observers(cfg, grid, requests),
        pose_requests=requests,
        notifier=notifier,
        store=store,
    )


EMULATOR_SCHEMES = ("lms200://", "urg04lx://", "rflex://")
EMULATOR_PROTOCOLS = "edgeloc.sim.emulators.protocols"  # pyserial URL handlers


def _register_emulator_ports(cfg: Config) -> None:
    """Ports such as ``lms200://`` reach the emulators; a robot with real ports does not
    import them (their import costs start-up time and memory)."""
    if any(
        section.enabled and section.port.startswith(EMULATOR_SCHEMES)
        for section in (cfg.sick, cfg.hokuyo, cfg.base)
    ):
        import serial

        # pyserial imports the handler package itself when such a URL is opened, so the
        # emulators load only on a machine configured to talk to them.
        if EMULATOR_PROTOCOLS not in serial.protocol_handler_packages:
            serial.protocol_handler_packages.append(EMULATOR_PROTOCOLS)


def _map_identity(yaml_path: str) -> str:
    from edgeloc.formats.map_files import parse_map_yaml
    from edgeloc.runtime.pose_store import files_sha256

    p = Path(yaml_path)
    meta = parse_map_yaml(p.read_text(encoding="utf-8"), str(p))
    image = Path(meta.image) if Path(meta.image).is_absolute() else p.parent / meta.image
    return files_sha256(p, image)


def _initial_belief(cfg: Config, stack: Any, store: Any) -> None:
    start = cfg.start
    if start.initial_pose:
        x, y, yaw = start.initial_pose
        sx, sy, syaw = start.initial_sigma
        cov = np.diag([sx**2, sy**2, math.radians(syaw) ** 2])
        stack.set_pose((x, y, math.radians(yaw)), cov)
        log.info("starting at the configured pose (%.2f, %.2f, %.0f°)", x, y, yaw)
        _restore_calibration(stack, store.load())
        return
    saved = store.load()
    _restore_calibration(stack, saved)
    if saved is not None:
        cov = saved.inflated(
            cfg.state.restore_sigma_xy, math.radians(cfg.state.restore_sigma_yaw_deg)
        )
        stack.set_pose((saved.x, saved.y, saved.yaw), cov)
        log.info(
            "restored the saved pose (%.2f, %.2f, %.0f°)", saved.x, saved.y, math.degrees(saved.yaw)
        )
        return
    log.info("no saved pose: global localization")
    stack.global_localization()


def _restore_calibration(stack: Any, saved: Any) -> None:
    """The odometry errors learnt before, whatever the start pose (they belong to the
    wheels, not to the pose)."""
    if saved is None or saved.calibration is None:
        return
    errors, sigma = saved.calibration
    stack.restore_calibration(errors, sigma)
    log.info(
        "restored the odometry calibration: scale %+.4f, turn %+.4f, drift %+.3f deg/m",
        errors.scale_error,
        errors.rotation_scale_error,
        errors.heading_drift,
    )


def run_service(
    cfg: Config, *, clock: Clock | None = None, stop: threading.Event | None = None
) -> int:
    from edgeloc.runtime.notify import Notifier

    clock = clock or MonotonicClock()
    stop = stop or threading.Event()
    notifier = Notifier()

    def on_signal(signum: int, _frame: Any) -> None:
        log.info("received %s: stopping", signal.Signals(signum).name)
        stop.set()

    previous = {s: signal.signal(s, on_signal) for s in (signal.SIGTERM, signal.SIGINT)}
    loop = build_service(cfg, clock, notifier)
    ready = False
    started = clock.now()
    try:
        while not stop.is_set():
            loop.tick()
            if not ready:
                missing = [n for n, d in loop.devices().items() if not d.up]
                if not missing or clock.now() - started >= cfg.start.ready_timeout_s:
                    ready = True
                    text = (
                        "running" if not missing else f"running degraded: {', '.join(missing)} down"
                    )
                    notifier.ready(text)
                    log.info("ready: %s", text)
            loop.rate.wait()
    finally:
        notifier.stopping()
        loop.close()
        notifier.close()
        for s, handler in previous.items():
            signal.signal(s, handler)
        log.info("stopped: base held, pose saved")
    return 0
