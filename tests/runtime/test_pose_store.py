import json
import math
import os

import numpy as np
import pytest

from edgeloc.runtime.pose_store import PoseStore, files_sha256, parse

COV = np.diag([0.01, 0.02, 0.003])


def test_save_and_load_round_trip(tmp_path):
    store = PoseStore(tmp_path, "abc")
    assert store.save((1.0, 2.0, 0.5), COV, now=0.0)
    got = PoseStore(tmp_path, "abc").load()
    assert (got.x, got.y, got.yaw) == (1.0, 2.0, 0.5)
    np.testing.assert_allclose(got.covariance, COV)
    np.testing.assert_allclose(np.diag(got.inflated(0.5, 0.1)), [0.26, 0.27, 0.013])
    assert not list(tmp_path.glob(".*tmp"))  # no temp file left behind


def test_rate_limit_and_movement_threshold(tmp_path):
    store = PoseStore(tmp_path, "abc", min_interval_s=30, min_move_m=0.25, min_turn_rad=0.2)
    assert store.maybe_save((0, 0, 0), COV, now=0.0)
    assert not store.maybe_save((5, 0, 0), COV, now=10.0)  # too soon
    assert not store.maybe_save((0.1, 0, 0.1), COV, now=100.0)  # parked: barely moved
    assert store.maybe_save((0.1, 0, 0.25), COV, now=100.0)  # turned enough
    assert store.writes == 2
    # A day of driving can cost at most one write per interval.
    assert 86400 / store.min_interval_s == 2880


def test_previous_file_survives_a_corrupt_newest(tmp_path):
    store = PoseStore(tmp_path, "abc")
    store.save((1.0, 1.0, 0.0), COV, now=0.0)
    store.save((2.0, 2.0, 0.0), COV, now=100.0)
    (tmp_path / "pose.json").write_text('{"version": 1, "x": ')  # torn write
    got = store.load()
    assert (got.x, got.y) == (1.0, 1.0)


@pytest.mark.parametrize(
    "mutate, reason",
    [
        (lambda d: d.update(version=2), "version-1"),
        (lambda d: d.pop("x"), "missing"),
        (lambda d: d.update(x="left"), "malformed"),
        (lambda d: d.update(covariance=[1.0] * 8), "3x3"),
        (lambda d: d.update(covariance=[1, 0, 0, 0, -1, 0, 0, 0, 1]), "positive"),
        (lambda d: d.update(yaw=math.inf), "non-finite"),
    ],
)
def test_invalid_records_are_rejected(tmp_path, mutate, reason):
    store = PoseStore(tmp_path, "abc")
    store.save((1.0, 2.0, 0.5), COV, now=0.0)
    data = json.loads((tmp_path / "pose.json").read_text())
    mutate(data)
    text = json.dumps(data)
    with pytest.raises(ValueError, match=reason):
        parse(text)
    (tmp_path / "pose.json").write_text(text)
    assert store.load() is None  # never trusted (and no .prev yet)


def test_foreign_map_is_ignored(tmp_path, caplog):
    PoseStore(tmp_path, "map-a").save((1.0, 2.0, 0.5), COV, now=0.0)
    assert PoseStore(tmp_path, "map-b").load() is None
    assert "another map" in caplog.text


def test_unwritable_directory_is_counted_not_raised(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("")
    store = PoseStore(blocker / "sub", "abc")
    assert store.save((0, 0, 0), COV, now=0) is False and store.write_errors == 1


def test_files_sha256_changes_with_either_file(tmp_path):
    a, b = tmp_path / "m.yaml", tmp_path / "m.pgm"
    a.write_text("image: m.pgm\n")
    b.write_bytes(b"P5 1 1 255\n\x00")
    before = files_sha256(a, b)
    b.write_bytes(b"P5 1 1 255\n\x01")
    assert files_sha256(a, b) != before and len(before) == 64


def test_replace_is_atomic_under_kill(tmp_path):
    """A writer killed at any point leaves either the old or the new file, never a torn one."""
    import signal
    import subprocess
    import sys

    code = (
        "import numpy as np, sys\n"
        "from edgeloc.runtime.pose_store import PoseStore\n"
        f"s = PoseStore({str(tmp_path)!r}, 'abc', min_interval_s=0)\n"
        "i = 0\n"
        "print('go', flush=True)\n"
        "while True:\n"
        "    i += 1; s.save((i, 0.0, 0.0), np.eye(3) * 0.01, now=i)\n"
    )
    proc = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE)
    assert proc.stdout.readline() == b"go\n"
    import time

    deadline = time.monotonic() + 30
    while not (tmp_path / "pose.json.prev").exists() and time.monotonic() < deadline:
        time.sleep(0.01)  # a loaded machine may take a while for the first writes
    time.sleep(0.05)  # now kill it in the middle of its write loop
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    proc.stdout.close()
    got = PoseStore(tmp_path, "abc").load()
    assert got is not None and got.x >= 1
    parse((tmp_path / "pose.json").read_text())  # the newest file itself is whole


def test_the_odometry_calibration_is_saved_with_the_pose(tmp_path):
    from edgeloc.core.odom_calibration import OdometryErrors

    learnt = (OdometryErrors(0.03, 0.01, 2.9), OdometryErrors(0.002, 0.005, 0.1))
    store = PoseStore(tmp_path, "abc", calibration=lambda: learnt)
    assert store.save((1.0, 2.0, 0.5), COV, now=0.0)
    data = json.loads((tmp_path / "pose.json").read_text())
    assert data["odom_calibration"]["heading_drift"] == 2.9
    got = PoseStore(tmp_path, "abc").load()
    assert got.calibration == learnt


def test_an_old_pose_file_without_calibration_still_loads(tmp_path):
    PoseStore(tmp_path, "abc").save((1.0, 2.0, 0.5), COV, now=0.0)
    data = json.loads((tmp_path / "pose.json").read_text())
    assert "odom_calibration" not in data  # as files written before calibration
    got = PoseStore(tmp_path, "abc").load()
    assert (got.x, got.y) == (1.0, 2.0) and got.calibration is None


@pytest.mark.parametrize(
    "bad",
    [
        {"scale_error": 0.01, "rotation_scale_error": 0.0, "heading_drift": "NaN",
         "sigma": [0.0, 0.0, 0.0]},
        {"scale_error": 0.01, "rotation_scale_error": 0.0, "heading_drift": 1.0, "sigma": [1]},
        {"scale_error": 0.01, "heading_drift": 1.0, "sigma": [0.0, 0.0, 0.0]},
        [0.01, 0.0, 1.0],
    ],
)  # fmt: skip
def test_a_malformed_calibration_makes_the_file_untrusted(tmp_path, bad):
    PoseStore(tmp_path, "abc").save((1.0, 2.0, 0.5), COV, now=0.0)
    data = json.loads((tmp_path / "pose.json").read_text())
    data["odom_calibration"] = bad
    with pytest.raises(ValueError, match="odom_calibration"):
        parse(json.dumps(data))
