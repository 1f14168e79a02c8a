"""drivers.reconnect: a pty device that is unplugged (closed) and re-plugged
(recreated at the same path, or found by USB serial number)."""

from __future__ import annotations

import logging
import os
import time
import tty

import pytest
from serial.tools.list_ports_common import ListPortInfo

from cpe_service.errors import DeviceError
from drivers.file_capture import FileDevice
from drivers.protocol import Decoder, encode_status
from drivers.reconnect import STATE_BACK, STATE_LOST, ReconnectingReader


class PtyDevice:
    """A pty pair standing in for a USB serial device; ``path`` is a symlink
    we control, so the "same path" can disappear and reappear."""

    def __init__(self, link: str) -> None:
        self.link = link
        self.master = self.slave = -1
        self.plug()

    def plug(self) -> None:
        self.master, self.slave = os.openpty()
        tty.setraw(self.slave)
        if os.path.lexists(self.link):
            os.unlink(self.link)
        os.symlink(os.ttyname(self.slave), self.link)

    def unplug(self) -> None:
        os.unlink(self.link)
        os.close(self.slave)
        os.close(self.master)
        self.master = self.slave = -1

    def send(self, data: bytes) -> None:
        os.write(self.master, data)

    def close(self) -> None:
        if self.master >= 0:
            self.unplug()


def _wait_connected(reader, limit_s: float = 5.0) -> None:
    """Read until the reader has reopened the port (pyserial flushes the
    input buffer on open, as with real hardware: send only after that)."""
    end = time.monotonic() + limit_s
    while not reader.connected and time.monotonic() < end:
        assert reader.read(0.02) == b""
    assert reader.connected


def _read_until(reader, n: int, limit_s: float = 5.0) -> bytes:
    out = b""
    end = time.monotonic() + limit_s
    while len(out) < n and time.monotonic() < end:
        out += reader.read(0.05)
    return out


@pytest.fixture
def pty_device(tmp_path):
    dev = PtyDevice(str(tmp_path / "ttyCPE0"))
    yield dev
    dev.close()


def test_unplug_and_replug_at_same_path_recovers(pty_device, caplog):
    states = []
    reader = ReconnectingReader.for_serial(
        pty_device.link, on_state=lambda s, d: states.append(s), backoff_initial_s=0.02, backoff_max_s=0.1,
        list_ports=lambda: [],
    )
    first = encode_status(1, 100, 0)
    pty_device.send(first)
    assert _read_until(reader, len(first)) == first
    with caplog.at_level(logging.DEBUG, logger="drivers.reconnect"):
        pty_device.unplug()
        t_end = time.monotonic() + 0.8  # many retries while unplugged
        while time.monotonic() < t_end:
            assert reader.read(0.05) == b""  # never raises
        assert not reader.connected and states == [STATE_LOST]
        assert reader.retries >= 3
        reader.write(b"dropped while lost")
        pty_device.plug()
        _wait_connected(reader)
        second = encode_status(2, 200, 1)
        pty_device.send(second)
        assert _read_until(reader, len(second)) == second
    assert states == [STATE_LOST, STATE_BACK] and reader.outages == 1 and reader.writes_dropped == 1
    warnings = [r for r in caplog.records if r.levelno >= logging.WARNING]
    assert len(warnings) == 2  # once per outage: lost, back -- not per retry
    assert "device lost" in warnings[0].getMessage() and "device back" in warnings[1].getMessage()
    # two outages, counted
    pty_device.unplug()
    assert reader.read(0.2) == b""
    pty_device.plug()
    _wait_connected(reader)
    third = encode_status(3, 300, 0)
    pty_device.send(third)
    assert _read_until(reader, len(third)) == third
    assert states == [STATE_LOST, STATE_BACK] * 2 and reader.outages == 2
    reader.close()


def test_replugged_at_another_path_found_by_usb_serial_number(tmp_path):
    a = PtyDevice(str(tmp_path / "ttyACM0"))
    b = None
    try:
        def ports():
            out = []
            for dev in (a, b):
                if dev is not None and os.path.lexists(dev.link):
                    info = ListPortInfo(dev.link)
                    info.serial_number = "CPE-0042"
                    out.append(info)
            return out

        states = []
        reader = ReconnectingReader.for_serial(
            a.link, on_state=lambda s, d: states.append((s, d)), list_ports=ports,
            backoff_initial_s=0.02, backoff_max_s=0.05,
        )
        assert reader.usb_serial_number == "CPE-0042"
        a.unplug()
        assert reader.read(0.2) == b""
        b = PtyDevice(str(tmp_path / "ttyACM1"))  # re-enumerated at another path
        _wait_connected(reader)
        msg = encode_status(9, 9, 0)
        b.send(msg)
        assert _read_until(reader, len(msg)) == msg
        assert states[-1] == (STATE_BACK, b.link) and reader.current_url == b.link
        reader.close()
    finally:
        a.close()
        if b is not None:
            b.close()


def test_start_lost_and_keep_trying(tmp_path):
    link = str(tmp_path / "later")
    states = []
    reader = ReconnectingReader.for_serial(
        link, on_state=lambda s, d: states.append(s), connect_now=False, list_ports=lambda: [],
        backoff_initial_s=0.02, backoff_max_s=0.05,
    )
    assert reader.read(0.1) == b"" and states == [STATE_LOST]
    dev = PtyDevice(link)
    try:
        _wait_connected(reader)
        dev.send(b"\x00hello")
        assert _read_until(reader, 6) == b"\x00hello" and states == [STATE_LOST, STATE_BACK]
    finally:
        reader.close()
        dev.close()


def test_generic_opener_backoff_is_exponential_and_capped(tmp_path):
    capture = tmp_path / "c.bin"
    capture.write_bytes(encode_status(1, 1, 0))
    attempts = []

    def opener(url):
        attempts.append(time.monotonic())
        if len(attempts) < 6:
            raise DeviceError("not there yet")
        return FileDevice(url)

    reader = ReconnectingReader(
        f"file:{capture}", opener, connect_now=False, backoff_initial_s=0.01, backoff_max_s=0.08
    )
    data = _read_until(reader, 10, limit_s=3)
    assert Decoder().feed(data)[0].seq == 1
    gaps = [b - a for a, b in zip(attempts, attempts[1:])]
    assert gaps[0] >= 0.015 and gaps[-1] >= 0.07 and max(gaps) < 0.3
    with pytest.raises(DeviceError, match="backoff"):
        ReconnectingReader("x", opener, backoff_initial_s=1.0, backoff_max_s=0.5)
