"""``cpe process`` speed as a multiple of real time at 2 x 200 Hz and 2 x 1600 Hz (issue 5, items 4 and 10).

Run: ``python benchmarks/throughput.py [--scenario NAME] [--duration S] [--repeat N]``

For each output data rate a capture of the scenario (both sensors at that
rate) is simulated, then fed through ``cpe_service.engine.Engine`` in 64 KiB
chunks, as ``cpe process`` reads a file.  The table gives the capture's
length, its raw sample rate, the wall and CPU time of the best of ``--repeat``
runs, the speed as a multiple of real time, and the share of one core that
processing the stream in real time takes (CPU time / capture duration; goal
<= 25 % at 2 x 1600 Hz, judged on the Engine row).  Decoding alone
(``drivers.protocol.Decoder``) is a row of its own so the estimator's share
can be read off, and the whole ``cpe process`` command (reading the file,
writing .jsonl) is one too.  Timing is printed, never asserted.
"""

from __future__ import annotations

import argparse
import platform
import tempfile
import time
from pathlib import Path

import _common as bc

GOAL_CPU_SHARE_1600 = 0.25


def _time(fn, repeat: int) -> tuple[float, float, object]:
    best_wall = best_cpu = float("inf")
    result = None
    for _ in range(repeat):
        w0, c0 = time.perf_counter(), time.process_time()
        result = fn()
        best_wall = min(best_wall, time.perf_counter() - w0)
        best_cpu = min(best_cpu, time.process_time() - c0)
    return best_wall, best_cpu, result


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenario", default="axial-tracks", help="scenario to simulate (default axial-tracks)")
    parser.add_argument("--duration", type=float, default=60.0, help="capture length in s (default 60)")
    parser.add_argument("--repeat", type=int, default=3, help="runs per rate; the best counts (default 3)")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)

    import sim
    from cpe_service.cli import main as cli_main
    from cpe_service.config import config_from_dict, dumps_toml
    from drivers.protocol import Decoder

    rows = []
    verdict = []
    for odr in (200.0, 1600.0):
        res = sim.simulate(args.scenario, seed=args.seed, duration_s=args.duration, odr_hz=odr)
        cfg = config_from_dict(res.config)
        dur = float(res.truth["t_s"][-1] - res.truth["t_s"][0])
        size_mb = len(res.capture) / 1e6

        def decode(data=res.capture):
            dec = Decoder()
            n = 0
            for i in range(0, len(data), 65536):
                n += len(dec.feed(data[i : i + 65536]))
            return n

        wall_d, cpu_d, n_rec = _time(decode, args.repeat)
        rows.append([f"decode only, 2 x {odr:g} Hz", dur, size_mb, n_rec, wall_d, cpu_d, dur / wall_d,
                     100.0 * cpu_d / dur, ""])
        wall, cpu, out = _time(lambda data=res.capture, c=cfg: bc.run_engine(data, c), args.repeat)
        poses = out[0]
        share = cpu / dur
        mark = ""
        if odr == 1600.0:
            mark = "PASS" if share <= GOAL_CPU_SHARE_1600 else "MISS"
            verdict.append(f"2 x 1600 Hz: {100 * share:.1f} % of one core (goal <= {100 * GOAL_CPU_SHARE_1600:.0f} %) {mark}")
        rows.append([f"Engine, 2 x {odr:g} Hz", dur, size_mb, len(poses), wall, cpu, dur / wall,
                     100.0 * share, mark])
        with tempfile.TemporaryDirectory() as tmp:
            cap = Path(tmp) / "capture.bin"
            cap.write_bytes(res.capture)
            conf = Path(tmp) / "cpe.toml"
            conf.write_text(dumps_toml(res.config), encoding="utf-8")
            argv_p = ["process", str(cap), "--config", str(conf), "-o", str(Path(tmp) / "poses.jsonl"),
                      "--no-progress"]
            wall_c, cpu_c, rc = _time(lambda a=argv_p: cli_main(a), args.repeat)
            n_lines = sum(1 for _ in open(Path(tmp) / "poses.jsonl", encoding="utf-8"))
        rows.append([f"cpe process CLI (.jsonl), 2 x {odr:g} Hz", dur, size_mb, n_lines if rc == 0 else f"rc {rc}",
                     wall_c, cpu_c, dur / wall_c, 100.0 * cpu_c / dur, ""])

    print(f"Throughput of the Engine (cpe process path), scenario {args.scenario}, best of {args.repeat}, "
          f"{platform.python_implementation()} {platform.python_version()} on {platform.machine()}")
    print(bc.table(
        ["pipeline", "capture s", "MB", "records/poses", "wall s", "cpu s", "x real time", "% of one core", ""],
        rows,
    ))
    for v in verdict:
        print(v)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
