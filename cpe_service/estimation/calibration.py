"""Accelerometer calibration and S1 mount estimation from a still-orientation capture.

The probe is held still in a dozen orientations (each face up and down, and
some in between), a second or more each.  From such a capture:

* still segments are found from the rolling variance of the gyroscope and
  the accelerometer (:func:`detect_still`);
* each accelerometer's bias ``b`` (m/s^2, sensor frame) and correction
  matrix ``M`` (symmetric 3x3, which removes the rotation ambiguity of the
  |f| = g fit) are fitted so that ``corrected = M (raw - b)`` has magnitude g
  in every still segment (:func:`fit_accelerometer`)::

      min_{M, b}  sum_i ( |M (raw_i - b)| - g )^2

  With 6 to 8 distinct orientations only the diagonal of M (scale) is fitted;
  with 9 or more the off-diagonal terms (axis misalignment) too.  Fewer than
  6, or orientations that do not spread over the sphere, raise
  :class:`~cpe_service.errors.EstimationError` saying what to do.
* the rotation ``R_S0S1`` between the two sensor frames is the solution of
  Wahba's problem on the paired corrected still readings (SVD), and
  ``R_BS1 = R_BS0 R_S0S1`` (:func:`wahba`).

The results map onto the configuration keys ``sensors.sN.accel_bias_mps2``,
``sensors.sN.accel_matrix`` (``corrected = accel_matrix @ (raw - bias)``) and
``sensors.s1.mount`` (R_BS, 3x3): :func:`calibration_tree`.

What such a capture cannot show is how the sensors sit in the probe body: off
the pipe, gravity gives S1 against S0 but nothing against the contacts, and the
antisymmetric part of an accelerometer's cross-axis error is a rotation that no
``|f| = g`` fit sees (it is why ``M`` is symmetric).  So the calibration also
writes ``sensors.sN.mount_std_deg``, the 1-sigma misalignment per axis of each
sensor's frame against its mount that the filter must carry
(:class:`~cpe_service.estimation.model.ModelNoise`): the mechanical tolerance
of the mount (``mount_tolerance_deg``, not measured) for S0, and for S1 that
combined with the pairing residual of its fitted mount.

Units: m/s^2, rad/s, seconds.  Sensor names are ``"s0"``, ``"s1"``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..contact.geometry import STANDARD_GRAVITY
from ..errors import EstimationError

#: Distinct orientations needed for bias + scale, and for the full fit with misalignment.
MIN_ORIENTATIONS = 6
MIN_ORIENTATIONS_FULL = 9
#: Two still segments whose mean directions are closer than this are the same orientation.
DISTINCT_ANGLE_DEG = 15.0
#: Largest condition number of the column-normalized fit Jacobian accepted as "well spread".
MAX_CONDITION = 200.0
#: How far (deg, 1-sigma per axis) a sensor may sit from its mount in the probe body: a board
#: soldered and screwed into a housing; a still capture off the pipe cannot measure it.
MOUNT_TOLERANCE_DEG = 1.0


@dataclass
class ImuSeries:
    """The IMU samples of one sensor, in time order.

    Attributes:
        t_s: device time (s) since the first valid packet of the stream.
        accel: raw accelerometer readings (N, 3), m/s^2, sensor frame.
        gyro: gyroscope readings (N, 3), rad/s, sensor frame.
        temp_c: die temperature (N,), degC (None when not read).
    """

    t_s: np.ndarray
    accel: np.ndarray
    gyro: np.ndarray
    temp_c: np.ndarray | None = None

    def __len__(self) -> int:
        return len(self.t_s)

    def rate_hz(self) -> float:
        """Median sample rate (Hz)."""
        if len(self.t_s) < 2:
            return 0.0
        dt = float(np.median(np.diff(self.t_s)))
        return 1.0 / dt if dt > 0 else 0.0


def read_imu(capture: bytes) -> dict[str, ImuSeries]:
    """Decode a raw capture (CPE serial protocol) into per-sensor series.

    Samples whose accelerometer is not valid or is saturated are dropped.
    ``t_s`` counts from the first valid packet of any type, as in the pose
    records.

    Raises:
        EstimationError: the capture holds no valid IMU sample.
    """
    from drivers import protocol

    records = protocol.Decoder().feed(bytes(capture))
    if not records:
        raise EstimationError("the capture holds no valid packet (is it a CPE raw capture?)")
    t0 = records[0].t_us
    rows: dict[int, list[tuple[float, tuple, tuple]]] = {}
    bad = protocol.FLAG_ACCEL_SATURATED
    for rec in records:
        if not isinstance(rec, protocol.ImuSample):
            continue
        if not rec.flags & protocol.FLAG_ACCEL_VALID or rec.flags & bad:
            continue
        rows.setdefault(int(rec.sensor), []).append(((rec.t_us - t0) * 1e-6, rec.accel, rec.gyro, rec.temp_c))
    if not rows:
        raise EstimationError("the capture holds no valid accelerometer sample")
    out: dict[str, ImuSeries] = {}
    for sensor, items in sorted(rows.items()):
        t = np.array([r[0] for r in items], dtype=float)
        acc = np.array([r[1] for r in items], dtype=float).reshape(-1, 3)
        gyr = np.array([r[2] for r in items], dtype=float).reshape(-1, 3)
        temp = np.array([r[3] for r in items], dtype=float)
        order = np.argsort(t, kind="stable")
        out[f"s{sensor}"] = ImuSeries(t[order], acc[order], gyr[order], temp[order])
    return out


# --------------------------------------------------------------------------- still segments


def _rolling_std(x: np.ndarray, w: int) -> np.ndarray:
    """Centered rolling standard deviation (summed over the columns of x), length N-w+1."""
    x = x - x.mean(axis=0)
    c1 = np.cumsum(np.vstack([np.zeros((1, x.shape[1])), x]), axis=0)
    c2 = np.cumsum(np.vstack([np.zeros((1, x.shape[1])), x * x]), axis=0)
    mean = (c1[w:] - c1[:-w]) / w
    var = (c2[w:] - c2[:-w]) / w - mean * mean
    return np.sqrt(np.clip(var, 0.0, None).sum(axis=1))


def _rolling_mean(x: np.ndarray, w: int) -> np.ndarray:
    c1 = np.cumsum(np.vstack([np.zeros((1, x.shape[1])), x]), axis=0)
    return (c1[w:] - c1[:-w]) / w


def detect_still(
    series: ImuSeries,
    window_s: float = 0.25,
    min_still_s: float = 1.0,
    max_accel_std_mps2: float = 0.15,
    max_gyro_std_rps: float = 0.02,
    max_gyro_rps: float = 0.05,
    noise_factor: float = 4.0,
) -> list[tuple[float, float]]:
    """Still intervals ``[(t_start_s, t_stop_s), ...]`` of one sensor.

    A sample is still when, over a centered window of ``window_s``, the
    accelerometer's and the gyroscope's standard deviations are below
    ``noise_factor`` times their noise floor (the 5th percentile over the
    capture) and below the absolute caps, and the mean rotation rate (less the
    gyro's zero-rate offset, the median over the quiet windows) is below
    ``max_gyro_rps`` (a slow steady turn has a small variance but a rate).
    Intervals shorter than ``min_still_s`` are dropped.
    """
    n = len(series)
    rate = series.rate_hz()
    if n < 4 or rate <= 0:
        return []
    w = max(3, int(round(window_s * rate)))
    if n < w + 1:
        return []
    s_a = _rolling_std(series.accel, w)
    s_g = _rolling_std(series.gyro, w)
    thr_a = min(max_accel_std_mps2, noise_factor * max(np.percentile(s_a, 5), 1e-4))
    thr_g = min(max_gyro_std_rps, noise_factor * max(np.percentile(s_g, 5), 1e-5))
    quiet = (s_a < thr_a) & (s_g < thr_g)
    # The rotation rate is measured from the gyro's own zero-rate offset (median over the quiet windows).
    m_g = _rolling_mean(series.gyro, w)
    offset = np.median(m_g[quiet], axis=0) if np.any(quiet) else np.zeros(3)
    ok = quiet & (np.linalg.norm(m_g - offset, axis=1) < max_gyro_rps)
    still = np.zeros(n, dtype=bool)
    half = w // 2
    still[half : half + len(ok)] = ok
    # Contiguous runs of still samples.
    edges = np.flatnonzero(np.diff(np.concatenate([[0], still.astype(np.int8), [0]])))
    starts, stops = edges[0::2], edges[1::2] - 1
    t = series.t_s
    keep = (t[stops] - t[starts]) >= min_still_s
    return [(float(t[a]), float(t[b])) for a, b in zip(starts[keep], stops[keep])]


def intersect_intervals(
    a: list[tuple[float, float]], b: list[tuple[float, float]], min_s: float = 0.0
) -> list[tuple[float, float]]:
    """Intersection of two sorted interval lists, keeping pieces of at least ``min_s``."""
    out: list[tuple[float, float]] = []
    i = j = 0
    while i < len(a) and j < len(b):
        lo, hi = max(a[i][0], b[j][0]), min(a[i][1], b[j][1])
        if hi - lo >= min_s and hi > lo:
            out.append((lo, hi))
        if a[i][1] < b[j][1]:
            i += 1
        else:
            j += 1
    return out


def interval_means(
    t_s: np.ndarray, x: np.ndarray, intervals: list[tuple[float, float]]
) -> tuple[np.ndarray, np.ndarray]:
    """Mean of the samples x (N, k) at sorted times t_s inside each interval: (K, k) means, (K,) counts.

    Raises:
        EstimationError: an interval holds no sample.
    """
    idx0 = np.searchsorted(t_s, [iv[0] for iv in intervals], side="left")
    idx1 = np.searchsorted(t_s, [iv[1] for iv in intervals], side="right")
    c = np.cumsum(np.vstack([np.zeros((1, x.shape[1])), x]), axis=0)
    counts = (idx1 - idx0).astype(float)
    if np.any(counts <= 0):
        raise EstimationError("a still interval holds no sample of the sensor")
    return (c[idx1] - c[idx0]) / counts[:, None], counts


def segment_means(series: ImuSeries, intervals: list[tuple[float, float]]) -> tuple[np.ndarray, np.ndarray]:
    """Mean accelerometer reading (K, 3) and sample count (K,) over each interval."""
    return interval_means(series.t_s, series.accel, intervals)


def distinct_orientations(vectors: np.ndarray, angle_deg: float = DISTINCT_ANGLE_DEG) -> np.ndarray:
    """Unit directions of the distinct orientations among ``vectors`` (K, 3).

    Vectors within ``angle_deg`` of a previous one count as the same orientation.
    """
    units = vectors / np.linalg.norm(vectors, axis=1, keepdims=True)
    cos_lim = np.cos(np.radians(angle_deg))
    reps: list[np.ndarray] = []
    for u in units:  # K is a few dozen at most
        if not reps or np.max(np.asarray(reps) @ u) < cos_lim:
            reps.append(u)
    return np.asarray(reps).reshape(-1, 3)


# --------------------------------------------------------------------------- |f| = g fit


@dataclass
class AccelCalibration:
    """One accelerometer's fit: ``corrected = matrix @ (raw - bias_mps2)``.

    Attributes:
        bias_mps2: b (3,), m/s^2, sensor frame.
        matrix: M (3, 3), symmetric.
        full: True when the misalignment (off-diagonal) terms were fitted.
        residual_before_mps2: |raw_i| - g per still segment.
        residual_after_mps2: |M (raw_i - b)| - g per still segment.
        n_orientations: distinct orientations used.
        condition: condition number of the column-normalized Jacobian.
    """

    bias_mps2: np.ndarray
    matrix: np.ndarray
    full: bool
    residual_before_mps2: np.ndarray
    residual_after_mps2: np.ndarray
    n_orientations: int
    condition: float

    def correct(self, raw: np.ndarray) -> np.ndarray:
        """Corrected readings (..., 3) from raw readings (..., 3), m/s^2."""
        return (np.asarray(raw, dtype=float) - self.bias_mps2) @ self.matrix.T

    @property
    def scale(self) -> np.ndarray:
        """Per-axis scale correction, diag(M) (dimensionless, 1 = none)."""
        return np.diag(self.matrix).copy()

    @property
    def misalignment(self) -> np.ndarray:
        """Off-diagonal terms M_xy, M_xz, M_yz (dimensionless, ~ rad)."""
        m = self.matrix
        return np.array([m[0, 1], m[0, 2], m[1, 2]])


_SYM = ((0, 1), (0, 2), (1, 2))


def _unpack(p: np.ndarray, full: bool) -> tuple[np.ndarray, np.ndarray]:
    b = p[:3]
    m = np.diag(1.0 + p[3:6])
    if full:
        for k, (i, j) in enumerate(_SYM):
            m[i, j] = m[j, i] = p[6 + k]
    return b, m


def _residuals(p: np.ndarray, raw: np.ndarray, g: float, full: bool) -> np.ndarray:
    b, m = _unpack(p, full)
    # r_i = |M (raw_i - b)| - g
    return np.linalg.norm((raw - b) @ m.T, axis=1) - g


def _jacobian(p: np.ndarray, raw: np.ndarray, g: float, full: bool) -> np.ndarray:
    b, m = _unpack(p, full)
    d = raw - b  # (K, 3)
    c = d @ m.T  # corrected
    u = c / np.linalg.norm(c, axis=1, keepdims=True)  # d|c|/dc
    cols = [-(u @ m)]  # d r / d b = -u^T M
    # d r / d M_ii = u_i d_i
    cols.append(u * d)
    if full:
        # d r / d M_ij (symmetric, i != j) = u_i d_j + u_j d_i
        cols.append(np.stack([u[:, i] * d[:, j] + u[:, j] * d[:, i] for i, j in _SYM], axis=1))
    return np.hstack(cols)


def fit_accelerometer(
    raw_means: np.ndarray,
    g: float = STANDARD_GRAVITY,
    weights: np.ndarray | None = None,
    full: bool | None = None,
) -> AccelCalibration:
    """Fit bias and symmetric correction matrix from still mean readings.

    Args:
        raw_means: (K, 3) mean raw reading of each still segment, m/s^2.
        g: local gravity, m/s^2.
        weights: optional per-segment weights (e.g. sample counts).
        full: fit the misalignment terms; None = when >= 9 distinct orientations.

    Raises:
        EstimationError: fewer than 6 distinct orientations, or too poorly
            spread to separate bias from scale (with a message that says what
            to capture).
    """
    from scipy.optimize import least_squares

    raw = np.asarray(raw_means, dtype=float).reshape(-1, 3)
    if not np.all(np.isfinite(raw)):
        raise EstimationError("still readings contain non-finite values")
    n_dist = len(distinct_orientations(raw)) if len(raw) else 0
    if n_dist < MIN_ORIENTATIONS:
        raise EstimationError(
            f"only {n_dist} distinct still orientation{'s' if n_dist != 1 else ''} found; calibration needs at "
            f"least {MIN_ORIENTATIONS} well spread (better a dozen): hold the probe still for 2 s or more with each "
            "face up and each face down, and a few tilted in between, then capture again"
        )
    if full is None:
        full = n_dist >= MIN_ORIENTATIONS_FULL
    w = np.ones(len(raw)) if weights is None else np.asarray(weights, dtype=float)
    sw = np.sqrt(w / w.mean())
    p0 = np.zeros(9 if full else 6)
    sol = least_squares(
        lambda p: sw * _residuals(p, raw, g, full),
        p0,
        jac=lambda p: sw[:, None] * _jacobian(p, raw, g, full),
        method="lm",
        xtol=1e-12,
        ftol=1e-12,
    )
    jac = _jacobian(sol.x, raw, g, full)
    norms = np.linalg.norm(jac, axis=0)
    sv = np.linalg.svd(jac / np.where(norms > 0, norms, 1.0), compute_uv=False)
    cond = float(sv[0] / sv[-1]) if sv[-1] > 0 else float("inf")
    if not np.isfinite(cond) or cond > MAX_CONDITION:
        raise EstimationError(
            f"the {n_dist} still orientations are not spread widely enough to separate bias, scale"
            f"{' and misalignment' if full else ''} (condition {cond:.3g} > {MAX_CONDITION:g}): hold the probe with "
            "each of its faces up and down in turn (x, y, z axes each pointing up and down), and capture again"
        )
    b, m = _unpack(sol.x, full)
    return AccelCalibration(
        bias_mps2=b,
        matrix=m,
        full=bool(full),
        residual_before_mps2=np.linalg.norm(raw, axis=1) - g,
        residual_after_mps2=_residuals(sol.x, raw, g, full),
        n_orientations=n_dist,
        condition=cond,
    )


# --------------------------------------------------------------------------- Wahba


def wahba(u: np.ndarray, v: np.ndarray, weights: np.ndarray | None = None) -> np.ndarray:
    """Rotation R minimizing ``sum w_i |u_i - R v_i|^2`` (Wahba's problem, SVD).

    Args:
        u: (K, 3) vectors in frame A; v: (K, 3) the same vectors in frame B.
    Returns:
        R_AB (3, 3), a proper rotation with ``u ~= R_AB v``.

    Raises:
        EstimationError: fewer than two non-parallel directions.
    """
    u = np.asarray(u, dtype=float).reshape(-1, 3)
    v = np.asarray(v, dtype=float).reshape(-1, 3)
    w = np.ones(len(u)) if weights is None else np.asarray(weights, dtype=float)
    uu = u / np.linalg.norm(u, axis=1, keepdims=True)
    vv = v / np.linalg.norm(v, axis=1, keepdims=True)
    # B = sum_i w_i u_i v_i^T
    big_b = np.einsum("k,ki,kj->ij", w, uu, vv)
    left, s, right_t = np.linalg.svd(big_b)
    if s[0] <= 0 or s[1] / s[0] < 1e-3:
        raise EstimationError(
            "the mount of S1 needs still readings in at least two clearly different orientations"
        )
    # R = U diag(1, 1, det U det V) V^T  (proper rotation)
    d = np.linalg.det(left) * np.linalg.det(right_t)
    return left @ np.diag([1.0, 1.0, d]) @ right_t


def rpy_deg(r: np.ndarray) -> tuple[float, float, float]:
    """(roll, pitch, yaw) in degrees of R = Rz(yaw) Ry(pitch) Rx(roll)."""
    r = np.asarray(r, dtype=float)
    pitch = -np.arcsin(np.clip(r[2, 0], -1.0, 1.0))
    roll = np.arctan2(r[2, 1], r[2, 2])
    yaw = np.arctan2(r[1, 0], r[0, 0])
    return float(np.degrees(roll)), float(np.degrees(pitch)), float(np.degrees(yaw))


def rotation_angle_deg(r: np.ndarray) -> float:
    """Angle (deg) of a rotation matrix."""
    c = (np.trace(np.asarray(r, dtype=float)) - 1.0) / 2.0
    return float(np.degrees(np.arccos(np.clip(c, -1.0, 1.0))))


# --------------------------------------------------------------------------- whole capture


@dataclass
class Calibration:
    """The result of :func:`calibrate`.

    Attributes:
        sensors: name -> AccelCalibration.
        intervals: still intervals used (s).
        mount_s1: R_BS1 (3, 3) or None when the capture holds one sensor.
        r_s0s1: R_S0S1 (3, 3) or None.
        mount_residual_deg: per-interval angle between S0 and R_S0S1 S1 directions.
        gyro_bias_rps: name -> mean gyro over the still intervals (rad/s), for information.
        temp_c: name -> mean die temperature over the still intervals (degC), when read.
    """

    sensors: dict[str, AccelCalibration]
    intervals: list[tuple[float, float]]
    mount_s1: np.ndarray | None = None
    r_s0s1: np.ndarray | None = None
    mount_residual_deg: np.ndarray | None = None
    gyro_bias_rps: dict[str, np.ndarray] = field(default_factory=dict)
    temp_c: dict[str, float] = field(default_factory=dict)


def calibrate(
    series: dict[str, ImuSeries],
    g: float = STANDARD_GRAVITY,
    mount_s0: np.ndarray | None = None,
    min_still_s: float = 1.0,
) -> Calibration:
    """Calibrate every accelerometer in ``series`` and estimate S1's mount.

    Still intervals are those where every sensor present is still.  The S1
    mount is ``R_BS1 = R_BS0 R_S0S1`` with ``R_S0S1`` from Wahba's problem on
    the corrected paired means.

    Raises:
        EstimationError: no still interval, too few or poorly spread orientations.
    """
    if not series:
        raise EstimationError("the capture holds no IMU sample")
    names = sorted(series)
    intervals: list[tuple[float, float]] | None = None
    for name in names:
        iv = detect_still(series[name], min_still_s=min_still_s)
        intervals = iv if intervals is None else intersect_intervals(intervals, iv, min_still_s)
    if not intervals:
        raise EstimationError(
            "no still period found in the capture: hold the probe still for 2 s or more in each orientation"
        )
    fits: dict[str, AccelCalibration] = {}
    corrected: dict[str, np.ndarray] = {}
    counts = None
    gyro_bias: dict[str, np.ndarray] = {}
    for name in names:
        means, counts = segment_means(series[name], intervals)
        try:
            fits[name] = fit_accelerometer(means, g, weights=counts)
        except EstimationError as exc:
            raise EstimationError(f"sensor {name}: {exc}") from exc
        corrected[name] = fits[name].correct(means)
        gyro_bias[name] = interval_means(series[name].t_s, series[name].gyro, intervals)[0].mean(axis=0)
    temps = {}
    for name in names:
        tc = series[name].temp_c
        if tc is not None and len(tc):
            m = np.zeros(len(tc), dtype=bool)
            for a, b in intervals:
                m |= (series[name].t_s >= a) & (series[name].t_s <= b)
            if m.any() and np.all(np.isfinite(tc[m])):
                temps[name] = float(np.mean(tc[m]))
    cal = Calibration(sensors=fits, intervals=intervals, gyro_bias_rps=gyro_bias, temp_c=temps)
    if "s0" in corrected and "s1" in corrected:
        r01 = wahba(corrected["s0"], corrected["s1"], counts)
        r_bs0 = np.eye(3) if mount_s0 is None else np.asarray(mount_s0, dtype=float)
        cal.r_s0s1 = r01
        cal.mount_s1 = r_bs0 @ r01
        u0 = corrected["s0"] / np.linalg.norm(corrected["s0"], axis=1, keepdims=True)
        u1 = corrected["s1"] @ r01.T
        u1 /= np.linalg.norm(u1, axis=1, keepdims=True)
        cal.mount_residual_deg = np.degrees(np.arccos(np.clip(np.sum(u0 * u1, axis=1), -1.0, 1.0)))
    return cal


def mount_std_deg(cal: Calibration, name: str, mount_tolerance_deg: float = MOUNT_TOLERANCE_DEG) -> float:
    """1-sigma per axis (deg) of sensor ``name``'s misalignment against its mount after ``cal``:
    the mount's tolerance in the probe body (``mount_tolerance_deg``, which no capture off the
    pipe measures), and for S1 with a fitted mount also the RMS pairing residual of that fit
    (S1 is then known against S0, which carries the tolerance)."""
    tol = float(mount_tolerance_deg)
    if name == "s1" and cal.mount_residual_deg is not None and len(cal.mount_residual_deg):
        return math.hypot(tol, float(np.sqrt(np.mean(cal.mount_residual_deg**2))))
    return tol


def calibration_tree(cal: Calibration, mount_tolerance_deg: float = MOUNT_TOLERANCE_DEG) -> dict[str, Any]:
    """The configuration sections for ``cal``: ``{"sensors": {"s0": {...}, "s1": {...}}}``;
    ``mount_tolerance_deg``: see :func:`mount_std_deg`."""
    sensors: dict[str, Any] = {}
    for name, fit in cal.sensors.items():
        sensors[name] = {
            "accel_bias_mps2": [float(x) for x in fit.bias_mps2],
            "accel_matrix": [[float(x) for x in row] for row in fit.matrix],
            # what the calibration could not measure: how the sensor sits in the probe body
            "mount_std_deg": round(mount_std_deg(cal, name, mount_tolerance_deg), 4),
        }
        if name in cal.temp_c:
            # the offsets drift with temperature: the estimator widens their sigma by the change since
            sensors[name]["calibration_temp_c"] = round(cal.temp_c[name], 2)
    if cal.mount_s1 is not None and "s1" in sensors:
        sensors["s1"]["mount"] = [[float(x) for x in row] for row in cal.mount_s1]
    return {"sensors": sensors}


def merge_calibration(
    tree: dict[str, Any], cal: Calibration, mount_tolerance_deg: float = MOUNT_TOLERANCE_DEG
) -> dict[str, Any]:
    """A copy of the configuration ``tree`` with the calibration's keys set."""
    import copy

    out = copy.deepcopy(tree)
    sensors = out.setdefault("sensors", {})
    for name, keys in calibration_tree(cal, mount_tolerance_deg)["sensors"].items():
        sensors.setdefault(name, {}).update(keys)
    return out
