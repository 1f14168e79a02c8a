"""The benchmark metrics (benchmarks/_common.py) on hand-made truth and estimates."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))

import _common as bc  # noqa: E402


def make_truth():
    t = np.arange(0, 10, 0.01)
    omega = np.mod(350 + 5 * t, 360)  # crosses 0 at t = 2
    alpha = np.where(t < 5, 179.0 + 0.5 * t, -180 + 0.5 * (t - 2))  # wraps through +-180
    on = ~((t >= 4) & (t < 6))  # lifted 4..6 s
    return {"t_s": t, "omega_deg": omega, "alpha_deg": bc.wrap180(alpha), "axial_mm": 0 * t, "on_pipe": on.astype(float)}


def test_wrap_and_interpolation_across_wraps():
    assert bc.wrap180([190, -190, 0, 359.5]).tolist() == [-170, 170, 0, -0.5]
    truth = make_truth()
    tr = bc.truth_at(truth, np.array([1.995, 2.005]))
    assert tr["omega_deg"][0] == pytest.approx(359.975, abs=1e-6)
    assert tr["omega_deg"][1] == pytest.approx(0.025, abs=1e-6)


def test_placements_and_mask():
    truth = make_truth()
    assert bc.placement_times(truth).tolist() == pytest.approx([0.0, 6.0])
    t = np.array([0.3, 0.6, 4.5, 6.2, 6.6])
    assert bc.evaluation_mask(truth, t).tolist() == [False, True, False, False, True]


def test_accuracy_of_a_known_error():
    truth = make_truth()
    t = np.arange(0, 10, 0.01) + 0.005
    tr = bc.truth_at(truth, t)
    rng = np.random.default_rng(0)
    e_w = rng.normal(0, 0.2, len(t))
    est = {
        "t_s": t,
        "omega_deg": np.mod(tr["omega_deg"] + e_w, 360),
        "alpha_deg": bc.wrap180(tr["alpha_deg"] + 1.0),  # constant 1 deg heading error
        "omega_std_deg": np.full(len(t), 0.2),
        "alpha_std_deg": np.full(len(t), 1.0),
        "lost": np.zeros(len(t), dtype=bool),
    }
    acc = bc.accuracy(est, truth)
    assert acc.omega.rmse == pytest.approx(0.2, rel=0.1)
    assert acc.alpha_all.rmse == pytest.approx(1.0, abs=1e-6)
    assert acc.nees == pytest.approx(1.0, rel=0.1)
    assert acc.omega_scan.n == acc.omega.n  # omega turns at 5 deg/s throughout
    assert bc.misses(acc) == []
    est["omega_std_deg"] = np.full(len(t), 0.02)
    assert any(m.startswith("NEES") for m in bc.misses(bc.accuracy(est, truth)))


def test_lost_and_poles_split():
    truth = make_truth()
    t = np.arange(0.6, 3.9, 0.01)
    tr = bc.truth_at(truth, t)
    lost = t > 3.0
    est = {"t_s": t, "omega_deg": np.where(lost, np.nan, tr["omega_deg"]), "alpha_deg": tr["alpha_deg"] + 3.0,
           "omega_std_deg": np.ones(len(t)), "alpha_std_deg": np.ones(len(t)), "lost": lost}
    acc = bc.accuracy(est, truth)
    assert acc.lost_fraction == pytest.approx(lost.mean(), abs=0.01)
    # omega is 353..5 deg: every sample lies within 20 deg of 12:00
    assert acc.alpha.n == 0 and acc.alpha_poles.rmse == pytest.approx(3.0)
    assert any(m.startswith("a_rmse_12/6") for m in bc.misses(acc))


def test_table_formats():
    text = bc.table(["name", "x"], [["a", 1.234], ["bb", float("nan")]])
    assert text.splitlines()[2] == "a     1.23" and text.splitlines()[3] == "bb       -"


def test_axis_error_injection_through_the_calibration_keys():
    import error_analysis as ea

    from cpe_service.config import config_from_dict

    m0 = np.array([[1.01, 0.002, 0.0], [0.002, 0.99, 0.001], [0.0, 0.001, 1.0]])
    tree = {"sensors": {"s0": {"accel_matrix": m0.tolist(), "accel_bias_mps2": [0.1, -0.2, 0.05]}}}
    raw = np.array([1.0, 2.0, 9.5])
    base = config_from_dict(tree).sensors["s0"]
    ref = base.accel_matrix @ (raw - base.accel_bias_mps2)
    for axis in range(3):
        s = config_from_dict(ea.with_axis_error(tree, "s0", axis, "bias", 0.01, 9.80665)).sensors["s0"]
        diff = s.accel_matrix @ (raw - s.accel_bias_mps2) - ref
        assert np.allclose(diff, np.eye(3)[axis] * 0.0980665)
        s = config_from_dict(ea.with_axis_error(tree, "s0", axis, "scale", 0.02, 9.80665)).sensors["s0"]
        got = s.accel_matrix @ (raw - s.accel_bias_mps2)
        assert np.allclose(got, ref * (1 + 0.02 * np.eye(3)[axis]))
    assert tree["sensors"]["s0"]["accel_bias_mps2"] == [0.1, -0.2, 0.05]  # the input is not changed
