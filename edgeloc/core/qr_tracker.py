"""Follow ceiling codes from frame to frame: decode near the codes seen last, read a
followed code's module grid instead of decoding it again, and scan the full frame only when
a code may have entered the view. Pure: images in, :class:`~edgeloc.core.qr.Detection` out.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from edgeloc.core.landmark import QR_MODULES
from edgeloc.core.qr import (
    Decoded,
    Detection,
    already_seen,
    as_grey,
    decode_any_size,
    decoder,
    grid_disagreement,
    make_detection,
    module_levels,
    refine_corners,
    shifted,
)

# Two different codes of one version and error-correction level differ in at least 18
# modules (Reed-Solomon distance n - k + 1 = 18 codewords at version 1-H), typically ~70
# (payloads 10 cm apart: 72). The same code read on 20 consecutive simulator frames: 0
# clear disagreements among >= 353 clearly read modules. A follow is accepted with at most
# MAX_GRID_ERRORS disagreements among at least MIN_GRID_COMPARED of the modules.
MAX_GRID_ERRORS = 4
_NEVER = 1 << 30  # frames since a full-frame scan, before the first one
MIN_GRID_COMPARED = 0.6
# The textured search (``texture_contrast``): sample step, box padding and alignment, and
# the box area beyond which the full frame is decoded instead (cropping would save little).
TEXTURE_STEP = 4
TEXTURE_PAD_PX = 32
TEXTURE_ALIGN_PX = 8  # zxing's local-average binariser works in 8x8 blocks
TEXTURE_FULL_SHARE = 0.6
_KERNEL_3X3 = np.ones((3, 3), np.uint8)


@dataclass(eq=False)
class _Track:
    payload: str
    corners: NDArray[np.float64]
    mirrored: bool
    modules: int = QR_MODULES
    template: NDArray[np.float32] | None = None  # module levels at the last decode
    velocity: NDArray[np.float64] = field(default_factory=lambda: np.zeros((4, 2)))
    since_decode: int = 0  # frames followed by its module grid since it was last decoded
    misses: int = 0


@dataclass(frozen=True, eq=False)
class _Found:
    detection: Detection
    template: NDArray[np.float32] | None  # None: the track keeps its own
    decoded: bool  # its payload was decoded this frame (a followed code confirmed, too)


class Tracker:
    """Decode near the codes seen last first; the full frame only when needed.

    Each frame, every track's region (its corners predicted from the last two frames,
    their bounding box widened by ``margin`` code sides plus ``slack_px``) is looked at
    as a crop. A code decoded within the last ``verify_every`` frames is *followed* there
    without decoding: its corners are refined from the prediction and its module grid is
    read and compared with the grid read when it was last decoded; at most
    ``max_grid_errors`` clearly differing modules keep its payload (a swapped code
    differs in at least 18, see :data:`MAX_GRID_ERRORS`). Otherwise, or when following
    fails, the crop is decoded.

    The full frame is decoded as well when a track was lost, every ``full_frame_every``
    frames while codes are tracked (to pick up codes entering the view), and every
    ``search_every`` frames while nothing is tracked (default 1: every frame; on the
    bench's loop, 2 missed a landmark that decodes in one frame of its passage only). A
    code decoded there overrides a followed one in its place. A track is dropped after
    ``max_misses`` frames without its code. While nothing is tracked, the search may
    decode the frame decimated by ``search_downscale`` (corners refined at full size),
    and, with ``still_diff`` > 0, skips a frame that differs from the last searched one
    (which found nothing) by less than ``still_diff`` grey levels at every pixel of an
    8x8-decimated thumbnail: standing still, nothing new can have come into view
    (``still`` tells a caller so after the update). With ``texture_contrast`` > 0 that
    search decodes only the box around the frame's texture (:func:`textured_box`), and
    nothing on a bare frame; the full frame if the box covers most of it.
    ``roi_fallback`` (e.g. the paper's threshold) is applied to a track's crop and
    decoded again when the plain crop fails: cheap, since the crop is small, and it
    rescues codes under glare.

    Counters: ``full_frames`` (full-frame decodes), ``roi_decodes`` (tracked crops looked
    at, decoded or followed), ``roi_followed`` (of those, followed without decoding),
    ``still_skips`` (searches skipped on an unchanged frame), ``texture_crops`` and
    ``texture_skips`` (searches decoded in the textured box, and skipped as bare).
    After each update ``searched`` tells whether the full frame was scanned and ``grey``
    holds that frame's grey image (None otherwise), for a caller's own full-frame pass.
    """

    def __init__(
        self,
        *,
        margin: float = 0.5,
        slack_px: float = 12.0,
        full_frame_every: int = 5,
        max_misses: int = 2,
        refine: bool = True,
        backend: str = "auto",
        roi_fallback: Callable[[NDArray[np.uint8]], NDArray[np.uint8]] | None = None,
        verify_every: int = 10,
        max_grid_errors: int = MAX_GRID_ERRORS,
        search_every: int = 1,
        search_downscale: int = 1,
        still_diff: int = 0,
        texture_contrast: int = 0,
    ) -> None:
        self.margin = margin
        self.roi_fallback = roi_fallback
        self.slack_px = slack_px
        self.full_frame_every = max(1, full_frame_every)
        self.max_misses = max_misses
        self.refine = refine
        self.verify_every = max(1, verify_every)
        self.max_grid_errors = max_grid_errors
        self.search_every = max(1, search_every)
        self.search_downscale = max(1, search_downscale)
        self.still_diff = still_diff
        self.texture_contrast = texture_contrast
        self.searched = False  # whether the last update scanned the full frame
        self.still = False  # whether the last update skipped its search on a still frame
        self._searched_thumb: NDArray[np.uint8] | None = None  # of the last empty search
        self.grey: NDArray[np.uint8] | None = None  # the last update's full grey frame
        self._decode = decoder(backend)
        self._tracks: list[_Track] = []
        self._frames_since_full = _NEVER  # the first frame is always scanned
        self.full_frames = 0
        self.roi_decodes = 0
        self.roi_followed = 0
        self.still_skips = 0
        self.texture_crops = 0
        self.texture_skips = 0

    def reset(self) -> None:
        self._tracks.clear()
        self._frames_since_full = _NEVER
        self._searched_thumb = None

    @property
    def tracks(self) -> list[tuple[str, NDArray[np.float64]]]:
        return [(t.payload, t.corners.copy()) for t in self._tracks]

    def update(self, image: NDArray[np.uint8], order: str = "bgr") -> list[Detection]:
        """Codes in this frame: grey, or colour in ``order`` ("bgr" or "rgb").

        A colour frame is converted to grey only where it is looked at: the tracking
        crops, and the whole frame only on the frames that scan it.
        """
        h, w = image.shape[:2]
        found: list[_Found] = []
        lost = False
        known = {t.payload: t.mirrored for t in self._tracks}
        for t in self._tracks:
            predicted = t.corners + t.velocity
            box = self._roi(predicted, w, h)
            if box is None:
                lost = True
                continue
            x0, y0, x1, y1 = box
            offset = np.array([x0, y0], dtype=np.float64)
            crop = as_grey(np.ascontiguousarray(image[y0:y1, x0:x1]), order)
            self.roi_decodes += 1
            followed = self._follow(crop, t, predicted - offset)
            if followed is not None:
                self.roi_followed += 1
                followed = shifted(followed, offset)
                # two prints of one payload: never report the same one twice
                if not already_seen([f.detection for f in found], t.payload, followed.corners):
                    found.append(_Found(followed, None, False))
                continue
            raw = self._decode(crop)
            if not raw and self.roi_fallback is not None:
                raw = self._decode(self.roi_fallback(crop))
            if not any(d[0] == t.payload for d in raw):
                lost = True
            for text, c, n in raw:
                if not already_seen([f.detection for f in found], text, c + offset):  # overlaps
                    d, grid = self._decoded(crop, text, c, n, known.get(text) or None)
                    found.append(_Found(shifted(d, offset), grid, True))
        self._frames_since_full += 1
        every = self.full_frame_every if self._tracks else self.search_every
        self.searched = lost or self._frames_since_full >= every
        self.still = False
        thumb = None
        if self.searched and not self._tracks and self.still_diff > 0:
            thumb = _thumbnail(image)
            last = self._searched_thumb
            if last is not None and int(_absdiff_max(thumb, last)) < self.still_diff:
                self.searched, self.still = False, True
                self.still_skips += 1
        self.grey = None
        if self.searched:
            self._frames_since_full = 0
            self.full_frames += 1
            searching = not self._tracks and not found
            box = self._search_box(image) if searching else (0, 0, w, h)
            offset = np.array(box[:2] if box is not None else (0, 0), dtype=np.float64)
            if box is None:
                grey, raw = None, []
            elif box == (0, 0, w, h):
                grey = self.grey = as_grey(image, order)
                raw = (
                    self._search_downscaled(grey)
                    if searching and self.search_downscale > 1
                    else decode_any_size(grey, self._decode)
                )
            else:
                x0, y0, x1, y1 = box
                grey = as_grey(np.ascontiguousarray(image[y0:y1, x0:x1]), order)
                raw = decode_any_size(grey, self._decode)
            self._searched_thumb = thumb if searching and not raw else None
            for text, c, n in raw:
                at = c + offset  # in full-frame pixels
                if already_seen([f.detection for f in found if f.decoded], text, at):
                    continue
                under = [f for f in found if _covers(f.detection, at)]
                if under and all(f.detection.payload == text for f in under):
                    found = [_Found(f.detection, None, True) if f in under else f for f in found]
                    continue  # a followed code confirmed by the decoder
                # a decoded code overrides a followed one in its place (e.g. swapped)
                found = [f for f in found if f not in under]
                assert grey is not None  # raw is empty without an image to decode
                d, grid = self._decoded(grey, text, c, n, known.get(text) or None)
                found.append(_Found(shifted(d, offset), grid, True))
        self._update_tracks(found)
        return [f.detection for f in found]

    def _search_box(self, image: NDArray[np.uint8]) -> tuple[int, int, int, int] | None:
        """Where the search decodes: the full frame, or with ``texture_contrast`` the box
        around the textured part (None: bare ceiling, nothing to decode); counted."""
        h, w = image.shape[:2]
        if self.texture_contrast <= 0:
            return (0, 0, w, h)
        box = textured_box(image, self.texture_contrast)
        if box is None:
            self.texture_skips += 1
            return None
        x0, y0, x1, y1 = box
        if (x1 - x0) * (y1 - y0) > TEXTURE_FULL_SHARE * w * h:
            return (0, 0, w, h)
        self.texture_crops += 1
        return box

    def _search_downscaled(self, grey: NDArray[np.uint8]) -> list[Decoded]:
        """Decode the frame decimated by ``search_downscale`` (corners in full-size pixels:
        small pixel centre j covers big pixels f*j ... f*j + f-1, centre f*j + (f-1)/2)."""
        import cv2

        f = self.search_downscale
        h, w = grey.shape
        small = cv2.resize(grey, (w // f, h // f), interpolation=cv2.INTER_AREA)
        return [(t, c * f + (f - 1) / 2.0, n) for t, c, n in self._decode(small)]

    def _follow(
        self, crop: NDArray[np.uint8], t: _Track, corners: NDArray[np.float64]
    ) -> Detection | None:
        """The track's code at ``corners`` (crop pixels) without decoding, or None."""
        if t.template is None or t.since_decode + 1 >= self.verify_every or not self.refine:
            return None
        r = refine_corners(crop, corners, t.modules)
        if not r.ok:
            return None
        errors, compared = grid_disagreement(module_levels(crop, r.corners, t.modules), t.template)
        if errors > self.max_grid_errors or compared < MIN_GRID_COMPARED * t.template.size:
            return None
        return Detection(
            t.payload, r.corners, r.quality, r.sigma_px, True, corners, t.modules, False, True
        )

    def _decoded(
        self,
        grey: NDArray[np.uint8],
        text: str,
        corners: NDArray[np.float64],
        modules: int,
        mirrored: bool | None,
    ) -> tuple[Detection, NDArray[np.float32] | None]:
        """A decoded code and, if it can be followed later, its module grid."""
        d = make_detection(grey, text, corners, modules, self.refine, mirrored)
        if not d.refined or d.mirrored:
            return d, None
        return d, module_levels(grey, d.corners, modules)

    def _roi(
        self, corners: NDArray[np.float64], w: int, h: int
    ) -> tuple[int, int, int, int] | None:
        us, vs = corners[:, 0].tolist(), corners[:, 1].tolist()
        side = max(abs(us[0] - us[2]), abs(vs[0] - vs[2]))  # ~ the side, any rotation
        pad = self.margin * side + self.slack_px
        x0, y0 = max(math.floor(min(us) - pad), 0), max(math.floor(min(vs) - pad), 0)
        x1, y1 = min(math.ceil(max(us) + pad), w), min(math.ceil(max(vs) + pad), h)
        if x1 - x0 < 21 or y1 - y0 < 21:
            return None
        return x0, y0, x1, y1

    def add(self, dets: list[Detection]) -> None:
        """Start tracking codes found by other means (e.g. a full-frame fallback); they
        are decoded in their crop on the next frame, not followed."""
        self._update_tracks([_Found(d, None, True) for d in dets if not d.followed])

    def _update_tracks(self, found: list[_Found]) -> None:
        old = list(self._tracks)
        kept: list[_Track] = []
        for f in found:
            d, prev = f.detection, _nearest_track(old, f.detection)
            velocity = np.zeros((4, 2))
            if prev is not None and prev.misses == 0:
                velocity = d.corners - prev.corners
            template = f.template
            if template is None and d.followed and prev is not None:
                template = prev.template
            since = 0 if f.decoded or prev is None else prev.since_decode + 1
            track = _Track(d.payload, d.corners.copy(), d.mirrored, d.modules, template, velocity)
            track.since_decode = since
            kept.append(track)
        for t in old:
            if t.misses + 1 <= self.max_misses:
                t.misses += 1
                t.velocity = np.zeros((4, 2))
                kept.append(t)
        self._tracks = kept


def textured_box(
    image: NDArray[np.uint8], contrast: int, pad_px: int = TEXTURE_PAD_PX
) -> tuple[int, int, int, int] | None:
    """The box ``(x0, y0, x1, y1)`` around every place where a code could be: where the
    grey frame, sampled every :data:`TEXTURE_STEP` pixels, changes by at least
    ``contrast`` levels within 3x3 samples, widened by ``pad_px`` (the quiet zone and the
    decoder's binarisation window, 5x5 blocks of 8 px) and aligned to those blocks. None
    if nowhere does (bare ceiling).

    Any readable code passes: its modules are at least 2 px and its finder cores 3 modules
    wide, so samples 4 px apart land on dark and light modules side by side (the bench's
    decoded frames: 92 levels or more)."""
    import cv2

    h, w = image.shape[:2]
    if min(h, w) < 3 * TEXTURE_STEP:  # too small to sample: all of it
        return (0, 0, w, h)
    thumb = cv2.resize(
        image, (w // TEXTURE_STEP, h // TEXTURE_STEP), interpolation=cv2.INTER_NEAREST
    )
    if thumb.ndim == 3:
        thumb = cv2.cvtColor(thumb, cv2.COLOR_RGB2GRAY)
    grad = cv2.morphologyEx(thumb, cv2.MORPH_GRADIENT, _KERNEL_3X3)
    _, mask = cv2.threshold(grad, contrast - 1, 255, cv2.THRESH_BINARY)
    x, y, bw, bh = cv2.boundingRect(mask)  # of the non-zero pixels
    if bw == 0:
        return None
    s, a = TEXTURE_STEP, TEXTURE_ALIGN_PX
    # on the decoder's block grid, so that it binarises the code as in the full frame
    return (
        max((x * s - pad_px) // a * a, 0),
        max((y * s - pad_px) // a * a, 0),
        min(-(-((x + bw) * s + pad_px) // a) * a, w),
        min(-(-((y + bh) * s + pad_px) // a) * a, h),
    )


def _thumbnail(image: NDArray[np.uint8]) -> NDArray[np.uint8]:
    """Every 8th pixel of every 8th row (the green channel of a colour frame)."""
    return np.ascontiguousarray(image[::8, ::8] if image.ndim == 2 else image[::8, ::8, 1])


def _absdiff_max(a: NDArray[np.uint8], b: NDArray[np.uint8]) -> int:
    """The largest absolute difference of two uint8 images of one shape."""
    import cv2

    return int(cv2.minMaxLoc(cv2.absdiff(a, b))[1])


def _nearest_track(tracks: list[_Track], d: Detection) -> _Track | None:
    """Take from ``tracks`` the one with ``d``'s payload nearest to it (within one side),
    so two prints of one payload each keep their own track."""
    best, best_dist = None, math.inf
    centre = d.corners.mean(axis=0)
    for t in tracks:
        if t.payload != d.payload:
            continue
        dist = float(np.abs(t.corners.mean(axis=0) + t.velocity.mean(axis=0) - centre).max())
        if dist < best_dist:
            best, best_dist = t, dist
    if best is None or best_dist > max(d.side_px, 1.0):
        return None
    tracks.remove(best)
    return best


def _covers(d: Detection, corners: NDArray[np.float64]) -> bool:
    """Whether a followed detection sits where ``corners`` were decoded."""
    side = float(np.abs(corners[0] - corners[2]).max())
    return d.followed and float(np.abs(d.corners.mean(axis=0) - corners.mean(axis=0)).max()) < (
        0.5 * side
    )
