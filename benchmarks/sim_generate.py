"""Simulator speed: seconds of wall time to generate a capture of every scenario.

Usage: ``python benchmarks/sim_generate.py [--duration 60] [--scenario NAME ...]``.
Prints one row per scenario: simulated seconds, wall seconds, real-time factor,
bytes, IMU samples (2 sensors), and the same for an oval pipe (numerical contacts).
Timing is printed, never asserted.
"""

from __future__ import annotations

import argparse
import time

import _common as bc  # noqa: F401  (puts the repository on sys.path)
from _common import table


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=60.0, help="simulated seconds (default 60)")
    parser.add_argument("--scenario", action="append", help="scenario (repeatable; default all)")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)

    import sim

    rows = []
    names = args.scenario or list(sim.SCENARIOS)
    for name in names:
        for label, params in (("round", {}), ("oval 4 %", {"ovality": 0.04})):
            if name == "calibration" and params:
                continue  # off the pipe: no contacts to solve
            t0 = time.perf_counter()
            res = sim.simulate(name, seed=args.seed, duration_s=args.duration, **params)
            wall = time.perf_counter() - t0
            n_imu = 2 * len(res.truth["t_s"])
            rows.append([name, label, res.meta["duration_s"], wall, res.meta["duration_s"] / wall, len(res.capture), n_imu])
    print(f"Simulator generation speed, {args.duration:g} s per scenario, 2 x 200 Hz, seed {args.seed}")
    print(table(["scenario", "pipe", "sim s", "wall s", "x real time", "bytes", "IMU samples"], rows))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
