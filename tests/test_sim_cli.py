"""``cpe sim`` as a new user runs it, the virtual serial port, and the
``sim:`` device of :func:`cpe_service.devices.open_device`."""

from __future__ import annotations

import json
import os
import select
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

import sim
from cpe_service.cli import main
from cpe_service.config import load_config
from cpe_service.devices import open_device
from drivers.protocol import Decoder, DeviceInfo, ImuSample, encode_request_info


def test_cpe_sim_writes_capture_truth_and_config(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    rc = main(["sim", "static", "-o", "c.bin", "--truth", "t.csv", "--config-out", "c.toml", "--duration", "8",
               "--meta", "m.json"])
    assert rc == 0
    cfg = load_config(tmp_path / "c.toml")
    assert cfg.device_url == "file:" + str(tmp_path / "c.bin")
    capture = (tmp_path / "c.bin").read_bytes()
    ref = sim.simulate("static", seed=0, duration_s=8.0)
    assert capture == ref.capture
    truth = sim.read_truth_csv((tmp_path / "t.csv").read_text())
    assert list(truth) == list(sim.TRUTH_COLUMNS)
    for k in sim.TRUTH_COLUMNS:
        np.testing.assert_allclose(truth[k], ref.truth[k], atol=1e-4)
    meta = json.loads((tmp_path / "m.json").read_text())
    assert meta["meta"]["scenario"] == "static" and len(meta["sensor_errors"]["1"]["accel_matrix"]) == 3
    dec = Decoder()
    dec.feed(capture)
    assert dec.counters["packets_ok"] > 3000 and dec.counters["crc_errors"] == 0


def test_cpe_sim_config_in_another_folder_points_at_the_capture(tmp_path):
    (tmp_path / "cfg").mkdir()
    rc = main(["sim", "taps", "--duration", "3", "-o", str(tmp_path / "cap.bin"), "--config-out", str(tmp_path / "cfg" / "x.toml"),
               "-p", "od_mm=323.9", "--seed", "4"])
    assert rc == 0
    cfg = load_config(tmp_path / "cfg" / "x.toml")
    assert cfg.device_url == "file:" + str(tmp_path / "cfg" / ".." / "cap.bin")
    assert cfg["pipe"]["od_mm"] == 323.9


def test_cpe_sim_list_and_usage_errors(capsys):
    assert main(["sim", "--list"]) == 0
    out = capsys.readouterr().out
    assert all(name in out for name in sim.SCENARIOS)
    assert main(["sim", "no-such-thing", "-o", os.devnull]) == 2
    assert "unknown scenario" in capsys.readouterr().err
    assert main(["sim", "static"]) == 2  # nothing to write
    assert main(["sim", "static", "-p", "bogus=1", "-o", os.devnull]) == 2


def test_cpe_sim_pty_serves_decodable_bytes():
    proc = subprocess.Popen([sys.executable, "-m", "cpe_service", "sim", "axial-tracks", "--pty"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        ready, _, _ = select.select([proc.stdout], [], [], 20.0)
        assert ready, "cpe sim --pty printed nothing"
        line = proc.stdout.readline()
        path = line.split()[-1]
        assert path.startswith("/dev/")
        fd = os.open(path, os.O_RDWR | os.O_NOCTTY)
        try:
            os.write(fd, encode_request_info())
            dec = Decoder()
            recs = []
            deadline = time.monotonic() + 2.5
            while time.monotonic() < deadline:
                r, _, _ = select.select([fd], [], [], 0.2)
                if r:
                    recs += dec.feed(os.read(fd, 65536))
        finally:
            os.close(fd)
    finally:
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(timeout=5)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(timeout=5)
    imu = [r for r in recs if isinstance(r, ImuSample)]
    assert len(imu) > 300  # ~2 s of 2 x 200 Hz, paced in real time
    assert any(isinstance(r, DeviceInfo) for r in recs)
    assert dec.counters["crc_errors"] == 0 and dec.counters["bad_length"] == 0
    assert {r.sensor for r in imu} == {0, 1}


def test_open_device_sim_real_time_and_finite():
    dev = open_device("sim:static?seed=3&loop=0&duration=2&speed=max")
    data = b""
    while not dev.eof:
        data += dev.read(0.1)
    dev.close()
    assert data == sim.simulate("static", seed=3, duration_s=2.0).capture
    with open_device("sim:axial-tracks") as live:  # the daemon's default: real time, endless
        assert not live.eof and live.loop
        t = time.monotonic()
        got = b""
        while time.monotonic() - t < 0.6:
            got += live.read(0.1)
        live.write(encode_request_info())
    dec = Decoder()
    recs = dec.feed(got)
    n = sum(isinstance(r, ImuSample) for r in recs)
    assert 150 < n < 330  # about 0.6 s x 400 samples/s, not the whole scenario at once


def test_open_device_delegates_other_urls(tmp_path):
    res = sim.simulate("taps", duration_s=1.0)
    path = tmp_path / "c.bin"
    path.write_bytes(res.capture)
    with open_device(f"file:{path}") as dev:
        data = b""
        while not dev.eof:
            data += dev.read(0.1)
    assert data == res.capture
    from cpe_service.errors import DeviceError

    with pytest.raises(DeviceError, match="unknown scenario"):
        open_device("sim:nope")
    with pytest.raises(DeviceError):
        open_device("sim:static?speed=-1")
