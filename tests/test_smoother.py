"""The RTS smoother (cpe_service.estimation.smoother) against filterpy's, and what it keeps.

The smoother only needs what the filter records at each prediction (posterior,
prior, cross-covariance): checked against filterpy's own smoothers for both kinds
of prediction, the pose filter's linear one (``KalmanFilter.rts_smoother``) and a
sigma-point one (``UnscentedKalmanFilter.rts_smoother``), to 1e-12.
"""

import math

import numpy as np
import pytest
from filterpy.kalman import KalmanFilter, MerweScaledSigmaPoints, UnscentedKalmanFilter

from cpe_service.contact.geometry import Pipe, Probe
from cpe_service.contact.mounts import PRESETS
from cpe_service.estimation.model import DIM_X, OFFSETS, ModelNoise, PoseFilter
from cpe_service.estimation.smoother import LIFT_ONSET_S, FilterHistory, Smoothed, rts, smoothed_poses
from cpe_service.records import make_pose

DEG = math.pi / 180.0
PROBE, PIPE = Probe.from_mm(60, 80), Pipe.from_mm(507)
MOUNTS = {0: PRESETS["identity"], 1: PRESETS["galperin-45-45"]}
NOISE = ModelNoise(
    gyro_noise=0.1 * DEG, gyro_scale_error=0.003, scale_corr_updates=100.0, gyro_bias_walk=0.002 * DEG,
    gyro_tco=0.05 * DEG, offset_std=0.03, offset_tau_s=600.0, accel_tco=0.0098, angular_accel=0.5,
)


def _run_segment(n: int, omega: float, alpha: float, rate_dps=(5.0, -3.0, 1.0), seed: int = 1,
                 estimate_offsets: bool = True, gyro_noise: bool = True):
    """The pose filter over n predictions (gyro driven) with accelerometer updates, recorded as
    the tracker records it: (history, the transitions F and process noises Q of the predictions)."""
    rng = np.random.default_rng(seed)
    pf = PoseFilter(PROBE, PIPE, MOUNTS, NOISE, estimate_offsets=estimate_offsets)
    pf.initialize_pose(omega, alpha, np.diag([(0.5 * DEG) ** 2, (3.0 * DEG) ** 2]))
    pf.accel_var = 0.02**2
    hist = FilterHistory(None, 100.0)
    hist.start(pf.consider)
    hist.tail(0.0, pf.x.copy(), pf.P.copy())
    hist.raw = []  # the links as recorded (the history keeps them reduced)
    fs, qs = [], []
    u = np.radians(rate_dps)
    for k in range(n):
        x0, p0 = pf.x.copy(), pf.P.copy()
        pf.predict(0.01, u + (rng.normal(0, 0.1 * DEG, 3) if gyro_noise else 0.0), turn_rad=0.001)
        link = (0.01 * k, x0, p0, pf.x.copy(), pf.P.copy(), pf.cross_covariance())
        hist.link(*link)
        hist.raw.append(link)
        fs.append(pf.F.copy())
        qs.append(pf.Q.copy())
        z = pf.measure(pf.x[None, :2], (0, 1))[0] + rng.normal(0, 0.05, 6)
        pf.update(z, (0, 1), np.full(6, 0.05**2), force=True)
        hist.tail(0.01 * (k + 1), pf.x.copy(), pf.P.copy())
    return hist, np.array(fs), np.array(qs)


def _stacked(hist):
    seg = hist._segments[0]
    t, x, p, xp, pp, c = (np.array(v) for v in zip(*hist.raw))
    return (t, x, p, xp, pp, c), np.concatenate([x, seg.tail[1][None]]), np.concatenate([p, seg.tail[2][None]])


def test_rts_matches_filterpy_on_the_pose_filter():
    # filterpy's linear RTS predicts F x (no B u): a probe held still, the gyro reading zero
    hist, fs, qs = _run_segment(60, 1.0, 0.3, rate_dps=(0.0, 0.0, 0.0), gyro_noise=False)
    (t, x, p, xp, pp, c), xf, pfs = _stacked(hist)
    xs, ps = rts(x, p, xp, pp, c, xf[-1], pfs[-1])
    # filterpy's linear RTS from the posteriors, F and Q (no angle crosses a wrap here)
    kf = KalmanFilter(dim_x=DIM_X, dim_z=1)
    # (its Fs[k + 1], Qs[k + 1] take step k to k + 1)
    rx, rp, _, _ = kf.rts_smoother(xf, pfs, Fs=[np.eye(DIM_X)] + list(fs), Qs=[np.zeros((DIM_X, DIM_X))] + list(qs))
    assert np.max(np.abs(xs - rx)) < 1e-12
    assert np.max(np.abs(ps - rp)) < 1e-12
    # the prior the filter recorded is F x and F P F^T + Q: C = P F^T is the link
    np.testing.assert_allclose(xp, np.einsum("kij,kj->ki", fs, x), atol=1e-15)
    np.testing.assert_allclose(pp, fs @ p @ np.swapaxes(fs, 1, 2) + qs, atol=1e-15)
    # the smoother knows more than the filter: no variance grows
    d = np.diagonal(ps, axis1=1, axis2=2) <= np.diagonal(pfs, axis1=1, axis2=2) + 1e-15
    assert d.all()
    assert ps[0, 0, 0] < 0.5 * pfs[0, 0, 0] and ps[0, 1, 1] < 0.5 * pfs[0, 1, 1]


@pytest.mark.parametrize("omega, alpha", [(2 * math.pi - 0.004, math.pi - 0.004), (0.003, -math.pi + 0.003)])
def test_rts_wraps_the_angles(omega, alpha):
    # the same segment across the wraps of omega and alpha: the smoothed angles are the
    # smoothed angles of the segment shifted away from the wraps, shifted back
    hist, _, _ = _run_segment(40, omega, alpha, rate_dps=(25.0, 20.0, 5.0))
    (t, x, p, xp, pp, c), xf, pfs = _stacked(hist)
    crossed = np.ptp(x[:, 0]) > math.pi or np.ptp(x[:, 1]) > math.pi
    assert crossed  # the segment does cross a wrap
    xs, ps = rts(x, p, xp, pp, c, xf[-1], pfs[-1])
    shift = np.zeros(DIM_X)
    shift[:2] = [math.pi, math.pi]

    def sh(a):
        b = a.copy()
        b[..., 0] = np.mod(b[..., 0] + math.pi, 2 * math.pi)
        b[..., 1] = np.mod(b[..., 1], 2 * math.pi) - math.pi
        return b

    ys, qs_ = rts(sh(x), p, sh(xp), pp, c, sh(xf[-1]), pfs[-1])
    d = ys - sh(xs)
    d[:, :2] = (d[:, :2] + math.pi) % (2 * math.pi) - math.pi
    assert np.max(np.abs(d)) < 1e-12 and np.max(np.abs(qs_ - ps)) < 1e-12
    assert (xs[:, 0] >= 0).all() and (xs[:, 0] < 2 * math.pi).all() and (np.abs(xs[:, 1]) <= math.pi).all()


class _RecordingUKF(UnscentedKalmanFilter):
    """filterpy's UKF that keeps the sigma points it propagated (for the cross-covariance)."""

    def compute_process_sigmas(self, dt, fx=None, **fx_args):
        self.x_pre = self.x.copy()
        self.sigmas_pre = self.points_fn.sigma_points(self.x, self.P)
        super().compute_process_sigmas(dt, fx, **fx_args)
        self.sigmas_prop = self.sigmas_f.copy()


def _pend_fx(x, dt):
    # a pendulum: angle, rate (a non-linear prediction)
    return np.array([x[0] + dt * x[1], x[1] - dt * 9.81 / 0.5 * math.sin(x[0])])


def _resid(a, b):
    d = np.subtract(a, b)
    d[0] = (d[0] + math.pi) % (2 * math.pi) - math.pi
    return d


def test_rts_matches_filterpy_unscented_rts_smoother():
    rng = np.random.default_rng(5)
    points = MerweScaledSigmaPoints(2, alpha=0.5, beta=2.0, kappa=1.0, subtract=_resid)
    ukf = _RecordingUKF(dim_x=2, dim_z=1, dt=0.02, hx=lambda x: np.array([math.sin(x[0])]), fx=_pend_fx,
                        points=points, residual_x=_resid)
    ukf.x = np.array([1.0, 0.0])
    ukf.P = np.diag([0.1, 0.1])
    ukf.Q = np.diag([1e-5, 1e-3])
    ukf.R = np.array([[0.01]])
    truth = np.array([1.2, 0.0])
    xs_f, ps_f, links = [ukf.x.copy()], [ukf.P.copy()], []
    for _ in range(50):
        ukf.predict()
        w = ukf.Wc
        cross = ((ukf.sigmas_pre - ukf.x_pre).T * w) @ np.array([_resid(s, ukf.x) for s in ukf.sigmas_prop])
        links.append((ukf.x.copy(), ukf.P.copy(), cross))
        truth = _pend_fx(truth, 0.02)
        ukf.update(np.array([math.sin(truth[0]) + rng.normal(0, 0.1)]))
        xs_f.append(ukf.x.copy())
        ps_f.append(ukf.P.copy())
    xf, pfs = np.array(xs_f), np.array(ps_f)
    xp, pp, c = (np.array(v) for v in zip(*links))
    mine, mine_p = rts(xf[:-1], pfs[:-1], xp, pp, c, xf[-1], pfs[-1], angles=(0,))
    ref, ref_p, _ = ukf.rts_smoother(xf, pfs)
    d = mine - ref
    d[:, 0] = (d[:, 0] + math.pi) % (2 * math.pi) - math.pi  # filterpy does not wrap its result
    assert np.max(np.abs(d)) < 1e-12
    np.testing.assert_allclose(mine_p, ref_p, atol=1e-12)


def test_considered_offsets_are_left_as_the_filter_had_them():
    hist, _, _ = _run_segment(30, 1.0, 0.3, estimate_offsets=False)
    seg = hist._segments[0]
    assert seg.consider == tuple(range(OFFSETS[0].start, OFFSETS[1].stop))
    (t, x, p, xp, pp, c), xf, pfs = _stacked(hist)
    xs, ps = rts(x, p, xp, pp, c, xf[-1], pfs[-1], seg.consider)
    o = slice(OFFSETS[0].start, OFFSETS[1].stop)
    np.testing.assert_allclose(xs[:, o], xf[:, o], atol=1e-15)
    np.testing.assert_allclose(ps[:, o, o], pfs[:, o, o], atol=1e-15)
    assert (ps[:-1, 0, 0] < pfs[:-1, 0, 0]).all()
    np.testing.assert_allclose(hist.smooth().x, xs, atol=1e-15)


def test_a_long_segment_is_smoothed_block_by_block(monkeypatch):
    import cpe_service.estimation.smoother as sm

    monkeypatch.setattr(sm, "BLOCK", 16)  # 100 links: six blocks and a rest
    hist, _, _ = _run_segment(100, 1.0, 0.3)
    seg = hist._segments[0]
    assert len(seg.blocks) == 6 and len(seg.links) + len(seg._raw) == 4  # the rest pending or reduced
    (t, x, p, xp, pp, c), xf, pfs = _stacked(hist)
    xs, ps = rts(x, p, xp, pp, c, xf[-1], pfs[-1])
    got = hist.smooth()
    np.testing.assert_allclose(got.x, xs, atol=1e-13)
    np.testing.assert_allclose(got.p, ps[:, :2, :2], atol=1e-15)
    part = hist.smooth(t_from=0.305)
    np.testing.assert_allclose(part.x, xs[-len(part):], atol=1e-13)
    assert part.t_s[0] == pytest.approx(0.31)


def test_ring_keeps_the_same_smoothed_values_as_the_whole_segment():
    full, _, _ = _run_segment(60, 1.0, 0.3)
    ring = FilterHistory(0.2, 100.0)  # 22 links
    seg = full._segments[0]
    ring.start()
    for link in full.raw:
        ring.link(*link)
    ring.tail(*seg.tail)
    a, b = full.smooth(), ring.smooth()
    assert len(b) == 23 and len(a) == 61
    # the backward pass from the tail only ever looks forward: the ring's rows are the full pass's
    np.testing.assert_allclose(b.x, a.x[-23:], atol=1e-14)
    np.testing.assert_allclose(b.p, a.p[-23:], atol=1e-14)
    assert b.p.shape[1:] == (2, 2)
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


def test_consider_rows_of_the_gain_are_zero():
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
    ps = np.diag([math.radians(0.1) ** 2, math.radians(0.5) ** 2])
    sm = Smoothed(np.array([1.0]), np.array([[0.6, 0.2, 0.0, 0.0]]), ps[None], pf[None])
    out = smoothed_poses([pose, off], sm, 0.2535, False)
    assert out[1] is off
    new = out[0]
    assert new["omega_deg"] == pytest.approx(math.degrees(0.6), abs=1e-4)
    assert new["omega_std_deg"] == pytest.approx(math.hypot(0.1, 0.3), abs=2e-4)
    assert new["alpha_std_deg"] == pytest.approx(0.5, abs=1e-4)
    assert new["flags"] == ["x", "smoothed"] and new["seq"] == 7 and new["axial_mm"] == 100.0
    assert new["arc_mm"] == pytest.approx(253.5 * 0.6, abs=1e-3)


def test_a_lifted_segment_ends_at_its_posterior_before_the_lift():
    # a lift shows after it began: the segment's tail goes back to the posterior LIFT_ONSET_S
    # before it, and the smoothed rows are those of the segment recorded up to that posterior
    full, _, _ = _run_segment(60, 1.0, 0.3)
    seg = full._segments[0]
    cut, short = FilterHistory(None, 100.0), FilterHistory(None, 100.0)
    for h in (cut, short):
        h.start()
    first = full.raw[0]
    cut.tail(0.0, first[1], first[2])
    short.tail(0.0, first[1], first[2])
    for k, link in enumerate(full.raw):
        cut.link(*link)
        nxt = full.raw[k + 1] if k + 1 < len(full.raw) else None
        post = (nxt[1], nxt[2]) if nxt is not None else seg.tail[1:]
        cut.tail(0.01 * (k + 1), *post)
        if k < 40:
            short.link(*link)
            short.tail(0.01 * (k + 1), *post)
    cut.end(before_s=0.6 - LIFT_ONSET_S + 1e-9)
    a, b = cut.smooth(), short.smooth()
    assert len(b) == 41 and len(a) == 61
    assert b.t_s[-1] == pytest.approx(0.6 - LIFT_ONSET_S)
    np.testing.assert_allclose(a.t_s[:41], b.t_s, atol=1e-14)
    np.testing.assert_allclose(a.x[:41], b.x, atol=1e-14)
    np.testing.assert_allclose(a.p[:41], b.p, atol=1e-14)
    # after the tail the posteriors are carried by the predictions alone (no update's correction)
    np.testing.assert_allclose(a.t_s[41:], 0.01 * np.arange(41, 61), atol=1e-12)
    dx = np.array([link[3] - link[1] for link in full.raw[40:]])
    np.testing.assert_allclose(a.x[41:], b.x[-1] + np.cumsum(dx, axis=0), atol=1e-12)
    post = [full.raw[k + 1][2] if k + 1 < len(full.raw) else seg.tail[2] for k in range(40, 60)]
    np.testing.assert_allclose(a.p[41:], np.array(post)[:, :2, :2], atol=1e-14)  # the filter's sigma
    # a cut further back than the posteriors kept leaves the segment as it is
    keep = FilterHistory(None, 100.0)
    keep.start()
    keep.tail(0.0, first[1], first[2])
    keep.link(*first)
    keep.tail(0.01, full.raw[1][1], full.raw[1][2])
    keep.end(before_s=-1.0)
    assert keep.t_tail == pytest.approx(0.01)


def test_the_smoother_is_not_worse_than_the_filter_across_lifts():
    # turnaround: held still, lifted, turned in the air and put back, twice; the hand's lift
    # begins before the contact opens (issue 12: never worse in RMSE, p99 or max of omega)
    import sim
    from cpe_service.config import config_from_dict
    from cpe_service.engine import Engine

    from .test_accuracy import errors

    res = sim.simulate("turnaround", seed=0)
    eng = Engine(config_from_dict(res.config), coverage=True, smooth="full")
    poses = []
    for i in range(0, len(res.capture), 1 << 16):
        poses += eng.feed(res.capture[i : i + (1 << 16)]).poses
    poses += eng.flush().poses
    stats = []
    for ps in (poses, eng.session_poses):
        e = errors(ps, res.truth)
        w = np.abs(e["e_w"][e["m"] & ~e["lost"]])
        stats.append((math.sqrt(float(np.mean(w * w))), float(np.percentile(w, 99)), float(w.max())))
    (f_rmse, f_p99, f_max), (s_rmse, s_p99, s_max) = stats
    assert s_rmse <= f_rmse and s_p99 <= f_p99 and s_max <= f_max, stats


def _engine_run(name: str, **kw):
    import sim
    from cpe_service.config import config_from_dict
    from cpe_service.engine import Engine

    res = sim.simulate(name, seed=0, **kw)
    eng = Engine(config_from_dict(res.config), coverage=True, smooth="full")
    poses, events = [], []
    for i in range(0, len(res.capture), 1 << 16):
        out = eng.feed(res.capture[i : i + (1 << 16)])
        poses += out.poses
        events += out.events
    out = eng.flush()
    return res, eng, poses + out.poses, events + out.events


def test_a_reacquisition_is_the_posterior_of_its_update():
    # corrupt: the link is unplugged for 2 s at 12 s; the re-acquisition after the gap is the
    # first posterior of a new segment, not predicted across the gap from itself and updated
    # again with the same readings: the smoothed instants never repeat
    res, eng, poses, events = _engine_run("corrupt", duration_s=17.0)
    t_re = [e["t_s"] for e in events if e["event"] == "reacquired"]
    assert len(t_re) == 1 and eng.estimator.history.segments == 2
    sm = eng.estimator.history.smooth()
    assert np.all(np.diff(sm.t_s) > 0.0)
    assert sm.t_s[0] < t_re[0] < sm.t_s[-1] and np.any(np.isclose(sm.t_s, t_re[0], atol=1e-6))


def test_slow_turns_during_a_scan_are_not_learnt_as_the_gyro_offset():
    # corrupt (and sensor-loss): 1 deg of clock angle per 6 s axial scan, 0.1-0.3 deg/s, passes the
    # rate, stay-put and trend tests; the accelerometers see it across gravity (issue 11)
    res, eng, poses, _ = _engine_run("corrupt", duration_s=12.0)
    errs = res.sensor_errors
    # the offset the filter uses, body frame (deg/s): the mean of the two sensors' in the body frame
    true = np.mean([np.asarray(e["mount_true"]) @ np.asarray(e["gyro_bias_dps"]) for e in errs.values()], axis=0)
    learnt = np.degrees(eng.estimator.tracker.filter.gyro_bias)
    assert abs(learnt[0] - true[0]) < 0.008, (learnt, true)  # about the pipe axis: the clock angle's drift
    assert eng.estimator.stats["still_windows_rejected"] >= 3
