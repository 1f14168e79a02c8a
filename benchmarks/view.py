"""The live view's goals (issue 13), measured in a real browser (headless Debian chromium).

Two scenarios, each: a publisher, ``cpe view PROBE`` (its own interpreter) and one
page open in Chromium, warmed up, then measured for ``--seconds``:

* ``axial-tracks``: the real daemon (``cpe run``) on the simulated axial-tracks scan,
  100 poses/s;
* ``10m-full``: a 10 m x full-circumference session -- the real coverage map
  (:class:`cpe_service.coverage.CoverageMap`) filled with 20 drifting 10 m tracks
  (tests/coverage_synth.py), served by the real :class:`Publisher` (records, grid
  queryable) while a probe goes on painting a 21st track at 100 poses/s, so the
  2 Hz grid the page redraws is 319 x 2000 cells.

Measured:

* publication -> drawn: for each animation frame that draws a new pose, the page
  records now - the pose's ``stamp_ns`` (same host clock; ``window.cpeView.stats``);
* frames: the intervals between animation frames (an injected requestAnimationFrame
  recorder) and the browser's long tasks (> 50 ms, PerformanceObserver);
* ``cpe view``'s CPU (utime + stime from /proc over the window, % of one core) and
  resident memory (VmRSS sampled every 0.5 s, and VmHWM).

Timing is never asserted (shared, noisy machines): this prints a table.
Usage: ``python benchmarks/view.py [--seconds 30] [--scenario axial-tracks|10m-full|all]``.
"""

from __future__ import annotations

import argparse
import math
import os
import signal
import sys
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from tests.browser_support import chromium, start_view, wait_for  # noqa: E402
from tests.stream_support import free_port, spawn, stop  # noqa: E402

GOALS = {"latency_p99_ms": 100.0, "frame_max_ms": 50.0, "cpu_pct": 5.0, "rss_mb": 80.0}

_FRAME_RECORDER = """
window.__frames = []; window.__long = [];
let last = performance.now();
function tick(t) { window.__frames.push(t - last); last = t; requestAnimationFrame(tick); }
requestAnimationFrame(tick);
try { new PerformanceObserver((l) => { for (const e of l.getEntries()) window.__long.push(e.duration); })
      .observe({ type: 'longtask', buffered: false }); } catch (e) { window.__long = null; }
"""


# --------------------------------------------------------------------------- the 10 m publisher


def serve_big(port: int, probe: str) -> int:
    """A 10 m x full-circumference coverage session on a real Publisher, a 21st track painted live."""
    import numpy as np

    from cpe_service.config import load_config
    from cpe_service.contact.geometry import clock_string
    from cpe_service.coverage import CoverageMap
    from cpe_service.service.publisher import Publisher
    from cpe_service.service.zenoh_config import open_session
    from tests.coverage_synth import TrackSpec, scan

    od = 507.0
    r = od / 2
    config = load_config(None)
    rng = np.random.default_rng(13)
    step = math.degrees(78.0 / r)  # 90 mm footprint, ~12 mm nominal overlap
    specs = [
        TrackSpec(omega0_deg=k * step, drift_deg_per_m=float(rng.uniform(0.3, 1.2)), axial_min_mm=0.0,
                  axial_max_mm=10_000.0, backward=bool(k % 2))
        for k in range(20)
    ]
    poses, events = scan(specs, od_mm=od, speed_mps=1.0, boundary="index")
    cmap = CoverageMap(config)
    cmap.update(poses, events)
    lock = threading.Lock()
    stop_flag = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop_flag.set())
    session = open_session({"listen": [f"tcp/127.0.0.1:{port}"]})

    def grid():
        with lock:
            return cmap.grid_payload()

    pub = Publisher(session, probe, on_control=lambda c, a: {}, grid=grid)
    try:
        print("ready", flush=True)
        t0 = time.monotonic()
        t_dev = poses[-1]["t_s"] + 2.0
        seq = 0
        next_status = 0.0
        omega0 = 20 * step + 3.0
        with lock:
            cmap.update([], [{"t_s": t_dev, "event": "index"}])
        while not stop_flag.wait(0.01):
            seq += 1
            t = time.monotonic() - t0
            axial = (100.0 * t) % 10_000.0  # 0.1 m/s along the pipe
            omega = (omega0 + 0.8 * axial / 1000.0) % 360.0
            pose = {
                "t_s": round(t_dev + t, 4), "stamp_ns": time.time_ns(), "seq": seq, "omega_deg": omega,
                "alpha_deg": 0.0, "omega_std_deg": 0.15, "alpha_std_deg": 0.5, "clock": clock_string(omega),
                "axial_mm": axial, "arc_mm": math.radians(omega) * r, "encoder_ticks": int(axial * 20),
                "quality": "ok", "flags": [], "on_pipe": True, "scanning": True, "track": 21,
            }
            pub.publish_poses([pose])
            with lock:
                cmap.update([pose], [])
                if pub.coverage_due():
                    pub.publish_coverage(cmap.record())
            if time.monotonic() >= next_status:
                next_status = time.monotonic() + 1.0
                pub.publish_status({
                    "device": {"url": "synthetic:10m", "state": "connected"},
                    "view": {"footprint_width_mm": 90.0, "footprint_offset_mm": [0.0, 0.0], "pipe_od_mm": od,
                             "clock_view": "downstream"},
                })
    finally:
        pub.close()
        session.close()
    return 0


# --------------------------------------------------------------------------- measuring


def _proc_cpu_s(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def _proc_mem_mb(pid: int) -> tuple[float, float]:
    vals = {}
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith(("VmRSS", "VmHWM")):
            k, v = line.split(":")
            vals[k] = int(v.split()[0]) / 1024
    return vals["VmRSS"], vals["VmHWM"]


def _pct(xs: list[float], q: float) -> float:
    if not xs:
        return math.nan
    s = sorted(xs)
    return s[min(len(s) - 1, int(math.ceil(q / 100 * len(s))) - 1)]


def measure(name: str, publisher: list[str], probe: str, seconds: float, warm_s: float, driver) -> dict:
    zport, hport = free_port(), free_port()
    procs = []
    try:
        daemon = "cpe_service" in publisher  # cpe run, else the synthetic 10 m publisher
        pub = spawn(publisher + (["--listen", f"tcp/127.0.0.1:{zport}"] if daemon else [str(zport)]))
        procs.append(pub)
        if not daemon:
            assert pub.stdout.readline().strip() == "ready", pub.stderr.read()
        view, url = start_view([probe, "--connect", f"tcp/127.0.0.1:{zport}", "--listen", f"127.0.0.1:{hport}"])
        procs.append(view)
        driver.get(url)
        wait_for(driver, "return document.getElementById('omega').dataset.seq", 30)
        time.sleep(warm_s)
        driver.execute_script(_FRAME_RECORDER)
        driver.execute_script("const s = window.cpeView.stats; s.latenciesMs.length = 0; s.frameWorkMs.length = 0;"
                              " s.messageMs.length = 0; window.__n0 = s.received;")
        cpu0, t0 = _proc_cpu_s(view.pid), time.monotonic()
        rss = []
        while time.monotonic() - t0 < seconds:
            rss.append(_proc_mem_mb(view.pid)[0])
            time.sleep(0.5)
        cpu1, t1 = _proc_cpu_s(view.pid), time.monotonic()
        hwm = _proc_mem_mb(view.pid)[1]
        out = driver.execute_script(
            "return {lat: window.cpeView.stats.latenciesMs.slice(), frames: window.__frames.slice(1),"
            " work: window.cpeView.stats.frameWorkMs.slice(), msg: window.cpeView.stats.messageMs.slice(),"
            " long: window.__long, n: window.cpeView.stats.received - window.__n0,"
            " cells: document.getElementById('map-cells').dataset.coveredCells || '0'};"
        )
    finally:
        for p in procs[::-1]:
            stop(p)
            for f in (p.stdout, p.stderr):
                if f:
                    f.close()
    lat, frames = out["lat"], out["frames"]
    return {
        "scenario": name,
        "poses_hz": out["n"] / (t1 - t0),
        "lat_p50": _pct(lat, 50), "lat_p99": _pct(lat, 99), "lat_max": max(lat) if lat else math.nan, "drawn": len(lat),
        "frames": len(frames), "frame_p99": _pct(frames, 99), "frame_max": max(frames) if frames else math.nan,
        "frames_over_50": sum(f > 50 for f in frames),
        "work_p99": _pct(out["work"], 99), "work_max": max(out["work"], default=math.nan),
        "msg_max": max(out["msg"], default=math.nan),
        "long_tasks": None if out["long"] is None else len(out["long"]),
        "long_max": max(out["long"]) if out["long"] else 0.0,
        "cpu_pct": 100 * (cpu1 - cpu0) / (t1 - t0),
        "rss_mean": sum(rss) / len(rss), "rss_max": max(rss), "rss_hwm": hwm,
        "cells": int(out["cells"]),
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seconds", type=float, default=30.0, help="measured window per scenario (default 30)")
    ap.add_argument("--warm", type=float, default=5.0, help="seconds before measuring (default 5)")
    ap.add_argument("--scenario", default="all", choices=["axial-tracks", "10m-full", "all"])
    ap.add_argument("--serve-big", type=int, metavar="PORT", help=argparse.SUPPRESS)
    ap.add_argument("--probe", default="bench-10m", help=argparse.SUPPRESS)
    a = ap.parse_args(argv)
    if a.serve_big:
        return serve_big(a.serve_big, a.probe)

    scenarios = {
        "axial-tracks": ([sys.executable, "-m", "cpe_service", "run", "--probe-id", "bench-sim"], "bench-sim"),
        "10m-full": ([sys.executable, str(Path(__file__).resolve()), "--probe", "bench-10m", "--serve-big"], "bench-10m"),
    }
    chosen = list(scenarios) if a.scenario == "all" else [a.scenario]
    driver = chromium()
    rows = []
    try:
        for name in chosen:
            cmd, probe = scenarios[name]
            rows.append(measure(name, cmd, probe, a.seconds, a.warm, driver))
    finally:
        driver.quit()
    load = os.getloadavg()
    print(f"\ncpe view, one page in headless Chromium; {a.seconds:g} s measured per scenario; "
          f"load average {load[0]:.2f} {load[1]:.2f} {load[2]:.2f} on {os.cpu_count()} cores")
    print()
    print("| scenario | poses/s to the page | publication->drawn p50 / p99 / max ms | frames | frame interval p99 / max ms | intervals > 50 ms | long tasks (max ms) | page script per frame p99 / max ms | per message max ms | cpe view CPU % of a core | cpe view RSS mean / max / peak MB | covered cells drawn |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        lt = "n/a" if r["long_tasks"] is None else f"{r['long_tasks']} ({r['long_max']:.0f})"
        print(f"| {r['scenario']} | {r['poses_hz']:.1f} | {r['lat_p50']:.1f} / {r['lat_p99']:.1f} / {r['lat_max']:.1f} "
              f"| {r['frames']} | {r['frame_p99']:.1f} / {r['frame_max']:.1f} | {r['frames_over_50']} | {lt} "
              f"| {r['work_p99']:.1f} / {r['work_max']:.1f} | {r['msg_max']:.1f} "
              f"| {r['cpu_pct']:.1f} | {r['rss_mean']:.1f} / {r['rss_max']:.1f} / {r['rss_hwm']:.1f} | {r['cells']} |")
    print()
    print(f"goals: p99 <= {GOALS['latency_p99_ms']:g} ms; no frame over {GOALS['frame_max_ms']:g} ms; "
          f"cpe view <= {GOALS['cpu_pct']:g} % of a core and <= {GOALS['rss_mb']:g} MB resident with one page open")
    for r in rows:
        verdict = {
            "latency": r["lat_p99"] <= GOALS["latency_p99_ms"],
            "frames": r["frame_max"] <= GOALS["frame_max_ms"],
            "cpu": r["cpu_pct"] <= GOALS["cpu_pct"],
            "memory": r["rss_hwm"] <= GOALS["rss_mb"],
        }
        print(f"  {r['scenario']}: " + ", ".join(f"{k} {'met' if v else 'MISSED'}" for k, v in verdict.items()))
    return 0


if __name__ == "__main__":
    sys.exit(main())
