"""Coverage of the unrolled pipe: what the array scanned, the tracks, the gaps.

``CoverageMap(config).update(poses, events)`` paints the footprint swept
between consecutive poses onto a grid of the unrolled surface (axial x arc),
segments it into tracks (drift, overlap with the previous track) and finds the
gaps; ``record()`` is the coverage record of CONVENTIONS and
``grid_payload()`` the compact grid for C-scan tools (:func:`decode_grid`
reads it back).  Modules: :mod:`.grid` (cells, footprint sweeping),
:mod:`.tracks`, :mod:`.gaps`, :mod:`.record` (record pieces, grid encoding),
:mod:`.map` (the CoverageMap and its rules).
"""

from .gaps import MIN_GAP_CELLS
from .map import CoverageMap
from .record import decode_grid, encode_grid

__all__ = ["CoverageMap", "decode_grid", "encode_grid", "MIN_GAP_CELLS"]
