"""Writing an .nde file in CPE's layout (h5py): cycles appended as they come, the grid, the JSON.

HDF5 tree (``h5ls -r``; ``docs/nde.md`` has the meaning of each)::

    /Properties                                 JSON (string)
    /Public/Setup                               JSON (string)
    /Public/DataMappings/1/Datasets/0-Encoder   int32 (N,)  axial position, steps (1 um)
    /Public/DataMappings/1/Datasets/1-Encoder   int32 (N,)  clock position, steps (1e-4 deg)
    /Public/DataMappings/1/Datasets/2-Omega ... 10-HostTime  CPE's values per cycle
    /Public/Groups/0/Datasets/0-CScanStatus     uint8 (U, V) 1 where the footprint swept
    /Private/CPE/Cycles/{Axial,Sequence,State,Flags}     per cycle
    /Private/CPE/Grid/{PassCount,Gaps}          (U, V) tracks per cell, gap number per cell
    /Private/CPE/{Config,Coverage,FlagSets}     UTF-8 JSON as uint8 arrays

Two modes.  The batch export (``live=False``) writes the Setup when it closes.
The live writer (``live=True``) opens the file in HDF5's single-writer /
multiple-reader (SWMR) mode: every object exists from the start, datasets
only grow, :meth:`NdeWriter.flush` rewrites the Setup in place (a string of
:data:`.layout.SETUP_CAPACITY` bytes) and flushes, and the file on disk is
consistent at any instant -- a killed writer leaves the state of its last
flush.  Such a file is marked as still open for writing: h5py reads it with
``h5py.File(path, "r", swmr=True)`` (:func:`.read.open_nde` does), other tools
after ``h5clear -s FILE``.  :meth:`NdeWriter.close` leaves SWMR mode and
rewrites the Setup at its exact length, so a closed file is an ordinary one.
"""

from __future__ import annotations

import json
import logging
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from ... import __version__
from .columns import FlagTable, pose_columns
from .grid import GridSnapshot
from .layout import (
    CHANNELS,
    COVERAGE_STATUS_PATH,
    NO_POSITION,
    PRIVATE,
    PRIVATE_CHANNELS,
    PRIVATE_CYCLES,
    PRIVATE_GRID,
    PROPERTIES_PATH,
    QUALITY_CODES,
    SETUP_CAPACITY,
    SETUP_PATH,
    SessionInfo,
    now_rfc3339,
    properties,
    setup,
)
from .validate import NdeError, Validators, load_validators

log = logging.getLogger(__name__)

#: Wall thickness written when ``pipe.wall_mm`` is not configured (the format requires one).
NOMINAL_WALL_MM = 10.0
#: HDF5 library versions of the files: 1.10 format, readable by HDF5 1.10 tools and later.
LIBVER = ("v110", "v110")
CYCLE_CHUNK = 8192
GRID_CHUNK_COLS = 64
#: Private columns of :data:`.layout.PRIVATE_CHANNELS` and where they go.
_PRIVATE_PATHS = {col: f"{PRIVATE_CYCLES}/{name}" for name, (col, _) in PRIVATE_CHANNELS.items()}


def _h5py():
    try:
        import h5py
    except ImportError as exc:
        raise NdeError("writing .nde files needs h5py: install CPE's nde extra (pip install -e '.[nde]' in a clone)") from exc
    return h5py


def session_info(config: Any) -> tuple[SessionInfo, bool]:
    """The Setup's session facts from a configuration, and whether the wall is the placeholder."""
    wall = config["pipe"].get("wall_mm")
    placeholder = wall is None
    pipe = dict(config["pipe"], wall_mm=NOMINAL_WALL_MM if placeholder else wall)
    view = {"pipe": pipe, "nde": config["nde"], "estimator": config["estimator"], "probe": config["probe"]}
    return SessionInfo.from_config(view, __version__), placeholder


def _append(ds: Any, n0: int, values: np.ndarray) -> None:
    """Grow a 1-D dataset to ``n0 + len(values)`` and write them at ``n0``: h5py's low-level
    calls, 3.4x cheaper than ``resize`` + slice assignment (0.7 vs 2.4 ms for 15 datasets)."""
    h5s = _h5py().h5s
    arr = np.ascontiguousarray(values, dtype=ds.dtype)
    n = arr.shape[0]
    ds.id.set_extent((n0 + n,))
    fspace = ds.id.get_space()
    fspace.select_hyperslab((n0,), (n,))
    ds.id.write(h5s.create_simple((n,)), fspace, arr, mtype=ds.id.get_type())


def _json_bytes(obj: Any) -> np.ndarray:
    return np.frombuffer(json.dumps(obj, separators=(",", ":")).encode("utf-8"), dtype=np.uint8)


class NdeWriter:
    """One .nde file being written: :meth:`append` poses, :meth:`set_grid`, :meth:`close`.

    Args:
        path: the file (overwritten).
        config: the session's configuration (pipe, probe, estimator, coverage, nde, display).
        live: SWMR mode with :meth:`flush` (see the module's docstring).
        validators: the schema validators (loaded when None).

    Raises:
        NdeError: the file cannot be created.
    """

    def __init__(self, path: str | Path, config: Any, *, live: bool = False, validators: Validators | None = None):
        h5py = _h5py()
        self.path = Path(path)
        self.live = live
        self.info, self.wall_placeholder = session_info(config)
        self.validators = validators or load_validators()
        self.flags = FlagTable()
        self.n_cycles = 0
        self.observed_max: dict[str, float] = {}
        cov = config["coverage"]
        self.grid = GridSnapshot.empty(float(cov["cell_mm"]), self.info.od_mm)
        self.extra_groups: list[dict[str, Any]] = []
        self._flag_rows_written = 0
        self._gaps_key: tuple[Any, ...] | None = None
        self._gaps_uv = np.zeros((1, 1), dtype=np.uint16)
        self._closed = False
        props = properties(self.info, now_rfc3339())
        if self.wall_placeholder:
            props["file"]["notice"] = f"pipe wall thickness not configured (pipe.wall_mm): {NOMINAL_WALL_MM:g} mm written"
        self.validators.properties(props)
        try:
            self.f = h5py.File(self.path, "w", libver=LIBVER)
        except OSError as exc:
            raise NdeError(f"cannot create {self.path}: {exc}") from exc
        try:
            self._create(h5py, props, config)
        except BaseException:
            self.f.close()
            raise

    # ------------------------------------------------------------------ layout
    def _create(self, h5py: Any, props: dict[str, Any], config: Any) -> None:
        f = self.f
        text = json.dumps(props, indent=2)
        f.create_dataset(PROPERTIES_PATH, data=text, dtype=h5py.string_dtype("utf-8", len(text.encode())))
        for ch in CHANNELS:
            dtype: Any = np.dtype(ch.dtype)
            if ch.key == "quality":
                dtype = h5py.enum_dtype(dict(QUALITY_CODES), basetype="u1")
            fill = NO_POSITION if ch.encoder else None
            ds = f.create_dataset(ch.path, shape=(0,), maxshape=(None,), chunks=(CYCLE_CHUNK,), dtype=dtype,
                                  fillvalue=fill)
            ds.attrs["unit"] = ch.unit
        for col, path in _PRIVATE_PATHS.items():
            dtype = dict(PRIVATE_CHANNELS.values())[col]
            f.create_dataset(path, shape=(0,), maxshape=(None,), chunks=(CYCLE_CHUNK,), dtype=dtype)
        n_rows = self.grid.counts.shape[0]
        for path, dtype in ((COVERAGE_STATUS_PATH, "u1"), (f"{PRIVATE_GRID}/PassCount", "u1"),
                            (f"{PRIVATE_GRID}/Gaps", "<u2")):
            f.create_dataset(path, shape=(1, n_rows), maxshape=(None, n_rows), chunks=(GRID_CHUNK_COLS, n_rows),
                             dtype=dtype)
        for name in ("Config", "Coverage", "FlagSets"):
            f.create_dataset(f"{PRIVATE}/{name}", shape=(0,), maxshape=(None,), chunks=(4096,), dtype="u1")
        self._write_json("Config", config.to_dict() if hasattr(config, "to_dict") else config)
        self._write_json("Coverage", None)
        self._write_flag_rows()
        if self.live:
            f.create_dataset(SETUP_PATH, shape=(), dtype=h5py.string_dtype("utf-8", SETUP_CAPACITY))
            self._write_setup()
            f.swmr_mode = True
            f.flush()

    def _write_json(self, name: str, obj: Any) -> None:
        ds = self.f[f"{PRIVATE}/{name}"]
        data = _json_bytes(obj)
        ds.resize((data.size,))
        ds[:] = data

    def _write_flag_rows(self) -> None:
        if len(self.flags.rows) != self._flag_rows_written:
            self._write_json("FlagSets", self.flags.rows)
            self._flag_rows_written = len(self.flags.rows)

    def setup_doc(self) -> dict[str, Any]:
        """The Setup that describes what has been written so far."""
        return setup(self.info, self.grid.padded().info, self.n_cycles, self.observed_max, self.extra_groups)

    def _write_setup(self) -> None:
        doc = self.setup_doc()
        self.validators.setup(doc)
        raw = json.dumps(doc, indent=2).encode("utf-8")
        if len(raw) > SETUP_CAPACITY:
            raise NdeError(f"the Setup ({len(raw)} bytes) exceeds the live file's capacity ({SETUP_CAPACITY})")
        self.f[SETUP_PATH][()] = raw

    # ------------------------------------------------------------------ data
    def append(self, poses: Sequence[dict[str, Any]]) -> None:
        """Add pose records as acquisition cycles (in time order)."""
        if not poses:
            return
        cols = pose_columns(poses, self.flags)
        n0, n1 = self.n_cycles, self.n_cycles + len(poses)
        for ch in CHANNELS:
            _append(self.f[ch.path], n0, cols[ch.key])
        for col, path in _PRIVATE_PATHS.items():
            _append(self.f[path], n0, cols[col])
        for key in ("omega_std_deg", "alpha_std_deg", "t_s"):
            v = cols[key]
            v = v[np.isfinite(v)]
            if v.size:
                self.observed_max[key] = max(self.observed_max.get(key, 0.0), float(v.max()))
        self.observed_max["track"] = max(self.observed_max.get("track", 0.0), float(cols["track"].max()))
        self.n_cycles = n1
        self._write_flag_rows()

    def set_grid(self, snapshot: GridSnapshot) -> None:
        """Replace the coverage grid (and the coverage record) with a newer snapshot.

        Raises:
            NdeError: the snapshot's circumference in rows differs from the file's.
        """
        snap = snapshot.padded()
        n_rows = snap.counts.shape[0]
        if n_rows != self.grid.counts.shape[0]:
            raise NdeError(f"the grid has {n_rows} arc rows, the file was made for {self.grid.counts.shape[0]} "
                           "(pipe.od_mm or coverage.cell_mm changed during the session)")
        counts_uv = np.ascontiguousarray(snap.counts.T)
        gaps = (snap.record or {}).get("gaps")
        key = (snap.origin_col, snap.counts.shape, repr(gaps))
        if key != self._gaps_key:  # the same gaps (boxes and areas) on the same grid: the same cells
            self._gaps_uv = np.ascontiguousarray(snap.gap_cells().T)
            self._gaps_key = key
        layers = (
            (COVERAGE_STATUS_PATH, (counts_uv > 0).astype(np.uint8)),
            (f"{PRIVATE_GRID}/PassCount", counts_uv),
            (f"{PRIVATE_GRID}/Gaps", self._gaps_uv),
        )
        for path, arr in layers:
            ds = self.f[path]
            ds.resize(arr.shape)
            ds[...] = arr
        self.grid = snap
        self._write_json("Coverage", snap.record)

    def flush(self) -> None:
        """Live mode: the Setup brought up to date and everything on disk (a crash now loses nothing)."""
        if self.live:
            self.f.flush()  # the data first: a Setup must never announce cycles not yet on disk
            self._write_setup()
        self.f.flush()

    def close(self) -> None:
        """Write the final Setup and close the file (an ordinary HDF5 file afterwards)."""
        if self._closed:
            return
        self._closed = True
        h5py = _h5py()
        try:
            if not self.live:
                doc = self.setup_doc()
                self.validators.setup(doc)
                text = json.dumps(doc, indent=2)
                self.f.create_dataset(SETUP_PATH, data=text, dtype=h5py.string_dtype("utf-8", len(text.encode())))
                self.f.close()
                return
            self.flush()
            self.f.close()
            # out of SWMR mode: the Setup at its exact length, as the format's sample writes it
            with h5py.File(self.path, "r+") as f:
                doc = self.setup_doc()
                text = json.dumps(doc, indent=2)
                del f[SETUP_PATH]
                f.create_dataset(SETUP_PATH, data=text, dtype=h5py.string_dtype("utf-8", len(text.encode())))
        except OSError as exc:
            raise NdeError(f"cannot finish {self.path}: {exc}") from exc
        finally:
            if self.f.id.valid:
                self.f.close()


def write_nde(
    path: str | Path,
    poses: Sequence[dict[str, Any]],
    config: Any,
    grid: GridSnapshot | None = None,
    validators: Validators | None = None,
) -> NdeWriter:
    """Write a whole session (pose records in time order, and its coverage grid) to ``path``.

    Returns the closed writer (its ``n_cycles``, ``grid``, ``wall_placeholder``, ``setup_doc()``).
    """
    w = NdeWriter(path, config, validators=validators)
    try:
        w.append(poses)
        if grid is not None:
            w.set_grid(grid)
    except BaseException:
        w.f.close()
        raise
    w.close()
    return w
