"""The coverage grid: footprint geometry on the chart, sweeping, wrap-around, bounded memory."""

from __future__ import annotations

import math
import tracemalloc

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial import Delaunay, QhullError

from cpe_service.config import config_from_dict
from cpe_service.coverage import CoverageMap
from cpe_service.coverage.grid import CHUNK_COLS, SurfaceGrid, footprint_ends, sweep_cells

from .coverage_synth import TrackSpec, feed, scan


def test_footprint_across_scan_direction_and_left_is_decreasing_arc():
    # heading 0: the array spans the arc; body y (left) points toward decreasing omega
    left, right = footprint_ends(np.array([100.0]), np.array([500.0]), np.array([0.0]), 90.0)
    np.testing.assert_allclose(left[0], [100.0, 455.0])
    np.testing.assert_allclose(right[0], [100.0, 545.0])
    # heading +90: body x points toward decreasing arc, so the array spans the axial direction, left = upstream
    left, right = footprint_ends(np.array([100.0]), np.array([500.0]), np.array([90.0]), 90.0)
    np.testing.assert_allclose(left[0], [55.0, 500.0], atol=1e-9)
    np.testing.assert_allclose(right[0], [145.0, 500.0], atol=1e-9)


def test_footprint_offset_is_in_body_axes():
    # offset 20 mm forward, 10 mm left, heading +90 (forward = decreasing arc, left = -axial)
    left, right = footprint_ends(np.array([0.0]), np.array([0.0]), np.array([90.0]), 40.0, (20.0, 10.0))
    centre = 0.5 * (left[0] + right[0])
    np.testing.assert_allclose(centre, [-10.0, -20.0], atol=1e-9)


def _oracle_cells(p4: np.ndarray, cell: float) -> set[tuple[int, int]]:
    """Cells whose centres lie inside the hull of 4 points by more than 0.01 mm (Delaunay oracle)."""
    lo, hi = p4.min(0), p4.max(0)
    cs = np.arange(math.floor(lo[0] / cell) - 1, math.ceil(hi[0] / cell) + 1)
    rs = np.arange(math.floor(lo[1] / cell) - 1, math.ceil(hi[1] / cell) + 1)
    cc, rr = (a.ravel() for a in np.meshgrid(cs, rs))
    centres = np.stack([(cc + 0.5) * cell, (rr + 0.5) * cell], -1)
    try:
        tri = Delaunay(p4)
    except QhullError:  # degenerate (collinear) hull: no interior
        return set()
    inside = np.ones(len(centres), dtype=bool)
    for shift in ([0.0, 0.0], [0.01, 0.0], [-0.01, 0.0], [0.0, 0.01], [0.0, -0.01]):
        inside &= tri.find_simplex(centres + np.array(shift)) >= 0
    return {(int(c), int(r)) for c, r in zip(cc[inside], rr[inside])}


pt = st.floats(-60.0, 60.0, allow_nan=False)


@settings(deadline=None, max_examples=150)
@given(st.lists(pt, min_size=8, max_size=8))
def test_sweep_cells_contain_every_cell_strictly_inside_the_hull(xs):
    p = np.array(xs, dtype=float).reshape(4, 2)
    cols, rows, sweep = sweep_cells(p[None, 0], p[None, 1], p[None, 3], p[None, 2], 5.0, 5.0)
    got = set(zip(cols.tolist(), rows.tolist()))
    assert set(sweep.tolist()) <= {0}
    assert _oracle_cells(p, 5.0) <= got
    # and nothing far outside the hull: every returned centre is within the bounding box
    if got:
        c = (np.array(sorted(got)) + 0.5) * 5.0
        assert np.all(c >= p.min(0) - 1e-6) and np.all(c <= p.max(0) + 1e-6)


def _config(**cov):
    tree = {"coverage": cov} if cov else {}
    return config_from_dict(tree)


@pytest.mark.parametrize("rate_hz", [100.0, 25.0])
def test_fast_sweep_at_1_mps_leaves_no_holes(rate_hz):
    """1 m/s: 10 mm (or 40 mm) between poses, longer than a cell; a wavy heading too."""
    cfg = _config()
    cmap = CoverageMap(cfg)
    poses, events = scan([TrackSpec(90.0, 3.0, 0.0, 2000.0)], speed_mps=1.0, rate_hz=rate_hz)
    rng = np.random.default_rng(1)
    for p in poses:
        p["alpha_deg"] += float(rng.normal(0.0, 3.0))  # a wobbling probe
    feed(cmap, poses, events, batch=7)
    g = cmap.grid
    counts = g.counts(0, 400)
    # the band +-40 mm around the centre line (of +-45 mm swept) must be fully covered
    axial = (np.arange(2, 398) + 0.5) * g.axial_cell_mm
    centre = np.radians(90.0 + 3.0 * axial / 1000.0) * 253.5
    for j, (a, c) in enumerate(zip(axial, centre), start=2):
        rows = np.arange(math.ceil((c - 40.0) / g.arc_cell_mm), math.floor((c + 40.0) / g.arc_cell_mm))
        assert np.all(counts[rows % g.n_rows, j] > 0), f"hole at axial {a:.0f} mm"
    rec = cmap.record()
    assert rec["gaps"] == []


def test_track_across_12_oclock_wraps_without_a_seam():
    cfg = _config()
    cmap = CoverageMap(cfg)
    poses, events = scan([TrackSpec(-5.0, 10.0, 0.0, 1000.0)])  # from 11:50 to 12:10, across 12:00
    feed(cmap, poses, events)
    g = cmap.grid
    counts = g.counts(0, 200)
    assert counts[0].all() and counts[-1].all()  # rows just after and before 12:00, all along
    rec = cmap.record()
    (tr,) = rec["tracks"]
    assert tr["omega_min_deg"] > 300 and tr["omega_max_deg"] < 30
    assert tr["drift_deg_per_m"] == pytest.approx(10.0, abs=0.05)
    assert rec["gaps"] == []
    assert rec["roi"]["omega_min_deg"] > 300  # the box runs clockwise across 12:00
    # a 90 mm band drifting 10 deg (44 mm) over 1 m fills 90 mm of its ~134 mm tall bounding box
    roi = rec["roi"]
    box_mm = math.radians((roi["omega_max_deg"] - roi["omega_min_deg"]) % 360.0) * 253.5
    assert box_mm == pytest.approx(90.0 + math.radians(10.0) * 253.5, abs=2 * cmap.grid.arc_cell_mm)
    assert rec["covered_fraction"] == pytest.approx(90.0 / box_mm, abs=0.01)


def test_arc_cells_divide_the_circumference():
    g = SurfaceGrid(5.0, math.pi * 507.0)
    assert g.n_rows == 319
    assert g.n_rows * g.arc_cell_mm == pytest.approx(math.pi * 507.0)
    assert abs(g.arc_cell_mm - 5.0) < 2.5


def test_paint_counts_tracks_not_sweeps():
    g = SurfaceGrid(5.0, 1000.0)
    cols = np.array([0, 0, 1])
    rows = np.array([3, 3, 203])  # 203 wraps to row 3
    assert g.paint(cols, rows, 1) == 2
    assert g.paint(cols, rows, 1) == 0  # same track again: no change
    g.paint(np.array([0]), np.array([3]), 2)
    c = g.counts(0, 2)
    assert c[3, 0] == 2 and c[3, 1] == 1 and c.sum() == 3


def test_memory_bounded_for_10_m_full_circumference():
    """10 m of axial tracks round a 509.3 mm pipe (1600 mm circumference) at 5 mm cells."""
    cfg = config_from_dict({"pipe": {"od_mm": 1600.0 / math.pi}})
    cmap = CoverageMap(cfg)
    n_tracks = 20  # 80 mm spacing, 90 mm footprint: full circumference with overlap
    step_deg = 360.0 / n_tracks
    specs = [TrackSpec(k * step_deg, 0.0, 0.0, 10000.0, backward=k % 2 == 1) for k in range(n_tracks)]
    poses, events = scan(specs, od_mm=cfg["pipe"]["od_mm"], speed_mps=1.0, rate_hz=100.0)
    tracemalloc.start()
    try:
        feed(cmap, poses[:1000], [e for e in events if e["t_s"] <= poses[999]["t_s"]], batch=20)
        base, _ = tracemalloc.get_traced_memory()
        tracemalloc.reset_peak()
        rest = [e for e in events if e["t_s"] > poses[999]["t_s"]]
        feed(cmap, poses[1000:], rest, batch=20)
        rec = cmap.record()
        payload = cmap.grid_payload()
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert peak - base < 50e6
    assert cmap.grid.nbytes <= 3 * 320 * (2000 // CHUNK_COLS + 1) * CHUNK_COLS
    assert rec["covered_fraction"] > 0.99
    assert rec["gaps"] == []
    assert rec["roi"]["omega_min_deg"] == 0.0 and rec["roi"]["omega_max_deg"] == 360.0
    assert len(payload["bitmap"]) < 100_000
    assert len(rec["tracks"]) == n_tracks


@settings(deadline=None, max_examples=60)
@given(
    st.floats(-180.0, 180.0),
    st.floats(20.0, 400.0),
    st.floats(-50.0, 50.0),
    st.floats(0.0, 1000.0),
)
def test_straight_sweep_covers_width_times_distance_at_any_heading(alpha, dist, u0, v0):
    """Moving forward (body x) by ``dist`` sweeps a W x dist rectangle, whatever the heading."""
    w = 90.0
    a = math.radians(alpha)
    steps = np.linspace(0.0, dist, 12)
    u = u0 + steps * math.cos(a)
    v = v0 - steps * math.sin(a)
    left, right = footprint_ends(u, v, np.full_like(u, alpha), w)
    cols, rows, _ = sweep_cells(left[:-1], right[:-1], left[1:], right[1:], 5.0, 5.0)
    n = len(set(zip(cols.tolist(), rows.tolist())))
    perimeter = 2 * (w + dist)
    assert abs(n * 25.0 - w * dist) <= perimeter * 5.0 * 0.75
