"""The last good pose on flash: atomic, validated, rarely written.

:meth:`PoseStore.maybe_save` writes ``pose.json`` (temp file, ``fsync``, previous kept as
``pose.json.prev``, ``os.replace``, directory ``fsync``) at most every ``min_interval_s`` and
only after the robot moved; failures are logged and counted, never raised. The learnt
odometry errors (``calibration()``, :mod:`edgeloc.core.odom_calibration`) are saved with the
pose; files without them still load.
:meth:`PoseStore.load` returns the newest file that parses, is finite and was saved on this
map (SHA-256), else ``None`` with a warning. Design notes: docs/runtime.md §Pose store.
"""

from __future__ import annotations

import json
import logging
import math
import os
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from edgeloc.core.odom_calibration import OdometryErrors

log = logging.getLogger(__name__)

FILE_NAME = "pose.json"
VERSION = 1
CALIBRATION_KEYS = ("scale_error", "rotation_scale_error", "heading_drift")

#: the odometry calibration to save: the estimates and one standard deviation of each
Calibration = tuple[OdometryErrors, OdometryErrors]


@dataclass(frozen=True)
class SavedPose:
    x: float
    y: float
    yaw: float
    covariance: np.ndarray  # 3x3
    map_sha256: str
    wall_time: float
    calibration: Calibration | None = None  # absent in files from before calibration

    def inflated(self, sigma_xy: float, sigma_yaw: float) -> np.ndarray:
        """The stored covariance widened for the time the robot may have been pushed."""
        return self.covariance + np.diag([sigma_xy**2, sigma_xy**2, sigma_yaw**2])


class PoseStore:
    def __init__(
        self,
        directory: str | os.PathLike[str],
        map_sha256: str,
        *,
        min_interval_s: float = 30.0,
        min_move_m: float = 0.25,
        min_turn_rad: float = 0.2,
        calibration: Callable[[], Calibration | None] | None = None,
    ) -> None:
        self.directory = Path(directory)
        self.path = self.directory / FILE_NAME
        self.map_sha256 = map_sha256
        self.min_interval_s = min_interval_s
        self.min_move_m = min_move_m
        self.min_turn_rad = min_turn_rad
        self.calibration = calibration
        self.writes = 0
        self.write_errors = 0
        self._last_time: float | None = None
        self._last_pose: tuple[float, float, float] | None = None

    # ------------------------------------------------------------------ writing

    def due(self, pose: tuple[float, float, float], now: float) -> bool:
        """Whether ``maybe_save`` would write now."""
        if self._last_time is None or self._last_pose is None:
            return True
        if now - self._last_time < self.min_interval_s:
            return False
        dx = pose[0] - self._last_pose[0]
        dy = pose[1] - self._last_pose[1]
        dyaw = (pose[2] - self._last_pose[2] + math.pi) % (2 * math.pi) - math.pi
        return math.hypot(dx, dy) >= self.min_move_m or abs(dyaw) >= self.min_turn_rad

    def maybe_save(self, pose: tuple[float, float, float], cov: np.ndarray, now: float) -> bool:
        return self.save(pose, cov, now) if self.due(pose, now) else False

    def save(self, pose: tuple[float, float, float], cov: np.ndarray, now: float) -> bool:
        """Write atomically now. Failures are logged and counted, never raised: a full or
        read-only state partition must not stop localization."""
        record = {
            "version": VERSION,
            "frame_id": "map",
            "map_sha256": self.map_sha256,
            "x": float(pose[0]),
            "y": float(pose[1]),
            "yaw": float(pose[2]),
            "covariance": [float(v) for v in np.asarray(cov, dtype=float).reshape(9)],
            "wall_time": time.time(),
        }
        calibration = self.calibration() if self.calibration is not None else None
        if calibration is not None:
            record["odom_calibration"] = calibration_record(*calibration)
        try:
            self.directory.mkdir(parents=True, exist_ok=True)
            tmp = self.path.with_name(f".{FILE_NAME}.{os.getpid()}.tmp")
            with open(tmp, "w") as fh:
                json.dump(record, fh)
                fh.flush()
                os.fsync(fh.fileno())
            if self.path.exists():
                # Keep the previous record through a second name, so pose.json itself
                # exists at every instant (a rename away would leave a gap a power cut
                # could hit).
                prev_tmp = self.path.with_name(f".{FILE_NAME}.prev.tmp")
                prev_tmp.unlink(missing_ok=True)
                try:
                    os.link(self.path, prev_tmp)
                except OSError:  # no hard links (e.g. vfat): copy instead
                    prev_tmp.write_bytes(self.path.read_bytes())
                os.replace(prev_tmp, self.path.with_name(FILE_NAME + ".prev"))
            os.replace(tmp, self.path)
            dir_fd = os.open(self.directory, os.O_RDONLY)
            try:
                os.fsync(dir_fd)
            finally:
                os.close(dir_fd)
        except OSError as exc:
            self.write_errors += 1
            log.warning("cannot save pose to %s: %s", self.path, exc)
            return False
        self.writes += 1
        self._last_time = now
        self._last_pose = (float(pose[0]), float(pose[1]), float(pose[2]))
        return True

    # ------------------------------------------------------------------ reading

    def load(self) -> SavedPose | None:
        """The newest trustworthy saved pose, or None (with a warning saying why)."""
        for path in (self.path, self.path.with_name(FILE_NAME + ".prev")):
            if not path.exists():
                continue
            try:
                saved = parse(path.read_text())
            except (OSError, ValueError) as exc:
                log.warning("ignoring saved pose %s: %s", path, exc)
                continue
            if saved.map_sha256 != self.map_sha256:
                log.warning("ignoring saved pose %s: it was saved on another map", path)
                continue
            return saved
        return None


def parse(text: str) -> SavedPose:
    """Validate a pose file's content; raises ValueError saying what is wrong."""
    try:
        data = json.loads(text)
    except json.JSONDecodeError as exc:
        raise ValueError(f"not JSON ({exc.msg} at line {exc.lineno})") from exc
    except RecursionError as exc:
        raise ValueError("not a pose record (nested too deeply)") from exc
    if not isinstance(data, dict) or data.get("version") != VERSION:
        raise ValueError(f"not a version-{VERSION} pose record")
    try:
        x, y, yaw = (float(data[k]) for k in ("x", "y", "yaw"))
        if not isinstance(data["covariance"], list):
            raise TypeError("covariance is not a list")
        cov = np.array([float(v) for v in data["covariance"]], dtype=float)
        sha, wall = str(data["map_sha256"]), float(data["wall_time"])
    except (KeyError, TypeError, ValueError, OverflowError) as exc:
        raise ValueError(f"missing or malformed field ({exc})") from exc
    if (
        cov.shape != (9,)
        or not np.all(np.isfinite(cov))
        or not all(map(math.isfinite, (x, y, yaw)))
    ):
        raise ValueError("non-finite pose or covariance, or covariance not 3x3")
    cov = cov.reshape(3, 3)
    if not np.allclose(cov, cov.T) or np.any(np.linalg.eigvalsh(cov) < -1e-12):
        raise ValueError("covariance is not symmetric positive semi-definite")
    return SavedPose(x, y, yaw, cov, sha, wall, parse_calibration(data.get("odom_calibration")))


def calibration_record(errors: OdometryErrors, sigma: OdometryErrors) -> dict[str, Any]:
    """The JSON form of the odometry calibration (heading drift in deg/m)."""
    out: dict[str, Any] = {k: float(getattr(errors, k)) for k in CALIBRATION_KEYS}
    out["sigma"] = [float(getattr(sigma, k)) for k in CALIBRATION_KEYS]
    return out


def parse_calibration(data: Any) -> Calibration | None:
    """The saved odometry calibration, or None if the file has none; raises ValueError if
    it is malformed or not finite (the file is then not trusted, as for the pose)."""
    if data is None:
        return None
    try:
        if not isinstance(data, dict) or not isinstance(data["sigma"], list):
            raise TypeError("not an object with a sigma list")
        values = [float(data[k]) for k in CALIBRATION_KEYS]
        sigma = [float(v) for v in data["sigma"]]
    except (KeyError, TypeError, ValueError, OverflowError) as exc:
        raise ValueError(f"malformed odom_calibration ({exc})") from exc
    if len(sigma) != 3 or not all(map(math.isfinite, values + sigma)) or min(sigma) < 0:
        raise ValueError("odom_calibration: non-finite or negative values, or sigma not 3 long")
    return OdometryErrors(*values), OdometryErrors(*sigma)


def files_sha256(*paths: str | os.PathLike[str]) -> str:
    """Identity of a map: one SHA-256 over its files (the YAML and its image)."""
    import hashlib

    h = hashlib.sha256()
    for path in paths:
        h.update(Path(path).read_bytes())
    return h.hexdigest()
