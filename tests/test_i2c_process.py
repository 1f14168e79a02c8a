"""i2c:// read by a process of its own (reader=process, the default; issue 14):
the FIFOs are drained while this process is busy, host commands reach the
chips, failures and a dead reader are reported."""

from __future__ import annotations

import os
import signal
import time

import pytest

from drivers import open_device
from drivers import protocol as P
from drivers.device import DeviceError, DeviceLost
from drivers.i2c_process import I2cProcessDevice

from .test_i2c_fifo import _steps


def test_the_reader_process_drains_the_fifo_while_the_caller_is_busy_and_answers_commands():
    dev = open_device("i2c://fake?odr=400")
    assert isinstance(dev, I2cProcessDevice)
    try:
        dec = P.Decoder()
        dec.feed(dev.read(0.5))
        time.sleep(0.6)  # busy elsewhere: more than the FIFO holds at 400 Hz (0.2 s)
        data = b""
        for _ in range(20):
            data += dev.read(0.02)
        recs = dec.feed(data)
        imu = [r for r in recs if type(r) is P.ImuSample and r.sensor == 0]
        span = ((imu[-1].sensortime - imu[0].sensortime) & 0xFFFFFF) // 64 + 1
        assert len(imu) > 100  # more than a FIFO's worth: read during the pause
        missing = int((_steps(imu) // 64 - 1).sum())  # counted and flagged if any (a starved machine)
        assert len(imu) + missing == span
        assert sum(1 for x in imu if x.flags & P.FLAG_OVERRUN) == int((_steps(imu) > 64).sum())
        dev.write(P.encode_request_info())
        deadline = time.monotonic() + 2.0
        info = []
        while not info and time.monotonic() < deadline:
            info = [r for r in dec.feed(dev.read(0.05)) if type(r) is P.DeviceInfo]
        assert info and info[0].odr_hz == 400.0
    finally:
        dev.close()
    assert dev._proc.returncode == 0  # the reader ended with the device


def test_an_open_that_fails_in_the_reader_process_says_why():
    if os.path.exists("/dev/i2c-7"):
        pytest.skip("this machine has an I2C bus 7")
    with pytest.raises(DeviceError, match="cannot open I2C bus 7"):
        open_device("i2c://7?odr=200")
    with pytest.raises(DeviceError, match="highest rate that fits"):  # refused before any process starts
        open_device("i2c://fake?odr=1600")


def test_a_reader_process_that_dies_is_a_lost_device():
    dev = open_device("i2c://fake?odr=200")
    try:
        dev.read(0.2)
        os.kill(dev.pid, signal.SIGKILL)
        with pytest.raises(DeviceLost, match="exited"):
            for _ in range(100):
                dev.read(0.05)
    finally:
        dev.close()
