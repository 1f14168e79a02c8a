"""``cpe watch [PROBE]``: a live terminal view of a running daemon."""

from __future__ import annotations

import argparse
import signal
import sys
import time

from .args import add_config

COMMAND = "watch"
HELP = "live terminal view of a probe: clock face, omega/alpha, coverage, gaps, rate"
DESCRIPTION = (
    "Show a running `cpe run` live: the clock face with the probe's position, omega and alpha "
    "with their 1-sigma, axial position, coverage, gaps, warnings, update rate and device state. "
    "Without PROBE the first probe found is shown. --once / --count N print plain frames for scripts."
)


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("probe", nargs="?", metavar="PROBE", help="probe id (default: the first one found)")
    add_config(p)
    p.add_argument(
        "--connect",
        metavar="ENDPOINT",
        action="append",
        help="zenoh endpoint of the daemon or a router (default: from the configuration, tcp/127.0.0.1:7447)",
    )
    p.add_argument("--once", action="store_true", help="print one frame (after the first pose) and exit")
    p.add_argument("--count", type=int, metavar="N", help="print N frames, --interval apart, and exit")
    p.add_argument("--interval", type=float, default=0.2, metavar="S", help="seconds between frames (default 0.2)")
    p.add_argument(
        "--timeout", type=float, default=10.0, metavar="S",
        help="with --once/--count: give up after S seconds without a pose (default 10)",
    )
    p.add_argument("--no-color", action="store_true", help="no ANSI colours")
    p.add_argument(
        "--check", action="store_true",
        help="health check: exit 0 when the probe's daemon is alive (its liveliness token is up), 1 otherwise",
    )


def run(args: argparse.Namespace) -> int:
    from ..client import Client
    from ..client.watch import WatchView, frame_for_terminal
    from ..config import load_config

    if args.count is not None and args.count < 1:
        print("cpe watch: --count must be >= 1", file=sys.stderr)
        return 2
    if args.interval <= 0:
        print("cpe watch: --interval must be > 0", file=sys.stderr)
        return 2
    config = load_config(args.config, args.overrides) if (args.config or args.overrides) else None
    upstream = bool(config and config["display"]["clock_view"] == "upstream")
    frames = 1 if args.once else args.count
    scripted = frames is not None
    tty = sys.stdout.isatty() and not scripted
    colour = tty and not args.no_color

    view = WatchView(args.probe, upstream=upstream)
    with Client(config, connect=args.connect) as client:
        if args.check:
            return _check(client, args.probe, min(args.timeout, 5.0))
        client.subscribe(
            args.probe or "*",
            on_pose=view.on_pose,
            on_coverage=view.on_coverage,
            on_event=view.on_event,
            on_status=view.on_status,
            on_alive=view.on_alive,
            on_miss=view.on_miss,
        )
        if scripted:
            deadline = time.monotonic() + args.timeout
            while view.poses_seen == 0 and time.monotonic() < deadline:
                time.sleep(0.05)
            if view.poses_seen == 0:
                who = args.probe or "any probe"
                print(f"cpe watch: no pose from {who} within {args.timeout:g} s; is `cpe run` running?", file=sys.stderr)
                return 1
            time.sleep(min(args.interval, 0.3))  # let coverage and status arrive too
            for i in range(frames):
                if i:
                    time.sleep(args.interval)
                sys.stdout.write(view.render() + ("\n" if i + 1 < frames else ""))
                sys.stdout.flush()
            return 0
        # Ctrl-C (SIGINT) ends the view, also where it was started with SIGINT ignored (a
        # background job of a script inherits that, and Python then raises no KeyboardInterrupt)
        signal.signal(signal.SIGINT, signal.default_int_handler)
        try:
            first = True
            while True:
                text = view.render(colour=colour)
                sys.stdout.write(frame_for_terminal(text, first) if tty else text + "\n")
                sys.stdout.flush()
                first = False
                time.sleep(args.interval if tty else max(args.interval, 1.0))
        except KeyboardInterrupt:
            return 0


def _check(client, probe: str | None, timeout: float) -> int:
    """``--check``: one line about the daemon, exit 0 when it is alive."""
    deadline = time.monotonic() + timeout
    alive: list[str] = []
    while time.monotonic() < deadline:
        alive = client.probes(timeout=min(1.0, max(deadline - time.monotonic(), 0.1)))
        if alive and (probe is None or probe in alive):
            break
        time.sleep(0.1)
    target = probe or (alive[0] if alive else None)
    if target is None or target not in alive:
        print(f"cpe watch: {probe or 'no probe'} is not alive (no cpe/{probe or '*'}/alive token)", file=sys.stderr)
        return 1
    try:
        st = client.state(target, timeout=2.0)
    except TimeoutError as exc:
        print(f"cpe watch: {target} is alive but does not answer state: {exc}", file=sys.stderr)
        return 1
    device = st.status.device.get("state", "?") if st.status else "?"
    pose = f"omega {st.pose.omega_deg:.1f} deg, quality {st.pose.quality}" if st.pose else "no pose yet"
    print(f"{target}: alive, device {device}, {pose}")
    return 0
