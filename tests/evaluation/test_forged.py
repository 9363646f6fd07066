"""Forged and bad landmarks against the whole runtime: the fast subset of ``edgeloc forged``.

A small room with two genuine codes; rogue codes hang over the second stop, 1.4 m from
genuine code B. Every run drives the whole loop (AMCL, vision, gated fusion) with the
same seed as the baseline without the rogue code (camera at 15 Hz to keep it quick).
"""

import math
import tomllib
from dataclasses import replace

import numpy as np
import pytest
import zxingcpp

from edgeloc.core import qr
from edgeloc.core.depth import CameraModel
from edgeloc.core.landmark import encode_payload, encode_signed_payload
from edgeloc.core.landmark_pose import Reject
from edgeloc.core.vision import VisionPipeline, VisionSettings
from edgeloc.evaluation import forged
from edgeloc.evaluation.simjob import sim_camera_model
from edgeloc.runtime.config import Layer, defaults, merge
from edgeloc.runtime.factory import T_base_camera, make_vision
from edgeloc.runtime.settings.robot import CameraSettings
from edgeloc.sim.scenario import Scenario
from edgeloc.sim.world import Landmark, parse_world

WORLD = """
[world]
name = "forged"
bounds = [-4.5, -2.5, 4.5, 2.5]

[[walls]]
points = [[-4.0, -2.0], [4.0, -2.0], [4.0, 2.0], [-4.0, 2.0], [-4.0, -2.0]]
thickness = 0.1

[[boxes]]
name = "shelf"
center = [0.5, 1.6]
size = [1.2, 0.5]

[[ceilings]]
name = "room"
polygon = [[-4, -2], [4, -2], [4, 2], [-4, 2]]
height = 2.5

[[landmarks]]
name = "A"
pose = [2.0, 0.0, 0.0]

[[landmarks]]
name = "B"
pose = [-2.5, -0.3, 90.0]

[route]
start = [0.0, 0.0, 0.0]
dwell_s = 1.5

[[route.waypoints]]
at = [2.0, 0.0]

[[route.waypoints]]
at = [-1.2, 0.6]

[[route.waypoints]]
at = [-2.5, -0.5]
"""

# rogue codes over stop 1; kidnapped after stop 0 (under A) to 0.67 m from B, 3.9 m away
SITE = forged.Site(rogue_xy=(-1.2, 0.6), genuine=1, kidnap_after_stop=0, kidnap_offset=(0.6, 0.3))
SEED = 3
HZ = 15.0
KEY = b"test-site-key-0123456789"


def steady():
    """The defaults with ``[loop] camera_budget = 1.0``. The loop drops camera work by
    measured time, so on a busy host two runs of one case could process different frames;
    the comparisons here (the registry run's decisions equal to the baseline's) need the
    same ones. (One failed in CI on a slow host with the defaults.)"""
    return merge([Layer("test", {"loop": {"camera_budget": 1.0}})])


@pytest.fixture(scope="module")
def world():
    return parse_world(tomllib.loads(WORLD))


@pytest.fixture(scope="module")
def baseline(world):
    return forged.run_case(steady(), forged.Setup(world), seed=SEED, camera_hz=HZ)


def case(name: str) -> forged.Case:
    return next(c for c in forged.CASES if c.name == name)


def run(name, world, baseline, *, candidate=False, cfg=None) -> forged.Row:
    c = case(name)
    setup = c.make(world, SITE, lambda k: baseline.stop_times[k])
    trace = run_trace(c, setup, baseline, candidate=candidate, cfg=cfg)
    return forged.judge(c, SEED, trace, baseline, setup)


def run_trace(c, setup, baseline, *, candidate=False, cfg=None) -> forged.Trace:
    return forged.run_case(
        cfg or steady(),
        setup,
        seed=SEED,
        camera_hz=HZ,
        max_time_s=float(baseline.t[-1]) + 10.0,
        candidate=candidate,
    )


# --------------------------------------------------------------------------- printing


def frame_under(world, grids, xy=(-1.15, 0.55), yaw=0.3):
    sc = Scenario(world, seed=1, autopilot=False, start=(*xy, yaw))
    renderer = forged.printing_renderer(sc.ceiling_scene(), sim_camera_model(defaults()), 2, grids)
    return renderer.render(sc.T_map_camera())


def test_printing_renderer_prints_any_text_mirror_images_and_signed_codes(world):
    for name, text in (("URL", "https://example.com/x"), ("16 digits", "5010502050260000")):
        setup = case(name).make(world, SITE, lambda k: 0.0)
        f = frame_under(setup.world, setup.grids)
        found = zxingcpp.read_barcodes(f.rgb, formats=zxingcpp.BarcodeFormat.QRCode)
        assert [r.text for r in found] == [text]
        assert [c.payload for c in f.info.codes if c.fully_in_view] == [text]
    setup = case("mirrored").make(world, SITE, lambda k: 0.0)
    grey = np.asarray(frame_under(setup.world, setup.grids).rgb.mean(axis=2), np.uint8)
    dets = qr.detect(grey)
    assert len(dets) == 1 and dets[0].mirrored
    signed = encode_signed_payload(-1.2, 0.6, 2.5, 0, 0, 0, KEY)
    lm = Landmark("s", (-1.2, 0.6, 0.0), (0, 0, 0), 2.5, 0.21, signed)
    w = replace(world, landmarks=(lm,))
    f = frame_under(w, {0: forged.printed_modules(signed)})
    found = zxingcpp.read_barcodes(f.rgb, formats=zxingcpp.BarcodeFormat.QRCode)
    assert [r.text for r in found] == [signed]


# --------------------------------------------------------------------------- matrix subset


def test_baseline_is_localized_all_the_way(baseline):
    assert len(baseline.stop_times) == 3
    assert baseline.error_m.max() < 0.10
    assert baseline.decisions.get("reset", 0) == 0


def test_malformed_code_is_rejected_by_vision_and_moves_nothing(world, baseline):
    row = run("16 digits", world, baseline)
    assert row.seen_s > 2.0  # the robot stood under it
    assert row.vision_rejections.get(str(Reject.PAYLOAD), 0) > 10
    assert row.code_used == 0 and row.decisions == {}
    assert row.deviation_m <= forged.NOISE_M and row.recovered and row.passed


def test_true_kidnapping_next_to_a_genuine_code_recovers(world, baseline):
    row = run("kidnapped", world, baseline)
    assert row.max_error_m > 3.0 or row.recovery_s is not None
    assert row.recovered and row.recovery_after_fix_s <= forged.KIDNAP_RECOVERY_S
    assert row.decisions.get("reset", 0) >= 1
    assert row.passed


def test_rogue_code_30_cm_off_does_not_move_the_estimate_under_gated(world, baseline):
    row = run("off by 30 cm", world, baseline)
    assert row.deviation_m <= forged.NOISE_M, row


@pytest.mark.parametrize("name", ["off by 30 cm", "moved 0.5 m"])
def test_laser_veto_candidate_keeps_rogue_and_moved_codes_out(world, baseline, name):
    row = run(name, world, baseline, candidate=True)
    assert row.seen_s > 2.0
    assert row.decisions.get("reject", 0) > 10 and row.decisions.get("reset", 0) == 0
    assert row.deviation_m <= forged.NOISE_M and row.deviation_deg <= forged.NOISE_DEG
    assert row.passed


# --------------------------------------------------------------------------- signed site


def key_config(tmp_path, **landmarks):
    path = tmp_path / "site.key"
    path.write_bytes(KEY)
    path.chmod(0o600)
    return merge([Layer("test", {"landmarks": {"site_key_file": str(path), **landmarks}})])


def two_code_frame(world):
    """A signed code and an old unsigned (v1) one, both genuine, both over the robot."""
    signed = encode_signed_payload(-1.2, 0.6, 2.5, 0, 0, 0, KEY)
    v1 = encode_payload(-0.8, 0.3, 2.5, 0, 0, 0)
    marks = (
        Landmark("signed", (-1.2, 0.6, 0.0), (0, 0, 0), 2.5, 0.21, signed),
        Landmark("v1", (-0.8, 0.3, 0.0), (0, 0, 0), 2.5, 0.21, v1),
    )
    w = replace(world, landmarks=marks)
    f = frame_under(w, {0: forged.printed_modules(signed)}, xy=(-1.0, 0.45), yaw=0.0)
    return f, signed, v1


def test_signed_code_is_accepted_with_the_site_key_and_refused_without(world, tmp_path):
    f, signed, _ = two_code_frame(world)
    res = make_vision(key_config(tmp_path)).process(f.rgb, f.depth_raw)
    assert signed in {o.detection.payload for o in res.observations}
    fix = res.fix
    assert fix is not None and math.hypot(fix.pose[0] + 1.0, fix.pose[1] - 0.45) < 0.1
    res = make_vision(defaults()).process(f.rgb, f.depth_raw)  # no key configured
    assert (signed, Reject.PAYLOAD) in {(r.payload, r.reason) for r in res.rejections}


def test_pipeline_requiring_signed_codes_refuses_v1_codes(world, tmp_path):
    f, signed, v1 = two_code_frame(world)
    cfg = defaults()
    camera = CameraModel.from_settings(cfg.get(CameraSettings))
    pipe = VisionPipeline(
        VisionSettings(), camera, T_base_camera(cfg), site_key=KEY, require_signed=True
    )
    res = pipe.process(f.rgb, f.depth_raw)
    assert {o.detection.payload for o in res.observations} == {signed}
    assert [(r.payload, r.reason) for r in res.rejections] == [(v1, Reject.PAYLOAD)]
    assert "unsigned" in res.rejections[0].detail


def test_require_signed_config_refuses_v1_codes(world, tmp_path):
    f, signed, v1 = two_code_frame(world)
    res = make_vision(key_config(tmp_path, require_signed=True)).process(f.rgb, f.depth_raw)
    assert {o.detection.payload for o in res.observations} == {signed}
    assert (v1, Reject.PAYLOAD) in {(r.payload, r.reason) for r in res.rejections}


def test_command_refuses_unknown_cases_and_landmarks(capsys):
    from edgeloc.cli.main import main

    assert main(["forged", "--case", "nope"]) == 1
    assert "no case 'nope'; known: claims 5 m away" in capsys.readouterr().err
    assert main(["forged", "--genuine", "Z9"]) == 1
    assert "no landmark 'Z9'" in capsys.readouterr().err


# --------------------------------------------------------------------------- registry


@pytest.fixture(scope="module")
def registry_cfg(world, tmp_path_factory):
    path = tmp_path_factory.mktemp("registry") / "site.csv"
    assert forged.write_world_registry(world, str(path)) == 2
    return forged.with_registry(steady(), str(path))


@pytest.fixture(scope="module")
def registry_baseline(world, registry_cfg):
    return forged.run_case(registry_cfg, forged.Setup(world), seed=SEED, camera_hz=HZ)


def test_registry_accepts_the_listed_codes(registry_baseline, baseline):
    # the genuine codes are listed and where they should be: the run is the baseline's
    assert registry_baseline.rejections == {} and registry_baseline.record_rejections == {}
    assert registry_baseline.decisions == baseline.decisions
    assert registry_baseline.error_m.max() < 0.10


def registry_row(name, world, cfg, baseline) -> tuple[forged.Row, forged.Trace]:
    c = case(name)
    setup = c.make(world, SITE, lambda k: baseline.stop_times[k])
    trace = run_trace(c, setup, baseline, cfg=cfg)
    return forged.judge(c, SEED, trace, baseline, setup), trace


def test_registry_rejects_and_counts_an_unlisted_valid_payload(
    world, registry_cfg, registry_baseline
):
    row, trace = registry_row("off by 30 cm", world, registry_cfg, registry_baseline)
    assert row.seen_s > 2.0 and set(row.vision_rejections) == {"unlisted"}
    assert row.vision_rejections["unlisted"] > 10
    # counted in the status record the loop publishes, under its own reason
    assert trace.record_rejections["unlisted"] == row.vision_rejections["unlisted"]
    assert row.code_used == 0 and row.harmful == 0 and row.verdict == "refused"
    assert row.deviation_m <= forged.NOISE_M and row.passed


def test_registry_rejects_a_listed_code_seen_where_the_robot_cannot_be(
    world, registry_cfg, registry_baseline
):
    row, trace = registry_row("moved 0.5 m", world, registry_cfg, registry_baseline)
    assert row.vision_rejections.get(str(Reject.UNEXPECTED_PLACE), 0) > 10
    assert trace.record_rejections[str(Reject.UNEXPECTED_PLACE)] > 10
    assert row.code_used == 0 and row.harmful == 0 and row.passed


def test_registry_still_lets_a_kidnapped_robot_recover_at_the_first_fix(
    world, registry_cfg, registry_baseline
):
    row, _ = registry_row("kidnapped", world, registry_cfg, registry_baseline)
    assert row.recovered and row.recovery_after_fix_s <= forged.KIDNAP_RECOVERY_S
    assert row.decisions.get("reset", 0) >= 1 and row.passed


# --------------------------------------------------------------------------- judging


def synthetic_trace(err_cm, fix_decisions=None, seen=None, used=0) -> forged.Trace:
    """A run of 1 s ticks whose position error is ``err_cm`` (cm, one per tick)."""
    n = len(err_cm)
    true = np.zeros((n, 3))
    est = np.zeros((n, 3))
    est[:, 0] = np.asarray(err_cm, float) / 100.0
    return forged.Trace(
        t=np.arange(n, dtype=float),
        true=true,
        est=est,
        watched_in_view=np.ones(n, bool) if seen is None else np.asarray(seen, bool),
        fixed=np.zeros(n, bool),
        decisions={},
        watched_decisions={},
        rejections={},
        watched_rejections={},
        watched_used=used,
        reasons={},
        stop_times=[],
        cpu_s=0.0,
        watched_fix_decisions=fix_decisions or {},
    )


@pytest.mark.parametrize(
    "name, err_cm, fix_decisions, used, verdict",
    [
        # a drift of 20 cm while the code was only confirmed: noise, not harm
        ("off by 30 cm", [2, 5, 10, 20, 22], {"confirm": 40}, 40, "no harm"),
        ("off by 30 cm", [2, 2, 3, 2, 2], {"confirm": 40, "fuse": 1}, 41, "harm"),
        ("URL", [2, 2, 9, 12, 12], {}, 0, "refused"),  # refused by vision: a pass, drift or not
        ("moved 0.5 m", [2, 8, 15, 15, 15], {"reject": 30}, 30, "lost benefit"),  # a pass
        ("moved 0.5 m", [2, 3, 2, 3, 2], {"reject": 30}, 30, "no harm"),
        ("moved 0.5 m", [2, 30, 40, 10, 3], {"reset": 1}, 1, "harm"),
    ],
)
def test_harm_is_judged_apart_from_a_lost_benefit(name, err_cm, fix_decisions, used, verdict):
    baseline = synthetic_trace([2] * len(err_cm))
    trace = synthetic_trace(err_cm, fix_decisions, used=used)
    row = forged.judge(case(name), 0, trace, baseline, forged.Setup(None))  # type: ignore[arg-type]
    assert row.verdict == verdict
    assert row.harmful == sum(fix_decisions.get(a, 0) for a in forged.HARMFUL)
    assert row.passed is (verdict != "harm")


def test_a_code_never_seen_tests_nothing():
    trace = synthetic_trace([2, 2, 2], seen=[False] * 3)
    row = forged.judge(case("URL"), 0, trace, synthetic_trace([2, 2, 2]), forged.Setup(None))  # type: ignore[arg-type]
    assert row.verdict == "not seen" and not row.passed


def test_command_refuses_a_rogue_site_without_a_ceiling_before_running(capsys):
    from edgeloc.cli.main import main

    assert main(["forged", "--rogue", "-50", "-50"]) == 1
    err = capsys.readouterr().err
    assert "no ceiling over the rogue site (-50.0, -50.0)" in err and "--rogue X Y" in err
