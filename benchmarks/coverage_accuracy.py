"""CPE's coverage record against the truth's own coverage, per scanning scenario (issue 12).

Run: ``python benchmarks/coverage_accuracy.py [--seed S] [--scenario NAME ...]``

For each scanning scenario the capture is simulated and each *estimate
source* turns it into a coverage record (one entry of :data:`SOURCES`, name ->
function(capture, config) -> coverage record):

  filter, no back-fill   the map before issue 12: poses painted as published, from the acquisition on
  filter                 poses painted as published (``coverage.smooth_lag_s = 0``), each placement
                         back-filled from the contact (``coverage.backfill``)
  fixed-lag              ``cpe process --coverage`` with the defaults: the live map's fixed-lag smoother
                         (poses painted ``smooth_lag_s`` later, smoothed) and the back-fill
  offline smoother       ``cpe process --smooth --coverage``: the whole session smoothed (RTS), back-filled  The truth's coverage comes from ``sim.coverage_truth`` (the
truth poses and the footprint, rasterised at the same cell size, written
apart from ``cpe_service.coverage``).

Summary columns:

  covered            covered fraction of the source / of the truth; d = difference (goal |d| <= 0.01)
  gaps               gaps the truth has / gaps the source reports
  missed, spurious   truth gaps no source gap overlaps / source gaps overlapping no truth gap
                     (specks of one cell or less excepted)  (goal 0 / 0)
  edge               worst clock-edge error (deg) over the matched gaps (goal <= 1.5)
  area               worst area error (%) over the matched gaps (goal <= 10)
  drift              worst per-track drift error (deg/m)
  overlap            worst per-track overlap error (mm)
  end                worst distance (mm) between where a track touched the pipe and where its
                     painting starts (goal <= 5)

then a row per truth gap (clock edges and area, the source's and the errors)
and a row per track (drift, overlap, painted start against the touch-down).
The comparison functions (:func:`compare`, :func:`coverage_by`) are importable.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

import _common as bc  # noqa: E402

#: Scenarios that scan (tracks in their meta).
SCENARIOS = ("axial-tracks", "top-tracks", "serpentine")
#: Issue 12's goals.
GOALS = {"edge_deg": 1.5, "area_frac": 0.10, "covered_diff": 0.01, "track_end_mm": 5.0}


def _engine_coverage(capture: bytes, config, smooth: str = "lag", **coverage: Any) -> dict[str, Any] | None:
    """``cpe process --coverage`` (``smooth="full"``: ``--smooth``), the ``[coverage]`` keys
    overridden by ``coverage``: the Engine's coverage record after the whole capture."""
    import copy

    from cpe_service.config import Config, config_from_dict
    from cpe_service.engine import Engine

    tree = copy.deepcopy(config.data if isinstance(config, Config) else config)
    tree.setdefault("coverage", {}).update(coverage)
    engine = Engine(config_from_dict(tree), coverage=True, smooth=smooth)
    for i in range(0, len(capture), 1 << 16):
        engine.feed(capture[i : i + (1 << 16)])
    engine.flush()
    return engine.coverage_record()


#: Estimate sources: name -> f(capture, config) -> coverage record (CONVENTIONS "Coverage record").
SOURCES: dict[str, Callable[[bytes, Any], dict[str, Any] | None]] = {
    # the map as before issue 12: the poses as published, nothing before the acquisition
    "filter, no back-fill": lambda c, cfg: _engine_coverage(c, cfg, smooth_lag_s=0.0, backfill=False),
    # the poses as published (smooth_lag_s = 0), each placement back-filled from the contact
    "filter": lambda c, cfg: _engine_coverage(c, cfg, smooth_lag_s=0.0),
    # the live map's default: poses painted coverage.smooth_lag_s later, smoothed (fixed lag)
    "fixed-lag": lambda c, cfg: _engine_coverage(c, cfg),
    # cpe process --smooth: the whole session smoothed (fixed interval), then painted
    "offline smoother": lambda c, cfg: _engine_coverage(c, cfg, smooth="full"),
}


def _arc_overlap_deg(a0: float, a1: float, b0: float, b1: float) -> float:
    """Overlap (deg) of two clockwise clock ranges [a0, a1], [b0, b1] (either may cross 12:00)."""
    def span(x0, x1):
        x0 %= 360.0
        x1 = x1 % 360.0 or 360.0
        return [(x0, x1)] if x1 > x0 else [(x0, 360.0), (0.0, x1)]
    return sum(max(0.0, min(p1, q1) - max(p0, q0)) for p0, p1 in span(a0, a1) for q0, q1 in span(b0, b1))


def _box_overlap(g: dict[str, float], h: dict[str, float]) -> float:
    ax = max(0.0, min(g["axial_max_mm"], h["axial_max_mm"]) - max(g["axial_min_mm"], h["axial_min_mm"]))
    return ax * _arc_overlap_deg(g["omega_min_deg"], g["omega_max_deg"], h["omega_min_deg"], h["omega_max_deg"])


def _edge_err(a: float, b: float) -> float:
    return abs((a - b + 180.0) % 360.0 - 180.0)


@dataclass
class GapMatch:
    """One truth gap and the source gap matched to it (None: missed)."""

    truth: dict[str, float]
    found: dict[str, float] | None
    edge_err_deg: tuple[float, float] = (math.nan, math.nan)  # omega_min, omega_max
    area_err: float = math.nan  # fraction of the truth's area


@dataclass
class TrackMatch:
    """One scripted track: the truth's and the source's drift and overlap, and the painted start."""

    index: int
    truth: dict[str, Any]
    found: dict[str, Any] | None
    touch_down_mm: float  # axial position of M where the track touched the pipe
    painted_from_mm: float  # the source's track end on that side
    direction: int


@dataclass
class Comparison:
    """A coverage record against the truth's coverage."""

    covered: float
    covered_truth: float
    gaps: list[GapMatch]
    spurious: list[dict[str, float]]
    tracks: list[TrackMatch] = field(default_factory=list)

    @property
    def missed(self) -> int:
        return sum(g.found is None for g in self.gaps)

    @property
    def worst_edge_deg(self) -> float:
        e = [x for g in self.gaps if g.found is not None for x in g.edge_err_deg]
        return max(e) if e else math.nan

    @property
    def worst_area(self) -> float:
        e = [abs(g.area_err) for g in self.gaps if g.found is not None]
        return max(e) if e else math.nan

    def _worst(self, f) -> float:
        e = [abs(v) for v in (f(t) for t in self.tracks if t.found is not None) if v is not None and np.isfinite(v)]
        return max(e) if e else math.nan

    @property
    def worst_drift(self) -> float:
        return self._worst(lambda t: t.found["drift_deg_per_m"] - t.truth["drift_deg_per_m"]
                           if t.found.get("drift_deg_per_m") is not None else None)

    @property
    def worst_overlap(self) -> float:
        return self._worst(lambda t: t.found["overlap_prev_mm"] - t.truth["overlap_prev_mm"]
                           if t.found.get("overlap_prev_mm") is not None and t.truth["overlap_prev_mm"] is not None else None)

    @property
    def worst_end_mm(self) -> float:
        return self._worst(lambda t: t.direction * (t.painted_from_mm - t.touch_down_mm))

    def misses(self) -> list[str]:
        """Issue 12's goals this comparison misses."""
        out = []
        if self.missed:
            out.append(f"{self.missed} gap(s) missed")
        if self.spurious:
            out.append(f"{len(self.spurious)} spurious gap(s)")
        if self.worst_edge_deg > GOALS["edge_deg"]:
            out.append(f"edge {self.worst_edge_deg:.2f}>{GOALS['edge_deg']:g} deg")
        if self.worst_area > GOALS["area_frac"]:
            out.append(f"area {100 * self.worst_area:.0f}>{100 * GOALS['area_frac']:g} %")
        if abs(self.covered - self.covered_truth) > GOALS["covered_diff"]:
            out.append(f"covered {self.covered:.3f} vs {self.covered_truth:.3f}")
        if self.worst_end_mm > GOALS["track_end_mm"]:
            out.append(f"track end {self.worst_end_mm:.0f}>{GOALS['track_end_mm']:g} mm")
        return out


def _touch_downs(truth: dict[str, np.ndarray], tracks: list[dict[str, Any]]) -> list[float]:
    """Axial position (mm) of M where each scripted track first touches the pipe."""
    t = np.asarray(truth["t_s"], dtype=float)
    on = np.asarray(truth["on_pipe"]).astype(bool)
    out = []
    for tr in tracks:
        m = (t >= tr["t_from_s"] - 1.0) & (t <= tr["t_to_s"]) & on
        i = np.flatnonzero(m)
        # the first sample on the pipe after the last one off it before the track
        off = np.flatnonzero((t >= tr["t_from_s"] - 1.0) & (t <= tr["t_to_s"]) & ~on)
        i = i[i > off.max()] if len(off) else i
        out.append(float(truth["axial_mm"][i[0]]) if len(i) else math.nan)
    return out


def compare(record: dict[str, Any], truth_cov, truth: dict[str, np.ndarray], meta: dict[str, Any]) -> Comparison:
    """Compare a coverage record with the truth's coverage (``sim.coverage_truth.truth_coverage``)."""
    cell_area = truth_cov.cell_mm * truth_cov.arc_cell_mm
    found = [g for g in record.get("gaps", [])]
    used: set[int] = set()
    matches = []
    for tg in truth_cov.gaps:
        tgd = {"axial_min_mm": tg.axial_min_mm, "axial_max_mm": tg.axial_max_mm, "omega_min_deg": tg.omega_min_deg,
               "omega_max_deg": tg.omega_max_deg, "area_mm2": tg.area_mm2}
        ov = [(_box_overlap(tgd, g), j) for j, g in enumerate(found) if j not in used]
        ov = [x for x in ov if x[0] > 0]
        if not ov:
            matches.append(GapMatch(tgd, None))
            continue
        _, j = max(ov)
        used.add(j)
        g = found[j]
        matches.append(GapMatch(tgd, g, (_edge_err(g["omega_min_deg"], tg.omega_min_deg), _edge_err(g["omega_max_deg"], tg.omega_max_deg)),
                                (float(g["area_mm2"]) - tg.area_mm2) / tg.area_mm2))
    spurious = [g for j, g in enumerate(found) if j not in used and float(g["area_mm2"]) > cell_area * 1.01]
    tracks = []
    scripted = meta.get("tracks", [])
    downs = _touch_downs(truth, scripted)
    rec_tracks = record.get("tracks", [])
    for k, (tt, down) in enumerate(zip(truth_cov.tracks, downs)):
        ft = rec_tracks[k] if k < len(rec_tracks) else None
        direction = int(scripted[k].get("direction", 1))
        painted = math.nan
        if ft is not None:
            painted = float(ft["axial_min_mm"] if direction > 0 else ft["axial_max_mm"])
        tracks.append(TrackMatch(k + 1, tt, ft, down, painted, direction))
    return Comparison(float(record.get("covered_fraction", math.nan)), truth_cov.covered_fraction, matches, spurious, tracks)


def coverage_by(source: str, capture: bytes, config) -> dict[str, Any]:
    """The coverage record that one estimate source makes of a capture."""
    rec = SOURCES[source](capture, config)
    if rec is None:
        raise RuntimeError(f"{source}: no coverage record (is the coverage layer installed?)")
    return rec


SUMMARY = ["scenario", "source", "covered", "truth", "d", "gaps", "missed", "spurious", "edge", "area %",
           "drift", "overlap", "end mm", "verdict"]
GAPS = ["scenario", "source", "truth gap (deg)", "axial mm", "area mm2", "found (deg)", "d edges", "area %"]
TRACKS = ["scenario", "source", "track", "drift truth", "drift", "overlap truth", "overlap", "touch-down mm", "painted mm", "end mm"]


def _f(x, fmt=".2f"):
    return "-" if x is None or (isinstance(x, float) and not np.isfinite(x)) else format(x, fmt)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--scenario", action="append", default=[])
    parser.add_argument("--source", action="append", default=[], help=f"estimate sources (default all: {', '.join(SOURCES)})")
    args = parser.parse_args(argv)

    import sim
    from sim.coverage_truth import truth_coverage

    summary, gap_rows, track_rows, notes = [], [], [], []
    for name in args.scenario or SCENARIOS:
        t0 = time.perf_counter()
        res = sim.simulate(name, seed=args.seed)
        tc = truth_coverage(res.truth, res.config, res.meta)
        notes.append(f"{name}: truth coverage {time.perf_counter() - t0:.1f} s wall")
        for src in args.source or list(SOURCES):
            t1 = time.perf_counter()
            rec = coverage_by(src, res.capture, res.config)
            c = compare(rec, tc, res.truth, res.meta)
            notes.append(f"{name} / {src}: {time.perf_counter() - t1:.1f} s wall")
            miss = c.misses()
            summary.append([name, src, c.covered, c.covered_truth, c.covered - c.covered_truth,
                            f"{len(c.gaps)}/{len(rec.get('gaps', []))}", c.missed, len(c.spurious), c.worst_edge_deg,
                            100 * c.worst_area, c.worst_drift, c.worst_overlap, c.worst_end_mm,
                            "PASS" if not miss else "MISS: " + "; ".join(miss)])
            for g in c.gaps:
                t = g.truth
                fd = g.found
                gap_rows.append([name, src, f"{t['omega_min_deg']:.2f}-{t['omega_max_deg']:.2f}",
                                 f"{t['axial_min_mm']:.0f}-{t['axial_max_mm']:.0f}", f"{t['area_mm2']:.0f}",
                                 f"{fd['omega_min_deg']:.2f}-{fd['omega_max_deg']:.2f}" if fd else "missed",
                                 f"{_f(g.edge_err_deg[0])}/{_f(g.edge_err_deg[1])}", _f(100 * g.area_err, "+.1f")])
            for g in c.spurious:
                gap_rows.append([name, src, "(none: spurious)", f"{g['axial_min_mm']:.0f}-{g['axial_max_mm']:.0f}", "",
                                 f"{g['omega_min_deg']:.2f}-{g['omega_max_deg']:.2f}", "", f"{g['area_mm2']:.0f} mm2"])
            for t in c.tracks:
                fd = t.found or {}
                track_rows.append([name, src, t.index, _f(t.truth["drift_deg_per_m"]), _f(fd.get("drift_deg_per_m")),
                                   _f(t.truth["overlap_prev_mm"], ".1f"), _f(fd.get("overlap_prev_mm"), ".1f"),
                                   _f(t.touch_down_mm, ".1f"), _f(t.painted_from_mm, ".1f"),
                                   _f(t.direction * (t.painted_from_mm - t.touch_down_mm), ".1f")])
    print(f"Coverage against the truth's own coverage, seed {args.seed}")
    print(bc.table(SUMMARY, summary, floatfmt=".3f"))
    print()
    print(f"goals: every truth gap found, clock edges within {GOALS['edge_deg']:g} deg, areas within "
          f"{100 * GOALS['area_frac']:g} %, no spurious gap (specks of one cell excepted), covered fraction within "
          f"{GOALS['covered_diff']:g}, tracks painted from within {GOALS['track_end_mm']:g} mm of the touch-down")
    print()
    print("Gaps")
    print(bc.table(GAPS, gap_rows))
    print()
    print("Tracks (drift deg/m, overlap with the previous track mm, painted start vs touch-down: + = painted late)")
    print(bc.table(TRACKS, track_rows))
    print()
    for n in notes:
        print(n)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
