"""The aperture problem: directions a scan does not constrain, from the scan's own geometry.

A beam ending on a flat surface pins the pose along that surface's normal only. Summing
``n nᵀ`` over the beams whose end points lie on a straight stretch (both neighbours in
line) gives :func:`scan_information`, a 2x2 matrix in "beams' worth" of constraint, where
a corner (door jamb, pillar, a wall's end) counts in every direction; along a plain
corridor every normal points across it and the along-track eigenvalue is about zero.
:func:`weak_direction` returns that direction (map frame) when fewer than ``min_beams`` beams
constrain it. :func:`along_moments` and :func:`match_along` measure and restore a cloud's
mean and spread along it: the filter keeps there what its motion model predicted, since the
weights can only move the cloud along it by accident (heading noise favours the particles
that travelled less) and resampling adds a random walk of spread / sqrt(N) per update.
Pure numpy, no I/O. Notes: docs/localization.md §Consistency.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

Array = NDArray[np.float64]

#: neighbouring end points count as one straight surface when the two segments they form
#: turn by less than this (corners, door jambs and range jumps give no normal)
STRAIGHT_COS = math.cos(math.radians(20.0))
#: ... and neither segment is longer than this (m): a jump to a far surface is no surface
MAX_SEGMENT_M = 1.5
#: a corner needs both segments at least this long (m): range noise turns the short ones
#: between beams 3° apart on a wall 1 m away (5 cm) by 20° now and then
MIN_CORNER_SEGMENT_M = 0.15


_BREAK = np.full((1, 2), np.nan, dtype=np.float32)  # between scans: NaN fails every test


def _tangents(ends: ArrayLike) -> tuple[NDArray, NDArray, int]:
    """x and y of ``p[i+1] - p[i-1]`` at the end points on a straight stretch, and how
    many end points are corners (both neighbours near, but the surface turns: a door jamb,
    a pillar). The filter calls this every update: few numpy calls, no square roots."""
    p = np.asarray(ends)
    x, y = p[:, 0], p[:, 1]
    dx, dy = x[1:] - x[:-1], y[1:] - y[:-1]
    l2 = dx * dx + dy * dy
    ax, ay, bx, by = dx[:-1], dy[:-1], dx[1:], dy[1:]
    dot = ax * bx + ay * by
    la, lb = l2[:-1], l2[1:]
    near = (np.maximum(la, lb) <= MAX_SEGMENT_M**2) & (np.minimum(la, lb) > 0)
    straight = (dot > 0) & (dot * dot >= STRAIGHT_COS**2 * la * lb)
    ok = near & straight
    corner = near & ~straight & (np.minimum(la, lb) >= MIN_CORNER_SEGMENT_M**2)
    return (ax + bx)[ok], (ay + by)[ok], int(np.count_nonzero(corner))


def surface_normals(ends: ArrayLike) -> Array:
    """Unit normals ``(M, 2)`` at the end points ``(B, 2)`` (in scan order) that lie on a
    straight stretch with both neighbours; in the frame of ``ends``."""
    tx, ty, _ = _tangents(ends)
    length = np.hypot(tx, ty).astype(np.float64)
    return np.column_stack([-ty, tx]).astype(np.float64) / length[:, None]


def scan_information(scans_ends: Sequence[ArrayLike], yaw: float = 0.0) -> Array:
    """``Σ n nᵀ`` over the surface normals of every scan's end points (each ``(B, 2)`` in
    ``base_link``), plus the identity for every corner (it pins both directions), rotated
    into the map frame by the robot's ``yaw``."""
    parts: list[ArrayLike] = []
    for ends in scans_ends:
        parts += [ends, _BREAK]
    tx, ty, corners = _tangents(np.concatenate(parts) if parts else _BREAK)
    inv = 1.0 / (tx * tx + ty * ty)
    sxx = float((ty * ty) @ inv)  # n = (-ty, tx) / |t|
    sxy = -float((tx * ty) @ inv)
    syy = tx.size - sxx + corners
    sxx += corners
    c, s = math.cos(yaw), math.sin(yaw)
    r = np.array([[c, -s], [s, c]])
    return r @ np.array([[sxx, sxy], [sxy, syy]]) @ r.T


def weak_direction(info: ArrayLike, min_beams: float) -> Array | None:
    """The unit direction (map frame) that fewer than ``min_beams`` beams' worth of normals
    constrain while the other one is constrained; None when both are (or neither is)."""
    (a, b), (_, c) = np.asarray(info, dtype=np.float64).tolist()
    half = 0.5 * (a + c)
    root = math.sqrt(0.25 * (a - c) ** 2 + b * b)
    low, high = half - root, half + root
    if low >= min_beams or high < min_beams:
        return None
    # Eigenvector of the smaller eigenvalue, from the row with the larger entries.
    x, y = (b, low - a) if abs(low - a) + abs(b) >= abs(low - c) + abs(b) else (low - c, b)
    norm = math.hypot(x, y)
    if norm == 0.0:  # isotropic below: any direction; not a corridor
        return None
    x, y = x / norm, y / norm
    return np.array([x, y]) if x > 0 or (x == 0 and y > 0) else np.array([-x, -y])


def along_moments(
    poses: ArrayLike, weights: ArrayLike, direction: ArrayLike
) -> tuple[float, float]:
    """Weighted mean and variance of the poses' positions projected on ``direction``."""
    p = np.asarray(poses, dtype=np.float64)
    w = np.asarray(weights, dtype=np.float64)
    u = np.asarray(direction, dtype=np.float64)
    a = p[:, 0] * u[0] + p[:, 1] * u[1]
    w = w / w.sum()
    mean = float(w @ a)
    return mean, float(w @ (a - mean) ** 2)


def match_along(
    poses: ArrayLike, weights: ArrayLike | None, direction: ArrayLike, mean: float, variance: float
) -> Array:
    """``poses`` moved along ``direction`` only, so that their projections on it have the
    (``weights``-weighted; None: equal) ``mean`` and ``variance``: the spread is scaled, or
    left alone when it is zero."""
    p = np.array(poses, dtype=np.float64)
    u = np.asarray(direction, dtype=np.float64)
    a = p[:, 0] * u[0] + p[:, 1] * u[1]
    if weights is None:
        own_mean = float(a.mean())
        own_var = float(a.var())
    else:
        w = np.asarray(weights, dtype=np.float64)
        w = w / w.sum()
        own_mean = float(w @ a)
        own_var = float(w @ (a - own_mean) ** 2)
    scale = math.sqrt(variance / own_var) if own_var > 0 else 1.0
    shift = mean + (a - own_mean) * scale - a
    p[:, 0] += shift * u[0]
    p[:, 1] += shift * u[1]
    return p
