"""Coverage on the simulator's ``axial-tracks`` scenario, checked against its meta (the truth layout).

Two ways in: the scenario's truth turned into pose dicts plus the scan events
decoded from its capture (coverage alone), and the whole pipeline from the
capture's bytes (decoder -> estimator -> coverage), as ``cpe process`` runs it.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

sim = pytest.importorskip("sim")

from cpe_service.config import config_from_dict  # noqa: E402
from cpe_service.coverage import CoverageMap  # noqa: E402
from drivers.protocol import EVENT_INDEX, EVENT_SCAN_START, EVENT_SCAN_STOP, Decoder, Event  # noqa: E402

from .coverage_synth import feed  # noqa: E402

_NAMES = {EVENT_INDEX: "index", EVENT_SCAN_START: "scan_start", EVENT_SCAN_STOP: "scan_stop"}


@pytest.fixture(scope="module")
def scenario():
    return sim.simulate("axial-tracks", seed=0)


def _truth_poses(result, every: int = 2) -> list[dict]:
    tr = result.truth
    cols = [tr[k][::every] for k in ("t_s", "omega_deg", "alpha_deg", "axial_mm", "arc_mm", "on_pipe")]
    return [
        {"t_s": float(t), "omega_deg": float(w), "alpha_deg": float(a), "axial_mm": float(x), "arc_mm": float(s),
         "quality": "ok", "flags": [], "on_pipe": bool(o)}
        for t, w, a, x, s, o in zip(*cols)
    ]


def _capture_events(result) -> list[dict]:
    recs = Decoder().feed(result.capture)
    t0 = recs[0].t_us  # pose time counts from the first valid packet
    return [
        {"t_s": (r.t_us - t0) / 1e6, "event": _NAMES[r.code]}
        for r in recs
        if isinstance(r, Event) and r.code in _NAMES
    ]


def _check_against_meta(rec: dict, meta: dict, od_mm: float, cell_deg: float, tol_mm: float, tol_drift: float):
    truth = meta["tracks"]
    assert len(rec["tracks"]) == len(truth)
    for got, want in zip(rec["tracks"], truth):
        assert got["drift_deg_per_m"] == pytest.approx(want["drift_deg_per_m"], abs=tol_drift)
        if want["overlap_prev_mm"] is None:
            assert got["overlap_prev_mm"] is None
        else:
            assert got["overlap_prev_mm"] == pytest.approx(want["overlap_prev_mm"], abs=tol_mm)
        assert got["omega_min_deg"] == pytest.approx(want["omega_min_deg"], abs=cell_deg)
        assert got["omega_max_deg"] == pytest.approx(want["omega_max_deg"], abs=cell_deg)
    # the under-lapped pair is named, 0-based in meta, 1-based in the record
    a, b = (i + 1 for i in meta["underlapped_pair"])
    overlap_warnings = [w for w in rec["warnings"] if w.startswith("overlap")]
    assert len(overlap_warnings) == 1 and overlap_warnings[0].endswith(f"between tracks {a} and {b}")
    # the gap: between the upper edge of the first and the lower edge of the second, within one cell
    lower, upper = truth[a - 1], truth[b - 1]
    length_m = (lower["axial_max_mm"] - lower["axial_min_mm"]) / 1000.0
    hi_lower = [lower["omega_max_deg"] - max(0.0, lower["drift_deg_per_m"] * length_m), lower["omega_max_deg"]]
    lo_upper = [upper["omega_min_deg"], upper["omega_min_deg"] + upper["drift_deg_per_m"] * length_m]
    gap = rec["gaps"][0]  # the largest
    assert gap["omega_min_deg"] == pytest.approx(min(hi_lower), abs=cell_deg)
    assert gap["omega_max_deg"] == pytest.approx(max(lo_upper), abs=cell_deg)
    assert gap["axial_min_mm"] == pytest.approx(lower["axial_min_mm"], abs=5.0)
    assert gap["axial_max_mm"] == pytest.approx(lower["axial_max_mm"], abs=5.0)
    assert gap["area_mm2"] == pytest.approx(meta["gap_mm"] * length_m * 1000.0, rel=0.35)
    assert all(g["area_mm2"] < 0.1 * gap["area_mm2"] for g in rec["gaps"][1:])  # nothing else of note
    assert math.isfinite(rec["covered_fraction"]) and rec["covered_fraction"] > 0.9


def test_truth_poses_and_capture_events_match_the_scenario(scenario):
    cfg = config_from_dict(scenario.config)
    cmap = CoverageMap(cfg)
    events = feed(cmap, _truth_poses(scenario), _capture_events(scenario))
    rec = cmap.record()
    cell_deg = 360.0 / cmap.grid.n_rows
    _check_against_meta(rec, scenario.meta, cfg["pipe"]["od_mm"], cell_deg, tol_mm=0.5, tol_drift=0.05)
    kinds = [e["event"] for e in events]
    n = len(scenario.meta["tracks"])
    assert kinds.count("track_started") == n and kinds.count("track_ended") == n
    assert kinds.count("gap_found") == 1 and kinds.count("overlap_warning") == 1
    assert "drift_warning" not in kinds  # the scenario drifts 1.5-4 deg/m, under the 5 deg/m limit


@pytest.mark.slow
def test_whole_pipeline_from_the_capture_bytes(scenario):
    from cpe_service.engine import Engine

    cfg = config_from_dict(scenario.config)
    engine = Engine(cfg)
    data = scenario.capture
    events = []
    for i in range(0, len(data), 4096):
        events += engine.feed(data[i : i + 4096]).events
    rec = engine.coverage_record()
    cell_deg = 360.0 / engine.coverage.grid.n_rows
    # estimated poses: the overlaps within 2 mm, the drift within 0.5 deg/m
    _check_against_meta(rec, scenario.meta, cfg["pipe"]["od_mm"], cell_deg + 0.3, tol_mm=2.0, tol_drift=0.5)
    assert [e["event"] for e in events].count("gap_found") >= 1
    assert np.isclose(rec["roi"]["axial_max_mm"], scenario.meta["tracks"][0]["axial_max_mm"], atol=5.0)
