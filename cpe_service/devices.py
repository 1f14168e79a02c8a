"""Opening a device by URL, simulator included.

:func:`open_device` resolves ``sim:SCENARIO[?seed=N&loop=1&speed=1...]``
(the simulated probe, :class:`sim.device.SimDevice`, imported only then) and
hands every other URL to :func:`drivers.open_device` (serial ports and
pyserial URLs, ``file:`` captures, ``i2c://``).  The simulator sits above the
drivers, so the drivers never import it; this module is where the daemon
wires them together.
"""

from __future__ import annotations

from typing import Any

from drivers.device import Device

__all__ = ["open_device", "SIM_PREFIX"]

SIM_PREFIX = "sim:"


def open_device(url: str, **options: Any) -> Device:
    """Open ``url``: ``sim:`` via the simulator, everything else via the drivers.

    Raises:
        DeviceError: unknown form, bad option, or a device that cannot be opened.
    """
    if isinstance(url, str) and url.strip().startswith(SIM_PREFIX):
        from sim.device import SimDevice

        return SimDevice(url.strip(), **options)
    from drivers import open_device as open_driver

    return open_driver(url, **options)
