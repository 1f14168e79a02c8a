"""``cpe view [PROBE]``: the inspector's live view in a browser."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from ..errors import ConfigurationError
from .args import add_config

COMMAND = "view"
HELP = "live view in a browser: the unrolled coverage map, the clock face, warnings, controls"
DESCRIPTION = (
    "Serve a web page showing running daemons live over zenoh: without PROBE, every probe alive on the "
    "network (the site page); with PROBE, that probe's view: the unrolled pipe filling in, gaps in red, "
    "the clock face with sigma, the numbers, warnings, controls and downloads. Listens on 127.0.0.1 only "
    "unless told otherwise; on any other address controls need --token (read-only without it)."
)


def add_view_arguments(p: argparse.ArgumentParser, listen_flag: str = "--listen") -> None:
    """The token and spool flags (shared with ``cpe run --view``)."""
    prefix = "--view-" if listen_flag != "--listen" else "--"
    p.add_argument(
        f"{prefix}token", dest="view_token", metavar="TOKEN",
        help="controls need this token (required for controls on any address but 127.0.0.1/::1/localhost)",
    )
    p.add_argument(
        f"{prefix}token-file", dest="view_token_file", metavar="FILE",
        help="read the token from FILE (first line) instead of the command line",
    )
    p.add_argument(
        f"{prefix}spool-mb", dest="view_spool_mb", type=float, default=1024.0, metavar="MB",
        help="disk bound of the poses kept for the CSV download, per probe (default 1024 MB, about 8 h at 100 Hz)",
    )
    p.add_argument(
        f"{prefix}spool-dir", dest="view_spool_dir", metavar="DIR",
        help="where those poses are kept (default /var/tmp, on disk; else the system's temporary directory)",
    )


def read_token(args: argparse.Namespace) -> str | None:
    """The token from ``--token`` or ``--token-file`` (ConfigurationError when unreadable or empty)."""
    if args.view_token and args.view_token_file:
        raise ConfigurationError("give the token with --token or --token-file, not both")
    if args.view_token_file:
        try:
            token = Path(args.view_token_file).read_text(encoding="utf-8").splitlines()[0].strip()
        except (OSError, IndexError) as exc:
            raise ConfigurationError(f"cannot read a token from {args.view_token_file}: {exc}") from exc
        if not token:
            raise ConfigurationError(f"{args.view_token_file}: the first line is empty")
        return token
    if args.view_token is not None and not args.view_token.strip():
        raise ConfigurationError("--token is empty")
    return args.view_token


def ready_message(url: str, probe: str | None, guard) -> str:  # noqa: ANN001 (a Guard)
    what = f"the live view of {probe}" if probe else "the site page (every probe alive)"
    return f"open {url} : {what}; {guard.describe()}"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("probe", nargs="?", metavar="PROBE", help="probe id (default: the site page, every probe)")
    p.add_argument(
        "--listen", default="127.0.0.1:8080", metavar="HOST:PORT",
        help="address of the web page (default 127.0.0.1:8080, this machine only; port 0: any free port)",
    )
    add_config(p)
    p.add_argument(
        "--connect", metavar="ENDPOINT", action="append",
        help="zenoh endpoint of the daemon or a router (default: from the configuration, tcp/127.0.0.1:7447)",
    )
    add_view_arguments(p)


def run(args: argparse.Namespace) -> int:
    from ..config import load_config
    from ..view.server import ViewServer, run_view

    overrides = list(args.overrides)
    if args.connect and overrides:  # client mode must name its router in the configuration too
        overrides.append("zenoh.connect=[" + ", ".join(f'"{e}"' for e in args.connect) + "]")
    config = load_config(args.config, overrides) if (args.config or overrides) else None
    server = ViewServer(
        args.probe, listen=args.listen, token=read_token(args), config=config, connect=args.connect,
        spool_max_mb=args.view_spool_mb, spool_dir=args.view_spool_dir,
    )

    def ready(url: str) -> None:
        print(f"cpe view: {ready_message(url, args.probe, server.guard)}", file=sys.stderr, flush=True)

    return run_view(server, ready)
