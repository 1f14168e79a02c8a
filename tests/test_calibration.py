"""Calibration: still detection, |f| = g fit, Wahba mount, TOML round trip (synthetic readings)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation, Slerp

from cpe_service.config import config_from_dict, dumps_toml, load_config
from cpe_service.contact.mounts import PRESETS
from cpe_service.errors import EstimationError
from cpe_service.estimation import calibration as cal

G = 9.80665


def polar_symmetric(m: np.ndarray) -> np.ndarray:
    """The symmetric positive factor P of m = Q P (what a symmetric |f| = g fit recovers)."""
    _, s, vt = np.linalg.svd(m)
    return vt.T @ np.diag(s) @ vt


def polar_rotation(m: np.ndarray) -> np.ndarray:
    """The rotation Q of m = Q P."""
    u, _, vt = np.linalg.svd(m)
    return u @ vt


def expected_mount(errors) -> np.ndarray:
    """R_BS1 as seen through the corrected readings.

    corrected_s = P_s A_s (f_s) = Q_s^T f_s with A_s^-1 = Q_s P_s: the |f| = g fit leaves each frame
    turned by the (unobservable) small rotation Q_s, and the S0 frame stands for the body frame.
    """
    (a0, _, r0), (a1, _, r1) = errors["s0"], errors["s1"]
    q0, q1 = polar_rotation(np.linalg.inv(a0)), polar_rotation(np.linalg.inv(a1))
    return q0.T @ r0.T @ r1 @ q1


def synth_series(
    rng: np.random.Generator,
    orientations: np.ndarray,
    errors: dict[str, tuple[np.ndarray, np.ndarray, np.ndarray]],
    hold_s: float = 2.0,
    move_s: float = 1.0,
    rate_hz: float = 200.0,
    noise_mps2: float = 0.02,
    gyro_noise_rps: float = 0.002,
    gyro_offset_rps: float = 0.003,
) -> dict[str, cal.ImuSeries]:
    """Hold each body orientation R_WB for hold_s, turn to the next in move_s (slerp).

    errors: sensor -> (A, b, R_BS) with measured = A f_S + b + noise.
    """
    rots = Rotation.from_matrix(orientations)
    dt = 1.0 / rate_hz
    pieces_r, pieces_w = [], []
    n_hold, n_move = int(hold_s * rate_hz), int(move_s * rate_hz)
    for k in range(len(rots)):
        pieces_r.append(Rotation.from_quat(np.repeat(rots[k].as_quat()[None], n_hold, 0)))
        pieces_w.append(np.zeros((n_hold, 3)))
        if k + 1 < len(rots):
            s = Slerp([0.0, 1.0], Rotation.concatenate([rots[k], rots[k + 1]]))
            pieces_r.append(s(np.arange(n_move) / n_move))
            w_b = (rots[k].inv() * rots[k + 1]).as_rotvec() / move_s
            pieces_w.append(np.repeat(w_b[None], n_move, 0))
    r_all = Rotation.concatenate(pieces_r)
    w_all = np.vstack(pieces_w)
    moving = np.linalg.norm(w_all, axis=1) > 0
    n = len(r_all)
    f_b = r_all.inv().apply([0.0, 0.0, G])
    f_b = f_b + moving[:, None] * rng.normal(0, 0.5, (n, 3))  # hand acceleration while turning
    out = {}
    for k, (name, (a, b, r_bs)) in enumerate(sorted(errors.items())):
        t = np.arange(n) * dt + k * dt / 2
        f_s = f_b @ r_bs
        acc = f_s @ a.T + b + rng.normal(0, noise_mps2, (n, 3))
        gyr = w_all @ r_bs + rng.normal(0, gyro_noise_rps, (n, 3)) + gyro_offset_rps
        out[name] = cal.ImuSeries(t, acc, gyr)
    return out


def random_errors(rng: np.random.Generator, scale=0.02, mis=0.005, bias=0.2):
    a = np.diag(1 + rng.uniform(-scale, scale, 3)) + rng.uniform(-mis, mis, (3, 3)) * (1 - np.eye(3))
    return a, rng.uniform(-bias, bias, 3)


def dozen_orientations(seed: int) -> np.ndarray:
    """Six faces up plus six random tilts."""
    faces = Rotation.from_euler("xy", [[0, 0], [90, 0], [180, 0], [-90, 0], [0, 90], [0, -90]], degrees=True)
    return Rotation.concatenate([faces, Rotation.random(6, random_state=seed)]).as_matrix()


@pytest.fixture(scope="module")
def capture():
    rng = np.random.default_rng(5)
    a0, b0 = random_errors(rng)
    a1, b1 = random_errors(rng)
    mount1 = Rotation.from_euler("xyz", [44.0, 46.5, 1.5], degrees=True).as_matrix()
    errors = {"s0": (a0, b0, np.eye(3)), "s1": (a1, b1, mount1)}
    return synth_series(rng, dozen_orientations(3), errors), errors


def test_detect_still_finds_every_hold(capture):
    series, _ = capture
    iv = cal.detect_still(series["s0"])
    assert len(iv) == 12
    assert all(1.5 < b - a <= 2.0 for a, b in iv)


def test_detect_still_with_a_large_gyro_offset():
    rng = np.random.default_rng(7)
    a, b = random_errors(rng)
    series = synth_series(rng, dozen_orientations(7), {"s0": (a, b, np.eye(3))}, gyro_offset_rps=0.08)
    assert len(cal.detect_still(series["s0"])) == 12


def test_fit_recovers_bias_scale_misalignment(capture):
    series, errors = capture
    result = cal.calibrate(series, g=G)
    for name, (a, b, _) in errors.items():
        fit = result.sensors[name]
        assert fit.full
        assert np.abs(fit.bias_mps2 - b).max() < 0.01
        assert np.abs(fit.matrix - polar_symmetric(np.linalg.inv(a))).max() < 1e-3
        assert np.abs(fit.residual_after_mps2).max() < 0.005 < np.abs(fit.residual_before_mps2).max()


def test_wahba_recovers_mount(capture):
    series, errors = capture
    result = cal.calibrate(series, g=G)
    assert cal.rotation_angle_deg(expected_mount(errors).T @ result.mount_s1) < 0.2
    assert np.max(result.mount_residual_deg) < 0.1


def test_wahba_recovers_true_mount_without_skew_misalignment():
    """With a symmetric distortion the corrected frames are the sensor frames: the true mount comes back."""
    rng = np.random.default_rng(8)
    mount1 = Rotation.from_euler("xyz", [45.3, 44.2, -0.8], degrees=True).as_matrix()
    errors = {}
    for name, mount in (("s0", np.eye(3)), ("s1", mount1)):
        a, b = random_errors(rng)
        errors[name] = (polar_symmetric(a), b, mount)
    series = synth_series(rng, dozen_orientations(9), errors)
    result = cal.calibrate(series, g=G)
    assert cal.rotation_angle_deg(mount1.T @ result.mount_s1) < 0.2


def test_wahba_exact_and_proper():
    rng = np.random.default_rng(0)
    r = Rotation.random(random_state=1).as_matrix()
    v = rng.normal(size=(8, 3))
    est = cal.wahba(v @ r.T, v)
    assert np.allclose(est, r, atol=1e-12)
    assert np.linalg.det(est) == pytest.approx(1.0)
    with pytest.raises(EstimationError, match="two clearly different"):
        cal.wahba(np.tile([[0, 0, 1.0]], (5, 1)), np.tile([[0, 0, 1.0]], (5, 1)))


def test_six_faces_fit_bias_and_scale_only():
    rng = np.random.default_rng(2)
    a = np.diag([1.01, 0.99, 1.005])
    b = np.array([0.1, -0.05, 0.2])
    faces = Rotation.from_euler("xy", [[0, 0], [90, 0], [180, 0], [-90, 0], [0, 90], [0, -90]], degrees=True)
    f = faces.inv().apply([0, 0, G])
    fit = cal.fit_accelerometer(f @ a.T + b + rng.normal(0, 1e-3, (6, 3)), G)
    assert not fit.full
    assert np.abs(fit.bias_mps2 - b).max() < 0.01
    assert np.abs(fit.scale - 1 / np.diag(a)).max() < 1e-3


def test_too_few_orientations_raise():
    rng = np.random.default_rng(3)
    a, b = random_errors(rng)
    r = Rotation.random(4, random_state=4).as_matrix()
    series = synth_series(rng, r, {"s0": (a, b, np.eye(3))})
    with pytest.raises(EstimationError, match="only 4 distinct still orientations.*at least 6"):
        cal.calibrate(series, g=G)


def test_poorly_spread_orientations_raise():
    rng = np.random.default_rng(4)
    a, b = random_errors(rng)
    # Twelve orientations all within ~25 deg of z up: bias and scale cannot be told apart.
    r = Rotation.from_rotvec(rng.normal(0, 0.25, (12, 3)) * [1, 1, 0]).as_matrix()
    means = np.einsum("kji,j->ki", r, [0, 0, G]) @ a.T + b
    with pytest.raises(EstimationError, match="not spread widely enough"):
        cal.fit_accelerometer(means, G)


def test_no_still_period_raises():
    rng = np.random.default_rng(6)
    t = np.arange(2000) / 200.0
    series = {"s0": cal.ImuSeries(t, rng.normal(0, 3.0, (2000, 3)) + [0, 0, G], rng.normal(0, 1.0, (2000, 3)))}
    with pytest.raises(EstimationError, match="no still period"):
        cal.calibrate(series, g=G)


def test_written_toml_loads_and_corrects(tmp_path, capture):
    series, errors = capture
    result = cal.calibrate(series, g=G)
    path = tmp_path / "calibration.toml"
    path.write_text(dumps_toml(cal.calibration_tree(result)), encoding="utf-8")
    config = load_config(path)
    assert cal.rotation_angle_deg(config.sensors["s1"].mount.T @ expected_mount(errors)) < 0.2
    # A fresh capture with the same sensors, other orientations.
    rng = np.random.default_rng(11)
    test = synth_series(rng, Rotation.random(8, random_state=12).as_matrix(), errors)
    for name in ("s0", "s1"):
        sc = config.sensors[name]
        iv = cal.detect_still(test[name])
        raw, _ = cal.segment_means(test[name], iv)
        corrected = (raw - sc.accel_bias_mps2) @ sc.accel_matrix.T
        before = np.abs(np.linalg.norm(raw, axis=1) - G).max()
        after = np.abs(np.linalg.norm(corrected, axis=1) - G).max()
        assert after < 0.005 and after < before / 5


def test_merge_keeps_config_and_validates(capture):
    series, _ = capture
    result = cal.calibrate(series, g=G, mount_s0=PRESETS["identity"])
    tree = cal.merge_calibration({"pipe": {"od_mm": 323.9}, "sensors": {"s0": {"enabled": True}}}, result)
    config = config_from_dict(tree)
    assert config["pipe"]["od_mm"] == 323.9
    assert np.allclose(config.sensors["s0"].accel_matrix, result.sensors["s0"].matrix)


def test_the_mount_tolerance_is_written_for_the_filter(capture):
    """Off the pipe nothing shows how the sensors sit in the probe body: the calibration says so
    (``mount_std_deg``: the tolerance, and S1 the tolerance with its pairing residual)."""
    series, _ = capture
    result = cal.calibrate(series, g=G)
    tree = cal.calibration_tree(result, mount_tolerance_deg=0.8)
    s0, s1 = tree["sensors"]["s0"]["mount_std_deg"], tree["sensors"]["s1"]["mount_std_deg"]
    assert s0 == pytest.approx(0.8)
    rms = float(np.sqrt(np.mean(result.mount_residual_deg**2)))
    assert s1 == pytest.approx(np.hypot(0.8, rms), abs=1e-4) and s1 >= s0
    config = config_from_dict(tree)
    assert config.sensors["s0"].mount_std_deg == pytest.approx(0.8)
    assert cal.calibration_tree(result)["sensors"]["s0"]["mount_std_deg"] == cal.MOUNT_TOLERANCE_DEG


@pytest.mark.parametrize("bad", [-0.1, 11.0, "1 deg"])
def test_a_bad_mount_std_is_refused(bad):
    from cpe_service.errors import ConfigurationError

    with pytest.raises(ConfigurationError, match="mount_std_deg"):
        config_from_dict({"sensors": {"s1": {"mount_std_deg": bad}}})
