"""Synthetic ceiling frames with QR landmarks pasted in by homography, plus matching depth.

A stand-in for the simulator's camera where a test needs exact control: each code is the
real ``qr_modules(payload)`` grid with a four-module quiet zone, warped into a background
RGB frame (by default the real Kinect ``ceiling.npz`` frame) with 4x supersampling, a
Gaussian lens blur and seeded noise. The depth is the raw 11-bit image the Kinect's IR
camera would see of the code's plane (through ``DisparityModel.to_raw``), in depth-camera
pixels, so the vision code has to register it.

Geometry follows ``edgeloc.core.landmark``: module (r, c) centre at ``x = (c - 10) m``,
``y = (r - 10) m`` in the landmark frame, +z into the ceiling. ``T_camera_landmark`` maps
landmark points into the RGB optical frame. Corners are the symbol's outer corners
(TL, TR, BR, BL) in pixel-centre coordinates.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path

import cv2
import numpy as np

from edgeloc.core.depth import CameraModel, Pinhole
from edgeloc.core.geometry import matrix_from_rpy, se3
from edgeloc.core.landmark import encode_payload, qr_modules
from fakes.data import kinect_frame

QUIET = 4
TEXTURE_PX_PER_MODULE = 8
SUPERSAMPLE = 4


@dataclass(frozen=True)
class PlacedCode:
    payload: str
    T_camera_landmark: np.ndarray
    size_m: float = 0.21
    site_key: bytes | None = None

    @property
    def modules(self) -> np.ndarray:
        return qr_modules(self.payload, self.site_key)


@dataclass(frozen=True)
class SyntheticFrame:
    rgb: np.ndarray  # (480, 640, 3) uint8, R, G, B
    depth_raw: np.ndarray  # (480, 640) uint16, depth-camera pixels
    corners: list[np.ndarray] = field(default_factory=list)  # per code, (4, 2) TL TR BR BL
    codes: list[PlacedCode] = field(default_factory=list)


def camera_pose_looking_up(
    distance: float,
    yaw: float = 0.0,
    tilt: float = 0.0,
    tilt_axis: float = 0.0,
    offset_xy: tuple[float, float] = (0.0, 0.0),
) -> np.ndarray:
    """``T_camera_landmark`` for a code ``distance`` m in front of the camera.

    The code sits at ``offset_xy`` (metres, camera x/y) with its plane tilted by ``tilt``
    about an in-plane axis at angle ``tilt_axis``, and rotated by ``yaw`` about the
    optical axis.
    """
    axis = np.array([math.cos(tilt_axis), math.sin(tilt_axis), 0.0])
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    r_tilt = np.eye(3) + math.sin(tilt) * k + (1 - math.cos(tilt)) * (k @ k)
    r = r_tilt @ matrix_from_rpy(0.0, 0.0, yaw)
    return se3(r, (offset_xy[0], offset_xy[1], distance))


def random_pose_looking_up(
    rng: np.random.Generator,
    distance: tuple[float, float],
    offset: tuple[float, float],
    max_tilt_deg: float = 20.0,
) -> np.ndarray:
    """A ``T_camera_landmark`` drawn from ``rng``: distance in ``distance`` (m), any turn,
    tilted up to ``max_tilt_deg`` about a random in-plane axis, offset up to ``offset``
    (m, camera x / y) either way."""
    return camera_pose_looking_up(
        rng.uniform(*distance),
        yaw=rng.uniform(-math.pi, math.pi),
        tilt=math.radians(rng.uniform(0, max_tilt_deg)),
        tilt_axis=rng.uniform(0, 6),
        offset_xy=(rng.uniform(-offset[0], offset[0]), rng.uniform(-offset[1], offset[1])),
    )


def _texture(modules: np.ndarray) -> np.ndarray:
    grid = np.pad(modules, QUIET)
    return np.kron(np.where(grid, 0.0, 1.0), np.ones((TEXTURE_PX_PER_MODULE,) * 2)).astype(
        np.float32
    )


def _texture_from_landmark(size_m: float, n: int) -> np.ndarray:
    """Landmark-plane (x, y, 1) in metres → texture pixel coordinates (pixel centres)."""
    m = size_m / n
    s = TEXTURE_PX_PER_MODULE
    off = (n / 2 + QUIET) * s - 0.5
    return np.array([[s / m, 0.0, off], [0.0, s / m, off], [0.0, 0.0, 1.0]])


def landmark_to_image(code: PlacedCode, camera: CameraModel) -> np.ndarray:
    """Homography from landmark-plane metres to RGB pixels."""
    t = code.T_camera_landmark
    return camera.rgb.matrix() @ np.column_stack([t[:3, 0], t[:3, 1], t[:3, 3]])


def code_corners(code: PlacedCode, camera: CameraModel) -> np.ndarray:
    h = landmark_to_image(code, camera)
    half = code.size_m / 2
    unit = np.array([[-1.0, -1.0], [1.0, -1.0], [1.0, 1.0], [-1.0, 1.0]])
    p = np.column_stack([unit * half, np.ones(4)]) @ h.T
    return p[:, :2] / p[:, 2:]


def render(
    codes: list[PlacedCode],
    camera: CameraModel | None = None,
    *,
    background: np.ndarray | None = None,
    seed: int = 0,
    blur_sigma: float = 0.7,
    noise_sigma: float = 2.0,
    white: float = 200.0,
    black: float = 35.0,
    depth_noise_raw: float = 0.0,
    depth_holes: float = 0.0,
) -> SyntheticFrame:
    """Paste ``codes`` into ``background`` (default: the real ceiling frame)."""
    camera = camera or CameraModel()
    rng = np.random.default_rng(seed)
    if background is None:
        background, _ = kinect_frame("ceiling")
    img = background.astype(np.float32)
    h, w = img.shape[:2]
    corners_all = []
    for code in codes:
        corners = code_corners(code, camera)
        corners_all.append(corners)
        modules = code.modules
        n = modules.shape[0]
        quiet_corners = corners + (corners - corners.mean(axis=0)) * (2 * QUIET / n)
        x0, y0 = np.floor(quiet_corners.min(axis=0)).astype(int) - 3
        x1, y1 = np.ceil(quiet_corners.max(axis=0)).astype(int) + 4
        x0, y0, x1, y1 = max(x0, 0), max(y0, 0), min(x1, w), min(y1, h)
        if x1 <= x0 or y1 <= y0:
            continue
        # texture px -> super-sampled ROI px: image px u has super-pixel centres S*u + (S-1)/2.
        s = SUPERSAMPLE
        to_super = np.array(
            [[s, 0, (s - 1) / 2 - s * x0], [0, s, (s - 1) / 2 - s * y0], [0, 0, 1.0]]
        )
        hom = (
            to_super
            @ landmark_to_image(code, camera)
            @ np.linalg.inv(_texture_from_landmark(code.size_m, n))
        )
        size = ((x1 - x0) * s, (y1 - y0) * s)
        tex = _texture(modules)
        warped = cv2.warpPerspective(tex, hom, size, flags=cv2.INTER_LINEAR, borderValue=0.0)
        alpha = cv2.warpPerspective(
            np.ones_like(tex), hom, size, flags=cv2.INTER_LINEAR, borderValue=0.0
        )
        warped = cv2.resize(warped, (x1 - x0, y1 - y0), interpolation=cv2.INTER_AREA)
        alpha = cv2.resize(alpha, (x1 - x0, y1 - y0), interpolation=cv2.INTER_AREA)
        paper = black + (white - black) * warped
        roi = img[y0:y1, x0:x1]
        roi[:] = roi * (1 - alpha[..., None]) + paper[..., None] * alpha[..., None]
    if blur_sigma > 0:
        img = cv2.GaussianBlur(img, (0, 0), blur_sigma)
    if noise_sigma > 0:
        img += rng.standard_normal(img.shape, dtype=np.float32) * np.float32(noise_sigma)
    rgb = np.clip(np.rint(img), 0, 255).astype(np.uint8)
    depth = plane_depth(codes[0].T_camera_landmark if codes else None, camera)
    raw = camera.disparity.to_raw(depth).astype(np.int32)
    if depth_noise_raw > 0:
        raw = raw + np.rint(rng.normal(0.0, depth_noise_raw, raw.shape)).astype(np.int32)
    if depth_holes > 0:
        raw[rng.random(raw.shape) < depth_holes] = 2047
    raw = np.clip(raw, 0, 2047).astype(np.uint16)
    return SyntheticFrame(rgb=rgb, depth_raw=raw, corners=corners_all, codes=list(codes))


@lru_cache(maxsize=4)
def _depth_rays(depth: Pinhole) -> np.ndarray:
    vs, us = np.mgrid[0:480, 0:640].astype(np.float64)
    return depth.rays(np.stack([us, vs], -1))


def plane_depth(
    T_camera_landmark: np.ndarray | None, camera: CameraModel, default_m: float = 2.5
) -> np.ndarray:
    """Depth-camera z (metres) of the code's plane (the ceiling), per depth pixel."""
    if T_camera_landmark is None:
        return np.full((480, 640), default_m, dtype=np.float32)
    rays = _depth_rays(camera.depth)
    t = np.asarray(camera.depth_to_rgb)
    n = T_camera_landmark[:3, 2]
    c = float(n @ T_camera_landmark[:3, 3])
    # plane in depth frame: n . (p - t) = c  ->  n . p = c + n . t
    with np.errstate(divide="ignore", invalid="ignore"):
        z = (c + n @ t) / (rays @ n)
    return np.where(z > 0, z, np.nan).astype(np.float32)


def payload_at(x: float, y: float, z: float = 2.6, yaw_deg: float = 0.0) -> str:
    return encode_payload(x, y, z, 0.0, 0.0, math.radians(yaw_deg))


def three_code_frame(seed: int = 3) -> SyntheticFrame:
    """Three codes at 1.8 m, side by side across the image."""
    codes = [
        PlacedCode(
            payload_at(1.0 + i, 2.0, yaw_deg=9 * i),
            camera_pose_looking_up(1.8, yaw=0.3 * i, offset_xy=(-0.55 + 0.55 * i, 0.05 * (i - 1))),
        )
        for i in range(3)
    ]
    return render(codes, seed=seed)


# --------------------------------------------------------------------------- simulator frames

CAMERA_XYZ = (0.0, 0.0, 0.70)  # the [robot] defaults: camera 0.70 m up, optical z up
CAMERA_RPY_DEG = (0.0, 0.0, 90.0)


def base_to_camera() -> np.ndarray:
    from edgeloc.core.geometry import se3_from_xyz_rpy

    return se3_from_xyz_rpy(CAMERA_XYZ, np.radians(CAMERA_RPY_DEG))


@dataclass(frozen=True)
class SimShot:
    rgb: np.ndarray
    depth_raw: np.ndarray
    payload: str
    robot_pose: np.ndarray  # (x, y, yaw) truth
    T_camera_landmark: np.ndarray  # truth
    corners: np.ndarray | None  # projected truth, None if not fully in view
    light_in_view: bool


def sim_renderers(light: bool = False, heights=(2.4, 2.5, 2.6, 2.7), code_yaw_deg: float = 36.0):
    """One simulator renderer per ceiling height, each with one code at (1.0, 2.0)."""
    from edgeloc.core.landmark import decode_payload
    from edgeloc.sim.camera import (
        CameraRenderer,
        CeilingCode,
        CeilingLight,
        CeilingPlane,
        CeilingScene,
    )

    out = []
    for i, h in enumerate(heights):
        payload = payload_at(1.0, 2.0, h, code_yaw_deg)
        code = CeilingCode(decode_payload(payload).matrix(), 0.21, payload)
        lights = [CeilingLight(1.55, 2.0, h - 0.01, (0.6, 0.6), 40.0)] if light else []
        poly = np.array([[-5.0, -5.0], [8.0, -5.0], [8.0, 8.0], [-5.0, 8.0]])
        scene = CeilingScene([CeilingPlane(poly, h)], lights, [code], texture_seed=i)
        out.append((h, payload, CameraRenderer(scene, seed=100 + i)))
    return out


def sim_shots(n: int, seed: int = 0, light: bool = False, renderers=None):
    """``n`` seeded frames of the code from robot poses that keep it fully in view."""
    from edgeloc.core.geometry import se2_to_se3, se3_inverse
    from edgeloc.core.landmark import decode_payload

    rng = np.random.default_rng(seed)
    renderers = renderers or sim_renderers(light)
    t_bc = base_to_camera()
    shots = []
    for k in range(n):
        _, payload, r = renderers[k % len(renderers)]
        t_ml = decode_payload(payload).matrix()
        pose = np.array(
            [
                1.0 + rng.uniform(-0.45, 0.45),
                2.0 + rng.uniform(-0.35, 0.35),
                rng.uniform(-np.pi, np.pi),
            ]
        )
        if light:  # put the light (0.55 m from the code) into the view as well
            pose[:2] = (1.3 + rng.uniform(-0.15, 0.15), 2.0 + rng.uniform(-0.2, 0.2))
        t_mc = se2_to_se3(pose) @ t_bc
        frame = r.render(t_mc)
        t_cl = se3_inverse(t_mc) @ t_ml
        info = [c for c in frame.info.codes if c.payload == payload]
        corners = info[0].corners if info and info[0].fully_in_view else None
        shots.append(
            SimShot(
                frame.rgb, frame.depth_raw, payload, pose, t_cl, corners, frame.info.light_in_view
            )
        )
    return shots


def photograph_sheet(
    page: np.ndarray,
    code_centre_mm: tuple[float, float],
    dpi: float,
    T_camera_landmark: np.ndarray,
    camera: CameraModel | None = None,
    *,
    seed: int = 0,
    blur_sigma: float = 0.7,
    noise_sigma: float = 2.0,
) -> SyntheticFrame:
    """A printed sheet image (grey, as ``edgeloc landmark sheet`` writes it) stuck on the
    ceiling and photographed: the whole page, arrow and text included, warped into the
    real ceiling frame. ``code_centre_mm`` is the symbol centre on the page."""
    camera = camera or CameraModel()
    rng = np.random.default_rng(seed)
    background, _ = kinect_frame("ceiling")
    img = background.astype(np.float32)
    h, w = img.shape[:2]
    px = dpi / 25.4
    page_from_landmark = np.array(
        [
            [1000.0 * px, 0.0, code_centre_mm[0] * px - 0.5],
            [0.0, 1000.0 * px, code_centre_mm[1] * px - 0.5],
            [0.0, 0.0, 1.0],
        ]
    )
    t = T_camera_landmark
    image_from_landmark = camera.rgb.matrix() @ np.column_stack([t[:3, 0], t[:3, 1], t[:3, 3]])
    # pre-shrink the page to about the super-sampled pixel size (a warp does not average)
    super_mm = 1000.0 * float(t[2, 3]) / camera.rgb.fx / SUPERSAMPLE
    k = max(1, int(super_mm * px))
    if k > 1:
        page = cv2.resize(
            page, (page.shape[1] // k, page.shape[0] // k), interpolation=cv2.INTER_AREA
        )
        small_from_page = np.array(
            [[1 / k, 0, -(k - 1) / (2 * k)], [0, 1 / k, -(k - 1) / (2 * k)], [0, 0, 1]]
        )
        page_from_landmark = small_from_page @ page_from_landmark
    hom = image_from_landmark @ np.linalg.inv(page_from_landmark)
    ph, pw = page.shape[:2]
    outline = np.array([[-0.5, -0.5], [pw - 0.5, -0.5], [pw - 0.5, ph - 0.5], [-0.5, ph - 0.5]])
    q = np.column_stack([outline, np.ones(4)]) @ hom.T
    q = q[:, :2] / q[:, 2:]
    x0, y0 = np.maximum(np.floor(q.min(axis=0)).astype(int) - 2, 0)
    x1, y1 = np.minimum(np.ceil(q.max(axis=0)).astype(int) + 3, (w, h))
    s = SUPERSAMPLE
    to_super = np.array([[s, 0, (s - 1) / 2 - s * x0], [0, s, (s - 1) / 2 - s * y0], [0, 0, 1.0]])
    size = ((x1 - x0) * s, (y1 - y0) * s)
    paper = page.astype(np.float32) / 255.0
    warped = cv2.warpPerspective(paper, to_super @ hom, size, flags=cv2.INTER_LINEAR)
    alpha = cv2.warpPerspective(np.ones_like(paper), to_super @ hom, size, flags=cv2.INTER_LINEAR)
    warped = cv2.resize(warped, (x1 - x0, y1 - y0), interpolation=cv2.INTER_AREA)
    alpha = cv2.resize(alpha, (x1 - x0, y1 - y0), interpolation=cv2.INTER_AREA)
    ink = 35.0 + 165.0 * warped
    roi = img[y0:y1, x0:x1]
    roi[:] = roi * (1 - alpha[..., None]) + ink[..., None] * alpha[..., None]
    img = cv2.GaussianBlur(img, (0, 0), blur_sigma)
    img += rng.standard_normal(img.shape, dtype=np.float32) * np.float32(noise_sigma)
    rgb = np.clip(np.rint(img), 0, 255).astype(np.uint8)
    raw = camera.disparity.to_raw(plane_depth(T_camera_landmark, camera))
    return SyntheticFrame(rgb=rgb, depth_raw=raw, corners=[], codes=[])


def sim_sequence(n: int, *, with_code: bool = True, height: float = 2.6, seed: int = 0):
    """``n`` consecutive frames of the robot driving slowly (0.3 m/s at 30 Hz) under the
    code (or an empty ceiling), as ``(rgb, depth_raw)`` pairs for the benchmarks."""
    from edgeloc.core.geometry import se2_to_se3
    from edgeloc.core.landmark import decode_payload
    from edgeloc.sim.camera import CameraRenderer, CeilingCode, CeilingPlane, CeilingScene

    payload = payload_at(1.0, 2.0, height, 36.0)
    codes = [CeilingCode(decode_payload(payload).matrix(), 0.21, payload)] if with_code else []
    poly = np.array([[-5.0, -5.0], [8.0, -5.0], [8.0, 8.0], [-5.0, 8.0]])
    r = CameraRenderer(CeilingScene([CeilingPlane(poly, height)], [], codes), seed=seed)
    t_bc = base_to_camera()
    frames = []
    for k in range(n):
        pose = np.array([0.85 + 0.01 * k, 2.05, 0.3 + 0.002 * k])
        frames.append(
            tuple(getattr(r.render(se2_to_se3(pose) @ t_bc), a) for a in ("rgb", "depth_raw"))
        )
    return frames


def measure_rates(n: int = 60, seed: int = 7) -> dict[str, dict[str, float]]:
    """Decode rate and CPU per frame of the decoder variants on simulator frames at
    1.7-2.0 m, normal light and with a light in view (the threshold's roles)."""
    import time

    import zxingcpp

    from edgeloc.core import qr
    from edgeloc.core.threshold import adaptive_threshold, adaptive_threshold_downscaled, downscale

    def zx(img, **kw):
        opts = {
            "formats": zxingcpp.BarcodeFormat.QRCode,
            "try_invert": False,
            "try_downscale": False,
        }
        opts.update(kw)
        return [b.text for b in zxingcpp.read_barcodes(img, **opts)]

    def fallback(g):
        return zx(g) or zx(adaptive_threshold(g))

    variants = {
        "grey (ours)": zx,
        "paper threshold": lambda g: zx(adaptive_threshold(g)),
        "grey, then threshold if nothing": fallback,
        "2x downscaled grey": lambda g: zx(downscale(g, 2)),
        "2x downscaled threshold": lambda g: zx(adaptive_threshold_downscaled(g, 2)),
        "zxing defaults": lambda g: [b.text for b in zxingcpp.read_barcodes(g)],
        "zxing try_downscale": lambda g: zx(g, try_downscale=True),
        "opencv": lambda g: [t for t, _, _ in qr.decode_opencv(g)],
    }
    out: dict[str, dict[str, float]] = {}
    for light in (False, True):
        shots = [s for s in sim_shots(n, seed=seed + light, light=light) if s.corners is not None]
        greys = [cv2.cvtColor(s.rgb, cv2.COLOR_RGB2GRAY) for s in shots]
        for name, fn in variants.items():
            t0 = time.process_time()
            found = [fn(g) for g in greys]
            dt = (time.process_time() - t0) / len(greys)
            ok = sum(s.payload in f for s, f in zip(shots, found, strict=True))
            wrong = sum(sum(t != s.payload for t in f) for s, f in zip(shots, found, strict=True))
            key = f"{'light' if light else 'normal'}: {name}"
            out[key] = {"rate": ok / len(shots), "wrong": wrong, "ms": 1000 * dt, "n": len(shots)}
    return out


def measure_accuracy(n: int = 80, light: bool = False, seed: int = 1) -> dict[str, dict]:
    """Decode rate and pose errors (medians, p90) of ours, the paper's pipeline, and ours
    with the paper's corner-depth lookup, on simulator frames at 1.7-2.0 m."""
    import math

    from edgeloc.core.geometry import angle_diff
    from edgeloc.core.vision import VisionPipeline, VisionSettings

    shots = [s for s in sim_shots(n, seed=seed, light=light) if s.corners is not None]
    configs = {
        "ours": VisionSettings(tracker=False),
        "paper": VisionSettings(mode="paper"),
        "ours with paper depth lookup": VisionSettings(tracker=False, depth_method="paper"),
    }
    out = {}
    for name, params in configs.items():
        pipe = VisionPipeline(params, CameraModel(), base_to_camera())
        dec = wrong = 0
        pos, yaw, rp, ry, rej = [], [], [], [], {}
        for s in shots:
            res = pipe.process(s.rgb, s.depth_raw)
            dec += any(d.payload == s.payload for d in res.detections)
            wrong += sum(d.payload != s.payload for d in res.detections)
            for r in res.rejections:
                rej[str(r.reason)] = rej.get(str(r.reason), 0) + 1
            for o in res.observations:
                t = o.camera.T_camera_landmark
                pos.append(100 * float(np.linalg.norm(t[:3, 3] - s.T_camera_landmark[:3, 3])))
                d_r = t[:3, :3].T @ s.T_camera_landmark[:3, :3]
                yaw.append(abs(math.degrees(math.atan2(d_r[1, 0], d_r[0, 0]))))
            if res.fix is not None:
                rp.append(100 * float(np.hypot(*(res.fix.pose[:2] - s.robot_pose[:2]))))
                ry.append(abs(math.degrees(float(angle_diff(res.fix.yaw, s.robot_pose[2])))))

        def stats(v: list[float]) -> list[float]:
            return (
                [round(float(np.median(v)), 3), round(float(np.percentile(v, 90)), 3)] if v else []
            )

        out[name] = {
            "frames": len(shots),
            "decoded": round(dec / len(shots), 3),
            "wrong_payloads": wrong,
            "fixes": len(rp),
            "rejections": rej,
            "camera_pos_cm_med_p90": stats(pos),
            "camera_yaw_deg_med_p90": stats(yaw),
            "robot_pos_cm_med_p90": stats(rp),
            "robot_yaw_deg_med_p90": stats(ry),
        }
    return out


def measure_corners(n: int = 60, seed: int = 1) -> dict[str, list[float]]:
    """Corner error (px) of zxing's corners and of the refined ones, per corner TL TR BR
    BL (median) and overall p90, on simulator frames at 1.7-2.0 m."""
    from edgeloc.core import qr

    shots = [s for s in sim_shots(n, seed=seed) if s.corners is not None]
    raw, ref = [], []
    for s in shots:
        for d in qr.detect(cv2.cvtColor(s.rgb, cv2.COLOR_RGB2GRAY)):
            if d.payload == s.payload:
                raw.append(np.linalg.norm(d.decoder_corners - s.corners, axis=1))
                ref.append(np.linalg.norm(d.corners - s.corners, axis=1))
    out = {}
    for name, e in (("zxing", np.array(raw)), ("refined", np.array(ref))):
        out[f"{name} median TL TR BR BL"] = [round(float(v), 3) for v in np.median(e, axis=0)]
        out[f"{name} p90 all"] = [round(float(np.percentile(e, 90)), 3)]
    out["codes"] = [len(raw), len(shots)]
    return out


def _main() -> None:
    """Hand-run measurements for the issue note: ``python tests/fakes/synthetic_codes.py``."""
    import argparse
    import json
    import sys
    import time

    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
    from edgeloc.evaluation import bench_vision as vision_bench

    p = argparse.ArgumentParser(description=_main.__doc__)
    p.add_argument("what", choices=("bench", "rates", "accuracy", "accuracy-light", "corners"))
    p.add_argument("--frames", type=int, default=30)
    p.add_argument("--repeat", type=int, default=5)
    p.add_argument("--clock", choices=("cpu", "wall"), default="cpu")
    args = p.parse_args()
    cv2.setNumThreads(1)
    if args.what == "corners":
        print(json.dumps(measure_corners(args.frames), indent=1))
        return
    if args.what.startswith("accuracy"):
        res = measure_accuracy(args.frames, light=args.what == "accuracy-light")
        print(json.dumps(res, indent=1))
        return
    if args.what == "rates":
        res = measure_rates(args.frames)
        print(
            json.dumps(
                {k: {a: round(b, 3) for a, b in v.items()} for k, v in res.items()}, indent=1
            )
        )
        return
    clock = time.process_time if args.clock == "cpu" else time.perf_counter
    with_code = sim_sequence(args.frames, with_code=True)
    without = sim_sequence(args.frames, with_code=False, seed=1)
    res = vision_bench.run_all(
        with_code, without, clock, CameraModel(), base_to_camera(), args.repeat
    )
    print(json.dumps({k: round(v, 3) for k, v in res.items()}, indent=2))


if __name__ == "__main__":
    _main()
