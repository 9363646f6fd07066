"""The recorder: what goes into the bag, rotation, write errors, a full queue, power cuts.

The bags are read back with rosbags' own reader (what ``ros2 bag``/Foxglove users have), and
the cut files with :mod:`edgeloc.formats.mcap_scan`, which rosbags refuses them to.
"""

from __future__ import annotations

import errno
import json
import math
import shutil
import threading
import time
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("rosbags")
from rosbags.highlevel import AnyReader
from rosbags.rosbag2 import Reader
from rosbags.rosbag2.errors import ReaderError

from edgeloc.core.map import OccupancyMap
from edgeloc.core.sensor_model import RangeScan
from edgeloc.formats import mcap_scan, rosbag
from edgeloc.runtime import config
from edgeloc.runtime.messages import FrameSample, ScanSample
from edgeloc.runtime.record import make_recorder
from edgeloc.runtime.record.bag import BagSeries, split_key
from edgeloc.runtime.telemetry import TickView, VisionEvent

GRID = OccupancyMap(np.zeros((20, 30), dtype=np.int8), 0.05, (-1.0, -0.5, 0.0))
WALL0 = 1_700_000_000.25
MOUNT = (0.25, 0.0, 0.0)


def _cfg(tmp_path: Path, **record: object):
    values = {"enabled": True, "directory": str(tmp_path / "bags"), **record}
    return config.load(None, environ={}, system_path=None, overrides={"record": values})


def _ranges(k: int) -> np.ndarray:
    r = np.round(np.linspace(0.5, 6.0, 181) * 1000.0 + k) / 1000.0  # whole millimetres
    r[7] = np.nan
    return r


class Fix:
    pose = (1.0, 2.0, 0.5)
    covariance = np.diag([0.01, 0.01, 0.001])


class Result:
    fix = Fix()


def _view(k: int, period: float = 0.1, *, frame: bool = False) -> TickView:
    t = 5.0 + k * period
    scan = RangeScan(_ranges(k), -math.pi / 2, math.radians(1.0), 8.183, MOUNT)
    vision: tuple[VisionEvent, ...] = ()
    if frame:
        rgb = np.full((48, 64, 3), (10 * k) % 256, dtype=np.uint8)
        rgb[:, :8] = (255, 0, 0)
        depth = np.full((48, 64), 700 + k, dtype=np.uint16)
        vision = (VisionEvent(FrameSample(t - 0.02, rgb, depth, False), Result(), "fuse"),)
    return TickView(
        t=t,
        wall=WALL0 + k * period + 0.003 * (k % 3),  # a wall clock that jitters: not used
        pose=np.array([0.1 * k, 0.0, 0.01 * k]),
        covariance=np.diag([0.04, 0.04, 0.01]),
        odom=np.array([0.1 * k + 1.0, 0.5, 0.01 * k]),
        scans=(ScanSample(t - 0.01, "sick", scan),),
        vision=vision,
        record={"status": "ok", "pose": [0.1 * k, 0.0, 0.0], "devices": {"sick": "up"}},
        particles=lambda: (np.zeros((4, 3)), np.full(4, 0.25)),
    )


def _record(recorder, views) -> None:
    for view in views:
        recorder.observe(view)
    recorder.close()


def _messages(bag: Path) -> dict[str, list]:
    out: dict[str, list] = {}
    with AnyReader([bag]) as reader:
        for conn, log_ns, raw in reader.messages():
            out.setdefault(conn.topic, []).append((log_ns, reader.deserialize(raw, conn.msgtype)))
    return out


def test_a_bag_holds_standard_messages_that_rosbags_reads(tmp_path):
    cfg = _cfg(tmp_path, rgb_format="png", rgb_hz=60.0, depth_hz=60.0, particles_hz=5.0)
    recorder = make_recorder(cfg, GRID)
    _record(recorder, [_view(k, frame=k % 2 == 0) for k in range(20)])
    assert recorder.status()["write_errors"] == 0 and recorder.status()["dropped"] == 0
    (bag,) = (Path(p) for p in recorder.counters.bags)
    with Reader(bag) as reader:
        types = {c.topic: c.msgtype for c in reader.connections}
    assert types == {
        "/edgeloc/config": "std_msgs/msg/String",
        "/edgeloc/scan_layout": "std_msgs/msg/String",
        "/tf_static": "tf2_msgs/msg/TFMessage",
        "/tf": "tf2_msgs/msg/TFMessage",
        "/sick/scan": "sensor_msgs/msg/LaserScan",
        "/odom": "nav_msgs/msg/Odometry",
        "/amcl_pose": "geometry_msgs/msg/PoseWithCovarianceStamped",
        "/landmark_fix": "geometry_msgs/msg/PoseWithCovarianceStamped",
        "/particle_cloud": "nav2_msgs/msg/ParticleCloud",
        "/diagnostics": "diagnostic_msgs/msg/DiagnosticArray",
        "/camera/rgb/image_raw/compressed": "sensor_msgs/msg/CompressedImage",
        "/camera/depth/image_raw": "sensor_msgs/msg/Image",
    }
    got = _messages(bag)
    (_, config_msg), *_ = got["/edgeloc/config"]
    body = json.loads(config_msg.data)
    assert body["format"] == rosbag.FORMAT and body["map_sha256"] == rosbag.grid_sha256(GRID)
    effective = tmp_path / "effective.toml"
    effective.write_text(body["config_toml"])
    assert config.load(effective, environ={}, system_path=None).record.enabled  # loads back
    origin = body["origin_ns"]
    assert origin == round(WALL0 * 1e9)
    # times: the loop clock anchored at the first tick, to the nanosecond (not the jittery wall)
    scans = got["/sick/scan"]
    assert len(scans) == 20
    for k, (log_ns, scan) in enumerate(scans):
        assert log_ns == origin + round(k * 0.1 * 1e9)
        stamp = scan.header.stamp.sec * 10**9 + scan.header.stamp.nanosec
        assert stamp == log_ns - 10_000_000  # the scan's own time, 10 ms before its tick
        assert scan.header.frame_id == "sick_laser"
        np.testing.assert_array_equal(scan.ranges, _ranges(k).astype(np.float32))
    odom = [m for _, m in got["/odom"]]
    assert odom[3].pose.pose.position.x == pytest.approx(1.3)
    assert (odom[3].header.frame_id, odom[3].child_frame_id) == ("odom", "base_link")
    (_, static), *_ = [m for m in got["/tf_static"] if len(m[1].transforms) == 3]
    frames = {t.child_frame_id: t for t in static.transforms}
    assert set(frames) == {"sick_laser", "camera_rgb_optical_frame", "camera_depth_optical_frame"}
    assert frames["sick_laser"].transform.translation.x == pytest.approx(0.25)
    tf = got["/tf"][3][1]
    assert [(t.header.frame_id, t.child_frame_id) for t in tf.transforms] == [
        ("map", "odom"),
        ("odom", "base_link"),
    ]
    # decimated frames: every other tick had one, all recorded at 60 Hz; PNG is lossless
    import cv2

    images = got["/camera/rgb/image_raw/compressed"]
    assert len(images) == 10 and images[0][1].format == "rgb8; png compressed bgr8"
    decoded = cv2.imdecode(np.asarray(images[1][1].data), cv2.IMREAD_COLOR)
    assert tuple(decoded[0, 0]) == (0, 0, 255) and decoded[0, 20, 0] == 20  # BGR on disk
    depth = got["/camera/depth/image_raw"][2][1]
    assert (depth.encoding, depth.width, depth.height, depth.step) == ("16UC1", 64, 48, 128)
    assert np.frombuffer(bytes(depth.data), "<u2")[0] == 704
    assert len(got["/landmark_fix"]) == 10 and len(got["/diagnostics"]) == 2
    statuses = {s.name for s in got["/diagnostics"][0][1].status}
    assert "edgeloc: record" in statuses and "edgeloc: localization" in statuses
    assert len(got["/particle_cloud"]) == 10  # 5 Hz over 2 s


def test_ranges_and_layout_come_back_as_the_loop_had_them(tmp_path):
    recorder = make_recorder(_cfg(tmp_path), GRID)
    _record(recorder, [_view(k) for k in range(3)])
    data = rosbag.read_bag(recorder.counters.bags[0])
    scans = data.scans["/sick/scan"]
    np.testing.assert_array_equal(scans[2].ranges, _ranges(2))  # float64, bit for bit
    assert scans[0].angle_increment == math.radians(1.0)
    assert data.recorded_mounts["/sick/scan"] == MOUNT
    assert data.mount("sick_laser", "base_link")[:3] == pytest.approx(MOUNT)


def test_topics_and_rates_are_configurable(tmp_path):
    cfg = _cfg(tmp_path, topics=["scans", "odometry"], rgb_hz=0.0)
    recorder = make_recorder(cfg, GRID)
    _record(recorder, [_view(k, frame=True) for k in range(5)])
    got = _messages(Path(recorder.counters.bags[0]))
    assert set(got) == {"/edgeloc/config", "/edgeloc/scan_layout", "/tf_static", "/tf",
                        "/sick/scan", "/odom"}  # fmt: skip
    assert all(len(m.transforms) == 1 for _, m in got["/tf"])  # odom -> base_link only
    with pytest.raises(config.ConfigError, match="topics"):
        _cfg(tmp_path, topics=["scans", "lidar"])


def test_bags_rotate_at_max_bytes_each_one_replayable_and_old_ones_deleted(tmp_path):
    cfg = _cfg(tmp_path, max_bytes=1 << 16, max_files=3, rgb_format="png", rgb_hz=60.0)
    recorder = make_recorder(cfg, GRID)
    _record(recorder, [_view(k, frame=True) for k in range(120)])
    status = recorder.status()
    assert status["bags"] >= 5 and status["deleted"] == status["bags"] - 3
    kept = sorted((tmp_path / "bags").iterdir(), key=split_key)
    assert [p.name for p in kept] == [Path(p).name for p in recorder.counters.bags[-3:]]
    total = 0
    for bag in kept:
        data = rosbag.read_bag(bag)
        assert data.recording is not None and data.problems == []  # config in every split
        assert "sick_laser" in data.static  # so is the laser's mount
        total += len(data.scans["/sick/scan"])
        size = sum(f.stat().st_size for f in bag.iterdir())
        assert size < (1 << 16) + 40_000  # the limit, overshot by at most one tick's messages
    assert total < 120


def test_earlier_runs_count_towards_max_files(tmp_path):
    bags = tmp_path / "bags"
    for name in ("edgeloc-20240101-000000_0", "edgeloc-20240101-000000_1", "notes"):
        (bags / name).mkdir(parents=True)
    recorder = make_recorder(_cfg(tmp_path, max_files=2), GRID, name="edgeloc-20250101-000000")
    _record(recorder, [_view(k) for k in range(3)])
    assert sorted(p.name for p in bags.iterdir()) == [
        "edgeloc-20240101-000000_1",
        "edgeloc-20250101-000000_0",
        "notes",  # not a bag of ours: never deleted
    ]


class FullDisk(BagSeries):
    """A stick that fills up after ``room`` bytes."""

    room = 60_000

    def write(self, record):
        if self.total_bytes() + len(record.data) > self.room:
            raise OSError(errno.ENOSPC, "No space left on device")
        super().write(record)


def test_a_full_disk_is_counted_and_stops_recording_not_the_loop(tmp_path, caplog):
    recorder = make_recorder(_cfg(tmp_path, chunk_s=0.5), GRID, series=FullDisk)
    for k in range(200):
        t0 = time.perf_counter()
        recorder.observe(_view(k))
        assert time.perf_counter() - t0 < 0.05  # the loop thread never waits for the disk
    recorder.close()
    status = recorder.status()
    assert status["write_errors"] == 1 and not status["recording"]
    assert "No space left on device" in status["failure"]
    assert "recording stopped" in caplog.text
    data = rosbag.read_bag(recorder.counters.bags[0])  # what was written before is readable
    assert 0 < len(data.scans["/sick/scan"]) < 200


def test_a_full_queue_drops_the_oldest_ticks_and_counts_them(tmp_path):
    release = threading.Event()

    class Stuck(BagSeries):
        def write(self, record):
            release.wait(10.0)
            super().write(record)

    recorder = make_recorder(_cfg(tmp_path, queue_size=4), GRID, series=Stuck)
    t0 = time.perf_counter()
    for k in range(50):
        recorder.observe(_view(k))
    assert time.perf_counter() - t0 < 1.0
    release.set()
    recorder.close()
    status = recorder.status()
    assert status["dropped"] >= 40 and status["write_errors"] == 0
    data = rosbag.read_bag(recorder.counters.bags[0])
    assert data.scans["/sick/scan"][-1].stamp_ns == round(WALL0 * 1e9) + round(4.9e9) - 10**7


def _cut_recording(tmp_path: Path) -> tuple[Path, Path]:
    """A recording whose writer was never closed (no summary, no footer), as a power cut
    leaves it, and the path of its .mcap file."""
    cfg = _cfg(tmp_path, chunk_s=0.5)
    recorder = make_recorder(cfg, GRID)
    for k in range(40):  # 4 s of ticks: chunks closed and synced every 0.5 s
        recorder.observe(_view(k))
    deadline = time.monotonic() + 10.0
    while recorder.status()["ticks"] != 40 or not recorder.queue.empty():
        assert time.monotonic() < deadline
        time.sleep(0.01)
    time.sleep(0.2)
    bag = Path(recorder.counters.bags[0])
    (mcap,) = bag.glob("*.mcap")
    cut = tmp_path / "cut" / bag.name
    cut.mkdir(parents=True)
    shutil.copy(mcap, cut / mcap.name)  # what is on the disk now: no metadata.yaml either
    recorder.close()
    return cut, cut / mcap.name


def test_a_recording_cut_by_power_loss_reads_up_to_its_last_complete_chunk(tmp_path):
    cut, mcap = _cut_recording(tmp_path)
    assert not (cut / "metadata.yaml").exists()
    with pytest.raises(ReaderError, match="magic"):
        Reader(mcap).open()  # rosbags refuses a file without its footer
    data = rosbag.read_bag(cut)
    assert "read record by record" in data.storage
    (problem,) = data.problems
    assert "no footer" in problem and str(mcap) in problem
    scans = data.scans["/sick/scan"]
    assert 30 <= len(scans) < 40  # all but the last (unsynced) chunk
    np.testing.assert_array_equal(scans[-1].ranges, _ranges(len(scans) - 1))
    # cut once more, inside a chunk: the chunk before it is the last one read
    size = mcap.stat().st_size
    scan = mcap_scan.Scan(mcap)
    offsets = []
    with open(mcap, "rb") as fh:
        fh.seek(8)
        while True:
            at = fh.tell()
            head = fh.read(9)
            if len(head) < 9:
                break
            offsets.append((at, head[0]))
            fh.seek(int.from_bytes(head[1:], "little"), 1)
    chunks = [at for at, op in offsets if op == mcap_scan.OP_CHUNK]
    assert len(chunks) >= 4 and list(scan)
    mcap.write_bytes(mcap.read_bytes()[: chunks[3] + 100])
    assert mcap.stat().st_size < size
    data = rosbag.read_bag(mcap)
    (problem,) = data.problems
    assert f"chunk record at offset {chunks[3]}: cut short" in problem
    assert 0 < len(data.scans["/sick/scan"]) < len(scans)


def test_static_transforms_round_trip_any_rotation():
    from edgeloc.core.geometry import se3_from_xyz_rpy
    from edgeloc.runtime.ros2 import convert
    from edgeloc.runtime.ros2.typestore import deserialize, serialize

    rng = np.random.default_rng(4)
    for _ in range(50):
        t = se3_from_xyz_rpy(rng.normal(size=3), rng.uniform(-math.pi, math.pi, 3))
        message = convert.static_transforms(123, [("base_link", "x", t)])
        back = deserialize(serialize(message), "tf2_msgs/msg/TFMessage").transforms[0]
        np.testing.assert_allclose(rosbag.matrix_of(back.transform), t, atol=1e-12)
        assert back.header.stamp.nanosec == 123 and back.child_frame_id == "x"
    for yaw in (0.0, math.pi, -math.pi / 2):  # the w = 0 and trace < 0 branches
        t = se3_from_xyz_rpy([0, 0, 0], [math.pi, 0.0, yaw])
        q = convert.quaternion_of_matrix(t[:3, :3])
        assert math.isclose(math.hypot(*q), 1.0) and q[3] >= 0.0
