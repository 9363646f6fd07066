"""Every fault shows in the STATUS RECORD: device link counters (summed over reopens), the
loop's vision counters and the odometry jumps the localizer refused."""

from dataclasses import dataclass, field
from types import SimpleNamespace

import numpy as np
import pytest

from edgeloc.clock import SimClock
from edgeloc.core.landmark_pose import Reject
from edgeloc.drivers.kinect import KinectCounters
from edgeloc.drivers.serial_link import LinkCounters
from edgeloc.errors import Disconnected
from edgeloc.runtime.devices import BaseAdapter, KinectAdapter, LaserAdapter
from edgeloc.runtime.loop import Loop, LoopCounters
from edgeloc.runtime.messages import OdomSample, ScanSample
from edgeloc.runtime.settings.runtime import LoopSettings
from edgeloc.runtime.supervisor import DeviceHealth, Supervised


class CountingDriver:
    """A serial driver stand-in: one scan per poll, its own LinkCounters."""

    def __init__(self, checksum_errors: int = 0) -> None:
        self.counters = LinkCounters(checksum_errors=checksum_errors, frames=0)
        self.broken = False
        self.closed = False

    def poll(self):
        if self.broken:
            raise Disconnected("fake /dev/ttyUSB0", "gone")
        self.counters.frames += 1
        self.counters.checksum_errors += 1
        angles = np.linspace(-0.5, 0.5, 3)
        return [SimpleNamespace(measured_at=1.0, ranges=[1.0, np.nan, 2.0], angles=angles)]

    def close(self):
        self.closed = True


def test_link_counters_are_summed_over_reopens():
    clock = SimClock()
    drivers: list[CountingDriver] = []

    def opener():
        drivers.append(CountingDriver())
        return LaserAdapter("sick", drivers[-1], (0.2, 0.0, 0.0), 8.0)

    dev = Supervised("sick", opener, clock, background=False, backoff_initial_s=0.1)
    for _ in range(3):
        dev.poll()
    assert dev.health.link["checksum_errors"] == 3 and dev.health.link["frames"] == 3
    drivers[0].broken = True
    dev.poll()  # fails: its counters are banked
    clock.advance(0.2)
    for _ in range(2):
        dev.poll()  # reopened: a fresh driver whose counters start at zero
    assert len(drivers) == 2
    assert dev.health.link["checksum_errors"] == 5 and dev.health.link["frames"] == 5
    d = dev.health.as_dict()
    assert d["link"]["checksum_errors"] == 5 and d["state"] == "up"
    compact = dev.health.faults()
    assert compact["failures"] == 1 and compact["reopens"] == 1 and compact["frames"] == 5
    assert "bytes_in" not in compact  # zeros are left out of the per-tick view
    dev.close()
    assert dev.health.link["checksum_errors"] == 5  # closing keeps the totals


def test_the_same_instance_reopened_is_not_counted_twice():
    clock = SimClock()

    class Sim:
        def __init__(self):
            self.n = 0
            self.broken = False

        def poll(self):
            if self.broken:
                self.broken = False
                raise Disconnected("sim", "hiccup")
            self.n += 1
            return [self.n]

        def link_counters(self):
            return {"frames": self.n}

        def close(self):
            pass

    sim = Sim()
    dev = Supervised("camera", lambda: sim, clock, background=False, backoff_initial_s=0.1)
    dev.poll()
    dev.poll()
    sim.broken = True
    dev.poll()
    clock.advance(0.2)
    dev.poll()
    assert sim.n == 3 and dev.health.link == {"frames": 3}


def test_adapters_expose_their_drivers_counters():
    base_driver = SimpleNamespace(counters=LinkCounters(timeouts=2))
    assert BaseAdapter(base_driver).link_counters()["timeouts"] == 2
    counters = KinectCounters(frames=9, dropped=1, unpaired=2, restarts=1, leaked_threads=0)
    kinect = KinectAdapter(SimpleNamespace(counters=counters)).link_counters()
    assert kinect == {"frames": 9, "dropped": 1, "unpaired": 2, "restarts": 1, "leaked_threads": 0}


def test_laser_adapter_builds_the_scan_from_the_beam_angles():
    adapter = LaserAdapter("urg", CountingDriver(), (-0.2, 0.0, np.pi), 4.0)
    (sample,) = adapter.poll()
    assert sample.device == "urg" and sample.t == 1.0
    assert sample.scan.angle_min == -0.5 and sample.scan.angle_increment == pytest.approx(0.5)
    assert sample.scan.range_max == 4.0 and sample.scan.mount == (-0.2, 0.0, np.pi)
    np.testing.assert_array_equal(sample.scan.ranges, [1.0, np.nan, 2.0])


# --------------------------------------------------------------------------- the record


@dataclass
class Obs:
    camera: object


@dataclass
class FakeResult:
    fix: object = None
    detections: tuple = ()
    observations: tuple = ()
    rejections: tuple = ()
    depth_coverage: tuple = ()

    @property
    def pnp_fallbacks(self):
        return sum(o.camera.method == "pnp" for o in self.observations)

    @property
    def depth_fallbacks(self):
        return self.pnp_fallbacks + sum(r.reason is Reject.NO_DEPTH for r in self.rejections)


def test_vision_counters_count_holes_fallbacks_and_rejections():
    c = LoopCounters()
    pnp = Obs(SimpleNamespace(method="pnp"))
    plane = Obs(SimpleNamespace(method="plane"))
    no_depth = SimpleNamespace(reason=Reject.NO_DEPTH)
    forged = SimpleNamespace(reason=Reject.PAYLOAD)
    c.count_vision(FakeResult(None, ("a", "b"), (pnp, plane), (), (0.3, 1.0)))
    c.count_vision(FakeResult(None, ("c", "d"), (), (no_depth, forged), (0.0,)))
    c.count_vision(FakeResult(None, ("e",), (plane,), (), (0.95,)))
    assert (c.detections, c.depth_holes, c.pnp_fallbacks, c.depth_fallbacks) == (5, 2, 1, 2)
    assert c.rejections == {"no-depth": 1, "payload": 1}


@dataclass
class Stack:
    jumps: int = 0
    seen: list = field(default_factory=list)

    def on_odometry(self, sample):
        self.seen.append(sample)

    def on_scans(self, t, scans):
        return True

    def on_vision(self, t, result):
        return None

    def pose(self):
        return np.zeros(3), np.eye(3) * 0.01

    def status(self):
        return {"lost": False, "odometry_jumps": self.jumps}


class Vision:
    def process(self, rgb, depth, depth_registered=None):
        return FakeResult(None, ("x",), (), (SimpleNamespace(reason=Reject.PAYLOAD),), (0.1,))


def test_status_record_and_summary_carry_every_counter():
    clock = SimClock()
    laser = CountingDriver()
    stack = Stack()

    def sup(name, device):
        return Supervised(name, lambda: device, clock, background=False)

    frames = SimpleNamespace(
        poll=lambda: [SimpleNamespace(t=clock.now(), rgb=None, depth=None, depth_registered=None)],
        close=lambda: None,
        link_counters=lambda: {"stalled": 4},
    )
    base = SimpleNamespace(poll=lambda: [OdomSample(clock.now(), np.zeros(3))], close=lambda: None)
    loop = Loop(
        clock,
        stack,
        LoopSettings(),
        base=sup("base", base),
        lasers=[sup("sick", LaserAdapter("sick", laser, (0.0, 0.0, 0.0), 8.0))],
        camera=sup("camera", frames),
        vision=Vision(),
    )
    loop.run(lambda: False, max_ticks=3)
    stack.jumps = 1
    record = loop.tick()
    assert record["devices"] == {"sick": "up", "base": "up", "camera": "up"}
    assert record["health"]["sick"]["checksum_errors"] == 4
    assert record["health"]["camera"] == {"stalled": 4}
    assert record["health"]["base"] == {}
    counters = record["counters"]
    assert counters["odometry_jumps"] == 1 and counters["depth_holes"] == 4
    assert counters["rejections"] == {"payload": 4} and counters["detections"] == 4
    summary = loop.summary()
    assert summary["odometry_jumps"] == 1 and summary["depth_holes"] == 4
    assert summary["devices"]["sick"]["link"]["checksum_errors"] == 4
    assert summary["devices"]["sick"]["state"] == "up"
    loop.close()


def test_device_health_defaults_report_no_faults():
    h = DeviceHealth("urg")
    assert h.faults() == {} and h.as_dict()["link"] == {}
    h.last_error = "urg: timeout"
    assert h.faults() == {"error": "urg: timeout"}


def test_scan_sample_is_one_helper_for_drivers_and_simulator():
    from edgeloc.runtime.messages import beam_layout, scan_sample

    layout = beam_layout(np.radians([-90.0, -89.5, -89.0]))
    s = scan_sample(2.5, "sick", [1.0, 2.0, 3.0], layout, 8.183, (0.3, 0.0, 0.0))
    assert isinstance(s, ScanSample) and s.t == 2.5
    assert s.scan.angle_min == pytest.approx(-np.pi / 2)
    assert s.scan.angle_increment == pytest.approx(np.radians(0.5))
    assert beam_layout([0.25]) == (0.25, 0.0)
