"""The truth's own coverage: what the array really swept, from a scenario's truth poses.

A plain reference implementation, written apart from ``cpe_service.coverage``
(it imports nothing of it), to judge CPE's coverage record against:

* **grid**: axial cells of ``cell_mm`` (column ``c`` spans
  ``[c cell, (c + 1) cell)`` mm from axial 0); the circumference pi OD cut
  into ``round(pi OD / cell_mm)`` arc rows, row 0 at 12:00 (the product's
  grid, CONVENTIONS "Unrolled surface");
* **footprint**: a segment ``footprint_width_mm`` long along body y, centred
  at ``footprint_offset_mm`` (body x, y) from M, on the unrolled surface at
  the truth's (axial_mm, arc_mm) turned by the truth's heading; between two
  consecutive truth samples it sweeps the quadrilateral of its two
  positions, and a cell is covered when its centre lies inside one;
* it paints while the probe touches the pipe (truth ``on_pipe`` at both
  samples) and within ``scan`` (s), by default the whole capture;
* **region**: the bounding window of the covered cells (rows taken round the
  circumference the short way); per axial column, uncovered cells outside the
  outermost covered cells are the scan's outline; an uncovered region lying
  wholly within the first or the last axial column is a ragged track end;
  **gaps** are the 8-connected uncovered regions left, one lone cell excepted;
* **tracks**: per scripted track (the scenario's ``meta["tracks"]`` windows)
  the drift (least-squares slope of M's unwrapped clock angle against its
  axial position, each step weighted by its axial length, deg/m) and the
  overlap with the previous track (the smallest, over their common axial
  range, of the common arc width of the two swept bands, from the footprint's
  geometry sampled every 1 mm, the partly crossed millimetres at the track's
  ends left out; negative: a gap that wide).

Angles in degrees, lengths in mm.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from scipy import ndimage


@dataclass
class TruthGap:
    """One gap: cell edges (mm, deg) and area (cells x cell area, mm^2)."""

    axial_min_mm: float
    axial_max_mm: float
    omega_min_deg: float
    omega_max_deg: float
    area_mm2: float
    cells: int


@dataclass
class TruthCoverage:
    """The truth's coverage of one scan."""

    cell_mm: float
    arc_cell_mm: float
    n_rows: int
    col0: int  # first column of the window
    row0: int  # first row of the window (rows wrap modulo n_rows)
    covered: np.ndarray  # (rows, cols) bool over the window
    outline: np.ndarray  # (rows, cols) bool: uncovered cells that are the scan's outline
    gaps: list[TruthGap] = field(default_factory=list)
    tracks: list[dict[str, Any]] = field(default_factory=list)

    @property
    def covered_fraction(self) -> float:
        """Covered cells over the window's cells (CPE's ``covered_fraction`` with an automatic ROI)."""
        return float(self.covered.mean()) if self.covered.size else math.nan

    def roi(self) -> dict[str, float]:
        dpr = 360.0 / self.n_rows
        return {
            "axial_min_mm": self.col0 * self.cell_mm,
            "axial_max_mm": (self.col0 + self.covered.shape[1]) * self.cell_mm,
            "omega_min_deg": (self.row0 * dpr) % 360.0,
            "omega_max_deg": ((self.row0 + self.covered.shape[0]) * dpr) % 360.0 or 360.0,
        }


def footprint_ends(truth: dict[str, np.ndarray], width_mm: float, offset_mm=(0.0, 0.0)) -> tuple[np.ndarray, np.ndarray]:
    """The footprint segment's two ends at every truth sample, (N, 2) each in (axial_mm, arc_mm)."""
    a = np.radians(np.asarray(truth["alpha_deg"], dtype=float))
    x_dir = np.stack([np.cos(a), -np.sin(a)], -1)  # body x on the unrolled surface (alpha + 90: toward -omega)
    y_dir = np.stack([-np.sin(a), -np.cos(a)], -1)  # body y (left)
    arc = np.asarray(truth["arc_mm"], dtype=float)
    # unwrap the arc so that a scan across 12:00 stays continuous
    circ = _circumference(truth)
    arc = np.unwrap(arc, period=circ) if circ else arc
    m = np.stack([np.asarray(truth["axial_mm"], dtype=float), arc], -1)
    centre = m + offset_mm[0] * x_dir + offset_mm[1] * y_dir
    half = 0.5 * width_mm * y_dir
    return centre - half, centre + half


def _circumference(truth: dict[str, np.ndarray]) -> float:
    w = np.radians(np.asarray(truth["omega_deg"], dtype=float))
    arc = np.asarray(truth["arc_mm"], dtype=float)
    ok = w > 1e-3
    return float(2.0 * np.pi * np.median(arc[ok] / w[ok])) if ok.any() else 0.0


def _inside_quad(px: np.ndarray, py: np.ndarray, quad: np.ndarray) -> np.ndarray:
    """Points inside a (possibly degenerate) convex quadrilateral, its corners in order (4, 2)."""
    # convex hull of the four corners by angle about their centroid, then same-side tests
    c = quad.mean(axis=0)
    order = np.argsort(np.arctan2(quad[:, 1] - c[1], quad[:, 0] - c[0]))
    q = quad[order]
    inside = np.ones(px.shape, dtype=bool)
    for i in range(4):
        x0, y0 = q[i]
        x1, y1 = q[(i + 1) % 4]
        cross = (x1 - x0) * (py - y0) - (y1 - y0) * (px - x0)
        inside &= cross >= -1e-9
    return inside


def swept_cells(
    truth: dict[str, np.ndarray],
    width_mm: float,
    cell_mm: float,
    od_mm: float,
    offset_mm=(0.0, 0.0),
    scan: tuple[float, float] | None = None,
) -> tuple[set[tuple[int, int]], int, float]:
    """The cells (column, row mod n_rows) whose centres the footprint swept; returns (cells, n_rows, arc cell mm)."""
    circ = math.pi * od_mm
    n_rows = max(1, int(round(circ / cell_mm)))
    arc_cell = circ / n_rows
    p1, p2 = footprint_ends(truth, width_mm, offset_mm)
    t = np.asarray(truth["t_s"], dtype=float)
    on = np.asarray(truth["on_pipe"]).astype(bool)
    ok = on[:-1] & on[1:]
    if scan is not None:
        ok &= (t[:-1] >= scan[0]) & (t[1:] <= scan[1])
    cells: set[tuple[int, int]] = set()
    for i in np.flatnonzero(ok):
        quad = np.array([p1[i], p2[i], p2[i + 1], p1[i + 1]])
        lo, hi = quad.min(axis=0), quad.max(axis=0)
        cols = np.arange(math.ceil(lo[0] / cell_mm - 0.5), math.floor(hi[0] / cell_mm - 0.5) + 1)
        rows = np.arange(math.ceil(lo[1] / arc_cell - 0.5), math.floor(hi[1] / arc_cell - 0.5) + 1)
        if not len(cols) or not len(rows):
            continue
        cc, rr = np.meshgrid(cols, rows)
        hit = _inside_quad((cc + 0.5) * cell_mm, (rr + 0.5) * arc_cell, quad)
        cells.update(zip(cc[hit].tolist(), (rr[hit] % n_rows).tolist()))
    return cells, n_rows, arc_cell


def _window_rows(rows_used: np.ndarray, n_rows: int) -> tuple[int, int]:
    """(first row, number of rows) of the shortest window round the circle holding every used row."""
    r = np.unique(rows_used)
    if len(r) == n_rows:
        return 0, n_rows
    gaps = np.diff(np.concatenate([r, [r[0] + n_rows]]))
    i = int(np.argmax(gaps))  # the largest empty run is outside
    first = int(r[(i + 1) % len(r)])
    return first, int(n_rows - gaps[i] + 1)


def _drift(truth: dict[str, np.ndarray], t0: float, t1: float) -> float:
    t = np.asarray(truth["t_s"], dtype=float)
    m = (t >= t0) & (t <= t1) & np.asarray(truth["on_pipe"]).astype(bool)
    x = np.asarray(truth["axial_mm"], dtype=float)[m] * 1e-3
    w = np.degrees(np.unwrap(np.radians(np.asarray(truth["omega_deg"], dtype=float)[m])))
    if len(x) < 3 or np.ptp(x) < 0.05:
        return math.nan
    xm, wm = 0.5 * (x[1:] + x[:-1]), 0.5 * (w[1:] + w[:-1])
    wt = np.abs(np.diff(x))
    xb, wb = np.average(xm, weights=wt), np.average(wm, weights=wt)
    return float(np.sum(wt * (xm - xb) * (wm - wb)) / np.sum(wt * (xm - xb) ** 2))


def _band(truth: dict[str, np.ndarray], t0: float, t1: float, width_mm: float, offset_mm) -> dict[int, tuple[float, float]]:
    """Per 1 mm of axial position: the arc range (mm) the footprint covered in [t0, t1]."""
    t = np.asarray(truth["t_s"], dtype=float)
    m = (t >= t0) & (t <= t1) & np.asarray(truth["on_pipe"]).astype(bool)
    p1, p2 = footprint_ends(truth, width_mm, offset_mm)
    u = np.linspace(0.0, 1.0, 61)[None, :, None]
    pts = (p1[m][:, None, :] * (1.0 - u) + p2[m][:, None, :] * u).reshape(-1, 2)
    key = np.floor(pts[:, 0]).astype(np.int64)
    order = np.argsort(key, kind="stable")
    key, arc = key[order], pts[order, 1]
    if not len(key):
        return {}
    uniq, start = np.unique(key, return_index=True)
    lo = np.minimum.reduceat(arc, start)
    hi = np.maximum.reduceat(arc, start)
    # the track's ends, where a slanted footprint crosses a millimetre only in part, are not its band
    full = (hi - lo) >= 0.95 * np.median(hi - lo)
    return {int(k): (float(a), float(b)) for k, a, b, f in zip(uniq, lo, hi, full) if f}


def track_stats(truth: dict[str, np.ndarray], tracks: list[dict[str, Any]], width_mm: float, offset_mm=(0.0, 0.0)) -> list[dict[str, Any]]:
    """Per scripted track (``t_from_s``, ``t_to_s``): drift (deg/m) and overlap with the previous track (mm)."""
    out = []
    prev = None
    for k, tr in enumerate(tracks):
        band = _band(truth, tr["t_from_s"], tr["t_to_s"], width_mm, offset_mm)
        overlap = None
        if prev is not None:
            common = sorted(set(band) & set(prev))
            if common:
                ov = [min(band[x][1], prev[x][1]) - max(band[x][0], prev[x][0]) for x in common]
                overlap = float(min(ov))
        xs = np.array(sorted(band), dtype=float)
        out.append({
            "index": k + 1,
            "axial_min_mm": float(xs.min()) if len(xs) else math.nan,
            "axial_max_mm": float(xs.max() + 1.0) if len(xs) else math.nan,
            "drift_deg_per_m": _drift(truth, tr["t_from_s"], tr["t_to_s"]),
            "overlap_prev_mm": overlap,
        })
        prev = band
    return out


def truth_coverage(
    truth: dict[str, np.ndarray],
    config: dict[str, Any],
    meta: dict[str, Any] | None = None,
    scan: tuple[float, float] | None = None,
) -> TruthCoverage:
    """The truth's coverage of a simulated scan (``sim.simulate(...)``'s truth, config and meta).

    Raises:
        ValueError: the truth never paints a cell (no scan on the pipe).
    """
    probe = config["probe"]
    width = float(probe.get("footprint_width_mm", 90.0))
    offset = tuple(float(v) for v in probe.get("footprint_offset_mm", (0.0, 0.0)))
    cell = float(config.get("coverage", {}).get("cell_mm", 5.0))
    od = float(config["pipe"]["od_mm"])
    cells, n_rows, arc_cell = swept_cells(truth, width, cell, od, offset, scan)
    if not cells:
        raise ValueError("the truth paints no cell: the probe never scans on the pipe")
    cc = np.array([c for c, _ in cells])
    rr = np.array([r for _, r in cells])
    c0, c1 = int(cc.min()), int(cc.max()) + 1
    r0, nr = _window_rows(rr, n_rows)
    covered = np.zeros((nr, c1 - c0), dtype=bool)
    covered[(rr - r0) % n_rows, cc - c0] = True
    # outline: per column, what lies beyond its outermost covered cells
    idx = np.arange(nr)[:, None]
    any_col = covered.any(axis=0)
    first = np.where(any_col, np.argmax(covered, axis=0), nr)
    last = np.where(any_col, nr - 1 - np.argmax(covered[::-1], axis=0), -1)
    outline = ~covered & ((idx < first[None, :]) | (idx > last[None, :]))
    holes = ~covered & ~outline
    labels, n = ndimage.label(holes, structure=np.ones((3, 3), dtype=int))
    gaps = []
    dpr = 360.0 / n_rows
    ncols = covered.shape[1]
    for lab in range(1, n + 1):
        rows, cols = np.nonzero(labels == lab)
        if len(rows) <= 1:
            continue  # a lone cell: where two band edges just touch
        if cols.max() < 1 or cols.min() >= ncols - 1:
            continue  # wholly in the first or last column: a ragged track end
        gaps.append(TruthGap(
            axial_min_mm=(c0 + int(cols.min())) * cell,
            axial_max_mm=(c0 + int(cols.max()) + 1) * cell,
            omega_min_deg=((r0 + int(rows.min())) * dpr) % 360.0,
            omega_max_deg=((r0 + int(rows.max()) + 1) * dpr) % 360.0 or 360.0,
            area_mm2=len(rows) * cell * arc_cell,
            cells=len(rows),
        ))
    gaps.sort(key=lambda g: -g.area_mm2)
    tracks = track_stats(truth, (meta or {}).get("tracks", []), width, offset)
    return TruthCoverage(cell, arc_cell, n_rows, c0, r0, covered, outline, gaps, tracks)


__all__ = ["TruthCoverage", "TruthGap", "truth_coverage", "swept_cells", "footprint_ends", "track_stats"]
