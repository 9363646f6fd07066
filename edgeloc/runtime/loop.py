"""The fixed-rate localization loop: one process, one thread, never blocking.

:meth:`Loop.tick` polls the supervised devices, feeds odometry and the newest scans to the
localizer, runs vision on the camera frames that arrived as long as the tick's budget allows
(camera work is dropped first, and counted), publishes pose, covariance, status, timings and
fault counters to every sink, holds the base on stale localization and pings the watchdog.
The clock is injected, so tests and ``edgeloc sim`` run it faster than real time.
The tick step by step: docs/runtime.md §Loop.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable, Iterator, Sequence
from contextlib import AbstractContextManager, contextmanager
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

from edgeloc.clock import Clock
from edgeloc.runtime.messages import FrameSample, OdomSample, ScanSample
from edgeloc.runtime.notify import Notifier
from edgeloc.runtime.outputs import Sink
from edgeloc.runtime.pose_store import PoseStore
from edgeloc.runtime.scheduler import FixedRate, StageTimer
from edgeloc.runtime.settings.runtime import LoopSettings
from edgeloc.runtime.supervisor import DeviceState, Supervised
from edgeloc.runtime.telemetry import Observer, Particles, PoseRequests, TickView, VisionEvent

log = logging.getLogger(__name__)

#: a code whose sheet has valid depth on less than this share counts as a depth hole
#: (measured in the default world: clean frames never go below 0.71, 60 % blanked
#: depth tiles never above 0.55)
DEPTH_HOLE_COVERAGE = 0.6
#: a tick's first camera frame must be expected to end within this share of the period
FINISH_SHARE = 0.9
#: a tick whose first frame is dropped for its expected cost lowers it by this factor
COST_DECAY = 0.8


def _no_particles() -> Particles:
    return np.zeros((0, 3)), np.zeros(0)


class Stack(Protocol):
    """The localization stack the loop drives (see :mod:`edgeloc.runtime.localizer`)."""

    def on_odometry(self, sample: OdomSample) -> None: ...

    def on_scans(self, t: float, scans: Sequence[ScanSample]) -> bool: ...

    def on_vision(self, t: float, result: Any) -> str | None: ...

    def pose(self) -> tuple[np.ndarray, np.ndarray]: ...

    def status(self) -> dict[str, Any]: ...


class Vision(Protocol):
    def process(
        self, rgb: Any, depth: Any = None, *, depth_registered: bool | None = None
    ) -> Any: ...


class Base(Protocol):
    """What the loop needs from the base besides polling: a way to stop it."""

    def hold(self, reason: str) -> None: ...

    def release(self) -> None: ...


@dataclass
class LoopCounters:
    ticks: int = 0
    overruns: int = 0
    camera_frames: int = 0
    camera_dropped: int = 0
    vision_errors: int = 0
    fixes: int = 0
    stale_ticks: int = 0
    holds: int = 0
    pose_resets: int = 0  # poses set from outside (RViz's 2D Pose Estimate, the live view)
    decisions: dict[str, int] = field(default_factory=dict)
    detections: int = 0  # codes decoded
    depth_holes: int = 0  # frames with a code whose depth is mostly missing (NaN / no data)
    depth_fallbacks: int = 0  # codes without usable depth (posed by PnP or rejected)
    pnp_fallbacks: int = 0  # codes posed from their corners alone
    rejections: dict[str, int] = field(default_factory=dict)  # reason -> codes rejected

    def count_vision(self, result: Any) -> None:
        """What a :class:`~edgeloc.core.vision.VisionResult` says about the frame."""
        self.detections += len(getattr(result, "detections", ()))
        self.pnp_fallbacks += int(getattr(result, "pnp_fallbacks", 0))
        self.depth_fallbacks += int(getattr(result, "depth_fallbacks", 0))
        coverage = getattr(result, "depth_coverage", ())
        self.depth_holes += any(c < DEPTH_HOLE_COVERAGE for c in coverage)
        for r in getattr(result, "rejections", ()):
            reason = str(r.reason)
            self.rejections[reason] = self.rejections.get(reason, 0) + 1


class Loop:
    def __init__(
        self,
        clock: Clock,
        stack: Stack,
        params: LoopSettings,
        *,
        base: Supervised | None = None,
        base_control: Base | None = None,
        lasers: Sequence[Supervised] = (),
        camera: Supervised | None = None,
        vision: Vision | None = None,
        sinks: Sequence[Sink] = (),
        observers: Sequence[Observer] = (),
        pose_requests: PoseRequests | None = None,
        notifier: Notifier | None = None,
        store: PoseStore | None = None,
        perf: Callable[[], float] = time.perf_counter,
        stage_hook: Callable[[str], None] | None = None,
    ) -> None:
        self.clock = clock
        self.stack = stack
        self.params = params
        self.base = base
        self.base_control = base_control
        self.lasers = list(lasers)
        self.camera = camera
        self.vision = vision
        self.sinks = list(sinks)
        self.observers = list(observers)
        self.pose_requests = pose_requests if pose_requests is not None else PoseRequests()
        self.notifier = notifier
        self.store = store
        self.timer = StageTimer(perf=perf)
        self.stage_hook = stage_hook  # called as each stage starts (fault injection: delays)
        self.perf = perf
        self.counters = LoopCounters()
        self.period = 1.0 / params.rate_hz
        self.rate = FixedRate(clock, self.period)
        self.started = clock.now()
        self.last_correction: float | None = None
        self.last_fix: Any = None
        self.last_decision: str | None = None
        self._held = False
        self._next_camera = -math.inf
        self._vision_cost = 0.0  # expected cost of the next frame (the last frame's)
        self._watchdog_due = -math.inf
        self._vision_events: list[VisionEvent] = []
        self.record: dict[str, Any] = {}

    # ------------------------------------------------------------------ one tick

    def _stage(self, name: str) -> AbstractContextManager[None]:
        if self.stage_hook is None:
            return self.timer.stage(name)
        return self._hooked_stage(name)

    @contextmanager
    def _hooked_stage(self, name: str) -> Iterator[None]:
        with self.timer.stage(name):
            if self.stage_hook is not None:
                self.stage_hook(name)
            yield

    def tick(self) -> dict[str, Any]:
        now = self.clock.now()
        started = self.perf()
        self.counters.ticks += 1
        self._apply_pose_request()
        with self._stage("devices"):
            odoms: list[OdomSample] = self.base.poll() if self.base else []
            scans: list[ScanSample] = []
            for laser in self.lasers:
                polled = laser.poll()
                if polled:
                    scans.append(polled[-1])  # newest only: older ones are already stale
            frames: list[FrameSample] = self.camera.poll() if self.camera else []
        with self._stage("amcl"):
            for sample in odoms:
                self.stack.on_odometry(sample)
            if scans:
                # Fresh even when AMCL skipped the update: it skips only while the robot
                # has not moved enough, and then the pose is still right.
                self.stack.on_scans(now, scans)
                self.last_correction = now
        self._camera_work(now, frames, started)
        pose, cov = self.stack.pose()
        status = self._status(now)
        self._safety(now, status)
        self.record = self._record(now, pose, cov, status)
        with self._stage("publish"):
            for sink in self.sinks:
                sink.publish(self.record)
            if self.observers:
                self._show(now, pose, cov, scans)
            if self.store is not None and status["localized"]:
                self.store.maybe_save((pose[0], pose[1], pose[2]), cov, now)
        if self.notifier is not None and self.notifier.enabled and now >= self._watchdog_due:
            self.notifier.watchdog()
            self.notifier.status(status["summary"])
            self._watchdog_due = now + (self.notifier.watchdog_interval or 1.0)
        return self.record

    def _camera_work(self, now: float, frames: list[FrameSample], started: float) -> None:
        if not frames or self.vision is None:
            return
        budget = self.params.camera_budget * self.period
        min_gap = 1.0 / self.params.camera_max_hz if self.params.camera_max_hz > 0 else math.inf
        processed = 0
        for frame in frames:
            # A frame starts only while the tick is within its camera budget, and only if,
            # by the expected cost of a frame (the last one's), it ends in time: a further
            # frame of the tick within the budget, the first within FINISH_SHARE of the
            # period (a slow vision stage must not push the tick past its period). When
            # the first frame is dropped for its cost, the expectation decays, so one slow
            # frame does not starve the camera for good.
            if frame.t < self._next_camera - 1e-9:
                self.counters.camera_dropped += 1
                continue
            elapsed = self.perf() - started
            end_by = budget if processed else max(budget, FINISH_SHARE * self.period)
            if elapsed > budget or elapsed + self._vision_cost > end_by:
                self.counters.camera_dropped += 1
                if not processed:
                    self._vision_cost *= COST_DECAY
                continue
            self._next_camera = frame.t + min_gap
            self.counters.camera_frames += 1
            processed += 1
            before = self.perf()
            with self._stage("vision"):
                try:
                    result = self.vision.process(
                        frame.rgb, frame.depth, depth_registered=frame.depth_registered
                    )
                except (ValueError, FloatingPointError) as exc:  # bad frame: skip, go on
                    self.counters.vision_errors += 1
                    log.warning("vision: frame at %.2f s skipped: %s", frame.t, exc)
                    continue
                finally:
                    self._vision_cost = self.perf() - before
            self.counters.count_vision(result)
            with self._stage("fusion"):
                decision = self.stack.on_vision(frame.t, result)
            if getattr(result, "fix", None) is not None:
                self.counters.fixes += 1
                self.last_fix = result.fix
            if self.observers:
                self._vision_events.append(VisionEvent(frame, result, decision))
            if decision:
                self.last_decision = decision
                self.counters.decisions[decision] = self.counters.decisions.get(decision, 0) + 1
                if decision not in ("reject", "ignore"):
                    self.last_correction = now

    def _apply_pose_request(self) -> None:
        """A pose asked for from outside (RViz, the live view) resets the filter as
        ``[start]`` does; the newest request wins."""
        request = self.pose_requests.take()
        if request is None:
            return
        self.stack.set_pose(request.pose, request.covariance)
        self.counters.pose_resets += 1
        log.info(
            "pose set by %s: (%.2f, %.2f, %.0f°)",
            request.source,
            request.pose[0],
            request.pose[1],
            math.degrees(request.pose[2]),
        )

    def _show(self, now: float, pose: np.ndarray, cov: np.ndarray, scans: list[ScanSample]) -> None:
        view = TickView(
            t=now,
            wall=time.time(),
            pose=pose,
            covariance=cov,
            odom=getattr(self.stack, "odom", None),
            scans=tuple(scans),
            vision=tuple(self._vision_events),
            record=self.record,
            particles=getattr(self.stack, "particles", _no_particles),
        )
        self._vision_events = []
        for observer in self.observers:
            observer.observe(view)

    # ------------------------------------------------------------------ status and safety

    def devices(self) -> dict[str, Supervised]:
        out = {d.name: d for d in self.lasers}
        if self.base is not None:
            out[self.base.name] = self.base
        if self.camera is not None:
            out[self.camera.name] = self.camera
        return out

    def _status(self, now: float) -> dict[str, Any]:
        devices = self.devices()
        # Each device's state, not its whole health: that is all a tick's record shows.
        states = {n: d.health.state for n, d in devices.items()}
        missing = sorted(n for n, state in states.items() if state is not DeviceState.UP)
        laser_up = any(states[d.name] is DeviceState.UP for d in self.lasers)
        # Until the first correction, the start (with its initial pose) counts as one, so a
        # loop that just started is not stale before its first scan could arrive.
        since = self.started if self.last_correction is None else self.last_correction
        fresh = now - since <= self.params.stale_pose_s
        # Without odometry AMCL cannot follow the robot: scans alone do not make it fresh.
        if self.base is not None and self.base.health.state in (
            DeviceState.STALE,
            DeviceState.DOWN,
        ):
            fresh = False
        stack = self.stack.status()
        lost = bool(stack.get("lost", False))
        if not fresh:
            summary = "stale: no laser or landmark correction"
        elif lost:
            summary = "lost: searching"
        elif missing:
            summary = "degraded: " + ", ".join(f"{n} {states[n].value}" for n in missing)
        else:
            summary = "ok"
        if fresh and not laser_up and self.lasers:
            summary += " (landmarks + odometry only)"
        return {
            "summary": summary,
            "localized": fresh and not lost,
            "fresh": fresh,
            "devices": {n: state.value for n, state in states.items()},
            "stack": stack,
            "health": {n: d.health.faults() for n, d in devices.items()},
        }

    def _safety(self, now: float, status: dict[str, Any]) -> None:
        if not status["fresh"]:
            self.counters.stale_ticks += 1
        if self.base_control is None:
            return
        if not status["fresh"] and not self._held:
            self._held = True
            self.counters.holds += 1
            log.warning("stopping the base: %s", status["summary"])
            self.base_control.hold(status["summary"])
        elif status["fresh"] and self._held:
            self._held = False
            log.info("localization fresh again: releasing the base")
            self.base_control.release()

    def _record(
        self, now: float, pose: np.ndarray, cov: np.ndarray, status: dict[str, Any]
    ) -> dict[str, Any]:
        fix = self.last_fix
        x, y, yaw = np.asarray(pose, dtype=float).tolist()
        return {
            "t": round(now, 4),
            "pose": [x, y, yaw],
            "cov": np.asarray(cov, dtype=float).round(8).tolist(),
            "status": status["summary"],
            "localized": status["localized"],
            "devices": status["devices"],
            "fix": None
            if fix is None
            else {"pose": [float(fix.x), float(fix.y), float(fix.yaw)], "codes": len(fix.payloads)},
            "decision": self.last_decision,
            "timing_ms": self.timer.last_ms(),
            "overruns": self.rate.overruns,
            "counters": self.counters_view(status["stack"]),
            "health": status["health"],
        }

    def counters_view(self, stack: dict[str, Any] | None = None) -> dict[str, Any]:
        """The fault counters an operator sees in every record (cumulative since start):
        the loop's own, and the stack's odometry jumps, laser fit (the last update's, and
        how many updates fitted poorly) and odometry calibration."""
        c = self.counters
        stack = self.stack.status() if stack is None else stack
        return {
            "overruns": self.rate.overruns,
            "missed_slots": self.rate.missed_slots,
            "camera_dropped": c.camera_dropped,
            "vision_errors": c.vision_errors,
            "detections": c.detections,
            "fixes": c.fixes,
            "depth_holes": c.depth_holes,
            "depth_fallbacks": c.depth_fallbacks,
            "pnp_fallbacks": c.pnp_fallbacks,
            "rejections": dict(c.rejections),
            "odometry_jumps": int(stack.get("odometry_jumps", 0)),
            "poor_fits": int(stack.get("poor_fits", 0)),
            "recoveries": int(stack.get("recoveries", 0)),
            "laser_fit": stack.get("laser_fit"),
            # the learnt odometry errors (edgeloc.core.odom_calibration)
            "odom_calibration": stack.get("odom_calibration"),
            "stale_ticks": c.stale_ticks,
            "holds": c.holds,
            "pose_resets": c.pose_resets,
            "pose_requests_refused": self.pose_requests.refused,
            # observers that report their own health under a key (the recorder: "record")
            **{
                key: o.status()
                for o in self.observers
                if (key := getattr(o, "status_key", None)) is not None
            },
        }

    # ------------------------------------------------------------------ running

    def run(self, should_stop: Callable[[], bool], max_ticks: int | None = None) -> None:
        """Tick at the fixed rate until ``should_stop()`` (checked every tick)."""
        n = 0
        while not should_stop() and (max_ticks is None or n < max_ticks):
            self.tick()
            n += 1
            missed = self.rate.wait()
            if missed:
                self.counters.overruns += 1
                log.debug("tick overran by %d slot(s); lag dropped", missed)

    def close(self) -> None:
        """Stop the base, save the pose, close every device and sink (idempotent)."""
        if self.base_control is not None:
            self.base_control.hold("shutting down")
        if self.store is not None and self.record.get("localized"):
            pose, cov = self.stack.pose()
            self.store.save((pose[0], pose[1], pose[2]), cov, self.clock.now())
        for device in self.devices().values():
            device.close()
        for sink in self.sinks:
            sink.close()
        self.sinks = []
        for observer in self.observers:
            observer.close()
        self.observers = []

    def summary(self) -> dict[str, Any]:
        """The run so far: the record's counters plus rates, decisions, stage timings and
        every device's full health (state, supervision and link counters)."""
        c = self.counters
        return {
            **self.counters_view(),
            "ticks": c.ticks,
            "overrun_rate": round(self.rate.overrun_rate, 4),
            "camera_frames": c.camera_frames,
            "decisions": dict(c.decisions),
            "stages": self.timer.summary(),
            "devices": {n: d.health.as_dict() for n, d in self.devices().items()},
        }
