"""``cpe record``: write a device's raw byte stream to a file, unchanged.

The capture is flushed and fsync'd at least every second (a power cut loses at
most one second) and described by a sidecar ``FILE.json`` (UTC start and end,
device, host, CPE version, bytes).  A serial device that vanishes is waited
for and the recording goes on when it comes back (``--no-reconnect`` ends the
recording instead).  Stops after ``--duration`` seconds, at the end of a
finite source (``file:``), on Ctrl-C or SIGTERM.
"""

from __future__ import annotations

import argparse
import signal
import sys
import time

from .args import add_device

COMMAND = "record"
HELP = "record a device's raw byte stream to a file (plus a JSON sidecar)"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_device(parser, required=True)
    parser.add_argument("-o", "--output", required=True, metavar="FILE", help="capture file to write (FILE.json beside it)")
    parser.add_argument("--duration", type=float, metavar="S", help="stop after S seconds (default: until stopped)")
    parser.add_argument("--no-reconnect", action="store_true", help="end the recording when a serial device vanishes")


def _open(url: str, reconnect: bool):
    from cpe_service.errors import ConfigurationError, DeviceError
    from drivers import open_device
    from drivers.device import url_kind

    try:
        kind = url_kind(url)
    except DeviceError as exc:  # a malformed --device is a usage error (exit 2)
        raise ConfigurationError(f"--device: {exc}") from exc
    if kind == "sim":
        try:
            from cpe_service.devices import open_device as open_any
        except ImportError as exc:
            raise DeviceError(f"{url}: the simulator's devices are not available (cpe_service.devices)") from exc
        return open_any(url)
    if kind == "serial" and reconnect:
        from drivers.reconnect import ReconnectingReader

        return ReconnectingReader.for_serial(url)  # logs once per outage
    return open_device(url)


class _Stop(Exception):
    pass


def _raise_stop(signum, frame):
    raise _Stop()


def run(args: argparse.Namespace) -> int:
    from cpe_service import __version__
    from cpe_service.errors import ConfigurationError
    from drivers.capture import CaptureWriter
    from drivers.device import DeviceLost

    if args.duration is not None and not args.duration > 0:
        raise ConfigurationError(f"--duration must be > 0 seconds, got {args.duration}")
    device = _open(args.device, reconnect=not args.no_reconnect)
    previous = signal.signal(signal.SIGTERM, _raise_stop)
    status = 0
    reason = "stopped"
    start = time.monotonic()
    try:
        with device, CaptureWriter(args.output, args.device, __version__) as writer:
            try:
                while True:
                    left = None if args.duration is None else args.duration - (time.monotonic() - start)
                    if left is not None and left <= 0:
                        reason = "duration reached"
                        break
                    writer.write(device.read(min(0.2, left) if left is not None else 0.2))
                    if device.eof:
                        reason = "end of input"
                        break
            except DeviceLost as exc:
                reason = f"device lost ({exc})"
                status = 1
            except (_Stop, KeyboardInterrupt):
                reason = "stopped"
    finally:
        signal.signal(signal.SIGTERM, previous)
    print(
        f"cpe record: {reason}: {writer.bytes} bytes in {time.monotonic() - start:.1f} s -> {args.output}",
        file=sys.stderr,
    )
    return status
