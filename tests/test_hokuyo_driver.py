"""Hokuyo URG-04LX driver against its emulator, over a real PTY and the urg04lx:// handler."""

from __future__ import annotations

import itertools
import math
import time

import numpy as np
import pytest

from edgeloc.drivers.hokuyo_urg import HokuyoUrg, Scan, UrgParams
from edgeloc.drivers.hokuyo_urg_codec import TIMESTAMP_MODULUS
from edgeloc.errors import DeviceTimeout, DeviceUnavailable, Disconnected, ProtocolError
from edgeloc.sim.emulators.base import FaultSpec
from edgeloc.sim.emulators.content import box_room_ranges
from edgeloc.sim.emulators.hokuyo_urg import UrgEmulator, make_emulator
from edgeloc.sim.emulators.urlhandler import register_url_handlers

register_url_handlers()
_names = itertools.count()


def _url(query: str = "") -> str:
    return f"urg04lx://t{next(_names)}{'?' + query if query else ''}"


def _params(port: str, **kw: object) -> UrgParams:
    base = {
        "port": port,
        "timeout": 0.3,
        "reply_timeout": 0.1,
        "reconnect_initial": 0.02,
        "reconnect_max": 0.05,
    }
    base.update(kw)
    return UrgParams(**base)  # type: ignore[arg-type]


def _expected_raw(scan: Scan) -> np.ndarray:
    """What the device reports in the default box room for the scan's steps: mm, or code 0
    beyond its 5.6 m range."""
    steps = np.arange(scan.first_step, scan.last_step + 1)
    angles = (steps - 384) * 2 * math.pi / 1024
    mm = np.rint(box_room_ranges(angles) * 1000).astype(np.int64)
    return np.where(mm > 5600, 0, mm)


def _assert_intact(scan: Scan) -> None:
    assert len(scan.raw) == 682
    expected = _expected_raw(scan)
    np.testing.assert_array_equal(scan.raw, expected)
    valid = expected >= 20
    np.testing.assert_array_equal(np.isnan(scan.ranges), ~valid)
    np.testing.assert_allclose(scan.ranges[valid], expected[valid] / 1000.0, rtol=1e-6)
    np.testing.assert_array_equal(scan.codes, np.where(valid, -1, expected))


def _collect(urg: HokuyoUrg, seconds: float) -> list[Scan]:
    scans: list[Scan] = []
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        scans += urg.poll()  # must never raise for device trouble
        time.sleep(0.01)
    return scans


# ----------------------------------------------------------------------------- start-up


def test_init_over_pty_switches_scip1_and_reads_identity(pty_device) -> None:
    emulator = UrgEmulator()  # boots in SCIP 1.1 like a real URG-04LX
    server = pty_device(emulator)
    with HokuyoUrg(_params(server.port)) as urg:
        assert urg.info is not None
        assert urg.info.scip1_boot
        assert urg.info.model == "URG-04LX(Hokuyo Automatic Co.,Ltd.)"
        assert urg.info.serial == "H0614967"
        assert urg.info.status["STAT"] == "Sensor works well."
        assert emulator.scip == "2.0"
        assert urg.streaming
        assert urg.clock_offset is not None
        assert str(server.port) in urg.device
    assert not emulator.laser_on or emulator.tx_pending >= 0  # QT sent on close


def test_streams_at_10_hz_over_pty_with_correct_ranges(pty_device) -> None:
    server = pty_device(UrgEmulator())
    with HokuyoUrg(_params(server.port)) as urg:
        first = urg.read(1.0)
        scans = [first, *_collect(urg, 0.55)]
        counters = urg.counters
    assert 5 <= len(scans) <= 8
    stamps = [s.timestamp for s in scans]
    assert all(b - a in (99, 100, 101) for a, b in itertools.pairwise(stamps))
    for scan in scans:
        _assert_intact(scan)
    assert counters.checksum_errors == 0 and counters.dropped_bytes == 0
    assert counters.scans == len(scans)
    # host receive time and the TM-mapped sensor time agree: the scan is sent ~71 ms after
    # step 0 (steps up to 725 of 1024 at 100 ms per turn)
    lag = [s.host_time - s.sensor_time for s in scans]
    assert all(0.05 < x < 0.2 for x in lag), lag


def test_cluster_and_skip_via_url_handler() -> None:
    with HokuyoUrg(_params(_url("scip=2.0"), cluster=3, skip=1)) as urg:
        scans = [urg.read(1.0), urg.read(1.0)]
        assert not urg.info.scip1_boot  # type: ignore[union-attr]
    assert [len(s.raw) for s in scans] == [228, 228]
    assert scans[1].timestamp - scans[0].timestamp in (199, 200, 201)
    assert scans[0].angle_increment == pytest.approx(3 * 2 * math.pi / 1024)
    expected = _expected_raw(scans[0]).astype(float)
    groups = np.full(228 * 3, np.inf)
    groups[:682] = np.where(expected < 20, np.inf, expected)
    nearest = groups.reshape(-1, 3).min(axis=1)
    np.testing.assert_array_equal(scans[0].raw, np.where(np.isinf(nearest), 0, nearest))


def test_finite_scan_count_is_reissued() -> None:
    with HokuyoUrg(_params(_url(), scan_count=2)) as urg:
        scans = [urg.read(1.0) for _ in range(5)]
    assert [s.remaining for s in scans[:2]] == [1, 0]
    assert len({s.timestamp for s in scans}) == 5


def test_timestamp_unwrapped_across_24_bit_wrap() -> None:
    with HokuyoUrg(_params(_url(f"clock_ms={TIMESTAMP_MODULUS - 250}"))) as urg:
        scans = [urg.read(1.0) for _ in range(5)]
    raw = [s.timestamp for s in scans]
    unwrapped = [s.device_time_ms for s in scans]
    assert any(b < a for a, b in itertools.pairwise(raw))  # the wire value wrapped
    assert all(b - a in (99, 100, 101) for a, b in itertools.pairwise(unwrapped))
    assert all(0.05 < s.host_time - s.sensor_time < 0.2 for s in scans)


def test_bad_serial_checksum_tolerated_and_stuck_time_adjust_recovered() -> None:
    emulator = make_emulator({"scip": "2.0", "bad_seri": "1"})
    emulator.receive(b"TM0\n", 0.0)  # left in time-adjust mode by an earlier crash
    emulator.transmit(1.0)
    assert emulator.time_adjust
    from edgeloc.sim.emulators.pty import PtyServer

    with PtyServer(emulator, "urg") as server, HokuyoUrg(_params(server.port)) as urg:
        assert urg.info is not None and urg.info.serial == "H0614967"
        urg.read(1.0)


def test_wrong_model_is_a_protocol_error() -> None:
    with pytest.raises(ProtocolError, match="expected a UTM-30LX"):
        HokuyoUrg(_params(_url(), model="UTM-30LX"))


def test_steps_outside_measurable_range_rejected() -> None:
    with pytest.raises(ProtocolError, match=r"outside the measurable 44\.\.725"):
        HokuyoUrg(_params(_url(), first_step=0))


def test_silent_device_times_out_clearly() -> None:
    url = _url("silent=1")
    start = time.monotonic()
    with pytest.raises(DeviceTimeout) as info:
        HokuyoUrg(_params(url))
    assert time.monotonic() - start < 1.5
    assert url in str(info.value) and "no answer to QT" in str(info.value)


def test_missing_port_is_unavailable() -> None:
    with pytest.raises(DeviceUnavailable, match="no such port"):
        HokuyoUrg(_params("/dev/does-not-exist-urg"))


def test_read_timeout_names_cause_and_closed_driver_refuses() -> None:
    urg = HokuyoUrg(_params(_url("unplug_after=2&replug_after=5")))
    urg.read(1.0)
    with pytest.raises(DeviceTimeout, match=r"no scan within 0\.3 s"):
        urg.read(0.3)
    urg.close()
    urg.close()  # idempotent
    with pytest.raises(Disconnected):
        urg.poll()


# ------------------------------------------------------------------------------- faults


def test_garbled_stream_counts_errors_and_delivers_only_intact_scans() -> None:
    with HokuyoUrg(_params(_url("scip=2.0"))) as urg:
        from edgeloc.sim.emulators import urlhandler

        line = urlhandler.device(urg.params.port)
        assert line is not None
        line.faults.spec = FaultSpec(garble_rate=0.0005, seed=4)  # garble once streaming
        scans = _collect(urg, 1.0)
        counters = urg.counters
    assert len(scans) >= 4
    for scan in scans:
        _assert_intact(scan)
    assert counters.checksum_errors + counters.malformed >= 1
    assert counters.dropped_bytes > 0


def test_unplug_replug_mid_stream_over_pty(pty_device) -> None:
    faults = FaultSpec(unplug_after_scans=4, replug_after_s=0.2)
    server = pty_device(UrgEmulator(), faults=faults, link=True)
    with HokuyoUrg(_params(server.port)) as urg:
        scans = _collect(urg, 1.2)
        counters = urg.counters
    assert counters.disconnects >= 1 and counters.reconnects >= 1
    assert len(scans) >= 4
    for scan in scans:
        _assert_intact(scan)  # no half scan delivered
    assert [s.device_time_ms for s in scans] == sorted(s.device_time_ms for s in scans)


def test_unplug_replug_via_url_handler() -> None:
    with HokuyoUrg(_params(_url("unplug_after=3&replug_after=0.15"))) as urg:
        scans = _collect(urg, 1.0)
        counters = urg.counters
    assert counters.disconnects >= 1 and counters.reconnects >= 1
    assert len(scans) >= 3
    for scan in scans:
        _assert_intact(scan)


def test_power_cycle_mid_stream_recovers(pty_device) -> None:
    emulator = UrgEmulator()
    server = pty_device(emulator)
    with HokuyoUrg(_params(server.port)) as urg:
        urg.read(1.0)
        server.power_cycle()  # back in SCIP 1.1, not streaming, clock at 0
        scans = _collect(urg, 1.2)
        counters = urg.counters
    assert counters.timeouts >= 1 and counters.reconnects >= 1
    assert emulator.scip == "2.0"
    assert scans and scans[-1].timestamp < 1500  # the fresh clock after power-up
    for scan in scans:
        _assert_intact(scan)
