"""The per-frame vision pipeline: RGB + depth → landmark detections → robot fix.

:meth:`VisionPipeline.process` ``(rgb, depth) -> VisionResult``: the codes seen, their
camera-frame poses, every rejection with its reason, and the robot fix (or ``None``). Pure
and single-threaded: no clocks, no I/O; stateful only through the QR
:class:`~edgeloc.core.qr_tracker.Tracker` (call :meth:`VisionPipeline.reset` when the stream
restarts). ``mode`` is ``"ours"`` (default) or ``"paper"``; payload and plausibility checks
apply in both, so a bad code never moves the robot. The stages: docs/vision.md §Pipeline.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from edgeloc.core import qr, qr_tracker
from edgeloc.core.depth import (
    Box,
    CameraModel,
    Plane,
    depth_points,
    fit_plane,
    paper_corner_points,
    quantisation_step,
    refit_plane,
)
from edgeloc.core.depth import register_to_rgb as _register
from edgeloc.core.landmark import LandmarkPose, decode_payload
from edgeloc.core.landmark_pose import (
    CameraLandmark,
    GeometryLimits,
    PoseRejected,
    Reject,
    check_geometry,
    paper_pose,
    plane_pose,
    pnp_pose,
    pose_covariance,
    square_in_plane,
)
from edgeloc.core.robot_fix import (
    FixLimits,
    LandmarkFix,
    RobotFix,
    fuse,
    landmark_fix,
    plain_average,
    residual_problem,
    split_outliers,
)
from edgeloc.core.threshold import adaptive_threshold, to_grey
from edgeloc.errors import LandmarkError
from edgeloc.schema import Invalid, key, section

#: the median grey level the light retry brightens a frame to
GAIN_TARGET = 128
#: decoded payloads kept (a site has a few hundred codes; a frame sees a few)
LANDMARK_CACHE = 256


@section("vision", "Ceiling-landmark vision: QR detection, depth, landmark and robot pose")
@dataclass(frozen=True)
class VisionSettings:
    mode: str = key(
        "ours",
        "ours = zxing on grey + tracking + sub-pixel corners + depth plane; "
        "paper = the paper's threshold → decode → corner-depth lookup, for comparison",
        choices=("ours", "paper"),
    )
    threshold_window: int = key(
        5, "adaptive threshold half-window (paper: ±5 px)", unit="px", minimum=1
    )
    threshold_offset: float = key(
        0.008,
        "white if brighter than the local mean by this much (intensity 0…1; paper 0.008)",
        minimum=0.0,
    )
    downscale: int = key(
        1,
        "decimate the grey image by this factor before decoding (1 = off; 2 halves the module "
        "size, which loses codes beyond ~1.25 m)",
        minimum=1,
        maximum=4,
    )
    light_fallback: bool = key(
        True,
        "harsh light: retry a lost track's crop on the paper's thresholded image, and the full "
        "frame when nothing decodes and a light is in view (measured: 88 % -> 98 % of frames "
        "with a light in view decoded)",
    )
    light_gain_retry: bool = key(
        True,
        "harsh light: the full-frame retry first decodes the frame brightened so that its "
        f"median grey is {GAIN_TARGET} (a lamp in view makes the camera expose for it and "
        "leaves the codes beside it too dark for the decoder), the threshold only if that "
        "finds nothing; measured in the loop: docs/vision.md",
    )
    light_fallback_every: int = key(
        6,
        "run that full-frame retry on every n-th frame without a decode (measured in the loop, "
        "brightened first: every 6th keeps the fixes of the threshold alone every 2nd, 480 "
        "against 469 a minute, at 15 % less vision CPU; docs/vision.md, Search choices)",
        minimum=1,
    )
    light_saturated_share: float = key(
        0.005,
        "a light is in view when this share of pixels is saturated (grey >= 250)",
        minimum=0.0,
        maximum=1.0,
    )
    refine_corners: bool = key(True, "sub-pixel corners from the finder-pattern edges")
    tracker: bool = key(True, "decode near the last positions first, full frame when needed")
    tracker_margin: float = key(
        0.3, "ROI margin around the last corners", unit="code sides", minimum=0.0
    )
    tracker_full_frame_every: int = key(
        5, "also decode the full frame every N frames, to pick up new codes", minimum=1
    )
    search_every: int = key(
        1,
        "with no code tracked, decode the full frame every N frames (measured in the loop: "
        "docs/vision.md, search choices)",
        minimum=1,
    )
    search_downscale: int = key(
        1,
        "with no code tracked, decode the full frame decimated by this factor (1 = full size)",
        minimum=1,
        maximum=4,
    )
    search_still_diff: int = key(
        0,
        "with no code tracked, skip the search (and the light retry) on a frame that differs "
        "from the last fruitless one by less than this many grey levels everywhere on an "
        "8x8-decimated thumbnail (the robot stands still); 0 = off",
        minimum=0,
        maximum=255,
    )
    search_texture: int = key(
        24,
        "with no code tracked, decode only the box around the frame's texture: where grey "
        "levels 4 px apart differ by at least this much (24: the decoder's own flat-block "
        "limit; none: skip the frame); 0 = the whole frame (measured in the loop: "
        "docs/vision.md, search choices)",
        minimum=0,
        maximum=255,
    )
    depth_method: str = key(
        "plane",
        "plane = robust plane through the depth inside the code, corner rays intersected; "
        "paper = each corner's own depth (nearest valid within nan_search_px)",
        choices=("plane", "paper"),
    )
    nan_search_px: int = key(
        10, "paper lookup: search radius for a valid depth pixel", unit="px", minimum=0
    )
    pnp_fallback: bool = key(
        True, "no usable depth in the code: pose from the corners and the printed size (IPPE)"
    )
    min_depth_points: int = key(30, "fewest depth pixels for the plane fit", minimum=3)
    plane_inlier_m: float = key(0.012, "plane fit inlier distance", unit="m", minimum=0.001)
    code_size_m: float = key(
        0.21, "printed symbol width (without quiet zone)", unit="m", minimum=0.01
    )
    size_tolerance: float = key(
        0.15, "reject if the measured side differs by more (relative)", minimum=0.0
    )
    square_tolerance: float = key(
        0.06,
        "reject if the corners' RMS residual to a square exceeds this share of the side",
        minimum=0.0,
    )
    max_view_angle_deg: float = key(70.0, "reject codes seen further off their normal", unit="deg")
    min_range_m: float = key(0.4, "closest plausible code", unit="m", minimum=0.0)
    max_range_m: float = key(6.0, "farthest plausible code", unit="m", minimum=0.0)
    max_base_z_m: float = key(0.3, "reject fixes whose base_link height is off by more", unit="m")
    max_base_tilt_deg: float = key(
        6.0, "reject fixes whose base roll/pitch exceed this", unit="deg"
    )
    agree_m: float = key(0.25, "codes in one frame further apart than this disagree", unit="m")
    agree_deg: float = key(
        8.0, "codes in one frame whose headings differ more disagree", unit="deg"
    )
    corner_sigma_px: float = key(
        0.15, "floor on the corner noise used for the covariance", unit="px", minimum=0.01
    )
    range_sigma_rel: float = key(
        0.004,
        "Kinect depth calibration error added to the range noise (share of range)",
        minimum=0.0,
    )

    def check(self) -> None:
        if self.min_range_m >= self.max_range_m:
            raise Invalid("min_range_m", "must be below max_range_m")

    def geometry_limits(self) -> GeometryLimits:
        return GeometryLimits(
            printed_size_m=self.code_size_m,
            size_tolerance=self.size_tolerance,
            square_tolerance=self.square_tolerance,
            max_view_angle_deg=self.max_view_angle_deg,
            min_range_m=self.min_range_m,
            max_range_m=self.max_range_m,
        )

    def fix_limits(self) -> FixLimits:
        return FixLimits(
            max_z_m=self.max_base_z_m,
            max_tilt_rad=math.radians(self.max_base_tilt_deg),
            agree_m=self.agree_m,
            agree_rad=math.radians(self.agree_deg),
        )


@dataclass(frozen=True, eq=False)
class Observation:
    """A landmark that passed every check and contributes to the fix."""

    detection: qr.Detection
    landmark: LandmarkPose  # from the payload: T_map_landmark = landmark.matrix()
    camera: CameraLandmark  # T_camera_landmark and its covariance
    fix: LandmarkFix  # the robot pose this landmark alone implies


@dataclass(frozen=True)
class Rejection:
    payload: str
    reason: Reject
    detail: str


@dataclass(frozen=True, eq=False)
class VisionResult:
    detections: tuple[qr.Detection, ...]
    observations: tuple[Observation, ...]
    fix: RobotFix | None
    rejections: tuple[Rejection, ...]
    #: per code that reached the depth stage: share of its sheet with a valid depth reading
    #: (0 … 1; 0 without a depth frame). The runtime counts frames with holes from it.
    depth_coverage: tuple[float, ...] = ()

    @property
    def pnp_fallbacks(self) -> int:
        """Accepted codes posed from their corners alone (too little depth for the plane)."""
        return sum(o.camera.method == "pnp" for o in self.observations)

    @property
    def depth_fallbacks(self) -> int:
        """Codes whose depth was unusable: posed by PnP, or rejected for lack of depth."""
        return self.pnp_fallbacks + sum(r.reason is Reject.NO_DEPTH for r in self.rejections)


class VisionPipeline:
    """``process(rgb, depth) -> VisionResult``; see the module docstring."""

    def __init__(
        self,
        params: VisionSettings,
        camera: CameraModel,
        T_base_camera: NDArray[np.float64],
        *,
        site_key: bytes | None = None,
        require_signed: bool = False,
        backend: str = "auto",
    ) -> None:
        self.params = params
        self.camera = camera
        self.T_base_camera = np.asarray(T_base_camera, dtype=np.float64)
        self.site_key = site_key
        self.require_signed = require_signed  # [landmarks]: refuse every v1 (unsigned) code
        self._decode = qr.decoder(backend)
        self._geometry = params.geometry_limits()
        self._fix_limits = params.fix_limits()
        # last frame's depth plane per tracked code: the start of this frame's refit
        self._planes: dict[str, Plane] = {}
        self._landmarks: dict[str, tuple[LandmarkPose, NDArray[np.float64]]] = {}
        #: share of the code's sheet with valid depth at the last :meth:`camera_pose`
        self.last_depth_coverage = math.nan
        self._fallback_frames = 0  # frames that qualified for the full-frame light retry
        self._tracker = (
            qr_tracker.Tracker(
                margin=params.tracker_margin,
                full_frame_every=params.tracker_full_frame_every,
                refine=params.refine_corners,
                backend=backend,
                roi_fallback=self._threshold if params.light_fallback else None,
                search_every=params.search_every,
                search_downscale=params.search_downscale,
                still_diff=params.search_still_diff,
                texture_contrast=params.search_texture,
            )
            if params.tracker and params.mode == "ours"
            else None
        )

    def _threshold(self, grey: NDArray[np.uint8]) -> NDArray[np.uint8]:
        return adaptive_threshold(grey, self.params.threshold_window, self.params.threshold_offset)

    def _landmark(self, payload: str) -> tuple[LandmarkPose, NDArray[np.float64]]:
        """The payload's landmark and ``T_map_landmark``: decoded (and its MAC checked)
        once per payload, since a tracked code brings the same one frame after frame.
        Raises :class:`LandmarkError` for a bad payload (never cached)."""
        hit = self._landmarks.get(payload)
        if hit is None:
            landmark = decode_payload(payload, self.site_key)
            if len(self._landmarks) >= LANDMARK_CACHE:
                self._landmarks.pop(next(iter(self._landmarks)))
            matrix = landmark.matrix()
            matrix.setflags(write=False)  # shared by every frame that sees the code
            hit = self._landmarks[payload] = (landmark, matrix)
        return hit

    def light_in_view(self, image: NDArray[np.uint8]) -> bool:
        """A saturated patch (a lamp) in a grey or colour frame, judged on every 4th pixel
        (the green channel of a colour frame: no conversion needed)."""
        sample = image[::4, ::4] if image.ndim == 2 else image[::4, ::4, 1]
        return bool(
            np.count_nonzero(sample >= 250) > self.params.light_saturated_share * sample.size
        )

    def reset(self) -> None:
        """Forget tracked codes and their planes (call when the stream restarts)."""
        if self._tracker is not None:
            self._tracker.reset()
        self._planes.clear()

    # ------------------------------------------------------------------ stages

    def detect(self, rgb: NDArray[np.uint8]) -> list[qr.Detection]:
        """Stage 1: the codes in an RGB (R, G, B) or grey frame."""
        p = self.params
        if self._tracker is not None and p.downscale == 1:
            dets = self._tracker.update(rgb, "rgb")  # converts only what it looks at
            grey = None
        else:
            grey = to_grey(rgb, "rgb")
            if p.mode == "paper":
                binary = adaptive_threshold(grey, p.threshold_window, p.threshold_offset)
                return [
                    qr.make_detection(grey, t, c, n, refine=False)
                    for t, c, n in self._decode(binary)
                ]
            if p.downscale > 1:
                return self._detect_downscaled(grey)
            dets = qr.detect(grey, refine=p.refine_corners)
        still = self._tracker is not None and self._tracker.still
        if (
            not dets
            and p.light_fallback
            and not still
            and self._fallback_due()
            and self.light_in_view(rgb)
        ):
            if grey is None:  # the tracker may have converted the whole frame already
                tracked = self._tracker.grey if self._tracker is not None else None
                grey = tracked if tracked is not None else to_grey(rgb, "rgb")
            brighter = brightened(grey) if p.light_gain_retry else None
            if brighter is not None:
                dets = self._detections(grey, brighter)
            if not dets:
                dets = self._detections(grey, self._threshold(grey))
            if self._tracker is not None:
                self._tracker.add(dets)
        return dets

    def _detections(
        self, grey: NDArray[np.uint8], decoded_from: NDArray[np.uint8]
    ) -> list[qr.Detection]:
        """Codes decoded from a processed copy of ``grey``, refined on ``grey`` itself."""
        return [
            qr.make_detection(grey, t, c, n, refine=self.params.refine_corners)
            for t, c, n in self._decode(decoded_from)
        ]

    def _fallback_due(self) -> bool:
        # A code under a lamp stays in view for many frames: retrying every n-th frame
        # still finds it, at a fraction of the cost of thresholding every lamp frame.
        self._fallback_frames += 1
        return (self._fallback_frames - 1) % self.params.light_fallback_every == 0

    def _detect_downscaled(self, grey: NDArray[np.uint8]) -> list[qr.Detection]:
        from edgeloc.core.threshold import downscale

        f = self.params.downscale
        found = self._decode(downscale(grey, f))
        return [
            qr.make_detection(grey, t, c * f + (f - 1) / 2.0, n, refine=self.params.refine_corners)
            for t, c, n in found
        ]

    def camera_pose(
        self, det: qr.Detection, depth: NDArray | None, registered: bool | None = None
    ) -> CameraLandmark:
        """Stage 2: ``T_camera_landmark`` of one detection; raises :class:`PoseRejected`.
        Sets :attr:`last_depth_coverage` (NaN for the paper's corner lookup)."""
        self.last_depth_coverage = math.nan
        if self.params.depth_method == "paper" or self.params.mode == "paper":
            return self._paper_camera_pose(det, depth, registered)
        return self._plane_camera_pose(det, depth, registered)

    def _plane_camera_pose(
        self, det: qr.Detection, depth: NDArray | None, registered: bool | None
    ) -> CameraLandmark:
        p, cam = self.params, self.camera
        corners = det.corners
        sigma_px = max(p.corner_sigma_px, det.corner_sigma_px if det.refined else 0.7)
        plane = None
        self.last_depth_coverage = 0.0
        if depth is not None:
            h, w = np.shape(depth)
            # The whole sheet is flat: fit over the symbol and most of its quiet zone.
            sheet = _shrink(corners, 1.0 + 6.0 / det.modules)
            box = Box.around(sheet, 0.0, w, h)
            # Kinect depth noise is correlated over ~10 px blobs: a few hundred samples
            # carry all the information, and the fit cost grows with the count.
            stride = max(1, int(math.sqrt((box.x1 - box.x0) * (box.y1 - box.y0) / 300.0)))
            # range from the apparent size sets the parallax window (generous: ±40 %)
            z_guess = cam.rgb.fx * p.code_size_m / max(det.side_px, 1.0)
            pts, uv = depth_points(
                depth,
                cam,
                box,
                registered=registered,
                stride=stride,
                ranges=(max(0.7 * z_guess, 0.3), min(1.4 * z_guess + 0.2, 10.0)),
            )
            inside = _inside_quad(uv, sheet)
            pts = pts[inside]
            samples = _quad_area(sheet) / (stride * stride)
            self.last_depth_coverage = min(1.0, len(pts) / max(samples, 1.0))
            if len(pts) >= p.min_depth_points:
                z = float(np.partition(pts[:, 2], len(pts) // 2)[len(pts) // 2])
                tol = max(p.plane_inlier_m, 2.5 * quantisation_step(cam.disparity, z))
                previous = self._planes.get(det.payload)
                if previous is not None:
                    plane = refit_plane(pts, previous, inlier_m=tol)
                if plane is None:
                    plane = fit_plane(pts, inlier_m=tol, min_points=p.min_depth_points)
        if plane is None or plane.inliers < p.min_depth_points:
            if not p.pnp_fallback:
                raise PoseRejected(Reject.NO_DEPTH, "too few depth readings inside the code")
            t = pnp_pose(corners, cam.rgb, p.code_size_m)
            if t is None:
                raise PoseRejected(Reject.NO_DEPTH, "no depth and no PnP solution")
            pts3 = _square_points(t, p.code_size_m)
            _, side, rms, area = square_in_plane(pts3, t[:3, 3], t[:3, 2])
            check_geometry(t, p.code_size_m, rms, area, self._geometry)
            rng = float(np.linalg.norm(t[:3, 3]))
            # range from the apparent size: σ_r = r σ_px / side_px (x √2 for two sides)
            range_sigma = math.hypot(rng * sigma_px / det.side_px, p.range_sigma_rel * rng)
            cov = pose_covariance(
                t,
                range_sigma_m=range_sigma,
                corner_sigma_px=sigma_px,
                side_px=det.side_px,
                tilt_sigma_rad=math.radians(5.0),
                focal_px=cam.rgb.fx,
            )
            return CameraLandmark(t, cov, pts3, side, "pnp")
        if self._tracker is not None:
            self._planes[det.payload] = plane
        t, pts3, side, rms, area = plane_pose(corners, plane, cam.rgb)
        check_geometry(t, side, rms, area, self._geometry)
        rng = float(np.linalg.norm(t[:3, 3]))
        n = max(plane.inliers, 1)
        quant = quantisation_step(cam.disparity, rng) / math.sqrt(12.0)
        noise = max(plane.rms, quant)
        range_sigma = math.sqrt(noise**2 / n + (p.range_sigma_rel * rng) ** 2)
        tilt = max(noise * math.sqrt(12.0) / (side * math.sqrt(n)), math.radians(0.3))
        cov = pose_covariance(
            t,
            range_sigma_m=range_sigma,
            corner_sigma_px=sigma_px,
            side_px=det.side_px,
            tilt_sigma_rad=tilt,
            focal_px=cam.rgb.fx,
        )
        return CameraLandmark(t, cov, pts3, side, "plane")

    def _paper_camera_pose(
        self, det: qr.Detection, depth: NDArray | None, registered: bool | None
    ) -> CameraLandmark:
        p, cam = self.params, self.camera
        if depth is None:
            raise PoseRejected(Reject.NO_DEPTH, "no depth frame")
        h, w = np.shape(depth)
        box = Box.around(det.corners, p.nan_search_px + 1.0, w, h)
        reg = _register(depth, cam, box, registered=registered)
        pts = paper_corner_points(reg, box, det.corners, cam, p.nan_search_px)
        if not np.all(np.isfinite(pts)):
            missing = int(np.sum(~np.isfinite(pts[:, 2])))
            raise PoseRejected(
                Reject.NO_DEPTH, f"{missing} corner(s) without depth within {p.nan_search_px} px"
            )
        t = paper_pose(pts)
        _, side, rms, area = square_in_plane(pts, t[:3, 3], t[:3, 2])
        check_geometry(t, side, rms, area, self._geometry)
        rng = float(np.linalg.norm(t[:3, 3]))
        point_sigma = max(quantisation_step(cam.disparity, rng), 0.005)
        cov = pose_covariance(
            t,
            range_sigma_m=math.hypot(point_sigma / 2.0, p.range_sigma_rel * rng),
            corner_sigma_px=max(p.corner_sigma_px, 1.0),
            side_px=det.side_px,
            tilt_sigma_rad=point_sigma * math.sqrt(2.0) / side,
            focal_px=cam.rgb.fx,
        )
        return CameraLandmark(t, cov, pts, side, "paper")

    # ------------------------------------------------------------------ frame

    def process(
        self,
        rgb: NDArray[np.uint8],
        depth: NDArray | None = None,
        *,
        depth_registered: bool | None = None,
    ) -> VisionResult:
        """One frame → detections, accepted landmarks, the fused fix and the rejections.

        ``depth`` as delivered: raw 11-bit uint16 in depth-camera pixels, millimetres when
        the camera model says ``registered``, or float metres (taken as registered to the
        RGB image unless ``depth_registered=False``).
        """
        dets = self.detect(rgb)
        rejections: list[Rejection] = []
        coverage: list[float] = []
        candidates: list[tuple[qr.Detection, LandmarkPose, CameraLandmark, LandmarkFix]] = []
        for det in dets:
            try:
                landmark, T_map_landmark = self._landmark(det.payload)
            except LandmarkError as exc:
                rejections.append(Rejection(det.payload, Reject.PAYLOAD, str(exc)))
                continue
            if self.require_signed and not landmark.signed:
                rejections.append(
                    Rejection(det.payload, Reject.PAYLOAD, "unsigned code; only signed ones count")
                )
                continue
            if det.mirrored:
                rejections.append(
                    Rejection(
                        det.payload,
                        Reject.FACING_AWAY,
                        "mirror-image code (printed or seen reversed)",
                    )
                )
                continue
            try:
                cam = self.camera_pose(det, depth, depth_registered)
            except PoseRejected as exc:
                rejections.append(Rejection(det.payload, exc.reason, exc.detail))
                continue
            finally:
                if not math.isnan(self.last_depth_coverage):
                    coverage.append(self.last_depth_coverage)
            fix = landmark_fix(
                det.payload,
                T_map_landmark,
                cam.T_camera_landmark,
                cam.covariance,
                self.T_base_camera,
                planar=self.params.mode == "ours",
            )
            problem = residual_problem(fix, self._fix_limits)
            if problem is not None:
                rejections.append(Rejection(det.payload, Reject.RESIDUAL, problem))
                continue
            candidates.append((det, landmark, cam, fix))
        if self.params.mode == "paper":
            kept_fixes, dropped = [c[3] for c in candidates], []
        else:
            kept_fixes, dropped = split_outliers([c[3] for c in candidates], self._fix_limits)
        for f in dropped:
            rejections.append(
                Rejection(f.payload, Reject.DISAGREE, "robot pose disagrees with the other codes")
            )
        kept_ids = {id(f) for f in kept_fixes}
        observations = tuple(Observation(*c) for c in candidates if id(c[3]) in kept_ids)
        fix = None
        if kept_fixes:
            fix = plain_average(kept_fixes) if self.params.mode == "paper" else fuse(kept_fixes)
        return VisionResult(tuple(dets), observations, fix, tuple(rejections), tuple(coverage))


def brightened(grey: NDArray[np.uint8], target: int = GAIN_TARGET) -> NDArray[np.uint8] | None:
    """``grey`` scaled (saturating) so that its median, judged on every 4th pixel, is
    ``target``; None when it is that bright already (nothing to gain)."""
    import cv2

    sample = grey[::4, ::4].ravel()
    median = float(np.partition(sample, sample.size // 2)[sample.size // 2])
    if median >= 0.95 * target:
        return None
    return cv2.convertScaleAbs(grey, alpha=target / max(median, 1.0))


def _shrink(corners: NDArray[np.float64], factor: float) -> NDArray[np.float64]:
    c = corners.mean(axis=0)
    return c + (corners - c) * factor


def _quad_area(quad: NDArray[np.float64]) -> float:
    """Area of a simple polygon (shoelace), in px² (plain floats: four corners)."""
    pts = quad.tolist()
    twice = 0.0
    for (x0, y0), (x1, y1) in zip(pts, pts[1:] + pts[:1], strict=True):
        twice += x0 * y1 - y0 * x1
    return 0.5 * abs(twice)


def _inside_quad(uv: NDArray[np.float64], quad: NDArray[np.float64]) -> NDArray[np.bool_]:
    """Points inside a convex quadrilateral (either winding): on the same side of all
    four edges (one edge at a time over all points: reductions across the short axis of
    an ``(N, 4)`` array are slow)."""
    u, v = uv[:, 0], uv[:, 1]
    left = np.ones(len(uv), dtype=bool)
    right = np.ones(len(uv), dtype=bool)
    pts = quad.tolist()
    for (ax, ay), (bx, by) in zip(pts, pts[1:] + pts[:1], strict=True):
        cross = (bx - ax) * (v - ay) - (by - ay) * (u - ax)
        left &= cross >= 0
        right &= cross <= 0
    return left | right


def _square_points(t: NDArray[np.float64], size: float) -> NDArray[np.float64]:
    unit = np.array([[-0.5, -0.5, 0.0], [0.5, -0.5, 0.0], [0.5, 0.5, 0.0], [-0.5, 0.5, 0.0]])
    return (unit * size) @ t[:3, :3].T + t[:3, 3]
