"""The coverage grid as the .nde file holds it: a snapshot of the coverage map.

CPE's grid (``cpe_service.coverage``) has rows = arc cells from 12:00 (the
whole circumference) and columns = axial cells; the file's datasets are in the
discreteGrid's dimension order ``[UCoordinate (axial), VCoordinate (arc)]``, so
they hold the transpose: element ``[j, i]`` is column j, row i.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from ...coverage.gaps import label_gap_cells
from ...coverage.record import decode_grid
from .layout import GridInfo


@dataclass
class GridSnapshot:
    """Coverage counts and the record they go with.

    Attributes:
        counts: uint8 (n_rows, n_cols): tracks that covered each cell.
        origin_col: index of the first column (column c spans ``[c, c + 1) * axial_cell_mm``).
        axial_cell_mm, arc_cell_mm: cell size (the arc cell divides the circumference).
        record: the coverage record (CONVENTIONS) of this grid, None if not known.
    """

    counts: np.ndarray
    origin_col: int
    axial_cell_mm: float
    arc_cell_mm: float
    record: dict[str, Any] | None = None

    @classmethod
    def from_map(cls, cmap: Any, record: dict[str, Any] | None = None) -> "GridSnapshot":
        """A copy of a :class:`cpe_service.coverage.CoverageMap`'s grid (and ``record``, or the map's)."""
        counts, c0 = cmap.grid_counts()
        return cls(
            counts=np.array(counts, dtype=np.uint8, copy=True),
            origin_col=int(c0),
            axial_cell_mm=float(cmap.grid.axial_cell_mm),
            arc_cell_mm=float(cmap.grid.arc_cell_mm),
            record=cmap.record() if record is None else record,
        )

    @classmethod
    def from_payload(cls, payload: dict[str, Any], record: dict[str, Any] | None) -> "GridSnapshot":
        """From a grid payload (``CoverageMap.grid_payload(with_counts=True)``, zenoh ``coverage/grid``)."""
        counts = decode_grid(payload, counts="counts" in payload).astype(np.uint8)
        cell = float(payload["axial_cell_mm"])
        return cls(counts, round(payload["origin"]["axial_mm"] / cell), cell, float(payload["arc_cell_mm"]), record)

    @classmethod
    def empty(cls, cell_mm: float, od_mm: float) -> "GridSnapshot":
        """Nothing covered: one column of the grid a CoverageMap would use."""
        circ = math.pi * od_mm
        n_rows = max(1, int(round(circ / cell_mm)))
        return cls(np.zeros((n_rows, 1), dtype=np.uint8), 0, float(cell_mm), circ / n_rows, None)

    def padded(self) -> "GridSnapshot":
        """At least one column (the format's quantities are >= 1)."""
        if self.counts.shape[1] > 0:
            return self
        return GridSnapshot(np.zeros((self.counts.shape[0], 1), np.uint8), self.origin_col, self.axial_cell_mm,
                            self.arc_cell_mm, self.record)

    @property
    def info(self) -> GridInfo:
        n_rows, n_cols = self.counts.shape
        return GridInfo(self.origin_col * self.axial_cell_mm, self.axial_cell_mm, self.arc_cell_mm, n_cols, n_rows)

    def gap_cells(self) -> np.ndarray:
        """uint16 (n_rows, n_cols): ``k + 1`` in the record's k-th gap, 0 elsewhere."""
        gaps = (self.record or {}).get("gaps") or []
        n_rows, n_cols = self.counts.shape
        x = (self.origin_col + np.arange(n_cols) + 0.5) * self.axial_cell_mm
        y = (np.arange(n_rows) + 0.5) * (360.0 / n_rows)
        return label_gap_cells(self.counts > 0, gaps, x, y)
