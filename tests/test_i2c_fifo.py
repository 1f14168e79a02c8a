"""The i2c:// transport at full rate: the BMX160 FIFO, the bus budget, losses
reported -- on the register-level fake with the bus time of every transfer
on a simulated clock (60 s of 2 x 1600 Hz run in seconds)."""

from __future__ import annotations

import logging
import math
import subprocess
import sys

import numpy as np
import pytest

from cpe_service.config import load_config
from cpe_service.errors import ConfigurationError, DeviceError
from drivers import check_url, open_device
from drivers import protocol as P
from drivers.bus_budget import UTILISATION_LIMIT, choose_plan, plan_burst, plan_fifo, read_clocks, transfer_clocks
from drivers.fake_bmx160 import DEMO_ACCEL_MPS2, FakeClock, demo_bus

from .stream_support import REPO

LOSS_BITS = P.STATUS_QUEUE_OVERFLOW


class Run:
    """The transport on the demo bus (two noisy sensors at rest on the pipe)
    at ``khz``, on a simulated clock; ``run(s)`` reads for s simulated seconds."""

    def __init__(self, url: str, khz: int) -> None:
        self.clock = FakeClock(1000.0)
        self.bus = demo_bus(self.clock, khz=khz, wait=self.clock.advance)
        self.dev = open_device(url, bus=self.bus, clock=self.clock, sleep=self.clock.sleep)
        self.dec = P.Decoder()
        self.imu: list[P.ImuSample] = []
        self.status: list[P.Status] = []
        self.held0 = [self.chip(s).fifo_frames_stored - self.chip(s).fifo_frames_held for s in (0, 1)]

    def chip(self, sensor: int):
        return self.bus.devices[(0x68, 0x69)[sensor]]

    def run(self, seconds: float) -> None:
        end = self.clock() + seconds
        while self.clock() < end:
            for r in self.dec.feed(self.dev.read(0.05)):
                if type(r) is P.ImuSample:
                    self.imu.append(r)
                elif type(r) is P.Status:
                    self.status.append(r)

    def sensor(self, s: int) -> list[P.ImuSample]:
        return [r for r in self.imu if r.sensor == s]


def _steps(samples: list[P.ImuSample]) -> np.ndarray:
    st = np.array([r.sensortime for r in samples], dtype=np.int64)
    return (st[1:] - st[:-1]) & 0xFFFFFF


@pytest.mark.slow
def test_fifo_at_1mhz_streams_2x1600_hz_for_60_s_with_nothing_lost():
    """The goal: 2 x 1600 Hz through the FIFO on a 1 MHz bus for 60 s of
    simulated time: every frame the chips stored is delivered once, in order,
    one sample period apart; no loss counted, flagged or dropped."""
    r = Run("i2c://fake?odr=1600&khz=1000", 1000)
    assert r.dev.plan.mode == "fifo" and r.dev.plan.fits
    r.run(60.0)
    for s in (0, 1):
        got = r.sensor(s)
        chip = r.chip(s)
        assert len(got) == pytest.approx(60 * 1600, abs=16)
        assert chip.fifo_frames_dropped == 0
        assert len(got) == chip.fifo_frames_stored - r.held0[s] - chip.fifo_frames_held  # each frame, once
        assert set(_steps(got).tolist()) == {16}  # SENSORTIME: one 1600 Hz period, always
        dt = np.diff([x.t_us for x in got])
        assert dt.min() > 0 and abs(dt.mean() - 625) < 1  # host times follow the samples
        assert not any(x.flags & P.FLAG_OVERRUN for x in got)
        assert all(x.flags & 3 == 3 for x in got)
    assert r.dev.stats["lost"] == [0, 0] and r.dev.stats["loss_events"] == [0, 0]
    assert r.status and not any(st.error_bits for st in r.status)
    c = r.dec.counters
    assert c["packets_ok"] > 2 * 96000 and c["lost_by_seq"] == 0 and c["crc_errors"] == 0
    # the bus was as busy as the plan said (the fake timed the transport's real traffic)
    assert r.bus.busy_s / 60.0 == pytest.approx(r.dev.plan.utilisation, rel=0.02)
    assert r.dev.plan.utilisation < UTILISATION_LIMIT


def test_burst_reads_lose_samples_at_2x1600_hz_on_400_khz():
    """Sample-by-sample burst reads cannot keep up: 2 x 16-byte reads take
    0.87 ms of a 400 kHz bus per 0.625 ms sample period.  Run anyway
    (budget=warn), every lost sample is counted, flagged and in the status."""
    with pytest.raises(DeviceError, match="highest rate that fits at 400 kHz is 400 Hz"):
        check_url("i2c://fake?odr=1600&mode=burst")
    r = Run("i2c://fake?odr=1600&mode=burst&budget=warn", 400)
    r.run(1.0)
    for s in (0, 1):
        got = r.sensor(s)
        # the chip sampled every 16 ticks from the first sample delivered to the last
        produced = ((got[-1].sensortime - got[0].sensortime) & 0xFFFFFF) // 16 + 1
        assert produced == pytest.approx(1600, abs=2)
        lost = r.dev.stats["lost"][s]
        assert lost > 0.2 * produced  # a large share lost
        assert len(got) + lost == produced  # and every one of them counted
        gaps = _steps(got) // 16 - 1
        assert int(gaps.sum()) == pytest.approx(lost, abs=2)
        assert sum(1 for x in got[1:] if x.flags & P.FLAG_OVERRUN) == int((gaps > 0).sum())
    assert any(st.error_bits & LOSS_BITS for st in r.status)


def test_fifo_overflow_is_reported_when_the_reader_stalls(caplog):
    """The reader stops for 0.2 s (the FIFO holds 48 ms at 1600 Hz), then for
    2 s (beyond the skip frame's 255): the frames the chip dropped are counted
    exactly (SENSORTIME says how many), the first sample after each gap is
    flagged, the status says so at once, a warning is logged, and the status
    bit clears after a second without loss."""
    r = Run("i2c://fake?odr=1600&khz=1000", 1000)
    r.run(0.5)
    assert r.dev.stats["lost"] == [0, 0]
    caplog.set_level(logging.WARNING, logger="drivers.i2c")
    for stall in (0.2, 2.0):
        n_imu, n_status = len(r.imu), len(r.status)
        dropped = [r.chip(s).fifo_frames_dropped for s in (0, 1)]
        lost = list(r.dev.stats["lost"])
        r.clock.advance(stall)  # nobody reads
        r.run(0.3)
        for s in (0, 1):
            new_drops = r.chip(s).fifo_frames_dropped - dropped[s]
            assert new_drops > 0
            assert r.dev.stats["lost"][s] - lost[s] == new_drops
            after = [x for x in r.imu[n_imu:] if x.sensor == s]
            assert after[0].flags & P.FLAG_OVERRUN and not any(x.flags & P.FLAG_OVERRUN for x in after[1:])
            before_gap = [x for x in r.imu[:n_imu] if x.sensor == s][-1]
            assert (after[0].sensortime - before_gap.sensortime) & 0xFFFFFF == 16 * (new_drops + 1)
        assert r.status[n_status].error_bits & LOSS_BITS  # the first status after the stall
    assert "samples lost on the device" in caplog.text
    r.run(2.5)
    assert not r.status[-1].error_bits & LOSS_BITS


def test_the_plan_refuses_what_the_bus_cannot_carry_and_names_what_fits():
    """2 x 1600 Hz accel + gyro: 41.6 kB/s of frames against a 400 kHz bus's
    44.4 kB/s at best: refused, naming 800 Hz; it fits at 1 MHz, with one
    sensor or with the accelerometer only (7-byte frames)."""
    with pytest.raises(DeviceError) as info:
        check_url("i2c://fake?odr=1600")
    msg = str(info.value)
    assert "highest rate that fits at 400 kHz is 800 Hz" in msg
    assert "khz=1000" in msg and "addr=0x68" in msg and "data=accel" in msg and "98 % of a 400 kHz bus" in msg
    with pytest.raises(DeviceError, match="does not fit the bus"):
        open_device("i2c://fake?odr=1600")  # before the bus is touched
    for url, util in [("i2c://fake?odr=1600&khz=1000", 0.44), ("i2c://fake?odr=800", 0.64),
                      ("i2c://fake?odr=1600&addr=0x68", 0.55), ("i2c://fake?odr=1600&data=accel", 0.68)]:
        check_url(url)
        assert choose_plan("auto", *_plan_args(url)).utilisation == pytest.approx(util, abs=0.01)
    with pytest.raises(DeviceError, match=r"No rate fits at 10 kHz"):
        check_url("i2c://fake?khz=10")
    with pytest.raises(DeviceError, match="the FIFO \\(mode=fifo\\)"):
        check_url("i2c://fake?odr=800&mode=burst")
    with pytest.raises(DeviceError, match="poll_ms"):
        check_url("i2c://fake?odr=1600&khz=1000&poll_ms=25")  # 25 ms of frames: more than half the FIFO


def _plan_args(url: str) -> tuple:
    from drivers.i2c import parse_i2c_url

    o = parse_i2c_url(url)
    return o.khz, o.odr, len(o.addr), o.accel, o.gyro


def test_bus_budget_maths():
    """The numbers in drivers.bus_budget, by hand."""
    assert read_clocks(12) == 139 and 139 / 400e3 == pytest.approx(0.35e-3, rel=0.01)  # the 12-byte data read
    assert transfer_clocks((1, 2, 1, 3)) == 105  # FIFO_LENGTH + SENSORTIME in one transfer
    p = plan_fifo(400, 1600, 2, poll_s=0.005)
    assert p.frame_bytes == 13 and p.data_bytes_per_s == 2 * 1600 * 13 == 41600
    per_poll = 105 + read_clocks(4)  # + the frames' 9 clocks a byte
    assert p.clocks_per_s == pytest.approx(2 * (per_poll * 200 + 9 * 1600 * 13) + 2 * read_clocks(2))
    assert 400e3 / 9 == pytest.approx(44444, abs=1)  # a 400 kHz bus's bytes per second at best
    assert plan_fifo(400, 1600, 2, accel=True, gyro=False).frame_bytes == 7
    b = plan_burst(400, 1600, 2)
    assert b.frame_bytes == 16 and b.clocks_per_s == pytest.approx(2 * 3200 * read_clocks(16) + 2 * read_clocks(2))
    assert b.utilisation > 2.5


@pytest.mark.parametrize("url, khz", [("i2c://fake?odr=800", 400), ("i2c://fake?odr=200&poll_ms=2", 400),
                                      ("i2c://fake?odr=1600&data=accel&khz=1000", 1000),
                                      ("i2c://fake?odr=400&mode=burst", 400)])
def test_the_fakes_measured_bus_time_matches_the_plan(url, khz):
    """The plan's clocks per second against the fake's count of what the
    transport actually sent and read, configuration by configuration."""
    r = Run(url, khz)
    r.run(0.2)
    busy0, t0 = r.bus.busy_s, r.clock()
    r.run(3.0)
    measured = (r.bus.busy_s - busy0) / (r.clock() - t0)
    assert measured == pytest.approx(r.dev.plan.utilisation, rel=0.03)
    assert r.dev.stats["lost"] == [0, 0]


def test_accelerometer_only_frames():
    r = Run("i2c://fake?odr=1600&data=accel", 400)
    assert r.dev.plan.frame_bytes == 7
    assert r.chip(0).regs[0x03] == 0b0001_0000  # PMU_STATUS: accel normal, gyro suspended
    r.run(1.0)
    got = r.sensor(1)
    assert len(got) == pytest.approx(1600, abs=10) and r.dev.stats["lost"] == [0, 0]
    assert all(x.flags & 3 == P.FLAG_ACCEL_VALID and x.gyro_raw == (0, 0, 0) for x in got)


def test_set_odr_that_does_not_fit_is_refused_and_the_rate_stays():
    r = Run("i2c://fake?odr=800", 400)
    r.run(0.1)
    r.dev.write(P.encode_set_odr(1_600_000))  # does not fit a 400 kHz bus
    r.run(0.2)
    assert r.dec.device_info.odr_hz == 800.0 and r.dev.plan.odr_hz == 800.0
    r.dev.write(P.encode_set_odr(400_000))
    r.run(0.5)
    assert r.dec.device_info.odr_hz == 400.0
    assert set(_steps(r.sensor(0)[-100:]).tolist()) == {64} and r.dev.stats["lost"] == [0, 0]


def test_demo_sensors_rest_on_the_default_pipe():
    """The i2c://fake readings are the default configuration's probe at
    1 o'clock on the default pipe (so the demo produces poses)."""
    from cpe_service.contact.geometry import specific_force

    c = load_config(None)
    for name, want in zip(("s0", "s1"), DEMO_ACCEL_MPS2):
        f = specific_force(0.0, math.radians(30.0), c.probe(), c.pipe(), c.sensors[name].mount)
        assert np.allclose(f, want, atol=1e-4)


def test_engine_estimates_the_pose_from_the_i2c_stream():
    """End to end without zenoh: the transport's bytes into the daemon's
    engine give poses at the demo's clock position (30 deg)."""
    from cpe_service.engine import Engine

    clock = FakeClock(10.0)
    bus = demo_bus(clock, khz=1000, wait=clock.advance)
    dev = open_device("i2c://fake?odr=1600&khz=1000", bus=bus, clock=clock, sleep=clock.sleep)
    engine = Engine(load_config(None), coverage=False)
    poses = []
    end = clock() + 4.0
    while clock() < end:
        poses += engine.feed(dev.read(0.05)).poses
    assert len(poses) > 200
    omega = [p["omega_deg"] for p in poses[-50:]]
    assert np.median(omega) == pytest.approx(30.0, abs=2.0)


def test_a_device_url_that_does_not_fit_is_a_configuration_error(tmp_path):
    """load_config refuses it (exit 2 from the CLI, the message on stderr),
    so `cpe run --device 'i2c://fake?odr=1600'` stops at once rather than
    retrying a device that can never work."""
    with pytest.raises(ConfigurationError, match=r"device\.url: .*highest rate that fits at 400 kHz is 800 Hz"):
        load_config(None, ['device.url="i2c://fake?odr=1600"'])
    load_config(None, ['device.url="i2c://fake?odr=1600&khz=1000"'])
    out = subprocess.run([sys.executable, "-m", "cpe_service", "run", "--device", "i2c://fake?odr=1600"],
                         capture_output=True, text=True, timeout=60, cwd=REPO)
    assert out.returncode == 2
    assert "highest rate that fits at 400 kHz is 800 Hz" in out.stderr and "khz=1000" in out.stderr


@pytest.mark.parametrize("stall_s", [0.06, 0.1, 0.5])
def test_overflow_between_the_length_read_and_the_frames_read_is_counted_exactly(stall_s):
    """The reader is pre-empted between reading FIFO_LENGTH and reading the
    frames (a busy host), every 7th poll, so the FIFO overflows in between:
    the frames then read are newer than FIFO_LENGTH said.  The count of lost
    samples still equals what the chip dropped (beyond the skip frame's 255
    too), SENSORTIME never steps back, and each gap is flagged."""
    r = Run("i2c://fake?odr=1600&khz=1000", 1000)
    calls = {"n": 0}
    plain = r.bus.i2c_rdwr

    def preempted(*msgs):
        if bytes(msgs[0])[:1] == b"\x24":  # the frames' read
            calls["n"] += 1
            if calls["n"] % 7 == 0:
                r.clock.advance(stall_s)
        return plain(*msgs)

    r.bus.i2c_rdwr = preempted
    r.run(3.0)
    for s in (0, 1):
        got = r.sensor(s)
        steps = _steps(got)
        assert (steps % 16 == 0).all() and (steps > 0).all()  # on the grid, never back
        gaps = steps // 16 - 1
        dropped = r.chip(s).fifo_frames_dropped
        assert dropped > 0
        assert int(gaps.sum()) == r.dev.stats["lost"][s] == dropped  # exact, beyond the skip frame's 255 too
        flagged = [i for i, x in enumerate(got) if x.flags & P.FLAG_OVERRUN]
        assert flagged == [i + 1 for i in np.flatnonzero(gaps > 0)]


def test_saturated_accelerometer_is_flagged_from_the_fifo_frames():
    r = Run("i2c://fake?odr=400&accel_range=2", 400)
    r.chip(1).accel_mps2 = (3 * P.G, -3 * P.G, 0.0)  # beyond +-2 g on x and y
    r.run(0.2)
    s0, s1 = r.sensor(0), r.sensor(1)
    assert s1[-1].accel_raw[:2] == (32767, -32768) and s1[-1].flags & P.FLAG_ACCEL_SATURATED
    assert not any(x.flags & P.FLAG_ACCEL_SATURATED for x in s0)


def test_on_the_real_clock_a_reader_thread_drains_the_fifo_while_the_caller_is_busy():
    """i2c://fake in real time: the caller does not read for 0.6 s, more
    than the FIFO holds at 400 Hz (78 frames, 0.2 s): the samples were read
    meanwhile (by the transport's thread), and every one is accounted for."""
    import time

    dev = open_device("i2c://fake?odr=400&reader=thread")
    try:
        dec = P.Decoder()
        dec.feed(dev.read(0.5))
        time.sleep(0.6)  # busy elsewhere
        recs = dec.feed(dev.read(0))
        imu = [r for r in recs if type(r) is P.ImuSample and r.sensor == 0]
        span = ((imu[-1].sensortime - imu[0].sensortime) & 0xFFFFFF) // 64 + 1
        assert len(imu) > 100  # more than one FIFO's worth: read during the pause
        missing = int((_steps(imu) // 64 - 1).sum())  # counted and flagged if any (a starved machine)
        assert len(imu) + missing == span and sum(1 for x in imu if x.flags & P.FLAG_OVERRUN) == int(
            (_steps(imu) > 64).sum())
        assert dev._thread is not None and dev._thread.is_alive()
    finally:
        dev.close()
    assert not dev._thread.is_alive()
