"""The textured search ([vision] search_texture): with nothing tracked, only the box around
the frame's texture is decoded, and a bare frame not at all. It must never cut a readable
code, on a plain ceiling or on the real one."""

import numpy as np
import pytest
from fakes.data import kinect_frame
from fakes.synthetic_codes import PlacedCode, payload_at, random_pose_looking_up, render
from hypothesis import given, settings
from hypothesis import strategies as st

from edgeloc.core import qr, qr_tracker

PAYLOAD = payload_at(1.5, -2.0, yaw_deg=27)
PLAIN = np.full((480, 640, 3), 150, np.uint8)  # a painted ceiling: no texture at all


def _frame(seed: int, background: np.ndarray | None, **kw) -> tuple[np.ndarray, np.ndarray]:
    t = random_pose_looking_up(np.random.default_rng(seed), (1.2, 3.2), (0.5, 0.35))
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


@settings(max_examples=60, deadline=None)
@given(
    h=st.integers(12, 96),
    w=st.integers(12, 96),
    seed=st.integers(0, 2**31),
    contrast=st.integers(1, 200),
)
def test_the_box_is_aligned_in_bounds_and_holds_every_textured_sample(h, w, seed, contrast):
    import cv2

    rng = np.random.default_rng(seed)
    image = rng.integers(0, 256, (h, w), dtype=np.uint8)
    image[rng.random((h, w)) < 0.7] = 128  # mostly flat, some texture
    step = qr_tracker.TEXTURE_STEP
    thumb = cv2.resize(image, (w // step, h // step), interpolation=cv2.INTER_NEAREST)
    grad = cv2.morphologyEx(thumb, cv2.MORPH_GRADIENT, np.ones((3, 3), np.uint8))
    ys, xs = np.nonzero(grad >= contrast)
    box = qr_tracker.textured_box(image, contrast)
    if len(xs) == 0:
        assert box is None
        return
    assert box is not None
    x0, y0, x1, y1 = box
    assert 0 <= x0 < x1 <= w and 0 <= y0 < y1 <= h
    a = qr_tracker.TEXTURE_ALIGN_PX
    assert x0 % a == 0 and y0 % a == 0
    assert x1 % a == 0 or x1 == w
    assert y1 % a == 0 or y1 == h
    pad = qr_tracker.TEXTURE_PAD_PX
    # every textured sample, with the padding around it (cut at the frame's edges)
    assert x0 <= max(xs.min() * step - pad, 0) and y0 <= max(ys.min() * step - pad, 0)
    assert x1 >= min((xs.max() + 1) * step + pad, w) and y1 >= min((ys.max() + 1) * step + pad, h)
