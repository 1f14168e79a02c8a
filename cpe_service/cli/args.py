"""Argument helpers shared by the ``cpe`` subcommands (one place for the
flags that several commands take, like python-can's ``can.cli``)."""

from __future__ import annotations

import argparse


def add_config(parser: argparse.ArgumentParser, required: bool = False) -> None:
    """``--config FILE`` and repeated ``--set KEY=VALUE`` overrides."""
    parser.add_argument("--config", "-c", metavar="FILE", required=required, help="CPE configuration (TOML)")
    parser.add_argument(
        "--set",
        dest="overrides",
        metavar="KEY=VALUE",
        action="append",
        default=[],
        help="override a configuration key, e.g. --set pipe.od_mm=323.9 (repeatable)",
    )


def add_device(parser: argparse.ArgumentParser, required: bool = False) -> None:
    """``--device URL``: a serial path or pyserial URL, file:PATH, i2c://BUS, sim:SCENARIO."""
    parser.add_argument(
        "--device",
        "-d",
        metavar="URL",
        required=required,
        help="device: /dev/ttyACM0, any pyserial URL (loop://, socket://host:port), file:PATH, i2c://BUS, sim:SCENARIO",
    )


def floats(text: str, n: int | None = None) -> list[float]:
    """Parse ``A,B,C`` into floats (argparse ``type=``)."""
    try:
        vals = [float(v) for v in text.split(",")]
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"expected comma-separated numbers, got {text!r}") from exc
    if n is not None and len(vals) != n:
        raise argparse.ArgumentTypeError(f"expected {n} comma-separated numbers, got {len(vals)}")
    return vals
