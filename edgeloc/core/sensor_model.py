"""Likelihood-field laser model (Thrun et al. Table 6.3; Nav2 ``LikelihoodFieldModel``).

:class:`LikelihoodField` scores particles against the scans of every laser (each at its mount
on ``base_link``): a particle's log-likelihood is the sum over beams of
``log(z_hit·exp(-d²/2σ²) + z_rand/range_max)``, ``d`` the end point's distance to the nearest
obstacle. Beams that are NaN or outside the laser's range carry no information and are
dropped. Vectorised, no Python loop over particles or beams. Notes: docs/localization.md
§Sensor model.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from edgeloc.core.geometry import se2_compose, se2_inverse
from edgeloc.core.map import FREE, UNKNOWN, OccupancyMap

# Log-penalty for a particle whose own cell is an obstacle or off the map: such a pose is
# physically impossible, but a hard zero would let one bad map cell kill the true pose.
POSE_IN_OBSTACLE_LOG_PENALTY = -10.0

_ZERO = np.float32(0.0)
SKIP_SAMPLE = 250  # particles that estimate the beam-skipping shares
#: particle-beams scored per block: larger clouds go through in blocks of particles whose
#: arrays stay in the cache (10000 particles x 114 beams in one piece: 7.7-10 ns per
#: particle-beam here, in blocks of 2^18: 2.3-2.5; smaller blocks cost more per call)
CHUNK_ELEMENTS = 1 << 18


@dataclass(frozen=True, eq=False)
class RangeScan:
    """One planar laser scan in the laser's own frame, plus where the laser sits.

    ``ranges`` in metres (NaN = no return); beam ``i`` points at
    ``angle_min + i·angle_increment`` (radians, counter-clockwise from the laser's x axis).
    ``mount`` is the laser's ``(x, y, yaw)`` in ``base_link``.
    """

    ranges: NDArray[np.float64]
    angle_min: float
    angle_increment: float
    range_max: float
    mount: tuple[float, float, float] = (0.0, 0.0, 0.0)
    range_min: float = 0.0

    def angles(self) -> NDArray[np.float64]:
        return self.angle_min + self.angle_increment * np.arange(len(self.ranges))


@functools.lru_cache(maxsize=64)
def subsample_indices(count: int, max_beams: int) -> NDArray[np.int64]:
    """Evenly spaced beam indices, at most ``max_beams`` (Nav2's ``step`` rule)."""
    if count <= max_beams or max_beams <= 0:
        idx = np.arange(count)
    elif max_beams == 1:
        idx = np.array([0])
    else:
        idx = np.rint(np.linspace(0, count - 1, max_beams)).astype(np.int64)
    idx.setflags(write=False)  # cached: shared between calls
    return idx


def beam_endpoints(scan: RangeScan, max_beams: int) -> NDArray[np.float32]:
    """``(B, 2)`` end points of the usable subsampled beams, in ``base_link``."""
    idx, cos_a, sin_a = _beam_directions(
        len(scan.ranges), max_beams, scan.angle_min, scan.angle_increment, scan.mount[2]
    )
    r = np.asarray(scan.ranges, dtype=np.float64)[idx]
    ok = (r < scan.range_max) & (r > scan.range_min)  # NaN compares False: dropped too
    r = r[ok]
    mx, my, _ = scan.mount
    out = np.empty((r.size, 2), dtype=np.float32)
    out[:, 0] = mx + r * cos_a[ok]
    out[:, 1] = my + r * sin_a[ok]
    return out


@functools.lru_cache(maxsize=64)
def _beam_directions(
    count: int, max_beams: int, angle_min: float, angle_increment: float, mount_yaw: float
) -> tuple[NDArray[np.int64], NDArray[np.float64], NDArray[np.float64]]:
    """The subsampled beams of a laser and their directions in ``base_link`` (a laser's
    layout is the same scan after scan: computed once)."""
    idx = subsample_indices(count, max_beams)
    a = (mount_yaw + angle_min) + angle_increment * idx
    cos_a, sin_a = np.cos(a), np.sin(a)
    cos_a.setflags(write=False)
    sin_a.setflags(write=False)
    return idx, cos_a, sin_a


@dataclass(frozen=True)
class BeamSkip:
    """Nav2's beam skipping (``do_beamskip``): leave out the beams that the particle cloud
    as a whole cannot explain, such as those that hit an unmapped obstacle.

    A beam is used when more than ``threshold`` of the particles (by weight) put its end
    point within ``distance`` of a mapped obstacle; when at least ``error_threshold`` of
    the beams would go, the cloud probably sits in the wrong place and every beam is used.
    """

    distance: float
    threshold: float
    error_threshold: float


@dataclass(frozen=True, eq=False)
class ScanFit:
    """Log-likelihood of poses against scans, over the beams used and over all beams."""

    total: NDArray[np.float64]  # (N,) over the beams used
    beams: int  # beams used
    total_all: NDArray[np.float64]  # (N,) over every valid beam
    beams_all: int
    skipped: int  # beams left out by beam skipping
    fallback: bool  # skipping would have left out too many: all beams used


class LikelihoodField:
    """The sensor model bound to one map and one set of parameters."""

    def __init__(
        self,
        grid: OccupancyMap,
        *,
        z_hit: float,
        z_rand: float,
        sigma_hit: float,
        max_dist: float,
        range_max: float | None = None,
    ) -> None:
        self.grid = grid
        self.z_hit = z_hit
        self.z_rand = z_rand
        self.sigma_hit = sigma_hit
        self.max_dist = max_dist
        self.range_max = range_max  # None: each scan's own range_max
        h, w = grid.shape
        dist = np.full((h + 2, w + 2), max_dist, dtype=np.float32)
        dist[1:-1, 1:-1] = np.minimum(grid.distance, np.float32(max_dist))
        self._dist = dist
        self._tables: dict[float, NDArray[np.float32]] = {}
        pose = np.full((h + 2, w + 2), POSE_IN_OBSTACLE_LOG_PENALTY, dtype=np.float32)
        inner = (grid.occupancy == FREE) | (grid.occupancy == UNKNOWN)
        pose[1:-1, 1:-1] = np.where(inner, 0.0, POSE_IN_OBSTACLE_LOG_PENALTY)
        self._pose_table = pose.ravel()
        self._col_max, self._row_max = np.float32(w + 1), np.float32(h + 1)
        self._skip_limits: dict[tuple[float, float], np.float32] = {}
        self._grid_from_map = se2_inverse(grid.origin)
        self._rotated = grid.origin[2] != 0.0

    def beam_log_likelihood(self, d: NDArray, range_max: float) -> NDArray[np.float64]:
        """Log-likelihood of beams whose end points lie ``d`` metres from an obstacle."""
        d = np.minimum(np.asarray(d, dtype=np.float64), self.max_dist)
        p = self.z_hit * np.exp(-(d * d) / (2.0 * self.sigma_hit**2)) + self.z_rand / range_max
        return np.log(p)

    def _table(self, rm: float) -> NDArray[np.float32]:
        table = self._tables.get(rm)
        if table is None:
            table = self.beam_log_likelihood(self._dist, rm).astype(np.float32).ravel()
            self._tables[rm] = table
        return table

    def _grid_coords(self, poses: NDArray[np.float64]) -> NDArray[np.float64]:
        if self._rotated:
            return se2_compose(self._grid_from_map, poses)
        ox, oy, _ = self.grid.origin
        return poses - np.array([ox, oy, 0.0])

    def log_likelihood(
        self, poses: NDArray[np.float64], scans: list[tuple[RangeScan, NDArray[np.float32]]]
    ) -> tuple[NDArray[np.float64], int]:
        """Sum of beam log-likelihoods per pose ``(N, 3)``, and the number of beams used.

        ``scans`` pairs each scan with its :func:`beam_endpoints`. Every beam counts (no
        beam skipping: that needs a particle cloud, see :meth:`scan_fit`).
        """
        fit = self.scan_fit(poses, scans)
        return fit.total, fit.beams

    def scan_fit(
        self,
        poses: NDArray[np.float64],
        scans: list[tuple[RangeScan, NDArray[np.float32]]],
        weights: NDArray[np.float64] | None = None,
        skip: BeamSkip | None = None,
    ) -> ScanFit:
        """Log-likelihood per pose ``(N, 3)``; with ``skip`` and the poses' ``weights`` (a
        particle cloud), the beams that too few particles explain are left out."""
        g = self._grid_coords(np.asarray(poses, dtype=np.float64))
        n = g.shape[0]
        a = self._particle_rows(g)
        pose_ll = self._pose_log_likelihood(a[:, :, 0])
        groups = self._end_point_groups(scans)
        beams = sum(x.shape[1] for _, x in groups)
        if not groups:
            return ScanFit(pose_ll, 0, pose_ll, 0, 0, False)
        if skip is None or weights is None:
            ones = np.ones((beams, 1), dtype=np.float32)
            block = max(64, CHUNK_ELEMENTS // beams)
            total = pose_ll + self._sums(a, groups, ones, None, block)[:, 0]
            return ScanFit(total, beams, total, beams, 0, False)
        # The shares are estimated from at most SKIP_SAMPLE particles, evenly strided
        # (resampled sets are ordered by parent, so a stride samples the whole cloud).
        stride = max(1, n // SKIP_SAMPLE)
        ws = weights[::stride]
        wn = (ws / ws.sum()).astype(np.float32)
        block = max(64, CHUNK_ELEMENTS // beams)
        lls = [self._beam_ll(a, rm, x) for rm, x in groups] if n <= block else None
        if lls is not None:
            sampled = [ll[::stride] for ll in lls]
        else:  # only the sample now; the blocks below score the whole cloud
            sampled = [self._beam_ll(a[:, ::stride], rm, x) for rm, x in groups]
        keep, skipped, fallback = self._keep(sampled, [rm for rm, _ in groups], wn, skip)
        both = np.empty((beams, 2), dtype=np.float32)
        both[:, 0] = 1.0
        both[:, 1] = keep
        sums = self._sums(a, groups, both, lls, block)
        total_all = pose_ll + sums[:, 0]
        total = pose_ll + sums[:, 1]
        return ScanFit(total, beams - skipped, total_all, beams, skipped, fallback)

    def _particle_rows(self, g: NDArray[np.float64]) -> NDArray[np.float32]:
        """``(2, N, 3)`` float32: per particle, the rows that map a ``[1, ex, ey]`` end point
        (base_link) to its grid column and row, ``A = [[cx, c, -s], [cy, s, c]]`` in cells.
        The +1 is the padded border, so truncation towards zero floors every value."""
        n = g.shape[0]
        inv = 1.0 / self.grid.resolution
        a = np.empty((2, n, 3), dtype=np.float32)
        c, s = np.cos(g[:, 2]) * inv, np.sin(g[:, 2]) * inv
        a[0, :, 0] = g[:, 0] * inv + 1.0
        a[1, :, 0] = g[:, 1] * inv + 1.0
        a[0, :, 1] = c
        a[0, :, 2] = -s
        a[1, :, 1] = s
        a[1, :, 2] = c
        return a

    def _pose_log_likelihood(self, cells: NDArray[np.float32]) -> NDArray[np.float64]:
        """The pose penalty of each particle from its own ``(2, N)`` grid column and row."""
        pc = np.clip(cells[0], _ZERO, self._col_max).astype(np.int32)
        pr = np.clip(cells[1], _ZERO, self._row_max).astype(np.int32)
        pr *= self.grid.shape[1] + 2
        pr += pc
        return self._pose_table.take(pr).astype(np.float64)

    def _end_point_groups(
        self, scans: list[tuple[RangeScan, NDArray[np.float32]]]
    ) -> list[tuple[float, NDArray[np.float32]]]:
        """The end points as ``[1; ex; ey]`` columns ``(3, B)``, one matrix per likelihood
        table: lasers that share one (the same range_max term) go through in one batch."""
        groups: dict[float, list[NDArray[np.float32]]] = {}
        for scan, ends in scans:
            if ends.shape[0]:
                rm = self.range_max if self.range_max is not None else scan.range_max
                groups.setdefault(rm, []).append(ends)
        out = []
        for rm, parts in groups.items():
            ends = parts[0] if len(parts) == 1 else np.concatenate(parts)
            x = np.empty((3, ends.shape[0]), dtype=np.float32)
            x[0] = 1.0
            x[1:] = ends.T
            out.append((rm, x))
        return out

    def _beam_ll(self, a: NDArray[np.float32], rm: float, x: NDArray[np.float32]) -> NDArray:
        """``(M, B)`` per-beam log-likelihood of the ``(2, M, 3)`` particle rows ``a``."""
        m = a.shape[1]
        cells = a.reshape(2 * m, 3) @ x  # grid columns of every end point, then rows
        # float32 bounds: float64 ones make clip cast the whole array twice.
        np.clip(cells[:m], _ZERO, self._col_max, out=cells[:m])
        np.clip(cells[m:], _ZERO, self._row_max, out=cells[m:])
        ij = cells.astype(np.int32)
        flat = ij[m:]
        flat *= self.grid.shape[1] + 2
        flat += ij[:m]
        return self._table(rm).take(flat)

    def _sums(
        self,
        a: NDArray[np.float32],
        groups: list[tuple[float, NDArray[np.float32]]],
        columns: NDArray[np.float32],
        lls: list[NDArray[np.float32]] | None,
        block: int,
    ) -> NDArray[np.floating]:
        """``(N, K)``: per particle, the beam log-likelihoods summed with the ``(B, K)`` 0/1
        ``columns`` (a matrix product sums the rows faster than ``.sum(axis=1)``), from
        ``lls`` when given (one per group), else scored here ``block`` particles at a time
        so that each block's arrays stay in the cache."""
        n = a.shape[1]
        if lls is not None and len(lls) == 1:
            return lls[0] @ columns
        out = np.zeros((n, columns.shape[1]), dtype=np.float64)
        for lo in range(0, n, block):
            hi = min(n, lo + block)
            start = 0
            for k, (rm, x) in enumerate(groups):
                b = x.shape[1]
                ll = lls[k] if lls is not None else self._beam_ll(a[:, lo:hi], rm, x)
                out[lo:hi] += ll @ columns[start : start + b]
                start += b
        return out

    def _keep(
        self,
        sampled: list[NDArray[np.float32]],
        table_ranges: list[float],
        wn: NDArray[np.float32],
        skip: BeamSkip,
    ) -> tuple[NDArray[np.bool_], int, bool]:
        """Which beams count (beam skipping) by the ``sampled`` particles' beam
        log-likelihoods (one ``(S, B)`` array per table) and their normalised weights
        ``wn``, how many go, and whether Nav2's guard fell back to all of them. A beam
        ends within skip.distance of an obstacle exactly when its tabulated log-likelihood
        beats that of skip.distance (the table falls with the distance)."""
        shares = []
        for ll, rm in zip(sampled, table_ranges, strict=True):
            limit = self._skip_limits.get((skip.distance, rm))
            if limit is None:
                limit = np.float32(self.beam_log_likelihood(np.array(skip.distance), rm))
                self._skip_limits[skip.distance, rm] = limit
            near = np.greater(ll, limit, out=np.empty(ll.shape, np.float32), casting="unsafe")
            shares.append(wn @ near)
        share = shares[0] if len(shares) == 1 else np.concatenate(shares)
        keep = share > skip.threshold
        beams = share.size
        skipped = beams - int(np.count_nonzero(keep))
        # Nav2's guard: when most beams fit no particle the cloud is probably wrong, and
        # skipping would hide that; use every beam then.
        if skipped >= skip.error_threshold * beams:
            keep[:] = True
            return keep, 0, True
        return keep, skipped, False

    def mean_beam_log_likelihood(
        self, poses: NDArray[np.float64], scans: list[RangeScan], max_beams: int
    ) -> NDArray[np.float64]:
        """Fit of poses as the mean log-likelihood per beam (comparable across scans)."""
        prepared = [(s, beam_endpoints(s, max_beams)) for s in scans]
        total, beams = self.log_likelihood(np.atleast_2d(poses), prepared)
        return total / max(beams, 1)
