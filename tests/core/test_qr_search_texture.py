"""The textured search ([vision] search_texture): with nothing tracked, only the box around
the frame's texture is decoded, and a bare frame not at all. It must never cut a readable
code, on a plain ceiling or on the real one."""

import math

import numpy as np
import pytest
from fakes.data import kinect_frame
from fakes.synthetic_codes import PlacedCode, camera_pose_looking_up, payload_at, render

from edgeloc.core import qr, qr_tracker

PAYLOAD = payload_at(1.5, -2.0, yaw_deg=27)
PLAIN = np.full((480, 640, 3), 150, np.uint8)  # a painted ceiling: no texture at all


def _frame(seed: int, background: np.ndarray | None, **kw) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    t = camera_pose_looking_up(
        rng.uniform(1.2, 3.2),
        yaw=rng.uniform(-math.pi, math.pi),
        tilt=math.radians(rng.uniform(0, 20)),
        tilt_axis=rng.uniform(0, 6),
        offset_xy=(rng.uniform(-0.5, 0.5), rng.uniform(-0.35, 0.35)),
    )
    f = render([PlacedCode(PAYLOAD, t)], background=background, seed=seed, **kw)
    return f.rgb, f.corners[0]


def _error_px(d: qr.Detection, truth: np.ndarray) -> float:
    return float(np.linalg.norm(d.corners - truth, axis=1).max())


def _search(rgb: np.ndarray, contrast: int) -> tuple[list[qr.Detection], qr_tracker.Tracker]:
    tracker = qr_tracker.Tracker(texture_contrast=contrast)
    return tracker.update(rgb, "rgb"), tracker


def test_a_bare_frame_is_not_decoded_at_all():
    dets, tracker = _search(PLAIN, 24)
    assert dets == []
    assert qr_tracker.textured_box(PLAIN, 24) is None
    assert (tracker.texture_skips, tracker.texture_crops, tracker.full_frames) == (1, 0, 1)
    assert tracker.grey is None  # nothing was converted either


@pytest.mark.parametrize("contrast_of_print", [(200.0, 35.0), (150.0, 110.0)])
def test_every_readable_code_is_inside_the_box_and_found_as_often(contrast_of_print):
    """Codes at 1.2-3.2 m, turned and tilted, full contrast and a dim 40-level print, on
    a plain ceiling: the box holds the four corners of each code the full frame decodes,
    and the box search decodes as many, with corners as good.

    Near the decoder's limit (a small, dim code), whether zxing reads it depends on the
    crop, much as on the frame's noise: one of these 48 frames reads on the full frame and
    not in the box. So the count may differ by one, never more."""
    white, black = contrast_of_print
    readable = boxed_found = 0
    for seed in range(24):
        rgb, truth = _frame(seed, PLAIN, white=white, black=black)
        full, _ = _search(rgb, 0)
        if not full:
            continue  # too far or too dim for the decoder itself
        readable += 1
        box = qr_tracker.textured_box(rgb, 24)
        assert box is not None
        x0, y0, x1, y1 = box
        assert (truth[:, 0] > x0).all() and (truth[:, 0] < x1).all()
        assert (truth[:, 1] > y0).all() and (truth[:, 1] < y1).all()
        assert (x1 - x0) * (y1 - y0) < 0.6 * 640 * 480
        boxed, tracker = _search(rgb, 24)
        assert tracker.texture_crops == 1  # decoded on the crop, not the whole frame
        if boxed:
            boxed_found += 1
            assert [d.payload for d in boxed] == [PAYLOAD]
            assert _error_px(boxed[0], truth) < _error_px(full[0], truth) + 0.1
    assert readable >= 15
    assert boxed_found >= readable - 1


def test_on_the_real_ceiling_the_box_covers_most_of_it_and_nothing_is_lost():
    """The real Kinect ceiling has texture nearly everywhere: the box is large, and a code
    pasted on it is found wherever the full-frame search finds it, its corners as good
    (the crop's binarisation differs a little: it may even read one the full frame misses)."""
    ceiling, _ = kinect_frame("ceiling")
    box = qr_tracker.textured_box(ceiling, 24)
    assert box is not None
    assert (box[2] - box[0]) * (box[3] - box[1]) > 0.4 * 640 * 480
    found = 0
    for seed in range(6):
        rgb, truth = _frame(seed, None)  # rendered on the real ceiling frame
        full, _ = _search(rgb, 0)
        boxed, _ = _search(rgb, 24)
        if full:
            assert [d.payload for d in boxed] == [PAYLOAD]
            assert _error_px(boxed[0], truth) < _error_px(full[0], truth) + 0.1
        found += len(full)
    assert found >= 4


def test_off_in_the_bare_tracker_and_while_a_code_is_tracked():
    rgb, _ = _frame(1, PLAIN)
    tracker = qr_tracker.Tracker()
    assert tracker.texture_contrast == 0
    tracker = qr_tracker.Tracker(texture_contrast=24, full_frame_every=1)
    assert [d.payload for d in tracker.update(rgb, "rgb")] == [PAYLOAD]
    assert tracker.texture_crops == 1
    # tracked now: the periodic full-frame scan for new codes looks at the whole frame
    tracker.update(rgb, "rgb")
    assert tracker.searched and tracker.texture_crops == 1 and tracker.grey is not None


@pytest.mark.parametrize("shape", [(0, 0), (5, 640), (480, 7, 3), (11, 11)])
def test_an_image_too_small_to_sample_is_searched_whole(shape):
    image = np.zeros(shape, np.uint8)
    assert qr_tracker.textured_box(image, 24) == (0, 0, shape[1], shape[0])
    assert qr_tracker.Tracker(texture_contrast=24).update(image, "rgb") == []
