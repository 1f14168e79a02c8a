"""Benchmark of the .nde export (issue 16): an hour of poses, and the daemon's live writing.

    python benchmarks/nde.py [--hours 1] [--live-s 30]

1. Export: a synthetic hour at 100 Hz (360,000 pose records: a raster of axial
   tracks 2 m long, 50 mm/s, all the way round a 507 mm pipe and on) written as
   JSON Lines, then ``cpe export POSES.jsonl --config -o SESSION.nde`` run as a
   new process (one core: ``taskset`` to one CPU when available), its wall and
   CPU time; and, in this process, the stages: reading the JSON Lines, the
   coverage from the poses, writing the .nde file (columns, HDF5, validation).
   Goal: <= 5 s.
2. Live: the daemon's hook at 100 Hz -- poses handed to
   :class:`LiveNdeWriter` as the loop produces them, a coverage snapshot when
   the coverage changes -- for ``--live-s`` seconds in a child process, against
   the same loop without the writer; the difference in CPU is what live writing
   costs.  Twice: at the start of a session (a small grid) and late in one
   (10 m^2 of coverage).  Goal: <= 2 % of one core.

CPU times come from ``resource.getrusage`` of the child processes.  Timing is
noisy on a shared machine: compare within one run.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

RATE_HZ = 100.0
TRACK_MM = 2000.0
SPEED_MM_S = 50.0
STEP_DEG = 18.0  # 80 mm of arc on a 507 mm pipe: 90 mm footprint, 10 mm overlap


def synthetic_poses(n: int, t0: float = 0.0, seq0: int = 0) -> list[dict]:
    """``n`` pose records of a serpentine raster of axial tracks (ok quality, 1 um / 1e-4 deg resolved)."""
    from cpe_service.records import make_pose

    per_track = int(TRACK_MM / SPEED_MM_S * RATE_HZ)
    out = []
    for k in range(seq0, seq0 + n):
        tr, i = divmod(k, per_track)
        x = i / per_track * TRACK_MM
        if tr % 2:
            x = TRACK_MM - x
        w = math.radians((30.0 + STEP_DEG * tr + 0.002 * x) % 360.0)
        out.append(make_pose(t_s=t0 + k / RATE_HZ, seq=k, omega_rad=w, alpha_rad=0.0 if tr % 2 == 0 else math.pi,
                             omega_std_rad=math.radians(0.25), alpha_std_rad=math.radians(1.2), radius_m=0.2535,
                             quality="ok", axial_m=x * 1e-3, encoder_ticks=int(x * 20), scanning=True, track=tr + 1,
                             rates_hz={"s0": 1600.0, "s1": 1600.0, "pose": 100.0}))
    return out


def _child_cpu(args: list[str], one_core: bool) -> tuple[float, float, int]:
    """(wall s, CPU s, return code) of a child process."""
    cmd = list(args)
    if one_core and shutil.which("taskset"):
        cmd = ["taskset", "-c", "0", *cmd]
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    rc = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True).returncode
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return wall, cpu, rc


def bench_export(hours: float, work: Path) -> list[tuple[str, str, str]]:
    from cpe_service.config import load_config, write_config
    from cpe_service.records import PoseWriter, read_poses
    from cpe_service.report.nde import GridSnapshot, load_validators, write_nde
    from cpe_service.report.plot import coverage_from_poses

    n = int(hours * 3600 * RATE_HZ)
    poses = synthetic_poses(n)
    jsonl = work / "hour.jsonl"
    with PoseWriter(jsonl) as w:
        w.write(poses)
    cfg_path = work / "c.toml"
    write_config({"pipe": {"od_mm": 507.0, "wall_mm": 12.7}}, cfg_path)
    cfg = load_config(cfg_path)
    load_validators()  # fills the validator cache, as any earlier run would have
    rows = [("poses", f"{n:,}", f"{jsonl.stat().st_size / 1e6:.0f} MB of JSON Lines")]
    wall, cpu, rc = _child_cpu([sys.executable, "-m", "cpe_service", "export", str(jsonl), "--config", str(cfg_path),
                                "-o", str(work / "cli.nde")], one_core=True)
    rows.append(("`cpe export` (new process, one core)", f"{wall:.2f} s wall", f"{cpu:.2f} s CPU, exit {rc}"))
    t = time.process_time()
    back = list(read_poses(jsonl))
    t_read = time.process_time() - t
    t = time.process_time()
    grid = GridSnapshot.from_map(coverage_from_poses(back, cfg))
    t_cov = time.process_time() - t
    t = time.process_time()
    write_nde(work / "stage.nde", back, cfg, grid)
    t_write = time.process_time() - t
    rows += [
        (f"  read the JSON Lines ({read_poses_parser()})", f"{t_read:.2f} s CPU", ""),
        ("  coverage from the poses (grid)", f"{t_cov:.2f} s CPU", f"{grid.counts.shape[1]} x {grid.counts.shape[0]} cells"),
        ("  write the .nde (columns, HDF5, validation)", f"{t_write:.2f} s CPU",
         f"{(work / 'stage.nde').stat().st_size / 1e6:.1f} MB file"),
    ]
    return rows


_LIVE_CHILD = r"""
import json, math, resource, sys, time
sys.path.insert(0, sys.argv[1])
from benchmarks.nde import synthetic_poses
from cpe_service.config import load_config
from cpe_service.coverage import CoverageMap
mode, seconds, big, path = sys.argv[2], float(sys.argv[3]), sys.argv[4] == "big", sys.argv[5]
cfg = load_config(None, ["pipe.wall_mm=12.7"])
cmap = CoverageMap(cfg)
seq0 = 0
if big:  # late in a session: 10 m^2 painted (a coarse raster, 0.2 s steps), then the live hour goes on
    pre = synthetic_poses(int(3600 * 100))[::20]
    for p in pre:
        p["t_s"] = p["seq"] / 100.0
    cmap.update(pre, [])
    seq0 = pre[-1]["seq"] + 1
poses = synthetic_poses(int(seconds * 100) + 100, t0=0.0, seq0=seq0)
writer = None
if mode == "nde":
    from cpe_service.report.nde.live import LiveNdeWriter
    writer = LiveNdeWriter(path, cfg)
r0 = resource.getrusage(resource.RUSAGE_SELF); t0 = time.monotonic(); i = 0; batch = []
next_cov = t0
while time.monotonic() - t0 < seconds:
    due = int((time.monotonic() - t0) * 100)
    out = poses[i:due]; i = max(i, due)
    if out:
        if writer is not None:
            writer.add_poses(out)
        batch += out
    now = time.monotonic()
    if now >= next_cov and batch:  # the daemon paints in 0.1 s batches and publishes coverage at <= 2 Hz
        cmap.update(batch, []); batch = []
        next_cov = now + 0.5
        rec = cmap.record()
        if writer is not None:
            writer.add_coverage(rec, cmap)
    time.sleep(0.005)
if writer is not None:
    writer.close()
r1 = resource.getrusage(resource.RUSAGE_SELF)
print(json.dumps({"cpu_s": (r1.ru_utime - r0.ru_utime) + (r1.ru_stime - r0.ru_stime),
                  "wall_s": time.monotonic() - t0, "poses": i,
                  "counters": writer.counters if writer is not None else None}))
"""


def bench_live(seconds: float, work: Path) -> list[tuple[str, str, str]]:
    rows = []
    for big in (False, True):
        res = {}
        for mode in ("plain", "nde"):
            out = subprocess.run([sys.executable, "-c", _LIVE_CHILD, str(ROOT), mode, str(seconds),
                                  "big" if big else "small", str(work / f"live_{mode}_{big}.nde")],
                                 cwd=ROOT, capture_output=True, text=True)
            if out.returncode != 0:
                raise RuntimeError(out.stderr[-2000:])
            res[mode] = json.loads(out.stdout.strip().splitlines()[-1])
        extra = res["nde"]["cpu_s"] - res["plain"]["cpu_s"]
        share = 100.0 * extra / res["nde"]["wall_s"]
        label = "late in a session (10 m^2 covered)" if big else "start of a session"
        c = res["nde"]["counters"]
        rows.append((f"live at 100 Hz, {label}", f"{share:+.2f} % of a core",
                     f"{extra:.2f} s CPU over {res['nde']['wall_s']:.0f} s; loop alone {res['plain']['cpu_s']:.2f} s; "
                     f"{c['poses']} poses, {c['flushes']} flushes, {c['dropped_poses']} dropped"))
    return rows


def read_poses_parser() -> str:
    from cpe_service.records import _fast_loads

    return f"{_fast_loads().__module__}.loads"


def _table(rows: list[tuple[str, str, str]]) -> str:
    lines = ["| measure | value | detail |", "|---|---|---|"]
    lines += [f"| {a} | {b} | {c} |" for a, b, c in rows]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--hours", type=float, default=1.0, help="hours of poses at 100 Hz to export (default 1)")
    ap.add_argument("--live-s", type=float, default=30.0, help="seconds of live writing per case (default 30)")
    a = ap.parse_args(argv)
    load = os.getloadavg()
    print(f"# benchmarks/nde.py: {os.cpu_count()} CPUs, load average {load[0]:.2f} {load[1]:.2f} {load[2]:.2f}")
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        rows = bench_export(a.hours, work)
        print("\n## Export (goal: <= 5 s on one core)\n")
        print(_table(rows))
        if a.live_s > 0:
            rows = bench_live(a.live_s, work)
            print("\n## Live writing (goal: <= 2 % of one core)\n")
            print(_table(rows))
    return 0


if __name__ == "__main__":
    sys.exit(main())
