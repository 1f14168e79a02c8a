"""The integrity and availability metrics (benchmarks/_common.py) on hand-made truth and poses."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

from cpe_service.contact.geometry import Pipe, Probe

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))

import _common as bc  # noqa: E402

PROBE, PIPE = Probe.from_mm(60.0, 80.0), Pipe.from_mm(507.0)


def truth(t, omega, alpha, on_pipe, on_model=None, up=None):
    n = len(t)
    tr = {"t_s": t, "omega_deg": omega, "alpha_deg": alpha, "axial_mm": np.zeros(n), "on_pipe": on_pipe,
          "on_model": on_pipe if on_model is None else on_model}
    if up is None:
        up = bc.pose_up(alpha, omega, PROBE, PIPE)
    tr.update(up_x=up[:, 0], up_y=up[:, 1], up_z=up[:, 2])
    return tr


def poses(t, omega, alpha, std_w=0.2, std_a=1.0, quality="ok"):
    n = len(t)
    q = np.array([quality] * n, dtype=object) if isinstance(quality, str) else np.asarray(quality, dtype=object)
    return {"t_s": t, "omega_deg": np.asarray(omega, float), "alpha_deg": np.asarray(alpha, float),
            "omega_std_deg": np.full(n, std_w), "alpha_std_deg": np.full(n, std_a), "lost": q == "lost",
            "claimed": (q == "ok") | (q == "degraded"), "quality": q}


def test_pose_up_is_the_small_probe_formula_and_angles():
    a, w = np.array([0.0, 90.0, 30.0]), np.array([90.0, 45.0, 0.0])
    up = bc.pose_up(a, w, Probe.from_mm(1.0, 1.0), Pipe.from_mm(500.0))
    ar, wr = np.radians(a), np.radians(w)
    np.testing.assert_allclose(up, np.stack([np.sin(ar) * np.sin(wr), np.cos(ar) * np.sin(wr), np.cos(wr)], -1), atol=3e-3)  # the 1 mm probe pitches 0.11 deg
    assert bc.angle_between_deg(np.array([[0, 0, 1.0]]), np.array([[0, np.sin(1e-6), np.cos(1e-6)]]))[0] == pytest.approx(
        np.degrees(1e-6), rel=1e-6)
    assert bc.up_sigma_deg(np.array([90.0]), np.array([0.3]), np.array([0.4]))[0] == pytest.approx(0.5)


def test_integrity_counts_errors_beyond_three_sigma():
    t = np.arange(0, 10, 0.01)
    w, a = np.full(len(t), 100.0), np.zeros(len(t))
    tr = truth(t, w, a, np.ones(len(t), bool))
    e = np.where(np.arange(len(t)) % 10 == 0, 0.7, 0.1)  # one pose in ten 3.5 sigma off
    est = poses(t, w + e, a)
    i = bc.integrity(est, tr, PROBE, PIPE)
    assert i.n_claimed == len(t) and i.fraction == pytest.approx(0.9)
    assert i.worst_deg == pytest.approx(0.7)
    est["quality"][::10] = "lost"
    est["claimed"] = (est["quality"] == "ok") | (est["quality"] == "degraded")
    assert bc.integrity(est, tr, PROBE, PIPE).fraction == 1.0  # the bad ones said so


def test_off_the_model_the_orientation_must_match_too():
    t = np.arange(0, 4, 0.01)
    w, a = np.full(len(t), 90.0), np.zeros(len(t))
    rocked = (t > 1) & (t < 3)
    # rocked 3 deg about body x: the truth's up is the pose's at omega + 3, M stays at omega = 90
    up = bc.pose_up(a, w + np.where(rocked, 3.0, 0.0), PROBE, PIPE)
    tr = truth(t, w, a, np.ones(len(t), bool), ~rocked, up)
    held = bc.integrity(poses(t, w, a, std_a=0.3), tr, PROBE, PIPE)  # keeps the pose: position right, body wrong
    assert held.n_off_model == rocked.sum() and held.n_off_model_within == 0
    gravity = bc.integrity(poses(t, w + np.where(rocked, 3.0, 0.0), a, std_a=0.3), tr, PROBE, PIPE)  # follows gravity
    assert gravity.n_off_model_within == 0 and gravity.up_fraction == 1.0
    wide = bc.integrity(poses(t, w + np.where(rocked, 3.0, 0.0), a, std_w=1.5), tr, PROBE, PIPE)  # sigma says so
    assert wide.fraction == 1.0


def test_no_pipe_every_claimed_pose_is_wrong():
    t = np.arange(0, 2, 0.01)
    nan = np.full(len(t), np.nan)
    up = np.tile([0.0, 0.0, 1.0], (len(t), 1))
    tr = truth(t, nan, nan, np.zeros(len(t), bool), up=up)
    est = poses(t, np.zeros(len(t)), np.zeros(len(t)), std_w=5.0, std_a=90.0)
    i = bc.integrity(est, tr, PROBE, PIPE)
    assert i.fraction == 0.0 and i.n_no_pipe == len(t) and i.up_fraction == 1.0
    assert np.isnan(bc.integrity(poses(t, nan, nan, quality="lost"), tr, PROBE, PIPE).fraction)


def test_availability_on_three_contacts_after_placement():
    t = np.arange(0, 10, 0.01)
    model = ~((t >= 4) & (t < 6))  # rocked 4..6 s: a placement again at 6 s
    tr = truth(t, np.full(len(t), 100.0), np.zeros(len(t)), np.ones(len(t), bool), model)
    q = np.where((t >= 6) & (t < 6.4), "lost", "ok")  # re-acquires within the 0.5 s grace
    av = bc.availability(poses(t, np.full(len(t), 100.0), np.zeros(len(t)), quality=q), tr)
    assert av.fraction == 1.0
    assert av.n == int(np.sum(model & ~((t < 0.5) | ((t >= 6) & (t < 6.5)))))
    q = np.where((t >= 7) & (t < 8), "lost", "ok")
    assert bc.availability(poses(t, np.full(len(t), 100.0), np.zeros(len(t)), quality=q), tr).fraction < 0.9


def test_nees_pool():
    a = bc.nees_terms(np.ones(10), np.ones(10), np.zeros(10), np.ones(10))
    b = bc.nees_terms(np.full(10, 3.0), np.ones(10), np.zeros(10), np.ones(10))
    assert bc.pooled_nees([a, b]) == pytest.approx((1 + 9) / 2 / 2)
