"""The full-frame threshold retry under a lamp runs on every n-th frame without a decode."""

import numpy as np
import pytest

from edgeloc.core.depth import CameraModel
from edgeloc.core.vision import VisionPipeline, VisionSettings
from edgeloc.runtime.config import defaults
from edgeloc.runtime.factory import T_base_camera
from edgeloc.runtime.settings.robot import CameraSettings


def lamp_frame() -> np.ndarray:
    """A grey ceiling with a saturated tube light in view and no code."""
    rgb = np.full((480, 640, 3), 120, np.uint8)
    rgb[200:230, 100:500] = 255
    return rgb


def pipeline(**params) -> VisionPipeline:
    cfg = defaults()
    camera = CameraModel.from_settings(cfg.get(CameraSettings))
    return VisionPipeline(VisionSettings(**params), camera, T_base_camera(cfg))


@pytest.mark.parametrize(("every", "expected"), [(1, 6), (2, 3), (3, 2)])
def test_threshold_retry_runs_on_every_nth_lamp_frame(mocker, every, expected):
    pipe = pipeline(light_fallback_every=every)
    assert pipe.light_in_view(lamp_frame())
    spy = mocker.spy(pipe, "_threshold")
    for _ in range(6):
        assert pipe.detect(lamp_frame()) == []
    assert spy.call_count == expected


def test_no_threshold_retry_without_a_lamp(mocker):
    pipe = pipeline(light_fallback_every=1)
    spy = mocker.spy(pipe, "_threshold")
    for _ in range(3):
        assert pipe.detect(np.full((480, 640, 3), 120, np.uint8)) == []
    assert spy.call_count == 0


def dark_code_under_a_lamp() -> np.ndarray:
    """A code beside a lamp, exposed for the lamp: dark and of little contrast (20 grey
    levels, below the decoder's own minimum of 24)."""
    from fakes.synthetic_codes import PlacedCode, camera_pose_looking_up, payload_at, render

    code = PlacedCode(payload_at(1.5, -2.0), camera_pose_looking_up(1.85, yaw=0.4))
    rgb = render([code], seed=1, white=40.0, black=20.0, noise_sigma=1.0).rgb.copy()
    rgb[380:470, 100:540] = 255  # the lamp
    return rgb


def test_the_gain_retry_decodes_a_code_the_lamp_left_too_dark():
    from edgeloc.core import qr
    from edgeloc.core.threshold import to_grey
    from edgeloc.core.vision import brightened

    grey = to_grey(dark_code_under_a_lamp())
    assert qr.decode_zxing(grey) == []
    assert [t for t, _, _ in qr.decode_zxing(brightened(grey))]
    assert brightened(np.full((48, 64), 200, np.uint8)) is None  # bright already


def test_the_gain_retry_comes_before_the_threshold_retry(mocker):
    rgb = dark_code_under_a_lamp()
    pipe = pipeline(light_fallback_every=1)
    spy = mocker.spy(pipe, "_threshold")
    assert len(pipe.detect(rgb)) == 1 and spy.call_count == 0  # found without thresholding
    off = pipeline(light_fallback_every=1, light_gain_retry=False)
    spy = mocker.spy(off, "_threshold")
    off.detect(rgb)
    assert spy.call_count == 1
