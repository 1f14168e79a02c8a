"""The coverage record's shape, the grid payload round trip, gap labelling with wrap-around."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from cpe_service.config import config_from_dict
from cpe_service.coverage import MIN_GAP_CELLS, CoverageMap, decode_grid, encode_grid
from cpe_service.coverage.gaps import find_gaps
from cpe_service.coverage.record import drift_warning, overlap_warning

from .coverage_synth import TrackSpec, feed, scan

RECORD_KEYS = {"covered_fraction", "roi", "cell_mm", "tracks", "gaps", "warnings"}
TRACK_KEYS = {"index", "axial_min_mm", "axial_max_mm", "omega_min_deg", "omega_max_deg", "drift_deg_per_m", "overlap_prev_mm"}
GAP_KEYS = {"axial_min_mm", "axial_max_mm", "omega_min_deg", "omega_max_deg", "clock_from", "clock_to", "area_mm2"}
ROI_KEYS = {"axial_min_mm", "axial_max_mm", "omega_min_deg", "omega_max_deg"}


def _scanned_map(view: str = "downstream") -> CoverageMap:
    cmap = CoverageMap(config_from_dict({"display": {"clock_view": view}}))
    specs = [TrackSpec(60.0), TrackSpec(60.0 + 25.0, backward=True), TrackSpec(60.0 + 50.0)]
    feed(cmap, *scan(specs))
    return cmap


def test_record_has_the_conventions_fields_and_is_json():
    rec = _scanned_map().record()
    assert RECORD_KEYS <= rec.keys()
    assert ROI_KEYS == rec["roi"].keys()
    assert rec["cell_mm"] == 5.0
    assert len(rec["tracks"]) == 3 and all(TRACK_KEYS <= t.keys() for t in rec["tracks"])
    assert len(rec["gaps"]) == 2 and all(GAP_KEYS == g.keys() for g in rec["gaps"])
    assert 0.0 < rec["covered_fraction"] < 1.0
    json.dumps(rec, allow_nan=False)  # plain JSON: no NaN, no numpy scalars
    assert all(isinstance(w, str) for w in rec["warnings"])


def test_gap_clock_strings_follow_the_clock_view():
    down = _scanned_map().record()["gaps"]
    up = _scanned_map("upstream").record()["gaps"]
    g, gu = sorted(down, key=lambda x: x["omega_min_deg"])[0], sorted(up, key=lambda x: x["omega_min_deg"])[0]
    assert g["omega_min_deg"] == gu["omega_min_deg"]
    # ~2:40 to ~2:50 looking downstream is ~9:10 to ~9:20 looking upstream
    assert g["clock_from"].startswith("2:") and gu["clock_from"].startswith("9:")
    h, m = (int(x) for x in gu["clock_from"].split(":"))
    assert (h * 60 + m) == pytest.approx(12 * 60 - _minutes(g["clock_to"]), abs=1)


def _minutes(clock: str) -> int:
    h, m = (int(x) for x in clock.split(":"))
    return (h % 12) * 60 + m


def test_warning_strings_are_exactly_as_conventions():
    assert overlap_warning(0.2, 2, 3) == "overlap 0 mm between tracks 2 and 3"
    assert overlap_warning(-0.4, 2, 3) == "overlap 0 mm between tracks 2 and 3"
    assert overlap_warning(-12.6, 1, 2) == "overlap -13 mm between tracks 1 and 2"
    assert drift_warning(9.4999, 4) == "drift 9.5 deg/m on track 4"


def test_grid_payload_round_trip_and_geometry():
    cmap = _scanned_map()
    payload = json.loads(json.dumps(cmap.grid_payload(with_counts=True)))
    bitmap = decode_grid(payload)
    counts = decode_grid(payload, counts=True)
    n_rows, n_cols = payload["shape"]
    assert bitmap.shape == counts.shape == (n_rows, n_cols)
    assert n_rows == cmap.grid.n_rows
    c0 = round(payload["origin"]["axial_mm"] / payload["axial_cell_mm"])
    np.testing.assert_array_equal(counts, cmap.grid.counts(c0, c0 + n_cols))
    np.testing.assert_array_equal(bitmap, counts > 0)
    assert payload["arc_cell_mm"] * n_rows == pytest.approx(payload["circumference_mm"])
    # the first track (60 deg, +-45 mm) is where the payload says: rows of 60 deg +- 10 deg
    row = int(60.0 / 360.0 * n_rows)
    assert bitmap[row, 5:-5].all()
    assert not bitmap[int(20.0 / 360.0 * n_rows)].any()
    assert payload["roi"] == cmap.record()["roi"]


@settings(deadline=None, max_examples=100)
@given(st.integers(1, 40), st.integers(0, 40), st.integers(0, 2**32 - 1))
def test_encode_decode_round_trip_any_shape(rows, cols, seed):
    rng = np.random.default_rng(seed)
    counts = rng.integers(0, 4, size=(rows, cols)).astype(np.uint8)
    payload = encode_grid(counts, origin_axial_mm=-10.0, axial_cell_mm=5.0, arc_cell_mm=4.9, circumference_mm=4.9 * rows, with_counts=True)
    np.testing.assert_array_equal(decode_grid(payload), counts > 0)
    np.testing.assert_array_equal(decode_grid(payload, counts=True), counts)


def test_decode_rejects_other_payloads():
    with pytest.raises(ValueError, match="cpe-coverage-grid"):
        decode_grid({"format": "something-else"})
    payload = encode_grid(np.ones((4, 4), np.uint8), origin_axial_mm=0, axial_cell_mm=5, arc_cell_mm=5, circumference_mm=20)
    payload["shape"] = [40, 40]
    with pytest.raises(ValueError, match="shape"):
        decode_grid(payload)


def test_gap_across_12_oclock_is_one_gap_when_the_roi_wraps():
    unc = np.zeros((20, 10), dtype=bool)
    unc[:3, 2:6] = True
    unc[-2:, 3:7] = True
    gaps = find_gaps(unc, wrap_rows=True)
    assert len(gaps) == 1
    (g,) = gaps
    assert (g.row0, g.row1) == (18, 23) and (g.col0, g.col1) == (2, 7) and g.cells == 12 + 8
    assert len(find_gaps(unc, wrap_rows=False)) == 2


def test_specks_are_not_gaps():
    unc = np.zeros((10, 10), dtype=bool)
    unc[5, 5] = True  # one isolated cell
    unc[1, 1:1 + MIN_GAP_CELLS] = True
    gaps = find_gaps(unc, wrap_rows=False)
    assert [(g.row0, g.col0, g.cells) for g in gaps] == [(1, 1, MIN_GAP_CELLS)]


def test_diagonal_sliver_is_one_gap():
    unc = np.eye(12, dtype=bool)
    (g,) = find_gaps(unc, wrap_rows=False)
    assert g.cells == 12


def test_full_ring_gap_spans_the_circumference():
    unc = np.zeros((30, 8), dtype=bool)
    unc[:, 4] = True
    (g,) = find_gaps(unc, wrap_rows=True)
    assert g.row1 - g.row0 == 30
    cmap = CoverageMap(config_from_dict({}))
    rec = cmap.record()  # nothing scanned, no ROI configured
    assert rec["gaps"] == [] and rec["roi"] is None
    assert cmap.grid_payload()["shape"] == [cmap.grid.n_rows, 0]


def test_configured_partial_roi_across_12_oclock():
    roi = {"axial_min_mm": 0.0, "axial_max_mm": 500.0, "omega_min_deg": 330.0, "omega_max_deg": 30.0}
    cmap = CoverageMap(config_from_dict({"coverage": {"roi": roi}}))
    feed(cmap, *scan([TrackSpec(0.0, 0.0, 0.0, 500.0)]))  # 12:00 +-10.2 deg
    rec = cmap.record()
    assert rec["covered_fraction"] == pytest.approx(20.35 / 60.0, abs=0.03)
    gaps = sorted(rec["gaps"], key=lambda g: g["omega_min_deg"])
    assert len(gaps) == 2
    assert gaps[0]["omega_min_deg"] == pytest.approx(10.2, abs=1.2) and gaps[0]["omega_max_deg"] == pytest.approx(30.0, abs=1.2)
    assert gaps[1]["omega_min_deg"] == pytest.approx(330.0, abs=1.2) and gaps[1]["omega_max_deg"] == pytest.approx(349.8, abs=1.2)
    assert gaps[1]["clock_from"] in ("10:59", "11:00", "11:01")  # a cell edge next to 330 deg
    assert math.isclose(sum(g["area_mm2"] for g in gaps), (1 - rec["covered_fraction"]) * 500 * 60 / 360 * math.pi * 507, rel_tol=0.03)
