"""The site's landmark registry: which codes are installed, and where a listed one can be seen.

:class:`LandmarkRegistry` holds the listed codes (the poses ``edgeloc landmark sheet --batch``
prints from; :func:`edgeloc.formats.sheet.read_landmark_table` reads that CSV, nothing is
read here). :class:`RegistryScreen` takes one frame's
:class:`~edgeloc.core.vision.VisionResult` and the current estimate and returns it with every
accepted code that is not listed (``unlisted``), or listed but seen where the estimate says
the robot cannot be (``unexpected-place``: the Mahalanobis² of that code's own robot fix
against the estimate's covariance plus the fix's exceeds ``gate_chi2``), moved to the
rejections, and the fix rebuilt from the codes left. An out-of-place code is let through
when the lasers fit better at its fix than at the estimate (the caller's ``lasers_prefer``),
or once a *different* listed code, in the same frame or within ``corroborate_s``, implies the
same correction: one moved or copied code cannot do either, a kidnapped robot's codes do.
Why: docs/landmark-security.md §Registry.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace

import numpy as np
from numpy.typing import ArrayLike, NDArray

from edgeloc.core.geometry import angle_diff, se2_compose, se2_inverse
from edgeloc.core.landmark import LandmarkPose
from edgeloc.core.landmark_pose import Reject
from edgeloc.core.robot_fix import LandmarkFix, RobotFix, fuse
from edgeloc.core.vision import Observation, Rejection, VisionResult

Array = NDArray[np.float64]

#: a decoded payload matches a listed pose within half its resolution (v1: 0.1 m / 9°,
#: signed v2: 1 cm / 0.1°), plus a little for the rounding of the listed values
V1_TOLERANCE = (0.05 + 1e-6, math.radians(4.5) + 1e-6)
V2_TOLERANCE = (0.005 + 1e-6, math.radians(0.05) + 1e-6)
CACHE_MAX = 1024  # payloads remembered (a prankster's stream of codes must not grow it)


@dataclass(frozen=True)
class ListedCode:
    """One installed code: its pose (m, rad) and where it was listed (file line)."""

    x: float
    y: float
    z: float
    roll: float
    pitch: float
    yaw: float
    line: int = 0

    @property
    def values(self) -> tuple[float, float, float, float, float, float]:
        return (self.x, self.y, self.z, self.roll, self.pitch, self.yaw)


class LandmarkRegistry:
    """The listed codes; :meth:`find` answers which one a decoded payload is, if any."""

    def __init__(self, codes: Sequence[ListedCode], source: str = "") -> None:
        self.codes = tuple(codes)
        self.source = source  # the file, for messages
        self._poses = np.array([c.values for c in self.codes], dtype=np.float64).reshape(-1, 6)
        self._cache: dict[str, ListedCode | None] = {}

    def __len__(self) -> int:
        return len(self.codes)

    def find(self, landmark: LandmarkPose) -> ListedCode | None:
        """The listed code whose pose the payload encodes (within its resolution), or None."""
        key = landmark.digits
        if key in self._cache:
            return self._cache[key]
        found = self._match(landmark)
        if len(self._cache) >= CACHE_MAX:
            self._cache.clear()
        self._cache[key] = found
        return found

    def _match(self, landmark: LandmarkPose) -> ListedCode | None:
        if not self.codes:
            return None
        pos_tol, ang_tol = V2_TOLERANCE if landmark.signed else V1_TOLERANCE
        got = np.array(
            [landmark.x, landmark.y, landmark.z, landmark.roll, landmark.pitch, landmark.yaw]
        )
        d_pos = np.abs(self._poses[:, :3] - got[:3]).max(axis=1)
        d_ang = np.abs(angle_diff(self._poses[:, 3:], got[3:])).max(axis=1)
        ok = np.flatnonzero((d_pos <= pos_tol) & (d_ang <= ang_tol))
        return self.codes[int(ok[0])] if ok.size else None


def mahalanobis2(a: Array, cov_a: Array, b: Array, cov_b: Array) -> float:
    """Squared Mahalanobis distance of pose ``b - a`` (yaw wrapped) under ``cov_a + cov_b``
    (as the fusion's gate computes it)."""
    d = np.asarray(b, dtype=np.float64) - a
    d[2] = float(angle_diff(b[2], a[2]))
    return float(d @ np.linalg.solve(cov_a + cov_b, d))


@dataclass(frozen=True)
class _Sighting:
    """A listed code rejected for its place: when, and the map-frame correction it implied."""

    payload: str
    t: float
    correction: Array


class RegistryScreen:
    """Screens each frame's codes against a :class:`LandmarkRegistry` and the estimate.

    ``gate_chi2`` (``inf`` = no place test), ``fix_floor`` (3 variances: the floor on one
    code's fix covariance, as the fusion uses), ``corroborate_s`` with ``agree_m`` /
    ``agree_rad`` (when a second listed code confirms a place-rejected one), ``combine`` (how
    the frame's fix is rebuilt from the codes left: :func:`~edgeloc.core.robot_fix.fuse`, or
    the paper's plain average). Counts what it rejected in :attr:`counts`.
    """

    def __init__(
        self,
        registry: LandmarkRegistry,
        *,
        gate_chi2: float = math.inf,
        fix_floor: ArrayLike = (0.0, 0.0, 0.0),
        corroborate_s: float = 10.0,
        agree_m: float = 0.3,
        agree_rad: float = math.radians(10.0),
        combine: Callable[[list[LandmarkFix]], RobotFix] = fuse,
    ) -> None:
        self.registry = registry
        self.gate_chi2 = gate_chi2
        self.fix_floor = np.asarray(fix_floor, dtype=np.float64)
        self.corroborate_s = corroborate_s
        self.agree_m = agree_m
        self.agree_rad = agree_rad
        self.combine = combine
        self.counts = {"unlisted": 0, "unexpected_place": 0, "corroborated": 0, "laser": 0}
        self._last: _Sighting | None = None

    def __call__(
        self,
        result: VisionResult,
        t: float,
        estimate: ArrayLike | None = None,
        covariance: ArrayLike | None = None,
        lasers_prefer: Callable[[Array], bool] | None = None,
    ) -> VisionResult:
        """``result`` with the unlisted and out-of-place codes rejected (no estimate: only
        the listing is checked). ``lasers_prefer(fix_pose)``: whether the scans fit better
        at that robot pose than at the estimate (evidence the estimate is wrong)."""
        if not result.observations:
            return result
        kept: list[Observation] = []
        listed: list[Observation] = []
        rejected = list(result.rejections)
        for obs in result.observations:
            if self.registry.find(obs.landmark) is None:
                self.counts["unlisted"] += 1
                rejected.append(
                    Rejection(obs.detection.payload, Reject.UNLISTED, "not in the registry")
                )
            else:
                listed.append(obs)
        out_of_place: dict[int, Rejection] = {}
        if estimate is not None and covariance is not None and math.isfinite(self.gate_chi2):
            out_of_place = self._out_of_place(listed, t, estimate, covariance, lasers_prefer)
        for obs in listed:
            if id(obs) in out_of_place:
                rejected.append(out_of_place[id(obs)])
            else:
                kept.append(obs)
        if len(kept) == len(result.observations):
            return result
        fix = self.combine([o.fix for o in kept]) if kept else None
        return replace(result, observations=tuple(kept), fix=fix, rejections=tuple(rejected))

    def _out_of_place(
        self,
        listed: list[Observation],
        t: float,
        estimate: ArrayLike,
        covariance: ArrayLike,
        lasers_prefer: Callable[[Array], bool] | None,
    ) -> dict[int, Rejection]:
        est = np.asarray(estimate, dtype=np.float64)
        cov = np.asarray(covariance, dtype=np.float64)
        far: list[tuple[Observation, float, Array]] = []
        for obs in listed:
            r = np.array(obs.fix.covariance, dtype=np.float64)
            np.fill_diagonal(r, np.maximum(r.diagonal(), self.fix_floor))
            d2 = mahalanobis2(est, cov, np.asarray(obs.fix.pose, dtype=np.float64), r)
            if d2 > self.gate_chi2:
                correction = se2_compose(np.asarray(obs.fix.pose), se2_inverse(est))
                far.append((obs, d2, correction))
        if not far:
            return {}
        if lasers_prefer is not None and lasers_prefer(np.asarray(far[0][0].fix.pose)):
            self.counts["laser"] += 1
            return {}
        if self._corroborated(far, t):
            self.counts["corroborated"] += 1
            self._last = None
            return {}
        obs0, _, corr0 = far[0]
        self._last = _Sighting(obs0.detection.payload, t, corr0)
        out = {}
        for obs, d2, _ in far:
            self.counts["unexpected_place"] += 1
            detail = f"Mahalanobis² {d2:.1f} > {self.gate_chi2:g} from the estimate"
            out[id(obs)] = Rejection(obs.detection.payload, Reject.UNEXPECTED_PLACE, detail)
        return out

    def _corroborated(self, far: list[tuple[Observation, float, Array]], t: float) -> bool:
        """Whether two different listed codes imply the same correction: in this frame, or
        this frame's and the last place-rejected one within ``corroborate_s``."""
        sightings = [_Sighting(obs.detection.payload, t, corr) for obs, _, corr in far]
        last = self._last
        if last is not None and t - last.t <= self.corroborate_s:
            sightings.append(last)
        for i, a in enumerate(sightings):
            for b in sightings[i + 1 :]:
                if a.payload != b.payload and self._agree(a.correction, b.correction):
                    return True
        return False

    def _agree(self, a: Array, b: Array) -> bool:
        return bool(
            math.hypot(a[0] - b[0], a[1] - b[1]) <= self.agree_m
            and abs(float(angle_diff(a[2], b[2]))) <= self.agree_rad
        )
