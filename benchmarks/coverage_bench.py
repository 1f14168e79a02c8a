"""Coverage map throughput and memory: is 100 poses/s a small fraction of a core?

Feeds synthetic axial tracks (the test generator) at 1 m/s, 100 poses/s, in
batches of 1, 10 and 100 poses (the engine hands over whatever a read
produced), and times ``update``, ``record`` and ``grid_payload`` on a 10 m x
full-circumference scan.  Prints tables; run ``python benchmarks/coverage_bench.py``.
"""

from __future__ import annotations

import math
import sys
import time
import tracemalloc
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from cpe_service.config import config_from_dict  # noqa: E402
from cpe_service.coverage import CoverageMap  # noqa: E402
from tests.coverage_synth import TrackSpec, feed, scan  # noqa: E402


def _scan(n_tracks: int, length_mm: float, od_mm: float):
    step = 360.0 / n_tracks
    specs = [TrackSpec(k * step, 1.0, 0.0, length_mm, backward=k % 2 == 1) for k in range(n_tracks)]
    return scan(specs, od_mm=od_mm, speed_mps=1.0, rate_hz=100.0)


def main() -> None:
    od = 1600.0 / math.pi
    cfg = config_from_dict({"pipe": {"od_mm": od}})
    poses, events = _scan(20, 10_000.0, od)
    print(f"scan: 20 axial tracks x 10 m round a {od:.1f} mm pipe (1600 mm circumference), "
          f"{len(poses)} poses at 100 poses/s, 1 m/s\n")
    print(f"{'batch':>6} {'us/pose':>9} {'core share at 100 poses/s':>27}")
    for batch in (1, 10, 100):
        cmap = CoverageMap(cfg)
        t0 = time.perf_counter()
        feed(cmap, poses, events, batch=batch)
        el = time.perf_counter() - t0
        per = el / len(poses)
        print(f"{batch:>6} {per * 1e6:>9.1f} {per * 100 * 100:>26.2f}%")
    print()
    tracemalloc.start()
    cmap = CoverageMap(cfg)
    feed(cmap, poses, events, batch=10)
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    t0 = time.perf_counter()
    rec = cmap.record()
    t_rec = time.perf_counter() - t0
    t0 = time.perf_counter()
    payload = cmap.grid_payload()
    t_grid = time.perf_counter() - t0
    print(f"{'quantity':<34} {'value':>12}")
    print(f"{'grid cells (rows x cols)':<34} {cmap.grid.n_rows:>5} x {cmap.grid.painted_cols()[1] - cmap.grid.painted_cols()[0]:>4}")
    print(f"{'grid bytes':<34} {cmap.grid.nbytes / 1e6:>9.2f} MB")
    print(f"{'peak traced memory while feeding':<34} {peak / 1e6:>9.2f} MB")
    print(f"{'record() time':<34} {t_rec * 1e3:>9.1f} ms")
    print(f"{'grid_payload() time':<34} {t_grid * 1e3:>9.1f} ms")
    print(f"{'grid payload bitmap (base64)':<34} {len(payload['bitmap']) / 1e3:>9.1f} kB")
    print(f"{'covered fraction':<34} {rec['covered_fraction']:>12.4f}")
    print(f"{'gaps':<34} {len(rec['gaps']):>12d}")


if __name__ == "__main__":
    main()
