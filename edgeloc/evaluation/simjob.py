"""``edgeloc sim``: the whole runtime against the simulated robot, driving its route.

:func:`build` assembles the robot's :class:`~edgeloc.runtime.loop.Loop` on the simulated
devices (or, with ``wire=True``, on the real drivers over their emulators); :func:`run_sim`
drives the route, steering by the estimate, and returns a :class:`SimReport` with the error at
every waypoint stop. Notes: docs/simulator.md §``edgeloc sim``.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from edgeloc.core.depth import CameraModel
from edgeloc.core.geometry import angle_diff
from edgeloc.runtime.config import Config

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class SimOptions:
    fusion: str | None = None  # None = [fusion] policy from config
    laps: int = 1
    changed: bool | None = None  # None = [sim] changed from config
    world: str | None = None
    seed: int | None = None
    speed: float | None = None  # x real time; None = as fast as possible
    camera: str = "landmarks"  # render "always" or only near "landmarks" (see SimCamera)
    camera_hz: float = 30.0
    max_time_s: float = 3600.0
    wire: bool = False
    wire_faults: dict[str, str] | None = None  # device -> emulator fault query (with wire)
    stage_hook: Callable[[str], None] | None = None  # Loop stage_hook (injected CPU load)
    vision_mode: str | None = None  # None = [vision] mode
    global_start: bool = False  # start with no pose instead of the true one


@dataclass(frozen=True)
class StopError:
    lap: int
    waypoint: int
    t: float
    true_pose: tuple[float, float, float]
    estimate: tuple[float, float, float]
    error_m: float
    yaw_error_deg: float


@dataclass
class SimReport:
    options: SimOptions
    stops: list[StopError] = field(default_factory=list)
    track: list[tuple[float, float, float, float, float, float, float]] = field(
        default_factory=list
    )  # t, true x/y/yaw, estimated x/y/yaw
    fixes: list[tuple[float, float, float, str]] = field(default_factory=list)
    finished: bool = False
    sim_time_s: float = 0.0
    wall_s: float = 0.0
    cpu_s: float = 0.0
    loop: dict[str, Any] = field(default_factory=dict)
    sim: dict[str, Any] = field(default_factory=dict)

    def error_stats(self) -> dict[str, float]:
        e = np.array([s.error_m for s in self.stops])
        if e.size == 0:
            return {"n": 0}
        return {
            "n": int(e.size),
            "mean_m": float(e.mean()),
            "sd_m": float(e.std(ddof=1)) if e.size > 1 else 0.0,
            "max_m": float(e.max()),
        }

    def to_json(self) -> dict[str, Any]:
        return {
            "options": {k: v for k, v in self.options.__dict__.items() if not callable(v)},
            "finished": self.finished,
            "sim_time_s": round(self.sim_time_s, 3),
            "wall_s": round(self.wall_s, 3),
            "cpu_s": round(self.cpu_s, 3),
            "errors": self.error_stats(),
            "stops": [s.__dict__ for s in self.stops],
            "fixes": len(self.fixes),
            "loop": self.loop,
            "sim": self.sim,
        }


def run_sim(
    cfg: Config,
    options: SimOptions,
    progress: Callable[[dict[str, Any]], None] | None = None,
    schedule: Callable[[Any], None] | None = None,
    world: Any = None,
) -> SimReport:
    """Drive the route once per lap with the full loop; returns the report.

    ``schedule(scenario)`` may inject events (kidnapping, dropouts, changes) before the run;
    ``world`` (a :class:`~edgeloc.sim.world.World`) replaces the configured one, e.g. with
    rogue codes added. The map is always that world without its changes.
    """
    run = build(cfg, options, world)
    if schedule is not None:
        schedule(run.scenario)
    report = SimReport(options)
    wall0, cpu0 = time.monotonic(), time.process_time()
    seen_stops = 0
    last_track = -math.inf
    sc = run.scenario
    try:
        while sc.now < options.max_time_s:
            record = run.loop.tick()
            est = record["pose"]
            if sc.now - last_track >= 0.5:
                true = sc.true_pose
                report.track.append((sc.now, *map(float, true), *est))
                last_track = sc.now
            fix = run.loop.last_fix
            if fix is not None and (not report.fixes or report.fixes[-1][0] != id(fix)):
                report.fixes.append((id(fix), fix.x, fix.y, record["decision"] or ""))
            while seen_stops < len(sc.stops):
                stop = sc.stops[seen_stops]
                seen_stops += 1
                report.stops.append(_stop_error(stop, est))
                if progress is not None:
                    progress(_progress(report, run, record))
            if sc.route_done:
                report.finished = True
                break
            run.loop.rate.wait()
            if options.speed:
                _pace(sc.now, wall0, options.speed)
    finally:
        report.sim_time_s = sc.now
        report.wall_s = time.monotonic() - wall0
        report.cpu_s = time.process_time() - cpu0
        report.loop = run.loop.summary()
        report.sim = {
            "sim_cpu_s": round(run.clock.sim_cpu_s, 3),
            "render_cpu_s": round(run.camera.render_s, 3) if run.camera else 0.0,
            "frames_rendered": run.camera.rendered if run.camera else 0,
            "wheel_slips": sc.wheel_slips,
        }
        run.loop.close()
    report.fixes = [(f[1], f[2], 0.0, f[3]) for f in report.fixes]
    return report


def _pace(sim_now: float, wall0: float, speed: float) -> None:
    ahead = sim_now / speed - (time.monotonic() - wall0)
    if ahead > 0:
        time.sleep(ahead)


def _stop_error(stop: Any, est: list[float]) -> StopError:
    true = np.asarray(stop.true_pose, dtype=float)
    err = math.hypot(est[0] - true[0], est[1] - true[1])
    yaw = math.degrees(float(angle_diff(est[2], true[2])))
    return StopError(
        int(stop.lap),
        int(stop.waypoint),
        round(float(stop.time), 3),
        (float(true[0]), float(true[1]), float(true[2])),
        (float(est[0]), float(est[1]), float(est[2])),
        round(err, 4),
        round(yaw, 3),
    )


def _progress(report: SimReport, run: Any, record: dict[str, Any]) -> dict[str, Any]:
    last = report.stops[-1]
    return {
        "waypoint": last.waypoint,
        "lap": last.lap,
        "error_m": last.error_m,
        "mean_m": report.error_stats().get("mean_m", 0.0),
        "fixes": run.loop.counters.fixes,
        "status": record["status"],
        "sim_t": run.scenario.now,
        "cpu_s": time.process_time(),
    }


@dataclass
class SimRun:
    scenario: Any
    clock: Any
    loop: Any
    stack: Any
    camera: Any


def build(cfg: Config, options: SimOptions, world: Any = None) -> SimRun:
    """Assemble scenario, devices, localizer, vision and loop from config + options."""
    from edgeloc.core.map import OccupancyMap
    from edgeloc.evaluation.sim_devices import ScenarioClock, SimBase, SimCamera, SimLaser
    from edgeloc.runtime.factory import (
        make_fusion,
        make_localizer,
        make_observers,
        make_registry_screen,
        make_vision,
        screened_vision,
        site_key,
    )
    from edgeloc.runtime.loop import Loop
    from edgeloc.runtime.settings.runtime import LoopSettings
    from edgeloc.runtime.supervisor import Supervised
    from edgeloc.runtime.telemetry import PoseRequests
    from edgeloc.sim.floorplan import rasterize
    from edgeloc.sim.scenario import Scenario, SimSettings, default_lasers

    sim_params: SimSettings = cfg.get(SimSettings)
    overrides = {
        k: v
        for k, v in (("world", options.world), ("changed", options.changed), ("seed", options.seed))
        if v is not None
    }
    sim_params = replace(sim_params, **overrides)
    common = {
        "mounts": sensor_mounts(cfg),
        "base": cfg.sim_base,
        "odometry": cfg.sim_odometry,
        "camera_model": sim_camera_model(cfg),
        "laps": options.laps,
    }
    if world is None:
        scenario = Scenario.from_params(sim_params, site_key=site_key(cfg), **common)
    else:
        scenario = Scenario(
            world,
            seed=sim_params.seed,
            lasers=default_lasers(sim_params),
            step=sim_params.step_s,
            **common,
        )
    grid = rasterize(scenario.map_world)
    occupancy = OccupancyMap(grid.cells, grid.resolution, grid.origin)
    loop_params: LoopSettings = cfg.get(LoopSettings)
    rng = np.random.default_rng([loop_params.seed, sim_params.seed])
    fusion = make_fusion(cfg, options.fusion, rng)
    stack = make_localizer(cfg, occupancy, rng, fusion)
    if options.global_start:
        stack.global_localization()  # a robot with no saved pose
    else:
        stack.set_pose(scenario.true_pose)  # the operator's initial pose, as in the paper
    scenario.follow_route(options.laps, steer_by=lambda: stack.pose()[0])
    camera = SimCamera(scenario, options.camera_hz, options.camera) if fusion is not None else None
    base = SimBase(scenario)
    if options.wire:
        from edgeloc.evaluation import wire

        epoch = time.monotonic() - scenario.now
        wire.install_emulators(scenario, epoch, options.wire_faults)
        clock: Any = wire.WireClock(scenario, camera, epoch)
        drivers = wire.openers(cfg, clock)
        order = ("base", "sick", "urg")  # odometry first, then the slow SICK baud scan
        devices = {name: (name, drivers[name]) for name in order}
    else:
        clock = ScenarioClock(scenario, camera)
        devices = {"base": ("base", lambda: base)}
        devices |= {n: (n, lambda n=n: SimLaser(scenario, n)) for n in scenario.lasers}

    def sup(
        name: str, opener: Any, stale_after_s: float = loop_params.device_stale_s
    ) -> Supervised:
        # Real drivers reopen on a worker thread (a SICK baud scan takes seconds), as in
        # the service; in-process simulated devices open inline, deterministically.
        wired = options.wire and name != "camera"
        return Supervised(name, opener, clock, stale_after_s=stale_after_s, background=wired)

    lasers = [sup(*devices[n]) for n in devices if n != "base"]
    requests = PoseRequests()
    vision = make_vision(cfg, options.vision_mode) if camera is not None else None
    # The simulator's worlds have their own codes: only a registry named in the config
    # (not the robot's default file) screens them.
    screen = make_registry_screen(cfg, default=None) if vision is not None else None
    loop = Loop(
        clock,
        stack,
        loop_params,
        base=sup(*devices["base"]),
        base_control=base,
        lasers=lasers,
        # Rendering only near landmarks leaves gaps that a real camera would not have.
        camera=None
        if camera is None
        else sup(
            "camera",
            lambda: camera,
            math.inf if options.camera == "landmarks" else loop_params.device_stale_s,
        ),
        vision=screened_vision(vision, screen, stack, clock.now, cfg),
        observers=make_observers(cfg, occupancy, requests),
        pose_requests=requests,
        stage_hook=options.stage_hook,
    )
    if options.wire:
        # Open the slow devices (the SICK's baud scan) before the base, whose odometry
        # reports would otherwise go unread meanwhile; the robot waits until all are up.
        base.hold("opening devices")
        # Until odometry and one laser flow (a faulty device may take long, or never).
        deadline = time.monotonic() + 15.0
        while time.monotonic() < deadline:
            for device in (*lasers, loop.base):
                device.poll()
            if loop.base.health.messages and any(d.health.messages for d in lasers):
                break
            time.sleep(0.02)
        base.release()
    return SimRun(scenario, clock, loop, stack, camera)


def sensor_mounts(cfg: Config) -> Any:
    """The simulator's sensor mounts from ``[robot]``."""
    from edgeloc.runtime.settings.robot import RobotSettings
    from edgeloc.sim.robot import SensorMounts

    r: RobotSettings = cfg.get(RobotSettings)
    return SensorMounts.from_degrees(
        r.front_laser_pose, r.rear_laser_pose, r.camera_xyz, r.camera_rpy
    )


def sim_camera_model(cfg: Config) -> CameraModel:
    """The simulator's camera model from ``[camera]`` (the one the driver and vision use)."""
    from edgeloc.runtime.settings.robot import CameraSettings

    return CameraModel.from_settings(cfg.get(CameraSettings))
