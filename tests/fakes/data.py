"""The real recorded data the test suite uses, all of it inside the repository.

``tests/data/`` holds three real Kinect v1 frames and the Freiburg 079 CARMEN log, and a
few outputs of our own kept as references; see ``tests/data/README.md`` for where they come
from. Nothing here reads outside ``tests/data``.
"""

from __future__ import annotations

from functools import cache
from pathlib import Path

import numpy as np

DATA = Path(__file__).resolve().parents[1] / "data"
KINECT = DATA / "kinect"
FREIBURG_LOG: Path = DATA / "carmen" / "freiburg-079-corrected.log.gz"
KINECT_FRAMES = ("ceiling", "block1", "block2")
SIM_CODE_CROP: Path = DATA / "sim" / "code_2p6px_moving.npz"


def sim_code_crop() -> np.ndarray:
    """The simulator crop of a genuine code the old mirror check judged mirrored (grey
    uint8, 132 x 132; tests/data/README.md), as a fresh writable copy."""
    with np.load(SIM_CODE_CROP, allow_pickle=False) as z:
        return np.array(z["grey"])


@cache
def _load(path: Path) -> tuple[np.ndarray, np.ndarray]:
    with np.load(path, allow_pickle=False) as z:
        rgb, depth = z["rgb"], z["depth"]
    if rgb.shape != (480, 640, 3) or rgb.dtype != np.uint8:
        raise ValueError(f"{path}: rgb is {rgb.shape} {rgb.dtype}, not (480, 640, 3) uint8")
    if depth.shape != (480, 640) or depth.dtype != np.uint16:
        raise ValueError(f"{path}: depth is {depth.shape} {depth.dtype}, not (480, 640) uint16")
    rgb.setflags(write=False)
    depth.setflags(write=False)
    return rgb, depth


def kinect_frame(name: str = "ceiling") -> tuple[np.ndarray, np.ndarray]:
    """``(rgb, raw_depth)`` of one real Kinect v1 frame, as fresh writable copies.

    ``rgb`` is (480, 640, 3) uint8; ``raw_depth`` is (480, 640) uint16 raw 11-bit values,
    2047 = no reading. ``name`` is one of :data:`KINECT_FRAMES`. Raises
    :class:`FileNotFoundError` naming the path if the file is missing, and
    :class:`ValueError` for a name that would point outside ``tests/data/kinect``.
    """
    path = (KINECT / f"{name}.npz").resolve()
    if path.parent != KINECT:
        raise ValueError(f"Kinect frame name {name!r} leaves {KINECT}")
    if not path.is_file():
        raise FileNotFoundError(f"real Kinect frame not found: {path}")
    rgb, depth = _load(path)
    return rgb.copy(), depth.copy()
