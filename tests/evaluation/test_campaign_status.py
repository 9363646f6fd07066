"""The campaign reads its evidence from the status record, and judges overloads honestly."""

import math
from dataclasses import replace

import pytest

from edgeloc.clock import SimClock
from edgeloc.evaluation import campaign, faults


def fault(spec):
    return faults.parse(spec).faults[0]


def observed(health=None, counters=None, states=()):
    obs = campaign.Observation(0.1, 0.0)
    obs.health = health or {}
    obs.counters = counters or {}
    obs.states = set(states)
    return obs


def test_link_faults_show_from_the_records_device_health():
    obs = observed(
        health={"sick": {"checksum_errors": 12, "dropped_bytes": 40, "frames": 90, "error": "x"}}
    )
    assert obs.link_counters("sick") == {"checksum_errors": 12, "dropped_bytes": 40, "frames": 90}
    text = campaign._evidence_of(fault("garble:sick=10%"), obs, {})
    assert text == "sick checksum_errors=12 dropped_bytes=40"
    assert campaign._evidence_of(fault("drop:urg=1%"), obs, {}) == ""  # urg shows nothing


def test_unplug_shows_state_and_disconnects():
    obs = observed(health={"urg": {"disconnects": 2, "reopens": 1}}, states=[("urg", "down")])
    assert campaign._evidence_of(fault("unplug:urg=every5s"), obs, {}) == (
        "urg state down, disconnects=2"
    )


def test_depth_and_odometry_faults_show_from_the_loop_counters():
    obs = observed(counters={"depth_holes": 30, "depth_fallbacks": 2, "pnp_fallbacks": 2})
    assert campaign._evidence_of(fault("nan_depth=0.6"), obs, {}) == (
        "depth_holes=30 depth_fallbacks=2 pnp_fallbacks=2"
    )
    assert campaign._evidence_of(fault("odom_jump@3"), obs, {}) == ""
    obs.counters["odometry_jumps"] = 1
    assert campaign._evidence_of(fault("odom_jump@3"), obs, {}) == "odometry_jumps=1"
    # the summary answers when no record was seen
    assert campaign._evidence_of(fault("odom_jump@3"), observed(), {"odometry_jumps": 2}) == (
        "odometry_jumps=2"
    )


def test_a_line_too_garbled_to_open_shows_state_and_failures():
    obs = observed(health={"sick": {"failures": 3, "error": "no reply"}}, states=[("sick", "down")])
    assert campaign._evidence_of(fault("garble:sick=10%"), obs, {}) == (
        "sick state down, failures=3"
    )


def test_a_kidnapping_shows_as_poor_laser_fits():
    obs = observed(counters={"poor_fits": 19})
    assert campaign._evidence_of(fault("kidnap@10"), obs, {}) == "status poor_fits=19"


def test_a_stalled_camera_without_a_state_change_shows_its_stalled_frames():
    obs = observed(health={"camera": {"stalled": 150}})
    assert campaign._evidence_of(fault("camera_stall=5s@3"), obs, {}) == "camera stalled=150"


def test_cpu_load_shows_stage_time_and_overruns():
    summary = {"stages": {"devices": {"max_ms": 121.0}}, "overruns": 320}
    text = campaign._evidence_of(fault("cpu:devices=120ms@8"), observed(), summary)
    assert text == "devices stage max 121 ms, overruns=320"


RESULT = campaign.CaseResult(
    "cpu:devices=120ms@8", "landmarks", False, True, "", 40.0, 60.0, 0.07, 0.05, 0.0, None,
    123.0, 320, 0.0, True, "devices stage max 121 ms, overruns=320", True,
)  # fmt: skip


def test_an_overload_by_construction_passes_when_reported_and_not_lagging():
    honest = replace(
        RESULT, overload=True, overran_ticks=320, overruns_reported=320, max_lag_ms=20.0
    )
    assert honest.paced and honest.ok
    assert not replace(honest, overruns_reported=100).paced  # overruns hidden
    assert not replace(honest, lag_bounded=False).paced  # lag piled up
    assert not replace(RESULT, overload=False).paced  # a normal case must never block
    row = campaign.table_rows([honest])[0]
    assert row[5] == "123 ms (overload: 320 overran, 320 reported, lag <= 20 ms)"
    assert honest.to_json()["paced"] is True


def test_a_charged_clock_moves_with_the_injected_delay():
    clock = SimClock()
    delay = faults.StageDelay([("devices", 0.12, 0.0)], sleep=lambda s: None)
    campaign._charge_the_clock(delay, clock)
    delay("devices")
    delay("amcl")
    assert abs(clock.now() - 0.12) < 1e-9


def test_runqueue_wait_is_a_clock():
    a = campaign.runqueue_wait_s()
    assert 0.0 <= a <= campaign.runqueue_wait_s()


def test_unplug_cases_run_long_enough_for_the_device_to_come_back():
    plan = faults.parse("unplug:sick=every20s/2s")
    assert campaign.case_duration(plan, 40.0, 20.0) == 20.0 + 2.0 + campaign.REPLUG_RECOVERY_S
    assert campaign.case_duration(faults.parse("garble:sick=1%"), 40.0, 20.0) == 20.0
    assert campaign.case_duration(faults.parse("kidnap@10"), 40.0, 20.0) == 40.0


def _kidnap_verdict(errors):
    """The campaign's verdict on a kidnap@10 case whose per-tick errors are ``errors``."""
    from edgeloc.evaluation.simjob import SimOptions

    plan = faults.parse("kidnap@10")
    context = campaign._Context(
        spec="kidnap@10",
        opts=SimOptions(),
        sim_s=30.0,
        summary={"poor_fits": 3},
        injection=faults.Injection(plan),
        end=10.0,
        bound_m=0.5,
        wall0=0.0,
    )
    obs = observed(counters={"poor_fits": 3})
    obs.errors = [(t, e, True) for t, e in errors]
    obs.max_error_m = max(e for _, e in errors)
    return campaign._result(context, obs, True, "")


def test_a_kidnap_is_judged_on_the_ticks_after_its_last_bad_one():
    # 12 m off from the kidnap at 10 s until 14 s, then within 5 cm: recovered after 4 s.
    ticks = [(0.1 * k, 0.05 if k < 100 or k > 140 else 12.0) for k in range(300)]
    result = _kidnap_verdict(ticks)
    assert result.recovery_s == pytest.approx(4.0)
    assert result.bounded and result.ok  # the last bad tick itself is not "after"
    # an excursion over the bound after the recovery fails it
    ticks[250] = (25.0, 0.8)
    late = _kidnap_verdict(ticks)
    assert late.recovery_s == pytest.approx(15.0) and late.bounded
    ticks[-1] = (29.9, 0.8)  # bad at the end: never recovered
    never = _kidnap_verdict(ticks)
    assert never.recovery_s == math.inf and not never.bounded and not never.ok
