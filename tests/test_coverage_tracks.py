"""Tracks, drift, overlap, gaps and coverage events on synthetic scans with a known truth."""

from __future__ import annotations

import math

import numpy as np
import pytest

from cpe_service.config import config_from_dict
from cpe_service.coverage import CoverageMap

from .coverage_synth import TrackSpec, band_arc_mm, feed, scan

OD = 507.0
R = OD / 2.0
W = 90.0  # default footprint width
DEG_PER_MM = 360.0 / (math.pi * OD)


def _map(**cov) -> CoverageMap:
    return CoverageMap(config_from_dict({"coverage": cov} if cov else {}))


def _spacing_deg(overlap_mm: float) -> float:
    """Clock spacing of two parallel tracks whose bands overlap by ``overlap_mm``."""
    return (W - overlap_mm) * DEG_PER_MM


def test_under_lapped_pair_reports_the_gap_within_one_cell():
    # tracks 1-2 overlap by 20 mm, tracks 2-3 leave a 25 mm gap, tracks 3-4 overlap by 15 mm
    w1 = 40.0
    w2 = w1 + _spacing_deg(20.0)
    w3 = w2 + _spacing_deg(-25.0)
    w4 = w3 + _spacing_deg(15.0)
    specs = [TrackSpec(w1), TrackSpec(w2, backward=True), TrackSpec(w3), TrackSpec(w4, backward=True)]
    cmap = _map()
    events = feed(cmap, *scan(specs, omega_noise_deg=0.05, seed=3))
    rec = cmap.record()
    (gap,) = rec["gaps"]
    lo_true = np.radians(w2) * R + W / 2  # upper edge of track 2
    hi_true = np.radians(w3) * R - W / 2  # lower edge of track 3
    cell = cmap.grid.arc_cell_mm
    assert math.radians(gap["omega_min_deg"]) * R == pytest.approx(lo_true, abs=cell)
    assert math.radians(gap["omega_max_deg"]) * R == pytest.approx(hi_true, abs=cell)
    assert gap["axial_min_mm"] == pytest.approx(0.0, abs=5.0)
    assert gap["axial_max_mm"] == pytest.approx(1000.0, abs=5.0)
    assert gap["area_mm2"] == pytest.approx(25.0 * 1000.0, rel=0.25)
    assert gap["clock_from"] == "2:44" or gap["clock_from"].startswith("2:")
    ov = [t["overlap_prev_mm"] for t in rec["tracks"]]
    assert ov[0] is None
    assert ov[1] == pytest.approx(20.0, abs=1.0)
    assert ov[2] == pytest.approx(-25.0, abs=1.0)
    assert ov[3] == pytest.approx(15.0, abs=1.0)
    assert rec["warnings"] == ["overlap -25 mm between tracks 2 and 3"]
    kinds = [e["event"] for e in events]
    assert kinds.count("track_started") == 4 and kinds.count("track_ended") == 4
    (warn,) = [e for e in events if e["event"] == "overlap_warning"]
    assert warn["track"] == 3 and warn["prev_track"] == 2 and warn["message"] == rec["warnings"][0]
    (found,) = [e for e in events if e["event"] == "gap_found"]
    assert found["omega_min_deg"] == pytest.approx(gap["omega_min_deg"], abs=0.01)


def test_overlapping_tracks_report_no_gap():
    base = 200.0
    specs = [TrackSpec(base + k * _spacing_deg(12.0), 0.0, backward=k % 2 == 1) for k in range(5)]
    cmap = _map()
    events = feed(cmap, *scan(specs, omega_noise_deg=0.05, seed=4))
    rec = cmap.record()
    assert rec["gaps"] == []
    assert rec["warnings"] == []
    assert rec["covered_fraction"] > 0.99
    assert all(t["overlap_prev_mm"] == pytest.approx(12.0, abs=1.0) for t in rec["tracks"][1:])
    assert not [e for e in events if e["event"] in ("gap_found", "overlap_warning", "drift_warning")]


@pytest.mark.parametrize("drift", [-7.3, 2.5, 11.0])
def test_drift_recovered_within_half_a_degree_per_metre(drift):
    specs = [TrackSpec(100.0, drift, 0.0, 1500.0), TrackSpec(150.0, drift, 0.0, 1500.0, backward=True)]
    cmap = _map()
    events = feed(cmap, *scan(specs, omega_noise_deg=0.3, seed=5))
    rec = cmap.record()
    for tr in rec["tracks"]:
        assert tr["drift_deg_per_m"] == pytest.approx(drift, abs=0.5)
    warned = [e for e in events if e["event"] == "drift_warning"]
    if abs(drift) > 5.0:
        assert [e["track"] for e in warned] == [1, 2]
        assert f"drift {rec['tracks'][0]['drift_deg_per_m']:.1f} deg/m on track 1" in rec["warnings"]
        # the live warning comes while the track is scanned, not only at its end
        assert warned[0]["t_s"] < rec["tracks"][0]["t_end_s"]
    else:
        assert warned == []


def test_drifting_tracks_gap_follows_the_corkscrew():
    # two tracks that start 5 mm overlapped and diverge: 4 deg/m apart over 1.2 m (21 mm)
    w1, w2 = 60.0, 60.0 + _spacing_deg(5.0)
    specs = [TrackSpec(w1, -2.0, 0.0, 1200.0), TrackSpec(w2, 2.0, 0.0, 1200.0, backward=True)]
    cmap = _map()
    feed(cmap, *scan(specs))
    rec = cmap.record()
    ax = np.array([0.0, 1200.0])
    hi1 = band_arc_mm(specs[0], ax, OD, W)[1]
    lo2 = band_arc_mm(specs[1], ax, OD, W)[0]
    ov_true = float(np.min(hi1 - lo2))
    assert rec["tracks"][1]["overlap_prev_mm"] == pytest.approx(ov_true, abs=1.0)
    (gap,) = rec["gaps"]
    # the overlap reaches zero 5 mm / (4 deg/m = 17.7 mm/m) = 283 mm downstream; the first
    # uncovered cell centre shows once the gap is up to one cell wide, 282 mm further at most
    rate_mm_per_mm = math.radians(4.0) * R / 1000.0
    x0 = 5.0 / rate_mm_per_mm
    assert x0 - 5.0 <= gap["axial_min_mm"] <= x0 + cmap.grid.arc_cell_mm / rate_mm_per_mm + 5.0
    assert gap["axial_max_mm"] == pytest.approx(1200.0, abs=5.0)


def test_index_button_and_lift_place_split_tracks():
    specs = [TrackSpec(90.0 + k * _spacing_deg(10.0)) for k in range(3)]
    for boundary in ("index", "lift"):
        cmap = _map()
        poses, events = scan(specs, boundary=boundary)
        if boundary == "lift":  # poses say they are off the pipe between tracks too
            for p in poses:
                p.pop("on_pipe")
        out = feed(cmap, poses, events)
        rec = cmap.record()
        assert [t["index"] for t in rec["tracks"]] == [1, 2, 3], boundary
        assert [e["track"] for e in out if e["event"] == "track_started"] == [1, 2, 3]


def test_pose_off_the_pipe_ends_the_track_and_is_not_painted():
    poses, events = scan([TrackSpec(90.0, 0.0, 0.0, 400.0)], boundary="none")
    half = len(poses) // 2
    for p in poses[half - 5 : half + 5]:
        p["on_pipe"] = False
    cmap = _map()
    feed(cmap, poses, events)
    rec = cmap.record()
    assert len(rec["tracks"]) == 2
    assert rec["tracks"][0]["axial_max_mm"] < rec["tracks"][1]["axial_min_mm"]


def test_without_scan_events_on_pipe_is_scanning_and_with_them_only_between_start_and_stop():
    specs = [TrackSpec(90.0, 0.0, 0.0, 500.0)]
    cmap = _map()
    poses, _ = scan(specs, boundary="none")
    feed(cmap, poses, [])
    assert len(cmap.record()["tracks"]) == 1
    # with scan events: poses before scan_start and after scan_stop paint nothing
    cmap = _map()
    t_mid0, t_mid1 = poses[100]["t_s"], poses[200]["t_s"]
    events = [{"t_s": t_mid0, "event": "scan_start"}, {"t_s": t_mid1, "event": "scan_stop"}]
    feed(cmap, poses, events)
    (tr,) = cmap.record()["tracks"]
    assert tr["axial_min_mm"] == pytest.approx(poses[100]["axial_mm"], abs=3.0)
    assert tr["axial_max_mm"] == pytest.approx(poses[199]["axial_mm"], abs=3.0)


def test_no_encoder_paints_nothing_and_warns_once():
    poses, events = scan([TrackSpec(90.0)])
    for p in poses:
        p["axial_mm"] = None
        p["arc_mm"] = None
    cmap = _map()
    out = feed(cmap, poses, events)
    rec = cmap.record()
    assert out == []
    assert rec["tracks"] == [] and rec["covered_fraction"] == 0.0
    assert rec["warnings"] == ["no encoder: axial_mm is null, nothing painted"]


def test_lost_poses_break_the_sweep_but_not_the_track():
    poses, events = scan([TrackSpec(90.0, 0.0, 0.0, 1000.0)])
    for p in poses[200:230]:  # 30 lost poses: 60 mm not swept
        p["quality"] = "lost"
    cmap = _map()
    feed(cmap, poses, events)
    rec = cmap.record()
    assert len(rec["tracks"]) == 1
    (gap,) = [g for g in _map_gaps_configured(poses, events)]
    assert gap["axial_max_mm"] - gap["axial_min_mm"] == pytest.approx(62.0, abs=10.0)


def _map_gaps_configured(poses, events):
    roi = {"axial_min_mm": 0.0, "axial_max_mm": 1000.0, "omega_min_deg": 80.0, "omega_max_deg": 100.0}
    cmap = _map(roi=roi)
    feed(cmap, poses, events)
    return cmap.record()["gaps"]


def test_configured_roi_counts_what_is_not_scanned_yet():
    roi = {"axial_min_mm": 0.0, "axial_max_mm": 1000.0, "omega_min_deg": 0.0, "omega_max_deg": 360.0}
    cmap = _map(roi=roi)
    feed(cmap, *scan([TrackSpec(90.0)]))
    rec = cmap.record()
    assert rec["roi"] == roi
    assert rec["covered_fraction"] == pytest.approx(W / (math.pi * OD), abs=0.01)
    (gap,) = rec["gaps"]  # the rest of the circumference, one region across 12:00
    assert gap["omega_min_deg"] == pytest.approx(90.0 + W / 2 * DEG_PER_MM, abs=1.2)
    assert gap["omega_max_deg"] == pytest.approx(90.0 - W / 2 * DEG_PER_MM, abs=1.2)


def test_circumferential_tracks_overlap_measured_axially():
    # the probe turned 90 deg scans round the pipe; two rings 80 mm apart overlap by 10 mm
    poses: list[dict] = []
    events: list[dict] = []
    t = 0.0
    for k, ax in enumerate([100.0, 180.0]):
        events.append({"t_s": t, "event": "scan_start"})
        for i in range(401):
            w = 10.0 + 0.8 * i  # 10 .. 330 deg
            poses.append(
                {"t_s": t + 0.01 * (i + 1), "omega_deg": w, "alpha_deg": -90.0, "axial_mm": ax, "quality": "ok",
                 "flags": [], "on_pipe": True}
            )
        t += 0.01 * 402
        events.append({"t_s": t, "event": "scan_stop"})
        t += 1.0
    cmap = _map()
    feed(cmap, poses, events)
    rec = cmap.record()
    t2 = rec["tracks"][1]
    assert t2["direction"] == "circumferential"
    assert t2["overlap_prev_mm"] == pytest.approx(10.0, abs=1.0)
    assert t2["drift_deg_per_m"] is None
    assert rec["tracks"][0]["axial_min_mm"] == pytest.approx(55.0, abs=0.5)


def test_reset_and_new_track():
    cmap = _map()
    poses, _ = scan([TrackSpec(90.0, 0.0, 0.0, 600.0)], boundary="none")
    cmap.update(poses[:150], [])
    ended = cmap.new_track()
    assert [e["event"] for e in ended] == ["track_ended"]
    cmap.update(poses[150:], [])
    assert len(cmap.record()["tracks"]) == 2
    assert cmap.changed is False
    cmap.reset()
    assert cmap.changed is True
    rec = cmap.record()
    assert rec["tracks"] == [] and rec["roi"] is None and rec["covered_fraction"] == 0.0


def test_ragged_outline_is_not_a_gap_but_a_short_middle_track_is():
    s = _spacing_deg(15.0)
    # the outer tracks drift hard (ragged clock edges) and the first stops 3 mm short: no gap
    specs = [TrackSpec(100.0, 9.0, 0.0, 997.0), TrackSpec(100.0 + s, 0.0, backward=True),
             TrackSpec(100.0 + 2 * s, -9.0, 0.0, 1000.0)]
    cmap = _map()
    feed(cmap, *scan(specs))
    rec = cmap.record()
    assert rec["gaps"] == []
    # the middle track stops 100 mm short of the others: that shortfall is a gap between its neighbours
    specs = [TrackSpec(100.0), TrackSpec(100.0 + s, 0.0, 0.0, 900.0, backward=True), TrackSpec(100.0 + 2 * s)]
    cmap = _map()
    feed(cmap, *scan(specs))
    (gap,) = cmap.record()["gaps"]
    assert gap["axial_min_mm"] == pytest.approx(900.0, abs=5.0)
    assert gap["axial_max_mm"] == pytest.approx(1000.0, abs=5.0)
    assert gap["area_mm2"] == pytest.approx(100.0 * (W - 30.0), rel=0.15)


def test_first_scan_stop_keeps_what_was_painted_before_it():
    # a recording begun mid-scan: no scan_start, then a scan_stop; the stretch before it was a scan
    poses, _ = scan([TrackSpec(90.0, 0.0, 0.0, 500.0)], boundary="none")
    cmap = _map()
    feed(cmap, poses, [{"t_s": poses[150]["t_s"], "event": "scan_stop"}])
    (tr,) = cmap.record()["tracks"]
    assert tr["axial_max_mm"] == pytest.approx(poses[149]["axial_mm"], abs=3.0)
    assert tr["open"] is False


def test_ended_tracks_drop_their_bands_once_the_next_track_has_ended():
    # a long inspection must not hold every track's per-cell bands: only the last ended
    # track's are still needed (for the overlap of the next one)
    specs = [TrackSpec(100.0 + k * _spacing_deg(10.0), backward=k % 2 == 1) for k in range(5)]
    cmap = _map()
    feed(cmap, *scan(specs, seed=5))
    tracks = cmap.tracks
    assert len(tracks) == 5 and not any(t.open for t in tracks)
    assert [t.axial_band is not None for t in tracks] == [False, False, False, False, True]
    ov = [t["overlap_prev_mm"] for t in cmap.record()["tracks"]]
    assert ov[0] is None and all(o == pytest.approx(10.0, abs=1.0) for o in ov[1:])
    # the next track still measures its overlap against the last one
    more = [TrackSpec(100.0 + 5 * _spacing_deg(10.0), backward=True)]
    poses, events = scan(more, seed=6)
    t0 = cmap.last_pose["t_s"] + 5.0
    feed(cmap, [dict(p, t_s=p["t_s"] + t0) for p in poses], [dict(e, t_s=e["t_s"] + t0) for e in events])
    assert cmap.record()["tracks"][5]["overlap_prev_mm"] == pytest.approx(10.0, abs=1.0)
    assert [t.axial_band is not None for t in cmap.tracks] == [False] * 5 + [True]
