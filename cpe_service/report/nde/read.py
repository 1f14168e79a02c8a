"""Reading back an .nde file CPE wrote: the poses, the grid, the coverage record, the configuration.

The Setup decides what counts: the allCycle datasets are read up to their
declared ``quantity`` (a live file killed between two flushes may hold a few
cycles more than its last Setup announced) and the grid has the discreteGrid's
dimensions.  A file still marked as open by a (crashed) live writer is opened
in SWMR read mode.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from .columns import poses_from_columns
from .grid import GridSnapshot
from .layout import (
    CHANNELS,
    COVERAGE_STATUS_PATH,
    CYCLE_MAPPING_ID,
    GRID_MAPPING_ID,
    PRIVATE,
    PRIVATE_CHANNELS,
    PRIVATE_CYCLES,
    PRIVATE_GRID,
    PROPERTIES_PATH,
    SETUP_PATH,
)
from .validate import NdeError


@dataclass
class NdeSession:
    """What :func:`read_nde` found."""

    setup: dict[str, Any]
    properties: dict[str, Any]
    config: dict[str, Any]
    poses: list[dict[str, Any]]
    grid: GridSnapshot
    record: dict[str, Any] | None

    def grid_payload(self) -> dict[str, Any]:
        """The grid as ``CoverageMap.grid_payload(with_counts=True)`` gives it (for ``cpe plot``)."""
        from ...coverage.record import encode_grid

        g = self.grid
        return encode_grid(
            g.counts,
            origin_axial_mm=g.origin_col * g.axial_cell_mm,
            axial_cell_mm=g.axial_cell_mm,
            arc_cell_mm=g.arc_cell_mm,
            circumference_mm=g.arc_cell_mm * g.counts.shape[0],
            with_counts=True,
        )


def open_nde(path: str | Path):
    """``h5py.File`` for reading; SWMR read mode for a file a crashed live writer left open.

    Raises:
        NdeError: not readable as HDF5.
    """
    try:
        import h5py
    except ImportError as exc:
        raise NdeError("reading .nde files needs h5py: install CPE's nde extra (pip install -e '.[nde]' in a clone)") from exc
    try:
        return h5py.File(path, "r")
    except FileNotFoundError:
        raise
    except OSError as first:
        try:
            return h5py.File(path, "r", swmr=True, libver="latest")
        except OSError:
            raise NdeError(f"{path}: not a readable HDF5 file: {first}") from first


def _json(f: Any, path: str) -> Any:
    ds = f[path]
    raw = ds[()]
    if isinstance(raw, np.ndarray):
        raw = raw.tobytes()
    if isinstance(raw, bytes):
        raw = raw.rstrip(b"\x00").decode("utf-8")
    return json.loads(raw)


def read_nde(path: str | Path) -> NdeSession:
    """Read a CPE .nde file.

    Raises:
        NdeError: not an .nde file in CPE's layout (the message says what is missing).
        FileNotFoundError: no such file.
    """
    with open_nde(path) as f:
        try:
            setup = _json(f, SETUP_PATH)
            props = _json(f, PROPERTIES_PATH)
            config = _json(f, f"{PRIVATE}/Config")
            record = _json(f, f"{PRIVATE}/Coverage")
            flag_rows = _json(f, f"{PRIVATE}/FlagSets")
        except KeyError as exc:
            raise NdeError(f"{path}: not an .nde file written by CPE ({exc})") from exc
        except ValueError as exc:
            raise NdeError(f"{path}: a JSON dataset does not parse: {exc}") from exc
        mappings = {m["id"]: m for m in setup.get("dataMappings", [])}
        n = 0
        cyc = mappings.get(CYCLE_MAPPING_ID, {}).get("allCycle")
        if cyc:
            n = int(cyc["datasets"][0]["dimensions"][0]["quantity"])
        cols: dict[str, np.ndarray] = {}
        for ch in CHANNELS:
            cols[ch.key] = f[ch.path][:n]
        for name, (col, _) in PRIVATE_CHANNELS.items():
            cols[col] = f[f"{PRIVATE_CYCLES}/{name}"][:n]
        u, v = mappings[GRID_MAPPING_ID]["discreteGrid"]["dimensions"]
        counts = f[f"{PRIVATE_GRID}/PassCount"][: u["quantity"], : v["quantity"]].T
        status = f[COVERAGE_STATUS_PATH][: u["quantity"], : v["quantity"]].T
    radius_m = float(setup["specimens"][0]["pipeGeometry"]["outerRadius"])
    upstream = (config.get("display") or {}).get("clock_view") == "upstream"
    poses = poses_from_columns(cols, flag_rows, radius_m, upstream)
    cell = u["resolution"] * 1e3
    counts = np.where(status > 0, np.maximum(counts, 1), 0).astype(np.uint8)
    grid = GridSnapshot(np.ascontiguousarray(counts), round(u["offset"] * 1e3 / cell), cell, v["resolution"] * 1e3, record)
    return NdeSession(setup, props, config, poses, grid, record)
