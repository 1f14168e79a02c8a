"""The scenario library: every scenario builds, decodes cleanly and describes
itself; the truth the coverage and estimation tests rely on is right."""

from __future__ import annotations

import math

import numpy as np
import pytest

import sim
from cpe_service.config import config_from_dict
from cpe_service.errors import ConfigurationError
from drivers.protocol import Decoder, DeviceInfo, EncoderCount, Event, ImuSample, Status
from sim.scenarios import build


@pytest.fixture(scope="module")
def results() -> dict[str, sim.SimResult]:
    return {name: sim.simulate(name, seed=11) for name in sim.SCENARIOS}


def test_library_has_the_issue_scenarios():
    expected = {"static", "axial-tracks", "circumferential", "taps", "tremor", "turnaround", "inclined", "thesis-rig",
                "top-bottom", "sensor-loss", "corrupt", "crawler-1rev", "crawler-10rev", "crawler-raster", "calibration"}
    assert expected <= set(sim.SCENARIOS)
    for name, desc in sim.SCENARIOS.items():
        assert desc and "\n" not in desc, name


@pytest.mark.parametrize("name", sorted(sim.SCENARIOS))
def test_scenario_decodes_and_configures(results, name):
    res = results[name]
    dec = Decoder()
    recs = dec.feed(res.capture)
    c = dec.counters
    if name == "corrupt":
        assert c["crc_errors"] > 0 and c["framing_errors"] > 0 and c["lost_by_seq"] > 0
    else:
        bad = {k: v for k, v in c.items() if k != "packets_ok" and v}
        assert not bad, bad
    assert "no_device_info" not in dec.flags
    cfg = config_from_dict(res.config)
    assert cfg["device"]["url"] == "file:capture.bin"
    assert set(res.truth) == set(sim.TRUTH_COLUMNS)
    n = len(res.truth["t_s"])
    n_s0 = sum(1 for r in recs if isinstance(r, ImuSample) and r.sensor == 0)
    assert n >= n_s0 > 0.9 * res.meta["duration_s"] * 200 * (0.9 if name == "corrupt" else 1.0)
    assert np.all(np.diff(res.truth["t_s"]) > 0)
    w = res.truth["omega_deg"][res.truth["on_pipe"]]
    assert np.all((w >= 0) & (w < 360))
    a = res.truth["alpha_deg"][res.truth["on_pipe"]]
    assert np.all((a > -180) & (a <= 180))
    np.testing.assert_allclose(res.truth["arc_mm"], np.radians(res.truth["omega_deg"]) * 0.5 * cfg["pipe"]["od_mm"])


def test_duration_override_and_errors():
    res = sim.simulate("static", duration_s=7.5)
    assert res.meta["duration_s"] == 7.5
    assert res.truth["t_s"][-1] < 7.5
    with pytest.raises(ConfigurationError, match="unknown scenario"):
        sim.simulate("no-such-scenario")
    with pytest.raises(ConfigurationError, match="unknown parameter"):
        sim.simulate("static", od_millimetres=300)
    with pytest.raises(ConfigurationError, match="duration"):
        sim.simulate("static", duration_s=-1)


def _track_omega(res, track, axial_grid):
    t = res.truth["t_s"]
    sel = (t >= track["t_from_s"]) & (t <= track["t_to_s"])
    x = res.truth["axial_mm"][sel]
    w = np.unwrap(np.radians(res.truth["omega_deg"][sel]))
    order = np.argsort(x)
    return np.interp(axial_grid, x[order], w[order])


def test_axial_tracks_truth_layout(results):
    res = results["axial-tracks"]
    meta = res.meta
    tracks = meta["tracks"]
    assert len(tracks) >= 3
    r_mm = 0.5 * res.config["pipe"]["od_mm"]
    width = res.config["probe"]["footprint_width_mm"]
    assert meta["footprint_width_mm"] == width
    grid = np.linspace(5.0, 395.0, 79)
    measured = []
    for prev, cur in zip(tracks, tracks[1:]):
        sep_mm = r_mm * (_track_omega(res, cur, grid) - _track_omega(res, prev, grid))
        measured.append(width - sep_mm.max())  # worst overlap along the pair (footprints ~ width across the arc)
        assert cur["overlap_prev_mm"] == pytest.approx(measured[-1], abs=1.0)
    under = [i for i, o in enumerate(measured) if o < 0]
    assert under == [meta["underlapped_pair"][0]]
    assert -measured[under[0]] == pytest.approx(meta["gap_mm"], abs=1.0)
    gap = meta["gap"]
    assert gap["width_max_mm"] == pytest.approx(meta["gap_mm"], abs=1e-6)
    assert 0.0 <= gap["axial_min_mm"] < gap["axial_max_mm"] <= 400.0
    assert 0 < (gap["omega_max_deg"] - gap["omega_min_deg"]) % 360.0 < 5.0
    assert 0 < gap["area_mm2"] <= gap["width_max_mm"] * (gap["axial_max_mm"] - gap["axial_min_mm"]) + 1e-6
    for tr in tracks:
        w = _track_omega(res, tr, np.array([0.0, 400.0]))
        drift = math.degrees(w[1] - w[0]) / 0.4
        assert drift == pytest.approx(tr["drift_deg_per_m"], abs=0.2)
        assert 1.0 <= tr["drift_deg_per_m"] <= 5.0


def test_static_placements_are_still(results):
    res = results["static"]
    for pl in res.meta["placements"]:
        t = res.truth["t_s"]
        sel = (t > pl["t_from_s"] + 0.1) & (t < pl["t_to_s"] - 0.1)
        assert res.truth["on_pipe"][sel].all()
        np.testing.assert_allclose(res.truth["omega_deg"][sel], pl["omega_deg"], atol=1e-9)
        np.testing.assert_allclose(res.truth["alpha_deg"][sel], pl["alpha_deg"], atol=1e-9)
    assert not res.truth["on_pipe"].all()  # carried between placements


def test_circumferential_crosses_twelve_oclock(results):
    w = results["circumferential"].truth["omega_deg"]
    assert (w < 10).any() and (w > 350).any()


def test_crawler_revolutions(results):
    one = results["crawler-1rev"].truth
    w = np.degrees(np.unwrap(np.radians(one["omega_deg"])))
    assert w.max() - w.min() == pytest.approx(360.0, abs=0.5)
    ten = results["crawler-10rev"]
    w10 = np.degrees(np.unwrap(np.radians(ten.truth["omega_deg"])))
    assert w10.max() - w10.min() == pytest.approx(3600.0, abs=1.0)
    assert ten.truth["axial_mm"][-1] > 100.0  # a helix: the 0.5 deg heading offset advances it


def test_sensor_loss_window(results):
    res = results["sensor-loss"]
    (a, b), = res.meta["s1_silent"]
    dec = Decoder()
    recs = dec.feed(res.capture)
    t0 = recs[0].t_us
    s1 = np.array([(r.t_us - t0) / 1e6 for r in recs if isinstance(r, ImuSample) and r.sensor == 1])
    assert not ((s1 >= a) & (s1 < b)).any()
    assert (s1 < a).any() and (s1 >= b).any()
    st = [((r.t_us - t0) / 1e6, r.error_bits) for r in recs if isinstance(r, Status)]
    assert all((bits & 2) == (2 if a <= t < b else 0) for t, bits in st)
    assert any(bits & 2 for _, bits in st)


def test_corrupt_reports_its_faults(results):
    res = results["corrupt"]
    f = res.meta["faults_injected"]
    assert all(f[k] > 0 for k in ("dropped", "crc", "truncated", "garbage", "unplugged"))
    dec = Decoder()
    recs = dec.feed(res.capture)
    assert dec.counters["lost_by_seq"] >= f["dropped"] + f["unplugged"]
    assert isinstance(recs[0], DeviceInfo) and recs[0].seq == 0  # t_s counts from the power-up packet
    t0 = recs[0].t_us
    s0 = np.array([(r.t_us - t0) / 1e6 for r in recs if isinstance(r, ImuSample) and r.sensor == 0])
    assert np.isin(np.round(s0, 6), np.round(res.truth["t_s"], 6)).all()
    (a, b), = res.meta["unplugged"]
    assert not ((s0 >= a) & (s0 < b)).any()


def test_taps_crawler_and_rig_configs(results):
    rig = results["thesis-rig"].config["probe"]
    assert (rig["track_mm"], rig["length_mm"]) == (180.0, 180.0)
    assert results["inclined"].config["pipe"]["incline_deg"] == 10.0
    dec = Decoder()
    recs = dec.feed(results["crawler-1rev"].capture)
    assert {r.channel for r in recs if isinstance(r, EncoderCount)} == {1, 2}


def test_loop_returns_to_the_start_pose():
    scn = build("axial-tracks", seed=0, loop=True)
    period = scn.period_s
    assert period is not None and period > 30.0
    r0, m0 = scn.trajectory.pose(np.array([0.0, 1e-3]))
    r1, m1 = scn.trajectory.pose(np.array([period, period + 1e-3]))
    np.testing.assert_allclose(r1, r0, atol=1e-9)
    np.testing.assert_allclose(m1, m0, atol=1e-9)
    res = sim.simulate("axial-tracks", seed=0, loop=True, duration_s=1.5 * period)
    dec = Decoder()
    dec.feed(res.capture)
    assert dec.counters["crc_errors"] == 0 and dec.counters["lost_by_seq"] == 0
    t = res.truth["t_s"]
    np.testing.assert_allclose(res.truth["omega_deg"][t > period + 1.0][:10],
                               res.truth["omega_deg"][t > 1.0][:10], atol=1e-6)


def test_ovality_and_axis_error_parameters():
    base = sim.simulate("static", seed=0, duration_s=5.0, ideal=True)
    oval = sim.simulate("static", seed=0, duration_s=5.0, ideal=True, ovality=0.04)
    assert base.config == oval.config  # the configuration still says round
    assert base.capture != oval.capture
    axis = sim.simulate("static", seed=0, duration_s=2.0, accel_axis_error=0.01)
    a = axis.sensor_errors[0]["accel_matrix"]
    assert np.abs(a - np.eye(3)).max() > 0.002


from .shared_vectors import SAMPLE as _SAMPLE_DIR  # noqa: E402

SAMPLE = _SAMPLE_DIR / "capture.bin"


def test_stream_structure_mirrors_the_reference_sample(results):
    """Same packet cadence as the independent simulation in vectors/sample_capture."""

    def cadence(capture: bytes) -> dict:
        dec = Decoder()
        recs = dec.feed(capture)
        t0 = recs[0].t_us

        def times(kind, **eq):
            return np.array([(r.t_us - t0) / 1e6 for r in recs if isinstance(r, kind)
                             and all(getattr(r, k) == v for k, v in eq.items())])

        info = dec.device_info
        return {
            "first": type(recs[0]).__name__,
            "info_dt": np.round(np.diff(times(DeviceInfo)), 3).tolist()[:2],
            "status_dt": float(np.median(np.diff(times(Status)))),
            "encoder_max_dt": round(float(np.diff(times(EncoderCount)).max()), 3),
            "imu_hz": [round(1.0 / float(np.median(np.diff(times(ImuSample, sensor=k))))) for k in (0, 1)],
            "ranges": (info.accel_range, info.gyro_range, info.odr_mhz, info.encoder_ticks_per_m),
            "events": sorted({(r.code, r.value) for r in recs if isinstance(r, Event)} & {(4, 1), (2, 1), (3, 1)}),
        }

    ours = cadence(results["axial-tracks"].capture)
    ref = cadence(SAMPLE.read_bytes())
    assert ours.pop("encoder_max_dt") <= 0.1 + 1e-6  # PROTOCOL.md: at least every 100 ms
    ref.pop("encoder_max_dt")  # (the sample once waits 0.4 s)
    assert ours == ref
