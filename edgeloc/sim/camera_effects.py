"""Image formation for the simulated Kinect: ceiling texture, optics, sensor, depth artefacts.

Everything here is either built once per renderer (texture atlases, lookup tables, noise
banks, vignetting) or is a whole-image numpy/OpenCV operation; :mod:`edgeloc.sim.camera`
does the geometry and calls these. Radiance is linear and measured in "white paper under
the building's normal light" (1.0); the sensor maps it to 8-bit through the exposure the
auto-exposure picks, shot and read noise, a gamma curve and an RGGB Bayer mosaic.
Numbers and what they were matched against are in ``docs/sim-camera.md``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import NDArray

from edgeloc.core.depth import RAW_NO_DATA, DisparityModel

F32 = NDArray[np.float32]

TEXTURE_RES_M = 0.003  # one atlas pixel on the ceiling (a camera pixel is ~3.3 mm at 1.75 m)
TILE_M = 0.6  # acoustic tile pitch (2 ft grid)
ATLAS_TILES = 4  # the atlas repeats every 4 x 4 tiles (2.4 m)
ATLAS_PX = round(ATLAS_TILES * TILE_M / TEXTURE_RES_M)
TEXTURES = ("tiles", "plaster")
GAMMA_LEVELS = 4096  # linear signal is quantised to 12 bits before the gamma curve
DEPTH_LUT_STEP_M = 0.00005
DEPTH_LUT_MAX_M = 10.0


@dataclass(frozen=True)
class SensorEffects:
    """Tunable image-formation constants (defaults: a Kinect v1 in an office, see docs)."""

    # optics
    psf_sigma_px: float = 0.6  # lens + demosaic softness at best focus
    focus_distance_m: float = 2.0  # fixed-focus lens
    defocus_px_per_dioptre: float = 1.2  # extra blur sigma per |1/z - 1/z_focus|
    vignetting_power: float = 4.0  # V = cos(theta)^4, natural vignetting: 0.43 in the corners
    # exposure: normal_exposure_s is what the AE picks for a plain ceiling at ambient 1
    target_level: float = 0.2  # mean linear signal the auto-exposure aims for
    normal_exposure_s: float = 0.010
    min_exposure_s: float = 0.0002
    max_gain: float = 4.0
    # glare from lights shining into the aperture (fractions of the light's excess radiance)
    glare_near: float = 0.08  # sigma glare_near_px: bloom around the light
    glare_near_px: float = 24.0
    glare_far: float = 0.03  # sigma glare_far_px: veiling haze across the frame
    glare_far_px: float = 110.0
    # sensor
    full_well_e: float = 900.0  # electrons at full scale and gain 1 (shot noise)
    read_noise: float = 0.004  # read noise, fraction of full scale
    gamma: float = 2.2
    channel_gain: tuple[float, float, float] = (1.085, 1.0, 0.974)  # R, G, B tint of the ceiling
    jpeg_quality: int | None = None  # None: the raw Bayer stream (freenect VIDEO_RGB)
    # depth (raw disparity counts)
    depth_noise_coarse: float = 0.78  # spatially correlated (~10 px blobs: the 9x9 matcher)
    depth_noise_fine: float = 0.12
    depth_coarse_cell_px: tuple[int, int] = (10, 10)  # blob size along x, y
    invalid_stripe_px: int = 8  # right edge of the depth image never has data
    projector_baseline_m: float = -0.075  # < 0: projector on the image's -x side
    light_hole_brightness: float = 8.0  # lights brighter than this blind the IR camera
    light_hole_margin_px: int = 3
    ink_hole_probability: float = 0.15  # toner black absorbs the IR pattern now and then


# --------------------------------------------------------------------------- texture


def _periodic_noise(rng: np.random.Generator, size: int, sigma: float) -> F32:
    """Zero-mean, unit-std Gaussian-filtered noise that tiles seamlessly (size x size)."""
    raw = rng.standard_normal((size, size), dtype=np.float32)
    if sigma <= 0:
        return raw
    pad = min(size, int(4 * sigma) + 1)
    big = np.pad(raw, pad, mode="wrap")
    blurred = cv2.GaussianBlur(big, (0, 0), sigma)[pad:-pad, pad:-pad]
    return ((blurred - blurred.mean()) / max(float(blurred.std()), 1e-9)).astype(np.float32)


def texture_atlas(kind: str, seed: int) -> F32:
    """A seamless ``ATLAS_PX`` square of ceiling reflectance for one surface kind.

    ``tiles``: fissured acoustic tiles (0.6 m) in a painted T-bar grid with shadow lines;
    ``plaster``: painted drywall (soffits), nearly uniform.
    """
    if kind not in TEXTURES:
        raise ValueError(f"unknown ceiling texture {kind!r}, expected one of {TEXTURES}")
    rng = np.random.default_rng(seed)
    n = ATLAS_PX
    if kind == "plaster":
        tex = 0.84 + 0.012 * _periodic_noise(rng, n, 30.0) + 0.006 * _periodic_noise(rng, n, 1.0)
        return np.clip(tex, 0.0, 1.0).astype(np.float32)
    tile_px = n // ATLAS_TILES
    per_tile = rng.normal(0.0, 0.015, (ATLAS_TILES, ATLAS_TILES)).astype(np.float32)
    tex = 0.76 + np.kron(per_tile, np.ones((tile_px, tile_px), np.float32))
    tex += 0.02 * _periodic_noise(rng, n, 25.0)  # mottling
    tex += 0.025 * _periodic_noise(rng, n, 1.2)  # fine grain
    fissures = _periodic_noise(rng, n, 2.0)
    tex -= 0.12 * np.clip(fissures - 1.6, 0.0, None)  # dark pits and worm holes
    # T-bar grid: a 24 mm white flange between tiles, a dark 3 mm shadow line on each side
    coord = np.arange(n) % tile_px
    flange = 4  # half-width in atlas px
    line = (coord < flange) | (coord >= tile_px - flange)
    shadow = (coord == flange) | (coord == tile_px - flange - 1)
    tex[line, :] = 0.86
    tex[:, line] = 0.86
    tex[shadow, :] *= 0.72
    tex[:, shadow] *= 0.72
    return np.clip(tex, 0.0, 1.0).astype(np.float32)


def padded_atlas(atlas: F32, pad_px: int = 1000) -> F32:
    """The atlas with ``pad_px`` of its own periodic continuation appended right and below.

    ``cv2.warpPerspective`` with ``BORDER_WRAP`` is ~10x slower than with a plain border
    when most coordinates fall outside the source; folding the view into the first period
    and padding lets the fast path cover any view up to ``pad_px`` wide (3 m at 3 mm).
    """
    return np.pad(atlas, ((0, pad_px), (0, pad_px)), mode="wrap")


# --------------------------------------------------------------------------- optics


def vignetting(width: int, height: int, fx: float, fy: float, cx: float, cy: float, power: float):
    """Relative illumination ``cos(theta)^power`` per pixel (float32, 1 at the axis)."""
    u = (np.arange(width, dtype=np.float64) - cx) / fx
    v = (np.arange(height, dtype=np.float64) - cy) / fy
    tan2 = u[None, :] ** 2 + v[:, None] ** 2
    return ((1.0 + tan2) ** (-power / 2.0)).astype(np.float32)


def psf_sigma(effects: SensorEffects, distance_m: float) -> float:
    """Gaussian blur sigma (px) for a fixed-focus lens at ``distance_m``."""
    if not math.isfinite(distance_m) or distance_m <= 0:
        return effects.psf_sigma_px
    defocus = effects.defocus_px_per_dioptre * abs(
        1.0 / distance_m - 1.0 / effects.focus_distance_m
    )
    return math.hypot(effects.psf_sigma_px, defocus)


# --------------------------------------------------------------------------- sensor


def gamma_lut(gamma: float) -> NDArray[np.uint8]:
    """12-bit linear signal → 8-bit gamma-encoded output."""
    x = np.arange(GAMMA_LEVELS, dtype=np.float64) / (GAMMA_LEVELS - 1)
    return np.rint(255.0 * x ** (1.0 / gamma)).astype(np.uint8)


def bayer_gain(width: int, height: int, channel_gain: tuple[float, float, float]) -> F32:
    """Per-pixel channel gain of an RGGB mosaic (R at even row/col, B at odd row/col)."""
    r, g, b = channel_gain
    out = np.full((height, width), g, np.float32)
    out[0::2, 0::2] = r
    out[1::2, 1::2] = b
    return out


# OpenCV names Bayer patterns by the 2x2 block starting at (1, 1): an RGGB mosaic is "BG".
BAYER_TO_RGB = cv2.COLOR_BayerBG2RGB


class NoiseBank:
    """A precomputed field of standard normals; frames take random shifted views of it.

    Drawing 300 000 fresh normals costs ~5 ms per frame; a random window into a field
    twice the frame size, with a random sign, looks the same to a decoder.
    """

    def __init__(self, rng: np.random.Generator, height: int, width: int) -> None:
        self.field = rng.standard_normal((2 * height, 2 * width), dtype=np.float32)
        self.height = height
        self.width = width

    def draw(self, rng: np.random.Generator, out: F32) -> F32:
        """Fill ``out`` (height x width) with a window of the field, sign flipped at random."""
        dy = int(rng.integers(0, self.height))
        dx = int(rng.integers(0, self.width))
        view = self.field[dy : dy + self.height, dx : dx + self.width]
        if rng.random() < 0.5:
            np.negative(view, out=out)
        else:
            out[...] = view
        return out


# --------------------------------------------------------------------------- depth


class DepthQuantiser:
    """Metres → continuous raw disparity by table, so noise can go in before rounding.

    The table is the inverse of ``DisparityModel.to_metres`` sampled every 0.05 mm, held
    inside ``DisparityModel.to_raw``'s rounding cell at every node; rounding it gives
    ``to_raw`` except within 0.025 mm of a rounding boundary (about 1 % of depths at
    1.75 m, then off by one count, far below the sensor noise). Out-of-range depth maps
    past 2047 and so becomes "no data".
    """

    def __init__(self, model: DisparityModel) -> None:
        raws = np.arange(RAW_NO_DATA, dtype=np.float64)
        z_of_raw = model.to_metres(raws).astype(np.float64)
        ok = np.isfinite(z_of_raw)
        z_ok, r_ok = z_of_raw[ok], raws[ok]
        order = np.argsort(z_ok)
        z_ok, r_ok = z_ok[order], r_ok[order]
        grid = np.arange(0.0, DEPTH_LUT_MAX_M, DEPTH_LUT_STEP_M)
        cont = np.interp(grid, z_ok, r_ok)  # piecewise linear between integer raws
        exact = model.to_raw(grid).astype(np.float64)
        # keep the interpolant inside to_raw's rounding cell, so rint() reproduces it exactly
        valid = exact < RAW_NO_DATA
        cont = np.where(valid, np.clip(cont, exact - 0.4999, exact + 0.4999), 4 * RAW_NO_DATA)
        self.table = cont.astype(np.float32)
        self.scale = np.float32(1.0 / DEPTH_LUT_STEP_M)

    def continuous_raw(self, metres: F32, index: NDArray[np.int32], out: F32) -> F32:
        """Continuous raw for finite ``metres`` (<= 0 or > 10 m → far beyond 2047)."""
        np.multiply(metres, self.scale, out=out)
        np.add(out, np.float32(0.5), out=out)
        np.clip(out, -1.0, float(len(self.table)), out=out)
        index[...] = out
        np.take(self.table, index, out=out, mode="clip")  # index -1 → z = 0 → no data
        return out


def coarse_noise(
    rng: np.random.Generator, height: int, width: int, cell_px: tuple[int, int]
) -> F32:
    """Spatially correlated unit-std noise: normals on a coarse grid (cell x, y), upsampled."""
    cx, cy = cell_px
    gh, gw = height // cy + 2, width // cx + 2
    grid = rng.standard_normal((gh, gw), dtype=np.float32)
    up = cv2.resize(grid, (gw * cx, gh * cy), interpolation=cv2.INTER_LINEAR)
    oy, ox = int(rng.integers(0, cy)), int(rng.integers(0, cx))
    # bilinear interpolation of unit normals has std ~0.67 between knots; restore 1
    return up[oy : oy + height, ox : ox + width] * np.float32(1.0 / 0.67)


SHADOW_STEP_M = 0.04  # depth steps smaller than this cast no visible shadow


def shadow_mask(depth_m: F32, width_px: int, projector_on_plus_x: bool) -> NDArray[np.bool_]:
    """Far-surface pixels the IR projector cannot light, next to a nearer surface.

    A near edge throws a shadow ``fx * |b| * (1/z_near - 1/z_far)`` pixels wide (the
    caller's ``width_px``) onto the far surface, on the side away from the projector:
    left of near things if the projector is on the image's +x side, right of them
    otherwise (as in the real libfreenect frame, see docs/sim-camera.md). Depth <= 0 is
    "no surface" and casts nothing.
    """
    far = np.where(depth_m > 0, depth_m, np.float32(1e3))
    kernel = np.ones((1, max(1, width_px) + 1), np.uint8)
    # erode = running minimum over [u, u + width] (anchor left) or [u - width, u] (right)
    anchor = (0, 0) if projector_on_plus_x else (kernel.shape[1] - 1, 0)
    nearest = cv2.erode(far, kernel, anchor=anchor, borderType=cv2.BORDER_REPLICATE)
    far -= nearest
    return far > SHADOW_STEP_M


# --------------------------------------------------------------------------- statistics


def frame_statistics(rgb: NDArray[np.uint8], depth_raw: NDArray[np.uint16]) -> dict[str, float]:
    """Figures to compare a frame with a real Kinect frame (``docs/sim-camera.md``).

    Depth: share of no-data pixels overall and left of the right-edge stripe, the stripe
    width, the residual of a cubic surface fitted to the raw values (noise plus
    quantisation, counts) and the share of equal horizontal / vertical neighbours (the
    Kinect's noise comes in blobs). Colour: grey mean and std, the std of the detail
    above a 2 px Gaussian (texture plus sensor noise), and the radial brightness profile
    (ten rings from the centre to the corner, relative to the centre).
    """
    d = depth_raw.astype(np.float64)
    h, w = d.shape
    valid = depth_raw < RAW_NO_DATA
    stripe = 0
    while stripe < w and not valid[:, w - 1 - stripe].any():
        stripe += 1
    vv, uu = np.mgrid[0:h, 0:w]
    u, v, z = uu[valid] / w, vv[valid] / h, d[valid]
    basis = np.column_stack(
        [np.ones_like(u), u, v, u * u, u * v, v * v, u**3, v**3, u * u * v, u * v * v]
    )
    coef, *_ = np.linalg.lstsq(basis, z, rcond=None)
    residual = z - basis @ coef
    both_x = valid[:, 1:] & valid[:, :-1]
    both_y = valid[1:] & valid[:-1]
    grey = rgb.astype(np.float32) @ np.array([0.299, 0.587, 0.114], np.float32)
    detail = grey - cv2.GaussianBlur(grey, (0, 0), 2.0)
    radius = np.hypot(uu - (w - 1) / 2, vv - (h - 1) / 2) / math.hypot((w - 1) / 2, (h - 1) / 2)
    rings = [float(grey[(radius >= r) & (radius < r + 0.1)].mean()) for r in np.arange(0, 1, 0.1)]
    stats = {
        "depth_invalid_share": float(1.0 - valid.mean()),
        "depth_invalid_share_left_of_stripe": float(1.0 - valid[:, : w - stripe].mean()),
        "depth_stripe_px": float(stripe),
        "depth_residual_std_counts": float(residual.std()),
        "depth_equal_neighbours_x": float((np.diff(d, axis=1)[both_x] == 0).mean()),
        "depth_equal_neighbours_y": float((np.diff(d, axis=0)[both_y] == 0).mean()),
        "grey_mean": float(grey.mean()),
        "grey_std": float(grey.std()),
        "grey_detail_std": float(detail.std()),
    }
    for i, ring in enumerate(rings):
        stats[f"radial_{i}"] = ring / rings[0]
    return stats
