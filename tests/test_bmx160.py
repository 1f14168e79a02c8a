"""drivers.bmx160 against the register-level fake (drivers.fake_bmx160)."""

from __future__ import annotations

import math

import pytest

from cpe_service.errors import DeviceError
from drivers.bmx160 import (
    BMX160, CHIP_ID_BMI160, PMU_NORMAL, PMU_SUSPEND, REG_ACC_CONF, REG_ACC_RANGE, REG_CHIP_ID, REG_GYR_CONF,
    REG_GYR_RANGE, REG_PMU_STATUS, REG_STATUS, accel_odr_code, gyro_odr_code, odr_from_code,
)
from drivers.fake_bmx160 import FakeBMX160, FakeClock, FakeSMBus
from drivers.protocol import ACCEL_RANGE_LSB_PER_G, GYRO_RANGE_LSB_PER_DPS, G


@pytest.fixture
def rig():
    clock = FakeClock(10.0)
    s0 = FakeBMX160(clock, accel_mps2=(0.0, 0.0, G))
    s1 = FakeBMX160(clock, accel_mps2=(G * 0.6, 0.0, -G * 0.8), gyro_rads=(0.1, -0.2, 0.3))
    bus = FakeSMBus({0x68: s0, 0x69: s1}, bus=1)
    return clock, bus, s0, s1


def test_probe_both_addresses_and_clear_errors(rig):
    clock, bus, s0, s1 = rig
    assert BMX160(bus, 0x68, 1).probe() == 0xD8
    assert BMX160(bus, 0x69, 1).probe() == 0xD8
    with pytest.raises(DeviceError, match=r"^no BMX160 at 0x6a on bus 1: no answer"):
        BMX160(bus, 0x6A, 1).probe()
    bus.devices[0x69] = FakeBMX160(clock, chip_id=0x00)
    with pytest.raises(DeviceError, match=r"^no BMX160 at 0x69 on bus 1: CHIP_ID read 0x00"):
        BMX160(bus, 0x69, 1).probe()
    bus.devices[0x69] = FakeBMX160(clock, chip_id=CHIP_ID_BMI160)
    with pytest.raises(DeviceError, match="BMI160"):
        BMX160(bus, 0x69, 1).probe()


def test_soft_reset_restores_defaults_and_start_powers_up(rig):
    clock, bus, s0, _ = rig
    chip = BMX160(bus, 0x68, 1, sleep=clock.sleep)
    chip.write_register(REG_ACC_RANGE, 0x0C)
    chip.soft_reset()
    assert [chip.read_register(r) for r in (REG_ACC_CONF, REG_ACC_RANGE, REG_GYR_CONF, REG_GYR_RANGE)] == [
        0x28, 0x03, 0x28, 0x00]
    assert chip.pmu_status() == (PMU_SUSPEND, PMU_SUSPEND, PMU_SUSPEND)
    assert chip.read_temperature_raw() == -0x8000
    with pytest.raises(DeviceError, match="temperature invalid"):
        chip.read_temperature_c()
    t = clock()
    chip.start(odr_hz=400, accel_range=0x08, gyro_range=1)
    assert clock() - t >= 0.08  # gyro start-up time honoured through PMU_STATUS
    assert chip.pmu_status()[:2] == (PMU_NORMAL, PMU_NORMAL)
    assert chip.read_register(REG_ACC_CONF) == 0x2A and chip.read_register(REG_GYR_CONF) == 0x2A
    assert chip.read_register(REG_CHIP_ID) == 0xD8
    chip.set_power("suspend", "suspend")
    assert chip.pmu_status()[:2] == (PMU_SUSPEND, PMU_SUSPEND)
    with pytest.raises(DeviceError, match="unknown power mode"):
        chip.set_power("turbo", "normal")


def test_pmu_status_register_layout(rig):
    clock, bus, s0, _ = rig
    chip = BMX160(bus, 0x68, 1, sleep=clock.sleep)
    chip.command(0x11)  # accel normal only
    clock.advance(0.01)
    assert chip.read_register(REG_PMU_STATUS) == 0b0001_0000
    chip.command(0x15)
    clock.advance(0.01)
    assert chip.read_register(REG_PMU_STATUS) == 0b0001_0000  # gyro still starting (80 ms)
    clock.advance(0.08)
    assert chip.read_register(REG_PMU_STATUS) == 0b0001_0100


@pytest.mark.parametrize("code", sorted(ACCEL_RANGE_LSB_PER_G))
def test_accel_range_scaling(rig, code):
    clock, bus, _, s1 = rig
    chip = BMX160(bus, 0x69, 1, sleep=clock.sleep)
    chip.start(200, code, 3)
    r = chip.read()
    lsb = ACCEL_RANGE_LSB_PER_G[code]
    assert r.accel_raw == (round(0.6 * lsb), 0, round(-0.8 * lsb))
    assert chip.accel_lsb_per_g == lsb


@pytest.mark.parametrize("code", sorted(GYRO_RANGE_LSB_PER_DPS))
def test_gyro_range_scaling_and_saturation(rig, code):
    clock, bus, _, s1 = rig
    chip = BMX160(bus, 0x69, 1, sleep=clock.sleep)
    chip.start(200, 0x03, code)
    lsb = GYRO_RANGE_LSB_PER_DPS[code]
    want = tuple(max(-32768, min(32767, round(math.degrees(w) * lsb))) for w in (0.1, -0.2, 0.3))
    assert chip.read().gyro_raw == want
    s1.accel_mps2 = (3 * G, -3 * G, 0.0)  # beyond +-2 g
    clock.advance(0.005)
    assert chip.read().accel_raw[:2] == (32767, -32768)


def test_data_ready_bits_and_sensortime(rig):
    clock, bus, s0, _ = rig
    chip = BMX160(bus, 0x68, 1, sleep=clock.sleep)
    chip.start(100, 0x03, 3)
    first = chip.read()
    assert first.accel_ready and first.gyro_ready and first.accel_raw == (0, 0, 16384)
    again = chip.read()
    assert not again.accel_ready and not again.gyro_ready  # cleared by reading the data
    assert chip.data_ready() == (False, False)
    clock.advance(0.0101)  # one 100 Hz period
    assert chip.data_ready() == (True, True)
    assert chip.read_register(REG_STATUS) & 0xC0 == 0xC0
    nxt = chip.read()
    assert nxt.accel_ready
    ticks = (nxt.sensortime - first.sensortime) & 0xFFFFFF
    assert ticks == pytest.approx(0.0101 * 25600, abs=1)  # 39.0625 us per LSB
    t = chip.read_sensortime()
    clock.advance(2**24 / 25600)  # one full SENSORTIME wrap
    assert chip.read_sensortime() == t


def test_temperature_encoding(rig):
    clock, bus, s0, _ = rig
    chip = BMX160(bus, 0x68, 1, sleep=clock.sleep)
    chip.start()
    s0.temp_c = 31.0
    assert chip.read_temperature_raw() == 4096 and chip.read_temperature_c() == 31.0
    s0.temp_c = 22.0
    assert chip.read_temperature_raw() == -512


def test_fast_offset_compensation_removes_bias(rig):
    clock, bus, s0, _ = rig
    s0.accel_bias_mps2 = (0.3, -0.2, 0.4)  # ~30 mg
    s0.gyro_bias_rads = (math.radians(2.0), math.radians(-1.0), 0.0)
    chip = BMX160(bus, 0x68, 1, sleep=clock.sleep)
    chip.start(200, 0x03, 3)
    before = chip.read()
    acc_off, gyr_off = chip.fast_offset_compensation((0, 0, 1))
    assert acc_off[0] == pytest.approx(-0.3 / G, abs=0.004) and gyr_off[0] == pytest.approx(-2.0, abs=0.061)
    clock.advance(0.01)
    after = chip.read()
    lsb = 16384
    assert abs(after.accel_raw[0]) < abs(before.accel_raw[0]) and abs(after.accel_raw[0]) <= 0.004 * lsb
    assert abs(after.accel_raw[2] - lsb) <= 0.004 * lsb
    assert abs(after.gyro_raw[0]) <= 0.061 * 131.2 and abs(before.gyro_raw[0]) > 200
    with pytest.raises(DeviceError, match="FOC targets"):
        chip.fast_offset_compensation((0, 0, 2))


def test_configure_rejects_what_the_chip_cannot_do(rig):
    clock, bus, *_ = rig
    chip = BMX160(bus, 0x68, 1, sleep=clock.sleep)
    with pytest.raises(DeviceError, match="150 Hz is not one of"):
        chip.configure(150)
    with pytest.raises(DeviceError, match="ACC_RANGE code 0x04"):
        chip.configure(200, accel_range=0x04)
    with pytest.raises(DeviceError, match="GYR_RANGE code 7"):
        chip.configure(200, gyro_range=7)
    assert [odr_from_code(accel_odr_code(f)) for f in (12.5, 25, 100, 1600)] == [12.5, 25, 100, 1600]
    assert gyro_odr_code(3200) == 13


def test_io_errors_name_the_sensor(rig):
    clock, bus, *_ = rig
    chip = BMX160(bus, 0x69, 1, sleep=clock.sleep)
    chip.start()
    del bus.devices[0x69]  # unplugged
    with pytest.raises(DeviceError, match=r"BMX160 at 0x69 on bus 1: read of 16 bytes at 0x0c failed"):
        chip.read()


def test_fifo_header_mode_frames_times_and_overflow(rig):
    clock, bus, _, s1 = rig
    chip = BMX160(bus, 0x69, 1, sleep=clock.sleep)
    chip.start(200, 0x05, 3)
    chip.enable_fifo()
    clock.advance(0.1)  # 20 periods at 200 Hz
    got = chip.read_fifo()
    assert len(got.frames) == 20 and got.skipped_frames == 0
    lsb = 8192
    f = got.frames[0]
    assert f.accel_ready and f.gyro_ready
    assert f.accel_raw == (round(0.6 * lsb), 0, round(-0.8 * lsb))
    assert f.gyro_raw == tuple(round(math.degrees(w) * 131.2) for w in (0.1, -0.2, 0.3))
    steps = {(b.sensortime - a.sensortime) & 0xFFFFFF for a, b in zip(got.frames, got.frames[1:])}
    assert steps == {128}  # 5 ms in 39.0625 us ticks
    assert 0 <= got.sensortime - got.frames[-1].sensortime < 128
    assert chip.fifo_length() == 0 and chip.read_fifo().frames == []
    clock.advance(10.0)  # overflow: 1024 bytes hold 78 frames of 13 bytes
    full = chip.read_fifo()
    assert len(full.frames) == 78 and full.skipped_frames == 255  # the skip frame's count saturates
    assert chip.fifo_length() == 0
    chip.enable_fifo(accel=True, gyro=False, sensortime=False)
    clock.advance(0.05)
    acc_only = chip.read_fifo()
    assert len(acc_only.frames) == 10 and acc_only.sensortime is None
    assert all(fr.accel_ready and not fr.gyro_ready and fr.sensortime == -1 for fr in acc_only.frames)


class _TickingClock(FakeClock):
    """Time moves on at every register access: frames arrive while the
    driver reads, so reads end in the middle of frames."""

    def __call__(self) -> float:
        self.t += 0.0007
        return self.t


def test_fifo_frames_cut_by_reads_are_completed_next_time():
    clock = _TickingClock(1.0)
    bus = FakeSMBus({0x68: FakeBMX160(clock)}, bus=1)
    chip = BMX160(bus, 0x68, 1, sleep=clock.sleep)
    chip.start(800, 0x03, 3)
    chip.enable_fifo(sensortime=False)
    t0 = clock.t
    frames = []
    for _ in range(40):
        frames += chip.read_fifo().frames
    periods = (clock.t - t0) * 800
    # every period exactly once (+- the ends); a lost or doubled cut frame per read would be ~40 off
    assert periods - 3 <= len(frames) <= periods + 3
    assert all(f.accel_raw == (0, 0, 16384) and f.gyro_raw == (0, 0, 0) for f in frames)


def test_fifo_needs_header_mode(rig):
    clock, bus, *_ = rig
    chip = BMX160(bus, 0x68, 1, sleep=clock.sleep)
    chip.start(100, 0x03, 3)
    chip.write_register(0x47, 0xC0)  # headerless FIFO
    clock.advance(0.02)
    with pytest.raises(DeviceError, match="not a header-mode frame"):
        chip.read_fifo()
