"""drivers transports: URL dispatch, serial (pty, loop://, socket://), file captures."""

from __future__ import annotations

import os
import socket
import threading
import time
import tty

import pytest

from cpe_service.errors import DeviceError
from drivers import Device, DeviceLost, open_device
from drivers.capture import CaptureWriter, timed_frames
from drivers.file_capture import parse_file_url
from drivers.protocol import Decoder, encode_imu, encode_status

from .shared_vectors import SAMPLE as _SAMPLE_DIR

SAMPLE = _SAMPLE_DIR / "capture.bin"


def _stream(n: int, period_us: int = 10_000, t0: int = 0) -> bytes:
    return b"".join(encode_imu(i, t0 + i * period_us, i % 2, 3, (i, -i, 8192), (0, 1, 2)) for i in range(n))


def _read_all(dev: Device, limit_s: float = 10.0) -> bytes:
    out = bytearray()
    end = time.monotonic() + limit_s
    while not dev.eof and time.monotonic() < end:
        out += dev.read(0.05)
    return bytes(out)


@pytest.mark.parametrize(
    "url, match",
    [
        ("", "empty device URL"),
        ("bogus", "unknown device 'bogus'.*file:PATH.*i2c://BUS"),
        ("ftp://x", "unknown device"),
        ("sim:basic", "cpe_service.devices.open_device"),
        ("file:", "missing PATH"),
        ("file:x.bin?speed=fast", "speed must be a number > 0 or 'max'"),
        ("file:x.bin?loop=maybe", "loop must be 0 or 1"),
        ("file:x.bin?color=red", "unknown option"),
        ("file:/nonexistent/capture.bin", "cannot open capture"),
        ("/dev/does-not-exist-cpe", "cannot open serial device"),
    ],
)
def test_open_device_errors_name_what_to_fix(url, match):
    with pytest.raises(DeviceError, match=match):
        open_device(url)


def test_file_url_grammar():
    assert parse_file_url("file:a/b.bin") == ("a/b.bin", None, False)
    assert parse_file_url("file:///abs/c.bin?speed=10&loop=1") == ("/abs/c.bin", 10.0, True)
    assert parse_file_url("file:c.bin?speed=max&loop=0") == ("c.bin", None, False)


def test_file_device_fast_reads_exact_bytes_then_eof():
    with open_device(f"file:{SAMPLE}") as dev:
        data = _read_all(dev)
        assert dev.eof and dev.read(0) == b""
    assert data == SAMPLE.read_bytes()
    with pytest.raises(DeviceError, match="closed"):
        dev.read(0)


def test_file_device_paced_by_device_time(tmp_path):
    path = tmp_path / "paced.bin"
    path.write_bytes(b"\x11garbage\x00" + _stream(41))  # 0.4 s of device time
    dev = open_device(f"file:{path}?speed=2")
    t0 = time.monotonic()
    data = _read_all(dev)
    elapsed = time.monotonic() - t0
    assert data == path.read_bytes()
    assert 0.17 <= elapsed < 1.5  # 0.4 s at 2x = 0.2 s (loose upper bound: shared CI cores)
    # the first read returns at once: the first frame is due immediately
    dev = open_device(f"file:{path}", speed=1)
    assert dev.read(0.0).startswith(b"\x11garbage\x00")


def test_file_device_loop_restarts(tmp_path):
    path = tmp_path / "loop.bin"
    one = _stream(5)
    path.write_bytes(one)
    dev = open_device(f"file:{path}?loop=1")
    got = b""
    while len(got) < 3 * len(one):
        got += dev.read(0)
    assert got[: 3 * len(one)] == one * 3 and not dev.eof
    dev.write(b"ignored")  # a capture accepts and discards host commands
    dev.close()


def test_timed_frames_concatenate_to_source_with_times(tmp_path):
    path = tmp_path / "t.bin"
    data = b"junk\x00" + _stream(4, t0=2**32 - 15_000) + b"tail"
    path.write_bytes(data)
    with open(path, "rb") as f:
        items = list(timed_frames(f, block_size=7))
    assert b"".join(fr for _, fr in items) == data
    assert [t for t, _ in items] == [None, 2**32 - 15_000, 2**32 - 5_000, 2**32 + 5_000, 2**32 + 15_000, None]


def test_capture_writer_sidecar_and_fsync(tmp_path):
    import json

    path = tmp_path / "cap.bin"
    with CaptureWriter(str(path), "loop://", "0.1.0", sync_interval_s=0.0) as w:
        assert json.loads((tmp_path / "cap.bin.json").read_text())["end_utc"] is None
        w.write(b"abc")
        assert path.read_bytes() == b"abc"  # synced (interval 0)
        w.write(b"\x00def")
    meta = json.loads((tmp_path / "cap.bin.json").read_text())
    assert meta["bytes"] == 7 and meta["device"] == "loop://" and meta["end_utc"] >= meta["start_utc"]
    assert meta["start_utc"].endswith("Z") and meta["host"] and meta["cpe_version"] == "0.1.0"


def test_loop_url_round_trips_commands():
    with open_device("loop://") as dev:
        dev.write(encode_status(1, 2, 3))
        data = b""
        end = time.monotonic() + 2
        while len(data) < len(encode_status(1, 2, 3)) and time.monotonic() < end:
            data += dev.read(0.1)
        assert Decoder().feed(data)[0].error_bits == 3


def test_socket_url_reads_a_tcp_stream():
    payload = _stream(200)
    server = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    server.bind(("127.0.0.1", 0))
    server.listen(1)
    port = server.getsockname()[1]

    def serve():
        conn, _ = server.accept()
        with conn:
            # pyserial's socket:// empties its input when it opens (reset_input_buffer):
            # a bridge that sent before the open completed would lose those bytes, as
            # a real one does.  Start once the client is open.
            time.sleep(0.5)
            for i in range(0, len(payload), 1000):
                conn.sendall(payload[i : i + 1000])
            time.sleep(0.3)

    th = threading.Thread(target=serve, daemon=True)
    th.start()
    try:
        with open_device(f"socket://127.0.0.1:{port}") as dev:
            got = b""
            end = time.monotonic() + 5
            while len(got) < len(payload) and time.monotonic() < end:
                got += dev.read(0.2)
        assert got == payload
    finally:
        th.join(3)
        server.close()


def test_serial_pty_reads_bytes_exactly_and_reports_loss():
    master, slave = os.openpty()
    tty.setraw(slave)
    path = os.ttyname(slave)
    data = bytes(range(256)) * 8 + _stream(50)
    try:
        dev = open_device(path)
        os.write(master, data)
        got = b""
        end = time.monotonic() + 5
        while len(got) < len(data) and time.monotonic() < end:
            got += dev.read(0.2)
        assert got == data
        assert dev.read(0.05) == b""  # timeout
        os.close(slave)
        os.close(master)
        master = slave = -1
        with pytest.raises(DeviceLost, match="lost"):
            dev.read(0.5)
        dev.close()
    finally:
        for fd in (master, slave):
            if fd >= 0:
                os.close(fd)
