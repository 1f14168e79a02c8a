"""``cpe replay``: serve a raw capture on a new pty, paced by the capture's
device time, so the daemon reads it exactly as it reads the probe (gpsd's
gpsfake is the model).

The first line on stdout ends with the pty's path (``cpe replay: serving
FILE at 1x on /dev/pts/4``); point ``--device`` (or ``device.url``) at it.
Serving starts when a reader opens the pty.  At the end of the capture (no
``--loop``) it waits until the reader has read everything, keeps the pty open
``--linger`` seconds, and exits.
"""

from __future__ import annotations

import argparse
import signal
import sys

COMMAND = "replay"
HELP = "serve a raw capture on a pty (paced by device time), like gpsfake"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("capture", metavar="FILE", help="raw capture (from cpe record)")
    parser.add_argument("--speed", default="1", metavar="1|10|max", help="factor of real time, or max (default 1)")
    parser.add_argument("--loop", action="store_true", help="start again at the end of the capture")
    parser.add_argument("--link", metavar="PATH", help="also make PATH a symlink to the pty (removed at exit)")
    parser.add_argument("--linger", type=float, default=1.0, metavar="S",
                        help="keep the pty open S seconds after the end (default 1)")


class _Stop(Exception):
    pass


def _raise_stop(signum, frame):
    raise _Stop()


def run(args: argparse.Namespace) -> int:
    import time

    from cpe_service.errors import ConfigurationError
    from drivers.capture import parse_speed
    from drivers.file_capture import FileDevice
    from drivers.pty_server import PtyServer

    try:
        speed = parse_speed(args.speed)
    except ValueError as exc:
        raise ConfigurationError(f"--speed: {exc}") from exc
    if args.linger < 0:
        raise ConfigurationError(f"--linger must be >= 0 seconds, got {args.linger}")
    source = FileDevice(f"file:{args.capture}", speed="max" if speed is None else speed, loop=args.loop)
    previous = signal.signal(signal.SIGTERM, _raise_stop)
    try:
        with source, PtyServer(link=args.link) as server:
            label = "max speed" if speed is None else f"{speed:g}x"
            print(f"cpe replay: serving {args.capture} at {label} on {server.path}", flush=True)
            try:
                server.wait_for_reader()
                while True:
                    chunk = source.read(0.2)
                    if chunk:
                        server.write(chunk)
                    elif source.eof:
                        break
                server.wait_drained()
                time.sleep(args.linger)
            except (_Stop, KeyboardInterrupt):
                pass
            print(f"cpe replay: {server.bytes_written} bytes served on {server.path}", file=sys.stderr)
    finally:
        signal.signal(signal.SIGTERM, previous)
    return 0
