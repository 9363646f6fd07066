"""Odometry motion model (Thrun et al. Table 5.6; Nav2's ``DifferentialMotionModel``).

:func:`decompose` splits the increment between two odometry poses into ``rot1``, a
translation and ``rot2``; :func:`sample_motion` moves every particle by it with zero-mean
Gaussian noise scaled by ``alpha1…alpha4``, vectorised, drawing from the injected Generator.
Backward moves are not mistaken for half turns. Notes: docs/localization.md §Motion model.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike, NDArray

# Below this translation the heading of travel is meaningless (Nav2 uses 1 cm too).
MIN_TRANSLATION = 0.01


def _wrap(a: float) -> float:
    return (a + math.pi) % (2.0 * math.pi) - math.pi


def decompose(odom_old: ArrayLike, odom_new: ArrayLike) -> tuple[float, float, float]:
    """``(rot1, trans, rot2)`` of the move between two odometry poses."""
    x0, y0, t0 = np.asarray(odom_old, dtype=np.float64).tolist()
    x1, y1, t1 = np.asarray(odom_new, dtype=np.float64).tolist()
    c, s = math.cos(t0), math.sin(t0)
    dx, dy = c * (x1 - x0) + s * (y1 - y0), -s * (x1 - x0) + c * (y1 - y0)
    trans = math.hypot(dx, dy)
    rot1 = math.atan2(dy, dx) if trans >= MIN_TRANSLATION else 0.0
    rot2 = _wrap(t1 - t0 - rot1)
    return rot1, trans, rot2


def _noise_angle(rot: float) -> float:
    return min(abs(_wrap(rot)), abs(_wrap(rot - math.pi)))


def noise_std(
    rot1: float, trans: float, rot2: float, alphas: tuple[float, float, float, float]
) -> tuple[float, float, float]:
    """Standard deviations of the ``rot1``, ``trans`` and ``rot2`` noise."""
    a1, a2, a3, a4 = alphas
    r1, r2 = _noise_angle(rot1), _noise_angle(rot2)
    return (
        math.sqrt(a1 * r1 * r1 + a2 * trans * trans),
        math.sqrt(a3 * trans * trans + a4 * (r1 * r1 + r2 * r2)),
        math.sqrt(a1 * r2 * r2 + a2 * trans * trans),
    )


def sample_motion(
    particles: ArrayLike,
    odom_old: ArrayLike,
    odom_new: ArrayLike,
    alphas: tuple[float, float, float, float],
    rng: np.random.Generator,
) -> NDArray[np.float64]:
    """Move every particle ``(N, 3)`` by the odometry increment, with sampled noise."""
    p = np.asarray(particles, dtype=np.float64)
    rot1, trans, rot2 = decompose(odom_old, odom_new)
    s1, st, s2 = noise_std(rot1, trans, rot2, alphas)
    n = p.shape[0]
    noise = rng.standard_normal((3, n))
    # In place on the noise rows: heading of travel, travelled distance, final turn.
    heading = noise[0]
    heading *= -s1
    heading += p[:, 2]
    heading += rot1
    trans_hat = noise[1]
    trans_hat *= -st
    trans_hat += trans
    out = np.empty_like(p)
    step = np.cos(heading)
    step *= trans_hat
    np.add(p[:, 0], step, out=out[:, 0])
    np.sin(heading, out=step)
    step *= trans_hat
    np.add(p[:, 1], step, out=out[:, 1])
    turn = noise[2]
    turn *= -s2
    turn += heading
    turn += rot2 + math.pi
    np.remainder(turn, 2.0 * math.pi, out=turn)
    np.subtract(turn, math.pi, out=out[:, 2])  # wrapped into [-pi, pi), as wrap_angle
    return out
