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
import time
from dataclasses import replace

import numpy as np

from sim.montecarlo import CASES, THESIS_STD_MM, StudyParams, build_path, run_study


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
    dr_std: dict[str, float] = {}
    path_m: dict[str, float] = {}
    for case in CASES:
        t0 = time.perf_counter()
        dr = run_study(case, args.trials, args.seed, with_angles=False, params=params)
        ekf = run_study(case, args.trials, args.seed, with_angles=True, params=params)
        elapsed = time.perf_counter() - t0
        total += elapsed
        path = build_path(case, params)
        length_m = float(np.abs(path.wheel_m_s.sum(axis=1)).sum() * 0.5 * params.dt_s)
        th_dr, th_ekf = THESIS_STD_MM[case]
        dr_std[case] = dr.std_mm
        path_m[case] = length_m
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
    print()
    print("Not reproduced, and why:")
    print("  10rev DR: white wheel-speed noise makes the heading a random walk, so the cross-track")
    ratio = dr_std["10rev"] / dr_std["1rev"]
    print("    error grows as length^1.5 and 10x the path gives ~31x the 1-rev std")
    print(f"    (ours {ratio:.1f}x).", end=" ")
    print("The thesis's 132.06/7.08 = 18.7x needs the wheelbase to be ~2x the")
    print("    circumference (checked by simulation), which no crawler has: no physical")
    print("    (r, v, b) gives both rows.")
    # the same path length driven straight (one revolution of a pipe that long around)
    straight = run_study(
        "1rev",
        args.trials,
        args.seed,
        with_angles=False,
        params=replace(params, pipe_radius_m=path_m["raster"] / (2 * math.pi)),
    )
    print("  raster DR: in a boustrophedon the cross-track error of a heading error reverses")
    print("    with each pass and largely cancels (the raster's path driven straight gives")
    print(f"    {straight.std_mm:.2f} mm DR std, ours {dr_std['raster']:.2f} mm); the thesis's"
          " 62.22 mm (8.8x its")
    print("    1-rev value) implies a path we cannot infer from the text (its fig. 6.13 is not")
    print("    in our copy).")
    print("  EKF rows: the angles bound omega and alpha, only the axial drift remains; 1 and")
    print("    10 rev agree within ~10 %; the raster EKF is about half the thesis's value with")
    print("    8 passes (~30 passes would reach 5.4 mm).")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
