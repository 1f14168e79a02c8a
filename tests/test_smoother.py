"""The RTS smoother (cpe_service.estimation.smoother) against filterpy's, and what it keeps."""

import math

import numpy as np
import pytest
from filterpy.kalman import MerweScaledSigmaPoints, UnscentedKalmanFilter

from cpe_service.contact.geometry import Pipe, Probe
from cpe_service.contact.mounts import PRESETS
from cpe_service.estimation.model import DIM_X, PoseFilter
from cpe_service.estimation.smoother import FilterHistory, Smoothed, rts, smoothed_poses
from cpe_service.estimation.ukf import _sigma_subtract, circular_ut, residual_x, state_add, state_mean
from cpe_service.records import make_pose

PROBE, PIPE = Probe.from_mm(60, 80), Pipe.from_mm(507)
MOUNTS = {0: PRESETS["identity"], 1: PRESETS["galperin-45-45"]}


def _run_segment(n: int, omega: float, alpha: float, rates: np.ndarray, seed: int = 1):
    """A PoseFilter over n predictions with accelerometer updates, recorded as the tracker
    records it: (history, the filter, Q, truth)."""
    rng = np.random.default_rng(seed)
    pf = PoseFilter(PROBE, PIPE, MOUNTS)
    pf.initialize(omega, alpha, np.diag([1e-4, 4e-3]))
    q = np.diag([1e-8, 1e-8, 1e-5, 1e-5, 1e-9, 1e-9])
    pf.ukf.Q = q
    hist = FilterHistory(None, 100.0)
    hist.start(pf.consider)
    hist.tail(0.0, pf.x.copy(), pf.P.copy())
    truth = np.array([omega, alpha])
    for k in range(n):
        x0, p0 = pf.x.copy(), pf.P.copy()
        pf.ukf.predict(dt=0.01, UT=circular_ut, rates=rates)
        hist.link(0.01 * k, x0, p0, pf.x.copy(), pf.P.copy(), pf.cross_covariance())
        truth = truth + 0.01 * rates
        h = pf.measure(pf.ukf.sigmas_f, (0, 1))
        zt = pf.measure(np.concatenate([truth, np.zeros(4)])[None, :], (0, 1))[0]
        pf.update(zt + rng.normal(0, 0.05, 6), (0, 1), np.full(6, 0.05**2), force=True)
        hist.tail(0.01 * (k + 1), pf.x.copy(), pf.P.copy())
        del h
    return hist, pf, q


@pytest.mark.parametrize("omega, alpha", [(0.3, 0.2), (2 * math.pi - 0.002, math.pi - 0.004), (0.001, -math.pi + 0.003)])
def test_rts_matches_filterpy_rts_smoother(omega, alpha):
    rates = np.array([0.15, -0.25])  # across the wraps of omega and alpha within the segment
    hist, pf, q = _run_segment(40, omega, alpha, rates)
    seg = hist._segments[0]
    t, x, p, xp, pp, c = seg.arrays()
    xs, ps = rts(x, p, xp, pp, c, seg.tail[1], seg.tail[2])
    # filterpy recomputes the sigma points from each stored posterior (same fx, Q and UT)
    points = MerweScaledSigmaPoints(DIM_X, alpha=1.0, beta=2.0, kappa=0.0, subtract=_sigma_subtract)
    ref = UnscentedKalmanFilter(
        dim_x=DIM_X, dim_z=6, dt=0.01, hx=None, fx=lambda s, dt: PoseFilter._fx(s, dt, rates=rates), points=points,
        x_mean_fn=state_mean, residual_x=residual_x, state_add=state_add,
    )
    ref.Q = q
    xf = np.concatenate([x, seg.tail[1][None]])
    pfs = np.concatenate([p, seg.tail[2][None]])
    rx, rp, _ = ref.rts_smoother(xf, pfs, dts=0.01, UT=circular_ut)
    d = xs - rx
    d[:, :2] = (d[:, :2] + math.pi) % (2 * math.pi) - math.pi  # filterpy does not wrap its result
    assert np.max(np.abs(d)) < 1e-12
    assert np.max(np.abs(ps - rp)) < 1e-12
    # the smoother knows more than the filter: the angles' variance never grows
    assert np.all(ps[:, 0, 0] <= pfs[:, 0, 0] + 1e-15) and np.all(ps[:, 1, 1] <= pfs[:, 1, 1] + 1e-15)
    assert ps[0, 0, 0] < 0.5 * pfs[0, 0, 0]


def test_cross_covariance_is_the_sigma_points_one():
    pf = PoseFilter(PROBE, PIPE, MOUNTS)
    pf.initialize(0.5, 0.1, np.diag([1e-4, 1e-3]))
    pf.ukf.Q = np.eye(DIM_X) * 1e-9
    x0, p0 = pf.x.copy(), pf.P.copy()
    pf.ukf.predict(dt=0.01, UT=circular_ut, rates=np.array([0.1, 0.0]))
    c = pf.cross_covariance()
    # this process is linear (x' = F x + B u): C = P F^T
    f = np.eye(DIM_X)
    f[0:2, 2:4] = 0.005 * np.eye(2)
    f[0:2, 4:6] = -0.005 * np.eye(2)
    f[2:4, 2:4] = 0.0
    f[2:4, 4:6] = -np.eye(2)
    np.testing.assert_allclose(c, p0 @ f.T, atol=1e-15)
    del x0


def test_ring_keeps_the_same_smoothed_values_as_the_whole_segment():
    rates = np.array([0.05, 0.02])
    full, _, _ = _run_segment(60, 1.0, 0.3, rates)
    ring = FilterHistory(0.2, 100.0)  # 22 links
    seg = full._segments[0]
    ring.start()
    t, x, p, xp, pp, c = seg.arrays()
    for i in range(len(t)):
        ring.link(t[i], x[i], p[i], xp[i], pp[i], c[i])
    ring.tail(*seg.tail)
    a, b = full.smooth(), ring.smooth()
    assert len(b) == 23 and len(a) == 61
    # the backward pass from the tail only ever looks forward: the ring's rows are the full pass's
    np.testing.assert_allclose(b.x, a.x[-23:], atol=1e-14)
    np.testing.assert_allclose(b.p, a.p[-23:], atol=1e-14)
    # from a time on: only those rows
    c3 = full.smooth(t_from=0.5)
    assert c3.t_s[0] == pytest.approx(0.5) and len(c3) == 11


def test_a_link_after_the_tail_dangles_and_segments_stay_apart():
    h = FilterHistory(None, 100.0)
    x, p = np.zeros(2), np.eye(2)
    c = 0.5 * np.eye(2)
    h.start()
    h.tail(0.0, x, p)
    h.link(0.0, x, p, x, 2 * p, c)
    h.tail(0.01, x + 0.1, 0.5 * p)
    h.link(0.01, x + 0.1, 0.5 * p, x + 0.1, p, c)  # predicted, then lifted before the update
    h.end()
    h.start()
    h.tail(1.0, x + 1.0, p)
    sm = h.smooth()
    np.testing.assert_allclose(sm.t_s, [0.0, 0.01, 1.0])
    # smoothed back from the first segment's tail (x = 0.1): G = C (P^-)^-1 = 0.25
    np.testing.assert_allclose(sm.x[0], [0.025, 0.025])
    np.testing.assert_allclose(sm.x[2], [1.0, 1.0])


def test_consider_states_are_not_smoothed():
    x = np.zeros((1, 3))
    p = np.eye(3)[None]
    c = 0.5 * np.eye(3)[None]
    xs, ps = rts(x, p, x, 2 * np.eye(3)[None], c, np.array([1.0, 1.0, 1.0]), np.eye(3), consider=(2,))
    np.testing.assert_allclose(xs[0], [0.25, 0.25, 0.0])
    assert ps[0, 2, 2] == 1.0 and ps[0, 0, 0] < 1.0


def test_smoothed_poses_keep_what_the_reporter_added():
    pose = make_pose(t_s=1.0, seq=7, omega_rad=0.5, alpha_rad=0.1, omega_std_rad=math.radians(0.5),
                     alpha_std_rad=math.radians(1.0), radius_m=0.2535, quality="ok", flags=["x"], axial_m=0.1,
                     encoder_ticks=10, on_pipe=True)
    off = make_pose(t_s=1.01, seq=8, omega_rad=0.5, alpha_rad=0.1, omega_std_rad=0.1, alpha_std_rad=0.1,
                    radius_m=0.2535, quality="lost", on_pipe=False)
    pf = np.diag([math.radians(0.4) ** 2, math.radians(1.0) ** 2])  # the filter's: the reporter added 0.3 deg
    ps = np.diag([math.radians(0.1) ** 2, math.radians(0.5) ** 2, 1.0, 1.0])
    sm = Smoothed(np.array([1.0]), np.array([[0.6, 0.2, 0.0, 0.0]]), ps[None], pf[None])
    out = smoothed_poses([pose, off], sm, 0.2535, False)
    assert out[1] is off
    new = out[0]
    assert new["omega_deg"] == pytest.approx(math.degrees(0.6), abs=1e-4)
    assert new["omega_std_deg"] == pytest.approx(math.hypot(0.1, 0.3), abs=2e-4)
    assert new["alpha_std_deg"] == pytest.approx(0.5, abs=1e-4)
    assert new["flags"] == ["x", "smoothed"] and new["seq"] == 7 and new["axial_mm"] == 100.0
    assert new["arc_mm"] == pytest.approx(253.5 * 0.6, abs=1e-3)
