"""``cpe process CAPTURE --config FILE -o POSES.jsonl|.csv``: a raw capture -> pose records.

Runs the daemon's pipeline (decoder -> estimator -> coverage) on a capture
file as fast as the machine allows.  Pose records go to ``-o`` (JSON Lines
or CSV by the suffix); ``--events`` writes the events as JSON Lines,
``--stats`` the decoder's counters and the estimator's statistics as JSON,
``--coverage`` the final coverage record (with its grid, so that ``cpe plot
POSES --coverage FILE`` draws the map the daemon painted), ``--nde`` the session
as an ``.nde`` file (poses and coverage, see ``cpe export`` and ``docs/nde.md``).
A progress bar is drawn on stderr when stderr is a terminal.

``--smooth``: the whole session is smoothed after the last byte (a
fixed-interval Rauch-Tung-Striebel pass over the filter's stored priors and
posteriors, each placement and re-acquisition a segment of its own), and
``-o``, ``--coverage`` and ``--nde`` get the smoothed session: every pose on
the pipe with its smoothed estimate and sigma (flag ``smoothed``), each
placement back-filled from the contact (flag ``backfill``, in place of the
``lost`` poses published while it was acquired), and the coverage painted from
them.  ``--events`` still gets the events as they happened, and the coverage
events of the smoothed map.  See ``docs/coverage.md``.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

from .args import add_config

COMMAND = "process"
HELP = "turn a raw capture into pose records (JSON Lines or CSV)"
DESCRIPTION = (
    "Process a raw capture (the device's byte stream, e.g. from `cpe record` or `cpe sim`) with the same "
    "pipeline as the daemon and write the pose records, as fast as the machine allows."
)

CHUNK = 1 << 16


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("capture", metavar="CAPTURE", help="raw capture file (bytes as read from the probe)")
    add_config(parser)
    parser.add_argument("-o", "--output", metavar="POSES", required=True, help="pose records: .jsonl or .csv")
    parser.add_argument("--stats", metavar="FILE", help="write decoder counters and estimator statistics (JSON)")
    parser.add_argument("--coverage", metavar="FILE", help="write the final coverage record (JSON)")
    parser.add_argument("--events", metavar="FILE", help="write the events (JSON Lines)")
    parser.add_argument("--nde", metavar="FILE", help="write the session as an .nde file (poses and coverage grid)")
    parser.add_argument("--smooth", action="store_true",
                        help="smooth the whole session (RTS) and write the smoothed poses, sigma and coverage")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar even on a terminal")


def _progress(done: int, total: int, started: float, stream) -> None:
    frac = done / total if total else 1.0
    width = 30
    bar = "#" * int(frac * width)
    el = time.monotonic() - started
    stream.write(f"\r[{bar:<{width}}] {frac:6.1%} {done / 1e6:7.2f} MB {el:6.1f} s")
    stream.flush()


def run(args: argparse.Namespace) -> int:
    from ..config import load_config
    from ..engine import Engine
    from ..errors import ConfigurationError, DeviceError
    from ..numerics import limit_threads
    from ..records import PoseWriter, pose_format

    try:
        fmt = pose_format(args.output)
    except ValueError as exc:
        raise ConfigurationError(f"-o {args.output}: {exc}") from exc
    cfg = load_config(args.config, args.overrides)
    capture = Path(args.capture)
    try:
        total = capture.stat().st_size
        src = open(capture, "rb")
    except OSError as exc:
        raise DeviceError(f"cannot read capture {capture}: {exc.strerror or exc}") from exc

    nde = None
    if args.nde:
        from ..report.nde import NdeWriter

        try:
            if Path(args.nde).suffix.lower() != ".nde":
                raise ConfigurationError(f"--nde {args.nde}: the file must end in .nde")
            nde = NdeWriter(args.nde, cfg)
        except BaseException:
            src.close()
            raise
    engine = Engine(cfg, coverage=True, smooth="full" if args.smooth else "lag")
    if args.smooth and engine.coverage is None:
        src.close()
        if nde is not None:
            nde.close()
        raise ConfigurationError("--smooth needs the coverage layer (cpe_service.coverage), which is not installed")
    limit_threads()  # one thread per BLAS pool: the filters' small matrices gain nothing from more
    show = sys.stderr.isatty() and not args.no_progress
    started = time.monotonic()
    last_draw = 0.0
    n_poses = 0
    events_out = open(args.events, "w", encoding="utf-8") if args.events else None
    try:
        with src, PoseWriter(args.output, fmt) as writer:
            done = 0
            while True:
                chunk = src.read(CHUNK)
                out = engine.feed(chunk) if chunk else engine.flush()
                poses = out.poses if not args.smooth else engine.session_poses if not chunk else []
                writer.write(poses)
                if nde is not None:
                    nde.append(poses)
                n_poses += len(poses)
                if events_out is not None:
                    for e in out.events:
                        events_out.write(json.dumps(e, separators=(",", ":")) + "\n")
                if not chunk:
                    break
                done += len(chunk)
                now = time.monotonic()
                if show and now - last_draw > 0.1:
                    _progress(done, total, started, sys.stderr)
                    last_draw = now
            if show:
                _progress(total, total, started, sys.stderr)
                sys.stderr.write("\n")
    except OSError as exc:
        raise DeviceError(f"writing {args.output}: {exc.strerror or exc}") from exc
    finally:
        if events_out is not None:
            events_out.close()
        if nde is not None and (engine.coverage is None or sys.exc_info()[0] is not None):
            nde.close()  # what was processed, valid (with the grid when the run completes)

    if args.stats:
        stats = engine.stats
        stats["poses"] = n_poses
        if args.smooth:
            stats["smoothed"] = {
                "poses_smoothed": sum("smoothed" in p["flags"] for p in engine.session_poses),
                "poses_backfilled": sum("backfill" in p["flags"] for p in engine.session_poses),
                "segments": engine.history.segments if engine.history is not None else 0,
            }
        stats["elapsed_s"] = round(time.monotonic() - started, 3)
        Path(args.stats).write_text(json.dumps(stats, indent=2) + "\n", encoding="utf-8")
    if args.coverage:
        rec = engine.coverage_record()
        if rec is None:
            print("cpe process: no coverage map available; --coverage not written", file=sys.stderr)
            return 1
        rec["grid"] = engine.coverage.grid_payload(with_counts=True)
        Path(args.coverage).write_text(json.dumps(rec, indent=2) + "\n", encoding="utf-8")
    if nde is not None and engine.coverage is not None:
        from ..report.nde import GridSnapshot
        from .export import summary

        nde.set_grid(GridSnapshot.from_map(engine.coverage))
        nde.close()
        print(summary(args.nde, nde), file=sys.stderr)
    if n_poses == 0:
        refusal = engine.estimator.stats.get("refusal")
        if refusal:
            print(f"cpe process: {capture}: no pose produced: {refusal['message']}", file=sys.stderr)
        else:
            print(f"cpe process: {capture}: no pose produced: no IMU sample was ever still on the pipe "
                  "(no data, or the probe never rested)", file=sys.stderr)
        return 1
    refusal = engine.estimator.stats.get("refusal")
    if refusal:
        print(f"cpe process: {capture}: at the end the pose was refused: {refusal['message']}", file=sys.stderr)
    return 0
