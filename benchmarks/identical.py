"""Do two checkouts give the same poses?  (issue 14: faster, not different)

Run: ``python benchmarks/identical.py --against OTHER_CHECKOUT [--seconds 15]``

Simulates a few scenarios at several rates (this checkout's simulator), feeds
each through ``cpe_service.engine.Engine`` of this checkout and of the other
one (its ``.venv/bin/python``, its own code), in chunks of a few sizes, both
with ``feed`` and as the daemon feeds (``updates``, then ``update_coverage(0.1)``
after every chunk: "(daemon)" rows), and
compares every pose (``stamp_ns``, the host's wall clock, left out), every
event and the final coverage record.  Prints one line per case; exits 1 when
any differs.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

HERE = Path(__file__).resolve().parent
THIS_REPO = HERE.parent
CASES = [("axial-tracks", 1600.0, 700), ("axial-tracks", 200.0, 65536), ("turnaround", 200.0, 4096),
         ("clock-sweep", 400.0, 1000), ("rocking", 800.0, 333), ("sensor-loss", 200.0, 999), ("top-tracks", 200.0, 5000),
         ("taps", 200.0, 37)]


def _strip(rec):
    if isinstance(rec, dict):
        return {k: _strip(v) for k, v in rec.items() if k != "stamp_ns"}
    if isinstance(rec, list):
        return [_strip(v) for v in rec]
    return rec


def child_main(capture_dir: str, out: str) -> int:
    """Run this interpreter's Engine on the captures; write poses/events/coverage as JSON."""
    import tomllib

    from cpe_service.config import config_from_dict
    from cpe_service.engine import Engine

    result = {}
    for scen, odr, chunk in CASES:
        name = f"{scen}@{odr:g}"
        cap = Path(capture_dir) / f"{name}.bin"
        cfg = config_from_dict(tomllib.loads((Path(capture_dir) / f"{name}.toml").read_text(encoding="utf-8")))
        data = cap.read_bytes()
        eng = Engine(cfg)
        poses, events = [], []
        for i in range(0, len(data), chunk):
            o = eng.feed(data[i:i + chunk])
            poses += o.poses
            events += o.events
        o = eng.flush()
        poses += o.poses
        events += o.events
        result[name] = {"poses": _strip(poses), "events": _strip(events), "coverage": eng.coverage_record()}
        if not hasattr(Engine, "updates"):
            continue
        # as the daemon feeds: each chunk's updates one by one, then the map in 0.1 s batches
        eng = Engine(cfg)
        poses, events = [], []
        for i in range(0, len(data), chunk):
            for o in eng.updates(data[i:i + chunk]):
                poses += o.poses
                events += o.events
            events += eng.update_coverage(0.1).events
        o = eng.flush()
        poses += o.poses
        events += o.events
        result[f"{name} (daemon)"] = {"poses": _strip(poses), "events": _strip(events), "coverage": eng.coverage_record()}
    Path(out).write_text(json.dumps(result, sort_keys=True, default=str), encoding="utf-8")
    return 0


def _python_of(repo: Path) -> str:
    venv = repo / ".venv" / "bin" / "python"
    return str(venv) if venv.exists() else sys.executable


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--against", type=Path, help="the other checkout (with its own .venv)")
    ap.add_argument("--seconds", type=float, default=15.0, help="simulated seconds per case (default 15)")
    ap.add_argument("--child", nargs=2, help=argparse.SUPPRESS)
    a = ap.parse_args(argv)
    if a.child:
        return child_main(*a.child)
    if a.against is None:
        ap.error("--against OTHER_CHECKOUT is required")
    sys.path.insert(0, str(THIS_REPO))
    import sim
    from cpe_service.config import dumps_toml

    with tempfile.TemporaryDirectory(prefix="cpe-identical-") as tmp:
        for scen, odr, _ in CASES:
            r = sim.simulate(scen, seed=3, duration_s=a.seconds, odr_hz=odr)
            (Path(tmp) / f"{scen}@{odr:g}.bin").write_bytes(r.capture)
            (Path(tmp) / f"{scen}@{odr:g}.toml").write_text(
                dumps_toml({k: v for k, v in r.config.items() if k != "device"}), encoding="utf-8")
        outs = {}
        for repo in (THIS_REPO, a.against.resolve()):
            out = Path(tmp) / f"out-{len(outs)}.json"
            subprocess.run([_python_of(repo), str(Path(__file__).resolve()), "--child", tmp, str(out)], cwd=repo,
                           env=dict(os.environ, CPE_BENCH_REPO=str(repo)), check=True)
            outs[repo] = json.loads(out.read_text(encoding="utf-8"))
    mine, theirs = outs.values()
    differ = 0
    for name in mine:
        if name not in theirs:
            print(f"{name:34s} not run by {a.against.name}")
            continue
        same = {k: mine[name][k] == theirs[name][k] for k in ("poses", "events", "coverage")}
        differ += not all(same.values())
        print(f"{name:34s} {len(mine[name]['poses']):5d} poses: " + ", ".join(
            f"{k} {'identical' if v else 'DIFFER'}" for k, v in same.items()))
    print(f"{THIS_REPO.name} vs {a.against.name}: {'identical' if not differ else f'{differ} cases differ'}")
    return 1 if differ else 0


if __name__ == "__main__":
    if "--child" in sys.argv:
        sys.path.insert(0, os.environ.get("CPE_BENCH_REPO", str(THIS_REPO)))
    sys.exit(main())
