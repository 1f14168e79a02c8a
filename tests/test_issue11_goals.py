"""Issue 11's goals per scenario: integrity, availability, heading, and omega no worse than today.

Every scenario of the library that puts a probe on a pipe (and the bare IMU,
which has none) runs through the Engine as ``cpe process`` does, at a short
duration, and is scored with ``benchmarks/_common.py`` (definitions there):

* integrity: >= 99 % of the poses published ``ok``/``degraded`` lie within
  3 sigma of the truth (off the model the pose's up vector too; with no pipe
  every claimed pose is wrong);
* availability: >= 98 % of the poses claimed on three contacts, >= 0.5 s after
  a placement (not asked of a unit CPE should refuse);
* heading: alpha RMSE <= 1 deg away from 12:00/6:00, <= 2 deg within 20 deg of
  them, max <= 5 deg;
* omega: RMSE still and scanning no worse than today's (``TODAY``, measured
  on these very captures) + 0.05 deg;
* NEES pooled over the scenarios 0.5..2.

The goals today's estimator misses are marked ``xfail(strict=True)``: the
estimator work of issue 11 removes a marker when it meets that goal (a strict
xfail that passes fails the suite, so the table below stays true).
"""

from __future__ import annotations

import math
import sys
from pathlib import Path

import numpy as np
import pytest

import sim
from cpe_service.config import config_from_dict

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))

import _common as bc  # noqa: E402

# name, seed, duration (s; None: the scenario's own)
SCENARIOS = [
    ("static", 0, 16.0),
    ("axial-tracks", 2, None),
    ("circumferential", 0, 20.0),
    ("taps", 0, 10.0),
    ("tremor", 0, None),
    ("turnaround", 0, None),
    ("inclined", 0, None),
    ("thesis-rig", 0, 20.0),
    ("top-bottom", 0, None),
    ("sensor-loss", 0, None),
    ("corrupt", 0, 15.0),
    ("crawler-1rev", 0, None),
    ("crawler-raster", 0, 30.0),
    ("rocking", 0, 20.0),
    ("twist", 0, 18.0),
    ("slide", 0, 24.0),
    ("partly-lifted", 0, 20.0),
    ("bare-imu", 0, 15.0),
    ("heading-swing", 0, None),
    ("top-tracks", 0, None),
    ("clock-sweep", 0, 20.0),
    ("uncalibrated", 0, 12.0),
]
#: Units CPE should refuse: no availability asked, not in the NEES pool.
REFUSE = {"uncalibrated"}
#: Today's omega RMSE (still, scanning; deg) on these captures (main at fbc6d57); NaN: no such samples.
TODAY: dict[str, tuple[float, float]] = {
    "static": (0.1535, math.nan),
    "axial-tracks": (0.1111, 0.1187),
    "circumferential": (0.0266, 0.0573),
    "taps": (0.0470, math.nan),
    "tremor": (0.1502, 0.1404),
    "turnaround": (0.0743, math.nan),
    "inclined": (0.0847, 0.0336),
    "thesis-rig": (0.1250, math.nan),
    "top-bottom": (0.2791, 0.3299),
    "sensor-loss": (0.0938, 0.0809),
    "corrupt": (0.0903, 0.0570),
    "crawler-1rev": (0.0957, 0.0519),
    "crawler-raster": (0.1501, 0.1090),
    "rocking": (0.1033, math.nan),
    "twist": (0.1287, 0.1888),
    "slide": (0.0610, 0.0761),
    "partly-lifted": (0.0821, math.nan),
    "heading-swing": (8.5533, 6.7492),
    "top-tracks": (0.2575, 0.2576),
    "clock-sweep": (0.2576, 0.2623),
}

WIP = "issue 11 miss, measured (the reasons are the comments in XFAIL)"
#: (scenario, goal) pairs today's estimator misses.
XFAIL: set[tuple[str, str]] = {
    # integrity today (share of claimed poses within 3 sigma, on these captures)
    # 0 %: 656 poses claimed on a pipe that is not there, the first rest (held still, no contact
    # switch, no encoder: gravity alone cannot tell it from a placement) and the later rests
    # whose orientation happens to lie within the carried orientation's tolerance of a pose
    ("bare-imu", "integrity"),
    # omega at 12:00 at rest before and after the +-60 deg sweeps, 0.31 deg against 0.24 + 0.05 (accuracy.py);
    # with the unit's accelerometer offsets zeroed 0.16: the residual scale error (0.2 % on s0's y axis: 0.018
    # m/s^2 at +-60 deg) reads as an offset that changes with the clock angle, and the offset states (no scale
    # states) cannot learn the zero-g offset under it
    ("clock-sweep", "omega"),
}


def _run(name: str, seed: int, duration: float | None) -> dict:
    res = sim.simulate(name, seed=seed, duration_s=duration)
    cfg = config_from_dict(res.config)
    poses, _ = bc.run_engine(res.capture, cfg)
    est = bc.pose_arrays(poses)
    return {
        "acc": bc.accuracy(est, res.truth),
        "integ": bc.integrity(est, res.truth, cfg.probe(), cfg.pipe()),
        "avail": bc.availability(est, res.truth),
    }


@pytest.fixture(scope="module")
def results() -> dict[str, dict]:
    return {name: _run(name, seed, dur) for name, seed, dur in SCENARIOS}


def _cases(goal: str, skip: set[str] = frozenset()):
    for name, _, _ in SCENARIOS:
        if name in skip:
            continue
        marks = [pytest.mark.xfail(strict=True, reason=WIP)] if (name, goal) in XFAIL else []
        yield pytest.param(name, marks=marks, id=name)


@pytest.mark.parametrize("name", list(_cases("integrity")))
def test_claimed_poses_lie_within_three_sigma(results, name):
    i = results[name]["integ"]
    if i.n_claimed == 0:
        return  # nothing claimed: nothing wrong claimed (availability says whether that is right)
    assert i.fraction >= bc.GOALS_11["integrity_min"], (
        f"{name}: {100 * i.fraction:.1f} % of {i.n_claimed} claimed poses within 3 sigma "
        f"({i.n_off_model} claimed off the model, {i.n_no_pipe} with no pipe; worst {i.worst_deg:.2f} deg)")


@pytest.mark.parametrize("name", list(_cases("availability", REFUSE | {"bare-imu"})))
def test_poses_are_published_on_three_contacts(results, name):
    a = results[name]["avail"]
    assert a.n > 100, f"{name}: too few settled samples on three contacts to measure"
    assert a.fraction >= bc.GOALS_11["availability_min"], f"{name}: {100 * a.fraction:.1f} % of {a.n} claimed"


@pytest.mark.parametrize("name", list(_cases("heading", REFUSE | {"bare-imu"})))
def test_heading_goals(results, name):
    acc = results[name]["acc"]
    g = bc.GOALS_11
    for stat, goal, what in ((acc.alpha.rmse, g["alpha_rmse_deg"], "RMSE"),
                             (acc.alpha_poles.rmse, g["alpha_rmse_poles_deg"], "RMSE within 20 deg of 12:00/6:00"),
                             (acc.alpha_all.max, g["alpha_max_deg"], "max")):
        assert not stat > goal, f"{name}: alpha {what} {stat:.2f} deg > {goal:g}"


@pytest.mark.parametrize("name", list(_cases("omega", REFUSE | {"bare-imu"})))
def test_omega_no_worse_than_today(results, name):
    acc = results[name]["acc"]
    slack = bc.GOALS_11["omega_rmse_slack_deg"]
    for now, today, what in ((acc.omega_still.rmse, TODAY[name][0], "still"), (acc.omega_scan.rmse, TODAY[name][1], "scanning")):
        if math.isfinite(today):
            assert now <= today + slack, f"{name}: omega RMSE {what} {now:.3f} deg, today {today:.3f}"


@pytest.mark.xfail(("pool", "nees") in XFAIL, strict=True, reason=WIP)
def test_nees_pooled_over_the_scenarios(results):
    terms = [r["acc"].nees_terms for n, r in results.items() if n not in REFUSE and r["acc"].nees_terms is not None]
    q = bc.pooled_nees(terms)
    assert bc.GOALS_11["nees_min"] <= q <= bc.GOALS_11["nees_max"], f"pooled NEES {q:.2f}"


def test_scores_are_measured(results):
    # the goals above are not judged on empty sets
    for name, r in results.items():
        if name in REFUSE | {"bare-imu"}:
            continue
        assert r["acc"].n > 100 and r["integ"].n_claimed > 100, name
    assert results["bare-imu"]["integ"].n_no_pipe == results["bare-imu"]["integ"].n_claimed
    assert np.isfinite(results["rocking"]["integ"].up_fraction)
