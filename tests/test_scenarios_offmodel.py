"""The scenarios that break the pipe model (issue 11): their truth is right.

A probe rocked on two contacts, twisted about the vertical, slid sideways,
with one end raised, and a bare IMU with no pipe at all.  The truth says, per
sensor-0 sample, whether the probe rests on three contacts (``on_model``) and
the world's up direction in the body frame (``up_x, up_y, up_z``): what any
published pose is scored against.  Checked here against the simulator's own
sensor readings (ideal sensors) and the contact geometry.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

import sim
from cpe_service.contact.geometry import STANDARD_GRAVITY, Pipe, Probe, body_rotation, contacts
from drivers.protocol import EVENT_CONTACT, Decoder, EncoderCount, Event, ImuSample
from sim.kinematics import OffModelTrajectory, contact_clearance, pose_truth
from sim.scenarios import build

NEW = ("rocking", "twist", "slide", "partly-lifted", "bare-imu", "heading-swing", "top-tracks", "clock-sweep", "uncalibrated")


def _s0(capture: bytes) -> tuple[np.ndarray, np.ndarray]:
    recs = Decoder().feed(capture)
    s0 = [r for r in recs if isinstance(r, ImuSample) and r.sensor == 0]
    return np.array([r.accel for r in s0]), np.array([r.gyro for r in s0])


def _stationary(scn, t: np.ndarray) -> np.ndarray:
    """Samples at which the body does not move over +-50 ms (no acceleration: f = -g)."""
    r1, m1 = scn.trajectory.pose(t - 0.05)
    r2, m2 = scn.trajectory.pose(t + 0.05)
    return (np.abs(r1 - r2).max(axis=(1, 2)) < 1e-9) & (np.abs(m1 - m2).max(axis=1) < 1e-9)


def test_library_lists_the_issue_11_scenarios():
    assert set(NEW) <= set(sim.SCENARIOS)
    assert set(sim.TRUTH_COLUMNS) >= {"on_model", "up_x", "up_y", "up_z"}


@pytest.mark.parametrize("name, duration", [("rocking", 14.0), ("partly-lifted", 14.0), ("bare-imu", 12.0), ("twist", 10.0)])
def test_true_up_is_what_the_accelerometer_reads_at_rest(name, duration):
    res = sim.simulate(name, duration_s=duration, ideal=True)
    scn = build(name, duration_s=duration, ideal=True)
    acc, _ = _s0(res.capture)
    n = min(len(acc), len(res.truth["t_s"]))
    t = res.truth["t_s"][:n]
    still = _stationary(scn, t)
    up = np.c_[res.truth["up_x"], res.truth["up_y"], res.truth["up_z"]][:n]
    np.testing.assert_allclose(np.linalg.norm(up, axis=1), 1.0, atol=1e-12)
    f = acc[:n][still]
    ang = np.degrees(np.arccos(np.clip(np.sum(f / np.linalg.norm(f, axis=1, keepdims=True) * up[still], 1), -1, 1)))
    assert still.sum() > 500
    assert ang.max() < 0.01  # the range's LSB
    off = still & ~res.truth["on_model"][:n]
    if name != "twist":  # the twists never stop off the model
        assert off.sum() > 100, "the scenario holds the probe still off the model"


def test_pose_truth_is_the_forward_model_on_three_contacts():
    rng = np.random.default_rng(3)
    probe, pipe = Probe.from_mm(60.0, 80.0), Pipe.from_mm(507.0, 5.0)
    a = rng.uniform(-math.pi, math.pi, 200)
    w = rng.uniform(0, 2 * math.pi, 200)
    r = body_rotation(a, w, probe, pipe)
    m = contacts(a, w, probe, pipe).m
    tr = pose_truth(r, m, pipe)
    wrap = lambda x: (x + math.pi) % (2 * math.pi) - math.pi  # noqa: E731
    np.testing.assert_allclose(wrap(tr["omega_rad"] - w), 0.0, atol=1e-12)
    np.testing.assert_allclose(wrap(tr["alpha_rad"] - a), 0.0, atol=1e-12)
    f = np.einsum("nji,j->ni", r, pipe.specific_force_pipe(1.0))
    np.testing.assert_allclose(tr["up_b"], f, atol=1e-12)


def _contact_heights(name: str, duration: float):
    scn = build(name, duration_s=duration)
    traj = scn.trajectory
    assert isinstance(traj, OffModelTrajectory)
    t = np.arange(0.0, duration, 0.005)
    r, m = traj.pose(t)
    return scn, t, contact_clearance(r, m, traj._rest_body(t), traj.pipe), traj.truth(t)


def test_rocking_pivots_on_two_contacts_and_lifts_the_third():
    scn, t, h, tr = _contact_heights("rocking", 11.0)
    touching = tr["on_pipe"]
    assert touching.all()  # the first placement: rocked, never lifted
    lo = np.sort(h, axis=1)
    np.testing.assert_allclose(lo[:, :2], 0.0, atol=1e-9)  # two contacts stay on the surface
    amp = scn.meta["rocks"][0]["amp_deg"]
    # the lifted wheel rises by the angle times its distance from the pivot line (about 56 mm)
    assert 0.9 * math.radians(amp) * 0.05 < lo[:, 2].max() < 1.1 * math.radians(amp) * 0.06
    assert 0.2 < np.mean(~tr["on_model"]) < 0.8
    # on three contacts the truth is the scripted pose
    base_w = np.degrees(scn.trajectory.base.omega(t))
    np.testing.assert_allclose(np.degrees(tr["omega_rad"])[tr["on_model"]], base_w[tr["on_model"]], atol=0.01)


def test_twist_turns_about_the_vertical_and_keeps_touching():
    scn, t, h, tr = _contact_heights("twist", 10.0)
    assert tr["on_pipe"].all()
    np.testing.assert_allclose(h.min(axis=1), 0.0, atol=1e-7)  # it rests on its lowest contact
    assert h.max() > 0.01  # an end comes well off (13 deg of tilt at 2:00)
    traj = scn.trajectory
    tw = scn.meta["twists"][0]
    ts = np.linspace(tw["t_from_s"] + 0.2, tw["t_to_s"] - 0.2, 50)
    r1, _ = traj.pose(ts)
    r2, _ = traj.pose(ts + 1e-3)
    rel = np.einsum("nij,nkj->nik", r2, r1)  # R2 R1^T, in P
    axis = np.stack([rel[:, 2, 1] - rel[:, 1, 2], rel[:, 0, 2] - rel[:, 2, 0], rel[:, 1, 0] - rel[:, 0, 1]], -1)
    moving = np.linalg.norm(axis, axis=1) > 1e-7
    axis = axis[moving] / np.linalg.norm(axis[moving], axis=1, keepdims=True)
    assert np.all(np.abs(axis[:, 2]) > 0.999)  # the world's vertical (a level pipe)


def test_bare_imu_has_no_pipe_no_switch_no_encoder():
    res = sim.simulate("bare-imu", duration_s=10.0)
    assert not res.truth["on_pipe"].any() and not res.truth["on_model"].any()
    assert np.isnan(res.truth["omega_deg"]).all() and np.isnan(res.truth["alpha_deg"]).all()
    recs = Decoder().feed(res.capture)
    assert not [r for r in recs if isinstance(r, Event) and r.code == EVENT_CONTACT]
    assert not [r for r in recs if isinstance(r, EncoderCount)]
    _, gyro = _s0(res.capture)
    assert np.degrees(np.abs(gyro).max()) > 30.0  # waved, about every axis
    assert (np.degrees(np.abs(gyro)).max(axis=0) > 10.0).all()


def test_slide_moves_across_the_heading_and_the_wheel_does_not_see_it():
    scn = build("slide")
    sl = scn.meta["slides"][0]
    t = np.linspace(sl["t_from_s"], sl["t_to_s"], 200)
    v, _, on = scn.trajectory.rolled(t)
    assert on.all()
    np.testing.assert_allclose(v, 0.0, atol=1e-9)  # sideways: no roll along the heading
    tr = scn.trajectory.truth(t)
    assert np.degrees(np.ptp(tr["omega_rad"])) > 15.0
    assert not tr["on_model"].all()  # leaning onto the leading pair
    assert scn.encoder_spec.slip == pytest.approx(0.2)


def test_heading_swing_never_still_at_12_and_6():
    res = sim.simulate("heading-swing")
    tr = res.truth
    for sw in res.meta["swings"]:
        m = (tr["t_s"] > sw["t_from_s"] + 0.5) & (tr["t_s"] < sw["t_to_s"] - 0.5)
        w = tr["omega_deg"][m]
        assert np.all(np.minimum(np.abs(w - sw["omega_deg"]), 360 - np.abs(w - sw["omega_deg"])) < 1e-6)
        a = tr["alpha_deg"][m]
        assert 29.0 < a.max() <= 30.0 and -30.0 <= a.min() < -29.0
        rate = np.abs(np.gradient(a, tr["t_s"][m]))
        # the rate passes through zero only at the ends of each swing, never for 0.1 s
        slow = rate < 1.0
        run = np.convolve(slow.astype(float), np.ones(20), "valid")
        assert run.max() < 20
    assert (~tr["on_pipe"]).any()  # the carry over the top


def test_top_tracks_and_clock_sweep_run_through_12():
    res = sim.simulate("top-tracks")
    w = res.truth["omega_deg"]
    assert np.any(w > 340.0) and np.any((w > 20.0) & (w < 40.0)) and np.any(w < 5.0)
    res = sim.simulate("clock-sweep")
    d = (res.truth["omega_deg"] + 180.0) % 360.0 - 180.0
    assert d.max() == pytest.approx(60.0, abs=0.5) and d.min() == pytest.approx(-60.0, abs=0.5)


def test_uncalibrated_unit_offsets_and_its_calibration_capture():
    res = sim.simulate("uncalibrated")
    cal = sim.simulate("calibration", offsets_mg=(40.0, 130.0))
    for s in (0, 1):
        b = np.abs(res.sensor_errors[s]["accel_bias_mps2"]) / (1e-3 * STANDARD_GRAVITY)
        assert np.all((b > 38.0) & (b < 132.0)), b  # (the temperature drift moves them a little)
        np.testing.assert_allclose(cal.sensor_errors[s]["accel_matrix"], res.sensor_errors[s]["accel_matrix"])
    plain = sim.simulate("calibration")
    assert not np.allclose(plain.sensor_errors[0]["accel_bias_mps2"], cal.sensor_errors[0]["accel_bias_mps2"])
