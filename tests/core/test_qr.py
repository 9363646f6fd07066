import math
from dataclasses import dataclass

import cv2
import numpy as np
import pytest
from fakes.data import sim_code_crop
from fakes.synthetic_codes import (
    PlacedCode,
    camera_pose_looking_up,
    kinect_frame,
    payload_at,
    random_pose_looking_up,
    render,
    three_code_frame,
)

from edgeloc.core import qr, qr_tracker
from edgeloc.core.landmark import qr_modules


def one_code(seed: int, distance: float = 1.85, yaw: float = 0.4, **kw) -> tuple:
    p = payload_at(1.5, -2.0, yaw_deg=27)
    t = camera_pose_looking_up(distance, yaw=yaw, **kw)
    f = render([PlacedCode(p, t)], seed=seed)
    return f, p


def test_detects_code_with_subpixel_corners_in_symbol_order():
    errs_raw, errs = [], []
    for seed in range(6):
        rng = np.random.default_rng(seed)
        f, p = one_code(
            seed,
            distance=rng.uniform(1.7, 2.0),
            yaw=rng.uniform(-math.pi, math.pi),
            tilt=math.radians(rng.uniform(0, 15)),
            tilt_axis=rng.uniform(0, 6),
            offset_xy=(rng.uniform(-0.3, 0.3), rng.uniform(-0.2, 0.2)),
        )
        dets = qr.detect(cv2.cvtColor(f.rgb, cv2.COLOR_RGB2BGR))
        assert [d.payload for d in dets] == [p]
        d = dets[0]
        assert d.refined
        assert d.corners.shape == (4, 2) and d.corners.dtype == np.float64
        errs.append(np.linalg.norm(d.corners - f.corners[0], axis=1))
        errs_raw.append(np.linalg.norm(d.decoder_corners - f.corners[0], axis=1))
        assert 0.3 < d.quality <= 1.0
        assert d.corner_sigma_px < 0.5
    errs, errs_raw = np.array(errs), np.array(errs_raw)
    assert np.median(errs) < 0.15  # zxing alone: ~0.5 px, its extrapolated BR ~1.4 px
    assert errs.max() < 0.5
    assert np.median(errs[:, 2]) < np.median(errs_raw[:, 2]) / 3


def test_grey_and_bgr_give_the_same_corners():
    f, _ = one_code(1)
    bgr = cv2.cvtColor(f.rgb, cv2.COLOR_RGB2BGR)
    a = qr.detect(bgr)[0].corners
    b = qr.detect(cv2.cvtColor(bgr, cv2.COLOR_BGR2GRAY))[0].corners
    np.testing.assert_allclose(a, b)


def test_finds_all_three_codes_in_a_three_code_frame():
    f = three_code_frame()
    dets = qr.detect(cv2.cvtColor(f.rgb, cv2.COLOR_RGB2GRAY))
    assert sorted(d.payload for d in dets) == sorted(c.payload for c in f.codes)
    for d in dets:
        i = [c.payload for c in f.codes].index(d.payload)
        assert np.max(np.linalg.norm(d.corners - f.corners[i], axis=1)) < 0.5


def test_no_code_on_real_ceiling():
    rgb, _ = kinect_frame("ceiling")
    assert qr.detect(cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY)) == []


def test_corner_order_follows_the_finder_patterns_under_rotation():
    # rotated by ~180°: TL is now at the bottom right of the image
    f, _ = one_code(2, yaw=math.pi - 0.2)
    d = qr.detect(cv2.cvtColor(f.rgb, cv2.COLOR_RGB2GRAY))[0]
    assert d.corners[0, 1] > d.corners[2, 1]
    np.testing.assert_allclose(d.corners, f.corners[0], atol=0.5)


def test_large_clean_image_is_decoded_and_refined():
    payload = payload_at(3.2, -1.7)
    grid = np.pad(qr_modules(payload), 4)
    img = np.kron(np.where(grid, 0, 255).astype(np.uint8), np.ones((60, 60), np.uint8))
    assert img.shape[0] > qr.MAX_DECODE_SIDE_PX
    (d,) = qr.detect(img)
    assert d.payload == payload
    # symbol corners at pixel edges 240 and 240 + 21*60, i.e. centres minus 0.5
    expect = np.array([[239.5, 239.5], [1499.5, 239.5], [1499.5, 1499.5], [239.5, 1499.5]])
    np.testing.assert_allclose(d.corners, expect, atol=1.0)


def test_unrefinable_code_keeps_decoder_corners():
    f, _ = one_code(3)
    grey = cv2.cvtColor(f.rgb, cv2.COLOR_RGB2GRAY)
    text, corners, _ = qr.decode_zxing(grey)[0]
    flat = np.full_like(grey, 128)
    r = qr.refine_corners(flat, corners)
    assert not r.ok
    np.testing.assert_array_equal(r.corners, corners)
    d = qr.make_detection(flat, text, corners)
    assert not d.refined and math.isnan(d.corner_sigma_px)


def test_opencv_backend_decodes_a_clean_code():
    payload = payload_at(1.0, 1.0)
    grid = np.pad(qr_modules(payload), 4)
    img = np.kron(np.where(grid, 0, 255).astype(np.uint8), np.ones((8, 8), np.uint8))
    dets = qr.detect(img, backend="opencv")
    assert [d.payload for d in dets] == [payload]
    np.testing.assert_allclose(dets[0].corners[0], [31.5, 31.5], atol=1.0)
    with pytest.raises(ValueError):
        qr.decoder("zbar")


def test_tracker_uses_the_roi_then_falls_back_to_full_frame():
    f1, p = one_code(4, offset_xy=(0.0, 0.0))
    f2, _ = one_code(5, offset_xy=(0.02, 0.01))  # moved ~7 px
    blank = cv2.cvtColor(kinect_frame("ceiling")[0], cv2.COLOR_RGB2GRAY)
    g1, g2 = (cv2.cvtColor(f.rgb, cv2.COLOR_RGB2GRAY) for f in (f1, f2))
    tr = qr_tracker.Tracker(full_frame_every=10, max_misses=1)
    assert [d.payload for d in tr.update(g1)] == [p]
    assert tr.full_frames == 1
    d2 = tr.update(g2)
    assert [d.payload for d in d2] == [p]
    assert tr.full_frames == 1 and tr.roi_decodes == 1  # found in the crop
    np.testing.assert_allclose(d2[0].corners, f2.corners[0], atol=0.5)
    assert tr.update(blank) == []  # lost: full frame searched too
    assert tr.full_frames == 2 and len(tr.tracks) == 1
    tr.update(blank)
    assert tr.tracks == []  # dropped after max_misses
    tr.reset()
    assert tr.tracks == []


def test_tracker_scans_full_frame_periodically():
    f, _ = one_code(6)
    g = cv2.cvtColor(f.rgb, cv2.COLOR_RGB2GRAY)
    tr = qr_tracker.Tracker(full_frame_every=3)
    for _ in range(7):
        assert len(tr.update(g)) == 1
    assert tr.full_frames == 3  # frames 1, 4, 7


def test_tracker_retries_a_lost_crop_with_the_fallback_image():
    f, p = one_code(7)
    g = cv2.cvtColor(f.rgb, cv2.COLOR_RGB2GRAY)
    calls = []

    def invert(crop):
        calls.append(crop.shape)
        return 255 - crop

    tr = qr_tracker.Tracker(full_frame_every=100, roi_fallback=invert)
    assert [d.payload for d in tr.update(g)] == [p]
    # an inverted code does not decode as it is (try_invert is off), only after the fallback
    dets = tr.update(255 - g)
    assert [d.payload for d in dets] == [p]
    assert len(calls) == 1 and tr.full_frames == 1


# --------------------------------------------------------------------------- mirror check


def _mirror_verdict(grey: np.ndarray) -> bool:
    ((_, corners, modules),) = qr.decode_zxing(grey)
    r = qr.refine_corners(grey, corners, modules)
    assert r.ok
    return qr.is_mirrored(grey, r.corners, modules)


def test_a_blurred_genuine_code_is_not_judged_mirrored_and_its_mirror_image_is():
    """The simulator frame that cost a passage's 240 fixes: at 2.6 px a module and moving,
    the isolated dark format bits blur above a threshold taken from the 3x3 finder cores.
    Taken from the single-module timing patterns, the threshold reads them right."""
    grey = sim_code_crop()
    assert not _mirror_verdict(grey)
    assert _mirror_verdict(np.ascontiguousarray(grey.T))  # the same print, mirrored


@dataclass(frozen=True)
class _MirroredPrint(PlacedCode):
    @property
    def modules(self) -> np.ndarray:
        return qr_modules(self.payload).T


def test_the_mirror_check_on_rendered_codes_at_1_2_to_3_4_m():
    """Genuine and mirrored prints of one payload, turned and tilted: no genuine code
    judged mirrored, and at least 0.85 of the mirrored ones caught (16 of 17 here; with the
    finder-core threshold 13 of 17)."""
    p = payload_at(1.5, -2.0, yaw_deg=27)
    said = {"genuine": [0, 0], "mirrored": [0, 0]}
    for seed in range(24):
        t = random_pose_looking_up(np.random.default_rng(seed), (1.2, 3.4), (0.4, 0.3))
        for kind, code in (("genuine", PlacedCode(p, t)), ("mirrored", _MirroredPrint(p, t))):
            grey = cv2.cvtColor(render([code], seed=seed).rgb, cv2.COLOR_RGB2GRAY)
            raw = qr.decode_zxing(grey)
            if not raw:
                continue
            ((_, corners, modules),) = raw
            r = qr.refine_corners(grey, corners, modules)
            said[kind][0] += 1
            said[kind][1] += qr.is_mirrored(grey, r.corners if r.ok else corners, modules)
    assert said["genuine"][0] >= 15 and said["genuine"][1] == 0
    assert said["mirrored"][0] >= 15 and said["mirrored"][1] >= 0.85 * said["mirrored"][0]
