"""Scan tracks: the strips the array swept between two track boundaries.

A track keeps, in bounded memory:

* the extents of M's path and of the swept band (chart mm, arc unwrapped
  along the track so a track over 12:00 stays continuous),
* least-squares sums of omega against axial for the drift (the corkscrew
  effect): ``drift_deg_per_m`` is the slope of M's unwrapped clock angle
  against its axial position, in degrees per metre of axial travel, positive
  when omega grows downstream.  Each step between two poses is one sample at
  its midpoint weighted by its axial length, so time spent standing still or
  sliding sideways to the next track before pressing the index button does
  not bend the fit.  It is reported once the track's axial extent reaches
  :data:`MIN_DRIFT_LENGTH_MM` (a shorter track's slope is noise);
* two *bands*: for every axial cell, the lowest and highest arc the footprint
  edges reached there (used for axial tracks), and for every arc cell the
  lowest and highest axial position (used for circumferential tracks).  The
  band edges are interpolated along the two edges the footprint ends trace,
  at each cell centre, so they are continuous values, not cell-quantized.

Overlap with the previous track (``overlap_prev_mm``) is measured across the
scan direction over the two tracks' common range along it: for axial tracks,
in arc over their common axial cells; for circumferential tracks, in axial
over their common arc cells.  At each common cell it is
``min(hi1, hi2) - max(lo1, lo2)`` (negative: a gap of that width) and the
track reports the smallest value, the place where a gap opens first.  It is
null when the tracks share no range or scan in different directions.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

#: A track's axial extent (mm) before its drift is reported.
MIN_DRIFT_LENGTH_MM = 200.0
#: Common range (mm) two tracks need before a live overlap check.
MIN_OVERLAP_RANGE_MM = 100.0


class Band:
    """Per-cell envelope ``[lo, hi]`` of a quantity across the scan direction.

    Cells are indexed by integer ``k`` along the scan direction; with
    ``period`` the index is taken modulo it (arc cells around the pipe),
    otherwise the arrays grow as needed (axial cells).  Each edge added has a
    bit (left end 1, right end 2); a cell counts once both edges reached it,
    so a cell grazed by one end of a tilted footprint is not a band.
    """

    def __init__(self, cell_mm: float, period: int | None = None) -> None:
        self.cell_mm = float(cell_mm)
        self.period = period
        n = period if period else 0
        self.offset = 0
        self.lo = np.full(n, np.inf)
        self.hi = np.full(n, -np.inf)
        self.mask = np.zeros(n, dtype=np.uint8)

    def _ensure(self, kmin: int, kmax: int) -> None:
        if self.lo.size == 0:
            self.offset = kmin
            self.lo = np.full(kmax - kmin + 1, np.inf)
            self.hi = np.full(kmax - kmin + 1, -np.inf)
            self.mask = np.zeros(kmax - kmin + 1, dtype=np.uint8)
            return
        lo_k, hi_k = self.offset, self.offset + self.lo.size - 1
        if kmin >= lo_k and kmax <= hi_k:
            return
        new_lo = min(kmin, lo_k)
        new_hi = max(kmax, hi_k)
        lo = np.full(new_hi - new_lo + 1, np.inf)
        hi = np.full(new_hi - new_lo + 1, -np.inf)
        mask = np.zeros(new_hi - new_lo + 1, dtype=np.uint8)
        lo[lo_k - new_lo : hi_k - new_lo + 1] = self.lo
        hi[lo_k - new_lo : hi_k - new_lo + 1] = self.hi
        mask[lo_k - new_lo : hi_k - new_lo + 1] = self.mask
        self.offset, self.lo, self.hi, self.mask = new_lo, lo, hi, mask

    def add_edges(self, s0: np.ndarray, c0: np.ndarray, s1: np.ndarray, c1: np.ndarray, bits: np.ndarray) -> None:
        """Add straight edges from (s0, c0) to (s1, c1): s along, c across (mm), of edges ``bits`` (1 or 2 each).

        The edge's across value is sampled at every cell centre it passes and
        at both its ends.
        """
        if len(s0) == 0:
            return
        cell = self.cell_mm
        k_lo = np.ceil(np.minimum(s0, s1) / cell - 0.5).astype(np.int64)
        k_hi = np.floor(np.maximum(s0, s1) / cell - 0.5).astype(np.int64)
        n = np.maximum(k_hi - k_lo + 1, 0)
        seg = np.repeat(np.arange(len(n)), n)
        k = k_lo[seg] + (np.arange(int(n.sum())) - (np.cumsum(n) - n)[seg])
        ds = s1 - s0
        safe = np.where(np.abs(ds) > 1e-12, ds, 1.0)
        t = np.clip(((k + 0.5) * cell - s0[seg]) / safe[seg], 0.0, 1.0)
        c = c0[seg] + t * (c1 - c0)[seg]
        ks = np.concatenate([k, np.floor(s0 / cell).astype(np.int64), np.floor(s1 / cell).astype(np.int64)])
        cs = np.concatenate([c, c0, c1])
        bs = np.concatenate([bits[seg], bits, bits]).astype(np.uint8)
        if self.period:
            ks = np.mod(ks, self.period)
        else:
            self._ensure(int(ks.min()), int(ks.max()))
            ks = ks - self.offset
        np.minimum.at(self.lo, ks, cs)
        np.maximum.at(self.hi, ks, cs)
        np.bitwise_or.at(self.mask, ks, bs)

    def arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(k, lo, hi) of the cells both edges reached."""
        ok = self.mask == 3
        k = np.flatnonzero(ok) + (0 if self.period else self.offset)
        return k, self.lo[ok], self.hi[ok]


def band_overlap_mm(a: Band, b: Band, across_period_mm: float | None) -> tuple[float | None, int]:
    """Smallest overlap across the scan direction of two bands over their common cells.

    ``across_period_mm``: the across quantity is periodic (arc): ``b`` is
    shifted by whole turns to lie nearest ``a``.

    Returns:
        (overlap_mm or None when no common cell, number of common cells).
    """
    ka, loa, hia = a.arrays()
    kb, lob, hib = b.arrays()
    common, ia, ib = np.intersect1d(ka, kb, assume_unique=True, return_indices=True)
    if common.size == 0:
        return None, 0
    loa, hia, lob, hib = loa[ia], hia[ia], lob[ib], hib[ib]
    if across_period_mm:
        shift = np.round((np.mean(loa + hia) - np.mean(lob + hib)) / (2.0 * across_period_mm))
        lob = lob + shift * across_period_mm
        hib = hib + shift * across_period_mm
    ov = np.minimum(hia, hib) - np.maximum(loa, lob)
    return float(ov.min()), int(common.size)


@dataclass
class Track:
    """One track's running statistics (chart mm, unwrapped arc)."""

    uid: int  # internal id (>= 1), also the grid's owner id
    t_start_s: float
    index: int | None = None  # 1-based number in the record, given when it first paints
    t_end_s: float | None = None
    open: bool = True
    cells: int = 0
    axial_band: Band | None = None
    arc_band: Band | None = None
    # M path extents
    m_axial: list[float] = field(default_factory=lambda: [math.inf, -math.inf])
    m_arc: list[float] = field(default_factory=lambda: [math.inf, -math.inf])
    # swept band extents (footprint ends)
    f_axial: list[float] = field(default_factory=lambda: [math.inf, -math.inf])
    f_arc: list[float] = field(default_factory=lambda: [math.inf, -math.inf])
    # weighted least squares of arc (mm, unwrapped) against axial (mm), about a reference point
    ref: tuple[float, float] | None = None
    n: float = 0.0  # sum of weights (mm of axial travel)
    su: float = 0.0
    sv: float = 0.0
    suu: float = 0.0
    suv: float = 0.0
    overlap_prev_mm: float | None = None
    overlap_warned: bool = False
    drift_warned: bool = False

    def add_steps(self, u0: np.ndarray, v0: np.ndarray, u1: np.ndarray, v1: np.ndarray) -> None:
        """Steps of M from (u0, v0) to (u1, v1) (mm, arc unwrapped along the track): extents and drift."""
        if len(u0) == 0:
            return
        if self.ref is None:
            self.ref = (float(u0[0]), float(v0[0]))
        w = np.abs(u1 - u0)
        u = 0.5 * (u0 + u1) - self.ref[0]
        v = 0.5 * (v0 + v1) - self.ref[1]
        self.n += float(w.sum())
        self.su += float(w @ u)
        self.sv += float(w @ v)
        self.suu += float(w @ (u * u))
        self.suv += float(w @ (u * v))
        self.m_axial = [min(self.m_axial[0], float(min(u0.min(), u1.min()))), max(self.m_axial[1], float(max(u0.max(), u1.max())))]
        self.m_arc = [min(self.m_arc[0], float(min(v0.min(), v1.min()))), max(self.m_arc[1], float(max(v0.max(), v1.max())))]

    def add_sweeps(self, ends: np.ndarray) -> None:
        """Footprint ends before/after each sweep: (N, 4, 2) as left0, right0, left1, right1."""
        if len(ends) == 0:
            return
        u, v = ends[..., 0], ends[..., 1]
        self.f_axial = [min(self.f_axial[0], float(u.min())), max(self.f_axial[1], float(u.max()))]
        self.f_arc = [min(self.f_arc[0], float(v.min())), max(self.f_arc[1], float(v.max()))]
        # the left edge (left0 -> left1, bit 1) and the right edge (right0 -> right1, bit 2)
        u0, v0 = np.concatenate([u[:, 0], u[:, 1]]), np.concatenate([v[:, 0], v[:, 1]])
        u1, v1 = np.concatenate([u[:, 2], u[:, 3]]), np.concatenate([v[:, 2], v[:, 3]])
        bits = np.repeat(np.array([1, 2], dtype=np.uint8), len(u))
        self.axial_band.add_edges(u0, v0, u1, v1, bits)
        self.arc_band.add_edges(v0, u0, v1, u1, bits)

    def release_bands(self) -> None:
        """Drop the per-cell bands (a few kB): kept only while a later track may still
        measure its overlap against this one.  Extents, drift and overlap stay."""
        self.axial_band = None
        self.arc_band = None

    @property
    def painted(self) -> bool:
        return self.index is not None

    @property
    def axial_extent_mm(self) -> float:
        return max(0.0, self.m_axial[1] - self.m_axial[0])

    @property
    def circumferential(self) -> bool:
        """True when the track runs mainly around the pipe rather than along it."""
        return (self.m_arc[1] - self.m_arc[0]) > self.axial_extent_mm

    def drift_deg_per_m(self, circumference_mm: float) -> float | None:
        """Least-squares slope of omega against axial (deg/m), None for short or circumferential tracks."""
        if self.axial_extent_mm < MIN_DRIFT_LENGTH_MM or self.circumferential:
            return None
        den = self.n * self.suu - self.su * self.su
        if not den > 1e-9 * self.n * self.suu:
            return None
        slope_mm_per_mm = (self.n * self.suv - self.su * self.sv) / den
        return slope_mm_per_mm * 360.0 / circumference_mm * 1000.0

    def overlap_with(self, prev: "Track", circumference_mm: float) -> tuple[float | None, float]:
        """(overlap_mm or None, common range mm) with an earlier track."""
        if self.circumferential != prev.circumferential:
            return None, 0.0
        if self.circumferential:
            ov, n = band_overlap_mm(self.arc_band, prev.arc_band, None)
            return ov, n * self.arc_band.cell_mm
        ov, n = band_overlap_mm(self.axial_band, prev.axial_band, circumference_mm)
        return ov, n * self.axial_band.cell_mm
