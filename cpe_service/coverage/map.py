"""CoverageMap: what the array has scanned, fed pose by pose, in real time.

``CoverageMap(config).update(poses, events) -> list[coverage events]``;
``.record()`` gives the coverage record of CONVENTIONS, ``.grid_payload()``
the whole grid for C-scan tools (see :mod:`cpe_service.coverage.record`).

When the array paints
---------------------
A pose paints (sweeps the footprint from the previous pose) when all hold:

* the probe is on the pipe: the pose's ``on_pipe`` (when absent, the last
  ``placed``/``lifted`` event; on the pipe by default);
* it is scanning: once the stream has sent any ``scan_start``/``scan_stop``
  event, between a ``scan_start`` and the next ``scan_stop``; a stream that
  never sends scan events is scanning whenever the probe is on the pipe.
  When the first scan event is a ``scan_start``, whatever was painted before
  it (handling the probe before pressing the button) is discarded; when it
  is a ``scan_stop`` (a recording begun mid-scan) it is kept;
* the pose is usable: ``quality`` is not ``lost`` and ``axial_mm``,
  ``omega_deg`` are numbers.  Without an encoder (``axial_mm`` null) nothing
  can be painted; the record says so once in its warnings.

A step between two poses that moves mostly across the scan direction (more
than 60 deg off body x: sliding the probe along its array to the next track
before pressing ``index``) is still swept, but it paints next to nothing and
is left out of the track's extents, bands and drift.

Consecutive usable poses are joined unless they are more than
:data:`MAX_STEP_MM` apart on the chart or :data:`MAX_STEP_S` apart in time (a
jump, not motion): the sweep breaks there but the track goes on.

Tracks
------
A track ends at ``scan_stop``, ``index``, ``lifted`` (or a pose off the
pipe), and at :meth:`CoverageMap.new_track`; the next painting pose begins a
new one, so a track begins at ``scan_start``, at ``index`` and at a place
after a lift.  A track is numbered (1, 2, ...) and announced
(``track_started``) when it first covers a cell, so a button pressed twice or
a probe set down without moving makes no empty track.  The ``contact`` event
is not used: the estimator turns contact changes into ``placed``/``lifted``.

Coverage events (dicts ``{"t_s", "event", ...}``)
-------------------------------------------------
* ``track_started``: ``track``, ``axial_mm``, ``omega_deg``, ``clock``.
* ``track_ended``: ``track`` and the track's record fields.
* ``overlap_warning``: ``track``, ``prev_track``, ``overlap_mm``, ``message``;
  once per track, as soon as the overlap with the previous track over at
  least 100 mm of common range falls below ``coverage.min_overlap_mm``
  (checked live every 0.5 s of device time, and when the track ends).
* ``drift_warning``: ``track``, ``drift_deg_per_m``, ``message``; once per
  track, when the drift of at least 200 mm of track exceeds
  ``coverage.max_drift_deg_per_m`` in magnitude.
* ``gap_found``: the gap's record fields; when a track ends, for each gap
  inside the bounding box of what was scanned that was not reported before.

Region of interest
------------------
``coverage.roi`` when configured (cells whose centres lie inside it);
otherwise the bounding box of the covered cells: their axial range, less
the ragged ends (end columns holding less than half the median column's
covered cells: a track that overshot by a few mm), and the shortest arc
(clockwise, possibly across 12:00) holding every covered row of it, the whole
circumference when every row has something.  In that automatic
box the uncovered cells beyond the outermost covered cell of their axial
column (above the top track, below the bottom one: the ragged outline of a
drifting outer track) are outside what was scanned and never a gap, nor is
an uncovered region lying within the first or last axial cell (a track that
stopped a few mm short); with a configured ROI every uncovered region inside
it is a gap.
Gap events (``gap_found``) always use the automatic box, so the part of a
configured ROI not yet scanned is not announced as it grows.
"""

from __future__ import annotations

import logging
import math
from typing import Any

import numpy as np

from ..contact.geometry import clock_string, wrap_omega_deg
from .gaps import find_gaps
from .grid import SurfaceGrid, footprint_ends, sweep_cells
from .record import drift_warning, encode_grid, gap_record, overlap_warning
from .tracks import MIN_OVERLAP_RANGE_MM, Band, Track

log = logging.getLogger(__name__)

#: Largest chart distance (mm) between two poses that is still swept.
MAX_STEP_MM = 300.0
#: Largest time (s) between two poses that is still swept.
MAX_STEP_S = 1.0
#: Device time (s) between live overlap / drift checks of the open track.
LIVE_CHECK_S = 0.5
#: Gaps listed in a record at most (largest first; a warning counts the rest).
MAX_GAPS = 50

_NO_ENCODER = "no encoder: axial_mm is null, nothing painted"


def _r(x: float | None, nd: int) -> float | None:
    return None if x is None or not math.isfinite(x) else round(float(x), nd) + 0.0


def _num(v: Any) -> float:
    return float(v) if isinstance(v, (int, float)) and not isinstance(v, bool) else math.nan


class CoverageMap:
    """The coverage of the unrolled pipe, its tracks and gaps.

    Args:
        config: a :class:`cpe_service.config.Config` (or anything indexable the
            same way): ``probe.footprint_width_mm``, ``probe.footprint_offset_mm``,
            ``pipe.od_mm``, ``coverage.*``, ``display.clock_view``.

    Attributes:
        changed: True when the coverage (cells, tracks, gaps) changed since the
            last :meth:`record`; ``record()`` clears it.
    """

    def __init__(self, config: Any) -> None:
        probe, pipe, cov = config["probe"], config["pipe"], config["coverage"]
        self.footprint_width_mm = float(probe["footprint_width_mm"])
        off = probe.get("footprint_offset_mm") or [0.0, 0.0]
        self.footprint_offset_mm = (float(off[0]), float(off[1]))
        self.od_mm = float(pipe["od_mm"])
        self.circumference_mm = math.pi * self.od_mm
        self.cell_mm = float(cov["cell_mm"])
        self.min_overlap_mm = float(cov["min_overlap_mm"])
        self.max_drift_deg_per_m = float(cov["max_drift_deg_per_m"])
        self.roi_config: dict[str, float] | None = dict(cov["roi"]) if cov.get("roi") else None
        self.upstream = config["display"]["clock_view"] == "upstream"
        self.reset()

    # ------------------------------------------------------------------ state
    def reset(self) -> None:
        """Forget everything: an empty grid, no tracks."""
        self.grid = SurfaceGrid(self.cell_mm, self.circumference_mm)
        self._tracks: list[Track] = []  # numbered tracks, in order
        self._open: Track | None = None
        self._uid = 0
        self._explicit = False  # a scan_start/scan_stop has been seen
        self._scan_on = False
        self._on_pipe = True  # from placed/lifted, for poses without on_pipe
        self._pose_on: bool | None = None  # on_pipe of the last pose
        self._last: tuple[float, float, float, float] | None = None  # (t, u, v unwrapped, alpha) to sweep from
        self._v_prev: float | None = None  # last unwrapped arc of the open track
        self._no_encoder = False
        self._t_last: float | None = None
        self._reported: list[tuple[int, int, int, int]] = []  # gap boxes (c0, c1, r0, r1) already announced
        self._next_check = -math.inf
        self._last_pose: dict[str, Any] | None = None
        self.changed = True

    @property
    def tracks(self) -> list[Track]:
        """Numbered tracks so far (the last may still be open)."""
        return list(self._tracks)

    @property
    def last_pose(self) -> dict[str, Any] | None:
        """The latest pose fed in (any state)."""
        return self._last_pose

    def _scanning(self) -> bool:
        return self._scan_on if self._explicit else True

    # ------------------------------------------------------------------ feeding
    def update(self, poses: list[dict[str, Any]], events: list[dict[str, Any]]) -> list[dict[str, Any]]:
        """Feed poses and the events of the same interval (each with ``t_s``).

        Events apply before the poses at or after their time.  Returns the
        coverage events this caused, in time order.
        """
        out: list[dict[str, Any]] = []
        if poses:
            self._last_pose = poses[-1]
        evs = sorted((e for e in events if e.get("event")), key=lambda e: _num(e.get("t_s")))
        n = len(poses)
        t = np.array([_num(p.get("t_s")) for p in poses], dtype=float)
        cut = np.searchsorted(t, [_num(e.get("t_s")) for e in evs], side="left") if evs else []
        start = 0
        for e, i in zip(evs, cut):
            i = max(int(i), start)
            if i > start:
                self._feed(poses[start:i], t[start:i], out)
                start = i
            self._event(e, out)
        if start < n:
            self._feed(poses[start:], t[start:], out)
        return out

    def new_track(self) -> list[dict[str, Any]]:
        """End the current track (a control command); the next painting pose starts a new one.

        Returns the coverage events of ending it."""
        out: list[dict[str, Any]] = []
        self._end(out)
        return out

    def _event(self, e: dict[str, Any], out: list[dict[str, Any]]) -> None:
        name = e["event"]
        if name == "scan_start":
            if not self._explicit and self._tracks:
                self._discard_implicit()
            self._explicit = True
            if not self._scan_on:
                self._scan_on = True
                self._end(out)
        elif name == "scan_stop":
            self._explicit = True
            self._scan_on = False
            self._end(out)
        elif name == "index":
            self._end(out)
        elif name == "lifted":
            self._on_pipe = False
            self._end(out)
        elif name == "placed":
            # a placement begins a new track, unless the back-fill of this placement (poses on
            # the pipe from the contact to the acquisition, before this event) has begun it
            if not self._on_pipe and self._pose_on is not True:
                self._end(out)
            self._on_pipe = True

    def _discard_implicit(self) -> None:
        """The stream has scan buttons after all: what was painted before its first scan_start was no scan."""
        log.info("coverage: first scan_start; %d track(s) painted before it discarded", len(self._tracks))
        self.grid.clear()
        self._tracks.clear()
        self._open = None
        self._last = None
        self._v_prev = None
        self._reported.clear()
        self.changed = True

    def _feed(self, poses: list[dict[str, Any]], t: np.ndarray, out: list[dict[str, Any]]) -> None:
        on = np.array(
            [self._on_pipe if p.get("on_pipe") is None else bool(p.get("on_pipe")) for p in poses], dtype=bool
        )
        self._t_last = float(t[-1])
        # runs of constant on_pipe: leaving the pipe ends the track
        edges = np.flatnonzero(np.diff(on.astype(np.int8))) + 1
        bounds = [0, *edges.tolist(), len(poses)]
        for a, b in zip(bounds[:-1], bounds[1:]):
            if not on[a]:
                if self._pose_on is not False:
                    self._end(out)
                self._pose_on = False
                continue
            self._pose_on = True
            if self._scanning():
                self._paint_run(poses[a:b], t[a:b], out)

    def _paint_run(self, poses: list[dict[str, Any]], t: np.ndarray, out: list[dict[str, Any]]) -> None:
        u = np.array([_num(p.get("axial_mm")) for p in poses], dtype=float)
        w = np.array([_num(p.get("omega_deg")) for p in poses], dtype=float)
        al = np.array([_num(p.get("alpha_deg")) for p in poses], dtype=float)
        lost = np.array([p.get("quality") == "lost" for p in poses], dtype=bool)
        if not self._no_encoder and np.isnan(u).any():
            self._no_encoder = True
            log.warning("coverage: %s", _NO_ENCODER)
        valid = ~lost & np.isfinite(u) & np.isfinite(w) & np.isfinite(al) & np.isfinite(t)
        if not valid.any():
            self._last = None
            return
        if self._open is None:
            self._uid += 1
            self._open = Track(
                uid=self._uid,
                t_start_s=float(t[valid][0]),
                axial_band=Band(self.grid.axial_cell_mm),
                arc_band=Band(self.grid.arc_cell_mm, period=self.grid.n_rows),
            )
        tr = self._open
        idx = np.flatnonzero(valid)
        tv, uv, av = t[idx], u[idx], al[idx]
        circ = self.circumference_mm
        v_raw = np.mod(w[idx], 360.0) * circ / 360.0
        # unwrap the arc along the track: steps of less than half a turn
        prev = self._v_prev if self._v_prev is not None else v_raw[0]
        steps = np.diff(np.concatenate([[prev], v_raw]))
        steps = np.mod(steps + 0.5 * circ, circ) - 0.5 * circ
        vv = prev + np.cumsum(steps)
        self._v_prev = float(vv[-1])
        # sweeps between consecutive usable poses (and from the last pose of the previous call)
        linked = np.diff(idx) == 1
        if self._last is not None and idx[0] == 0:
            tv = np.concatenate([[self._last[0]], tv])
            uv = np.concatenate([[self._last[1]], uv])
            vv = np.concatenate([[self._last[2]], vv])
            av = np.concatenate([[self._last[3]], av])
            linked = np.concatenate([[True], linked])
        linked &= (
            (np.abs(np.diff(uv)) <= MAX_STEP_MM) & (np.abs(np.diff(vv)) <= MAX_STEP_MM) & (np.diff(tv) <= MAX_STEP_S)
        )
        self._last = (float(tv[-1]), float(uv[-1]), float(vv[-1]), float(av[-1])) if valid[-1] else None
        tr.t_end_s = float(tv[-1])
        if not linked.any():
            return
        left, right = footprint_ends(uv, vv, av, self.footprint_width_mm, self.footprint_offset_mm)
        j = np.flatnonzero(linked)  # sweep from j to j + 1
        ends = np.stack([left[j], right[j], left[j + 1], right[j + 1]], axis=1)
        # a scanning step moves mostly along the scan direction (within 60 deg of body x);
        # sliding along the array (to the next track) paints ~nothing and is no part of the track's shape
        du, dv = uv[j + 1] - uv[j], vv[j + 1] - vv[j]
        a_rad = np.radians(av[j])
        advance = np.abs(du * np.cos(a_rad) - dv * np.sin(a_rad))
        scan_step = (advance >= 0.5 * np.hypot(du, dv)) & (advance > 1e-3)  # standing still is no scan step
        if scan_step.any():
            k = j[scan_step]
            tr.add_steps(uv[k], vv[k], uv[k + 1], vv[k + 1])
            tr.add_sweeps(ends[scan_step])
        cols, rows, sweep = sweep_cells(
            ends[:, 0], ends[:, 1], ends[:, 2], ends[:, 3], self.grid.axial_cell_mm, self.grid.arc_cell_mm
        )
        if cols.size == 0:
            return
        if not tr.painted:
            tr.index = len(self._tracks) + 1
            self._tracks.append(tr)
            k = int(j[sweep[0]]) + 1
            wk = float(wrap_omega_deg(vv[k] * 360.0 / circ))
            out.append(
                {
                    "t_s": float(tv[k]),
                    "event": "track_started",
                    "track": tr.index,
                    "axial_mm": _r(uv[k], 1),
                    "omega_deg": _r(wk, 2),
                    "clock": clock_string(wk, self.upstream),
                }
            )
        tr.cells += self.grid.paint(cols, rows, tr.uid)
        self.changed = True
        if tv[-1] >= self._next_check:
            self._next_check = float(tv[-1]) + LIVE_CHECK_S
            self._check_track(tr, float(tv[-1]), out, final=False)

    # ------------------------------------------------------------------ tracks
    def _prev_of(self, tr: Track) -> Track | None:
        return self._tracks[tr.index - 2] if tr.index and tr.index >= 2 else None

    def _check_track(self, tr: Track, t_s: float, out: list[dict[str, Any]], final: bool) -> None:
        prev = self._prev_of(tr)
        if prev is not None:
            ov, common_mm = tr.overlap_with(prev, self.circumference_mm)
            if ov is not None and (final or common_mm >= MIN_OVERLAP_RANGE_MM):
                tr.overlap_prev_mm = ov
                if ov < self.min_overlap_mm and not tr.overlap_warned:
                    tr.overlap_warned = True
                    out.append(
                        {
                            "t_s": t_s,
                            "event": "overlap_warning",
                            "track": tr.index,
                            "prev_track": prev.index,
                            "overlap_mm": _r(ov, 1),
                            "message": overlap_warning(ov, prev.index, tr.index),
                        }
                    )
        drift = tr.drift_deg_per_m(self.circumference_mm)
        if drift is not None and abs(drift) > self.max_drift_deg_per_m and not tr.drift_warned:
            tr.drift_warned = True
            out.append(
                {
                    "t_s": t_s,
                    "event": "drift_warning",
                    "track": tr.index,
                    "drift_deg_per_m": _r(drift, 2),
                    "message": drift_warning(drift, tr.index),
                }
            )

    def _end(self, out: list[dict[str, Any]]) -> None:
        tr, self._open = self._open, None
        self._last = None
        self._v_prev = None
        self._next_check = -math.inf
        if tr is None or not tr.painted:
            return
        tr.open = False
        t_s = tr.t_end_s if tr.t_end_s is not None else (self._t_last or 0.0)
        self._check_track(tr, t_s, out, final=True)
        prev = self._prev_of(tr)
        if prev is not None:
            prev.release_bands()  # its overlap with this track is final: no later track measures against it
        out.append({"t_s": t_s, "event": "track_ended", **self._track_record(tr)})
        self.changed = True
        self._announce_gaps(t_s, out)

    def _track_record(self, tr: Track) -> dict[str, Any]:
        if tr.open:
            prev = self._prev_of(tr)
            if prev is not None:
                ov, _ = tr.overlap_with(prev, self.circumference_mm)
                tr.overlap_prev_mm = ov
        circ = self.circumference_mm
        a0, a1 = tr.f_arc
        if not (math.isfinite(a0) and math.isfinite(a1)):
            w0 = w1 = math.nan  # no forward sweep yet (only sideways steps): no clock range (null)
        elif a1 - a0 >= circ:
            w0, w1 = 0.0, 360.0
        else:
            w0 = float(wrap_omega_deg(a0 * 360.0 / circ))
            w1 = float(wrap_omega_deg(a1 * 360.0 / circ))
        return {
            "index": tr.index,
            "axial_min_mm": _r(tr.f_axial[0], 1),
            "axial_max_mm": _r(tr.f_axial[1], 1),
            "omega_min_deg": _r(w0, 2),
            "omega_max_deg": _r(w1, 2),
            "drift_deg_per_m": _r(tr.drift_deg_per_m(circ), 2),
            "overlap_prev_mm": _r(tr.overlap_prev_mm, 1),
            "t_start_s": _r(tr.t_start_s, 3),
            "t_end_s": _r(tr.t_end_s, 3),
            "direction": "circumferential" if tr.circumferential else "axial",
            "open": tr.open,
        }

    # ------------------------------------------------------------------ regions
    def _auto_window(self) -> tuple[int, int, int, int, bool] | None:
        """(c0, c1, r0, n_rows_window, wraps) of the bounding box of covered cells."""
        cols = self.grid.painted_cols()
        if cols is None:
            return None
        c0, c1 = cols
        counts = self.grid.counts(c0, c1)
        # trim the ragged axial ends: columns holding less than half the typical column's coverage
        per_col = np.count_nonzero(counts, axis=0)
        keep = np.flatnonzero(per_col >= 0.5 * np.median(per_col[per_col > 0]))
        c0, c1 = c0 + int(keep[0]), c0 + int(keep[-1]) + 1
        rows_any = counts[:, keep[0] : keep[-1] + 1].any(axis=1)
        n = self.grid.n_rows
        if rows_any.all():
            return c0, c1, 0, n, True
        occ = np.flatnonzero(rows_any)
        nxt = np.roll(occ, -1)
        step = np.mod(nxt - occ, n)
        step[step == 0] = n
        i = int(np.argmax(step))
        r0 = int(nxt[i])
        return c0, c1, r0, int(n - step[i] + 1), False

    def _roi_window(self) -> tuple[int, int, int, int, bool] | None:
        roi = self.roi_config
        if roi is None:
            return self._auto_window()
        cell = self.grid.axial_cell_mm
        c0 = math.ceil(roi["axial_min_mm"] / cell - 0.5)
        c1 = math.floor(roi["axial_max_mm"] / cell - 0.5) + 1
        n = self.grid.n_rows
        dpr = 360.0 / n
        w0, w1 = float(roi["omega_min_deg"]), float(roi["omega_max_deg"])
        if w1 - w0 >= 360.0 or (w0 % 360.0 == 0.0 and w1 % 360.0 == 0.0 and w1 != w0):
            return c0, max(c1, c0), 0, n, True
        w0 = float(wrap_omega_deg(w0))
        w1 = float(wrap_omega_deg(w1))
        if w1 <= w0:
            w1 += 360.0
        r0 = math.ceil(w0 / dpr - 0.5)
        r1 = math.floor(w1 / dpr - 0.5) + 1
        return c0, max(c1, c0), r0 % n, max(0, min(r1 - r0, n)), False

    def _window(self, win: tuple[int, int, int, int, bool]) -> np.ndarray:
        c0, c1, r0, nr, _ = win
        counts = self.grid.counts(c0, c1)
        return counts[np.mod(r0 + np.arange(nr), self.grid.n_rows)]

    def _roi_dict(self, win: tuple[int, int, int, int, bool] | None) -> dict[str, float] | None:
        if self.roi_config is not None:
            return {k: _r(v, 3) for k, v in self.roi_config.items()}
        if win is None:
            return None
        c0, c1, r0, nr, wraps = win
        dpr = 360.0 / self.grid.n_rows
        w0 = 0.0 if wraps else float(wrap_omega_deg(r0 * dpr))
        w1 = 360.0 if wraps or (r0 + nr) % self.grid.n_rows == 0 else float(wrap_omega_deg((r0 + nr) * dpr))
        return {
            "axial_min_mm": _r(c0 * self.grid.axial_cell_mm, 1),
            "axial_max_mm": _r(c1 * self.grid.axial_cell_mm, 1),
            "omega_min_deg": _r(w0, 2),
            "omega_max_deg": _r(w1, 2),
        }

    def _gaps(self, win: tuple[int, int, int, int, bool], auto: bool) -> list[tuple[Any, dict[str, Any]]]:
        c0, c1, r0, _, wraps = win
        covered = self._window(win) > 0
        holes = ~covered
        if auto and not wraps:
            # the ragged clock edges of what was scanned are outside it: per axial cell, only
            # uncovered cells with covered cells both above and below them can be a gap
            above = np.cumsum(covered, axis=0)
            holes &= (above > 0) & (above < above[-1])
        result = []
        for g in find_gaps(holes, wraps):
            if auto and (g.col1 <= 1 or g.col0 >= c1 - c0 - 1):
                continue  # a track that stopped a few mm short: the ragged axial end
            rec = gap_record(
                g,
                col_origin=c0,
                row_origin=r0,
                axial_cell_mm=self.grid.axial_cell_mm,
                arc_cell_mm=self.grid.arc_cell_mm,
                n_rows=self.grid.n_rows,
                upstream=self.upstream,
            )
            result.append(((c0 + g.col0, c0 + g.col1, r0 + g.row0, r0 + g.row1), rec))
        return result

    def _announce_gaps(self, t_s: float, out: list[dict[str, Any]]) -> None:
        win = self._auto_window()
        if win is None:
            return
        n = self.grid.n_rows
        for box, rec in self._gaps(win, auto=True):
            if any(_boxes_meet(box, old, n) for old in self._reported):
                continue
            self._reported.append(box)
            out.append({"t_s": t_s, "event": "gap_found", **rec})

    # ------------------------------------------------------------------ output
    def record(self) -> dict[str, Any]:
        """The coverage record of CONVENTIONS (plus ``t_s``, ``covered_area_mm2``); clears :attr:`changed`."""
        self.changed = False
        win = self._roi_window()
        warnings: list[str] = []
        if self._no_encoder:
            warnings.append(_NO_ENCODER)
        covered_fraction = 0.0
        covered_area = 0.0
        gaps: list[dict[str, Any]] = []
        if win is not None and win[1] > win[0] and win[3] > 0:
            window = self._window(win)
            covered = window > 0
            covered_fraction = float(covered.mean())
            covered_area = float(covered.sum()) * self.grid.axial_cell_mm * self.grid.arc_cell_mm
            gaps = [rec for _, rec in self._gaps(win, auto=self.roi_config is None)]
        tracks = [self._track_record(tr) for tr in self._tracks]
        for tr, rec in zip(self._tracks, tracks):
            ov = tr.overlap_prev_mm
            if ov is not None and ov < self.min_overlap_mm:
                warnings.append(overlap_warning(ov, tr.index - 1, tr.index))
            d = tr.drift_deg_per_m(self.circumference_mm)
            if d is not None and abs(d) > self.max_drift_deg_per_m:
                warnings.append(drift_warning(d, tr.index))
        if len(gaps) > MAX_GAPS:
            warnings.append(f"{len(gaps) - MAX_GAPS} smaller gaps not listed")
            gaps = gaps[:MAX_GAPS]
        return {
            "t_s": _r(self._t_last, 3),
            "covered_fraction": round(covered_fraction, 4),
            "covered_area_mm2": round(covered_area),
            "roi": self._roi_dict(win),
            "cell_mm": self.cell_mm,
            "tracks": tracks,
            "gaps": gaps,
            "warnings": warnings,
        }

    def grid_counts(self) -> tuple[np.ndarray, int]:
        """The whole grid (every painted column, and the configured ROI's) as dense
        counts: ``(uint8 (n_rows, n_cols) tracks per cell, first column index)``;
        column ``c`` spans axial ``[c * cell_mm, (c + 1) * cell_mm)``."""
        cols = self.grid.painted_cols()
        win = self._roi_window() if self.roi_config is not None else None
        spans = [s for s in (cols, (win[0], win[1]) if win else None) if s is not None]
        c0 = min(s[0] for s in spans) if spans else 0
        c1 = max(s[1] for s in spans) if spans else 0
        return self.grid.counts(c0, c1), c0

    def grid_payload(self, with_counts: bool = False) -> dict[str, Any]:
        """The whole grid (:meth:`grid_counts`), encoded as
        :mod:`cpe_service.coverage.record` documents; plus ``roi`` and ``t_s``."""
        counts, c0 = self.grid_counts()
        payload = encode_grid(
            counts,
            origin_axial_mm=c0 * self.grid.axial_cell_mm,
            axial_cell_mm=self.grid.axial_cell_mm,
            arc_cell_mm=self.grid.arc_cell_mm,
            circumference_mm=self.circumference_mm,
            with_counts=with_counts,
        )
        payload["roi"] = self._roi_dict(self._roi_window())
        payload["t_s"] = _r(self._t_last, 3)
        return payload


def _boxes_meet(a: tuple[int, int, int, int], b: tuple[int, int, int, int], n_rows: int) -> bool:
    """Two (c0, c1, r0, r1) boxes overlap (rows on a circle of n_rows)."""
    if a[1] <= b[0] or b[1] <= a[0]:
        return False
    la, lb = a[3] - a[2], b[3] - b[2]
    if la >= n_rows or lb >= n_rows:
        return True
    d = (b[2] - a[2]) % n_rows
    return d < la or (n_rows - d) < lb
