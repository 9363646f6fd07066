"""Landmark pose in the camera frame from its corners and depth, with checks and covariance.

Estimators of ``T_camera_landmark`` (landmark frame: :mod:`edgeloc.core.landmark`):
:func:`paper_pose` (the paper's construction from the corners' 3-D points), :func:`plane_pose`
(ours: a robust depth plane and the sub-pixel corner rays) and :func:`pnp_pose` (IPPE on the
corners and the printed size, when depth is missing). :func:`check_geometry` rejects what
cannot be a printed landmark (:class:`Reject`). Covariances are 6x6 over a left perturbation
in the camera frame: position (m), rotation vector (rad). Notes: docs/vision.md §Landmark pose.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import StrEnum

import numpy as np
from numpy.typing import NDArray

from edgeloc.core.depth import Pinhole, Plane
from edgeloc.core.geometry import se3
from edgeloc.core.qr import diagonal_intersection


class Reject(StrEnum):
    """Why a detection did not become a robot fix (counted by the runtime)."""

    PAYLOAD = "payload"  # not a valid landmark payload (malformed or forged)
    NO_DEPTH = "no-depth"  # corner depth missing / too few depth points in the code
    NOT_SQUARE = "not-square"  # corners do not form a square
    WRONG_SIZE = "wrong-size"  # measured side differs from the printed size
    FACING_AWAY = "facing-away"  # normal does not face the camera (mirrored / behind)
    OBLIQUE = "oblique"  # viewed too obliquely to trust
    RANGE = "range"  # implausible distance
    RESIDUAL = "residual"  # robot z / roll / pitch implausible
    DISAGREE = "disagree"  # disagrees with the other codes in the frame
    UNLISTED = "unlisted"  # a valid payload, but not in the site's registry
    UNEXPECTED_PLACE = "unexpected-place"  # listed, but seen where the robot cannot be


class PoseRejected(Exception):
    """A detection failed a plausibility check (not an error: counted and reported)."""

    def __init__(self, reason: Reject, detail: str) -> None:
        super().__init__(f"{reason}: {detail}")
        self.reason = reason
        self.detail = detail


@dataclass(frozen=True, eq=False)
class CameraLandmark:
    """A landmark's pose in the RGB optical frame and how well it is known."""

    T_camera_landmark: NDArray[np.float64]
    covariance: NDArray[np.float64]  # 6x6, see module docstring
    corners_3d: NDArray[np.float64]  # (4, 3) TL, TR, BR, BL in the camera frame
    side_m: float
    method: str  # "plane", "pnp" or "paper"

    @property
    def range_m(self) -> float:
        return float(np.linalg.norm(self.T_camera_landmark[:3, 3]))


@dataclass(frozen=True)
class GeometryLimits:
    printed_size_m: float = 0.21
    size_tolerance: float = 0.15  # relative
    square_tolerance: float = 0.06  # RMS corner residual / side
    max_view_angle_deg: float = 70.0  # between the line of sight and the normal
    min_range_m: float = 0.4
    max_range_m: float = 6.0


# --------------------------------------------------------------------------- paper


def _closest_points(p1, d1, p2, d2) -> tuple[np.ndarray, np.ndarray]:
    """Closest points of the lines p1 + s d1 and p2 + t d2."""
    w = p1 - p2
    a, b, c = d1 @ d1, d1 @ d2, d2 @ d2
    d, e = d1 @ w, d2 @ w
    den = a * c - b * b
    if abs(den) < 1e-15:
        return p1, p2
    s = (b * e - c * d) / den
    t = (a * e - b * d) / den
    return p1 + s * d1, p2 + t * d2


def paper_pose(points: NDArray[np.float64]) -> NDArray[np.float64]:
    """The paper's construction from the corners' 3-D points (TL, TR, BR, BL)."""
    tl, tr, br, bl = np.asarray(points, dtype=np.float64)
    q1, q2 = _closest_points(tl, br - tl, tr, bl - tr)
    mid = 0.5 * (q1 + q2)
    n = _cross(tr - tl, bl - tl)
    n /= np.linalg.norm(n)
    x = 0.5 * (tr + br) - mid
    x -= (x @ n) * n
    x /= np.linalg.norm(x)
    return se3(np.column_stack([x, _cross(n, x), n]), mid)


# --------------------------------------------------------------------------- ours


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """3-vector cross product (np.cross is slow for single vectors)."""
    return np.array(
        [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]
    )


_UNIT_SQUARE = np.array([[-0.5, -0.5], [0.5, -0.5], [0.5, 0.5], [-0.5, 0.5]])


def square_in_plane(
    points: NDArray[np.float64], centre: NDArray[np.float64], normal: NDArray[np.float64]
) -> tuple[NDArray[np.float64], float, float, float]:
    """Fit the printed square to 4 points on a plane.

    Returns ``(rotation with z = normal, side, rms residual, signed area)``; a negative
    area means the corners run the wrong way round (the code's back faces the camera).
    Four points: plain floats beat numpy's per-call overhead here (hot path).
    """
    nx, ny, nz = (float(v) for v in normal)
    k = 1.0 / math.sqrt(nx * nx + ny * ny + nz * nz)
    nx, ny, nz = nx * k, ny * k, nz * k
    # e1 = n x (a helper axis not parallel to n), e2 = n x e1
    if abs(ny) < 0.9:
        e1 = (-nz, 0.0, nx)  # n x (0, 1, 0)
    else:
        e1 = (0.0, nz, -ny)  # n x (1, 0, 0)
    k = 1.0 / math.sqrt(e1[0] ** 2 + e1[1] ** 2 + e1[2] ** 2)
    e1 = (e1[0] * k, e1[1] * k, e1[2] * k)
    e2 = (ny * e1[2] - nz * e1[1], nz * e1[0] - nx * e1[2], nx * e1[1] - ny * e1[0])
    rel = (np.asarray(points, dtype=np.float64) - centre) @ np.array([e1, e2]).T
    q = rel.tolist()
    m = _UNIT_SQUARE.tolist()
    cross = sum(mi[0] * qi[1] - mi[1] * qi[0] for mi, qi in zip(m, q, strict=True))
    dot = sum(mi[0] * qi[0] + mi[1] * qi[1] for mi, qi in zip(m, q, strict=True))
    theta = math.atan2(cross, dot)
    c, s = math.cos(theta), math.sin(theta)
    mr = [(c * mx - s * my, s * mx + c * my) for mx, my in m]
    side = sum(a[0] * b[0] + a[1] * b[1] for a, b in zip(mr, q, strict=True)) / sum(
        a[0] * a[0] + a[1] * a[1] for a in mr
    )
    rms = math.sqrt(
        sum(
            (b[0] - side * a[0]) ** 2 + (b[1] - side * a[1]) ** 2
            for a, b in zip(mr, q, strict=True)
        )
        / 4.0
    )
    area = 0.5 * sum(q[i][0] * q[(i + 1) % 4][1] - q[(i + 1) % 4][0] * q[i][1] for i in range(4))
    x = (c * e1[0] + s * e2[0], c * e1[1] + s * e2[1], c * e1[2] + s * e2[2])
    y = (-s * e1[0] + c * e2[0], -s * e1[1] + c * e2[1], -s * e1[2] + c * e2[2])
    rot = np.array([[x[0], y[0], nx], [x[1], y[1], ny], [x[2], y[2], nz]])
    return rot, side, rms, area


def plane_pose(
    corners_px: NDArray[np.float64], plane: Plane, rgb: Pinhole
) -> tuple[NDArray[np.float64], NDArray[np.float64], float, float, float]:
    """Corner rays on the depth plane → ``(T_camera_landmark, corners_3d, side, rms, area)``."""
    corners_px = np.asarray(corners_px, dtype=np.float64)
    pixels = np.vstack([corners_px, diagonal_intersection(corners_px)[None]])
    hit = plane.intersect(rgb.rays(pixels))  # four corners and the centre in one go
    pts, centre = hit[:4], hit[4]
    rot, side, rms, area = square_in_plane(pts, centre, plane.normal)
    t = np.eye(4)
    t[:3, :3] = rot
    t[:3, 3] = centre
    return t, pts, side, rms, area


def pnp_pose(
    corners_px: NDArray[np.float64], rgb: Pinhole, size_m: float
) -> NDArray[np.float64] | None:
    """OpenCV IPPE_SQUARE on the corners with the printed size (no depth needed)."""
    import cv2

    # IPPE_SQUARE wants the corners as (-a, a), (a, a), (a, -a), (-a, -a): that is our
    # TL, TR, BR, BL in a frame turned 180° about x (y and z flipped), undone below.
    a = size_m / 2.0
    obj = np.array([[-a, a, 0.0], [a, a, 0.0], [a, -a, 0.0], [-a, -a, 0.0]])
    ok, rvec, tvec = cv2.solvePnP(
        obj,
        np.asarray(corners_px, dtype=np.float64).reshape(4, 1, 2),
        rgb.matrix(),
        None,
        flags=cv2.SOLVEPNP_IPPE_SQUARE,
    )
    if not ok:
        return None
    r, _ = cv2.Rodrigues(rvec)
    return se3(r, tvec.ravel()) @ np.diag([1.0, -1.0, -1.0, 1.0])


# --------------------------------------------------------------------------- checks


def check_geometry(
    T_camera_landmark: NDArray[np.float64],
    side_m: float,
    square_rms_m: float,
    area: float,
    limits: GeometryLimits,
) -> None:
    """Raise :class:`PoseRejected` if this cannot be a printed landmark seen from the front."""
    t = T_camera_landmark[:3, 3]
    rng = float(np.linalg.norm(t))
    if not (math.isfinite(rng) and limits.min_range_m <= rng <= limits.max_range_m):
        raise PoseRejected(
            Reject.RANGE, f"range {rng:.2f} m outside {limits.min_range_m}-{limits.max_range_m} m"
        )
    normal = T_camera_landmark[:3, 2]
    cos_view = float(normal @ t) / rng  # landmark z points into the ceiling, away from us
    if area <= 0 or cos_view <= 0:
        raise PoseRejected(Reject.FACING_AWAY, "the code's printed face does not face the camera")
    view = math.degrees(math.acos(min(1.0, cos_view)))
    if view > limits.max_view_angle_deg:
        raise PoseRejected(
            Reject.OBLIQUE, f"seen {view:.0f}° off its normal (> {limits.max_view_angle_deg}°)"
        )
    if not side_m > 0 or square_rms_m / side_m > limits.square_tolerance:
        raise PoseRejected(
            Reject.NOT_SQUARE,
            f"corner residual {square_rms_m * 1000:.1f} mm on a {side_m * 100:.1f} cm side",
        )
    rel = side_m / limits.printed_size_m - 1.0
    if abs(rel) > limits.size_tolerance:
        raise PoseRejected(
            Reject.WRONG_SIZE,
            f"side {side_m * 100:.1f} cm, printed {limits.printed_size_m * 100:.1f} cm "
            f"({rel:+.0%})",
        )


# --------------------------------------------------------------------------- covariance


def pose_covariance(
    T_camera_landmark: NDArray[np.float64],
    *,
    range_sigma_m: float,
    corner_sigma_px: float,
    side_px: float,
    tilt_sigma_rad: float,
    focal_px: float,
) -> NDArray[np.float64]:
    """6x6 covariance from the range error (along the ray) and the corner residuals.

    Lateral: the centre is the mean of four corners, ``σ = r σ_px / (2 f)``. In-plane
    rotation: four corners at ``side/√2`` from the centre, ``σ = σ_px / (√2 side_px)``.
    """
    t = T_camera_landmark[:3, 3]
    r = float(np.linalg.norm(t))
    u = t / r
    lateral = r * corner_sigma_px / (2.0 * focal_px)
    pos = range_sigma_m**2 * np.outer(u, u) + lateral**2 * (np.eye(3) - np.outer(u, u))
    yaw_sigma = corner_sigma_px / (math.sqrt(2.0) * max(side_px, 1.0))
    rot_l = np.diag([tilt_sigma_rad**2, tilt_sigma_rad**2, yaw_sigma**2])
    rmat = T_camera_landmark[:3, :3]
    cov = np.zeros((6, 6))
    cov[:3, :3] = pos
    cov[3:, 3:] = rmat @ rot_l @ rmat.T
    return cov
