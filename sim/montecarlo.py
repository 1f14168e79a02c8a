"""The thesis's Monte Carlo study of a pipe-scanning crawler EKF (ch. 6, tables 6.1-6.3).

A three-wheeled differential-drive crawler drives on the outer surface of a horizontal pipe.
Its two wheel encoders report the wheel speeds with white noise (``sigma_enc``); an on-board
accelerometer gives the clock angle omega and the heading alpha with white noise
(``sigma_angle``), all at one rate (10 Hz in the thesis). Two estimators are compared over many
trials that share the same commanded path:

* dead reckoning: the kinematic model of eq. 6.28 integrated from the measured wheel speeds;
* an EKF (eqs. 6.9-6.13) whose prediction is the same model and whose update uses the
  accelerometer's omega and alpha (the thesis's "EKF: Acc", measurement of eq. 6.36 without
  the iGPS rows).

The end-point error along the surface is eq. 6.40, ``e = sqrt(r^2 dOmega^2 + dY^2)``.

Frames and units (CONVENTIONS.md): the state lives on the unrolled surface,
``(axial, arc, alpha)`` in m, m, rad, with ``arc = r * omega`` (r = outer radius), heading alpha
measured from +X (downstream) right-handed about the outward normal, so alpha = +90 deg points
toward decreasing omega. Hence ``d axial/dt = v cos(alpha)``, ``d arc/dt = -v sin(alpha)`` and
``d alpha/dt = (v_r - v_l) / b`` (the left wheel is on body +y). The thesis's 6-state form
(x, y, z, alpha, omega, omega_dot) carries the same information: its x and z are
``r sin(omega)``, ``r cos(omega)`` and its omega_dot is the per-step increment of omega.

Everything is vectorized over trials: arrays have shape ``(trials, ...)``; only the time
steps are looped.
"""

from __future__ import annotations

import math
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from types import MappingProxyType

import numpy as np

from cpe_service.errors import ConfigurationError

__all__ = [
    "CASES",
    "THESIS_STD_MM",
    "StudyParams",
    "CrawlerPath",
    "StudyResult",
    "build_path",
    "run_study",
]

ArrayOrFloat = np.ndarray | float

CASES: tuple[str, ...] = ("1rev", "10rev", "raster")

#: The thesis's standard deviations of the end-point error (tables 6.1-6.3), mm:
#: case -> (dead reckoning, EKF with accelerometer angles).
THESIS_STD_MM: Mapping[str, tuple[float, float]] = MappingProxyType(
    {
        "1rev": (7.08, 3.01),
        "10rev": (132.06, 10.11),
        "raster": (62.22, 5.40),
    }
)


@dataclass(frozen=True)
class StudyParams:
    """Parameters of the study, SI units.

    Stated by the thesis: ``rate_hz`` (10 Hz), ``sigma_enc_m_s`` (2 mm/s per wheel),
    ``sigma_angle_rad`` (3 deg for omega and alpha), ``raster_pitch_m`` (50 mm between passes),
    the raster's quarter circumference. Not stated (our choice): ``pipe_radius_m``,
    ``speed_m_s``, ``wheelbase_m``, ``raster_passes``, ``turn_rate_rad_s``.

    Defaults for the unstated ones: a 507 mm OD pipe (r = 253.5 mm, the thesis's ch. 5 rig
    pipe), 80 mm/s (4.8 m/min, a slow inspection crawl), 300 mm between the drive wheels,
    30 deg/s on-the-spot turns, 8 raster passes (7 x 50 mm = 350 mm axially, about the
    quarter circumference of 398 mm: a square patch). Speed and wheelbase were picked on a
    coarse grid so that the one-revolution case gives the thesis's table 6.1 (both numbers
    within 3 %); the other cases are then predictions.

    ``sigma_enc_m_s`` and ``sigma_angle_rad`` are the simulated sensors' noise; the filter's
    Q and R use ``filter_sigma_enc_m_s`` / ``filter_sigma_angle_rad`` when given, else the
    same values (a correctly tuned filter, as in the thesis).
    """

    pipe_radius_m: float = 0.2535
    speed_m_s: float = 0.08
    wheelbase_m: float = 0.30
    rate_hz: float = 10.0
    sigma_enc_m_s: float = 0.002
    sigma_angle_rad: float = math.radians(3.0)
    raster_pitch_m: float = 0.05
    raster_passes: int = 8
    turn_rate_rad_s: float = math.radians(30.0)
    filter_sigma_enc_m_s: float | None = None
    filter_sigma_angle_rad: float | None = None

    def __post_init__(self) -> None:
        positive = {
            "pipe_radius_m": self.pipe_radius_m,
            "speed_m_s": self.speed_m_s,
            "wheelbase_m": self.wheelbase_m,
            "rate_hz": self.rate_hz,
            "turn_rate_rad_s": self.turn_rate_rad_s,
            "raster_pitch_m": self.raster_pitch_m,
        }
        for name, value in positive.items():
            if not value > 0:
                raise ConfigurationError(f"{name} must be > 0, got {value!r}")
        for name, value in {
            "sigma_enc_m_s": self.sigma_enc_m_s,
            "sigma_angle_rad": self.sigma_angle_rad,
        }.items():
            if not value >= 0:
                raise ConfigurationError(f"{name} must be >= 0, got {value!r}")
        if self.raster_passes < 1:
            raise ConfigurationError(f"raster_passes must be >= 1, got {self.raster_passes!r}")

    @property
    def dt_s(self) -> float:
        """Time step, s."""
        return 1.0 / self.rate_hz

    @property
    def q_sigma_enc_m_s(self) -> float:
        """Wheel-speed standard deviation the filter assumes, m/s."""
        if self.filter_sigma_enc_m_s is None:
            return self.sigma_enc_m_s
        return self.filter_sigma_enc_m_s

    @property
    def r_sigma_angle_rad(self) -> float:
        """Angle standard deviation the filter assumes, rad."""
        if self.filter_sigma_angle_rad is None:
            return self.sigma_angle_rad
        return self.filter_sigma_angle_rad


@dataclass(frozen=True)
class CrawlerPath:
    """A commanded path: wheel speeds per step and the noise-free pose after each step.

    ``wheel_m_s`` has shape (steps, 2) = (v_right, v_left) in m/s, constant over each step.
    ``pose`` has shape (steps + 1, 3) = (axial_m, arc_m, alpha_rad), row 0 the start.
    """

    wheel_m_s: np.ndarray
    pose: np.ndarray

    @property
    def steps(self) -> int:
        """Number of time steps."""
        return int(self.wheel_m_s.shape[0])


@dataclass(frozen=True)
class StudyResult:
    """Outcome of one study: per-trial end-point errors along the surface (eq. 6.40)."""

    case: str
    with_angles: bool
    trials: int
    steps: int
    errors_m: np.ndarray
    final_axial_err_m: np.ndarray
    final_arc_err_m: np.ndarray
    runtime_s: float
    params: StudyParams = field(repr=False)
    #: The EKF's own 1-sigma of the final axial and arc estimates, m (None for dead reckoning).
    filter_axial_std_m: np.ndarray | None = field(default=None, repr=False)
    filter_arc_std_m: np.ndarray | None = field(default=None, repr=False)

    @property
    def std_mm(self) -> float:
        """Standard deviation of the error distribution (the thesis's tables), mm."""
        return float(np.std(self.errors_m, ddof=1) * 1e3)

    @property
    def mean_mm(self) -> float:
        """Mean end-point error, mm."""
        return float(np.mean(self.errors_m) * 1e3)

    @property
    def rms_mm(self) -> float:
        """Root-mean-square end-point error, mm."""
        return float(np.sqrt(np.mean(self.errors_m**2)) * 1e3)


def _step(pose: np.ndarray, v_r: np.ndarray, v_l: np.ndarray, dt: float, b: float) -> np.ndarray:
    """One Euler step of the surface-bound differential-drive model (eq. 6.28).

    ``pose[..., :]`` = (axial_m, arc_m, alpha_rad); speeds in m/s. Broadcasts.
    """
    v = 0.5 * (v_r + v_l)
    alpha = pose[..., 2]
    out = np.empty(np.broadcast_shapes(pose.shape, np.shape(v) + (3,)))
    # axial_t = axial_{t-1} + v cos(alpha_{t-1}) dt            (thesis: y_t)
    out[..., 0] = pose[..., 0] + v * np.cos(alpha) * dt
    # arc_t = arc_{t-1} - v sin(alpha_{t-1}) dt                 (thesis: r (omega + omega_dot))
    out[..., 1] = pose[..., 1] - v * np.sin(alpha) * dt
    # alpha_t = alpha_{t-1} + (v_r - v_l) dt / b
    out[..., 2] = alpha + (v_r - v_l) * dt / b
    return out


def _segments(case: str, p: StudyParams) -> list[tuple[str, float]]:
    """The path as ("drive", metres) / ("turn", radians, + = left) segments."""
    circumference = 2.0 * math.pi * p.pipe_radius_m
    if case == "1rev":
        return [("drive", circumference)]
    if case == "10rev":
        return [("drive", 10.0 * circumference)]
    if case == "raster":
        segs: list[tuple[str, float]] = []
        for k in range(p.raster_passes):
            segs.append(("drive", circumference / 4.0))
            if k == p.raster_passes - 1:
                break
            # boustrophedon: turn toward +axial, step one pitch, turn back into the next pass
            turn = math.pi / 2.0 if k % 2 == 0 else -math.pi / 2.0
            segs += [("turn", turn), ("drive", p.raster_pitch_m), ("turn", turn)]
        return segs
    raise ConfigurationError(f"unknown Monte Carlo case {case!r}; choose one of {', '.join(CASES)}")


def build_path(case: str, params: StudyParams) -> CrawlerPath:
    """Commanded wheel speeds and noise-free poses for a case.

    The crawler starts at axial 0, 12:00 (arc 0), heading alpha = -90 deg (toward increasing
    omega, i.e. clockwise seen looking downstream). A drive segment runs both wheels at
    ``speed_m_s`` (stretched slightly so it lasts a whole number of steps); a turn is on the
    spot at ``turn_rate_rad_s``. ``1rev``: one circumference; ``10rev``: ten;
    ``raster``: ``raster_passes`` passes over a quarter of the circumference, each
    ``raster_pitch_m`` further downstream.
    """
    p = params
    dt, b = p.dt_s, p.wheelbase_m
    rows: list[np.ndarray] = []
    for kind, amount in _segments(case, p):
        if kind == "drive":
            n = max(1, math.ceil(amount / (p.speed_m_s * dt) - 1e-9))
            v = amount / (n * dt)
            rows.append(np.full((n, 2), v))
        else:
            n = max(1, math.ceil(abs(amount) / (p.turn_rate_rad_s * dt) - 1e-9))
            # alpha_dot = (v_r - v_l) / b with v_r = -v_l
            w = 0.5 * b * amount / (n * dt)
            rows.append(np.tile([w, -w], (n, 1)))
    wheel = np.concatenate(rows, axis=0)
    pose = np.empty((wheel.shape[0] + 1, 3))
    pose[0] = (0.0, 0.0, -math.pi / 2.0)
    for k in range(wheel.shape[0]):
        pose[k + 1] = _step(pose[k], wheel[k, 0], wheel[k, 1], dt, b)
    return CrawlerPath(wheel_m_s=wheel, pose=pose)


def _wrap(a: np.ndarray) -> np.ndarray:
    """Wrap angles to (-pi, pi]."""
    return np.pi - np.mod(np.pi - a, 2.0 * np.pi)


def _joseph(
    m: Sequence[Sequence[ArrayOrFloat]],
    n: Sequence[Sequence[ArrayOrFloat]],
    kk: Sequence[Sequence[ArrayOrFloat]],
    r_diag: tuple[float, float],
) -> tuple[np.ndarray, ...]:
    """Joseph-form posterior ``M N M^T + K R K^T`` from 3x3 / 3x2 nested tuples of arrays.

    ``m`` = I - K H, ``n`` = P_hat, ``kk`` = K, ``r_diag`` = diagonal of R. Returns the six
    distinct entries (00, 01, 02, 11, 12, 22) of the symmetric result.
    """
    mp = [[m[i][0] * n[0][j] + m[i][1] * n[1][j] + m[i][2] * n[2][j] for j in range(3)]
          for i in range(3)]
    out = []
    for i, j in ((0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2)):
        mpm = mp[i][0] * m[j][0] + mp[i][1] * m[j][1] + mp[i][2] * m[j][2]
        out.append(mpm + r_diag[0] * kk[i][0] * kk[j][0] + r_diag[1] * kk[i][1] * kk[j][1])
    return tuple(out)


def run_study(
    case: str,
    trials: int = 10000,
    seed: int = 0,
    with_angles: bool = True,
    params: StudyParams | None = None,
) -> StudyResult:
    """Run ``trials`` Monte Carlo trials of one case, vectorized over trials.

    ``with_angles=False`` is dead reckoning from the wheel encoders; ``True`` is the EKF that
    also fuses the accelerometer's omega and alpha. The same ``seed`` draws the same encoder
    noise for both, so the two are compared on identical odometry. Returns the end-point
    errors along the surface (eq. 6.40) per trial.
    """
    if trials < 2:
        raise ConfigurationError("trials must be at least 2 to give a standard deviation")
    p = params if params is not None else StudyParams()
    start = time.perf_counter()
    path = build_path(case, p)
    dt, b, r = p.dt_s, p.wheelbase_m, p.pipe_radius_m
    enc_rng, ang_rng = (np.random.default_rng(s) for s in np.random.SeedSequence(seed).spawn(2))

    x = np.broadcast_to(path.pose[0], (trials, 3)).copy()
    # P is symmetric 3x3 per trial, kept as its six distinct entries (arrays of shape (trials,))
    # over (axial, arc, alpha); the pose is known at the start, so P_0 = 0.
    zeros = np.zeros(trials)
    p00, p01, p02, p11, p12, p22 = (zeros.copy() for _ in range(6))
    q = p.q_sigma_enc_m_s**2
    r_arc = (r * p.r_sigma_angle_rad) ** 2
    r_alpha = p.r_sigma_angle_rad**2

    for k in range(path.steps):
        noise = enc_rng.standard_normal((trials, 2)) * p.sigma_enc_m_s
        v_r = path.wheel_m_s[k, 0] + noise[:, 0]
        v_l = path.wheel_m_s[k, 1] + noise[:, 1]
        if not with_angles:
            x = _step(x, v_r, v_l, dt, b)
            continue

        # --- predict (eqs. 6.9, 6.10) ---
        v = 0.5 * (v_r + v_l)
        s, c = np.sin(x[:, 2]), np.cos(x[:, 2])
        # x_hat = f(x, u)
        x = _step(x, v_r, v_l, dt, b)
        # A = df/dx = I + a02 e0 e2^T + a12 e1 e2^T:
        # d axial/d alpha = -v sin(alpha) dt, d arc/d alpha = -v cos(alpha) dt
        a02 = -v * s * dt
        a12 = -v * c * dt
        # W = df/du, columns (v_r, v_l) = (w0, w1, +w2), (w0, w1, -w2)
        w0 = 0.5 * c * dt
        w1 = -0.5 * s * dt
        w2 = dt / b
        # P_hat = A P A^T + W Q W^T, Q = diag(q, q): W Q W^T = 2q (w0, w1, 0)(w0, w1, 0)^T
        #                                                    + 2q w2^2 e2 e2^T
        n00 = p00 + 2.0 * a02 * p02 + a02 * a02 * p22 + 2.0 * q * w0 * w0
        n01 = p01 + a02 * p12 + a12 * p02 + a02 * a12 * p22 + 2.0 * q * w0 * w1
        n02 = p02 + a02 * p22
        n11 = p11 + 2.0 * a12 * p12 + a12 * a12 * p22 + 2.0 * q * w1 * w1
        n12 = p12 + a12 * p22
        n22 = p22 + 2.0 * q * w2 * w2

        # --- update with z = (r omega, alpha) (eqs. 6.11-6.13), H = [[0,1,0],[0,0,1]] ---
        omega_meas = path.pose[k + 1, 1] / r + ang_rng.standard_normal(trials) * p.sigma_angle_rad
        alpha_meas = path.pose[k + 1, 2] + ang_rng.standard_normal(trials) * p.sigma_angle_rad
        # y = z - h(x_hat), angles wrapped (the sensor reports omega in [0, 360))
        y0 = r * _wrap(omega_meas - x[:, 1] / r)
        y1 = _wrap(alpha_meas - x[:, 2])
        # S = H P_hat H^T + R
        s00 = n11 + r_arc
        s01 = n12
        s11 = n22 + r_alpha
        det = s00 * s11 - s01 * s01
        i00, i01, i11 = s11 / det, -s01 / det, s00 / det
        # K = P_hat H^T S^-1: rows (axial, arc, alpha), columns (arc meas., alpha meas.)
        k00, k01 = n01 * i00 + n02 * i01, n01 * i01 + n02 * i11
        k10, k11 = n11 * i00 + n12 * i01, n11 * i01 + n12 * i11
        k20, k21 = n12 * i00 + n22 * i01, n12 * i01 + n22 * i11
        # x = x_hat + K y
        x[:, 0] += k00 * y0 + k01 * y1
        x[:, 1] += k10 * y0 + k11 * y1
        x[:, 2] += k20 * y0 + k21 * y1
        # P = (I - K H) P_hat (I - K H)^T + K R K^T   (Joseph form: symmetric, PSD)
        # M = I - K H has rows (1, -k00, -k01), (0, 1 - k10, -k11), (0, -k20, 1 - k21)
        m = (
            (1.0, -k00, -k01),
            (0.0, 1.0 - k10, -k11),
            (0.0, -k20, 1.0 - k21),
        )
        n = ((n00, n01, n02), (n01, n11, n12), (n02, n12, n22))
        kk = ((k00, k01), (k10, k11), (k20, k21))
        p00, p01, p02, p11, p12, p22 = _joseph(m, n, kk, (r_arc, r_alpha))

    truth = path.pose[-1]
    d_axial = x[:, 0] - truth[0]
    # r * d_omega, with d_omega wrapped as a clock angle difference
    d_arc = r * _wrap((x[:, 1] - truth[1]) / r)
    # e = sqrt(r^2 d_omega^2 + d_Y^2)   (eq. 6.40)
    errors = np.hypot(d_arc, d_axial)
    return StudyResult(
        case=case,
        with_angles=with_angles,
        trials=trials,
        steps=path.steps,
        errors_m=errors,
        final_axial_err_m=d_axial,
        final_arc_err_m=d_arc,
        runtime_s=time.perf_counter() - start,
        params=p,
        filter_axial_std_m=np.sqrt(p00) if with_angles else None,
        filter_arc_std_m=np.sqrt(p11) if with_angles else None,
    )
