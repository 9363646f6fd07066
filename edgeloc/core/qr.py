"""QR landmark detection: zxing-cpp decode, sub-pixel corners, mirror check.

**Contract**: :func:`detect` ``(image) -> list[Detection]`` for a BGR or grey uint8 image.
``Detection.corners`` is 4x2 float64 pixel coordinates (pixel centres at integers, the
OpenCV/ROS camera convention) of the symbol's outer corners, in the code's own order
TL, TR, BR, BL as set by its finder patterns. zxing-cpp decodes (OpenCV's detector only if it
is missing); the corners are refined on the finder-pattern edges. Decoder choice,
measurements and the corner refinement: docs/vision.md §QR detection.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from functools import lru_cache

import numpy as np
from numpy.typing import NDArray

from edgeloc.core.landmark import QR_MODULES

MAX_DECODE_SIDE_PX = 1280  # larger images are shrunk before decoding (corners scaled back)


@dataclass(frozen=True, eq=False)
class Detection:
    """One decoded code: its text and where it is in the image."""

    payload: str
    corners: NDArray[np.float64]  # (4, 2) TL, TR, BR, BL; pixel centres at integers
    quality: float  # 0…1: finder-edge contrast × share of edge points that fit
    corner_sigma_px: float = math.nan  # RMS of the edge fit, px; NaN if not refined
    refined: bool = False
    decoder_corners: NDArray[np.float64] = field(default_factory=lambda: np.zeros((4, 2)))
    modules: int = QR_MODULES  # symbol width in modules: 21 (version 1), 25 (version 2)
    mirrored: bool = False  # printed mirror-image (or seen through the paper)
    followed: bool = False  # payload from the track's module grid, not decoded this frame

    @property
    def centre(self) -> NDArray[np.float64]:
        """Image of the symbol centre: intersection of the diagonals (projective)."""
        return diagonal_intersection(self.corners)

    @property
    def side_px(self) -> float:
        """Mean side length in pixels."""
        (ax, ay), (bx, by), (cx, cy), (dx, dy) = self.corners.tolist()
        return 0.25 * (
            math.hypot(bx - ax, by - ay)
            + math.hypot(cx - bx, cy - by)
            + math.hypot(dx - cx, dy - cy)
            + math.hypot(ax - dx, ay - dy)
        )


def diagonal_intersection(c: NDArray[np.float64]) -> NDArray[np.float64]:
    """Where the diagonals TL-BR and TR-BL of a quadrilateral cross (plain floats: hot)."""
    (x0, y0), (x1, y1), (x2, y2), (x3, y3) = c.tolist()
    # lines through (p0, p2) and (p1, p3) in homogeneous form, then their intersection
    a1, b1, c1 = y0 - y2, x2 - x0, x0 * y2 - x2 * y0
    a2, b2, c2 = y1 - y3, x3 - x1, x1 * y3 - x3 * y1
    w = a1 * b2 - a2 * b1
    if abs(w) < 1e-12:
        return c.mean(axis=0)
    return np.array([(b1 * c2 - b2 * c1) / w, (a2 * c1 - a1 * c2) / w])


def median_of(x: NDArray[np.float64]) -> float:
    """Upper median without np.median's overhead (robust scales only)."""
    k = len(x) // 2
    return float(np.partition(x, k)[k])


# --------------------------------------------------------------------------- decoders


def zxing_available() -> bool:
    try:
        import zxingcpp  # noqa: F401
    except ImportError:
        return False
    return True


Decoded = tuple[str, NDArray[np.float64], int]  # text, corners (pixel centres), modules


def _modules_of(version: object, text: str) -> int:
    try:
        return 17 + 4 * int(str(version))
    except ValueError:
        return 25 if len(text) == 34 else QR_MODULES


def decode_zxing(grey: NDArray[np.uint8]) -> list[Decoded]:
    """zxing-cpp on a grey image: ``[(text, corners TL TR BR BL, modules)]``."""
    import zxingcpp

    if grey.size == 0:  # zxing-cpp raises on an empty image; there is nothing to read
        return []
    out = []
    for b in zxingcpp.read_barcodes(
        grey,
        formats=zxingcpp.BarcodeFormat.QRCode,
        try_invert=False,
        try_downscale=False,
    ):
        p = b.position
        pts = (p.top_left, p.top_right, p.bottom_right, p.bottom_left)
        # zxing reports pixel-edge coordinates; shift to pixel centres.
        corners = np.array([[q.x, q.y] for q in pts], dtype=np.float64) - 0.5
        out.append((b.text, corners, _modules_of(b.extra.get("Version", ""), b.text)))
    return out


def decode_opencv(grey: NDArray[np.uint8]) -> list[Decoded]:
    """OpenCV's QRCodeDetector (fallback only; slower and shorter range than zxing)."""
    import cv2

    ok, texts, points, _ = cv2.QRCodeDetector().detectAndDecodeMulti(grey)
    if not ok or points is None:
        return []
    return [
        (t, np.asarray(p, dtype=np.float64).reshape(4, 2), _modules_of("", t))
        for t, p in zip(texts, points, strict=True)
        if t
    ]


def decoder(backend: str = "auto"):
    """The decode function for ``backend`` ("auto", "zxing", "opencv")."""
    if backend == "zxing" or (backend == "auto" and zxing_available()):
        return decode_zxing
    if backend in ("auto", "opencv"):
        return decode_opencv
    raise ValueError(f"unknown QR backend {backend!r}")


# --------------------------------------------------------------------------- corner refinement


def symbol_corners(n: int) -> NDArray[np.float64]:
    """The outer corners TL, TR, BR, BL of an n x n symbol in module coordinates."""
    return np.array([[0.0, 0.0], [n, 0.0], [n, n], [0.0, n]], dtype=np.float64)


# Finder pattern (7x7): dark ring, light ring, dark 3x3 core. Each entry: edge offset from
# the pattern's origin, its extent along the edge, and the sign of the step along +normal.
_FINDER_EDGES = (
    (0, 0, 7, -1),
    (1, 1, 6, 1),
    (2, 2, 5, -1),
    (5, 2, 5, 1),
    (6, 1, 6, -1),
    (7, 0, 7, 1),
)
# Alignment pattern (5x5, versions >= 2): only its inner edges have known neighbours.
_ALIGN_EDGES = ((1, 1, 4, 1), (2, 2, 3, -1), (3, 2, 3, 1), (4, 1, 4, -1))


@lru_cache(maxsize=4)
def edge_model(n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Edge points of the finder (and alignment) patterns in module coordinates (0…n).

    Returns (points (N, 2), normals (N, 2), axis (N,) 0 = line x = c / 1 = line y = c,
    c (N,), polarity (N,): sign of the intensity step along +normal).
    """
    groups = [
        ((0.0, 0.0), _FINDER_EDGES),
        ((n - 7.0, 0.0), _FINDER_EDGES),
        ((0.0, n - 7.0), _FINDER_EDGES),
    ]
    if n >= 25:  # version >= 2: the bottom-right alignment pattern, 5x5 at n-9 ... n-4
        groups.append(((n - 9.0, n - 9.0), _ALIGN_EDGES))
    pts, nrm, axis, value, pol = [], [], [], [], []
    for (ox, oy), edges in groups:
        for e, lo, hi, s in edges:
            along = np.arange(lo + 0.5, hi, 1.0)
            for a in (0, 1):
                if a == 0:  # vertical line x = ox + e
                    p = np.column_stack([np.full_like(along, ox + e), oy + along])
                    nv, c = (1.0, 0.0), ox + e
                else:  # horizontal line y = oy + e
                    p = np.column_stack([ox + along, np.full_like(along, oy + e)])
                    nv, c = (0.0, 1.0), oy + e
                pts.append(p)
                nrm.append(np.tile(nv, (len(p), 1)))
                axis.append(np.full(len(p), a))
                value.append(np.full(len(p), c))
                pol.append(np.full(len(p), s))
    out = (
        np.vstack(pts),
        np.vstack(nrm),
        np.concatenate(axis),
        np.concatenate(value),
        np.concatenate(pol).astype(np.float64),
    )
    for arr in out:
        arr.setflags(write=False)
    return out


_PROFILE_HALF = 0.7  # modules either side of the predicted edge


@lru_cache(maxsize=4)
def _symbol_corners32(n: int) -> np.ndarray:
    out = symbol_corners(n).astype(np.float32)
    out.setflags(write=False)
    return out


def homography_from_corners(corners: NDArray[np.float64], n: int = QR_MODULES) -> np.ndarray:
    """Module coordinates (0…n) → image pixels, from the four corners."""
    import cv2

    return cv2.getPerspectiveTransform(_symbol_corners32(n), corners.astype(np.float32))


@dataclass(frozen=True)
class Refinement:
    corners: NDArray[np.float64]
    sigma_px: float
    quality: float
    ok: bool


def refine_corners(
    grey: NDArray[np.uint8],
    corners: NDArray[np.float64],
    modules: int = QR_MODULES,
    passes: int = 1,
) -> Refinement:
    """Sub-pixel corners from the finder-pattern edges (docs/vision.md §QR detection).

    Hot (every tracked frame): a few dozen whole-array operations, no per-point Python."""
    import cv2

    n_edges = len(edge_model(modules)[0])
    (ax, ay), (bx, by), (cx, cy), (dx, dy) = corners.tolist()
    side = 0.25 * (
        math.hypot(bx - ax, by - ay)
        + math.hypot(cx - bx, cy - by)
        + math.hypot(dx - cx, dy - cy)
        + math.hypot(ax - dx, ay - dy)
    )
    module_px = side / modules
    k = min(max(math.ceil(2 * _PROFILE_HALF * module_px / 0.3), 15), 41)
    samples, mid = _profile_samples(modules, k)
    polarity32 = _polarity32(modules)
    # Work on a float crop around the code (converting the whole frame costs more).
    hgt, wid = grey.shape
    pad = 2.0 * module_px + 2.0
    x0 = max(math.floor(min(ax, bx, cx, dx) - pad), 0)
    y0 = max(math.floor(min(ay, by, cy, dy) - pad), 0)
    x1 = min(math.ceil(max(ax, bx, cx, dx) + pad) + 1, wid)
    y1 = min(math.ceil(max(ay, by, cy, dy) + pad) + 1, hgt)
    if x1 - x0 < 8 or y1 - y0 < 8:
        return Refinement(corners, math.nan, 0.0, False)
    img = grey[y0:y1, x0:x1].astype(np.float32)
    h = homography_from_corners(corners, modules)
    quality, sigma, ok = 0.0, math.nan, False
    for _ in range(passes):
        # the crop's homography: h followed by the shift to the crop's origin
        hs = h.copy()
        hs[0] -= x0 * h[2]
        hs[1] -= y0 * h[2]
        # profiles laid out (k, N): every reduction below runs across the N edge points
        maps = cv2.perspectiveTransform(samples, hs).reshape(k, n_edges, 2)
        prof = cv2.remap(img, maps, None, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        spread = prof.max(axis=0)
        spread -= prof.min(axis=0)
        contrast = median_of(spread)
        if contrast < 8.0:
            return Refinement(corners, math.nan, 0.0, False)
        grad = prof[1:] - prof[:-1]
        grad *= polarity32
        np.maximum(grad, 0.0, out=grad)
        mass = grad.sum(axis=0)
        offset = (mid @ grad) / np.maximum(mass, 1e-9)
        good = (mass > 0.4 * contrast) & (np.abs(offset) < _PROFILE_HALF - 0.15)
        n_good = int(np.count_nonzero(good))
        if n_good < 40:
            return Refinement(corners, math.nan, 0.0, False)
        fitted = _fit_correction(modules, offset, good)
        if fitted is None:
            return Refinement(corners, math.nan, 0.0, False)
        c_inv, rms_mod = fitted
        h = h @ c_inv
        h /= h[2, 2]
        quality = min(1.0, contrast / 128.0) * n_good / n_edges
        sigma = rms_mod * module_px
        ok = True
    new = cv2.perspectiveTransform(_symbol_corners64(modules), h)[0]
    if float(np.abs(new - corners).max()) > 1.5 * module_px + 1.0:
        return Refinement(corners, math.nan, quality, False)
    return Refinement(new, sigma, quality, ok)


@lru_cache(maxsize=4)
def _symbol_corners64(n: int) -> np.ndarray:
    out = symbol_corners(n)[None]
    out.setflags(write=False)
    return out


@lru_cache(maxsize=4)
def _polarity32(modules: int) -> np.ndarray:
    out = edge_model(modules)[4].astype(np.float32)
    out.setflags(write=False)
    return out


@lru_cache(maxsize=32)
def _profile_samples(modules: int, k: int) -> tuple[np.ndarray, np.ndarray]:
    """Sample positions (1, k*N, 2) float32 across every edge point in module coordinates
    (sample-major: all N edge points at the first offset, then the next), and the k-1
    midpoints between samples (offsets along the normal, modules)."""
    pts0, normals, *_ = edge_model(modules)
    s = np.linspace(-_PROFILE_HALF, _PROFILE_HALF, k)
    out = (pts0[None, :, :] + s[:, None, None] * normals[None, :, :]).reshape(1, -1, 2)
    out = out.astype(np.float32)
    mid = (0.5 * (s[1:] + s[:-1])).astype(np.float32)
    out.setflags(write=False)
    mid.setflags(write=False)
    return out, mid


def _format_words(dark: NDArray[np.bool_]) -> tuple[int, int]:
    """The two copies of the 15-bit format information, read as zxing does.

    ``dark[y, x]``. Copy 1 wraps the top-left finder, copy 2 is split between the
    top-right and bottom-left finders; in a correctly read symbol they are equal.
    """
    n = dark.shape[0]
    one = [(i, 8) for i in range(6)] + [(7, 8), (8, 8), (8, 7)] + [(8, j) for j in range(5, -1, -1)]
    two = [(8, j) for j in range(n - 1, n - 8, -1)] + [(i, 8) for i in range(n - 8, n)]

    def word(cells: list[tuple[int, int]]) -> int:
        w = 0
        for x, y in cells:
            w = (w << 1) | int(dark[y, x])
        return w

    return word(one), word(two)


def is_mirrored(grey: NDArray[np.uint8], corners: NDArray[np.float64], modules: int) -> bool:
    """Whether the symbol is a mirror image of a QR code (zxing reads those silently).

    The module grid is sampled through the corners' homography; the two copies of the
    format information agree when read the normal way round and disagree when the
    symbol is mirrored (then they agree with rows and columns swapped). Each reading
    is scored by the distance of both copies to the nearest valid format word.
    """
    import cv2

    n = modules
    cells = _format_cells(n)  # (M, 2) x, y of every cell either reading needs
    h = homography_from_corners(corners, n)
    uv = cv2.perspectiveTransform((cells + 0.5).reshape(1, -1, 2), h).reshape(-1, 2)
    maps = uv.astype(np.float32).reshape(1, -1, 2)
    vals = cv2.remap(
        grey, maps[..., 0], maps[..., 1], cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE
    ).ravel()
    grid = np.full((n, n), np.nan, dtype=np.float32)
    grid[cells[:, 1], cells[:, 0]] = vals
    # Threshold half-way between the timing patterns' dark and light modules: single
    # modules like the format bits, so blurred as much. (The 3x3 finder cores against
    # their rings, as before, put it too dark: at 2.6 px a module the blur left isolated
    # dark format bits above it, and a genuine code read as mirrored, 240 fixes lost on
    # `edgeloc sim`.)
    timing = _timing_cells(n)
    levels = grid[timing[:, 1], timing[:, 0]]
    on = (timing[:, 0] + timing[:, 1]) % 2 == 0  # dark at even coordinates
    dark = grid < 0.5 * (float(levels[on].mean()) + float(levels[~on].mean()))
    normal = sum(_format_distance(w) for w in _format_words(dark))
    mirror = sum(_format_distance(w) for w in _format_words(dark.T))
    # BCH(15,5) words are >= 7 bits apart: a clear margin, not a coin toss on blur
    return mirror + 3 <= normal


@lru_cache(maxsize=4)
def _timing_cells(n: int) -> np.ndarray:
    """Integer (x, y) of the timing patterns: row 6 and column 6 between the finders."""
    out = np.array(
        [(j, 6) for j in range(8, n - 8)] + [(6, j) for j in range(8, n - 8)], dtype=np.int64
    )
    out.setflags(write=False)
    return out


@lru_cache(maxsize=4)
def _format_cells(n: int) -> np.ndarray:
    """Integer (x, y) of the format-information cells (both readings) and the timing
    patterns (the threshold)."""
    one = [(i, 8) for i in range(6)] + [(7, 8), (8, 8), (8, 7)] + [(8, j) for j in range(6)]
    two = [(8, j) for j in range(n - 7, n)] + [(i, 8) for i in range(n - 8, n)]
    cells = {*one, *two, *map(tuple, _timing_cells(n).tolist())}
    cells |= {(y, x) for x, y in cells}  # the transposed reading
    out = np.array(sorted(cells), dtype=np.int64)
    out.setflags(write=False)
    return out


def module_levels(
    grey: NDArray[np.uint8], corners: NDArray[np.float64], modules: int = QR_MODULES
) -> NDArray[np.float32]:
    """The symbol's module grid ``[row, col]``, sampled at the module centres through the
    corners' homography, as signed levels: 0 half-way between the finder cores (dark) and
    the rings around them (light), -0.5 at dark, +0.5 at light."""
    import cv2

    n = modules
    h = homography_from_corners(corners, n)
    uv = cv2.perspectiveTransform(_module_centres(n), h)
    vals = cv2.remap(
        grey, uv[..., 0], uv[..., 1], cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE
    ).reshape(n, n)
    dark = (int(vals[3, 3]) + int(vals[3, n - 4]) + int(vals[n - 4, 3])) / 3.0
    light = (int(vals[1, 1]) + int(vals[1, n - 2]) + int(vals[n - 2, 1])) / 3.0
    levels = vals.astype(np.float32)
    levels -= 0.5 * (dark + light)
    levels /= max(light - dark, 1.0)
    return levels


GRID_CONFIDENT = 0.1  # a module counts when its level is this far from the midpoint


def grid_disagreement(
    a: NDArray[np.float32], b: NDArray[np.float32], confident: float = GRID_CONFIDENT
) -> tuple[int, int]:
    """Modules read dark in one grid and light in the other, among those read clearly in
    both (blur leaves isolated modules near the midpoint), and how many were compared."""
    both = (np.abs(a) > confident) & (np.abs(b) > confident)
    return int(np.count_nonzero(both & ((a > 0) != (b > 0)))), int(np.count_nonzero(both))


@lru_cache(maxsize=4)
def _module_centres(n: int) -> np.ndarray:
    """(1, n*n, 2) float32 module-centre coordinates, row by row."""
    c = np.arange(n, dtype=np.float32) + 0.5
    xy = np.stack(np.meshgrid(c, c), axis=-1).reshape(1, -1, 2)
    xy.setflags(write=False)
    return xy


def _bch_format(data: int) -> int:
    v = data << 10
    for i in range(14, 9, -1):
        if v & (1 << i):
            v ^= 0x537 << (i - 10)
    return ((data << 10) | v) ^ 0x5412


_FORMAT_WORDS = tuple(_bch_format(d) for d in range(32))


@lru_cache(maxsize=1)
def _format_distance_table() -> np.ndarray:
    """Distance of every 15-bit word to the nearest valid format word (built once, in
    64 KiB: the all-pairs bit matrix would take 27 MB, the robot process's peak)."""
    words = np.arange(1 << 15, dtype=np.uint16)
    popcount = np.zeros(1 << 15, dtype=np.uint8)
    for bit in range(15):
        popcount += ((words >> bit) & 1).astype(np.uint8)
    best = np.full(1 << 15, 15, dtype=np.uint8)
    for valid in _FORMAT_WORDS:
        np.minimum(best, popcount[words ^ np.uint16(valid)], out=best)
    best.setflags(write=False)
    return best


def _format_distance(word: int) -> int:
    """Bits to flip to reach a valid (masked) format word."""
    return int(_format_distance_table()[word])


@lru_cache(maxsize=4)
def _fit_model(
    n: int,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, float, np.ndarray, np.ndarray]:
    """The edge model in normalised module coordinates (centre 0, half-width 1), laid out
    for :func:`_fit_correction`: points and normals as homogeneous rows (N, 3), the
    coefficients of each point's constraint row (N, 3: vertical, horizontal, -target),
    whether it is on a vertical edge, the normalisation's scale, and the normalisation
    as homographies (module coordinates → normalised ones, and back)."""
    pts0, normals, axis, value, _ = edge_model(n)
    s, c = 2.0 / n, 0.5 * n
    p3 = np.column_stack([(pts0 - c) * s, np.ones(len(pts0))])
    n3 = np.column_stack([normals * s, np.zeros(len(pts0))])
    target = (value - c) * s
    vert = axis == 0
    coef = np.column_stack([vert, ~vert, -target]).astype(np.float64)
    fwd = np.array([[s, 0.0, -s * c], [0.0, s, -s * c], [0.0, 0.0, 1.0]])
    back = np.array([[1.0 / s, 0.0, c], [0.0, 1.0 / s, c], [0.0, 0.0, 1.0]])
    for arr in (p3, n3, coef, vert, fwd, back):
        arr.setflags(write=False)
    return p3, n3, coef, vert, s, fwd, back


def _fit_correction(
    n: int, offset: np.ndarray, good: np.ndarray
) -> tuple[np.ndarray, float] | None:
    """The homography C⁻¹ (module coordinates → the current estimate's module coordinates)
    that puts every found edge point back on its line: found at ``offset`` modules along
    its normal from where the current homography predicts it (``good`` ones only).

    The edges are fitted in the current estimate's own normalised module frame, where the
    correction is close to the identity and well conditioned: linear DLT, then one
    reweighted pass (geometric scaling, Tukey weights) if any residual is an outlier.
    Returns C⁻¹ (so that ``h @ C⁻¹`` is the refined module → pixel homography) and the
    RMS inlier residual in modules.
    """
    import cv2

    p3, n3, coef_all, vert_all, s, fwd, back = _fit_model(n)
    p = (p3 + offset[:, None] * n3)[good]  # found points, normalised (x, y, 1)
    coef = coef_all[good]
    vert = vert_all[good]
    target = -coef[:, 2]
    rows = (coef[:, :, None] * p[:, None, :]).reshape(len(p), 9)
    w = None
    g = np.zeros((3, 3))
    for _ in range(2):
        m = rows.T @ rows if w is None else (rows * w[:, None]).T @ rows
        g = np.linalg.eigh(m)[1][:, 0].reshape(3, 3)  # least-squares null vector
        q = p @ g.T
        qz = q[:, 2]
        if float(np.abs(qz).min()) < 1e-12:
            return None
        resid = np.where(vert, q[:, 0], q[:, 1]) / qz - target  # normalised units
        scale = max(1.4826 * median_of(np.abs(resid)), 0.02 * s)
        u = resid / (4.685 * scale)
        if w is None and float(np.abs(u).max()) < 1.0:
            break  # no outlier edge: the reweighted pass would change next to nothing
        w = np.maximum(1.0 - u * u, 0.0) ** 2 / (qz * qz)
    inl = np.abs(u) < 1.0
    n_inl = int(np.count_nonzero(inl))
    if n_inl < 20:
        return None
    ok, g_inv = cv2.invert(g)  # 3x3: a fraction of numpy's call overhead
    if not ok:
        return None
    r = resid[inl]
    return back @ g_inv @ fwd, math.sqrt(float(r @ r) / n_inl) / s


# --------------------------------------------------------------------------- detect


def as_grey(image: NDArray[np.uint8], order: str = "bgr") -> NDArray[np.uint8]:
    if image.dtype != np.uint8:
        raise ValueError(f"expected a uint8 image, got {image.dtype}")
    if image.ndim == 2:
        return image
    import cv2

    if image.ndim == 3 and image.shape[2] == 3:
        code = cv2.COLOR_BGR2GRAY if order == "bgr" else cv2.COLOR_RGB2GRAY
        return cv2.cvtColor(image, code)
    if image.ndim == 3 and image.shape[2] == 4:
        code = cv2.COLOR_BGRA2GRAY if order == "bgr" else cv2.COLOR_RGBA2GRAY
        return cv2.cvtColor(image, code)
    raise ValueError(f"expected a grey or BGR image, got shape {image.shape}")


def shifted(d: Detection, offset: NDArray[np.float64]) -> Detection:
    """A detection made on a crop, moved back into full-frame pixels."""
    return replace(d, corners=d.corners + offset, decoder_corners=d.decoder_corners + offset)


def already_seen(dets: list[Detection], text: str, corners: NDArray[np.float64]) -> bool:
    c = corners.mean(axis=0)
    side = float(np.abs(corners[0] - corners[2]).max())
    return any(
        d.payload == text and float(np.abs(d.corners.mean(axis=0) - c).max()) < 0.5 * side
        for d in dets
    )


def decode_any_size(grey: NDArray[np.uint8], decode) -> list[Decoded]:
    side = max(grey.shape)
    if side <= MAX_DECODE_SIDE_PX:
        return decode(grey)
    import cv2

    f = math.ceil(side / MAX_DECODE_SIDE_PX)
    small = cv2.resize(grey, (grey.shape[1] // f, grey.shape[0] // f), interpolation=cv2.INTER_AREA)
    # small pixel centre j covers big pixels f*j ... f*j + f-1: centre f*j + (f-1)/2
    return [(t, c * f + (f - 1) / 2.0, n) for t, c, n in decode(small)]


def make_detection(
    grey: NDArray[np.uint8],
    text: str,
    corners: NDArray[np.float64],
    modules: int = QR_MODULES,
    refine: bool = True,
    mirrored: bool | None = None,
) -> Detection:
    """A :class:`Detection` from decoder output, with refined corners when they fit.

    ``mirrored`` skips the mirror-image check when it is already known (a tracked code).
    """
    r = refine_corners(grey, corners, modules) if refine else None
    best = r.corners if r is not None and r.ok else corners
    if mirrored is None:
        mirrored = is_mirrored(grey, best, modules)
    if r is not None and r.ok:
        return Detection(text, r.corners, r.quality, r.sigma_px, True, corners, modules, mirrored)
    quality = r.quality if r is not None else 0.0
    return Detection(text, corners, quality, math.nan, False, corners, modules, mirrored)


def detect(
    image: NDArray[np.uint8], *, refine: bool = True, backend: str = "auto"
) -> list[Detection]:
    """Every QR code in a BGR or grey uint8 image (**contract**).

    Corners are refined to sub-pixel accuracy unless ``refine=False``; a code whose
    finder edges cannot be fitted keeps the decoder's corners (``refined`` False).
    """
    grey = as_grey(image)
    found = decode_any_size(grey, decoder(backend))
    return [make_detection(grey, t, c, n, refine) for t, c, n in _unique_raw(found)]


def _unique_raw(found: list[Decoded]) -> list[Decoded]:
    """Drop repeats of the same code (same payload, centres within half a side), e.g. one
    decoded both in its tracking crop and in the full frame."""
    out: list[Decoded] = []
    for d in found:
        c = d[1].mean(axis=0)
        side = float(np.abs(d[1][0] - d[1][2]).max())
        if not any(
            o[0] == d[0] and float(np.abs(o[1].mean(axis=0) - c).max()) < 0.5 * side for o in out
        ):
            out.append(d)
    return out
