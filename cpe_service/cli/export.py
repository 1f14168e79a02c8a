"""``cpe export POSES.jsonl --config FILE [--coverage COVERAGE.json] -o SESSION.nde``.

Writes a session as an ``.nde`` file (the NDT open file format 4.3: HDF5 with a
``Setup`` and ``Properties`` JSON validated against the official schemas): every
pose as an acquisition cycle of an ``allCycle`` data mapping (axial and clock
positions as encoder steps, omega, heading, sigma, quality, time), and the
coverage on a ``discreteGrid`` data mapping at the coverage cell size.  The
coverage is computed from the poses with the configuration's footprint and
pipe (as ``cpe plot`` does); ``--coverage`` takes the record's gaps, tracks and
warnings from ``cpe process --coverage`` instead (and its grid, when the file
holds one).  ``cpe export SESSION.nde -o NEW.nde`` rewrites an .nde file -- e.g. one
a crashed ``cpe run --nde`` left (SWMR-marked, its grid up to a second behind) --
as an ordinary file with the coverage recomputed from its cycles.  See ``docs/nde.md``.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from .args import InputError, add_config, read_coverage_file, read_pose_file

COMMAND = "export"
HELP = "write a session (poses and coverage) as an .nde file for C-scan software"
DESCRIPTION = (
    "Export pose records (and their coverage) to the NDT industry's open .nde format (4.3): C-scan and "
    "inspection software places each acquisition by its encoder positions along and around the pipe."
)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("poses", metavar="POSES",
                        help="pose records (.jsonl or .csv), e.g. from `cpe process`; or an .nde file to rewrite")
    add_config(parser)
    parser.add_argument("--coverage", metavar="FILE", help="a coverage record (JSON, e.g. `cpe process --coverage`)")
    parser.add_argument("-o", "--output", metavar="SESSION.nde", required=True, help="the .nde file to write")


def summary(path: str | Path, writer) -> str:
    """One line about a written file (shared with ``cpe process --nde``)."""
    u = writer.grid.counts.shape
    text = (f"{path}: {writer.n_cycles} cycles, coverage grid {u[1]} x {u[0]} cells of "
            f"{writer.grid.axial_cell_mm:g} mm, NDE {writer.setup_doc()['version']} (Setup and Properties valid)")
    if writer.wall_placeholder:
        text += "; pipe.wall_mm not configured: the Setup says 10 mm"
    return text


def _from_nde(args: argparse.Namespace):
    """(config, poses) of an .nde file to rewrite; (None, None) after saying why not."""
    from ..config import apply_overrides, config_from_dict, load_config
    from ..report.nde import NdeError, read_nde

    try:
        session = read_nde(args.poses)
    except FileNotFoundError:
        print(f"cpe export: {args.poses}: no such file", file=sys.stderr)
        return None, None
    except NdeError as exc:
        print(f"cpe export: {exc}", file=sys.stderr)
        return None, None
    if args.config:
        return load_config(args.config, args.overrides), session.poses
    return config_from_dict(apply_overrides(session.config, args.overrides)), session.poses


def run(args: argparse.Namespace) -> int:
    from ..config import load_config
    from ..report.nde import GridSnapshot, NdeError, write_nde
    from ..report.plot import coverage_from_poses

    out = Path(args.output)
    if out.suffix.lower() != ".nde":
        print(f"cpe export: -o {out}: the file must end in .nde", file=sys.stderr)
        return 2
    if out.resolve() == Path(args.poses).resolve():
        print(f"cpe export: -o {out} is the input: write a new file", file=sys.stderr)
        return 2
    poses = None
    if Path(args.poses).suffix.lower() == ".nde":
        cfg, poses = _from_nde(args)
        if poses is None:
            return 2
        if not poses:
            print(f"cpe export: {args.poses} holds no pose records", file=sys.stderr)
            return 2
    else:
        if args.config is None:
            print("cpe export: no --config given: using the default probe and pipe (pipe.od_mm=507); "
                  "pass the session's --config FILE", file=sys.stderr)
        cfg = load_config(args.config, args.overrides)
    record = grid_payload = None
    try:
        if poses is None:
            poses = read_pose_file("cpe export", args.poses)
        if args.coverage:
            record, grid_payload = read_coverage_file("cpe export", args.coverage)
    except InputError as exc:
        print(exc, file=sys.stderr)
        return 2
    if grid_payload is not None:
        grid = GridSnapshot.from_payload(grid_payload, record)
    else:
        grid = GridSnapshot.from_map(coverage_from_poses(poses, cfg), record)
    try:
        writer = write_nde(out, poses, cfg, grid)
    except NdeError as exc:
        print(f"cpe export: {exc}", file=sys.stderr)
        return 1
    print(summary(out, writer))
    return 0
