"""A zenoh router in Python, for sites without a zenohd binary (or for tests).

zenohd is not on PyPI and not in Debian's own archive (see docs/deployment.md for
where to get it); a Python session opened in ``router`` mode routes just as well
for a handful of daemons and subscribers::

    python examples/zenoh_router.py --listen tcp/0.0.0.0:7447

then on each machine ``[zenoh] mode = "client"`` (or "peer") with
``connect = ["tcp/ROUTER-HOST:7447"]``.  Ctrl-C or SIGTERM stops it.
"""

from __future__ import annotations

import argparse
import json
import signal
import sys
import threading


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description="a zenoh router (a Python session in router mode)")
    ap.add_argument("--listen", action="append", default=None, metavar="ENDPOINT",
                    help="endpoint to listen on (repeatable; default tcp/127.0.0.1:7447)")
    ap.add_argument("--connect", action="append", default=[], metavar="ENDPOINT", help="other routers to connect to")
    ap.add_argument("--multicast-scouting", action="store_true", help="answer multicast scouting on the LAN")
    ap.add_argument("--config", metavar="FILE", help="a zenoh JSON5 configuration (TLS, access control) loaded first")
    a = ap.parse_args(argv)

    import zenoh

    cfg = zenoh.Config.from_file(a.config) if a.config else zenoh.Config()
    cfg.insert_json5("mode", json.dumps("router"))
    cfg.insert_json5("listen/endpoints", json.dumps(a.listen or ["tcp/127.0.0.1:7447"]))
    cfg.insert_json5("connect/endpoints", json.dumps(a.connect))
    cfg.insert_json5("scouting/multicast/enabled", json.dumps(a.multicast_scouting))
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    signal.signal(signal.SIGINT, lambda *_: stop.set())
    session = zenoh.open(cfg)
    try:
        print(f"zenoh router {session.zid()} listening on {', '.join(a.listen or ['tcp/127.0.0.1:7447'])}", flush=True)
        stop.wait()
    finally:
        session.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
