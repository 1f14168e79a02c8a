"""The pose filter's analytic parts against plain references.

:class:`PoseFilter` runs the unscented transform over the two angles only and
the exact linear-Gaussian terms of every other state (rates, gyro offset,
accelerometer offsets).  It must give what filterpy's stock UKF gives on the
whole augmented state (13 states, its own loops over sigma points), with the
same spread of sigma points (``n + kappa = 3``: kappa = -10 for 13 states) and
the sigma points drawn from the prior before the update.  The prediction is
linear (``F`` fixed by the mean heading), so the UKF's prediction is exact and
must agree with ``F P F^T + Q``; the linear pseudo-measurements must agree
with filterpy's Kalman ``update``.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from filterpy.kalman import MerweScaledSigmaPoints, UnscentedKalmanFilter
from filterpy.kalman import update as kf_update

from cpe_service.contact.geometry import Pipe, Probe, reading_and_jacobian
from cpe_service.contact.mounts import PRESETS
from cpe_service.estimation.model import (
    DIM_X,
    GYRO_BIAS,
    OFFSETS,
    SIGMA_KAPPA,
    ModelNoise,
    PoseFilter,
)
from cpe_service.estimation.model import ACCEL, TURN_RAD
from cpe_service.estimation.ukf import residual_x, state_add, state_mean

DEG = math.pi / 180.0
PROBE, PIPE = Probe.from_mm(60, 80), Pipe.from_mm(507)
MOUNTS = {0: PRESETS["identity"], 1: PRESETS["galperin-45-45"]}
NOISE = ModelNoise(
    gyro_noise=0.1 * DEG, gyro_scale_error=0.003, scale_corr_updates=100.0, gyro_bias_walk=0.002 * DEG,
    gyro_tco=0.05 * DEG, offset_std=0.03, offset_tau_s=600.0, accel_tco=0.0098, angular_accel=0.5,
)


def _random_filter(rng, estimate_offsets=True, sigma="grid") -> PoseFilter:
    f = PoseFilter(PROBE, PIPE, MOUNTS, NOISE, estimate_offsets=estimate_offsets, sigma=sigma)
    omega = rng.choice([0.002, 2 * math.pi - 0.002, rng.uniform(0, 2 * math.pi)])
    alpha = rng.choice([math.pi - 0.002, -math.pi + 0.002, rng.uniform(-math.pi, math.pi)])
    f.x = np.concatenate([[omega, alpha], rng.normal(0, 0.2, 2), rng.normal(0, 0.01, 3), rng.normal(0, 0.03, 6),
                          rng.normal(0, 0.05, 3)])
    f.accel_var = 0.05**2
    # a random SPD covariance with the scales of the states (angles of a few degrees)
    scale = np.concatenate([[0.05, 0.08], [0.1, 0.1], [0.01] * 3, [0.03] * 6, [0.05] * 3])
    a = rng.normal(size=(DIM_X, DIM_X))
    corr = a @ a.T + DIM_X * np.eye(DIM_X)
    d = np.sqrt(np.diag(corr))
    f.P = (corr / np.outer(d, d)) * np.outer(scale, scale)
    return f


class AugmentedGridPoints:
    """A plain sigma-point set over the whole augmented state (for filterpy's UKF):
    the 3 x 3 Gauss-Hermite grid along the first two columns of the Cholesky factor
    of P (the angles, with every state's regression on them), and +- sqrt(3)
    along each other column (the angles at their mean), the centre weight making
    the weights sum to 1."""

    def __init__(self, n: int):
        self.n = n
        r3 = math.sqrt(3.0)
        nodes, w1 = np.array([0.0, r3, -r3]), np.array([2 / 3, 1 / 6, 1 / 6])
        self._grid = [(a, b, wa * wb) for a, wa in zip(nodes, w1) for b, wb in zip(nodes, w1)]
        m = len(self._grid) + 2 * (n - 2)
        self.Wm = np.array([w for *_, w in self._grid] + [1 / 6] * (2 * (n - 2)))
        self.Wm[0] -= (n - 2) / 3.0
        self.Wc = self.Wm.copy()
        assert abs(self.Wm.sum() - 1.0) < 1e-12 and self.Wm.size == m

    def num_sigmas(self) -> int:
        return self.Wm.size

    def sigma_points(self, x, P):
        lo = np.linalg.cholesky(P)
        r3 = math.sqrt(3.0)
        pts = [x + a * lo[:, 0] + b * lo[:, 1] for a, b, _ in self._grid]
        for k in range(2, self.n):
            pts += [x + r3 * lo[:, k], x - r3 * lo[:, k]]
        return np.array(pts)


def _augmented_ukf(fx, hx, sigma="grid") -> UnscentedKalmanFilter:
    """filterpy's UKF on the 16-state augmented vector, with the same sigma points over the angles:
    stock Merwe points (n + kappa = 3) for ``merwe``, :class:`AugmentedGridPoints` for ``grid``."""
    if sigma == "merwe":
        points = MerweScaledSigmaPoints(DIM_X, alpha=1.0, beta=2.0, kappa=2 + SIGMA_KAPPA - DIM_X, subtract=residual_x)
    else:
        points = AugmentedGridPoints(DIM_X)
    return UnscentedKalmanFilter(dim_x=DIM_X, dim_z=6, dt=0.01, hx=hx, fx=fx, points=points,
                                 x_mean_fn=state_mean, residual_x=residual_x, state_add=state_add)


def _hx(sensors):
    def hx(x):
        f_b, _, ok = reading_and_jacobian(x[1], x[0], PROBE, PIPE)
        assert bool(ok)
        return np.concatenate([(f_b + x[ACCEL]) @ MOUNTS[s] + x[OFFSETS[s]] for s in sensors])
    return hx


def _centre_ut(sigmas, wm, wc, noise_cov=None, mean_fn=None, residual_fn=None):
    """filterpy's unscented transform, but the centre point as the predicted reading."""
    from filterpy.kalman import unscented_transform

    _, cov = unscented_transform(sigmas, wm, wc, noise_cov)
    return sigmas[0], cov


@pytest.mark.parametrize("sigma", ["grid", "merwe"])
@pytest.mark.parametrize("sensors", [(0, 1), (0,), (1,)])
@pytest.mark.parametrize("estimate", [True, False])
def test_update_matches_filterpys_ukf_on_the_augmented_state(sensors, estimate, sigma):
    rng = np.random.default_rng(7 + len(sensors) + 10 * estimate)
    for _ in range(20):
        fast = _random_filter(rng, estimate, sigma)
        ref = _augmented_ukf(lambda x, dt: x, _hx(sensors), sigma)
        ref.x, ref.P = fast.x.copy(), fast.P.copy()
        x0, p0 = fast.x.copy(), fast.P.copy()
        m = 3 * len(sensors)
        z = _hx(sensors)(fast.x) + rng.normal(0, 0.05, m)
        r = np.diag(rng.uniform(0.01, 0.05, m) ** 2)
        res = fast.update(z, sensors, r, force=True)
        # the reference: sigma points drawn from the prior, then filterpy's update with the
        # innovation against the centre point (the spread about the points' mean in S)
        ref.sigmas_f = ref.points_fn.sigma_points(ref.x, ref.P)
        ref.update(z, R=r, UT=_centre_ut)
        if estimate:
            x_ref, p_ref = ref.x, ref.P
        else:  # Schmidt: the offsets' gains zero, P = P - K'Pzx - PxzK'^T + K'SK'^T
            k = ref.K.copy()
            pxz = k @ ref.S
            k[7:13] = 0.0
            x_ref = state_add(x0, k @ ref.y)
            p_ref = p0 - k @ pxz.T - pxz @ k.T + k @ ref.S @ k.T
        np.testing.assert_allclose(residual_x(fast.x, x_ref), 0.0, atol=1e-10)
        np.testing.assert_allclose(fast.P, p_ref, atol=1e-12, rtol=1e-9)
        assert res.nis == pytest.approx(float(ref.y @ np.linalg.solve(ref.S, ref.y)), rel=1e-9)


@pytest.mark.parametrize("with_gyro", [True, False])
def test_predict_matches_filterpys_ukf_on_the_augmented_state(with_gyro):
    rng = np.random.default_rng(11 + with_gyro)
    for _ in range(20):
        fast = _random_filter(rng)
        u = rng.normal(0, 0.3, 3) if with_gyro else None
        dt, dtemp, turn = 0.01 + 0.02 * rng.uniform(), rng.normal(0, 0.05), 0.02 * rng.uniform()
        x0, p0 = fast.x.copy(), fast.P.copy()
        fast.predict(dt, u, dtemp_k=dtemp, turn_rad=turn, accel_var=0.1**2)
        f_mat, q, x1 = fast.F, fast.Q, fast.x.copy()
        # the step is x' = F x + B u (angles wrapped): F maps deviations from the prior mean
        def fx(x, dt_):
            return state_add(x1, f_mat @ residual_x(x, x0))

        ref = _augmented_ukf(fx, _hx((0, 1)))
        ref.x, ref.P = x0.copy(), p0.copy()
        ref.Q = q
        ev = np.linalg.eigvalsh(q)
        assert ev.min() >= -1e-12 * ev.max()  # positive semi-definite
        ref.predict(dt=dt)
        np.testing.assert_allclose(residual_x(fast.x, ref.x), 0.0, atol=1e-10)
        np.testing.assert_allclose(fast.P, ref.P, atol=1e-12, rtol=1e-8)


def test_linear_pseudo_measurements_match_filterpys_kalman_update():
    rng = np.random.default_rng(3)
    for _ in range(10):
        fast = _random_filter(rng)
        x0, p0 = fast.x.copy(), fast.P.copy()
        u = rng.normal(0, 0.01, 3)
        var = (0.05 * DEG) ** 2
        fast.zero_rate(u, var, force=True)
        h = np.zeros((3, DIM_X))
        h[:, GYRO_BIAS] = np.eye(3)
        x_ref, p_ref = kf_update(x0.copy(), p0.copy(), u, np.eye(3) * var, h)
        np.testing.assert_allclose(residual_x(fast.x, x_ref), 0.0, atol=1e-12)
        np.testing.assert_allclose(fast.P, 0.5 * (p_ref + p_ref.T), atol=1e-14)


def test_mirror_is_the_twin_with_the_correlation_flipped():
    rng = np.random.default_rng(5)
    f = _random_filter(rng)
    x0, p0 = f.x.copy(), f.P.copy()
    f.mirror()
    assert f.x[0] == pytest.approx((-x0[0]) % (2 * math.pi))
    assert residual_x(f.x, x0)[1] == pytest.approx(-math.pi, abs=1e-12) or residual_x(f.x, x0)[1] == pytest.approx(math.pi)
    assert f.P[0, 1] == pytest.approx(-p0[0, 1]) and f.P[0, 0] == p0[0, 0] and f.P[1, 1] == p0[1, 1]
    # the twin reads the same
    fb0, _, _ = reading_and_jacobian(x0[1], x0[0], PROBE, PIPE)
    fb1, _, _ = reading_and_jacobian(f.x[1], f.x[0], PROBE, PIPE)
    np.testing.assert_allclose(fb0, fb1, atol=1e-9)


def test_initialize_pose_keeps_the_sensor_offsets():
    rng = np.random.default_rng(9)
    f = _random_filter(rng)
    b, o, p_lin = f.x[4:].copy(), f.P[4:, 4:].copy(), f.P.copy()
    f.initialize_pose(1.0, 0.2, np.diag([1e-4, 4e-4]), rate_std=0.3)
    np.testing.assert_array_equal(f.x[4:], b)
    np.testing.assert_array_equal(f.P[4:, 4:], o)
    assert np.all(f.P[:4, 4:] == 0) and f.P[2, 2] == pytest.approx(0.09)
    assert not np.allclose(p_lin[:4, 4:], 0)


def test_a_constant_gyro_offset_grows_the_heading_variance_like_t_squared():
    f = PoseFilter(PROBE, PIPE, MOUNTS, NOISE, gyro_bias_std=0.1 * DEG)
    f.initialize_pose(0.0, 0.0, np.diag([1e-8, 1e-8]))
    var = []
    for k in range(1000):
        f.predict(0.01, np.zeros(3))
        if k in (99, 999):
            var.append(f.P[1, 1])
    # 1 s -> 10 s: about 100 times (T^2), not 10 times (white noise)
    assert 70 < var[1] / var[0] < 110
    assert math.sqrt(var[1]) == pytest.approx(1.0 * DEG, rel=0.1)


def test_the_interaction_term_is_the_variance_of_a_bilinear_reading():
    f = PoseFilter(PROBE, PIPE, MOUNTS, NOISE)
    rng = np.random.default_rng(2)
    l11, l21, l22 = 0.01, 0.002, 0.05
    xi = f._xi
    dth = np.stack([l11 * xi[:, 0], l21 * xi[:, 0] + l22 * xi[:, 1]], -1)
    k, j, q = rng.normal(size=3), rng.normal(size=(3, 2)), rng.normal(size=3)
    # linear + quadratic in omega + k * domega * dalpha
    h = (dth @ j.T) + np.outer(dth[:, 0] ** 2, q) + np.outer(dth[:, 0] * dth[:, 1], k)
    # the product's variance given omega: k k^T P_ww P_aa|w (the linear and squared terms cancel)
    np.testing.assert_allclose(f.interaction_cov(h), np.outer(k, k) * l11**2 * l22**2, rtol=1e-12, atol=1e-18)


def test_the_estimator_keeps_priors_posteriors_and_segments_for_a_smoother():
    # what the smoother needs (cpe_service.estimation.smoother): at each prediction the posterior,
    # the prior and their cross-covariance, a segment per placement
    from cpe_service.config import config_from_dict
    from cpe_service.estimation import Estimator
    from cpe_service.estimation.smoother import LIFT_ONSET_S, FilterHistory
    from drivers import protocol as proto

    from .test_estimation_stream import StreamSpec, build_stream, config_tree, on_pipe

    still = on_pipe(lambda t: np.full_like(t, 10 * DEG), lambda t: np.full_like(t, 80 * DEG))
    spec = StreamSpec(3.0, still, events=[(0.0, proto.EVENT_CONTACT, 1), (1.5, proto.EVENT_CONTACT, 0),
                                          (2.0, proto.EVENT_CONTACT, 1)])
    hist = FilterHistory(None, 100.0)
    est = Estimator(config_from_dict(config_tree()), history=hist)
    links = []
    record = hist.link

    def spy(t, x, p, xp, pp, c):  # the link as the tracker gives it, with the prediction's F and Q
        f = est.tracker.filter
        links.append((t, p, pp, c, f.F.copy(), f.Q.copy()))
        record(t, x, p, xp, pp, c)

    hist.link = spy
    est.feed(proto.Decoder().feed(build_stream(spec)))
    est.flush()
    assert est.history is hist and hist.segments == 2
    sm = hist.smooth()
    assert len(sm) > 100 and np.all(np.diff(sm.t_s) >= 0)
    # the contact opened at 1.5 s: the first segment ends at its posterior LIFT_ONSET_S before,
    # and the posteriors after it up to the lift are carried by the predictions alone
    seg = hist._segments[0]
    assert 1.5 - LIFT_ONSET_S - 0.011 < seg.tail[0] <= 1.5 - LIFT_ONSET_S + 1e-9
    first = sm.t_s[sm.t_s < 2.0]
    assert 1.5 - 0.011 < first[-1] < 1.5
    for t, p, pp, c, f, q in links:
        # the prior is the posterior carried by the transition, the cross-covariance P F^T
        np.testing.assert_allclose(pp, f @ p @ f.T + q, rtol=1e-9, atol=1e-15)
        np.testing.assert_allclose(c, p @ f.T, rtol=1e-12, atol=1e-18)
    assert Estimator(config_from_dict(config_tree())).history is None


def _misaligned_pose_errors(mount_std_rad: float, n_poses: int = 6) -> list[float]:
    """Squared Mahalanobis distances of the pose after 3 s at rest, for sensors each sitting
    ~1.2 deg off their configured mounts (seeded), with the filter told ``mount_std_rad``."""
    from scipy.spatial.transform import Rotation

    from cpe_service.contact.geometry import reading

    rng = np.random.default_rng(21)
    noise = ModelNoise(**{**NOISE.__dict__, "mount_std": (mount_std_rad, mount_std_rad)})
    out = []
    for _ in range(n_poses):
        true = {s: m @ Rotation.from_rotvec(rng.normal(0.0, 1.0 * DEG, 3)).as_matrix() for s, m in MOUNTS.items()}
        omega, alpha = rng.uniform(0.3, 2 * math.pi - 0.3), rng.uniform(-0.6, 0.6)
        f_b, _ = reading(alpha, omega, PROBE, PIPE)
        z = np.concatenate([f_b @ true[s] for s in (0, 1)])
        f = PoseFilter(PROBE, PIPE, MOUNTS, noise)
        f.initialize_pose(omega, alpha, np.diag([(1.0 * DEG) ** 2] * 2))
        r = np.full(6, 0.01**2)
        for _ in range(300):
            f.predict(0.01, np.zeros(3))
            f.update(z + rng.normal(0.0, 0.01, 6), (0, 1), r, force=True)
        e = np.array([(f.x[0] - omega + math.pi) % (2 * math.pi) - math.pi, f.x[1] - alpha])
        out.append(float(e @ np.linalg.solve(f.P[:2, :2], e)))
    return out


def test_a_misaligned_mount_stays_within_sigma_when_its_tolerance_is_modelled():
    # the misalignment reads as offsets that turn with the sensor: modelled, the pose's
    # sigma covers it; taken as exact, the filter claims a pose several sigma off
    modelled = _misaligned_pose_errors(1.0 * DEG)
    exact = _misaligned_pose_errors(0.0)
    assert max(modelled) < 11.8, modelled  # chi-square(2) at 3 sigma (99.73 %)
    assert max(exact) > 11.8, exact


def test_the_mount_tolerance_enters_the_offsets_prior_per_sensor():
    noise = ModelNoise(**{**NOISE.__dict__, "mount_std": (0.0, 1.0 * DEG)})
    f = PoseFilter(PROBE, PIPE, MOUNTS, noise)
    g = f.g
    d = np.diag(f.P)[7:13]
    np.testing.assert_allclose(d[:3], 0.03**2)
    np.testing.assert_allclose(d[3:], 0.03**2 + (1.0 * DEG * g) ** 2)
    f.initialize_pose(1.0, 0.2, np.diag([1e-4, 1e-4]))
    f.predict(0.01, np.zeros(3), turn_rad=0.5)  # turning decorrelates towards the same stationary variance
    np.testing.assert_allclose(np.diag(f.P)[7:13], d, rtol=1e-9)


def test_turning_forgets_only_what_the_orientation_makes_of_the_offsets():
    # s0's mount exact, s1's 1 deg tolerance: a turn decorrelates s1's offsets by the share of
    # their variance that the misalignment makes of gravity, and s0's (no orientation part) not at all
    noise = ModelNoise(**{**NOISE.__dict__, "mount_std": (0.0, 1.0 * DEG)})
    f = PoseFilter(PROBE, PIPE, MOUNTS, noise)
    f.initialize_pose(1.0, 0.2, np.diag([1e-4, 1e-4]))
    dt, turn = 0.01, 0.5
    f.x[7:13] = 0.02
    f.predict(dt, np.zeros(3), turn_rad=turn)
    orient = (1.0 * DEG * f.g) ** 2
    share = orient / (0.03**2 + orient)
    time_only = math.exp(-dt / NOISE.offset_tau_s)
    np.testing.assert_allclose(f.F.diagonal()[7:10], time_only, rtol=1e-12)
    np.testing.assert_allclose(f.F.diagonal()[10:13], time_only * math.exp(-turn / TURN_RAD * share), rtol=1e-12)
    np.testing.assert_allclose(f.x[7:10], 0.02 * time_only, rtol=1e-12)  # the zero-g offsets kept
    assert f.x[10] < f.x[7]
