"""``cpe plot POSES.jsonl [--coverage FILE] -o map.png|svg``: a picture of the coverage.

Draws the unrolled pipe (axial mm across, the clock down the side, 12:00 at
the top) with the covered cells, the gaps outlined and labelled and the track
lines, and a clock face with the probe's last position.  The coverage is
computed from the poses with the configuration's footprint and pipe
(``--config``); ``--coverage FILE`` shows that record's gaps, tracks and
warnings instead (a file holding ``{"record": ..., "grid": ...}`` or a record
with a ``grid`` key also supplies the grid).  ``cpe plot SESSION.nde -o map.png``
draws an .nde file (``cpe export``, ``cpe process --nde``, ``cpe run --nde``):
its poses, grid, coverage record and configuration.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from .args import InputError, add_config, read_coverage_file, read_pose_file

COMMAND = "plot"
HELP = "draw the coverage map (unrolled pipe, gaps, tracks) and a clock face to PNG or SVG"
DESCRIPTION = (
    "Draw what the probe covered: the unrolled pipe with the covered cells, the gaps outlined and labelled, "
    "the track lines, and a clock face with the probe's last position."
)

_SUFFIXES = (".png", ".svg")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("poses", metavar="POSES",
                        help="pose records (.jsonl or .csv), e.g. from `cpe process`, or a session's .nde file")
    parser.add_argument("-o", "--output", metavar="FILE", required=True, help="picture to write: .png or .svg")
    parser.add_argument("--coverage", metavar="FILE", help="a coverage record (JSON, e.g. `cpe process --coverage`)")
    parser.add_argument("--title", help="title of the picture")
    parser.add_argument("--dpi", type=int, default=150, help="resolution of a PNG (default 150)")
    add_config(parser)


def run(args: argparse.Namespace) -> int:
    from ..config import load_config
    from ..report.plot import plot_coverage

    out = Path(args.output)
    if out.suffix.lower() not in _SUFFIXES:
        print(f"cpe plot: -o {out}: the picture must end in .png or .svg", file=sys.stderr)
        return 2
    if Path(args.poses).suffix.lower() == ".nde":
        return _plot_nde(args, out)
    if args.config is None:
        print("cpe plot: no --config given: using the default probe and pipe (pipe.od_mm=507, "
              "probe.footprint_width_mm=90); pass --config FILE for yours", file=sys.stderr)
    cfg = load_config(args.config, args.overrides)
    record = grid = None
    try:
        poses = read_pose_file("cpe plot", args.poses)
        if args.coverage:
            record, grid = read_coverage_file("cpe plot", args.coverage)
    except InputError as exc:
        print(exc, file=sys.stderr)
        return 2
    try:
        rec = plot_coverage(out, poses, cfg, record=record, grid=grid, title=args.title, dpi=args.dpi)
    except OSError as exc:
        print(f"cpe plot: cannot write {out}: {exc}", file=sys.stderr)
        return 1
    n_gaps = len(rec.get("gaps") or [])
    print(f"{out}: {rec.get('covered_fraction', 0.0):.1%} covered, {len(rec.get('tracks') or [])} tracks, "
          f"{n_gaps} gap{'s' if n_gaps != 1 else ''}")
    return 0


def _plot_nde(args: argparse.Namespace, out: Path) -> int:
    """``cpe plot SESSION.nde``: the file's poses, grid and record; its configuration unless --config."""
    from ..config import apply_overrides, config_from_dict, load_config
    from ..report.nde import NdeError, read_nde
    from ..report.plot import plot_coverage

    try:
        session = read_nde(args.poses)
    except FileNotFoundError:
        print(f"cpe plot: {args.poses}: no such file", file=sys.stderr)
        return 2
    except NdeError as exc:
        print(f"cpe plot: {exc}", file=sys.stderr)
        return 2
    if not session.poses:
        print(f"cpe plot: {args.poses} holds no acquisition cycles", file=sys.stderr)
        return 2
    if args.config:
        cfg = load_config(args.config, args.overrides)
    else:
        cfg = config_from_dict(apply_overrides(session.config, args.overrides))
    record = session.record
    if args.coverage:
        try:
            record, _ = read_coverage_file("cpe plot", args.coverage)
        except InputError as exc:
            print(exc, file=sys.stderr)
            return 2
    try:
        rec = plot_coverage(out, session.poses, cfg, record=record, grid=session.grid_payload(), title=args.title,
                            dpi=args.dpi)
    except OSError as exc:
        print(f"cpe plot: cannot write {out}: {exc}", file=sys.stderr)
        return 1
    n_gaps = len(rec.get("gaps") or [])
    print(f"{out}: {rec.get('covered_fraction', 0.0):.1%} covered, {len(rec.get('tracks') or [])} tracks, "
          f"{n_gaps} gap{'s' if n_gaps != 1 else ''} (from {args.poses})")
    return 0
