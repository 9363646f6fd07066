"""The Kinect driver over the real ``freenect`` binding, replaying recordings with fakenect.

Each test writes a fakenect recording, then runs the driver in a subprocess whose
``LD_LIBRARY_PATH`` puts Debian's fakenect ``libfreenect.so`` first, whose ``LD_PRELOAD``
adds the compiled ``freenect_camera_to_world`` shim, and whose ``FAKENECT_PATH`` names the
recording. The subprocess saves what the driver delivered; the test compares it with the
input. Skipped, naming the missing piece, without gcc, fakenect or the binding.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from fakes import fakenect

from edgeloc.core.depth import CameraModel, DisparityModel
from edgeloc.drivers.kinect import DepthConversion
from edgeloc.formats.fakenect import RawTilt, Recording, write_recording
from edgeloc.runtime.settings.robot import CameraSettings

pytestmark = pytest.mark.fakenect

CAMERA = CameraSettings()
MODEL = DisparityModel(CAMERA.disparity_model, CAMERA.disparity_coefficients)
CAMERA_MODEL = CameraModel.from_settings(CAMERA)
UP = RawTilt(0, 0, 819, 0, 0)  # gravity along +z: the camera faces the ceiling

DRIVER = r"""
import json, sys, time
import numpy as np
from edgeloc.core.depth import CameraModel
from edgeloc.drivers.kinect import Kinect, KinectSettings
from edgeloc.errors import DeviceError
from edgeloc.runtime.settings.robot import CameraSettings

opts, out = json.loads(sys.argv[1]), sys.argv[2]
camera = CameraModel.from_settings(CameraSettings())
kinect = Kinect(KinectSettings(**opts["settings"]), camera=camera)
frames, errors, replay = [], [], []
end = time.monotonic() + opts["seconds"]
while time.monotonic() < end and not replay:
    try:
        got = kinect.poll()
    except DeviceError as exc:
        errors.append([type(exc).__name__, exc.cause, len(frames)])
        if not opts["until_replay"]:
            break
        got = []
    (replay if errors else frames).extend(got)
    time.sleep(0.005)
check = kinect.orientation()
kinect.close()
if frames:
    np.savez(
        out,
        rgb=np.stack([f.rgb for f in frames]),
        raw=np.stack([f.depth_raw for f in frames]),
        depth_m=np.stack([f.depth_m for f in frames]),
    )
print(json.dumps({
    "errors": errors,
    "depth_ts": [f.depth_timestamp for f in frames],
    "rgb_ts": [f.rgb_timestamp for f in frames],
    "sequence": [f.sequence for f in frames],
    "replay": [[f.sequence, f.depth_timestamp] for f in replay],
    "accel": list(frames[-1].tilt.accel) if frames and frames[-1].tilt else None,
    "orientation_ok": check.ok if check else None,
    "restarts": kinect.counters.restarts,
}))
"""


@pytest.fixture(scope="session")
def shim(tmp_path_factory: pytest.TempPathFactory) -> Path:
    reason = fakenect.missing()
    if reason:
        pytest.skip(f"fakenect tests need it: {reason}")
    return fakenect.compile_shim(tmp_path_factory.mktemp("shim"))


def run_driver(recording: Path, shim: Path, out: Path, **opts: object) -> dict:
    proc = fakenect.run_python(DRIVER, recording, shim, json.dumps(opts), str(out))
    assert proc.returncode == 0, proc.stderr[-2000:]
    return json.loads(proc.stdout.strip().splitlines()[-1])


def synthetic_frames(n: int) -> tuple[list[tuple[np.ndarray, np.ndarray]], list[np.ndarray]]:
    """A ceiling plane at 1.75 + 0.05 i m, a box at 1.2 m, an invalid stripe; RGB ramps."""
    frames, metres = [], []
    v, u = np.mgrid[0:480, 0:640]
    for i in range(n):
        z = np.full((480, 640), 1.75 + 0.05 * i)
        z[200:280, 280:360] = 1.2
        z[:, 620:] = np.nan  # the Kinect's invalid right-edge stripe
        rgb = np.stack([np.full_like(u, 40 * i), u % 256, v % 256], axis=-1).astype(np.uint8)
        frames.append((rgb, MODEL.to_raw(z)))
        metres.append(z)
    return frames, metres


def rgb_pixel_of(u_depth: float, v_depth: float, z: float) -> tuple[int, int]:
    """Where a depth-camera pixel at range z lands in the RGB image (row, column)."""
    fxd, fyd, cxd, cyd = CAMERA.depth_intrinsics
    fxr, fyr, cxr, cyr = CAMERA.rgb_intrinsics
    tx, ty, _ = CAMERA.depth_to_rgb
    x, y = (u_depth - cxd) * z / fxd - tx, (v_depth - cyd) * z / fyd - ty
    return round(y * fyr / z + cyr), round(x * fxr / z + cxr)


def test_synthetic_recording_frames_depth_and_stall_recovery(shim, tmp_path):
    frames, metres = synthetic_frames(5)
    recording = write_recording(tmp_path / "rec", frames, tilt=UP)
    settings = {
        "depth_format": "11bit",
        "capture": "process",
        "stall_timeout_s": 0.5,
        "reconnect_initial_s": 0.05,
        "queue_frames": 16,
    }
    out = tmp_path / "out.npz"
    result = run_driver(recording, shim, out, settings=settings, seconds=15.0, until_replay=True)

    rec = Recording(recording)
    assert result["depth_ts"] == [e.timestamp for e in rec.of_kind("d")]
    assert result["rgb_ts"] == [e.timestamp for e in rec.of_kind("r")]
    assert result["sequence"] == [0, 1, 2, 3, 4]
    got = np.load(out)
    convert = DepthConversion(CAMERA_MODEL, "11bit", register=True)
    for i, (rgb, raw) in enumerate(frames):
        assert np.array_equal(got["rgb"][i], rgb)
        assert np.array_equal(got["raw"][i], raw)
        depth_m = got["depth_m"][i]
        assert np.allclose(depth_m, convert(raw), equal_nan=True, atol=1e-6)
        # metres against the known scene, within the sensor's quantisation
        plane = 1.75 + 0.05 * i
        assert abs(depth_m[100, 100] - plane) <= MODEL.step_at(plane)
        r, c = rgb_pixel_of(320, 240, 1.2)
        assert abs(depth_m[r, c] - 1.2) <= MODEL.step_at(1.2)
        r, c = rgb_pixel_of(630, 240, plane)
        assert np.isnan(depth_m[r, c])  # the invalid stripe stays invalid
        assert np.isnan(depth_m[5, 5])  # outside the depth camera's narrower view
    assert metres[0][100, 100] == pytest.approx(1.75)
    # the end of the recording blocks the sync calls: detected by deadline and reported,
    # then a fresh capture process replays the recording from its first frame
    assert result["errors"][0][:2] == ["DeviceTimeout", "no frame for 0.5 s (stalled stream)"]
    assert result["errors"][0][2] == 5
    assert result["replay"][0] == [0, rec.of_kind("d")[0].timestamp]
    assert result["restarts"] == 1
    assert result["accel"] == pytest.approx([0.0, 0.0, 9.80665])
    assert result["orientation_ok"] is True


def test_real_kinect_frames_through_thread_capture(shim, tmp_path):
    real = fakenect.real_frames()
    assert len(real) == 3
    frames = [(f.rgb, f.depth) for f in real]
    # 5 frames a second, not 30: playback is real time, and on a loaded host the capture
    # thread missed one at 30 (seen once in a fresh-clone `make test`)
    recording = write_recording(
        tmp_path / "rec", frames, tilt=RawTilt(0, 819, 0, 0, 0), rate_hz=5.0
    )
    settings = {
        "depth_format": "11bit",
        "register": False,
        "capture": "thread",
        "stall_timeout_s": 0.5,
        "queue_frames": 16,
    }
    out = tmp_path / "out.npz"
    result = run_driver(recording, shim, out, settings=settings, seconds=10.0, until_replay=False)
    assert result["sequence"] == list(range(len(real)))
    got = np.load(out)
    for i, f in enumerate(real):
        assert np.array_equal(got["rgb"][i], f.rgb)
        assert np.array_equal(got["raw"][i], f.depth)
        expected = MODEL.to_metres(f.depth)
        assert np.array_equal(np.isnan(got["depth_m"][i]), f.depth == 2047)
        assert np.allclose(got["depth_m"][i], expected, equal_nan=True, atol=1e-6)
    assert result["errors"] == [["DeviceTimeout", "no frame for 0.5 s (stalled stream)", 3]]
    # this recording's accelerometer says "level" (+y): not facing the ceiling
    assert result["orientation_ok"] is False


def test_a_crash_inside_libfreenect_kills_only_the_capture_process(shim, tmp_path):
    # fakenect 0.5.3 aborts (SIGABRT) on DEPTH_REGISTERED: the driver reports and survives
    frames, _ = synthetic_frames(1)
    recording = write_recording(tmp_path / "rec", frames, tilt=UP)
    settings = {"depth_format": "registered", "capture": "process"}
    out = tmp_path / "out.npz"
    result = run_driver(recording, shim, out, settings=settings, seconds=10.0, until_replay=False)
    assert result["errors"] == [["Disconnected", "capture process killed by SIGABRT", 0]]


def test_record_command_re_records_a_replay_byte_for_byte(shim, tmp_path):
    frames, _ = synthetic_frames(3)
    # 5 frames a second, not 30: playback is real time, and on a loaded host a recorder
    # that falls a frame behind would record the next one (seen once in a full run)
    source = write_recording(tmp_path / "src", frames, tilt=UP, rate_hz=5.0)
    code = "import sys; from edgeloc.cli.main import main; sys.exit(main(sys.argv[1:]))"
    proc = fakenect.run_python(
        code, source, shim, "record", "kinect", str(tmp_path / "dst"), "--frames", "3"
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert proc.stdout.strip().endswith("3 frames")
    src, dst = Recording(source), Recording(tmp_path / "dst")
    assert [e.kind for e in dst.entries] == ["a", "d", "r", "d", "r", "d", "r", "a"]
    for kind in "dr":
        for a, b in zip(src.of_kind(kind), dst.of_kind(kind), strict=True):
            assert a.timestamp == b.timestamp and src.read(a) == dst.read(b)
    assert dst.tilt(dst.entries[0]) == UP


def test_real_binding_without_a_device_is_device_unavailable():
    reason = fakenect.missing()
    if reason and "binding" in reason:
        pytest.skip(reason)
    code = (
        "from edgeloc.core.depth import CameraModel\n"
        "from edgeloc.drivers.kinect import Kinect, KinectSettings\n"
        "from edgeloc.errors import DeviceUnavailable\n"
        "import freenect\n"
        "ctx = freenect.init(); n = freenect.num_devices(ctx) if ctx else 0\n"
        "if n: print('DEVICE PRESENT'); raise SystemExit(0)\n"
        "try:\n"
        "    Kinect(KinectSettings(), camera=CameraModel())\n"
        "except DeviceUnavailable as exc:\n"
        "    print('UNAVAILABLE', exc)\n"
    )
    cmd = [sys.executable, "-c", code]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=30, check=False)
    if "DEVICE PRESENT" in proc.stdout:
        pytest.skip("a real Kinect is attached")
    assert "UNAVAILABLE kinect 0: libfreenect sees 0 Kinect(s)" in proc.stdout, proc.stderr
