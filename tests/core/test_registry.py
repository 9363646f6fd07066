"""The landmark registry: listed codes pass, unlisted ones and listed ones out of place do not."""

import math

import numpy as np
import pytest

from edgeloc.core import qr
from edgeloc.core.landmark import decode_payload, encode_payload, encode_signed_payload
from edgeloc.core.landmark_pose import CameraLandmark, Reject
from edgeloc.core.registry import LandmarkRegistry, ListedCode, RegistryScreen
from edgeloc.core.robot_fix import LandmarkFix, fuse
from edgeloc.core.vision import Observation, VisionResult

KEY = b"registry-test-key-0123456"
SITE = (
    ListedCode(2.0, 0.0, 2.5, 0.0, 0.0, 0.0, line=2),
    ListedCode(-2.5, -0.3, 2.5, 0.0, 0.0, math.radians(90), line=3),
    ListedCode(6.12, 1.07, 2.5, 0.0, 0.0, math.radians(45.3), line=4),  # a signed one
)
FIX_COV = np.diag([0.02**2, 0.02**2, math.radians(1.0) ** 2])


def observation(payload: str, robot: tuple[float, float, float], key: bytes | None = None):
    """A code that passed vision, implying the robot pose ``robot``."""
    landmark = decode_payload(payload, key)
    det = qr.Detection(payload, np.zeros((4, 2)), 1.0)
    cam = CameraLandmark(np.eye(4), np.eye(6) * 1e-4, np.zeros((4, 3)), 0.21, "plane")
    fix = LandmarkFix(payload, np.array(robot, float), FIX_COV.copy(), 0.0, 0.0, 0.0, np.eye(4))
    return Observation(det, landmark, cam, fix)


def frame(*observations: Observation) -> VisionResult:
    dets = tuple(o.detection for o in observations)
    return VisionResult(dets, observations, fuse([o.fix for o in observations]), ())


A = encode_payload(2.0, 0.0, 2.5, 0, 0, 0)
B = encode_payload(-2.5, -0.3, 2.5, 0, 0, math.radians(90))
SIGNED = encode_signed_payload(6.12, 1.07, 2.5, 0, 0, math.radians(45.3), KEY)
ESTIMATE = np.array([1.0, 0.0, 0.0])
SMALL = np.diag([0.05**2, 0.05**2, math.radians(2.0) ** 2])  # AMCL sure of itself


def test_registry_finds_listed_v1_and_signed_codes_and_nothing_else():
    registry = LandmarkRegistry(SITE)
    assert registry.find(decode_payload(A)) is SITE[0]
    assert registry.find(decode_payload(B)) is SITE[1]
    assert registry.find(decode_payload(SIGNED, KEY)) is SITE[2]
    # 10 cm off (one v1 step) and a signed code 2 cm off are other codes
    assert registry.find(decode_payload(encode_payload(2.1, 0.0, 2.5, 0, 0, 0))) is None
    off = encode_signed_payload(6.14, 1.07, 2.5, 0, 0, math.radians(45.3), KEY)
    assert registry.find(decode_payload(off, KEY)) is None
    yaw = encode_payload(2.0, 0.0, 2.5, 0, 0, math.radians(9))
    assert registry.find(decode_payload(yaw)) is None


def test_a_listed_code_where_the_robot_can_be_passes_unchanged():
    screen = RegistryScreen(LandmarkRegistry(SITE), gate_chi2=16.27)
    result = frame(observation(A, (1.02, 0.01, 0.0)))
    assert screen(result, 0.0, ESTIMATE, SMALL) is result
    assert screen.counts["unlisted"] == screen.counts["unexpected_place"] == 0


def test_an_unlisted_payload_is_rejected_counted_and_taken_out_of_the_fix():
    screen = RegistryScreen(LandmarkRegistry(SITE), gate_chi2=16.27)
    rogue = encode_payload(1.3, 0.0, 2.5, 0, 0, 0)  # valid, claims a pose 30 cm off
    result = frame(observation(A, (1.0, 0.0, 0.0)), observation(rogue, (1.3, 0.0, 0.0)))
    out = screen(result, 0.0, ESTIMATE, SMALL)
    assert [o.detection.payload for o in out.observations] == [A]
    assert [(r.payload, r.reason) for r in out.rejections] == [(rogue, Reject.UNLISTED)]
    assert out.fix is not None and out.fix.payloads == (A,)
    np.testing.assert_allclose(out.fix.pose, [1.0, 0.0, 0.0])
    assert screen.counts["unlisted"] == 1
    # alone in the frame: no fix at all; no estimate needed for the listing
    alone = screen(frame(observation(rogue, (1.3, 0.0, 0.0))), 0.1)
    assert alone.fix is None and alone.observations == ()
    assert screen.counts["unlisted"] == 2


def test_a_listed_code_seen_where_the_robot_cannot_be_is_rejected():
    screen = RegistryScreen(LandmarkRegistry(SITE), gate_chi2=16.27)
    moved = observation(A, (1.5, 0.0, 0.0))  # the code hangs 0.5 m from its listed place
    out = screen(frame(moved), 0.0, ESTIMATE, SMALL)
    assert out.fix is None
    (rejection,) = out.rejections
    assert rejection.reason is Reject.UNEXPECTED_PLACE and "Mahalanobis" in rejection.detail
    assert screen.counts["unexpected_place"] == 1
    # the same offset is no surprise to an estimate that honestly does not know better
    unsure = np.diag([0.4**2, 0.4**2, math.radians(5.0) ** 2])
    assert screen(frame(moved), 0.1, ESTIMATE, unsure).fix is not None
    # the gate is a setting: off (inf) lets it through
    assert RegistryScreen(LandmarkRegistry(SITE))(frame(moved), 0.0, ESTIMATE, SMALL).fix


@pytest.mark.parametrize("gap_s, accepted", [(3.0, True), (12.0, False)])
def test_a_second_listed_code_agreeing_on_the_correction_lets_a_kidnapped_robot_recover(
    gap_s, accepted
):
    screen = RegistryScreen(LandmarkRegistry(SITE), gate_chi2=16.27, corroborate_s=10.0)
    # the robot was carried 3 m: every code implies the estimate + (3, 0)
    first = screen(frame(observation(A, (4.0, 0.0, 0.0))), 0.0, ESTIMATE, SMALL)
    assert first.fix is None
    again = screen(frame(observation(A, (4.0, 0.0, 0.0))), 1.0, ESTIMATE, SMALL)
    assert again.fix is None  # one code agreeing with itself is no evidence
    other = screen(frame(observation(B, (4.05, 0.02, 0.01))), 1.0 + gap_s, ESTIMATE, SMALL)
    assert (other.fix is not None) is accepted
    assert screen.counts["corroborated"] == int(accepted)


def test_lasers_fitting_better_at_the_fix_let_an_out_of_place_code_through():
    screen = RegistryScreen(LandmarkRegistry(SITE), gate_chi2=16.27)
    seen = []

    def lasers_prefer(pose):
        seen.append(tuple(pose))
        return True

    out = screen(frame(observation(A, (4.0, 0.0, 0.0))), 0.0, ESTIMATE, SMALL, lasers_prefer)
    assert out.fix is not None and seen == [(4.0, 0.0, 0.0)]
    assert screen.counts["laser"] == 1
    out = screen(frame(observation(A, (4.0, 0.0, 0.0))), 0.1, ESTIMATE, SMALL, lambda p: False)
    assert out.fix is None
