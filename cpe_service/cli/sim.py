"""``cpe sim``: the simulated probe.

``cpe sim SCENARIO -o capture.bin --truth truth.csv --config-out cpe.toml``
writes a raw capture of a scenario, its truth (one row per sensor-0 sample:
``t_s, omega_deg, alpha_deg, axial_mm, arc_mm, on_pipe, on_model, up_x, up_y,
up_z``) and a configuration
with which ``cpe process capture.bin --config cpe.toml`` reads it.
``cpe sim SCENARIO --pty`` serves the stream in real time on a virtual
serial port (a raw pty) whose path is the last word of the first line
printed; ``cpe sim --list`` lists the scenarios.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path
from typing import Any

COMMAND = "sim"
HELP = "simulate the probe: write a capture + truth + config, or serve a virtual serial port"
DESCRIPTION = (
    "Simulate the probe on a pipe (two BMX160s, encoders, events) for a named scenario. "
    "Write a raw capture with its truth and configuration (-o/--truth/--config-out), or serve the "
    "stream in real time on a virtual serial port (--pty). `cpe sim --list` shows the scenarios."
)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("scenario", metavar="SCENARIO", nargs="?", help="scenario name (see --list)")
    parser.add_argument("--list", action="store_true", help="list the scenarios and exit")
    parser.add_argument("-o", "--output", metavar="CAPTURE", help="write the raw capture (bytes as read from the port)")
    parser.add_argument("--truth", metavar="CSV", help="write the truth (t_s, omega_deg, alpha_deg, axial_mm, arc_mm, on_pipe, on_model, up_x, up_y, up_z)")
    parser.add_argument("--config-out", metavar="TOML", help="write a configuration describing the simulated probe")
    parser.add_argument("--meta", metavar="JSON", help="write the scenario facts and the drawn sensor errors (JSON)")
    parser.add_argument("--seed", type=int, default=0, help="random seed (default 0); same seed, same bytes")
    parser.add_argument("--duration", type=float, metavar="S", help="seconds to simulate (default: the scenario's own)")
    parser.add_argument(
        "-p", "--param", dest="params", metavar="KEY=VALUE", action="append", default=[],
        help="scenario parameter, e.g. -p ideal=true -p od_mm=323.9 -p truth_incline_deg=2 (repeatable)",
    )
    parser.add_argument("--pty", action="store_true", help="serve the stream in real time on a virtual serial port")
    parser.add_argument("--speed", type=float, default=1.0, help="with --pty: factor of real time (default 1)")


def _params(items: list[str]) -> dict[str, Any]:
    from ..config import parse_override
    from ..errors import ConfigurationError

    out: dict[str, Any] = {}
    for item in items:
        path, value = parse_override(item)
        if len(path) != 1:
            raise ConfigurationError(f"-p {item}: a scenario parameter has no dots (e.g. od_mm=323.9)")
        out[path[0]] = tuple(value) if isinstance(value, list) else value
    return out


def _jsonable(v: Any) -> Any:
    import numpy as np

    if isinstance(v, dict):
        return {str(k): _jsonable(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_jsonable(x) for x in v]
    if isinstance(v, np.ndarray):
        return v.tolist()
    if isinstance(v, np.generic):
        return v.item()
    return v


def _write(path: str, data: bytes | str) -> None:
    from ..errors import DeviceError

    try:
        if isinstance(data, str):
            Path(path).write_text(data, encoding="utf-8")
        else:
            Path(path).write_bytes(data)
    except OSError as exc:
        raise DeviceError(f"cannot write {path}: {exc.strerror or exc}") from exc


def _list() -> int:
    import sim

    width = max(len(n) for n in sim.SCENARIOS)
    for name, desc in sim.SCENARIOS.items():
        print(f"{name:<{width}}  {desc}")
    return 0


def run(args: argparse.Namespace) -> int:
    from ..errors import ConfigurationError

    if args.list:
        return _list()
    if not args.scenario:
        raise ConfigurationError("name a scenario (cpe sim SCENARIO ...); `cpe sim --list` shows them")
    params = _params(args.params)
    if args.pty:
        if args.output or args.truth or args.config_out or args.meta:
            raise ConfigurationError("--pty serves the stream live; to write files run without --pty")
        return _serve_pty(args, params)
    if not (args.output or args.truth or args.config_out or args.meta):
        raise ConfigurationError("say what to write: -o CAPTURE, --truth CSV, --config-out TOML and/or --meta JSON (or --pty)")
    import sim
    from ..config import write_config

    result = sim.simulate(args.scenario, seed=args.seed, duration_s=args.duration, **params)
    if args.output:
        _write(args.output, result.capture)
    if args.truth:
        _write(args.truth, sim.truth_csv(result.truth))
    if args.meta:
        meta = {"meta": result.meta, "sensor_errors": result.sensor_errors}
        _write(args.meta, json.dumps(_jsonable(meta), indent=1) + "\n")
    if args.config_out:
        tree = dict(result.config)
        dev = dict(tree.get("device", {}))
        if args.output:
            rel = os.path.relpath(Path(args.output).resolve(), Path(args.config_out).resolve().parent)
            dev["url"] = f"file:{rel}"
        else:
            query = f"?seed={args.seed}" + "".join(f"&{k}={v}" for k, v in params.items() if not isinstance(v, tuple))
            dev["url"] = f"sim:{args.scenario}{query}"
        tree["device"] = dev
        header = f"cpe sim {args.scenario} --seed {args.seed}: the simulated probe" + (
            f" that recorded {args.output}" if args.output else ""
        )
        write_config(tree, args.config_out, header=header)
    n = len(result.truth.get("t_s", ()))
    print(
        f"{args.scenario}: {result.meta['duration_s']:.1f} s, {len(result.capture)} bytes, {n} truth rows"
        + (f" -> {args.output}" if args.output else ""),
        file=sys.stderr,
    )
    return 0


def _serve_pty(args: argparse.Namespace, params: dict[str, Any]) -> int:
    """Serve the scenario on a raw pty until interrupted (or --duration ends)."""
    import errno
    import pty
    import select
    import time
    import tty

    from sim.device import SimDevice

    from ..errors import DeviceError

    if not args.speed > 0:
        from ..errors import ConfigurationError

        raise ConfigurationError(f"--speed must be > 0, got {args.speed}")
    options: dict[str, Any] = dict(params)
    options.update(seed=args.seed, speed=args.speed, loop=args.duration is None)
    if args.duration is not None:
        options["duration"] = args.duration
    device = SimDevice(f"sim:{args.scenario}", **options)
    master, slave = pty.openpty()
    tty.setraw(slave)
    os.set_blocking(master, False)
    path = os.ttyname(slave)
    print(f"cpe sim {args.scenario}: serving on {path}", flush=True)
    dropped = 0
    try:
        while not device.eof:
            data = device.read(0.05)
            if data:
                try:
                    os.write(master, data)
                except BlockingIOError:
                    dropped += len(data)  # nobody reads the port: the bytes are lost, as on a real link
                except OSError as exc:
                    if exc.errno != errno.EIO:
                        raise DeviceError(f"{path}: {exc}") from exc
            readable, _, _ = select.select([master], [], [], 0)
            if readable:
                try:
                    cmd = os.read(master, 4096)
                except OSError:
                    cmd = b""
                if cmd:
                    device.write(cmd)
        time.sleep(0.2)  # let a reader drain the last bytes
    except KeyboardInterrupt:
        pass
    finally:
        device.close()
        os.close(slave)
        os.close(master)
    if dropped:
        print(f"cpe sim: {dropped} bytes not read by anyone were dropped", file=sys.stderr)
    return 0
