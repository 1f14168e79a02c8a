"""The device seam: a byte source/sink speaking the CPE protocol.

Like python-can's ``BusABC``: :class:`Device` holds the public API
(``read(timeout) -> bytes``, ``write``, ``close``, ``eof``, context manager)
and a transport implements ``_read_internal(timeout)`` (and, if it can send,
``_write_internal(data)``).

Device URLs (:func:`open_device`)
---------------------------------
- a serial port path or any pyserial URL: ``/dev/ttyACM0``, ``COM3``,
  ``loop://``, ``socket://HOST:PORT``, ``rfc2217://...``, ``spy://...``
  (:mod:`drivers.serial_port`);
- ``file:PATH[?speed=S&loop=1]``: a raw capture (:mod:`drivers.file_capture`);
- ``i2c://BUS[?addr=0x68,0x69&odr=200&khz=400&...]`` or ``i2c://fake``: BMX160s
  read directly over I2C through their FIFOs, re-encoded as protocol packets
  (:mod:`drivers.i2c`, which documents the whole grammar and the bus budget).

:func:`check_url` checks a URL without opening it (its grammar; for
``i2c://``, that the configuration fits the bus).

``sim:SCENARIO`` is not a driver URL: ``cpe_service.devices.open_device``
resolves it (the simulator sits above the drivers).  Each transport module is
imported only when its URL is chosen, and imports its optional dependency
(pyserial, smbus2) only then.
"""

from __future__ import annotations

import importlib
import os
from typing import Any

from cpe_service.errors import DeviceError

__all__ = ["Device", "DeviceLost", "open_device", "check_url", "url_kind", "ACCEPTED_FORMS"]

ACCEPTED_FORMS = (
    "a serial port path (/dev/ttyACM0, COM3) or pyserial URL (loop://, socket://HOST:PORT), "
    "file:PATH[?speed=1|10|max&loop=1], i2c://BUS[?addr=0x68,0x69&odr=200&khz=400] or i2c://fake, "
    "sim:SCENARIO (via cpe_service)"
)

_SERIAL_URL_SCHEMES = ("loop", "socket", "rfc2217", "spy", "alt", "hwgrep", "cp2110")


class DeviceLost(DeviceError):
    """The device vanished (USB unplug, pty closed, connection reset)."""


class Device:
    """A CPE protocol byte stream.

    ``read(timeout)`` returns the bytes available, waiting at most
    ``timeout`` seconds (``None``: until some arrive or the stream ends) and
    returns ``b""`` on timeout or at the end of a finite stream (then ``eof``
    is True).  Transports raise :class:`DeviceError` (:class:`DeviceLost` when
    the device vanished).
    """

    def __init__(self, url: str) -> None:
        self.url = url
        self._closed = False

    # -- transport seam ---------------------------------------------------
    def _read_internal(self, timeout: float | None) -> bytes:  # pragma: no cover - abstract
        raise NotImplementedError

    def _write_internal(self, data: bytes) -> None:
        raise DeviceError(f"{self.url}: this device does not accept writes")

    def _close_internal(self) -> None:
        """Release the transport's resources (called once)."""

    # -- public API --------------------------------------------------------
    @property
    def eof(self) -> bool:
        """True once a finite stream (a file capture without loop) has ended."""
        return False

    @property
    def closed(self) -> bool:
        return self._closed

    def read(self, timeout: float | None = None) -> bytes:
        """Bytes available within ``timeout`` seconds; ``b""`` on timeout/eof."""
        if self._closed:
            raise DeviceError(f"{self.url}: read on a closed device")
        if timeout is not None and timeout < 0:
            timeout = 0.0
        return self._read_internal(timeout)

    def write(self, data: bytes) -> None:
        """Send bytes (host commands, e.g. :func:`drivers.protocol.encode_request_info`)."""
        if self._closed:
            raise DeviceError(f"{self.url}: write on a closed device")
        self._write_internal(bytes(data))

    def close(self) -> None:
        if not self._closed:
            self._closed = True
            self._close_internal()

    def __enter__(self):
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()

    def __repr__(self) -> str:
        return f"{type(self).__name__}({self.url!r})"


def _is_serial(url: str) -> bool:
    scheme, sep, _ = url.partition("://")
    if sep:
        return scheme.lower() in _SERIAL_URL_SCHEMES
    if url.upper().startswith("COM") and url[3:].isdigit():
        return True
    return url.startswith("/") or url.startswith("./") or os.path.exists(url)


def url_kind(url: str) -> str:
    """The transport a URL selects: ``"serial"``, ``"file"``, ``"i2c"``,
    ``"sim"``; raises :class:`DeviceError` for an unknown form."""
    if not isinstance(url, str) or not url.strip():
        raise DeviceError(f"empty device URL; expected {ACCEPTED_FORMS}")
    url = url.strip()
    if url.startswith("sim:"):
        return "sim"
    if url.startswith("file:"):
        return "file"
    if url.startswith("i2c:"):
        return "i2c"
    if _is_serial(url):
        return "serial"
    raise DeviceError(f"unknown device {url!r}; expected {ACCEPTED_FORMS}")


_TRANSPORTS = {
    "serial": ("drivers.serial_port", "SerialDevice"),
    "file": ("drivers.file_capture", "FileDevice"),
    "i2c": ("drivers.i2c", "open_i2c"),
}


def check_url(url: str) -> None:
    """Raise :class:`DeviceError` if ``url`` cannot work, without opening it:
    an unknown form, or (``i2c://``) bad options or a configuration the bus
    cannot carry (the message names the highest rate that fits)."""
    if url_kind(url) == "i2c":
        from .i2c import check_i2c_url

        check_i2c_url(url.strip())


def open_device(url: str, **options: Any) -> Device:
    """Open the device named by ``url`` (grammar in the module docstring).

    ``options`` go to the transport (e.g. ``baudrate`` for serial, ``speed``
    and ``loop`` for files, ``bus`` (an SMBus-like object) for I2C).  Raises
    :class:`DeviceError` for an unknown form or a device that cannot be opened.
    """
    kind = url_kind(url)
    if kind == "sim":
        raise DeviceError(
            f"{url}: sim: devices are opened by cpe_service.devices.open_device, not by drivers.open_device"
        )
    module, cls = _TRANSPORTS[kind]
    return getattr(importlib.import_module(module), cls)(url.strip(), **options)
