"""The Engine (decoder -> estimator -> coverage) on exactly known device streams:
acquisition and the side of the pipe, lifts, faults, impacts, encoders,
incline check, still capture, rates and records."""

from __future__ import annotations

import math

import numpy as np
import pytest

from cpe_service.config import config_from_dict
from cpe_service.contact.geometry import Pipe, body_rotation, rot_y, rot_z
from cpe_service.engine import Engine
from cpe_service.errors import EstimationError
from cpe_service.records import POSE_FIELDS
from drivers import protocol as proto

from .test_estimation_stream import (
    DEG,
    PIPE,
    PROBE,
    StreamSpec,
    build_stream,
    config_tree,
    on_pipe,
    smoothstep,
)

CONTACT, INDEX, SCAN_START = proto.EVENT_CONTACT, proto.EVENT_INDEX, proto.EVENT_SCAN_START


def run(data: bytes, tree: dict | None = None, chunk: int = 4096, coverage: bool = False):
    eng = Engine(config_from_dict(tree or config_tree()), coverage=coverage)
    poses, events = [], []
    for i in range(0, len(data), chunk):
        out = eng.feed(data[i : i + chunk])
        poses += out.poses
        events += out.events
    out = eng.flush()
    return poses + out.poses, events + out.events, eng


def col(poses, key):
    return np.array([p[key] for p in poses], dtype=float)


def ang_err(a, b):
    return (np.asarray(a) - np.asarray(b) + 180.0) % 360.0 - 180.0


def still(alpha_deg, omega_deg):
    return on_pipe(lambda t: np.full_like(t, alpha_deg * DEG), lambda t: np.full_like(t, omega_deg * DEG))


# --------------------------------------------------------------------------- basics


def test_static_poses_records_and_rate():
    spec = StreamSpec(3.0, still(25.0, 359.7), odr_hz=1600.0, accel_noise_mps2=0.02, gyro_noise_dps=0.1)
    poses, events, eng = run(build_stream(spec))
    assert [e["event"] for e in events][:1] == ["placed"]
    # 100 Hz updates from 2 x 1600 Hz samples, from the placement on (0.2 s of settling)
    assert events[0]["t_s"] == pytest.approx(0.2, abs=0.02)
    assert len(poses) == pytest.approx(300 - 100 * events[0]["t_s"], abs=2)
    assert np.all(np.diff(col(poses, "seq")) == 1)
    assert np.all(np.diff(col(poses, "t_s")) == pytest.approx(0.01))
    p = poses[-1]
    assert tuple(p) == POSE_FIELDS
    assert 0.0 <= p["omega_deg"] < 360.0 and -180.0 < p["alpha_deg"] <= 180.0
    assert abs(ang_err(p["omega_deg"], 359.7)) < 0.05
    # 0.3 deg from 12:00 gravity hardly sees the heading: the error is within its reported sigma
    assert abs(ang_err(p["alpha_deg"], 25.0)) < 3 * p["alpha_std_deg"] and p["alpha_std_deg"] > 0.5
    assert p["quality"] == "ok" and p["flags"] == [] and p["on_pipe"] is True
    assert p["clock"] == "11:59"
    assert p["arc_mm"] == pytest.approx(253.5 * math.radians(p["omega_deg"]), abs=0.01)
    assert p["rates_hz"]["s0"] == pytest.approx(1600, rel=0.01) and p["rates_hz"]["pose"] == 100.0
    assert p["axial_mm"] is None and p["encoder_ticks"] is None
    assert eng.stats["packets_ok"] > 9000 and eng.stats["crc_errors"] == 0


def test_feeding_in_any_chunk_size_gives_the_same_poses():
    data = build_stream(StreamSpec(1.5, still(-40.0, 200.0), accel_noise_mps2=0.02, seed=3))
    a, _, _ = run(data, chunk=1 << 16)
    b, _, _ = run(data, chunk=37)
    strip = lambda ps: [{k: v for k, v in p.items() if k != "stamp_ns"} for p in ps]  # noqa: E731
    assert strip(a) == strip(b)


# --------------------------------------------------------------------------- the two sides of the pipe


@pytest.mark.parametrize("hint,want", [(0.0, (60.0, 10.0)), (180.0, (300.0, -170.0))])
def test_first_placement_side_follows_the_heading_hint(hint, want):
    poses, _, _ = run(build_stream(StreamSpec(1.0, still(10.0, 60.0))), config_tree(heading_hint_deg=hint))
    assert abs(ang_err(poses[-1]["omega_deg"], want[0])) < 0.05
    assert abs(ang_err(poses[-1]["alpha_deg"], want[1])) < 0.1


def test_lifted_turned_in_the_air_and_replaced_keeps_the_side_by_the_gyroscope():
    # on at (10, 60) for 2 s; lifted 2 -> 4 s and turned 180 deg about the vertical;
    # placed 4 s: (190, 300) reads exactly like (10, 60), only the gyro tells them apart
    start = body_rotation(10 * DEG, 60 * DEG, PROBE, PIPE)

    def rot(t):
        th = math.pi * smoothstep(t, 2.2, 3.8)
        return rot_z(th) @ start

    events = [(0.005, CONTACT, 1), (2.05, CONTACT, 0), (3.95, CONTACT, 1)]
    poses, ev, _ = run(build_stream(StreamSpec(6.0, rot, events=events, gyro_noise_dps=0.1)))
    names = [e["event"] for e in ev]
    assert names.count("placed") == 2 and names.count("lifted") == 1
    lifted = [p for p in poses if 2.1 < p["t_s"] < 3.9]
    assert lifted and all(not p["on_pipe"] and p["quality"] == "lost" and "lifted" in p["flags"] for p in lifted)
    end = poses[-1]
    assert abs(ang_err(end["omega_deg"], 300.0)) < 0.1 and abs(ang_err(end["alpha_deg"], -170.0)) < 0.5
    assert end["quality"] == "ok"


def test_lift_without_a_contact_switch_is_seen_by_the_gyroscope():
    start = body_rotation(0.0, 90 * DEG, PROBE, PIPE)

    def rot(t):
        # tilt 40 deg about the body's cross axis (nose up): no pose on the pipe does that
        th = 40 * DEG * (smoothstep(t, 1.5, 2.0) - smoothstep(t, 3.0, 3.5))
        return start @ rot_y(-th)

    poses, ev, _ = run(build_stream(StreamSpec(5.0, rot)))
    lifts = [e for e in ev if e["event"] == "lifted"]
    assert lifts and lifts[0]["reason"] == "off_model" and 1.5 < lifts[0]["t_s"] < 2.0
    assert [e["event"] for e in ev].count("placed") == 2
    assert abs(ang_err(poses[-1]["omega_deg"], 90.0)) < 0.1


# --------------------------------------------------------------------------- motion, impacts


def test_sweep_across_12_oclock_without_spurious_turns():
    def omega(t):
        return (320 * DEG + 80 * DEG * smoothstep(t, 1.0, 4.0)) % (2 * math.pi)  # 320 -> 40 deg

    spec = StreamSpec(5.0, on_pipe(lambda t: np.full_like(t, 90 * DEG), omega), accel_noise_mps2=0.02, gyro_noise_dps=0.1)
    poses, _, _ = run(build_stream(spec), config_tree(heading_hint_deg=90.0))
    t = col(poses, "t_s")
    w = col(poses, "omega_deg")
    assert np.all((w >= 0) & (w < 360))
    err = ang_err(w, np.degrees(omega(t)))
    assert np.max(np.abs(err[t > 0.5])) < 0.3
    # unwrapped, the estimate goes once across 0 and never makes a turn
    uw = np.degrees(np.unwrap(np.radians(w)))
    assert uw[-1] - uw[0] == pytest.approx(80.0, abs=0.5)


def test_impacts_are_gated_and_do_not_pull_the_angle():
    taps = [1.0, 1.6, 2.3]

    def knock(t, s):
        out = np.zeros((t.size, 3))
        for t0 in taps:
            d = t - t0
            m = (d >= 0) & (d < 0.02)
            out[m, 2] = 40.0 * np.exp(-d[m] / 0.005) * np.cos(2 * np.pi * 120 * d[m])  # 4 g ring along S z
        return out

    spec = StreamSpec(3.0, still(0.0, 90.0), odr_hz=1600.0, accel_noise_mps2=0.02, accel_extra=knock)
    poses, ev, eng = run(build_stream(spec))
    err = ang_err(col(poses, "omega_deg"), 90.0)
    assert np.max(np.abs(err[col(poses, "t_s") > 0.5])) < 0.1
    # the knocks are either gated or drowned in their own vibration: never a lift or a re-acquisition
    assert [e["event"] for e in ev] == ["placed"]
    assert eng.estimator.stats["reacquisitions"] == 0


def test_saturated_samples_are_left_out_and_flagged():
    # at 6:00 a 3 g knock along S z pushes the +-4 g range over the edge
    def knock(t, s):
        out = np.zeros((t.size, 3))
        out[(t > 1.0) & (t < 1.03), 2] = -35.0
        return out

    spec = StreamSpec(2.0, still(0.0, 180.0), accel_extra=knock)
    poses, _, _ = run(build_stream(spec))
    hit = [p for p in poses if 1.0 < p["t_s"] < 1.03]
    assert hit and all("saturated" in p["flags"] and p["quality"] == "degraded" for p in hit)
    assert abs(ang_err(poses[-1]["omega_deg"], 180.0)) < 0.1


# --------------------------------------------------------------------------- sensor faults


def test_silent_sensor_degrades_then_comes_back():
    spec = StreamSpec(5.0, still(5.0, 120.0), accel_noise_mps2=0.02, silent={1: (1.5, 3.0)},
                      status=[(1.6, 0), (2.9, 0)])
    poses, ev, _ = run(build_stream(spec))
    faults = [e for e in ev if e["event"] == "sensor_fault"]
    assert faults and faults[0]["sensor"] == "s1" and faults[0]["reason"] == "silent"
    assert any(e["event"] == "sensor_back" and e["sensor"] == "s1" for e in ev)
    mid = [p for p in poses if 2.0 < p["t_s"] < 2.9]
    assert mid and all(p["quality"] == "degraded" and "s1_silent" in p["flags"] for p in mid)
    assert np.max(np.abs(ang_err(col(mid, "omega_deg"), 120.0))) < 0.2
    assert poses[-1]["quality"] == "ok"


def test_stuck_sensor_is_a_fault_and_the_other_goes_on():
    spec = StreamSpec(4.0, on_pipe(lambda t: np.full_like(t, 0.0), lambda t: 100 * DEG + 5 * DEG * smoothstep(t, 1.0, 3.0)),
                      accel_noise_mps2=0.02, stuck={0: (0.8, 4.0)})
    poses, ev, _ = run(build_stream(spec))
    faults = [e for e in ev if e["event"] == "sensor_fault"]
    assert faults and faults[0]["sensor"] == "s0" and faults[0]["reason"] == "stuck"
    assert 1.2 < faults[0]["t_s"] < 1.5
    assert abs(ang_err(poses[-1]["omega_deg"], 105.0)) < 0.2  # tracked with S1 alone
    assert "s0_stuck" in poses[-1]["flags"]


def test_status_bit_marks_a_sensor_not_responding():
    spec = StreamSpec(2.0, still(0.0, 45.0), status=[(0.5, proto.STATUS_S1_NOT_RESPONDING)])
    poses, ev, _ = run(build_stream(spec))
    assert any(e["event"] == "sensor_fault" and e["reason"] == "not_responding" for e in ev)
    assert "s1_not_responding" in poses[-1]["flags"]


def test_gyro_offset_is_learnt_at_rest():
    bias = {0: np.array([0.4, -0.3, 0.5]), 1: np.array([-0.2, 0.6, 0.1])}
    poses, _, eng = run(build_stream(StreamSpec(4.0, still(0.0, 70.0), gyro_bias_dps=bias, gyro_noise_dps=0.1)))
    got = eng.estimator.stats["gyro_bias_dps"]
    from .test_estimation_stream import MOUNTS

    for s, name in ((0, "s0"), (1, "s1")):
        assert np.allclose(got[name], MOUNTS[s] @ bias[s], atol=0.03)  # body frame


# --------------------------------------------------------------------------- encoders, incline, still capture


def test_axial_encoder_fills_axial_mm_and_encoder_ticks():
    spec = StreamSpec(3.0, still(0.0, 90.0), axial_m=lambda t: 0.1 * smoothstep(t, 0.5, 2.5))
    poses, _, _ = run(build_stream(spec))
    assert poses[-1]["axial_mm"] == pytest.approx(100.0, abs=0.1)
    assert poses[-1]["encoder_ticks"] == 2000


def test_wheel_encoders_give_axial_with_the_filter_heading():
    # a crawler heading 30 deg off the pipe axis drives 0.2 m straight on the surface
    alpha = 30 * DEG
    s = lambda t: 0.2 * smoothstep(t, 0.5, 2.5)  # noqa: E731
    omega = lambda t: 80 * DEG - s(t) * math.sin(alpha) / PIPE.radius_m  # noqa: E731
    spec = StreamSpec(3.0, on_pipe(lambda t: np.full_like(t, alpha), omega), wheels_m=lambda t: (s(t), s(t)))
    poses, _, _ = run(build_stream(spec))
    assert poses[-1]["axial_mm"] == pytest.approx(200.0 * math.cos(alpha), abs=1.0)
    assert poses[-1]["encoder_ticks"] == 4000


def test_wrong_configured_incline_is_flagged_after_a_sweep():
    pipe_true = Pipe.from_mm(507.0, 4.0)

    def omega(t):
        return 40 * DEG + 280 * DEG * smoothstep(t, 1.0, 6.0)

    rot = on_pipe(lambda t: np.full_like(t, 90 * DEG), omega, PROBE, pipe_true)
    spec = StreamSpec(7.0, rot, pipe_true=pipe_true, gyro_noise_dps=0.05)
    poses, ev, eng = run(build_stream(spec), config_tree(heading_hint_deg=90.0))
    assert eng.estimator.stats["incline_estimate_deg"] == pytest.approx(4.0, abs=0.3)
    said = [e for e in ev if e["event"] == "incline_mismatch"]
    assert len(said) == 1 and said[0]["configured_deg"] == 0.0 and said[0]["estimated_deg"] == pytest.approx(4.0, abs=0.3)
    # the configured pipe axis is 4 deg off the true one: the model does not hold, the pose is not "ok"
    assert "incline_mismatch" in poses[-1]["flags"] and poses[-1]["quality"] in ("degraded", "lost")
    tree = config_tree(heading_hint_deg=90.0)
    tree["pipe"]["incline_deg"] = 4.0
    poses, _, eng = run(build_stream(spec), tree)
    assert "incline_mismatch" not in poses[-1]["flags"]
    assert np.max(np.abs(ang_err(col(poses, "omega_deg")[-50:], np.degrees(omega(col(poses, "t_s")[-50:]))))) < 0.3


def test_index_while_still_makes_a_still_capture():
    spec = StreamSpec(3.0, still(-20.0, 250.0), accel_noise_mps2=0.02, events=[(0.01, SCAN_START, 0), (2.5, INDEX, 0)])
    poses, ev, eng = run(build_stream(spec))
    caps = [e for e in ev if e["event"] == "still_capture"]
    assert len(caps) == 1 and caps[0]["t_s"] == pytest.approx(2.5, abs=0.02)
    pose = caps[0]["pose"]
    assert abs(ang_err(pose["omega_deg"], 250.0)) < 0.05 and abs(ang_err(pose["alpha_deg"], -20.0)) < 0.1
    assert 0 < pose["omega_std_deg"] < 0.5 and caps[0]["duration_s"] > 1.0
    # scan start opens track 1, the index button track 2 (numbered as the coverage record)
    assert poses[-1]["track"] == 2 and poses[-1]["scanning"] is True
    # the control command: same thing on demand
    ev2 = eng.still_capture()
    assert ev2["event"] == "still_capture" and abs(ang_err(ev2["pose"]["omega_deg"], 250.0)) < 0.05


def test_still_capture_refused_while_moving():
    spec = StreamSpec(2.0, on_pipe(lambda t: np.zeros_like(t), lambda t: 1.0 + 0.5 * t))
    _, _, eng = run(build_stream(spec))
    with pytest.raises(EstimationError):
        eng.still_capture()


def test_no_device_info_is_flagged():
    poses, _, _ = run(build_stream(StreamSpec(1.0, still(0.0, 90.0), device_info=False)))
    # +-2 g assumed while the stream is +-4 g: the readings are half of g, never placed
    assert not poses or all("no_device_info" in p["flags"] for p in poses)


def test_coverage_map_is_fed_when_available():
    spec = StreamSpec(3.0, still(0.0, 90.0), axial_m=lambda t: 0.2 * smoothstep(t, 0.5, 2.5),
                      events=[(0.01, SCAN_START, 0)])
    poses, _, eng = run(build_stream(spec), coverage=True)
    rec = eng.coverage_record()
    assert rec is not None and rec["covered_fraction"] > 0


# --------------------------------------------------------------------------- run-time settings


def test_set_heading_hint_moves_to_the_other_side_on_a_level_pipe():
    data = build_stream(StreamSpec(2.0, still(10.0, 60.0)))
    eng = Engine(config_from_dict(config_tree()), coverage=False)
    eng.feed(data[: len(data) // 2])
    eng.estimator.set_heading_hint(180.0)
    poses = eng.feed(data[len(data) // 2 :]).poses + eng.flush().poses
    assert abs(ang_err(poses[-1]["omega_deg"], 300.0)) < 0.1
    assert abs(ang_err(poses[-1]["alpha_deg"], -170.0)) < 0.3


def test_set_pipe_od_reacquires_on_the_new_pipe():
    pipe = Pipe.from_mm(323.9)
    data = build_stream(StreamSpec(3.0, on_pipe(lambda t: np.full_like(t, 30 * DEG), lambda t: np.full_like(t, 80 * DEG), PROBE, pipe), pipe_true=pipe))
    eng = Engine(config_from_dict(config_tree()), coverage=False)  # configured 507 mm: the wrong pipe
    eng.feed(data[: len(data) // 3])
    eng.estimator.set_pipe_od(323.9)
    poses = eng.feed(data[len(data) // 3 :]).poses + eng.flush().poses
    assert abs(ang_err(poses[-1]["omega_deg"], 80.0)) < 0.1 and abs(ang_err(poses[-1]["alpha_deg"], 30.0)) < 0.3
    assert poses[-1]["arc_mm"] == pytest.approx(161.95 * math.radians(poses[-1]["omega_deg"]), abs=0.05)


def test_rates_come_from_the_device_info_until_measured():
    poses, _, _ = run(build_stream(StreamSpec(0.6, still(0.0, 90.0), odr_hz=400.0)))
    assert poses[0]["rates_hz"] == {"s0": 400.0, "s1": 400.0, "pose": 100.0}
