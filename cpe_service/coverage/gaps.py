"""Gaps: connected uncovered regions of the region of interest.

The ROI is cut out of the grid as a window of rows (arc, starting at the ROI's
first row, possibly passing 12:00) and columns (axial).  Uncovered cells are
labelled by :func:`label8` (what ``scipy.ndimage.label`` with a 3 x 3 structure
gives, without importing scipy.ndimage: 0.5 s of CPU here, once, on the daemon's
loop at the first track's end; issue 14), 8-connected (cells touching at a
corner belong to one gap, so a thin diagonal sliver between two skewed tracks
is one gap, not a row of specks).  When the ROI spans the whole circumference
the first and last rows are neighbours too: labels that meet across 12:00 are
merged, so a gap straddling 12:00 is reported once.

Specks are ignored: a region of fewer than :data:`MIN_GAP_CELLS` cells (one
isolated cell, a quantization artefact where two band edges just touch) is
not a gap.  Anything larger is reported, largest first.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

#: Smallest region (cells) reported as a gap.
MIN_GAP_CELLS = 2


@dataclass(frozen=True)
class Gap:
    """A gap in grid units of the ROI window.

    ``row0``/``row1`` are window rows, unwrapped (``row1`` may exceed the
    window height for a gap that crosses 12:00 in a full-circumference ROI);
    the range is ``[row0, row1)`` and ``[col0, col1)``.
    """

    row0: int
    row1: int
    col0: int
    col1: int
    cells: int


def label8(mask: np.ndarray) -> tuple[np.ndarray, int]:
    """8-connected components of a 2-D boolean array, as ``scipy.ndimage.label(mask,
    structure=np.ones((3, 3)))`` numbers them: ``(labels, n)``, labels int32 of the
    mask's shape, 0 off the mask, 1..n in the raster order of each component's first cell.

    Runs of cells along the rows are the nodes; a run touches a run of the next row
    when their column spans overlap or meet at a corner; each component of runs is
    named after its first run (:func:`_components`) and each cell takes its run's name.
    """
    m = np.asarray(mask, dtype=bool)
    if m.ndim != 2:
        raise ValueError(f"label8 takes a 2-D array, got shape {m.shape}")
    labels = np.zeros(m.shape, dtype=np.int32)
    rows, cols = m.shape
    if not m.any():
        return labels, 0
    edge = np.diff(np.pad(m, ((0, 0), (1, 1))).view(np.int8), axis=1)
    run_row, start = np.nonzero(edge == 1)  # raster order; the run covers [start, end)
    end = np.nonzero(edge == -1)[1]
    n_runs = run_row.size
    # Runs b of row r + 1 touching run a of row r: start_b <= end_a and end_b >= start_a.
    # With keys row * width + column (runs sorted within a row by start and by end),
    # they are the contiguous index range [lo, hi).
    width = cols + 2
    start_key = run_row * width + start
    end_key = run_row * width + end
    lo = np.searchsorted(end_key, (run_row + 1) * width + start, side="left")
    hi = np.searchsorted(start_key, (run_row + 1) * width + end, side="right")
    count = np.maximum(hi - lo, 0)
    a = np.repeat(np.arange(n_runs), count)
    b = np.repeat(lo - np.cumsum(count) + count, count) + np.arange(int(count.sum()))
    root = _components(n_runs, a, b)
    is_root = root == np.arange(n_runs)
    number = np.cumsum(is_root).astype(np.int32)  # roots numbered in raster order of their first run
    labels[m] = np.repeat(number[root], end - start)  # cells of the mask in raster order, run by run
    return labels, int(is_root.sum())


def _components(n: int, a: np.ndarray, b: np.ndarray, rounds: int = 64) -> np.ndarray:
    """For each of ``n`` nodes joined by the edges ``(a[i], b[i])``, the smallest node of
    its component.  Label propagation with pointer jumping (numpy, a few rounds for the
    shapes of coverage gaps); a component still not settled after ``rounds`` (a long
    spiral) is finished by union-find over the edges."""
    lab = np.arange(n)
    for _ in range(rounds):
        m = np.minimum(lab[a], lab[b])
        new = lab.copy()
        np.minimum.at(new, a, m)
        np.minimum.at(new, b, m)
        new = new[new]  # a node's label is a node of its component, smaller: jump to its label
        if np.array_equal(new, lab):
            return lab
        lab = new
    parent = lab.tolist()

    def find(x: int) -> int:
        while parent[x] != x:
            parent[x] = parent[parent[x]]
            x = parent[x]
        return x

    for i, j in zip(a.tolist(), b.tolist()):
        ri, rj = find(i), find(j)
        if ri != rj:
            parent[max(ri, rj)] = min(ri, rj)
    return np.array([find(i) for i in range(n)])


def _merge_wrapped(labels: np.ndarray, n: int) -> np.ndarray:
    """Union labels that touch across the first/last row (8-connected); returns a map old -> root."""
    parent = np.arange(n + 1)

    def find(x: int) -> int:
        while parent[x] != x:
            parent[x] = parent[parent[x]]
            x = parent[x]
        return x

    top, bottom = labels[0], labels[-1]
    pairs = set()
    for shift in (-1, 0, 1):
        b = np.roll(bottom, shift)
        if shift == 1:
            b[0] = 0
        elif shift == -1:
            b[-1] = 0
        both = (top > 0) & (b > 0)
        pairs.update(zip(top[both].tolist(), b[both].tolist()))
    for a, b in pairs:
        ra, rb = find(a), find(b)
        if ra != rb:
            parent[max(ra, rb)] = min(ra, rb)
    return np.array([find(i) for i in range(n + 1)])


def find_gaps(uncovered: np.ndarray, wrap_rows: bool) -> list[Gap]:
    """Connected uncovered regions of a (rows, cols) boolean window.

    Args:
        uncovered: True where a cell is not covered.
        wrap_rows: the window is the whole circumference (row 0 follows the last row).

    Returns:
        Gaps of at least :data:`MIN_GAP_CELLS` cells, largest first.
    """
    if uncovered.size == 0 or not uncovered.any():
        return []
    labels, n = label8(uncovered)
    rows_n = uncovered.shape[0]
    if wrap_rows and rows_n > 1 and n > 1:
        root = _merge_wrapped(labels, n)
        labels = root[labels]
    rr, cc = np.nonzero(labels)
    lab = labels[rr, cc]
    order = np.argsort(lab, kind="stable")
    rr, cc, lab = rr[order], cc[order], lab[order]
    ids, starts, counts = np.unique(lab, return_index=True, return_counts=True)
    gaps: list[Gap] = []
    for s0, cnt in zip(starts.tolist(), counts.tolist()):
        if cnt < MIN_GAP_CELLS:
            continue
        r, c = rr[s0 : s0 + cnt], cc[s0 : s0 + cnt]
        row_set = np.unique(r)
        if wrap_rows and row_set.size < rows_n:
            # start the row range after the largest run of rows the gap does not touch
            nxt = np.roll(row_set, -1)
            step = np.mod(nxt - row_set, rows_n)
            step[step == 0] = rows_n
            i = int(np.argmax(step))
            row0 = int(nxt[i])
            row1 = row0 + int(rows_n - step[i] + 1)
        elif wrap_rows:
            row0, row1 = 0, rows_n
        else:
            row0, row1 = int(row_set[0]), int(row_set[-1]) + 1
        gaps.append(Gap(row0, row1, int(c.min()), int(c.max()) + 1, int(cnt)))
    gaps.sort(key=lambda g: (-g.cells, g.col0, g.row0))
    return gaps


def label_gap_cells(
    covered: np.ndarray,
    gaps: list[dict],
    axial_centres_mm: np.ndarray,
    omega_centres_deg: np.ndarray,
) -> np.ndarray:
    """The cells of each gap of a coverage record, on a (rows, cols) picture of the grid.

    A record's gap is a box (``axial_min_mm``..``axial_max_mm``, clockwise
    ``omega_min_deg``..``omega_max_deg``); its cells are the uncovered regions
    (8-connected) that reach into the box, cut to the box, when they hold at least
    :data:`MIN_GAP_CELLS` cells.

    Args:
        covered: bool (rows, cols).
        gaps: the record's ``gaps`` (CONVENTIONS' coverage record), in order.
        axial_centres_mm: axial position of each column's centre, (cols,).
        omega_centres_deg: clock angle of each row's centre (any unwrapping), (rows,).

    Returns:
        uint16 (rows, cols): 0 outside every gap, ``k + 1`` in ``gaps[k]`` (the first
        gap listed wins where boxes overlap).
    """
    out = np.zeros(covered.shape, dtype=np.uint16)
    if not gaps or covered.size == 0:
        return out
    labels, n = label8(~covered)
    if n == 0:
        return out
    for k in range(len(gaps) - 1, -1, -1):
        g = gaps[k]
        w0 = g["omega_min_deg"]
        span = (g["omega_max_deg"] - w0) % 360.0 or 360.0
        in_y = np.mod(omega_centres_deg - w0, 360.0) <= span
        in_x = (axial_centres_mm >= g["axial_min_mm"]) & (axial_centres_mm <= g["axial_max_mm"])
        box = np.outer(in_y, in_x)
        ids = np.unique(labels[box & ~covered])
        ids = ids[ids > 0]
        comp = np.isin(labels, ids) & box
        if comp.sum() >= MIN_GAP_CELLS:
            out[comp] = k + 1
    return out
