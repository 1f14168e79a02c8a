"""The filter model: state, process, measurement and their noise, for one probe on one pipe.

State (:data:`DIM_X` = 16 entries, SI units)::

    x = [omega, alpha,            clock angle, heading (rad)
         omega_dot, alpha_dot,    pose rates (rad/s)
         b_x, b_y, b_z,           zero-rate offset of the gyros in use, body frame (rad/s)
         o0_x, o0_y, o0_z,        accelerometer offset of s0, its sensor frame (m/s^2)
         o1_x, o1_y, o1_z,        accelerometer offset of s1, its sensor frame (m/s^2)
         a_x, a_y, a_z]           body acceleration the pose does not explain, body frame (m/s^2)

Process (one update of ``dt`` s), driven by the body rate ``u`` that the
gyroscopes measure (offsets not removed; each sensor's difference from the
common offset is removed before, :mod:`.stillness`):

* On the pipe ``R_PB(alpha, omega) = Rx(omega) R0(alpha)``, so the body rate is
  ``w_B = G(alpha) [omega_dot, alpha_dot]`` with ``G = [a c]`` (:class:`RateMap`).
  The pose rates are the least-squares map of the measured rate without its
  offset, ``rates' = G^+ (u - b)``, and the angles integrate them with the
  trapezoid rule, ``theta' = theta + dt (rates + rates') / 2``.  ``G^+`` is
  taken at the estimated heading, so the whole prediction is linear in the
  state: ``x' = F x + B u`` and ``P' = F P F^T + Q`` exactly (filterpy's
  ``predict``).  Without a gyro the pose rates are constant (a Wiener process).
* The gyro offset ``b`` is a random walk (``gyro_bias_walk``); its variance
  enters the angles through ``F`` (it grows like ``T^2`` when integrated, as a
  constant offset does), not as white noise; it moves faster while the
  temperature changes (``gyro_tco``).
* The accelerometer offsets are first-order Gauss-Markov: ``o' = phi o``,
  ``phi = exp(-dt / tau - (turn / TURN_RAD) s_o)``.  What a sensor reads as its
  offset is its zero-g offset plus what its residual scale and cross-axis
  errors make of gravity (``accel_scale_error``) and what the misalignment
  ``delta_s`` of its true frame against the configured mount makes of it
  (``mount_std``: ``R_delta^T f_S - f_S ~ f_S x delta_s``, at most ``|delta_s| g``
  per axis, none along gravity), which change as gravity
  turns in the sensor's frame: so the offsets decorrelate with the angle
  ``turn`` (rad) by which gravity turned in the sensor frame over the update,
  besides time, but only in the share ``s_o = ((e g)^2 + (sigma_m,s g)^2) /
  (sigma_o(T)^2 + (e g)^2 + (sigma_m,s g)^2)`` of their variance that the
  orientation makes (the zero-g offset does not change as the sensor turns: to
  first order the noise a turn injects is ``2 turn / TURN_RAD`` times the
  orientation part alone).  Their stationary variance is ``sigma_o(T)^2 + (e g)^2 + (sigma_m,s g)^2``;
  what the temperature has changed since the calibration widens
  ``sigma_o(T)`` and each update's temperature change makes them wander
  faster (``accel_tco``).
* The unexplained body acceleration ``a`` (a push, tremor, the lever arm of a
  turn the model does not follow) is first-order Gauss-Markov too, with a
  short correlation time (:data:`ACCEL_TAU_S`) and a stationary variance the
  noise model sets from what the readings show (:mod:`.noise`).  It hits both
  sensors at once and stays correlated over many updates: a push along the
  pipe reads like a heading change near 12:00 and 6:00 (the heading's signal
  lies along the pipe axis there), and only the gyroscope, through this
  state, tells the two apart.

Measurement: the readings of the usable accelerometers (3 values each, sensor
frames) are ``z_s = (f_B(alpha, omega) + a) R_BS + o_s + v`` with ``f_B`` the
forward model (:mod:`cpe_service.contact.geometry`).  Only the two angles enter
non-linearly, so the update is an unscented transform over ``(omega, alpha)``
alone (a 3 x 3 grid of sigma points, :func:`angle_points`) plus the exact
linear-Gaussian terms of every other state: with ``A = P_tt^-1 P_tx`` the regression of the
state on the angles,

    Cov(x, h) = A^T P_th,     Pxz = A^T P_th + P H_o^T,
    S = P_hh + H_o A^T P_th + (H_o A^T P_th)^T + H_o P H_o^T + R,

and the innovation taken against the reading at the estimate (the centre
sigma point; the pose's error does not change from update to update, so the
curvature that shifts the points' mean is not a difference to correct), which
is what a UKF on the whole augmented state gives (its sigma points along
the linear states leave ``h`` at the mean angles), at a fraction of the cost:
``tests/test_filter_model.py`` checks the two against filterpy's own UKF on
the augmented state (stock Merwe points for the 5-point set; the grid as a
point set over the augmented state for the grid).  The accelerometer offsets are *estimated* (their gains
are optimal) or, with ``estimate_offsets=False``, *considered* (Schmidt: their
gains are zero, their covariance and correlations kept).

Linear pseudo-measurements (:meth:`PoseFilter.update_linear`): the zero rate
of a still window on the gyro offset (:meth:`PoseFilter.zero_rate`) and the
rotation the pipe model does not allow (:meth:`PoseFilter.model_rate`).

Angles are circular: ``omega`` in [0, 2 pi), ``alpha`` in (-pi, pi];
differences are wrapped.  An update whose normalized innovation squared
exceeds the chi-square quantile of ``gate_sigma`` is rejected (taps, pushes).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..contact.geometry import STANDARD_GRAVITY, Pipe, Probe, body_rotation, reading, reading_and_jacobian
from ..errors import GeometryError
from .ukf import TWO_PI, _wrap, chi2_quantile
from .vec3 import norm, sym3_max_eig

DIM_X = 16
OMEGA, ALPHA = 0, 1
RATES = slice(2, 4)
GYRO_BIAS = slice(4, 7)
#: The unexplained body acceleration's slice of the state.
ACCEL = slice(13, 16)
#: Its correlation time (s): tremor and the start and stop of a push.
ACCEL_TAU_S = 0.3
_EYE2, _EYE3, _EYE6, _EYE_X = np.eye(2), np.eye(3), np.eye(6), np.eye(16)

#: How long (s) a rotation the pipe model cannot make is taken to last (its effect on the pose).
OFF_MODEL_S = 0.5
#: Gravity turning by this angle in the sensor frame (rad) decorrelates the offsets by 1/e.
TURN_RAD = 1.0
#: The accelerometer offsets' slice of the state, per sensor.
OFFSETS = {0: slice(7, 10), 1: slice(10, 13)}

#: Merwe's scaled sigma points (filterpy's ``MerweScaledSigmaPoints``) with
#: alpha = 1, beta = 2 and kappa = 1: n + kappa = 3, the spread that matches a
#: Gaussian's fourth moment in each direction.
SIGMA_ALPHA, SIGMA_BETA, SIGMA_KAPPA = 1.0, 2.0, 1.0


def sigma_weights(n: int = 2, alpha: float = SIGMA_ALPHA, beta: float = SIGMA_BETA, kappa: float = SIGMA_KAPPA):
    """(c, Wm, Wc) of Merwe's scaled sigma points (filterpy's
    ``MerweScaledSigmaPoints``): points ``x +- sqrt(c) L_j`` with ``c = lambda + n``."""
    lam = alpha**2 * (n + kappa) - n
    c = lam + n
    wm = np.full(2 * n + 1, 0.5 / c)
    wc = wm.copy()
    wm[0] = lam / c
    wc[0] = lam / c + (1.0 - alpha**2 + beta)
    return c, wm, wc


def angle_points(kind: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Sigma points over the two angles in Cholesky coordinates: (xi (N, 2), Wm (N,), Wc (N,));
    the points are ``theta + L xi_i`` with ``L`` the lower Cholesky factor of ``P_tt``.

    ``"merwe"``: the 5 points of :func:`sigma_weights` (``+- sqrt(3)`` on each axis).
    ``"grid"``: the 3 x 3 Gauss-Hermite product (nodes ``0, +- sqrt(3)``, weights
    2/3 and 1/6 per axis): the 4 corner points see the product of the two
    angles, which the 5 axis points cannot.  Near 12:00 and 6:00 the heading is
    seen through ``sin(omega) x heading``: with the clock angle itself
    uncertain, the sign of that slope is, and only the corners carry that
    variance into ``S`` (the axis points would take the heading as observed).
    """
    r3 = math.sqrt(3.0)
    if kind == "merwe":
        c, wm, wc = sigma_weights()
        sc = math.sqrt(c)
        xi = np.array([[0.0, 0.0], [sc, 0.0], [0.0, sc], [-sc, 0.0], [0.0, -sc]])
        return xi, wm, wc
    if kind == "grid":
        nodes = np.array([0.0, r3, -r3])
        w1 = np.array([2.0 / 3.0, 1.0 / 6.0, 1.0 / 6.0])
        xi = np.array([[a, b] for a in nodes for b in nodes])
        w = np.array([wa * wb for wa in w1 for wb in w1])
        return xi, w, w.copy()
    raise ValueError(f"unknown sigma points {kind!r}")


@dataclass(frozen=True)
class ModelNoise:
    """The model's noise parameters (SI; 1-sigma unless said).

    Attributes:
        gyro_noise: per-axis noise of one update's mean body rate (rad/s).
        gyro_scale_error: scale and cross-axis error of the gyroscopes (fraction of the rate).
        scale_corr_updates: updates over which the scale error stays correlated
            (it counts ``sqrt(scale_corr_updates)`` times as white noise).
        gyro_bias_walk: random walk of the zero-rate offset (rad/s per sqrt(s)).
        gyro_tco: the zero-rate offset's temperature coefficient (rad/s per K).
        offset_std: stationary 1-sigma of each accelerometer offset at the
            calibration temperature (m/s^2): one number for both sensors, or one per
            sensor index (0, 1): a calibrated sensor's residual, an uncalibrated one's
            as-delivered spread (:mod:`.priors`).
        offset_tau_s: the offsets' correlation time (s).
        accel_tco: the accelerometer offsets' temperature coefficient (m/s^2 per K).
        accel_scale_error: scale and cross-axis error of the accelerometers (fraction; one
            number, or one per sensor index like ``offset_std``): an error that reads as an
            offset which changes with the sensor's orientation.
        angular_accel: angular acceleration driving the pose rates without a gyro (rad/s^2).
        mount_std: per sensor index (0, 1), 1-sigma per axis of the misalignment of the
            sensor's true frame against its configured mount (rad): no accelerometer
            calibration off the pipe sees how the sensors sit in the probe body, and it reads
            as an offset of up to ``mount_std g`` that turns with the sensor.
    """

    gyro_noise: float
    gyro_scale_error: float
    scale_corr_updates: float
    gyro_bias_walk: float
    gyro_tco: float
    offset_std: float | tuple[float, float]
    offset_tau_s: float
    accel_tco: float
    accel_scale_error: float | tuple[float, float] = 0.0
    angular_accel: float = 0.5
    mount_std: tuple[float, float] = (0.0, 0.0)

    @staticmethod
    def _per_sensor(v: float | tuple[float, float]) -> np.ndarray:
        """A per-sensor quantity as (2,): one number stands for both sensors."""
        a = np.broadcast_to(np.asarray(v, dtype=float), (2,))
        return a.copy()

    def offset_var(self) -> np.ndarray:
        """Per entry of the offsets' slice (6,), ((m/s^2)^2): each offset's stationary
        variance at the calibration temperature, ``sigma_o,s^2``."""
        return np.repeat(self._per_sensor(self.offset_std) ** 2, 3)

    def orientation_var(self, g: float) -> np.ndarray:
        """Per entry of the offsets' slice (6,), ((m/s^2)^2): the part of each offset's
        stationary variance that the orientation errors make of gravity ``g`` (m/s^2),
        ``(e_s g)^2 + (sigma_m,s g)^2``."""
        scale = (self._per_sensor(self.accel_scale_error) * g) ** 2
        mount = (np.asarray(self.mount_std, dtype=float) * g) ** 2
        return np.repeat(scale + mount, 3)


@dataclass
class UpdateResult:
    """What one update did."""

    nis: float  # normalized innovation squared
    threshold: float  # gate (chi-square quantile)
    accepted: bool
    dof: int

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
        self._r0 = _EYE3
        self._normal = np.zeros(3)
        self._pp = np.zeros((2, 2))

    def _fresh(self, alpha: float) -> bool:
        """The cache holds heading alpha (rad) within ``tol``."""
        return self._alpha is not None and abs(_wrap(alpha - self._alpha)) <= self.tol

    def matrix(self, alpha: float) -> tuple[np.ndarray, np.ndarray]:
        """(G (3x2), pinv(G) (2x3)) at heading alpha (rad)."""
        if not self._fresh(float(alpha)):
            h = 1e-6
            r = body_rotation(np.array([alpha - h, alpha, alpha + h]), 0.0, self.probe, self.pipe)
            a = r[1, 0, :]  # R0^T x_P: first row of R0
            dr = (r[2] - r[0]) / (2.0 * h)
            s = r[1].T @ dr  # skew: R0^T dR0/dalpha
            c = np.array([s[2, 1], s[0, 2], s[1, 0]])
            self._g = np.stack([a, c], -1)
            self._pinv = np.linalg.pinv(self._g)
            nv = np.array([a[1] * c[2] - a[2] * c[1], a[2] * c[0] - a[0] * c[2], a[0] * c[1] - a[1] * c[0]])
            self._normal = nv / max(float(np.linalg.norm(nv)), 1e-12)
            self._r0 = r[1]
            self._pp = self._pinv @ self._pinv.T
            self._alpha = float(alpha)
        return self._g, self._pinv

    def frame(self, alpha: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(G, pinv(G), pinv(G) pinv(G)^T, the off-axis ``n``) at heading alpha (rad), cached
        like :meth:`matrix`: what one prediction needs, in one call."""
        self.matrix(alpha)
        return self._g, self._pinv, self._pp, self._normal

    def rotation(self, alpha: float, omega: float) -> np.ndarray:
        """R_PB(alpha, omega) = Rx(omega) R0(alpha), from the cached R0 turned on by the heading
        rate's axis ``c`` over the difference in heading (exact to the square of that
        difference, under 0.25 deg): no forward model per update."""
        self.matrix(alpha)
        da = _wrap(float(alpha) - self._alpha)
        c0, c1, c2 = (self._g[:, 1] * da).tolist()
        # I + K + K^2 / 2 with K = [c]x, written out (K^2 = c c^T - |c|^2 I)
        r0 = self._r0 @ np.array([
            [1.0 + 0.5 * (-c2 * c2 - c1 * c1), -c2 + 0.5 * (c1 * c0), c1 + 0.5 * (c2 * c0)],
            [c2 + 0.5 * (c0 * c1), 1.0 + 0.5 * (-c2 * c2 - c0 * c0), -c0 + 0.5 * (c2 * c1)],
            [-c1 + 0.5 * (c0 * c2), c0 + 0.5 * (c1 * c2), 1.0 + 0.5 * (-c1 * c1 - c0 * c0)],
        ])
        cw, sw = math.cos(omega), math.sin(omega)
        rx = np.array([[1.0, 0.0, 0.0], [0.0, cw, -sw], [0.0, sw, cw]])
        return rx @ r0

    def off_axis(self, alpha: float) -> np.ndarray:
        """Unit body-frame axis about which the pipe model allows no rotation at
        heading alpha: ``a x c`` normalized (cached like :meth:`matrix`)."""
        self.matrix(alpha)
        return self._normal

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


class PoseFilter:
    """The pose filter of one probe on one pipe (see the module docstring).

    Args:
        probe, pipe: geometry (SI).
        mounts: R_BS of each sensor, by sensor index.
        noise: the model's noise parameters.
        g: gravity (m/s^2).
        gate_sigma: innovation gate as a normal z (e.g. 4).
        gyro_bias_std: 1-sigma of the gyro offset before anything is learnt (rad/s).
        estimate_offsets: estimate the accelerometer offsets (True) or consider them (Schmidt).
        sigma: the angles' sigma points (:func:`angle_points`).
        nonlinear_updates: updates over which the error of the Gaussian update's
            linearization persists (see :meth:`update`); 1: none.

    ``x`` and ``P`` are the state and covariance; a new filter has zero angles
    and rates, zero offsets with their prior covariance, and is started at a
    pose by :meth:`initialize_pose`.  ``F`` and ``Q`` are the last
    prediction's transition and process noise (``x' = F x + B u``, wrapped).
    """

    def __init__(
        self,
        probe: Probe,
        pipe: Pipe,
        mounts: dict[int, np.ndarray],
        noise: ModelNoise,
        g: float = STANDARD_GRAVITY,
        gate_sigma: float = 4.0,
        gyro_bias_std: float = math.radians(0.5),
        estimate_offsets: bool = True,
        sigma: str = "grid",
        nonlinear_updates: float = 1.0,
    ) -> None:
        self.probe = probe
        self.pipe = pipe
        self.mounts = {k: np.asarray(v, dtype=float) for k, v in mounts.items()}
        self.noise = noise
        self.g = float(g)
        self.gate_sigma = float(gate_sigma)
        self.estimate_offsets = bool(estimate_offsets)
        self.rate_map = RateMap(probe, pipe)
        self.offset_var = noise.offset_var()  # stationary variance of each offset now, (6,) (m/s^2)^2
        self.x = np.zeros(DIM_X)
        self.P = np.zeros((DIM_X, DIM_X))
        self.P[GYRO_BIAS, GYRO_BIAS] = _EYE3 * gyro_bias_std**2
        # what the scale, cross-axis and mount errors make of gravity, per offset entry ((m/s^2)^2)
        self.orient_var = noise.orientation_var(self.g)
        self.P[7:13, 7:13] = np.diag(self.offset_var + self.orient_var)
        self.accel_var = 0.0  # stationary variance of the unexplained acceleration now ((m/s^2)^2)
        self._h_lin: dict[tuple[int, ...], np.ndarray] = {}
        self._xi, self.Wm, self.Wc = angle_points(sigma)
        self.nonlinear_updates = float(nonlinear_updates) if sigma == "grid" else 1.0
        self._gates: dict[tuple[int, float], float] = {}
        self.off_sigma = noise.gyro_noise  # what noise and the offset explain of the off-model rate (rad/s)
        self.off_rate = 0.0  # the last prediction's rate about the left-out axis, offset removed (rad/s)
        self.F = np.eye(DIM_X)
        self.Q = np.zeros((DIM_X, DIM_X))
        self._p_post = self.P

    # ------------------------------------------------------------------ set-up

    def initialize_pose(self, omega: float, alpha: float, cov_angles: np.ndarray, rate_std: float = 0.2) -> None:
        """Start at (omega, alpha) rad with a 2x2 covariance (rad^2) and rates 0 +- rate_std
        (rad/s).  The gyro and accelerometer offsets keep their estimate and
        covariance (they belong to the sensors, not to the placement); the new
        pose is independent of them until the next update correlates them."""
        x, p = self.x, self.P
        x[OMEGA] = omega % TWO_PI
        x[ALPHA] = _wrap(alpha)
        x[RATES] = 0.0
        p[:4, :] = 0.0
        p[:, :4] = 0.0
        p[:2, :2] = cov_angles
        p[2, 2] = p[3, 3] = rate_std**2

    def set_offset_drift(self, drift_mps2: float | np.ndarray) -> None:
        """The accelerometer offsets may have drifted by ``drift_mps2`` (1-sigma per
        axis; one number, or one per sensor index (2,)) since the calibration
        (temperature): their stationary variance becomes ``offset_std^2 + drift^2``
        and their covariance grows to it (never shrinks)."""
        drift = np.repeat(np.broadcast_to(np.asarray(drift_mps2, dtype=float), (2,)), 3)
        new = self.noise.offset_var() + drift**2
        grow = np.maximum(new - self.offset_var, 0.0)
        if np.any(grow > 0.0):
            # P_oo += diag(new - old): a wider prior, the estimate kept
            self.P[7:13, 7:13] += np.diag(grow)
        self.offset_var = new

    def mirror(self) -> None:
        """Move to the twin pose that reads the same on a level pipe,
        ``(alpha + pi, 2 pi - omega)``, with ``omega_dot`` negated: the covariance
        is ``D P D`` with D = diag(-1, 1, -1, 1, ...) (the sign of P[0, 1] flips)."""
        x = self.x
        x[OMEGA] = (-x[OMEGA]) % TWO_PI
        x[ALPHA] = _wrap(x[ALPHA] + math.pi)
        x[2] = -x[2]
        d = np.ones(DIM_X)
        d[0] = d[2] = -1.0
        self.P = self.P * np.outer(d, d)

    @property
    def gyro_bias(self) -> np.ndarray:
        """The estimated gyro offset, body frame (rad/s)."""
        return self.x[GYRO_BIAS]

    def gyro_bias_var(self) -> float:
        """The gyro offset's variance along its least known axis: the largest eigenvalue of
        its covariance (rad^2/s^2; in closed form, no eigen-solve per update)."""
        return sym3_max_eig(self.P[GYRO_BIAS, GYRO_BIAS])

    # ------------------------------------------------------------------ process

    def predict(
        self, dt: float, u: np.ndarray | None, dtemp_k: float = 0.0, turn_rad: float = 0.0, accel_var: float | None = None
    ) -> float:
        """The prior over dt (s): ``x' = F x + B u``, ``P' = F P F^T + Q``.

        Args:
            u: the body rate the gyros measure (rad/s, offsets not removed), or None.
            dtemp_k: the sensors' temperature change over dt (K).
            turn_rad: the angle by which gravity turned in the sensors' frame over dt (rad).
            accel_var: the stationary variance of the unexplained body acceleration from
                now on ((m/s^2)^2 per axis; None: unchanged).
        Returns:
            the off-model body rate (rad/s): the part of ``u - b`` that the pipe
            model cannot make (0 without a gyro).
        """
        x, n = self.x, self.noise
        self._p_post = self.P  # the posterior this prediction starts from (the smoother's cross-covariance)
        f = _EYE_X.copy()
        q = np.zeros((DIM_X, DIM_X))
        # diagonal views (every 17th entry of the flat 16 x 16): one assignment per block
        f_diag, q_diag = f.reshape(-1)[:: DIM_X + 1], q.reshape(-1)[:: DIM_X + 1]
        bu = np.zeros(DIM_X)  # B u: what the gyro rate adds
        off = 0.0
        if u is not None:
            g_mat, pinv, pp, nv = self.rate_map.frame(float(x[ALPHA]))
            u = np.asarray(u, dtype=float)
            w = u - x[GYRO_BIAS]
            self.off_rate = float(nv @ w)  # signed, about the left-out axis
            off = norm(w - g_mat @ (pinv @ w))
            rate = norm(w)
            # rates' = G+ (u - b) ; theta' = theta + dt (rates + rates') / 2
            gu = pinv @ u
            half_dt = 0.5 * dt
            bu[0:2] = half_dt * gu
            bu[2:4] = gu
            f[0, 2] = f[1, 3] = half_dt
            f_diag[2:4] = 0.0
            f[0:2, GYRO_BIAS] = -half_dt * pinv
            f[2:4, GYRO_BIAS] = -pinv
            # the rate noise: gyro noise, scale error (correlated), and the rotation the pipe
            # model cannot make beyond what those and the offset's uncertainty explain: the
            # pose may change in ways the gyro's projection does not follow, and such a
            # rotation lasts (counted once per OFF_MODEL_S, not as white noise)
            var_u = n.gyro_noise**2 + n.scale_corr_updates * (n.gyro_scale_error * rate) ** 2
            expected = var_u + float(nv @ self.P[GYRO_BIAS, GYRO_BIAS] @ nv)
            excess = max(0.0, off * off - 9.0 * expected)
            self.off_sigma = math.sqrt(expected)
            qr = var_u * pp  # + (OFF_MODEL_S / dt) excess I
            if excess > 0.0:
                qr.reshape(-1)[::3] += (OFF_MODEL_S / dt) * excess
            q[0:2, 0:2] = 0.25 * dt * dt * qr
            q[0:2, 2:4] = q[2:4, 0:2] = half_dt * qr
            q[2:4, 2:4] = qr
        else:
            # constant pose rates, white angular acceleration (discrete Wiener process)
            f[0, 2] = f[1, 3] = dt
            va = n.angular_accel**2
            q[0, 0] = q[1, 1] = dt**4 / 4.0 * va
            q[0, 2] = q[1, 3] = q[2, 0] = q[3, 1] = dt**3 / 2.0 * va
            q[2, 2] = q[3, 3] = dt**2 * va
        # gyro offset: random walk, faster while the temperature changes
        q_diag[GYRO_BIAS] = n.gyro_bias_walk**2 * dt + (n.gyro_tco * dtemp_k) ** 2
        # accelerometer offsets: Gauss-Markov in time and in the angle gravity turned, o' = phi o;
        # turning decorrelates only the part of each offset that the orientation errors make of
        # gravity (its share of the stationary variance), not the zero-g offset
        stationary = self.offset_var + self.orient_var
        if turn_rad > 0.0:
            phi = np.exp(-dt / n.offset_tau_s - (turn_rad / TURN_RAD) * (self.orient_var / stationary))
        else:
            phi = math.exp(-dt / n.offset_tau_s)
        f_diag[7:13] = phi
        q_diag[7:13] = (1.0 - phi * phi) * stationary + (n.accel_tco * dtemp_k) ** 2
        # unexplained acceleration: Gauss-Markov, a' = phi_a a
        if accel_var is not None:
            self.accel_var = float(accel_var)
        phi_a = math.exp(-dt / ACCEL_TAU_S)
        f_diag[ACCEL] = phi_a
        q_diag[ACCEL] = (1.0 - phi_a * phi_a) * self.accel_var
        # the linear Kalman prediction x' = F x + B u, P' = F P F^T + Q (then the angles wrapped):
        # filterpy.kalman.predict(x, P, F, Q, u=bu, B=1.0) does these very operations (its
        # B u is 1.0 * bu, its fading factor 1.0 * ...), so the same bits (tests/test_fast_paths.py);
        # written here, the daemon does not import filterpy and the scipy.linalg it loads
        # (0.40 s of every start, issue 14)
        x = np.dot(f, x) + bu
        p = np.dot(np.dot(f, self.P), f.T) + q
        x[OMEGA] = x[OMEGA] % TWO_PI
        x[ALPHA] = _wrap(float(x[ALPHA]))
        self.x = x
        self.P = 0.5 * (p + p.T)
        self.F, self.Q = f, q
        return off

    def cross_covariance(self) -> np.ndarray:
        """``C = Cov(x_k, x_{k+1}^-)`` of the last :meth:`predict`: the posterior it started
        from against the prior it gave.  The prediction is linear, ``x' = F x + B u``, so
        ``C = P_k F^T``: what an RTS smoother needs (:mod:`.smoother`)."""
        return self._p_post @ self.F.T

    @property
    def consider(self) -> tuple[int, ...]:
        """The state's Schmidt consider entries (the accelerometer offsets when they are
        considered, not estimated): the smoother leaves them as the filter had them."""
        return () if self.estimate_offsets else tuple(range(OFFSETS[0].start, OFFSETS[1].stop))

    # ------------------------------------------------------------------ measurement

    def measure(self, angles: np.ndarray, sensors: tuple[int, ...]) -> np.ndarray:
        """Forward model (no offsets) at angle rows (N, 2) [omega, alpha]: (N, 3 len(sensors)) m/s^2."""
        f_b, valid = reading(angles[:, 1], angles[:, 0], self.probe, self.pipe, self.g)
        if not np.all(valid):
            raise GeometryError("a sigma point left the poses where the probe rests on three contacts")
        return np.concatenate([f_b @ self.mounts[s] for s in sensors], axis=-1)

    def _gate(self, dof: int, z_sigma: float | None = None) -> float:
        """The chi-square quantile of ``dof`` degrees at ``z_sigma`` (the filter's gate when None)."""
        key = (dof, self.gate_sigma if z_sigma is None else float(z_sigma))
        g = self._gates.get(key)
        if g is None:
            g = self._gates[key] = chi2_quantile(*key)
        return g

    def update(self, z: np.ndarray, sensors: tuple[int, ...], r: np.ndarray, force: bool = False) -> UpdateResult:
        """Correct with accelerometer readings z (3 per sensor, sensor frames, m/s^2).

        Args:
            r: measurement covariance ((m/s^2)^2): a (len(z),) diagonal or a full matrix.
            force: skip the gate (right after an acquisition).
        Raises:
            GeometryError: a sigma point left the poses on three contacts.
            numpy.linalg.LinAlgError: the angles' covariance is not positive definite.
        """
        x, p = self.x, self.P
        ptt = p[:2, :2]
        # sigma points over the angles: theta +- sqrt(c) L_j, L the lower Cholesky factor of P_tt
        l11 = ptt[0, 0]
        if not l11 > 0.0:
            raise np.linalg.LinAlgError("the clock angle's variance is not positive")
        l11 = math.sqrt(l11)
        l21 = ptt[1, 0] / l11
        l22 = ptt[1, 1] - l21 * l21
        if not l22 > 0.0:
            raise np.linalg.LinAlgError("the angles' covariance is not positive definite")
        l22 = math.sqrt(l22)
        # dtheta_i = L xi_i
        xi = self._xi
        dth = np.empty_like(xi)
        dth[:, 0] = l11 * xi[:, 0]
        dth[:, 1] = l21 * xi[:, 0] + l22 * xi[:, 1]
        h = self.measure(x[:2] + dth, sensors)
        wm, wc = self.Wm, self.Wc
        h_mean = wm @ h
        dh = h - h_mean
        p_hh = (dh.T * wc) @ dh
        p_th = (dth.T * wc) @ dh  # Cov(theta, h)
        # Cov(x, h) = P_xt P_tt^-1 P_th: every state's regression on the angles, P_tt^-1 in
        # closed form from its Cholesky factor (P_tt^-1 = L^-T L^-1, L^-1 = [[1/l11, 0],
        # [-l21/(l11 l22), 1/l22]])
        i11, i22 = 1.0 / l11, 1.0 / l22
        i21 = -l21 * i11 * i22
        ptt_inv = np.array([[i11 * i11 + i21 * i21, i21 * i22], [i21 * i22, i22 * i22]])
        c_xh = p[:, :2] @ (ptt_inv @ p_th)
        h_lin = self.linear_measurement(sensors)
        # z = h(theta) + H_L x + v:  Pxz = Cov(x, h) + P H_L^T ;  S = Cov(h + H_L x) + R
        p_hl = p @ h_lin.T
        p_xz = c_xh + p_hl
        c_lh = h_lin @ c_xh
        r_mat = np.diag(r) if np.ndim(r) == 1 else np.asarray(r, dtype=float)
        s_mat = p_hh + c_lh + c_lh.T + h_lin @ p_hl + r_mat
        if self.nonlinear_updates > 1.0:
            s_mat = s_mat + (self.nonlinear_updates - 1.0) * self.interaction_cov(h)
        # the innovation against the reading at the estimate, not the sigma points' mean:
        # the pose's error is the same from one update to the next, so the curvature that
        # shifts the mean over the prior is no offset to correct for (the spread stays in S)
        y = np.asarray(z, dtype=float) - (h[0] + h_lin @ x)
        return self._correct(y, p_xz, s_mat, force)

    def interaction_cov(self, h: np.ndarray) -> np.ndarray:
        """The part of ``P_hh`` that the product of the two angles' errors makes (m/s^2)^2,
        from the grid's corners: ``sum_c w_c D_c D_c^T`` with
        ``D = h(a, b) - h(a, 0) - h(0, b) + h(0, 0)``.

        Near 12:00 and 6:00 the readings see the heading through ``omega x heading``
        (the heading turns the small tilt): where the clock angle's error is as large
        as the clock angle, the slope's very sign is unknown, and that error is the
        same at every update while the state's errors last.  :meth:`update` counts
        it ``nonlinear_updates`` times, once per that many updates, not as white noise."""
        d = _CORNERS @ h
        return (d.T * self.Wm[[4, 5, 7, 8]]) @ d

    def linear_measurement(self, sensors: tuple[int, ...]) -> np.ndarray:
        """``H_L`` (3k x DIM_X): how the readings of ``sensors`` depend on the linear states,
        ``z_s += o_s + R_BS^T a`` (zero on the angles, rates and gyro offset)."""
        h = self._h_lin.get(sensors)
        if h is None:
            h = np.zeros((3 * len(sensors), DIM_X))
            for j, k in enumerate(sensors):
                h[3 * j : 3 * j + 3, OFFSETS[k]] = _EYE3
                h[3 * j : 3 * j + 3, ACCEL] = self.mounts[k].T
            self._h_lin[sensors] = h
        return h

    def update_linear(
        self, h_mat: np.ndarray, y: np.ndarray, r: np.ndarray, force: bool = False, gate_sigma: float | None = None
    ) -> UpdateResult:
        """A linear measurement ``z = H x + v`` given its innovation ``y = z - H x``
        (the pseudo-measurements): ``Pxz = P H^T``, ``S = H P H^T + R``; gated at
        ``gate_sigma`` (the filter's own gate when None)."""
        p_xz = self.P @ h_mat.T
        s_mat = h_mat @ p_xz + np.atleast_2d(r)
        return self._correct(np.atleast_1d(y), p_xz, s_mat, force, gate_sigma)

    def _correct(
        self, y: np.ndarray, p_xz: np.ndarray, s_mat: np.ndarray, force: bool, gate_sigma: float | None = None
    ) -> UpdateResult:
        """Gate, then ``x += K y`` and ``P -= K Pxz^T`` (optimal gain ``K = Pxz S^-1``); with the
        offsets considered, their rows of K are zero and
        ``P = P - K Pxz^T - Pxz K^T + K S K^T``."""
        dof = y.size
        if dof == 1:  # a scalar innovation: S^-1 is a division
            s_inv = 1.0 / float(s_mat[0, 0])
            nis = float(y[0] * y[0] * s_inv)
            k = p_xz * s_inv  # (n, 1) = Pxz S^-1
        else:
            sol = np.linalg.solve(s_mat, np.column_stack([y, p_xz.T]))
            nis = float(y @ sol[:, 0])
            k = sol[:, 1:].T  # (n, m) = Pxz S^-1
        gate = self._gate(dof, gate_sigma)
        if not force and nis > gate:
            return UpdateResult(nis, gate, False, dof)
        if self.estimate_offsets:
            p = self.P - k @ p_xz.T
        else:
            k[7:13] = 0.0
            kp = k @ p_xz.T
            p = self.P - kp - kp.T + k @ s_mat @ k.T
        x = self.x
        x += k @ y
        x[OMEGA] = x[OMEGA] % TWO_PI
        x[ALPHA] = _wrap(float(x[ALPHA]))
        self.P = 0.5 * (p + p.T)
        return UpdateResult(nis, gate, True, dof)

    def zero_rate(
        self, mean_rate: np.ndarray, var: float, force: bool = False, gate_sigma: float | None = None
    ) -> UpdateResult:
        """A still window: the mean body rate the gyros measured over it (rad/s, offsets
        not removed) is the offset, ``u = b + v`` with ``var`` (rad^2/s^2) per axis."""
        h = np.zeros((3, DIM_X))
        h[:, GYRO_BIAS] = _EYE3
        y = np.asarray(mean_rate, float) - self.x[GYRO_BIAS]
        return self.update_linear(h, y, _EYE3 * var, force, gate_sigma)

    def model_rate(self, u: np.ndarray, var: float, gate_sigma: float | None = None) -> UpdateResult:
        """On the pipe the body cannot turn about ``n = a x c``: the measured rate along
        it is the offset's, ``n . u = n . b + v`` with ``var`` (rad^2/s^2)."""
        nv = self.rate_map.off_axis(float(self.x[ALPHA]))
        h = np.zeros((1, DIM_X))
        h[0, GYRO_BIAS] = nv
        y = np.array([float(nv @ (np.asarray(u, float) - self.x[GYRO_BIAS]))])
        return self.update_linear(h, y, np.array([[var]]), gate_sigma=gate_sigma)


# D of the grid's four corners as one product: grid order is index 3 i + j for the nodes
# (0, +r3, -r3) of each angle, so D_c = h[c] - h[3 i] - h[j] + h[0] for c in 4, 5, 7, 8
_CORNERS = np.array([
    [1.0, -1.0, 0.0, -1.0, 1.0, 0.0, 0.0, 0.0, 0.0],
    [1.0, 0.0, -1.0, -1.0, 0.0, 1.0, 0.0, 0.0, 0.0],
    [1.0, -1.0, 0.0, 0.0, 0.0, 0.0, -1.0, 1.0, 0.0],
    [1.0, 0.0, -1.0, 0.0, 0.0, 0.0, -1.0, 0.0, 1.0],
])
_CORNERS.setflags(write=False)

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
    jj = jj[::-1, ::-1] + _EYE2 * 1e-12  # reorder to [omega, alpha]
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
