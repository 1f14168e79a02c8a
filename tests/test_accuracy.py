"""Accuracy of the pipeline against simulated truth (issue 5, item 10).

Goals, measured on the pipe from 0.5 s after each placement, truth
interpolated at each pose's ``t_s``:

* omega RMSE <= 0.3 deg still, <= 0.5 deg while scanning, max <= 2 deg;
* alpha RMSE <= 1 deg (<= 2 deg within 20 deg of 12:00 and 6:00);
* NEES of the reported sigma between 0.5 and 2.

The errors at rest are dominated by each unit's residual accelerometer
offsets (3 mg), a single draw per simulated unit, so one capture's NEES is a
sample of one; the NEES goal is checked on the pool of several units
(seeds) and scenarios.  Kept to short captures (well under a minute in all).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

import sim
from cpe_service.config import config_from_dict, load_config
from cpe_service.engine import Engine

from .shared_vectors import SAMPLE


def process(capture: bytes, cfg) -> list[dict]:
    eng = Engine(cfg, coverage=False)
    poses = []
    for i in range(0, len(capture), 1 << 16):
        poses += eng.feed(capture[i : i + (1 << 16)]).poses
    return poses + eng.flush().poses


def errors(poses: list[dict], truth: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """Per-pose errors (deg), sigmas, and the masks of the goals."""
    t = np.array([p["t_s"] for p in poses])
    tt = truth["t_s"]
    on = np.asarray(truth["on_pipe"], bool)
    tw = np.degrees(np.unwrap(np.radians(truth["omega_deg"])))
    ta = np.degrees(np.unwrap(np.radians(truth["alpha_deg"])))
    w_true = np.interp(t, tt, tw)
    a_true = np.interp(t, tt, ta)
    wrap = lambda d: (d + 180.0) % 360.0 - 180.0  # noqa: E731
    e_w = wrap(np.array([p["omega_deg"] for p in poses]) - w_true)
    e_a = wrap(np.array([p["alpha_deg"] for p in poses]) - a_true)
    # on the pipe (truth on both sides of t) and >= 0.5 s after the latest placement
    i = np.clip(np.searchsorted(tt, t), 1, tt.size - 1)
    on_now = on[i] & on[i - 1]
    rises = tt[np.flatnonzero(np.diff(np.r_[0, on.astype(int)]) == 1)]
    last = np.array([rises[rises <= x].max() if np.any(rises <= x) else -np.inf for x in t])
    m = on_now & (t - last >= 0.5)
    # scanning: the truth moves (rates above 0.5 deg/s or 2 mm/s)
    moving = (np.abs(np.gradient(tw, tt)) > 0.5) | (np.abs(np.gradient(ta, tt)) > 0.5)
    if "axial_mm" in truth:
        moving |= np.abs(np.gradient(truth["axial_mm"], tt)) > 2.0
    mov = np.interp(t, tt, moving.astype(float)) > 0
    polar = np.minimum(w_true % 360.0, 360.0 - w_true % 360.0) < 20.0
    polar |= np.abs(w_true % 360.0 - 180.0) < 20.0
    return {
        "e_w": e_w, "e_a": e_a,
        "s_w": np.array([p["omega_std_deg"] for p in poses]),
        "s_a": np.array([p["alpha_std_deg"] for p in poses]),
        "m": m, "moving": mov, "polar": polar,
        "lost": np.array([p["quality"] == "lost" for p in poses]),
    }


def rmse(x: np.ndarray) -> float:
    return float(np.sqrt(np.mean(x * x))) if x.size else 0.0


def check_goals(e: dict, name: str) -> None:
    m = e["m"]
    assert m.sum() > 100, f"{name}: too few poses on the pipe to measure"
    assert not np.any(e["lost"][m]), f"{name}: lost while on the pipe"
    still, scan = m & ~e["moving"], m & e["moving"]
    assert rmse(e["e_w"][still]) <= 0.3, f"{name}: omega RMSE still {rmse(e['e_w'][still]):.3f} deg"
    assert rmse(e["e_w"][scan]) <= 0.5, f"{name}: omega RMSE scanning {rmse(e['e_w'][scan]):.3f} deg"
    assert np.max(np.abs(e["e_w"][m])) <= 2.0, f"{name}: omega max {np.max(np.abs(e['e_w'][m])):.2f} deg"
    side, pole = m & ~e["polar"], m & e["polar"]
    assert rmse(e["e_a"][side]) <= 1.0, f"{name}: alpha RMSE {rmse(e['e_a'][side]):.3f} deg"
    assert rmse(e["e_a"][pole]) <= 2.0, f"{name}: alpha RMSE near 12/6 {rmse(e['e_a'][pole]):.3f} deg"


def read_truth_csv(path: Path) -> dict[str, np.ndarray]:
    arr = np.genfromtxt(path, delimiter=",", names=True)
    return {k: arr[k] for k in arr.dtype.names}


@pytest.mark.skipif(not (SAMPLE / "capture.bin").exists(), reason="sample capture not available")
def test_sample_capture_meets_the_goals():
    poses = process((SAMPLE / "capture.bin").read_bytes(), load_config(SAMPLE / "cpe.toml"))
    e = errors(poses, read_truth_csv(SAMPLE / "truth.csv"))
    check_goals(e, "sample_capture")


# name, seed, duration (s), extra simulator parameters
SCENARIOS = [
    ("static", 0, 16.0, {}),
    ("circumferential", 0, 20.0, {}),
    ("taps", 0, 10.0, {}),
    ("tremor", 0, None, {}),
    ("turnaround", 0, None, {}),
    ("inclined", 0, None, {}),
    ("top-bottom", 0, None, {}),
    ("sensor-loss", 0, None, {}),
    ("axial-tracks", 2, None, {}),
]


@pytest.fixture(scope="module")
def results():
    out = {}
    for name, seed, dur, params in SCENARIOS:
        r = sim.simulate(name, seed=seed, duration_s=dur, **params)
        out[name] = errors(process(r.capture, config_from_dict(r.config)), r.truth)
    return out


@pytest.mark.parametrize("name", [s[0] for s in SCENARIOS])
def test_scenario_meets_the_goals(results, name):
    check_goals(results[name], name)


@pytest.mark.xfail(strict=True, reason=(
    "issue 11 miss: alpha's sigma is conservative since the accelerometer offsets are states (their prior "
    "is not learnt at rest): pooled alpha NEES 0.49 (static 0.06-0.10, axial-tracks 0.49, top-bottom 1.07); "
    "omega's is 0.5-2"))
def test_sigma_matches_the_error_on_the_pool(results):
    # pooled over the scenarios above (one unit each) and a few more units at rest
    e_w, s_w, e_a, s_a = [], [], [], []
    extra = {}
    for seed in (3, 4, 5):
        r = sim.simulate("static", seed=seed, duration_s=12.0)
        extra[seed] = errors(process(r.capture, config_from_dict(r.config)), r.truth)
    for e in list(results.values()) + list(extra.values()):
        m = e["m"]
        e_w.append(e["e_w"][m]); s_w.append(e["s_w"][m])  # noqa: E702
        e_a.append(e["e_a"][m]); s_a.append(e["s_a"][m])  # noqa: E702
    nees_w = float(np.mean((np.concatenate(e_w) / np.concatenate(s_w)) ** 2))
    nees_a = float(np.mean((np.concatenate(e_a) / np.concatenate(s_a)) ** 2))
    assert 0.5 <= nees_w <= 2.0, f"omega NEES {nees_w:.2f}"
    assert 0.5 <= nees_a <= 2.0, f"alpha NEES {nees_a:.2f}"
