"""The unrolled pipe surface as a grid of cells, and the footprint swept over it.

Coordinates are those of the C-scan chart (CONVENTIONS "Unrolled surface"):
``u`` = axial position in mm (X of the pipe frame, downstream positive),
``v`` = arc length in mm on the outer surface, ``v = r * omega``, increasing
with the clock angle (row 0 of the grid is 12:00).  The coverage module works
in these chart units (mm) throughout; every name says so.

Grid layout
-----------
* Columns are axial cells of ``cell_mm``; column ``c`` spans
  ``[c * cell_mm, (c + 1) * cell_mm)`` (columns may be negative).
* Rows are arc cells.  The circumference ``pi * OD`` is split into a whole
  number ``n_rows = round(pi * OD / cell_mm)`` of rows, so the arc cell is
  ``arc_cell_mm = pi * OD / n_rows`` (within half a cell of ``cell_mm``, e.g.
  4.99 mm on a 507 mm pipe) and row ``n_rows`` is row 0 again: the grid wraps
  around the circumference exactly.
* A cell is covered when its centre lies inside the area swept by the
  footprint.  Each cell stores how many *tracks* covered it (uint8, saturating
  at 255) and the id of the last track that painted it (uint16), so painting
  the same cell twice in one track counts once.
* Storage grows in axial chunks of :data:`CHUNK_COLS` columns, allocated only
  where something was painted: 3 bytes per cell of the scanned axial range,
  e.g. 1.9 MB for 10 m of a 1600 mm circumference at 5 mm.

Footprint
---------
The inspection array is a straight segment ``footprint_width_mm`` long across
the scan direction (body y), centred at ``footprint_offset_mm = (x, y)`` from
M in the body frame.  On the chart the body axes are, for heading alpha
(CONVENTIONS: alpha = +90 deg points toward decreasing omega, body y is left)::

    x_hat = ( cos alpha, -sin alpha)      (u, v)
    y_hat = (-sin alpha, -cos alpha)

Between two consecutive poses the segment sweeps the convex hull of its two
positions (a quadrilateral; the union of the four triangles of its corners, so
a bow-tie from a heading change is filled too).  Consecutive hulls share an
edge and cell centres on an edge are inside both, so fast motion leaves no
holes.  The flat-chart approximation is exact for axial motion and good to
``(width / OD)^2`` otherwise.
"""

from __future__ import annotations

import math

import numpy as np

#: Columns per allocated chunk of the grid.
CHUNK_COLS = 256

#: Tolerance (mm^2) of the inside-triangle test, so centres on a shared edge count.
_EDGE_EPS_MM2 = 1e-6


def footprint_ends(
    axial_mm: np.ndarray,
    arc_mm: np.ndarray,
    alpha_deg: np.ndarray,
    width_mm: float,
    offset_mm: tuple[float, float] = (0.0, 0.0),
) -> tuple[np.ndarray, np.ndarray]:
    """Ends of the footprint segment on the chart.

    Args:
        axial_mm, arc_mm: position of M, shape (N,).
        alpha_deg: heading, shape (N,).
        width_mm: array width across the scan direction.
        offset_mm: array centre from M along body x and body y (left).

    Returns:
        (left, right): the ends at +y and -y, each (N, 2) as (u, v) in mm.
    """
    a = np.radians(np.asarray(alpha_deg, dtype=float))
    ca, sa = np.cos(a), np.sin(a)
    x_hat = np.stack([ca, -sa], axis=-1)
    y_hat = np.stack([-sa, -ca], axis=-1)
    m = np.stack([np.asarray(axial_mm, dtype=float), np.asarray(arc_mm, dtype=float)], axis=-1)
    centre = m + offset_mm[0] * x_hat + offset_mm[1] * y_hat
    half = 0.5 * width_mm * y_hat
    return centre + half, centre - half


def _cross(ax, ay, bx, by, px, py):
    """z of (b - a) x (p - a)."""
    return (bx - ax) * (py - ay) - (by - ay) * (px - ax)


def _in_triangle(a, b, c, px, py) -> np.ndarray:
    """Inclusive point-in-triangle test; a, b, c are (x, y) tuples of arrays."""
    d1 = _cross(a[0], a[1], b[0], b[1], px, py)
    d2 = _cross(b[0], b[1], c[0], c[1], px, py)
    d3 = _cross(c[0], c[1], a[0], a[1], px, py)
    neg = (d1 < -_EDGE_EPS_MM2) | (d2 < -_EDGE_EPS_MM2) | (d3 < -_EDGE_EPS_MM2)
    pos = (d1 > _EDGE_EPS_MM2) | (d2 > _EDGE_EPS_MM2) | (d3 > _EDGE_EPS_MM2)
    return ~(neg & pos)


def sweep_cells(
    left0: np.ndarray,
    right0: np.ndarray,
    left1: np.ndarray,
    right1: np.ndarray,
    axial_cell_mm: float,
    arc_cell_mm: float,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Cells whose centres lie in the hull swept by a segment between two poses.

    Vectorized over N sweeps: candidates are the cells of each sweep's bounding
    box (enumerated with ``np.repeat``, so the work is the total bounding-box
    area), kept when inside any of the four corner triangles.

    Args:
        left0, right0, left1, right1: footprint ends before and after, (N, 2)
            as (u, v) mm; v is unwrapped (continuous) along each sweep.
        axial_cell_mm, arc_cell_mm: cell size.

    Returns:
        (cols, rows, sweep): column and *unwrapped* row (reduce modulo n_rows)
        of each covered cell, and the index of the sweep that covered it.
    """
    pts = np.stack([left0, right0, right1, left1], axis=1)  # (N, 4, 2)
    lo = pts.min(axis=1)
    hi = pts.max(axis=1)
    c0 = np.ceil(lo[:, 0] / axial_cell_mm - 0.5).astype(np.int64)
    c1 = np.floor(hi[:, 0] / axial_cell_mm - 0.5).astype(np.int64)
    r0 = np.ceil(lo[:, 1] / arc_cell_mm - 0.5).astype(np.int64)
    r1 = np.floor(hi[:, 1] / arc_cell_mm - 0.5).astype(np.int64)
    w = np.maximum(c1 - c0 + 1, 0)
    h = np.maximum(r1 - r0 + 1, 0)
    n = w * h
    total = int(n.sum())
    empty = np.zeros(0, dtype=np.int64)
    if total == 0:
        return empty, empty, empty
    sweep = np.repeat(np.arange(len(n)), n)
    start = np.cumsum(n) - n
    local = np.arange(total, dtype=np.int64) - start[sweep]
    ws = w[sweep]
    cols = c0[sweep] + local % ws
    rows = r0[sweep] + local // ws
    px = (cols + 0.5) * axial_cell_mm
    py = (rows + 0.5) * arc_cell_mm
    p = pts[sweep]
    corners = [(p[:, k, 0], p[:, k, 1]) for k in range(4)]
    inside = (
        _in_triangle(corners[0], corners[1], corners[2], px, py)
        | _in_triangle(corners[0], corners[2], corners[3], px, py)
        | _in_triangle(corners[0], corners[1], corners[3], px, py)
        | _in_triangle(corners[1], corners[2], corners[3], px, py)
    )
    return cols[inside], rows[inside], sweep[inside]


class SurfaceGrid:
    """Coverage counts on the unrolled surface, allocated in axial chunks.

    Args:
        cell_mm: axial cell size (mm); the arc cell is the nearest size that
            divides the circumference.
        circumference_mm: ``pi * OD`` of the pipe (mm).
    """

    def __init__(self, cell_mm: float, circumference_mm: float) -> None:
        if not (cell_mm > 0 and circumference_mm > 0):
            raise ValueError(f"cell_mm and circumference_mm must be > 0, got {cell_mm}, {circumference_mm}")
        self.axial_cell_mm = float(cell_mm)
        self.circumference_mm = float(circumference_mm)
        self.n_rows = max(1, int(round(circumference_mm / cell_mm)))
        self.arc_cell_mm = self.circumference_mm / self.n_rows
        self._count: dict[int, np.ndarray] = {}
        self._owner: dict[int, np.ndarray] = {}

    # ------------------------------------------------------------------ painting
    def paint(self, cols: np.ndarray, rows: np.ndarray, track_id: int) -> int:
        """Mark cells as covered by track ``track_id`` (>= 1).

        ``rows`` may be unwrapped; they are reduced modulo ``n_rows``.  A cell
        already painted by the same track is not counted again.

        Returns:
            The number of cells this call covered for the first time (by any track).
        """
        if len(cols) == 0:
            return 0
        owner_id = (int(track_id) - 1) % 65535 + 1
        rows = np.mod(rows, self.n_rows)
        chunk = np.floor_divide(cols, CHUNK_COLS)
        fresh = 0
        for k in np.unique(chunk).tolist():
            sel = chunk == k
            lin = np.unique(rows[sel] * CHUNK_COLS + (cols[sel] - k * CHUNK_COLS))
            if k not in self._count:
                self._count[k] = np.zeros((self.n_rows, CHUNK_COLS), dtype=np.uint8)
                self._owner[k] = np.zeros((self.n_rows, CHUNK_COLS), dtype=np.uint16)
            count = self._count[k].reshape(-1)
            owner = self._owner[k].reshape(-1)
            new = lin[owner[lin] != owner_id]
            fresh += int(np.count_nonzero(count[new] == 0))
            count[new] = np.minimum(count[new].astype(np.int16) + 1, 255).astype(np.uint8)
            owner[new] = owner_id
        return fresh

    def clear(self) -> None:
        self._count.clear()
        self._owner.clear()

    # ------------------------------------------------------------------ reading
    @property
    def nbytes(self) -> int:
        """Bytes held by the cell arrays."""
        return sum(a.nbytes for a in self._count.values()) + sum(a.nbytes for a in self._owner.values())

    @property
    def empty(self) -> bool:
        return not self._count

    def painted_cols(self) -> tuple[int, int] | None:
        """``(c_min, c_max + 1)``: the columns holding any covered cell, None if none."""
        lo, hi = None, None
        for k in sorted(self._count):
            colsum = self._count[k].any(axis=0)
            idx = np.flatnonzero(colsum)
            if idx.size:
                a, b = k * CHUNK_COLS + int(idx[0]), k * CHUNK_COLS + int(idx[-1]) + 1
                lo = a if lo is None else min(lo, a)
                hi = b if hi is None else max(hi, b)
        return None if lo is None else (lo, hi)

    def counts(self, c_min: int, c_max: int) -> np.ndarray:
        """Dense counts of columns ``[c_min, c_max)``: uint8 (n_rows, c_max - c_min)."""
        out = np.zeros((self.n_rows, max(0, c_max - c_min)), dtype=np.uint8)
        if c_max <= c_min:
            return out
        for k in range(math.floor(c_min / CHUNK_COLS), math.floor((c_max - 1) / CHUNK_COLS) + 1):
            arr = self._count.get(k)
            if arr is None:
                continue
            a = max(c_min, k * CHUNK_COLS)
            b = min(c_max, (k + 1) * CHUNK_COLS)
            out[:, a - c_min : b - c_min] = arr[:, a - k * CHUNK_COLS : b - k * CHUNK_COLS]
        return out

    def col_of(self, axial_mm: float) -> int:
        """Column holding the axial position."""
        return int(math.floor(axial_mm / self.axial_cell_mm))

    def row_of(self, arc_mm: float) -> int:
        """Row holding the arc position (wrapped)."""
        return int(math.floor(arc_mm / self.arc_cell_mm)) % self.n_rows
