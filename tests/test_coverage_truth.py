"""The truth's own coverage (sim/coverage_truth.py) and CPE's coverage against it (issue 12).

First the reference itself: on the designed scans its gaps, overlaps and drifts
are the scenario's layout.  Then CPE's coverage record against it, per scanning
scenario and estimate source (``benchmarks/coverage_accuracy.py``'s: ``filter``,
the poses painted as published with ``coverage.smooth_lag_s = 0``;
``fixed-lag``, ``cpe process --coverage`` with the defaults, the daemon's map;
``offline smoother``, ``cpe process --smooth``), with issue 12's goals: every
real gap found, each clock edge within 1.5 deg and each area within 10 %, no
spurious gap (specks of one cell excepted), covered fraction within 0.01, and
each track painted from within 5 mm of where it touched the pipe.  A goal a
source misses is ``xfail(strict=True)`` with the reason (the ``XFAIL`` table).
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

import sim
from sim.coverage_truth import footprint_ends, swept_cells, truth_coverage

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))

import coverage_accuracy as ca  # noqa: E402

SCANS = ("axial-tracks", "top-tracks", "serpentine")
SOURCES = ("filter", "fixed-lag", "offline smoother")
#: (scenario, source, goal) a source misses, and why (seed 0).
XFAIL = {
    # the first placement, near 12:00 (clock 12 deg), takes a heading 14 deg off that only the data after it
    # corrects; painted as published (no lag), the back-filled start of track 1 carries it: the array's
    # slanted ends reach 10 mm beyond the touch-down
    ("serpentine", "filter", "track_ends"): "heading of the first placement near 12:00, painted without lag",
}


@pytest.fixture(scope="module")
def scans():
    out = {}
    for name in SCANS:
        res = sim.simulate(name, seed=0)
        tc = truth_coverage(res.truth, res.config, res.meta)
        for src in SOURCES:
            rec = ca.coverage_by(src, res.capture, res.config)
            out[name, src] = (res, tc, ca.compare(rec, tc, res.truth, res.meta))
    return out


# --------------------------------------------------------------------------- the reference


def test_footprint_is_across_the_heading():
    t = np.zeros(2)
    truth = {"t_s": t, "alpha_deg": np.array([0.0, 90.0]), "omega_deg": np.array([90.0, 90.0]),
             "axial_mm": np.array([100.0, 100.0]), "arc_mm": np.full(2, 0.5 * np.pi * 253.5)}
    p1, p2 = footprint_ends(truth, 90.0)
    np.testing.assert_allclose(np.abs(p2[0] - p1[0]), [0.0, 90.0], atol=1e-9)  # heading 0: across the arc
    np.testing.assert_allclose(np.abs(p2[1] - p1[1]), [90.0, 0.0], atol=1e-9)  # heading 90: along the axis


@pytest.mark.parametrize("name", SCANS)
def test_truth_coverage_is_the_designed_layout(scans, name):
    res, tc, _ = scans[name, "filter"]
    designed = res.meta.get("gaps_designed") or [res.meta["gap"]]
    assert len(tc.gaps) == len(designed)
    dpr = 360.0 / tc.n_rows
    for g, d in zip(sorted(tc.gaps, key=lambda g: g.omega_min_deg), sorted(designed, key=lambda d: d["omega_min_deg"])):
        # cell edges round the designed region: within one cell
        assert abs((g.omega_min_deg - d["omega_min_deg"] + 180) % 360 - 180) <= dpr
        assert abs((g.omega_max_deg - d["omega_max_deg"] + 180) % 360 - 180) <= dpr
        assert g.area_mm2 == pytest.approx(d["area_mm2"], rel=0.06)
        assert g.axial_min_mm == pytest.approx(d["axial_min_mm"], abs=tc.cell_mm)
        assert g.axial_max_mm == pytest.approx(d["axial_max_mm"], abs=tc.cell_mm)
    for t, d in zip(tc.tracks, res.meta["tracks"]):
        assert t["drift_deg_per_m"] == pytest.approx(d["drift_deg_per_m"], abs=0.01)
        if d["overlap_prev_mm"] is not None:
            # the design ignores the heading's 0.5 deg wobble: within 2 mm
            assert t["overlap_prev_mm"] == pytest.approx(d["overlap_prev_mm"], abs=2.0)
    assert 0.85 < tc.covered_fraction < 0.97


def test_truth_coverage_paints_only_on_the_pipe():
    res = sim.simulate("serpentine", seed=0, duration_s=14.0)  # the first track
    cells, _, _ = swept_cells(res.truth, 90.0, 5.0, 507.0)
    t = res.truth["t_s"]
    off = res.truth["on_pipe"] & ~((t > 6.0) & (t < 7.0))  # as if the array left the pipe for a second
    fewer, _, _ = swept_cells({**res.truth, "on_pipe": off}, 90.0, 5.0, 507.0)
    assert fewer < cells
    x = np.asarray(res.truth["axial_mm"])[(t > 6.0) & (t < 7.0)]
    missing = {c for c, _ in cells - fewer}
    assert min(missing) * 5.0 >= x.min() - 5.0 and (max(missing) + 1) * 5.0 <= x.max() + 5.0


# --------------------------------------------------------------------------- CPE against it


def _cases(goal: str):
    for name in SCANS:
        for src in SOURCES:
            why = XFAIL.get((name, src, goal))
            marks = [pytest.mark.xfail(strict=True, reason=why)] if why else []
            yield pytest.param((name, src), marks=marks, id=f"{name}-{src.replace(' ', '_')}")


@pytest.mark.parametrize("case", list(_cases("found")))
def test_every_real_gap_is_found(scans, case):
    c = scans[case][2]
    assert c.gaps and c.missed == 0, [g.truth for g in c.gaps if g.found is None]


@pytest.mark.parametrize("case", list(_cases("edges")))
def test_gap_clock_edges_within_one_and_a_half_degrees(scans, case):
    c = scans[case][2]
    assert c.worst_edge_deg <= ca.GOALS["edge_deg"], [(g.truth, g.found) for g in c.gaps]


@pytest.mark.parametrize("case", list(_cases("areas")))
def test_gap_areas_within_ten_percent(scans, case):
    c = scans[case][2]
    assert c.worst_area <= ca.GOALS["area_frac"], [g.area_err for g in c.gaps]


@pytest.mark.parametrize("case", list(_cases("spurious")))
def test_no_spurious_gap(scans, case):
    assert not scans[case][2].spurious, scans[case][2].spurious


@pytest.mark.parametrize("case", list(_cases("covered")))
def test_covered_fraction_within_a_hundredth(scans, case):
    c = scans[case][2]
    assert abs(c.covered - c.covered_truth) <= ca.GOALS["covered_diff"], (c.covered, c.covered_truth)


@pytest.mark.parametrize("case", list(_cases("track_ends")))
def test_tracks_painted_from_the_touch_down(scans, case):
    c = scans[case][2]
    assert len(c.tracks) == len(scans[case][0].meta["tracks"])
    assert c.worst_end_mm <= ca.GOALS["track_end_mm"], [(t.touch_down_mm, t.painted_from_mm) for t in c.tracks]


@pytest.mark.parametrize("case", list(_cases("shape")))
def test_track_drift_and_overlap_match_the_truth(scans, case):
    # each track's shape is right (issue 12: "the tracks themselves were right")
    c = scans[case][2]
    assert c.worst_drift <= 0.3 and c.worst_overlap <= 2.5, (c.worst_drift, c.worst_overlap)


def test_without_back_fill_the_serpentine_misses_as_issue_12_found():
    # the map before issue 12 (no back-fill, no lag): unpainted track starts join the real gaps
    res = sim.simulate("serpentine", seed=0)
    tc = truth_coverage(res.truth, res.config, res.meta)
    c = ca.compare(ca.coverage_by("filter, no back-fill", res.capture, res.config), tc, res.truth, res.meta)
    assert c.worst_edge_deg > 10.0 and c.worst_end_mm > 5.0
