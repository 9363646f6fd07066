"""In-process simulated devices: the :class:`~edgeloc.sim.scenario.Scenario` seen through
the same interfaces the loop uses for real drivers.

:class:`ScenarioClock` is the scenario's time (the loop's ``sleep_until`` steps the world);
:class:`SimBase`, :class:`SimLaser` and :class:`SimCamera` poll it like driver buffers and
offer ``link_counters()``. Rendering time is counted in ``render_s``, not in the loop's stages.
Notes: docs/simulator.md §In-process devices.
"""

from __future__ import annotations

import time
from collections import deque
from typing import TYPE_CHECKING

from edgeloc.runtime.messages import FrameSample, OdomSample, ScanSample, beam_layout, scan_sample

if TYPE_CHECKING:
    from edgeloc.sim.scenario import Scenario


class ScenarioClock:
    """The loop clock for a simulated run: ``sleep_until`` advances the world."""

    def __init__(self, scenario: Scenario, camera: SimCamera | None = None) -> None:
        self.scenario = scenario
        self.camera = camera
        self.sim_cpu_s = 0.0

    def now(self) -> float:
        return self.scenario.now

    def sleep_until(self, deadline: float) -> None:
        t0 = time.process_time()
        sc = self.scenario
        while sc.now + 1e-9 < deadline:
            step_to = deadline
            if self.camera is not None:
                step_to = min(step_to, self.camera.next_frame_time)
            sc.advance_to(step_to)
            if self.camera is not None and sc.now + 1e-9 >= self.camera.next_frame_time:
                self.frame_due(self.camera)
        self.sim_cpu_s += time.process_time() - t0

    def frame_due(self, camera: SimCamera) -> None:
        """A camera frame's moment has come: render it."""
        camera.capture()


class SimBase:
    """Odometry from the scenario; ``hold``/``release`` pause the simulated drive."""

    name = "base"

    def __init__(self, scenario: Scenario) -> None:
        self.scenario = scenario
        self._paused_follower = None
        self.held = False
        self.reports = 0

    def poll(self) -> list[OdomSample]:
        out = [OdomSample(r.stamp, r.pose) for r in self.scenario.poll_odometry()]
        self.reports += len(out)
        return out

    def link_counters(self) -> dict[str, int]:
        return {"odometry": self.reports}

    def hold(self, reason: str) -> None:
        if self.held:
            return
        self.held = True
        self._paused_follower = self.scenario.follower
        self.scenario.command_velocity(0.0, 0.0)  # decelerates within the base's limits

    def release(self) -> None:
        if not self.held:
            return
        self.held = False
        if self._paused_follower is not None:
            self.scenario.follower = self._paused_follower
        self._paused_follower = None

    def close(self) -> None:
        self.hold("closed")


class SimLaser:
    """One simulated laser: its scans as AMCL-ready :class:`RangeScan`s."""

    def __init__(self, scenario: Scenario, device: str) -> None:
        self.scenario = scenario
        self.name = device
        spec = scenario.lasers[device]
        self._layout = beam_layout(scenario.beam_angles(device))
        self._range_max = float(spec.range_max)
        x, y, yaw = (float(v) for v in scenario.mount_of(device))
        self._mount = (x, y, yaw)
        self._mean_beam_s = float(spec.beam_times.mean())  # the stamp is the first beam's
        self.scans = 0

    def poll(self) -> list[ScanSample]:
        out = [
            scan_sample(
                s.stamp + self._mean_beam_s,
                self.name,
                s.ranges,
                self._layout,
                self._range_max,
                self._mount,
            )
            for s in self.scenario.poll_scans(self.name)
        ]
        self.scans += len(out)
        return out

    def link_counters(self) -> dict[str, int]:
        return {"scans": self.scans}

    def close(self) -> None:
        pass


class SimCamera:
    """The upward Kinect: frames rendered at ``rate_hz`` as simulated time passes.

    ``render="landmarks"`` renders only when some code is fully in view (a code partly out
    of the image cannot be decoded, so skipping those frames changes no result and saves
    the simulator most of its rendering); ``"always"`` renders every frame (what
    ``edgeloc bench`` measures).
    """

    name = "camera"

    def __init__(
        self,
        scenario: Scenario,
        rate_hz: float = 30.0,
        render: str = "always",
        keep: int = 4,
    ) -> None:
        if render not in ("always", "landmarks"):
            raise ValueError(f"render must be 'always' or 'landmarks', not {render!r}")
        self.scenario = scenario
        self.period = 1.0 / rate_hz
        self.next_frame_time = scenario.now + self.period
        self.render = render
        self.queue: deque[FrameSample] = deque(maxlen=keep)  # a real driver drops too
        self.rendered = 0
        self.skipped = 0  # not rendered: no code in view, or the host was late (below)
        self.late = 0  # frame times that passed while the host could not keep up
        self.stalled = 0  # frame times with no frame from the camera (injected stall)
        self.dropped = 0  # frames pushed out of the full queue before the loop took them
        self.render_s = 0.0

    def capture(self) -> None:
        t = self.next_frame_time
        self.next_frame_time = t + self.period
        if self.render == "landmarks" and not self.scenario.landmarks_in_view():
            self.skipped += 1
            return
        t0 = time.process_time()
        frame = self.scenario.camera_frame()
        self.render_s += time.process_time() - t0
        if frame is None:  # injected camera dropout
            self.stalled += 1
            return
        self.rendered += 1
        self.dropped += len(self.queue) == self.queue.maxlen
        self.queue.append(FrameSample(t, frame.rgb, frame.depth_raw, False, truth=frame.info))

    def skip(self) -> None:
        """Let the next frame time pass without a frame (the host could not keep up)."""
        self.next_frame_time += self.period
        self.skipped += 1
        self.late += 1

    def poll(self) -> list[FrameSample]:
        out = list(self.queue)
        self.queue.clear()
        return out

    def link_counters(self) -> dict[str, int]:
        return {
            "frames": self.rendered,
            "stalled": self.stalled,
            "late": self.late,
            "dropped": self.dropped,
        }

    def close(self) -> None:
        self.queue.clear()
