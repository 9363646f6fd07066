"""Kidnapped, or in a rearranged room? Beams that pass through mapped walls tell them apart.

A cart, a person or a moved sofa stands *in front of* the mapped walls: at the true pose it
makes beams shorter than the map allows, never longer. A beam that ends well beyond a mapped
obstacle contradicts the pose itself. :func:`see_through` counts, at one pose, the beams of
the scans that cross an obstacle cell more than ``margin`` before their end point; AMCL
injects recovery particles only while that share stays high (docs/localization.md §Kidnapping).
Pure and vectorised over beams and ray samples.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

from edgeloc.core.map import OccupancyMap

OBSTACLE = 65  # occupancy from which a cell is an obstacle (as the sensor model's map)
STEP_CELLS = 0.5  # ray samples per cell: a one-cell wall is not stepped over


@functools.lru_cache(maxsize=4)
def _walls(grid: OccupancyMap) -> NDArray[np.bool_]:
    """The obstacle cells with a one-cell free border, flattened (off-map samples land on
    it). One per map: the map is immutable."""
    h, w = grid.shape
    padded = np.zeros((h + 2, w + 2), dtype=bool)
    padded[1:-1, 1:-1] = grid.occupancy >= OBSTACLE
    padded.setflags(write=False)
    return padded


def see_through(
    grid: OccupancyMap,
    pose: ArrayLike,
    scans: Sequence[tuple[tuple[float, float], NDArray[np.float32]]],
    margin: float,
) -> tuple[int, int]:
    """``(through, beams)``: of the ``beams`` long enough to judge, how many pass through
    an obstacle cell more than ``margin`` metres before their end point, at map ``pose``.

    ``scans`` holds, per laser, its mount position on ``base_link`` and the ``(B, 2)`` end
    points of its beams in ``base_link`` (:func:`~edgeloc.core.sensor_model.beam_endpoints`).
    Rays are sampled every half cell; cells off the map or unknown do not count as walls.
    """
    p = np.asarray(pose, dtype=np.float64)
    parts = [(np.broadcast_to(mount, ends.shape), ends) for mount, ends in scans if len(ends)]
    if not parts:
        return 0, 0
    start = np.concatenate([m for m, _ in parts]).astype(np.float64)
    end = np.concatenate([e for _, e in parts]).astype(np.float64)
    res = grid.resolution
    d = end - start
    length = np.hypot(d[:, 0], d[:, 1])
    # samples per beam, in cells, up to `margin` before the end point
    count = np.floor((length - margin) / (STEP_CELLS * res)).astype(np.int64)
    judged = count > 0
    beams = int(np.count_nonzero(judged))
    if beams == 0:
        return 0, 0
    start, d, length, count = start[judged], d[judged], length[judged], count[judged]
    # base_link → grid frame (cells): the pose, then the map origin
    ox, oy, oyaw = grid.origin
    c, s = math.cos(p[2]), math.sin(p[2])
    x0 = p[0] + c * start[:, 0] - s * start[:, 1] - ox
    y0 = p[1] + s * start[:, 0] + c * start[:, 1] - oy
    ux, uy = (c * d[:, 0] - s * d[:, 1]) / length, (s * d[:, 0] + c * d[:, 1]) / length
    if oyaw:
        co, so = math.cos(oyaw), math.sin(oyaw)
        x0, y0 = co * x0 + so * y0, -so * x0 + co * y0
        ux, uy = co * ux + so * uy, -so * ux + co * uy
    # one flat run of samples: beam b's k-th sample at (k + 1) half cells
    beam = np.repeat(np.arange(beams), count)
    k = np.arange(beam.size) - np.repeat(np.cumsum(count) - count, count) + 1
    t = k * (STEP_CELLS * res)
    walls = _walls(grid)
    h, w = walls.shape
    col = np.clip(np.floor((x0[beam] + ux[beam] * t) / res).astype(np.int64) + 1, 0, w - 1)
    row = np.clip(np.floor((y0[beam] + uy[beam] * t) / res).astype(np.int64) + 1, 0, h - 1)
    hit = walls[row, col]
    through = np.zeros(beams, dtype=bool)
    through[beam[hit]] = True
    return int(np.count_nonzero(through)), beams
