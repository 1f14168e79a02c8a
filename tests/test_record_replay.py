"""``cpe record`` and ``cpe replay`` end to end, as subprocesses on ptys:
a capture recorded from a pty replays byte for byte."""

from __future__ import annotations

import json
import os
import select
import subprocess
import sys
import time
import tty
from pathlib import Path

import pytest
import serial

from .shared_vectors import SAMPLE as _SAMPLE_DIR

SAMPLE = _SAMPLE_DIR / "capture.bin"

CPE = [sys.executable, "-m", "cpe_service"]


def _kill(proc: subprocess.Popen) -> None:
    if proc.poll() is None:
        proc.kill()  # by PID
    proc.wait(5)


def _wait_reader(master: int, limit_s: float = 10.0) -> None:
    """Until some process has the pty slave open (POLLHUP clears)."""
    poll = select.poll()
    poll.register(master, select.POLLHUP)
    end = time.monotonic() + limit_s
    while time.monotonic() < end:
        if not any(ev & select.POLLHUP for _, ev in poll.poll(0)):
            return
        time.sleep(0.02)
    raise AssertionError("no reader opened the pty")


def _record_from_pty(data: bytes, out: Path, duration_s: float) -> subprocess.CompletedProcess:
    master, slave = os.openpty()
    tty.setraw(slave)
    path = os.ttyname(slave)
    os.close(slave)
    proc = subprocess.Popen(CPE + ["record", "--device", path, "-o", str(out), "--duration", str(duration_s)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    try:
        _wait_reader(master)
        time.sleep(0.3)  # pyserial flushes its input buffer right after opening
        for i in range(0, len(data), 4096):
            view = memoryview(data)[i : i + 4096]
            while view:
                select.select([], [master], [], 1.0)
                view = view[os.write(master, view) :]
        stdout, stderr = proc.communicate(timeout=duration_s + 20)
        return subprocess.CompletedProcess(proc.args, proc.returncode, stdout, stderr)
    finally:
        _kill(proc)
        os.close(master)


def _replay_and_read(capture: Path, *flags: str, limit_s: float = 20.0) -> tuple[bytes, float, str]:
    proc = subprocess.Popen(CPE + ["replay", str(capture), "--linger", "0.5", *flags],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        first = proc.stdout.readline()
        path = first.split()[-1]
        size = capture.stat().st_size
        got = bytearray()
        with serial.Serial(path, timeout=0.2) as port:
            t0 = time.monotonic()
            while len(got) < size and time.monotonic() - t0 < limit_s:
                got += port.read(65536)
            elapsed = time.monotonic() - t0
        assert proc.wait(10) == 0
        return bytes(got), elapsed, first
    finally:
        _kill(proc)


@pytest.mark.slow
def test_record_from_pty_then_replay_is_byte_for_byte(tmp_path):
    data = SAMPLE.read_bytes()
    out = tmp_path / "rec.bin"
    done = _record_from_pty(data, out, duration_s=2.5)
    assert done.returncode == 0, done.stderr
    assert out.read_bytes() == data
    meta = json.loads((tmp_path / "rec.bin.json").read_text())
    assert meta["bytes"] == len(data) and meta["device"].startswith("/dev/") and meta["end_utc"]
    got, _, first = _replay_and_read(out, "--speed", "max")
    assert first.startswith("cpe replay: serving") and first.split()[-1].startswith("/dev/")
    assert got == data


@pytest.mark.slow
def test_replay_is_paced_by_device_time(tmp_path):
    data = SAMPLE.read_bytes()  # 15 s of device time
    got, elapsed, _ = _replay_and_read(SAMPLE, "--speed", "10")
    assert got == data
    assert 1.3 < elapsed < 4.0  # 1.5 s at 10x


def test_replay_and_record_usage_errors(tmp_path):
    bad = subprocess.run(CPE + ["replay", str(SAMPLE), "--speed", "fast"], capture_output=True, text=True, timeout=30)
    assert bad.returncode == 2 and "--speed" in bad.stderr
    missing = subprocess.run(CPE + ["replay", str(tmp_path / "none.bin")], capture_output=True, text=True, timeout=30)
    assert missing.returncode == 1 and "cannot open capture" in missing.stderr
    rec = subprocess.run(CPE + ["record", "--device", "bogus", "-o", str(tmp_path / "x.bin")],
                         capture_output=True, text=True, timeout=30)
    assert rec.returncode == 2 and "unknown device" in rec.stderr


def test_record_a_file_device_until_its_end(tmp_path):
    out = tmp_path / "copy.bin"
    done = subprocess.run(CPE + ["record", "--device", f"file:{SAMPLE}", "-o", str(out)],
                          capture_output=True, text=True, timeout=60)
    assert done.returncode == 0, done.stderr
    assert out.read_bytes() == SAMPLE.read_bytes() and "end of input" in done.stderr


@pytest.mark.slow
def test_reader_survives_replay_restart_at_the_same_link(tmp_path):
    """Unplug/re-plug as a user would see it: the pty behind a --link path
    goes away (replay ends) and comes back (a new replay); the reconnecting
    reader reports the outage once and reads the new stream."""
    from drivers.reconnect import ReconnectingReader

    capture = tmp_path / "short.bin"
    data = SAMPLE.read_bytes()[:20_000]
    capture.write_bytes(data)
    link = str(tmp_path / "ttyCPE")
    states = []
    procs = []
    reader = None
    try:
        for round_ in range(2):
            proc = subprocess.Popen(CPE + ["replay", str(capture), "--speed", "max", "--link", link, "--linger", "0.3"],
                                    stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
            procs.append(proc)
            proc.stdout.readline()
            if reader is None:
                reader = ReconnectingReader.for_serial(link, on_state=lambda s, d: states.append(s),
                                                       list_ports=lambda: [], backoff_initial_s=0.05, backoff_max_s=0.2)
            got = b""
            end = time.monotonic() + 15
            while len(got) < len(data) and time.monotonic() < end:
                got += reader.read(0.1)
            assert got == data, f"round {round_}"
            assert proc.wait(10) == 0
            end = time.monotonic() + 5
            while reader.connected and time.monotonic() < end:
                reader.read(0.1)
        assert states == ["device_lost", "device_back", "device_lost"]
    finally:
        if reader is not None:
            reader.close()
        for proc in procs:
            _kill(proc)
