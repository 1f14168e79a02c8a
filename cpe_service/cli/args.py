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


class InputError(Exception):
    """An input file a command cannot use; the message (prefixed with the command) says what to give."""


def read_pose_file(prog: str, path: str) -> list[dict]:
    """The pose records of ``path`` (.jsonl or .csv), at least one; :class:`InputError` otherwise."""
    from ..records import read_poses

    try:
        poses = list(read_poses(path))
    except FileNotFoundError as exc:
        raise InputError(f"{prog}: {path}: no such file (give the poses from `cpe process ... -o POSES.jsonl`)") from exc
    except (OSError, ValueError) as exc:
        raise InputError(f"{prog}: cannot read poses {path}: {exc}") from exc
    if not poses:
        raise InputError(f"{prog}: {path} holds no pose records")
    return poses


def read_coverage_file(prog: str, path: str) -> tuple[dict, dict | None]:
    """``(record, grid payload or None)`` of a coverage file (``cpe process --coverage``: the
    record, or ``{"record", "grid"}``); :class:`InputError` when it is not one."""
    import json
    from pathlib import Path

    try:
        doc = json.loads(Path(path).read_text(encoding="utf-8"))
    except (OSError, ValueError) as exc:
        raise InputError(f"{prog}: cannot read the coverage record {path}: {exc}") from exc
    if not isinstance(doc, dict):
        raise InputError(f"{prog}: {path} is not a coverage record (a JSON object)")
    record = doc.get("record", doc)
    if not isinstance(record, dict) or "covered_fraction" not in record:
        raise InputError(f"{prog}: {path} is not a coverage record (no covered_fraction)")
    return record, doc.get("grid") or record.get("grid")
