"""The filter model: state, process and measurement of a UKF (filterpy) on the
probe's clock angle and heading.

State ``x = [omega, alpha, omega_dot, alpha_dot, b_omega, b_alpha]`` (rad,
rad, rad/s, rad/s, rad/s, rad/s):

* Prediction is driven by the gyroscope.  On the pipe the body orientation
  is ``R_PB(alpha, omega) = Rx(omega) R0(alpha)``, so the body angular rate
  is ``w_B = omega_dot * a(alpha) + alpha_dot * c(alpha)`` with
  ``a = R0^T x_P`` (the pipe axis seen from the body) and
  ``c = vee(R0^T dR0/dalpha)`` (the body normal for a small probe).  The
  averaged gyro of an update is mapped onto ``(omega_dot, alpha_dot)`` by
  least squares on ``G = [a c]``; what is left of the gyro offsets after the
  at-rest estimate shows as a slowly wandering bias ``b`` of those rates
  (random walk), which the filter estimates (integral action: a residual
  offset would otherwise hold the angle off by offset x correction time);
  the angles integrate ``rates - b`` with the trapezoid rule.  Without a
  gyro the model is constant-velocity.
* The measurement is the forward model (:mod:`cpe_service.contact.geometry`) for
  every active accelerometer through its mount: 6 values with both sensors,
  3 with one.
* Angles are circular: residual, mean and ``state_add`` functions wrap them,
  so crossing 0/360 deg never counts a turn.  ``omega`` is kept in
  [0, 2 pi), ``alpha`` in (-pi, pi].
* Innovation gating: an update whose normalized innovation squared exceeds
  the chi-square quantile of ``gate_sigma`` is rejected (taps, pushes).

filterpy is imported when a filter is built, without scipy.stats
(:mod:`cpe_service.estimation.filterpy_import`).
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np

from ..contact.geometry import STANDARD_GRAVITY, Pipe, Probe, body_rotation, reading_and_jacobian
from ..errors import GeometryError
from .ukf import (
    TWO_PI,
    _sigma_subtract,
    _wrap,
    chi2_quantile,
    circular_ut,
    residual_rows,
    residual_x,
    state_add,
    state_mean,
    wrap_pi,
)


def fx_rows(x: np.ndarray, dt: float, rates: np.ndarray | None = None) -> np.ndarray:
    """:meth:`PoseFilter._fx` on every row of x (N, 6) at once."""
    y = x.copy()
    if rates is None:
        # x_k+1 = x_k + dt * xdot_k
        y[:, 0:2] = x[:, 0:2] + dt * x[:, 2:4]
    else:
        # xdot_k+1 = u_k+1 - b_k ; x_k+1 = x_k + dt * (xdot_k + xdot_k+1) / 2
        new = rates - x[:, 4:6]
        y[:, 0:2] = x[:, 0:2] + 0.5 * dt * (x[:, 2:4] + new)
        y[:, 2:4] = new
    y[:, 0] %= TWO_PI
    y[:, 1] = wrap_pi(y[:, 1])
    return y


@functools.lru_cache(maxsize=None)
def _filter_classes():
    """filterpy's sigma points and UKF with their per-sigma-point Python loops done as
    array operations for this state (same equations, same attributes).  Built on
    first use: filterpy is imported lazily."""
    from .filterpy_import import filterpy_kalman

    kalman = filterpy_kalman()
    MerweScaledSigmaPoints, UnscentedKalmanFilter = kalman.MerweScaledSigmaPoints, kalman.UnscentedKalmanFilter

    class CircularSigmaPoints(MerweScaledSigmaPoints):
        def sigma_points(self, x, P):
            # chi_0 = x ; chi_k = x + U_k ; chi_n+k = x - U_k  (U: upper Cholesky of (lambda + n) P)
            n = self.n
            lambda_ = self.alpha**2 * (n + self.kappa) - n
            u = np.linalg.cholesky((lambda_ + n) * np.asarray(P, dtype=float)).T
            x = np.asarray(x, dtype=float)
            sigmas = np.concatenate([x[None, :], x + u, x - u])
            sigmas[:, 0] %= TWO_PI
            sigmas[:, 1] = wrap_pi(sigmas[:, 1])
            return sigmas

    class CircularUKF(UnscentedKalmanFilter):
        def compute_process_sigmas(self, dt, fx=None, **fx_args):
            # chi_f = f(chi, dt) for every sigma point at once; the points and the state they
            # were drawn from are kept for the smoother's cross-covariance
            self.x_pre = np.array(self.x, dtype=float)
            self.sigmas_pre = self.points_fn.sigma_points(self.x_pre, self.P)
            self.sigmas_f = self.sigmas_prop = fx_rows(self.sigmas_pre, dt, **fx_args)

        def cross_variance(self, x, z, sigmas_f, sigmas_h):
            # Pxz = sum_i Wc_i (chi_f,i - x)(h_i - z)^T
            return (residual_rows(sigmas_f, x).T * self.Wc) @ (sigmas_h - z)

    return CircularSigmaPoints, CircularUKF


class RateMap:
    """Maps a body angular rate onto (omega_dot, alpha_dot) on the cylinder.

    ``G(alpha) = [a c]`` depends on the heading only (Rx(omega) leaves the pipe
    axis fixed), so it is cached and recomputed when alpha moves more than
    ``tol_rad``.
    """

    def __init__(self, probe: Probe, pipe: Pipe, tol_rad: float = math.radians(0.25)) -> None:
        self.probe = probe
        self.pipe = pipe
        self.tol = tol_rad
        self._alpha: float | None = None
        self._g = np.zeros((3, 2))
        self._pinv = np.zeros((2, 3))
        self._r0 = np.eye(3)

    def matrix(self, alpha: float) -> tuple[np.ndarray, np.ndarray]:
        """(G (3x2), pinv(G) (2x3)) at heading alpha (rad)."""
        if self._alpha is None or abs(float(wrap_pi(alpha - self._alpha))) > self.tol:
            h = 1e-6
            r = body_rotation(np.array([alpha - h, alpha, alpha + h]), 0.0, self.probe, self.pipe)
            a = r[1, 0, :]  # R0^T x_P: first row of R0
            dr = (r[2] - r[0]) / (2.0 * h)
            s = r[1].T @ dr  # skew: R0^T dR0/dalpha
            c = np.array([s[2, 1], s[0, 2], s[1, 0]])
            self._g = np.stack([a, c], -1)
            self._pinv = np.linalg.pinv(self._g)
            self._r0 = r[1]
            self._alpha = float(alpha)
        return self._g, self._pinv

    def top_rotation(self, alpha: float) -> np.ndarray:
        """R0(alpha) = R_PB at omega = 0 (cached like :meth:`matrix`)."""
        self.matrix(alpha)
        return self._r0

    def turning_accel(self, alpha: float, omega_dot: float, omega_ddot: float, lever_m: np.ndarray) -> np.ndarray:
        """Body-frame acceleration (m/s^2) of a point at ``lever_m`` (body frame,
        from M) while the probe turns about the pipe axis.

        The point is ``p = Rx(omega) q`` with ``q = (0, 0, z_D) + R0 lever``, so
        ``a_P = omega_ddot x X q' + omega_dot^2 x X (x X q')`` and, Rx(omega)
        commuting with the rotation about x, ``a_B = R0^T (omega_ddot (0, -q_z, q_y)
        + omega_dot^2 (0, -q_y, -q_z))``; independent of omega.
        """
        r0 = self.top_rotation(alpha)
        h = 0.5 * self.probe.track_m
        z_d = math.sqrt(max(self.pipe.radius_m**2 - (h * math.cos(alpha)) ** 2, 0.0))
        q = np.array([0.0, 0.0, z_d]) + r0 @ lever_m
        a_top = np.array([0.0, -omega_ddot * q[2] - omega_dot**2 * q[1], omega_ddot * q[1] - omega_dot**2 * q[2]])
        return r0.T @ a_top

    def pose_rates(self, alpha: float, w_body: np.ndarray) -> tuple[np.ndarray, float]:
        """((omega_dot, alpha_dot) rad/s, |off-model rate| rad/s) for a body rate w_B."""
        g, pinv = self.matrix(alpha)
        rates = pinv @ w_body
        off = float(np.linalg.norm(w_body - g @ rates))
        return rates, off


@dataclass
class UpdateResult:
    """What one accelerometer update did."""

    nis: float  # normalized innovation squared
    threshold: float  # gate (chi-square quantile)
    accepted: bool
    dof: int


DIM_X = 6


class PoseFilter:
    """UKF on ``[omega, alpha, omega_dot, alpha_dot, b_omega, b_alpha]`` for one probe on one pipe.

    Args:
        probe, pipe: geometry (SI).
        mounts: R_BS of each sensor, by sensor index.
        g: gravity (m/s^2).
        gate_sigma: innovation gate as a normal z (e.g. 4).
    """

    def __init__(
        self,
        probe: Probe,
        pipe: Pipe,
        mounts: dict[int, np.ndarray],
        g: float = STANDARD_GRAVITY,
        gate_sigma: float = 4.0,
    ) -> None:
        sigma_points, ukf_class = _filter_classes()
        self.probe = probe
        self.pipe = pipe
        self.mounts = {k: np.asarray(v, dtype=float) for k, v in mounts.items()}
        self.g = float(g)
        self.gate_sigma = float(gate_sigma)
        self.rate_map = RateMap(probe, pipe)
        points = sigma_points(DIM_X, alpha=1.0, beta=2.0, kappa=0.0, subtract=_sigma_subtract)
        self.ukf = ukf_class(
            dim_x=DIM_X,
            dim_z=6,
            dt=0.01,
            hx=self._hx_row,
            fx=self._fx,
            points=points,
            x_mean_fn=state_mean,
            residual_x=residual_x,
            state_add=state_add,
        )
        self._gates = {k: chi2_quantile(k, self.gate_sigma) for k in (3, 6)}
        self._floor_cache: tuple | None = None
        self._floor_tol = math.radians(0.2)

    # ------------------------------------------------------------------ models

    @staticmethod
    def _fx(x: np.ndarray, dt: float, rates: np.ndarray | None = None) -> np.ndarray:
        """State transition over dt (s).

        With gyro-derived rates u: rates = u - b, angles += dt (rate_prev +
        rate)/2 (trapezoid).  Without: angles += dt rate (constant velocity).
        The biases b are constant here (their random walk is in Q).
        """
        y = x.copy()
        if rates is None:
            # x_k+1 = x_k + dt * xdot_k
            y[0:2] = x[0:2] + dt * x[2:4]
        else:
            # xdot_k+1 = u_k+1 - b_k ; x_k+1 = x_k + dt * (xdot_k + xdot_k+1) / 2
            new = rates - x[4:6]
            y[0:2] = x[0:2] + 0.5 * dt * (x[2:4] + new)
            y[2:4] = new
        y[0] = y[0] % TWO_PI
        y[1] = _wrap(y[1])
        return y

    @staticmethod
    def _hx_row(x: np.ndarray, rows) -> np.ndarray:
        # The measurement sigmas are computed in one vectorized batch by
        # measure() (same order as ukf.sigmas_f); filterpy asks for them one
        # point at a time, so hand them over in order.
        return next(rows)

    def measure(self, sigmas: np.ndarray, sensors: tuple[int, ...]) -> np.ndarray:
        """Forward model for state rows (N, 4): (N, 3*len(sensors)) m/s^2."""
        f_b, _, valid = reading_and_jacobian(sigmas[:, 1], sigmas[:, 0], self.probe, self.pipe, self.g)
        if not np.all(valid):
            raise GeometryError("a sigma point left the poses where the probe rests on three contacts")
        return np.concatenate([f_b @ self.mounts[s] for s in sensors], axis=-1)

    # ------------------------------------------------------------------ API

    def initialize(
        self,
        omega: float,
        alpha: float,
        cov_angles: np.ndarray,
        rate_std: float = 0.2,
        bias: np.ndarray | None = None,
        bias_std: float = math.radians(0.1),
    ) -> None:
        """Start at (omega, alpha) rad with a 2x2 covariance (rad^2), rates
        0 +- rate_std (rad/s) and rate biases ``bias`` (default 0) +- bias_std."""
        b = np.zeros(2) if bias is None else np.asarray(bias, dtype=float)
        self.ukf.x = np.array([omega % TWO_PI, _wrap(alpha), 0.0, 0.0, b[0], b[1]])
        p = np.zeros((DIM_X, DIM_X))
        p[:2, :2] = cov_angles
        p[2, 2] = p[3, 3] = rate_std**2
        p[4, 4] = p[5, 5] = bias_std**2
        self.ukf.P = p
        self.ukf.x_post = self.ukf.x.copy()
        self.ukf.P_post = p.copy()

    @property
    def x(self) -> np.ndarray:
        return self.ukf.x

    @property
    def P(self) -> np.ndarray:
        return self.ukf.P

    def predict(
        self,
        dt: float,
        w_body: np.ndarray | None,
        rate_std: float,
        accel_std: float = 0.5,
        bias_walk: float = math.radians(0.01),
    ) -> float:
        """Prior over dt (s) from the body rate w_B (rad/s, at-rest offsets removed) or none.

        Args:
            rate_std: 1-sigma of the gyro-derived pose rates (rad/s): noise,
                scale errors, off-model motion.
            accel_std: angular acceleration 1-sigma (rad/s^2) for the
                constant-velocity model without a gyro.
            bias_walk: random walk of the rate biases (rad/s per sqrt(s)).
        Returns:
            the off-model body rate (rad/s, 0 without a gyro).
        """
        q = np.zeros((DIM_X, DIM_X))
        # rate biases: random walk, q = walk^2 dt
        q[4, 4] = q[5, 5] = bias_walk**2 * dt
        off = 0.0
        if w_body is not None:
            rates, off = self.rate_map.pose_rates(float(self.ukf.x[1]), w_body)
            var = rate_std**2 + off**2
            # angle noise from the integrated rate noise: (dt * sigma)^2 ; rates: sigma^2
            q[0, 0] = q[1, 1] = (dt**2) * var
            q[2, 2] = q[3, 3] = var
            q[0, 2] = q[2, 0] = q[1, 3] = q[3, 1] = 0.5 * dt * var
            self.ukf.Q = q
            self.ukf.predict(dt=dt, UT=circular_ut, rates=rates)
        else:
            var = accel_std**2
            # white angular acceleration: discrete Wiener process
            q[0, 0] = q[1, 1] = dt**4 / 4.0 * var
            q[0, 2] = q[2, 0] = q[1, 3] = q[3, 1] = dt**3 / 2.0 * var
            q[2, 2] = q[3, 3] = dt**2 * var
            self.ukf.Q = q
            self.ukf.predict(dt=dt, UT=circular_ut)
        self.ukf.P = 0.5 * (self.ukf.P + self.ukf.P.T)
        return off

    def cross_covariance(self) -> np.ndarray:
        """``C = Cov(x_k, x_{k+1}^-)`` of the last :meth:`predict` (DIM_X x DIM_X): the
        posterior it started from against the prior it gave, from the sigma points it
        propagated, ``sum_i Wc_i (chi_i - x_k)(f(chi_i) - x_{k+1}^-)^T`` (angles wrapped);
        what an RTS smoother needs (:mod:`.smoother`)."""
        ukf = self.ukf
        return (residual_rows(ukf.sigmas_pre, ukf.x_pre).T * ukf.Wc) @ residual_rows(ukf.sigmas_prop, ukf.x)

    #: Consider states (Schmidt): none in this model.
    consider: tuple[int, ...] = ()

    def update(self, z: np.ndarray, sensors: tuple[int, ...], r: np.ndarray, force: bool = False) -> UpdateResult:
        """Correct with accelerometer readings z (3 per sensor, m/s^2, sensor frames).

        Args:
            r: measurement covariance (m/s^2)^2: a (len(z),) diagonal or a full matrix.
            force: skip the gate (used right after acquisition).
        """
        ukf = self.ukf
        h = self.measure(ukf.sigmas_f, sensors)
        dof = h.shape[1]
        # predicted measurement and innovation covariance (unscented transform)
        zp = ukf.Wm @ h
        dz = h - zp
        r_mat = np.diag(r) if np.ndim(r) == 1 else np.asarray(r, dtype=float)
        s = (dz.T * ukf.Wc) @ dz + r_mat
        y = z - zp
        # NIS = y^T S^-1 y
        nis = float(y @ np.linalg.solve(s, y))
        gate = self._gates.get(dof) or chi2_quantile(dof, self.gate_sigma)
        if not force and nis > gate:
            ukf.x_post = ukf.x.copy()
            ukf.P_post = ukf.P.copy()
            return UpdateResult(nis, gate, False, dof)
        ukf.update(z, R=r_mat, hx=self._hx_row, rows=iter(h))
        ukf.P = 0.5 * (ukf.P + ukf.P.T)
        return UpdateResult(nis, gate, True, dof)

    def consider_heading(self) -> None:
        """Undo the last update's correction of the heading, Schmidt style.

        Where gravity hardly sees the heading, the accelerometers' residual
        offsets (which the filter does not model) would pull it along the
        poses that read alike; the heading is then a *consider* state: its
        estimate is not corrected and its variance not reduced, while its
        correlations are kept.  With K' the gain whose heading row is zero and
        Pxz = K S the cross-covariance:
        ``x+ = x- + K' y``, ``P+ = P- - K' Pxz^T - Pxz K'^T + K' S K'^T``.
        """
        ukf = self.ukf
        k = np.array(ukf.K, dtype=float)
        pxz = k @ ukf.S
        kc = k.copy()
        kc[1, :] = 0.0
        # x+ = x- + K' y
        ukf.x = state_add(ukf.x_prior.copy(), kc @ ukf.y)
        # P+ = P- - K' Pxz^T - Pxz K'^T + K' S K'^T
        p = ukf.P_prior - kc @ pxz.T - pxz @ kc.T + kc @ ukf.S @ kc.T
        ukf.P = 0.5 * (p + p.T)
        ukf.x_post = ukf.x.copy()
        ukf.P_post = ukf.P.copy()

    def floor_cov(self, bias_std: float, sensors: tuple[int, ...]) -> np.ndarray:
        """:func:`bias_floor` at the current state (cached while the pose moves
        less than 0.2 deg)."""
        if not sensors:
            return np.full((2, 2), np.inf)
        w, a = float(self.ukf.x[0]), float(self.ukf.x[1])
        key = (sensors, bias_std)
        c = self._floor_cache
        if c is not None and c[0] == key and abs(_wrap(w - c[1])) < self._floor_tol and abs(_wrap(a - c[2])) < self._floor_tol:
            return c[3]
        out = bias_floor(w, a, self.probe, self.pipe, [self.mounts[s] for s in sensors], bias_std, self.g)
        self._floor_cache = (key, w, a, out)
        return out


_DELTAS = np.radians([0.01, 0.03, 0.1, 0.3, 0.6, 1.0, 1.5, 2.0, 3.0, 4.0, 6.0, 8.0, 12.0, 20.0, 30.0, 60.0])


def bias_floor(
    omega: float, alpha: float, probe: Probe, pipe: Pipe, mounts, bias_std: float, g: float = STANDARD_GRAVITY
) -> np.ndarray:
    """Angle covariance (rad^2, 2x2 [omega, alpha]) that an unknown constant
    accelerometer offset of ``bias_std`` (m/s^2) per axis of each sensor
    (mounts: R_BS of the sensors used) leaves at the pose (omega, alpha) rad.

    Linear model: ``bias_std^2 (J^T J)^-1`` with J the stacked Jacobian.  It
    fails where an angle is seen only to second order (the heading of a long
    probe at 12:00, where the contacts' pitch is extremal: J = 0 there), so
    each angle's standard deviation is at least ``delta``: the smallest change
    of that angle that moves the stacked reading by ``bias_std`` once the
    other angle has compensated what it can (the profile: the change minus
    its projection on the other angle's direction), which equals the linear
    value for a linear model.
    """
    d = _DELTAS
    n = d.size
    om = np.concatenate([[omega], omega + d, omega - d, np.full(2 * n, omega)])
    al = np.concatenate([[alpha], np.full(2 * n, alpha), alpha + d, alpha - d])
    f_b, jac, valid = reading_and_jacobian(al, om, probe, pipe, g)
    mounts = [np.asarray(m, dtype=float) for m in mounts]
    j = np.concatenate([m.T @ jac[0] for m in mounts])  # stacked, columns d/dalpha, d/domega
    diff = np.concatenate([(f_b - f_b[0]) @ m for m in mounts], axis=-1)  # (poses, 3k)
    jj = j.T @ j
    jj = jj[::-1, ::-1] + np.eye(2) * 1e-12  # reorder to [omega, alpha]
    cov = bias_std**2 * np.linalg.inv(jj)
    out = cov.copy()
    # angle i moves (segment lo..), the other angle's direction is j[:, other]
    for i, (lo, other) in enumerate(((1, 0), (1 + 2 * n, 1))):
        seg = diff[lo : lo + 2 * n]
        jo = j[:, other]
        no = float(jo @ jo)
        if no > 1e-12:
            seg = seg - np.outer(seg @ jo / no, jo)
        dist = np.linalg.norm(seg, axis=-1)
        dist[~valid[lo : lo + 2 * n]] = np.inf  # an impossible pose is as good as far away
        reach = np.minimum(dist[:n], dist[n:])
        idx = np.flatnonzero(reach >= bias_std)
        if idx.size == 0:
            delta = math.pi
        elif idx[0] == 0:
            delta = float(d[0]) * bias_std / max(float(reach[0]), 1e-300)
        else:
            k = idx[0]
            # interpolate between the last delta below and the first above
            f = (bias_std - reach[k - 1]) / max(reach[k] - reach[k - 1], 1e-300)
            delta = float(d[k - 1] + f * (d[k] - d[k - 1]))
        out[i, i] = min(max(float(cov[i, i]), delta**2), math.pi**2)
    # keep the linear correlation coefficient
    rho = cov[0, 1] / math.sqrt(cov[0, 0] * cov[1, 1])
    out[0, 1] = out[1, 0] = rho * math.sqrt(out[0, 0] * out[1, 1])
    return out
