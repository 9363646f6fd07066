"""ATRV-Jr driver against the rFLEX emulator: URL handler (simulated time) and a real PTY.

Most tests run driver and emulator on one simulated clock (the ``rflex://`` port gets the
same clock), so seconds of robot time cost milliseconds. The PTY tests use real time
over a real tty and are kept short.
"""

from __future__ import annotations

import itertools
import math
import time
from collections.abc import Callable, Iterator

import pytest
import serial
from hypothesis import given, settings
from hypothesis import strategies as st

from edgeloc.clock import SimClock
from edgeloc.drivers import rflex_codec as rflex
from edgeloc.drivers.atrv_base import AtrvBase, BaseSettings, BaseStatus, Odometry, SonarScan
from edgeloc.errors import DeviceTimeout, DeviceUnavailable, Disconnected
from edgeloc.sim.emulators import urlhandler
from edgeloc.sim.emulators.atrv_base import AtrvBaseEmulator, make_emulator, odometry_errors
from edgeloc.sim.emulators.base import FaultSpec


@pytest.fixture(autouse=True, scope="module")
def _handlers() -> None:
    urlhandler.register_url_handlers()


def open_base(url: str, clock: SimClock, **params: object) -> AtrvBase:
    def factory(u: str, **kw: object) -> serial.SerialBase:
        # the emulator behind the port runs on simulated time
        return serial.serial_for_url(u, clock=clock, **kw)

    return AtrvBase(BaseSettings(port=url, **params), clock=clock, serial_factory=factory)


def emulator(url: str) -> AtrvBaseEmulator:
    line = urlhandler.device(url)
    assert line is not None, url
    return line.emulator  # type: ignore[return-value]


def run(
    base: AtrvBase,
    clock: SimClock,
    seconds: float,
    command: tuple[float, float] | None = None,
    dt: float = 0.01,
) -> list[object]:
    """Poll (and command, if given) every ``dt`` for ``seconds`` of simulated time."""
    out: list[object] = []
    for _ in range(round(seconds / dt)):
        clock.advance(dt)
        if command is not None:
            base.set_velocity(*command)
        out += base.poll()
    return out


def odometry(messages: list[object]) -> list[Odometry]:
    return [m for m in messages if isinstance(m, Odometry)]


@pytest.fixture
def sim() -> Iterator[SimClock]:
    yield SimClock(1000.0)


# --------------------------------------------------------------------------- start-up


class RecordingPort:
    """A port that records what the driver writes and answers nothing."""

    def __init__(self, *args: object, **kwargs: object) -> None:
        self.written = bytearray()
        self.closed = False

    def write(self, data: bytes) -> int:
        self.written += data
        return len(data)

    def read(self, size: int = 1) -> bytes:
        return b""

    def close(self) -> None:
        self.closed = True


def test_start_up_and_shutdown_sequences_byte_for_byte(sim):
    ports: list[RecordingPort] = []

    def factory(*args: object, **kwargs: object) -> RecordingPort:
        ports.append(RecordingPort())
        return ports[0]

    base = AtrvBase(BaseSettings(port="/dev/fake"), clock=sim, serial_factory=factory)
    stop = rflex.encode_axis_velocity(0, 1, 90810, 30000, True) + rflex.encode_axis_velocity(
        1,
        0,
        int(math.radians(150) * 37000),
        35000,
        True,  # stops use the decelerations
    )
    startup = (
        rflex.encode_set_defaults()
        + rflex.encode_report_request(100_000, 3)
        + rflex.encode_status_request()
        + stop
        + rflex.encode_brake_set()  # the brake is released only when asked
    )
    assert bytes(ports[0].written) == startup
    ports[0].written.clear()
    base.close()
    assert bytes(ports[0].written) == stop + rflex.encode_brake_set() + (
        rflex.encode_report_request(0, 0)
    )
    assert ports[0].closed
    base.close()  # idempotent


def test_init_over_url_handler_and_brake_only_when_asked(sim):
    url = "rflex://init?noise=0"
    with open_base(url, sim) as base:
        run(base, sim, 0.3)
        em = emulator(url)
        assert (em.period_us, em.mask, em.brake) == (100_000, 3, True)
        assert base.brake is True and base.battery == pytest.approx(26.5)
        base.set_brake(False)
        run(base, sim, 1.1)
        assert em.brake is False and base.brake is False
    with open_base("rflex://init2", sim, release_brake=True) as base:
        run(base, sim, 0.05)
        assert emulator("rflex://init2").brake is False


def test_missing_port_is_device_unavailable():
    with pytest.raises(DeviceUnavailable, match="no such port"):
        AtrvBase(BaseSettings(port="/dev/does-not-exist-rflex"))


# --------------------------------------------------------------------------- odometry


def test_odometry_stream_at_the_report_rate(sim):
    with open_base("rflex://stream", sim) as base:
        msgs = run(base, sim, 2.0)
    odo = odometry(msgs)
    assert 19 <= len(odo) <= 21  # 10 Hz
    assert all((o.x, o.y, o.yaw, o.v, o.w) == (0, 0, 0, 0, 0) for o in odo)
    stamps = [o.stamp for o in odo]
    assert all(0.09 < b - a < 0.11 for a, b in itertools.pairwise(stamps))
    status = [m for m in msgs if isinstance(m, BaseStatus)]
    assert len(status) >= 2 and status[0].battery == pytest.approx(26.5)
    assert base.counters.checksum_errors == 0 and base.counters.dropped_bytes == 0


def test_commanded_motion_has_the_right_sign_and_scale(sim):
    url = "rflex://drive?noise=0"
    with open_base(url, sim, release_brake=True) as base:
        em = emulator(url)
        run(base, sim, 2.0, command=(0.5, 0.0))  # accelerates at 0.7 m/s², then 0.5 m/s
        odo = base.last_odometry
        assert em.true_pose[0] > 0.7 and odo.x > 0.7
        assert odo.x == pytest.approx(em.true_pose[0], abs=0.5 * 0.1 + 0.01)
        assert odo.v == pytest.approx(0.5, abs=1e-3) and abs(odo.y) < 1e-6
        run(base, sim, 2.0, command=(0.0, math.radians(45)))  # counter-clockwise on the spot
        odo = base.last_odometry
        assert odo.yaw == pytest.approx(em.true_pose[2], abs=math.radians(45) * 0.1 + 0.01)
        assert odo.yaw > math.radians(60) and odo.w > 0
        run(base, sim, 1.0, command=(-0.3, 0.0))  # backwards
        odo = base.last_odometry
        assert odo.v == pytest.approx(-0.3, abs=1e-3)
        run(base, sim, 0.5, command=(0.0, 0.0))
        odo = base.last_odometry
        assert math.hypot(odo.x - em.true_pose[0], odo.y - em.true_pose[1]) < 0.01
        assert em.velocity == (0.0, 0.0)


def test_true_scale_differs_from_configured_as_in_calibration(sim):
    # The robot really has 95000 ticks/m; the driver assumes 90810: odometry reads long.
    url = "rflex://calib?noise=0&distance_conversion=95000"
    with open_base(url, sim, release_brake=True) as base:
        run(base, sim, 0.3)  # odometry baseline before the robot moves
        run(base, sim, 3.0, command=(0.4, 0.0))
        run(base, sim, 1.0, command=(0.0, 0.0))
        ratio = base.last_odometry.travelled / emulator(url).true_pose[0]
    assert ratio == pytest.approx(95000 / 90810, rel=1e-3)


def test_counters_wrap_around_without_a_jump(sim):
    url = "rflex://wrap?noise=0&counters=wrap"
    with open_base(url, sim, release_brake=True) as base:
        odo = odometry(run(base, sim, 1.5, command=(0.3, 0.2)))
    assert odo[0].distance_counter > 0 > odo[-1].distance_counter  # crossed 2**31
    assert odo[0].bearing_counter > 0 > odo[-1].bearing_counter
    steps = [math.hypot(b.x - a.x, b.y - a.y) for a, b in itertools.pairwise(odo)]
    assert max(steps) < 0.05 and odo[-1].x > 0.2 and odo[-1].yaw > 0.1


def test_zero_translation_quirk(sim):
    url = "rflex://quirk?noise=0"
    with open_base(url, sim, release_brake=True) as base:
        em = emulator(url)
        run(base, sim, 1.0, command=(0.4, 0.0))
        run(base, sim, 1.0, command=(0.0, 0.0))  # the driver sends 1 tick/s: it stops
        assert abs(em.velocity[0]) < 1e-4
        run(base, sim, 1.0, command=(0.4, 0.0))
        # what naive drivers send: 0 on axis 0 is ignored and the robot keeps going
        base._send(rflex.encode_axis_velocity(0, 0, 90810, 30000, True))
        sim.advance(0.5)
        base.poll()
        assert em.velocity[0] == pytest.approx(0.4, abs=1e-3)


def test_sonar_ring_reports_ranges_to_the_walls(sim):
    url = "rflex://sonar?noise=0&pose=3,1.5,0"  # 1 m from the +x wall of the 8 x 5 m room
    with open_base(url, sim, sonar=True) as base:
        scans = [m for m in run(base, sim, 0.5) if isinstance(m, SonarScan)]
    assert len(scans) >= 4
    scan = scans[-1]
    assert len(scan.ids) == 26 and scan.ids[:5] == (0, 1, 2, 3, 4)
    front = scan.ranges[scan.ids.index(2 * 16 + 2)]  # bank 2, middle: straight ahead
    assert front == pytest.approx(4.0 - 3.0 - 0.3081, abs=1e-3)
    assert math.isnan(scan.ranges[scan.ids.index(2)])  # straight back: 6.65 m, no echo


# --------------------------------------------------------------------------- safety


def test_watchdog_stops_a_robot_whose_caller_stopped_commanding(sim):
    url = "rflex://watchdog?noise=0&failsafe=0"  # the controller's own failsafe is off
    with open_base(url, sim, release_brake=True, watchdog_timeout_s=0.3) as base:
        em = emulator(url)
        run(base, sim, 1.0, command=(0.5, 0.3))
        assert em.velocity[0] > 0.4
        run(base, sim, 0.25)  # the caller still polls but sends no command
        assert em.velocity[0] > 0.4
        run(base, sim, 1.5)
        assert em.velocity == (0.0, 0.0)
        assert base.counters.watchdog_stops == 1
        assert base.last_odometry.v == 0.0


def test_emulator_failsafe_stops_a_fully_stalled_caller(sim):
    url = "rflex://stall?noise=0&failsafe=0.5"
    with open_base(url, sim, release_brake=True) as base:
        em = emulator(url)
        run(base, sim, 1.0, command=(0.5, 0.0))
        sim.advance(2.0)  # nothing at all from the host: not even poll()
        base.poll()
        assert em.velocity == (0.0, 0.0) and em.failsafe_stops == 1


def test_close_and_exception_paths_stop_and_brake(sim):
    url = "rflex://close?noise=0"
    with (
        pytest.raises(RuntimeError, match="caller bug"),
        open_base(url, sim, release_brake=True) as base,
    ):
        em = emulator(url)
        run(base, sim, 1.0, command=(0.5, 0.0))
        assert em.brake is False and em.target[0] > 0
        raise RuntimeError("caller bug")
    assert em.brake is True and em.target == [0.0, 0.0]  # stopped (1 tick/s: the quirk)
    assert em.period_us == 0  # reports switched off
    with pytest.raises(Disconnected, match="closed"):
        base.poll()


def test_unexpected_error_inside_poll_stops_the_robot(sim, monkeypatch):
    url = "rflex://boom?noise=0"
    with open_base(url, sim, release_brake=True) as base:
        em = emulator(url)
        run(base, sim, 1.0, command=(0.5, 0.0))
        monkeypatch.setattr(base, "_ingest", lambda now: 1 / 0)
        with pytest.raises(ZeroDivisionError):
            base.poll()
        sim.advance(0.01)
        em.receive(b"", sim.now())
        assert em.brake is True and em.target[0] == 0.0


# --------------------------------------------------------------------------- faults


def test_garbled_line_keeps_odometry_and_counts_errors(sim):
    url = "rflex://garble?noise=0&garble=0.003&drop=0.001&seed=4"
    with open_base(url, sim, release_brake=True) as base:
        em = emulator(url)
        odo = odometry(run(base, sim, 5.0, command=(0.3, 0.0)))
        c = base.counters
        true_x = em.true_pose[0]
    assert len(odo) >= 35  # ~50 pairs, a few lost to garbling
    assert c.checksum_errors + c.frame_errors > 0 and c.dropped_bytes > 0
    # lost reports cost no distance: the counters are cumulative
    assert odo[-1].x == pytest.approx(true_x, abs=0.3 * 0.3)
    assert c.glitches == 0


def test_unplug_and_replug_reconnects_and_resumes(sim):
    url = "rflex://unplug?noise=0&unplug_after=10&replug_after=0.5"
    with open_base(url, sim, release_brake=True) as base:
        msgs = run(base, sim, 4.0, command=(0.2, 0.0))
        c = base.counters
        assert c.disconnects >= 1 and c.reconnects >= 1
        assert base.connected
        assert len(odometry(msgs)) >= 25
        # odometry kept going after the reconnect, and the brake was released again
        assert emulator(url).brake is False
        assert base.last_odometry.x > 0.3


def run_until(base: AtrvBase, clock: SimClock, done: Callable[[], bool], limit_s: float = 5.0,
              command: tuple[float, float] | None = None) -> list[object]:  # fmt: skip
    """Poll every 10 ms (commanding, if given) until ``done()`` or ``limit_s``."""
    out: list[object] = []
    for _ in range(round(limit_s / 0.01)):
        if done():
            break
        out += run(base, clock, 0.01, command=command)
    return out


def test_reconnect_integrates_the_motion_made_while_unplugged(sim):
    # The controller stays powered while the line is down and keeps counting: the first
    # report pair after the reconnect carries that motion, and the driver integrates it.
    url = "rflex://catchup?noise=0&failsafe=0&unplug_every=2&replug_after=0.8"
    with open_base(url, sim, release_brake=True) as base:
        em = emulator(url)
        msgs = run(base, sim, 4.0, command=(0.5, 0.0))
        assert base.counters.disconnects == 1 and base.counters.reconnects == 1
        odo = odometry(msgs)
        steps = [b.x - a.x for a, b in itertools.pairwise(odo)]
        # one report held the ~0.9 s away (0.45 m at 0.5 m/s), integrated, not dropped
        assert max(steps) > 0.4
        assert base.last_odometry.x == pytest.approx(em.true_pose[0], abs=0.06)
        assert base.counters.restarts == 0 and base.counters.glitches == 0


def test_a_controller_restarted_while_unplugged_is_a_new_baseline(sim):
    # Power-cycled while away, its counters restarted from home: that is no motion.
    url = "rflex://restart?noise=0&unplug_every=2&replug_after=0.5"
    with open_base(url, sim, release_brake=True) as base:
        em = emulator(url)
        run(base, sim, 1.0, command=(0.4, 0.0))
        run(base, sim, 0.8, command=(0.0, 0.0))
        parked = base.last_odometry.x
        assert parked > 0.2
        run_until(base, sim, lambda: base.counters.disconnects > 0)
        em.power_cycle(sim.now())  # the counters go back to home, its clock to zero
        after = odometry(run_until(base, sim, lambda: base.counters.odometry > 40, 3.0))
        assert base.counters.reconnects == 1 and base.counters.restarts == 1
        assert after and after[-1].distance_counter == 0  # the raw counter did restart
        assert after[-1].x == pytest.approx(parked, abs=1e-6)  # the pose did not
        assert base.counters.glitches == 0


def test_silent_base_times_out_without_hanging(sim):
    url = "rflex://silent?silent=1"
    with open_base(url, sim, report_timeout_s=0.5) as base:
        assert run(base, sim, 2.0) == []
        assert base.counters.timeouts >= 3
        assert isinstance(base.last_error, DeviceTimeout)


def test_read_timeout_is_a_clear_error_in_real_time():
    with AtrvBase(BaseSettings(port="rflex://silentreal?silent=1")) as base:
        start = time.monotonic()
        with pytest.raises(DeviceTimeout, match=r"no report within 0\.20 s"):
            base.read(0.2)
        assert time.monotonic() - start < 1.0


def test_raw_unstuffed_replies_decode_too(sim):
    url = "rflex://raw?noise=0&stuff=0&counters=wrap"
    with open_base(url, sim, release_brake=True) as base:
        odo = odometry(run(base, sim, 1.0, command=(0.3, 0.0)))
    assert len(odo) >= 9 and odo[-1].x > 0.1


# --------------------------------------------------------------------------- real PTY


def test_pty_odometry_motion_and_watchdog(pty_device: Callable[..., object]):
    em = make_emulator({"noise": "0", "failsafe": "0"})
    server = pty_device(em)
    params = BaseSettings(port=server.path, release_brake=True, watchdog_timeout_s=0.2)
    with AtrvBase(params) as base:
        first = base.read(1.0)
        assert isinstance(first, Odometry | BaseStatus)
        end = time.monotonic() + 0.8
        while time.monotonic() < end:
            base.set_velocity(0.4, 0.0)
            base.poll()
            time.sleep(0.02)
        assert base.last_odometry is not None and base.last_odometry.x > 0.05
        assert em.velocity[0] > 0.3
        end = time.monotonic() + 0.8  # stalled caller: polls, no commands
        while time.monotonic() < end:
            base.poll()
            time.sleep(0.02)
        assert em.velocity == (0.0, 0.0) and base.counters.watchdog_stops == 1
        assert base.counters.checksum_errors == 0
    assert em.brake is True


def test_pty_unplug_reconnects(pty_device: Callable[..., object]):
    em = make_emulator({"noise": "0"})
    server = pty_device(em, faults=FaultSpec(unplug_after_scans=3, replug_after_s=0.3), link=True)
    with AtrvBase(BaseSettings(port=server.port, report_timeout_s=0.5)) as base:
        end = time.monotonic() + 2.0
        while time.monotonic() < end and base.counters.reconnects == 0:
            base.poll()
            time.sleep(0.02)
        assert base.counters.disconnects >= 1 and base.counters.reconnects >= 1
        assert isinstance(base.read(1.0), Odometry | BaseStatus)


# --------------------------------------------------------------------------- emulator


def drive_emulator(em: AtrvBaseEmulator, v: float, seconds: float, dt: float = 0.05) -> None:
    """Host side of the wire in simulated time, without any serial port."""
    t = 0.0
    em.receive(rflex.encode_report_request() + rflex.encode_brake_release(), t)
    while t < seconds:
        t += dt
        em.receive(rflex.encode_axis_velocity(0, max(1, int(v * 90810)), 90810, 0, True), t)
        em.receive(rflex.encode_axis_velocity(1, 0, 100000, 0, True), t)
        em.transmit(t)


def test_emulator_error_model_is_seeded_and_realistic():
    def five_metres(seed: int) -> tuple[float, float]:
        em = AtrvBaseEmulator(noise_seed=seed, failsafe=0)
        drive_emulator(em, 0.5, 10.3)
        measured = em.distance / 90810, (em.bearing - rflex.HOME_BEARING) / 37000
        return measured[0] - em.true_pose[0], measured[1] - em.true_pose[2]

    a, b, c = five_metres(1), five_metres(1), five_metres(2)
    assert a == b and a != c
    # edgeloc.sim.odometry: 1.5 % long plus noise (and rarely a slip): several cm on 5 m;
    # the heading wanders by a degree or so
    assert 0.03 < a[0] < 0.25 and 0.03 < c[0] < 0.25
    assert abs(a[1]) < math.radians(6) and a[1] != 0
    exact = AtrvBaseEmulator(errors=odometry_errors(0.0))
    drive_emulator(exact, 0.5, 2.0)
    assert exact.bearing == rflex.HOME_BEARING
    assert exact.distance / 90810 == pytest.approx(exact.true_pose[0], abs=0.5 * 0.1 + 1e-6)


def test_emulator_options_are_checked():
    from edgeloc.errors import ConfigError

    with pytest.raises(ConfigError, match="known"):
        make_emulator({"speed": "3"})
    with pytest.raises(ConfigError, match="pose"):
        make_emulator({"pose": "1,2"})
    em = make_emulator({"pose": "1,2,90", "battery": "24", "baud": "57600"})
    assert em.baudrate == 57600 and em.true_pose[2] == pytest.approx(math.pi / 2)


def test_raw_host_commands_are_understood_too(sim):
    url = "rflex://rawcmd?noise=0"
    with open_base(url, sim, release_brake=True, stuff_commands=False) as base:
        run(base, sim, 1.0, command=(0.3, 0.5))
        v, w = emulator(url).velocity
    assert v == pytest.approx(0.3, abs=1e-3) and w == pytest.approx(0.5, abs=1e-3)


class ScriptedPort(RecordingPort):
    """Answers reads from a script of byte chunks."""

    def __init__(self, chunks: list[bytes]) -> None:
        super().__init__()
        self.chunks = list(chunks)

    def read(self, size: int = 1) -> bytes:
        return self.chunks.pop(0) if self.chunks else b""


@settings(max_examples=60, deadline=None)
@given(st.lists(st.binary(max_size=80), max_size=8))
def test_driver_survives_arbitrary_input(chunks):
    clock = SimClock(1000.0)
    good = rflex.encode_system_report(rflex.SystemReport(0, 5, 0, 0, 0, 1)) + (
        rflex.encode_system_report(rflex.SystemReport(1, 7, 0, 0, 0, 1))
    )
    # a bogus start marker in the garbage may hold bytes until its LENGTH or the longest
    # possible packet has arrived; the filler guarantees that
    port = ScriptedPort([*chunks, good, bytes(rflex.MAX_STUFFED_BODY + 8), good])
    base = AtrvBase(
        BaseSettings(port="/dev/fake"), clock=clock, serial_factory=lambda *a, **k: port
    )
    try:
        messages: list[object] = []
        for _ in range(len(chunks) + 5):
            clock.advance(0.01)
            messages += base.poll()
        # whatever came before, the stream resynchronises: the last pair is decoded
        assert any(isinstance(m, Odometry) for m in messages)
    finally:
        base.close()


def test_controller_power_cycle_is_recovered(sim):
    url = "rflex://power?noise=0"
    with open_base(url, sim, report_timeout_s=0.5) as base:
        run(base, sim, 0.5)
        emulator(url).power_cycle(sim.now())  # forgets the report request, brake back on
        after = run(base, sim, 1.5)
        assert base.counters.timeouts == 1  # noticed the silence, reopened, re-initialised
        assert len(odometry(after[-10:])) >= 5
        assert emulator(url).period_us == 100_000
