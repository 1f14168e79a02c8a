"""The ``cpe`` command line.

Every module in this package that defines ``COMMAND`` (the subcommand name),
``HELP`` (one line), ``add_arguments(parser)`` and ``run(args) -> int`` is a
subcommand; it is discovered here, so adding a command means adding a file.
Command modules import their heavy dependencies (scipy, filterpy, zenoh)
inside ``run`` so that ``cpe --help`` stays fast.

Exit status: 0 success, 1 runtime failure, 2 usage or configuration error
(bad flag, bad configuration, impossible geometry).
"""

from __future__ import annotations

import argparse
import importlib
import logging
import pkgutil
import sys
from collections.abc import Sequence

from .. import __version__
from ..errors import CPEError, ConfigurationError, GeometryError


def _command_modules():
    for info in sorted(pkgutil.iter_modules(__path__), key=lambda m: m.name):
        if info.name.startswith("_") or info.name == "args":
            continue
        mod = importlib.import_module(f"{__name__}.{info.name}")
        if hasattr(mod, "COMMAND"):
            yield mod


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="cpe",
        description="CPE: circumferential positioning of pipe-inspection probes from gravity.",
    )
    parser.add_argument("--version", action="version", version=f"cpe {__version__}")
    parser.add_argument("-v", "--verbose", action="count", default=0, help="more logging (-vv for debug)")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for mod in _command_modules():
        p = sub.add_parser(mod.COMMAND, help=mod.HELP, description=getattr(mod, "DESCRIPTION", mod.HELP))
        mod.add_arguments(p)
        p.set_defaults(_run=mod.run)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "_run", None):
        parser.print_help()
        return 2
    level = logging.WARNING - 10 * min(args.verbose, 2)
    logging.basicConfig(level=level, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    try:
        return int(args._run(args) or 0)
    except (ConfigurationError, GeometryError) as exc:
        print(f"cpe {args.command}: {exc}", file=sys.stderr)
        return 2
    except CPEError as exc:
        print(f"cpe {args.command}: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
