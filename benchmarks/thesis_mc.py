"""The thesis's Monte Carlo study (ch. 6, tables 6.1-6.3): our numbers beside the thesis's.

Run: ``python benchmarks/thesis_mc.py [--trials N] [--seed S]``

Prints, per case, the standard deviation of the end-point error along the surface (eq. 6.40)
for dead reckoning from the wheel encoders and for the EKF that also fuses the accelerometer's
omega and alpha, next to the thesis's values, and the wall time of each case; then the
parameters, stated and chosen.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from sim.montecarlo import CASES, THESIS_STD_MM, StudyParams, build_path, run_study  # noqa: E402


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--trials", type=int, default=10000, help="trials per case (default 10000)")
    parser.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    args = parser.parse_args(argv)

    params = StudyParams()
    print(f"Thesis ch. 6 Monte Carlo, {args.trials} trials per case, seed {args.seed}")
    print("std of e = sqrt(r^2 dOmega^2 + dY^2) at the end point (eq. 6.40), mm")
    print()
    header = (
        f"{'case':<8}{'trials':>8}{'steps':>7}{'path m':>8}"
        f"{'DR std':>9}{'thesis':>8}{'EKF std':>9}{'thesis':>8}{'runtime s':>11}"
    )
    print(header)
    print("-" * len(header))
    total = 0.0
    for case in CASES:
        t0 = time.perf_counter()
        dr = run_study(case, args.trials, args.seed, with_angles=False, params=params)
        ekf = run_study(case, args.trials, args.seed, with_angles=True, params=params)
        elapsed = time.perf_counter() - t0
        total += elapsed
        path = build_path(case, params)
        length_m = float(sum(abs(path.wheel_m_s.sum(axis=1))) * 0.5 * params.dt_s)
        th_dr, th_ekf = THESIS_STD_MM[case]
        print(
            f"{case:<8}{args.trials:>8}{dr.steps:>7}{length_m:>8.2f}"
            f"{dr.std_mm:>9.2f}{th_dr:>8.2f}{ekf.std_mm:>9.2f}{th_ekf:>8.2f}{elapsed:>11.2f}"
        )
    print("-" * len(header))
    print(f"{'total':<8}{'':>8}{'':>7}{'':>8}{'':>9}{'':>8}{'':>9}{'':>8}{total:>11.2f}")
    print()
    print("Stated by the thesis:")
    print(f"  rate                 {params.rate_hz:g} Hz (encoders and angles every step)")
    print(f"  sigma_enc            {params.sigma_enc_m_s * 1e3:g} mm/s per wheel")
    print(f"  sigma_angle          {math.degrees(params.sigma_angle_rad):g} deg (omega and alpha)")
    print(f"  raster               quarter circumference per pass, "
          f"{params.raster_pitch_m * 1e3:g} mm between passes")
    print("Not stated, chosen here:")
    print(f"  pipe radius          {params.pipe_radius_m * 1e3:g} mm "
          f"(OD {2 * params.pipe_radius_m * 1e3:g} mm, the thesis's ch. 5 rig pipe)")
    print(f"  speed                {params.speed_m_s * 1e3:g} mm/s")
    print(f"  wheelbase            {params.wheelbase_m * 1e3:g} mm")
    print(f"  raster passes        {params.raster_passes} "
          f"(boustrophedon, {(params.raster_passes - 1) * params.raster_pitch_m * 1e3:g} mm "
          f"axially x {math.pi * params.pipe_radius_m / 2 * 1e3:.0f} mm of arc)")
    print(f"  turns                on the spot at {math.degrees(params.turn_rate_rad_s):g} deg/s")
    print("  start                12:00, heading -90 deg (toward increasing omega), pose known")
    print("  error statistic      sample std (ddof=1) of e over trials")
    print("Speed and wheelbase were fitted on a coarse grid to table 6.1 (1 rev); the other")
    print("rows are predictions with the same parameters.")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
