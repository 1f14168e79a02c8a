"""Serial transport (pyserial): the probe's USB CDC-ACM port, a UART, a pty,
or any pyserial URL.

URL grammar
-----------
- a port path: ``/dev/ttyACM0``, ``/dev/serial/by-id/usb-...``, ``/dev/pts/3``
  (a pty, e.g. from ``cpe replay``), ``COM3``;
- any URL of :func:`serial.serial_for_url`: ``loop://`` (what is written is
  read back), ``socket://HOST:PORT`` (raw TCP), ``rfc2217://HOST:PORT``,
  ``spy://PORT``, ``hwgrep://REGEXP``.

Options: ``baudrate`` (default 921600; ignored by CDC-ACM and ptys).
pyserial is imported when this transport is chosen.  A vanished port
(``SerialException``/``OSError`` on read or write, e.g. USB unplug or the pty
master closed) raises :class:`drivers.device.DeviceLost`; wrap the device in
:class:`drivers.reconnect.ReconnectingReader` to survive it.
"""

from __future__ import annotations

import os
import select
from typing import Any

import serial  # pyserial

from cpe_service.errors import DeviceError

from .device import Device, DeviceLost

DEFAULT_BAUDRATE = 921600
READ_BYTES = 65536  # the most one read takes (a kernel tty buffer holds 4 KiB)


class SerialDevice(Device):
    """A pyserial port as a :class:`~drivers.device.Device`."""

    def __init__(self, url: str, baudrate: int = DEFAULT_BAUDRATE, **options: Any) -> None:
        super().__init__(url)
        try:
            self._port = serial.serial_for_url(url, baudrate=baudrate, timeout=0, **options)
        except (serial.SerialException, OSError, ValueError) as exc:
            raise DeviceError(f"cannot open serial device {url}: {exc}") from exc
        self._timeout: float | None = 0.0
        # A port with a file descriptor (a tty, a pty) is read with select + os.read: a
        # read returns as soon as bytes arrive, and a timeout that changes from read to read
        # costs nothing (pyserial's reconfigures the port, two termios calls, each time).
        self._fd: int | None = None
        if isinstance(self._port, serial.Serial):  # the platform's class, not a URL handler
            try:
                self._fd = self._port.fileno()
            except (AttributeError, NotImplementedError, OSError, serial.SerialException):
                self._fd = None

    @property
    def port(self) -> "serial.SerialBase":
        """The underlying pyserial object."""
        return self._port

    def _set_timeout(self, timeout: float | None) -> None:
        if timeout != self._timeout:  # setting it reconfigures some ports
            self._port.timeout = timeout
            self._timeout = timeout

    def _read_internal(self, timeout: float | None) -> bytes:
        if self._fd is not None:
            return self._read_fd(self._fd, timeout)
        try:
            if timeout == 0:  # poll without reconfiguring the port's timeout (a termios call)
                waiting = self._port.in_waiting
                return self._port.read(waiting) if waiting else b""
            self._set_timeout(timeout)
            first = self._port.read(1)
        except (serial.SerialException, OSError) as exc:
            raise DeviceLost(f"serial device {self.url} lost: {exc}") from exc
        if not first:
            return b""
        try:
            waiting = self._port.in_waiting
            rest = self._port.read(waiting) if waiting else b""
        except (serial.SerialException, OSError):
            # The device went away after the first byte (a socket at EOF reads as
            # "waiting"): keep the byte already read; the next read reports the loss.
            return first
        return first + rest

    def _read_fd(self, fd: int, timeout: float | None) -> bytes:
        """What the descriptor has within ``timeout`` s (None: until bytes come)."""
        try:
            ready, _, _ = select.select([fd], [], [], timeout)
            if not ready:
                return b""
            data = os.read(fd, READ_BYTES)  # the port is non-blocking (timeout 0)
        except BlockingIOError:
            return b""
        except InterruptedError:
            return b""
        except OSError as exc:  # EIO: the pty master closed, the USB device unplugged
            raise DeviceLost(f"serial device {self.url} lost: {exc}") from exc
        if not data:  # readable with nothing to read: the device is gone
            raise DeviceLost(f"serial device {self.url} lost: readable but returned no data")
        return data

    def _write_internal(self, data: bytes) -> None:
        try:
            self._port.write(data)
            self._port.flush()
        except (serial.SerialException, OSError) as exc:
            raise DeviceLost(f"serial device {self.url} lost: {exc}") from exc

    def _close_internal(self) -> None:
        try:
            self._port.close()
        except (serial.SerialException, OSError):
            pass  # closing a vanished port: nothing left to release
