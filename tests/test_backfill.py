"""Placement back-fill (issue 12): a track is painted from where the array touched the pipe.

The gyroscope carries the acquired pose back over the updates between the
contact and the acquisition (cpe_service.estimation.backfill); the back-filled
poses go into the coverage map and ``cpe process --smooth``'s poses (flag
``backfill``) and never into the published stream.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

import sim
from cpe_service.config import config_from_dict
from cpe_service.contact.geometry import Pipe, Probe
from cpe_service.engine import Engine
from cpe_service.estimation.backfill import PlacementRecorder, PlacementWindow, Update
from cpe_service.estimation.model import RateMap

DEG = math.pi / 180.0


def _run(capture: bytes, cfg, smooth="lag"):
    eng = Engine(cfg, smooth=smooth)
    poses, events = [], []
    maps_in: list[dict] = []
    real = eng.coverage.update

    def spy(p, e):  # what the coverage map is given
        maps_in.extend(p)
        return real(p, e)

    eng.coverage.update = spy
    for i in range(0, len(capture), 1 << 16):
        out = eng.feed(capture[i : i + (1 << 16)])
        poses += out.poses
        events += out.events
    out = eng.flush()
    return eng, poses + out.poses, events + out.events, maps_in


def test_carry_turns_back_by_the_gyroscope():
    rm = RateMap(Probe.from_mm(60, 80), Pipe.from_mm(507))
    g, _ = rm.matrix(0.1)
    w = g @ np.array([0.2, -0.05])  # omega_dot 0.2 rad/s, alpha_dot -0.05 rad/s
    ups = [Update(1.0 + 0.01 * k, w, 0.001 * k, k, True, 1, {}, seq=10 + k) for k in range(20)]
    win = PlacementWindow(ups, w, 1.2, rm, 1e-8, 1e-6, 0.003, 0.2535, False)
    om, al, var = win.carry(1.0, 0.1, np.diag([1e-6, 1e-5]))
    back = 1.2 - np.array([u.t_s for u in ups])
    np.testing.assert_allclose(om, 1.0 - 0.2 * back, atol=2e-4)  # alpha moves a little: G changes with it
    np.testing.assert_allclose(al, 0.1 + 0.05 * back, atol=2e-6)
    assert np.all(np.diff(var[:, 0]) < 0)  # the further back, the wider
    poses = win.poses(1.0, 0.1, np.diag([1e-6, 1e-5]), 5 * DEG, first_seq=30, t_offset_s=100.0, seq_offset=5)
    assert [p["seq"] for p in poses] == [15 + k for k in range(20)]
    assert poses[0]["t_s"] == pytest.approx(101.0) and poses[0]["flags"] == ["backfill"] and poses[0]["on_pipe"]
    assert poses[3]["axial_mm"] == pytest.approx(3.0) and poses[3]["encoder_ticks"] == 3
    # the first placement published nothing before it: the numbers before the acquisition's
    first = PlacementWindow([replace(u, seq=None) for u in ups], w, 1.2, rm, 1e-8, 1e-6, 0.003, 0.2535, False)
    assert [p["seq"] for p in first.poses(1.0, 0.1, np.diag([1e-6, 1e-5]), 5 * DEG, first_seq=0)] == list(range(-20, 0))


def test_recorder_window_from_the_contact_or_the_calm_run():
    rec = PlacementRecorder(100.0)
    for k in range(300):  # more than MAX_BACKFILL_S: the oldest go
        rec.add(Update(0.01 * k, None, None, None, False, None, {}))
    ups = rec.window(2.5, None)
    assert ups[0].t_s == pytest.approx(2.5) and len(ups) == 50
    assert rec.window(None, 5) == []  # handed over once
    for k in range(10):
        rec.add(Update(0.01 * k, None, None, None, False, None, {}))
    assert [u.t_s for u in rec.window(None, 3)] == pytest.approx([0.07, 0.08, 0.09])


@pytest.fixture(scope="module")
def serpentine():
    res = sim.simulate("serpentine", seed=0, duration_s=21.0)  # the first track, a lift, the second placement
    return res, config_from_dict(res.config)


def _touch_downs(truth):
    on = np.asarray(truth["on_pipe"]).astype(bool)
    k = np.flatnonzero(on[1:] & ~on[:-1]) + 1
    return truth["t_s"][k], truth["axial_mm"][k]


@pytest.mark.parametrize("smooth", ["lag", "full"])
def test_placements_are_painted_from_the_contact(serpentine, smooth):
    res, cfg = serpentine
    eng, poses, events, maps_in = _run(res.capture, cfg, smooth)
    contacts = [e["t_s"] for e in events if e["event"] == "contact" and e["value"] == 1]
    placed = [e["t_s"] for e in events if e["event"] == "placed"]
    assert len(contacts) == len(placed) == 2
    fill = [p for p in maps_in if "backfill" in p["flags"]]
    t_down, x_down = _touch_downs(res.truth)
    for tc, ta, td in zip(contacts, placed, t_down):
        mine = [p for p in fill if tc - 1e-6 <= p["t_s"] < ta]
        assert mine and mine[0]["t_s"] - tc < 0.011 and ta - mine[-1]["t_s"] < 0.011  # contact .. acquisition
        assert abs(tc - td) < 0.02
        # the back-filled poses are right: the truth at their instants
        t = np.array([p["t_s"] for p in mine])
        w_true = np.interp(t, res.truth["t_s"], res.truth["omega_deg"])
        assert np.max(np.abs(np.array([p["omega_deg"] for p in mine]) - w_true)) < 0.5
        # the heading is carried from the acquisition's: its error stays what the acquisition's was
        a_err = np.array([p["alpha_deg"] for p in mine]) - np.interp(t, res.truth["t_s"], res.truth["alpha_deg"])
        start = next(p for p in maps_in if abs(p["t_s"] - ta) < 1e-6 and "backfill" not in p["flags"])
        a0 = start["alpha_deg"] - float(np.interp(ta, res.truth["t_s"], res.truth["alpha_deg"]))
        assert np.max(np.abs(a_err - a0)) < 0.5
    # the map is given the back-fill in time order, in place of the lost poses of those instants
    ts = [p["t_s"] for p in maps_in]
    assert ts == sorted(ts) and len(set(ts)) == len(ts)
    assert not any(p["quality"] == "lost" and contacts[1] <= p["t_s"] < placed[1] for p in maps_in)
    # each track painted from its touch-down (the first track's set down in motion at axial 0 too)
    rec = eng.coverage_record()
    starts = [rec["tracks"][0]["axial_min_mm"], rec["tracks"][1]["axial_max_mm"]]
    assert abs(starts[0] - x_down[0]) <= 5.0 and abs(starts[1] - x_down[1]) <= 5.0, (starts, x_down)
    # the published stream stays causal: no back-fill, times and seq increasing
    assert not any("backfill" in p["flags"] for p in poses)
    assert all(b["t_s"] > a["t_s"] and b["seq"] == a["seq"] + 1 for a, b in zip(poses, poses[1:]))
    if smooth == "full":
        s = eng.session_poses
        assert [p for p in s if "backfill" in p["flags"]] == fill
        assert all(b["t_s"] > a["t_s"] and b["seq"] == a["seq"] + 1 for a, b in zip(s, s[1:]))
        assert s[0]["seq"] < 0 and "backfill" in s[0]["flags"]  # before the first placement's acquisition


def test_without_back_fill_the_track_starts_at_the_acquisition(serpentine):
    res, _ = serpentine
    tree = {**res.config, "coverage": {**res.config.get("coverage", {}), "backfill": False, "smooth_lag_s": 0.0}}
    eng, _, events, maps_in = _run(res.capture, config_from_dict(tree))
    assert not any("backfill" in p["flags"] for p in maps_in)
    _, x_down = _touch_downs(res.truth)
    rec = eng.coverage_record()
    assert rec["tracks"][1]["axial_max_mm"] < x_down[1] - 5.0  # painted late: 0.2 s of pushing is lost


def test_without_a_contact_switch_the_calm_run_is_back_filled():
    from sim import scenarios
    from sim.__init__ import generator  # noqa: PLC0415

    scn = scenarios.build("serpentine", seed=0, duration_s=21.0)
    scn.device = replace(scn.device, contact_switch=False)
    capture, truth = generator(scn, 0).run(scn.duration_s)
    eng, poses, events, maps_in = _run(capture, config_from_dict(scn.config))
    assert not any(e["event"] == "contact" for e in events)
    placed = [e["t_s"] for e in events if e["event"] == "placed"]
    assert placed
    settle = float(eng.config["estimator"]["settle_s"])
    for ta in placed:
        mine = [p for p in maps_in if "backfill" in p["flags"] and ta - settle - 0.02 <= p["t_s"] < ta]
        assert 0.1 <= ta - mine[0]["t_s"] <= settle + 0.011
