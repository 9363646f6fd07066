"""The landmark observation model of the ``particles`` fusion policy (pure, vectorised).

A fix is the robot pose one camera frame's codes give, with the vision's measurement
covariance. :func:`observation_covariance` adds what the vision cannot see, per code and
carried to the robot by the geometry (:class:`CodeView`): the code's placement error (a code
hung δ off in yaw moves the robot by δ × its horizontal distance) and a tilt of the camera's
line of sight (robot roll/pitch, mount calibration), which moves the code's apparent position
by ``range × ε`` across and ``range × ε / cos(view angle)`` along the floor. So the
covariance grows with range and viewing angle. :func:`log_likelihood` scores poses ``(N, 3)``
against a fix: a Gaussian mixed with an outlier term, so that one bad fix cannot zero the
cloud. Why: docs/localization.md §Landmarks inside the filter.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from edgeloc.core.geometry import angle_diff

Array = NDArray[np.float64]


@dataclass(frozen=True)
class CodeView:
    """Where one code of a fix was seen from: the robot's offset from the code in the map
    (metres, x and y) and the camera's line of sight to it (range in metres, viewing angle
    off the code's normal, i.e. off the vertical, in radians)."""

    offset_x: float
    offset_y: float
    range_m: float
    view_rad: float


@dataclass(frozen=True)
class ModelSigmas:
    """The error sources the vision's covariance leaves out (one code)."""

    placement_xy_m: float  # code position as hung against its payload (each axis)
    placement_yaw_rad: float  # code heading as hung against its payload
    tilt_rad: float  # camera line of sight: robot roll/pitch on the floor, mount calibration


def code_view(
    robot_pose: ArrayLike, code_xyz: ArrayLike, camera_xyz: ArrayLike = (0.0, 0.0, 0.0)
) -> CodeView:
    """The :class:`CodeView` of a code at map point ``code_xyz`` seen by a camera at
    ``camera_xyz`` in ``base_link`` of a robot at ``robot_pose`` (x, y, yaw)."""
    x, y, yaw = (float(v) for v in np.asarray(robot_pose, dtype=np.float64)[:3])
    cx, cy, cz = (float(v) for v in np.asarray(camera_xyz, dtype=np.float64)[:3])
    lx, ly, lz = (float(v) for v in np.asarray(code_xyz, dtype=np.float64)[:3])
    c, s = math.cos(yaw), math.sin(yaw)
    camera_x, camera_y = x + c * cx - s * cy, y + s * cx + c * cy
    across = math.hypot(lx - camera_x, ly - camera_y)
    up = lz - cz
    return CodeView(x - lx, y - ly, math.hypot(across, up), math.atan2(across, max(up, 1e-6)))


def code_covariance(view: CodeView, sigmas: ModelSigmas) -> Array:
    """3x3 robot-pose covariance of one code's placement and line-of-sight errors.

    Placement: the code is off by ``(dx, dy, dθ)`` about its centre, so the robot pose it
    implies is off by ``(dx − dθ·oy, dy + dθ·ox, dθ)`` with ``o`` the robot's offset from the
    code. Tilt: an error ε in the line of sight moves the code's floor position by
    ``r ε / cos(view)`` towards or away from the robot and ``r ε`` across.
    """
    ox, oy = view.offset_x, view.offset_y
    jac = np.array([[1.0, 0.0, -oy], [0.0, 1.0, ox], [0.0, 0.0, 1.0]])
    placement = np.diag(
        [sigmas.placement_xy_m**2, sigmas.placement_xy_m**2, sigmas.placement_yaw_rad**2]
    )
    cov = jac @ placement @ jac.T
    along = view.range_m * sigmas.tilt_rad / max(math.cos(view.view_rad), 0.2)
    across = view.range_m * sigmas.tilt_rad
    d = math.hypot(ox, oy)
    u = np.array([ox / d, oy / d]) if d > 1e-9 else np.array([1.0, 0.0])
    v = np.array([-u[1], u[0]])
    cov[:2, :2] += along**2 * np.outer(u, u) + across**2 * np.outer(v, v)
    return cov


def observation_covariance(
    fix_covariance: ArrayLike, views: Sequence[CodeView], sigmas: ModelSigmas
) -> Array:
    """The fix's covariance plus the model's: the per-code covariances of
    :func:`code_covariance` combined as independent measurements (information sum). Without
    views (geometry unknown) the code is taken as seen from straight below."""
    per_code = [code_covariance(v, sigmas) for v in views] or [
        code_covariance(CodeView(0.0, 0.0, 0.0, 0.0), sigmas)
    ]
    info = sum(np.linalg.inv(c) for c in per_code)
    model = np.linalg.inv(info)
    cov = np.asarray(fix_covariance, dtype=np.float64) + model
    return 0.5 * (cov + cov.T)


def mahalanobis2(poses: ArrayLike, mean: ArrayLike, cov: ArrayLike) -> Array:
    """Squared Mahalanobis distance of each pose ``(N, 3)`` from ``mean`` (yaw wrapped)."""
    p = np.atleast_2d(np.asarray(poses, dtype=np.float64))
    m = np.asarray(mean, dtype=np.float64)
    d = p - m
    d[:, 2] = angle_diff(p[:, 2], m[2])
    info = np.linalg.inv(np.asarray(cov, dtype=np.float64))
    return np.einsum("ni,ij,nj->n", d, info, d)


def log_likelihood(d2: ArrayLike, outlier_d2: float, exponent: float = 1.0) -> Array:
    """Log-likelihood (up to a constant) of a fix at poses whose squared Mahalanobis
    distances from it are ``d2``: ``exponent × log(exp(−d2/2) + exp(−outlier_d2/2))``.

    The second term is the outlier component of the mixture (a forged, moved or misread
    code): beyond ``outlier_d2`` every pose scores about the same, so a fix far from the
    whole cloud leaves it as it was instead of zeroing it. ``exponent`` (0 … 1) tempers a
    fix whose error is correlated with the previous ones (the same code, frame after frame).
    """
    half = -0.5 * np.asarray(d2, dtype=np.float64)
    return exponent * np.logaddexp(half, -0.5 * outlier_d2)


__all__ = [
    "CodeView",
    "ModelSigmas",
    "code_covariance",
    "code_view",
    "log_likelihood",
    "mahalanobis2",
    "observation_covariance",
]
