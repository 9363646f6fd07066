"""Kinect depth: raw 11-bit disparity ⇄ metres, millimetres → metres, registration onto the
RGB pixel grid, and the camera geometry and plane fits the vision code builds on.

Two disparity models are in common use (``docs/protocols/kinect-freenect.md`` §4); the
simulator renders with the configured one and the driver and the vision code invert it::

    tangent         z = a * tan(r / b + c)        a, b, c = 0.1236, 2842.5, 1.1863
    inverse_linear  z = 1 / (a * r + b)           a, b    = -0.0030711016, 3.3309495161

Raw 2047 means "no reading" and becomes NaN, as do values whose model output is not a
plausible range (non-positive or beyond ``MAX_RANGE_M``); raw frames are converted by table
look-up. :class:`DepthRegistration` is the one re-projection of depth into the RGB image:
the Kinect driver runs it on whole frames, :func:`register_to_rgb` on a box of one.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import numpy as np
from numpy.typing import ArrayLike, NDArray

RAW_NO_DATA = 2047
MAX_RANGE_M = 10.0


@dataclass(frozen=True)
class DisparityModel:
    """Raw disparity ⇄ metres conversion with its coefficients."""

    kind: str = "tangent"
    coefficients: tuple[float, float, float] = (0.1236, 2842.5, 1.1863)

    def __post_init__(self) -> None:
        if self.kind not in ("tangent", "inverse_linear"):
            raise ValueError(f"unknown disparity model {self.kind!r}")

    def to_metres(self, raw: ArrayLike) -> NDArray[np.float32]:
        """Raw 11-bit values → metres (float32), NaN where there is no valid reading."""
        r = np.asarray(raw)
        rf = r.astype(np.float32)
        a, b, c = (np.float32(v) for v in self.coefficients)
        with np.errstate(divide="ignore", invalid="ignore"):
            if self.kind == "tangent":
                z = a * np.tan(rf / b + c)
            else:
                z = np.float32(1.0) / (a * rf + b)
        bad = (r >= RAW_NO_DATA) | ~(z > 0) | (z > MAX_RANGE_M)
        return np.where(bad, np.float32(np.nan), z).astype(np.float32, copy=False)

    def to_raw(self, metres: ArrayLike) -> NDArray[np.uint16]:
        """Metres → the nearest raw value (what the sensor would report); NaN → 2047."""
        z = np.asarray(metres, dtype=np.float64)
        a, b, c = self.coefficients
        with np.errstate(divide="ignore", invalid="ignore"):
            if self.kind == "tangent":
                r = (np.arctan(z / a) - c) * b
            else:
                r = (1.0 / z - b) / a
        r = np.rint(r)
        bad = ~np.isfinite(r) | (r < 0) | (r >= RAW_NO_DATA) | ~(z > 0)
        return np.where(bad, RAW_NO_DATA, r).astype(np.uint16)

    def step_at(self, metres: float) -> float:
        """Depth quantisation (metres per raw count) at range ``metres``."""
        r = float(self.to_raw(np.array([metres]))[0])
        z0, z1 = self.to_metres(np.array([r, r + 1]))
        return float(z1 - z0)


# --------------------------------------------------------------------------- camera geometry


@dataclass(frozen=True)
class Pinhole:
    """Pinhole intrinsics; pixel centres at integer coordinates (OpenCV / ROS convention)."""

    fx: float
    fy: float
    cx: float
    cy: float

    def matrix(self) -> np.ndarray:
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    def project(self, points: ArrayLike) -> np.ndarray:
        """Points ``(N, 3)`` in the camera frame → pixels ``(N, 2)``."""
        p = np.asarray(points, dtype=np.float64)
        z = p[..., 2]
        return np.stack([self.fx * p[..., 0] / z + self.cx, self.fy * p[..., 1] / z + self.cy], -1)

    def rays(self, pixels: ArrayLike) -> np.ndarray:
        """Pixels ``(N, 2)`` → viewing rays ``(N, 3)`` scaled to z = 1."""
        uv = np.asarray(pixels, dtype=np.float64)
        return np.stack(
            [
                (uv[..., 0] - self.cx) / self.fx,
                (uv[..., 1] - self.cy) / self.fy,
                np.ones(uv.shape[:-1]),
            ],
            -1,
        )


@dataclass(frozen=True)
class CameraModel:
    """The Kinect's two cameras: RGB and depth (IR) intrinsics, their offset, raw→metres,
    and the image size (both cameras deliver ``width`` x ``height`` frames).

    ``depth_to_rgb`` is the RGB camera's origin in the depth camera frame (rotation taken
    as identity), so a point maps as ``p_rgb = p_depth - depth_to_rgb``. Float depth (in
    metres) is taken as registered to the RGB image already (the Kinect driver delivers it
    so, from either of its ``[kinect] depth_format`` modes) and is not re-projected.
    """

    rgb: Pinhole = Pinhole(525.0, 525.0, 319.5, 239.5)
    depth: Pinhole = Pinhole(575.8157, 575.8157, 314.5, 235.5)
    depth_to_rgb: tuple[float, float, float] = (0.025, 0.0, 0.0)
    disparity: DisparityModel = DisparityModel()
    width: int = 640
    height: int = 480

    @classmethod
    def from_settings(cls, camera: object) -> CameraModel:
        """Build from the ``[camera]`` section (any object with its attribute names)."""
        return cls(
            rgb=Pinhole(*camera.rgb_intrinsics),  # type: ignore[attr-defined]
            depth=Pinhole(*camera.depth_intrinsics),  # type: ignore[attr-defined]
            depth_to_rgb=tuple(camera.depth_to_rgb),  # type: ignore[attr-defined]
            disparity=DisparityModel(
                camera.disparity_model,  # type: ignore[attr-defined]
                tuple(camera.disparity_coefficients),  # type: ignore[attr-defined]
            ),
        )

    @property
    def T_rgb_depth(self) -> np.ndarray:
        """4x4 transform of depth-camera points into the RGB camera frame."""
        t = np.eye(4)
        t[:3, 3] = -np.asarray(self.depth_to_rgb, dtype=np.float64)
        return t

    def depth_metres(self, depth: ArrayLike) -> NDArray[np.float32]:
        """Delivered depth → metres, NaN = no reading: raw 11-bit (integer, by table look-up)
        or already-metric float (DEPTH_REGISTERED millimetres through :func:`mm_to_metres`)."""
        d = np.asarray(depth)
        if np.issubdtype(d.dtype, np.floating):
            return np.where(d > 0, d, np.nan).astype(np.float32, copy=False)
        return np.take(_metres_table(self.disparity), d, mode="clip")  # >= 2047: no reading

    def depth_is_registered(self, depth: ArrayLike) -> bool:
        """Whether ``depth`` is in RGB pixels: raw 11-bit is not; float metres are (the
        Kinect driver registers them)."""
        return bool(np.issubdtype(np.asarray(depth).dtype, np.floating))


def mm_to_metres(depth_mm: NDArray[np.uint16]) -> NDArray[np.float32]:
    """DEPTH_MM/DEPTH_REGISTERED millimetres → metres; 0 (no reading) → NaN."""
    metres = depth_mm.astype(np.float32) * np.float32(0.001)
    metres[depth_mm == 0] = np.nan
    return metres


def quantisation_step(model: DisparityModel, metres: float) -> float:
    """Metres per raw count at range ``metres`` (a table look-up; ``step_at`` exactly)."""
    table = _valid_metres(model)
    i = int(np.searchsorted(table, metres))
    i = min(max(i, 1), len(table) - 1)
    return float(table[i] - table[i - 1])


@lru_cache(maxsize=8)
def _valid_metres(model: DisparityModel) -> NDArray[np.float64]:
    """The increasing run of valid entries of the raw → metres table."""
    table = _metres_table(model).astype(np.float64)
    ok = np.isfinite(table)
    first = int(np.argmax(ok))
    last = first + int(np.argmin(ok[first:])) if not ok[first:].all() else len(table)
    out = table[first:last]
    out.setflags(write=False)
    return out


@lru_cache(maxsize=8)
def _metres_table(model: DisparityModel) -> NDArray[np.float32]:
    """Every raw value's metres (2048 entries): a look-up is cheaper than ``tan`` per pixel."""
    table = model.to_metres(np.arange(RAW_NO_DATA + 1))
    table.setflags(write=False)
    return table


@dataclass(frozen=True)
class Box:
    """Half-open pixel rectangle ``[x0, x1) × [y0, y1)``."""

    x0: int
    y0: int
    x1: int
    y1: int

    @classmethod
    def around(cls, pixels: ArrayLike, margin: float, width: int, height: int) -> Box:
        uv = np.asarray(pixels, dtype=np.float64).reshape(-1, 2)
        lo = np.floor(uv.min(axis=0) - margin).astype(int)
        hi = np.ceil(uv.max(axis=0) + margin).astype(int) + 1
        return cls(
            max(int(lo[0]), 0), max(int(lo[1]), 0), min(int(hi[0]), width), min(int(hi[1]), height)
        )

    @property
    def empty(self) -> bool:
        return self.x1 <= self.x0 or self.y1 <= self.y0


def depth_points(
    depth: ArrayLike,
    camera: CameraModel,
    rgb_box: Box,
    *,
    registered: bool | None = None,
    stride: int = 1,
    ranges: tuple[float, float] = (0.4, MAX_RANGE_M),
) -> tuple[np.ndarray, np.ndarray]:
    """Valid depth readings that land in ``rgb_box`` of the RGB image, as RGB-frame points.

    ``depth`` is the frame as delivered (see :meth:`CameraModel.depth_metres`); only the
    window needed is converted. Returns ``(points (N, 3) in the RGB optical frame, their
    RGB pixels (N, 2))``. Unregistered depth: the box is mapped into the depth image over
    the parallax (``fx * baseline / z``, a few px) of the distances in ``ranges``,
    back-projected, shifted into the RGB frame and re-projected.
    """
    d = np.asarray(depth)
    h, w = d.shape
    if registered is None:
        registered = camera.depth_is_registered(d)
    if registered:
        sub = camera.depth_metres(
            d[rgb_box.y0 : rgb_box.y1 : stride, rgb_box.x0 : rgb_box.x1 : stride]
        )
        vs, us = np.nonzero(np.isfinite(sub))
        z = sub[vs, us].astype(np.float64)
        uv = np.stack([us * stride + rgb_box.x0, vs * stride + rgb_box.y0], -1).astype(np.float64)
        return camera.rgb.rays(uv) * z[:, None], uv
    tx, ty, tz = (float(v) for v in camera.depth_to_rgb)
    rgb, dep = camera.rgb, camera.depth
    # the box's corners at the nearest and farthest range, seen from the depth camera
    xs = [(rgb_box.x0 - rgb.cx) / rgb.fx, (rgb_box.x1 - rgb.cx) / rgb.fx]
    ys = [(rgb_box.y0 - rgb.cy) / rgb.fy, (rgb_box.y1 - rgb.cy) / rgb.fy]
    us_d, vs_d = [], []
    for r in ranges:
        z = r + tz
        us_d += [dep.fx * (x * r + tx) / z + dep.cx for x in xs]
        vs_d += [dep.fy * (y * r + ty) / z + dep.cy for y in ys]
    dbox = Box(
        max(math.floor(min(us_d) - 1.0), 0),
        max(math.floor(min(vs_d) - 1.0), 0),
        min(math.ceil(max(us_d) + 1.0) + 1, w),
        min(math.ceil(max(vs_d) + 1.0) + 1, h),
    )
    if dbox.empty:
        return np.zeros((0, 3)), np.zeros((0, 2))
    sub = camera.depth_metres(d[dbox.y0 : dbox.y1 : stride, dbox.x0 : dbox.x1 : stride])
    vs, us = np.nonzero(np.isfinite(sub))
    z = sub[vs, us].astype(np.float64)
    # back-project in the depth camera, shift into the RGB camera, project
    px = ((us * stride + dbox.x0 - dep.cx) / dep.fx) * z - tx
    py = ((vs * stride + dbox.y0 - dep.cy) / dep.fy) * z - ty
    pz = z - tz
    u = rgb.fx * px / pz + rgb.cx
    v = rgb.fy * py / pz + rgb.cy
    keep = (
        (u >= rgb_box.x0 - 0.5)
        & (u < rgb_box.x1 - 0.5)
        & (v >= rgb_box.y0 - 0.5)
        & (v < rgb_box.y1 - 0.5)
    )
    pts = np.column_stack([px[keep], py[keep], pz[keep]])
    return pts, np.column_stack([u[keep], v[keep]])


class DepthRegistration:
    """Re-projects depth images (metres, NaN = none) of one shape into the RGB pixel grid.

    Each depth pixel is back-projected with the depth intrinsics, moved into the RGB frame
    (``p_rgb = p_depth - depth_to_rgb``) and projected with the RGB intrinsics onto its
    nearest pixel; where several land on one pixel the nearest surface wins (z-buffer);
    pixels nothing lands on are NaN (as OpenNI's registered cloud); the value is the RGB
    camera's z. The RGB image has the depth image's size. The maths is float32 with the
    per-pixel rays computed once; with the offset purely sideways (the Kinect's case) the
    RGB row does not depend on depth and the column is ``a - b / z`` per pixel, so only the
    depth rows that land in the requested box are looked at.
    """

    def __init__(self, camera: CameraModel, shape: tuple[int, int]) -> None:
        f32 = np.float32
        d, r = camera.depth, camera.rgb
        fxd, fyd, cxd, cyd = (f32(v) for v in (d.fx, d.fy, d.cx, d.cy))
        self._fxr, self._fyr, self._cxr, self._cyr = (f32(v) for v in (r.fx, r.fy, r.cx, r.cy))
        self._t = tuple(f32(v) for v in camera.depth_to_rgb)
        self.shape = shape
        h, w = shape
        self._xd = ((np.arange(w, dtype=f32) - cxd) / fxd)[None, :]
        self._yd = ((np.arange(h, dtype=f32) - cyd) / fyd)[:, None]
        self._sideways = camera.depth_to_rgb[1] == 0 and camera.depth_to_rgb[2] == 0
        if self._sideways:
            self._row = np.rint(self._fyr * self._yd + self._cyr)  # RGB row of each depth row
            self._a = self._fxr * self._xd + self._cxr
            self._b = self._fxr * self._t[0]

    def __call__(self, depth_m: NDArray[np.float32], box: Box | None = None) -> NDArray[np.float32]:
        """``depth_m`` registered onto the RGB pixels of ``box`` (default: the whole image)."""
        if depth_m.shape != self.shape:
            raise ValueError(f"depth image is {depth_m.shape}, registration built for {self.shape}")
        h, w = self.shape
        if box is None:
            box = Box(0, 0, w, h)
        bh, bw = box.y1 - box.y0, box.x1 - box.x0
        z = depth_m.astype(np.float32, copy=False)
        with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
            if self._sideways:
                rows = np.flatnonzero((self._row[:, 0] >= box.y0) & (self._row[:, 0] < box.y1))
                if len(rows) == 0:
                    return np.full((bh, bw), np.nan, np.float32)
                pick = slice(rows[0], rows[-1] + 1) if rows[-1] - rows[0] == len(rows) - 1 else rows
                zr = z[pick]
                ur = np.rint(self._a - self._b / zr)
                flat = (self._row[pick] - box.y0) * bw - box.x0 + ur
                ok = (zr > 0) & (ur >= box.x0) & (ur < box.x1)
            else:
                tx, ty, tz = self._t
                zr = z - tz
                ur = np.rint((self._xd * z - tx) * self._fxr / zr + self._cxr)
                vr = np.rint((self._yd * z - ty) * self._fyr / zr + self._cyr)
                flat = (vr - box.y0) * bw + (ur - box.x0)
                inside = (ur >= box.x0) & (ur < box.x1) & (vr >= box.y0) & (vr < box.y1)
                ok = (zr > 0) & inside
        n = bh * bw
        index = np.where(ok, flat, n).astype(np.intp).ravel()  # n = a bin for the rest
        out = np.full(n + 1, np.inf, np.float32)
        np.minimum.at(out, index, np.where(ok, zr, np.inf).ravel())
        out = out[:n]
        out[np.isinf(out)] = np.nan
        return out.reshape(bh, bw)


@lru_cache(maxsize=8)
def registration(camera: CameraModel, shape: tuple[int, int]) -> DepthRegistration:
    """The (cached) :class:`DepthRegistration` of ``camera`` for depth images of ``shape``."""
    return DepthRegistration(camera, shape)


def register_to_rgb(
    depth: ArrayLike,
    camera: CameraModel,
    rgb_box: Box | None = None,
    *,
    registered: bool | None = None,
) -> NDArray[np.float32]:
    """Depth (metres, RGB-frame z) resampled onto the RGB pixel grid of ``rgb_box``.

    ``depth`` is the frame as delivered (see :meth:`CameraModel.depth_metres`); raw depth is
    converted and re-projected by :class:`DepthRegistration`, already-registered depth is
    returned cropped (in metres). ``rgb_box`` defaults to the whole frame.
    """
    d = np.asarray(depth)
    if rgb_box is None:
        h, w = d.shape
        rgb_box = Box(0, 0, w, h)
    if registered is None:
        registered = camera.depth_is_registered(d)
    if registered:
        return camera.depth_metres(d[rgb_box.y0 : rgb_box.y1, rgb_box.x0 : rgb_box.x1])
    return registration(camera, d.shape)(camera.depth_metres(d), rgb_box)


# --------------------------------------------------------------------------- corner lookup


def _search_offsets(radius: int) -> np.ndarray:
    """Integer offsets within ``radius`` px, nearest first (ties in a fixed order)."""
    r = np.arange(-radius, radius + 1)
    dy, dx = np.meshgrid(r, r, indexing="ij")
    d2 = dx.ravel() ** 2 + dy.ravel() ** 2
    keep = d2 <= radius * radius
    order = np.lexsort((dx.ravel()[keep], dy.ravel()[keep], d2[keep]))
    return np.stack([dx.ravel()[keep][order], dy.ravel()[keep][order]], -1)


def paper_corner_points(
    registered_m: NDArray[np.float32],
    box: Box,
    corners: ArrayLike,
    camera: CameraModel,
    search_px: int = 10,
) -> np.ndarray:
    """The paper's lookup: each corner's 3-D point from the registered cloud.

    The corner pixel is rounded; if its depth is NaN, the nearest valid pixel within
    ``search_px`` is used instead (its own 3-D point, as a cloud lookup returns). A
    corner with no valid pixel in reach gets a NaN point. ``registered_m`` covers
    ``box`` of the RGB image (see :func:`register_to_rgb`).
    """
    uv = np.rint(np.asarray(corners, dtype=np.float64)).astype(np.int64)
    offs = _search_offsets(search_px)
    cand = uv[:, None, :] + offs[None, :, :]  # (4, K, 2)
    cu = cand[..., 0] - box.x0
    cv = cand[..., 1] - box.y0
    h, w = registered_m.shape
    inside = (cu >= 0) & (cu < w) & (cv >= 0) & (cv < h)
    z = np.full(cu.shape, np.nan)
    z[inside] = registered_m[cv[inside], cu[inside]]
    valid = np.isfinite(z)
    first = np.argmax(valid, axis=1)
    found = valid[np.arange(len(uv)), first]
    pick = cand[np.arange(len(uv)), first].astype(np.float64)
    zp = z[np.arange(len(uv)), first]
    pts = camera.rgb.rays(pick) * zp[:, None]
    pts[~found] = np.nan
    return pts


# --------------------------------------------------------------------------- robust plane


@dataclass(frozen=True)
class Plane:
    """``normal · p = offset`` with a unit normal pointing away from the camera (+z)."""

    normal: np.ndarray
    offset: float
    rms: float  # inlier RMS distance, metres
    inliers: int

    def intersect(self, rays: ArrayLike) -> np.ndarray:
        """Points where rays ``(N, 3)`` from the camera origin meet the plane."""
        r = np.asarray(rays, dtype=np.float64)
        with np.errstate(divide="ignore", invalid="ignore"):
            lam = self.offset / (r @ self.normal)
        return r * lam[..., None]


def fit_plane(
    points: ArrayLike,
    *,
    inlier_m: float = 0.01,
    hypotheses: int = 16,
    iterations: int = 2,
    seed: int = 0,
    min_points: int = 20,
) -> Plane | None:
    """Robust plane through ``points (N, 3)``: RANSAC start, then Tukey-weighted refits.

    All hypotheses are scored at once (vectorised); the refits use a biweight with scale
    ``max(inlier_m, 1.4826 * MAD)`` so a few shadow or edge pixels do not tilt the plane.
    Returns None with fewer than ``min_points`` points or no consistent plane.
    """
    p = np.asarray(points, dtype=np.float64)
    if len(p) < max(min_points, 3):
        return None
    rng = np.random.default_rng(seed)
    idx = rng.integers(0, len(p), size=(hypotheses, 3))
    a, b, c = p[idx[:, 0]], p[idx[:, 1]], p[idx[:, 2]]
    u, v = b - a, c - a
    n = np.column_stack(
        [
            u[:, 1] * v[:, 2] - u[:, 2] * v[:, 1],
            u[:, 2] * v[:, 0] - u[:, 0] * v[:, 2],
            u[:, 0] * v[:, 1] - u[:, 1] * v[:, 0],
        ]
    )
    norm = np.linalg.norm(n, axis=1)
    good = norm > 1e-12
    if not np.any(good):
        return None
    n = n[good] / norm[good, None]
    d = np.einsum("ij,ij->i", n, a[good])
    dist = np.abs(p @ n.T - d)  # (N, H)
    score = (dist < inlier_m).sum(axis=0)
    best = int(np.argmax(score))
    weights = (dist[:, best] < inlier_m).astype(np.float64)
    if weights.sum() < min_points:
        return None
    normal, offset = n[best], float(d[best])
    for _ in range(iterations):
        normal, offset = _weighted_plane(p, weights)
        r = p @ normal - offset
        res = np.abs(r[weights > 0])
        scale = max(inlier_m, 1.4826 * float(np.partition(res, len(res) // 2)[len(res) // 2]))
        u = r / (4.685 * scale)
        weights = np.where(np.abs(u) < 1.0, (1.0 - u * u) ** 2, 0.0)
        if weights.sum() < min_points:
            return None
    r = p @ normal - offset
    inl = np.abs(r) < 3.0 * max(inlier_m / 3.0, float(np.sqrt(np.average(r * r, weights=weights))))
    if normal[2] < 0:  # orient away from the camera
        normal, offset = -normal, -offset
    rms = float(np.sqrt(np.mean(r[inl] ** 2))) if np.any(inl) else float("inf")
    return Plane(normal=normal, offset=offset, rms=rms, inliers=int(inl.sum()))


def refit_plane(
    points: ArrayLike, previous: Plane, *, inlier_m: float = 0.01, min_share: float = 0.7
) -> Plane | None:
    """One refit starting from last frame's plane (tracking: a level robot sees the same
    ceiling plane from frame to frame). None if too few points still fit it, so the
    caller falls back to :func:`fit_plane`. Hot (every tracked frame): a dozen array
    operations."""
    p = np.asarray(points, dtype=np.float64)
    need = max(min_share * len(p), 3)
    if len(p) < 3:
        return None
    near = np.abs(p @ previous.normal - previous.offset) < 2.0 * inlier_m
    if np.count_nonzero(near) < need:
        return None
    normal, offset = _plane_through(p[near])
    if normal[2] < 0:
        normal, offset = -normal, -offset
    r = p @ normal - offset
    r = r[np.abs(r) < inlier_m]
    if len(r) < need:
        return None
    return Plane(normal=normal, offset=offset, rms=math.sqrt(float(r @ r) / len(r)), inliers=len(r))


def _plane_through(p: np.ndarray) -> tuple[np.ndarray, float]:
    """Least-squares plane through points ``(N, 3)``: unit normal and offset (cv2's
    covariance and 3x3 eigen solver, a fraction of numpy's call overhead)."""
    import cv2

    cov, centre = cv2.calcCovarMatrix(p, None, cv2.COVAR_NORMAL | cv2.COVAR_ROWS)
    normal = cv2.eigen(cov)[2][2]  # eigenvalues descending: the least scatter is last
    return normal, float(normal @ centre[0])


def _weighted_plane(p: np.ndarray, w: np.ndarray) -> tuple[np.ndarray, float]:
    import cv2

    centre = (w @ p) / w.sum()
    q = p - centre
    normal = cv2.eigen((q * w[:, None]).T @ q)[2][2]  # direction of least weighted scatter
    return normal, float(normal @ centre)
