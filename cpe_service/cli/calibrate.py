"""``cpe calibrate``: accelerometer bias, scale, misalignment and the S1 mount
from a capture of the probe held still in a dozen orientations.

Without ``--config`` the output holds only the ``[sensors.s0]`` and
``[sensors.s1]`` calibration keys (a valid configuration by itself, with
every other key at its default): copy those sections into your configuration.
With ``--config cpe.toml`` the output is the complete configuration (the
file's keys merged with the defaults) with the calibration keys replaced, so
it can be used directly: ``cpe process CAPTURE --config calibration.toml``.
"""

from __future__ import annotations

import argparse
import sys
from datetime import datetime, timezone
from pathlib import Path

from .args import add_config

COMMAND = "calibrate"
HELP = "fit accelerometer bias/scale/misalignment and the S1 mount from a still-orientation capture"
DESCRIPTION = (
    "Fit each accelerometer's bias, scale and misalignment (|f| = g over still segments) and the S1 mount "
    "relative to S0 (Wahba's problem) from a raw capture of the probe held still for 2 s or more in a dozen "
    "orientations (each face up and each face down, and some tilted in between). "
    "`cpe sim calibration -o cal.bin` makes such a capture. Without --config the output holds only the "
    "[sensors.s0]/[sensors.s1] keys to merge into your configuration; with --config it is the complete "
    "configuration with those keys replaced."
)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("capture", metavar="CAPTURE", help="raw capture (CPE serial protocol bytes)")
    parser.add_argument("-o", "--output", metavar="FILE", required=True, help="calibration TOML to write")
    add_config(parser)
    parser.add_argument(
        "--min-still-s", type=float, default=1.0, metavar="S", help="shortest still segment used (default 1.0 s)"
    )
    parser.add_argument(
        "--mount-tolerance-deg", type=float, default=None, metavar="DEG",
        help="how far (1-sigma per axis) the sensors may sit from their mounts in the probe body, which a capture "
        "off the pipe cannot measure; written as sensors.sN.mount_std_deg for the filter to carry "
        "(default 1.0 deg: a board in a housing; 0 if the mounts were measured on a jig)",
    )


def _vec(v) -> str:
    return "[" + ", ".join(f"{x:+.4f}" for x in v) + "]"


def run(args: argparse.Namespace) -> int:
    import numpy as np

    from ..config import config_from_dict, dumps_toml, load_config
    from ..errors import ConfigurationError
    from ..estimation import calibration as calmod

    # An absolute path, so that relative paths inside it (device.url = "file:...") stay right wherever -o writes.
    config = load_config(Path(args.config).resolve() if args.config else None, args.overrides)
    if args.min_still_s <= 0:
        raise ConfigurationError(f"--min-still-s must be > 0, got {args.min_still_s:g}")
    tol = calmod.MOUNT_TOLERANCE_DEG if args.mount_tolerance_deg is None else float(args.mount_tolerance_deg)
    if not 0.0 <= tol <= 10.0:
        raise ConfigurationError(f"--mount-tolerance-deg must be between 0 and 10 deg, got {tol:g}")
    path = Path(args.capture)
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise ConfigurationError(f"cannot read capture {path}: {exc.strerror or exc}") from exc

    series = calmod.read_imu(data)
    g = config.gravity
    cal = calmod.calibrate(series, g=g, mount_s0=config.sensors["s0"].mount, min_still_s=args.min_still_s)

    out = sys.stdout
    print(f"{path}: {len(cal.intervals)} still segments", file=out)
    for name, fit in cal.sensors.items():
        before, after = fit.residual_before_mps2, fit.residual_after_mps2
        print(f"\n[{name}] {len(series[name])} samples, {fit.n_orientations} distinct orientations", file=out)
        print(
            f"  | |f| - g |  before: rms {np.sqrt(np.mean(before**2)):.4f}  max {np.max(np.abs(before)):.4f} m/s^2"
            f"   after: rms {np.sqrt(np.mean(after**2)):.4f}  max {np.max(np.abs(after)):.4f} m/s^2",
            file=out,
        )
        print(f"  bias (x, y, z)     {_vec(fit.bias_mps2)} m/s^2", file=out)
        print(f"  scale - 1 (x, y, z) {_vec((fit.scale - 1.0) * 1e3)} x 1e-3", file=out)
        if fit.full:
            print(f"  misalignment (xy, xz, yz) {_vec(fit.misalignment * 1e3)} x 1e-3", file=out)
        else:
            print(
                f"  misalignment not fitted: {fit.n_orientations} orientations (need {calmod.MIN_ORIENTATIONS_FULL} "
                "or more well spread ones for it)",
                file=out,
            )
        gb = cal.gyro_bias_rps.get(name)
        if gb is not None:
            print(f"  gyro mean at rest  {_vec(np.degrees(gb))} deg/s (not written)", file=out)
    if cal.mount_s1 is not None:
        roll, pitch, yaw = calmod.rpy_deg(cal.mount_s1)
        conf = config.sensors["s1"].mount
        diff = calmod.rotation_angle_deg(conf.T @ cal.mount_s1)
        print(
            f"\n[s1] mount R_BS1: roll {roll:.3f}, pitch {pitch:.3f}, yaw {yaw:.3f} deg "
            f"({diff:.3f} deg from the configured {config.data['sensors']['s1']['mount']!r}); "
            f"pairing residual max {np.max(cal.mount_residual_deg):.3f} deg",
            file=out,
        )
    print(
        "\nmount_std_deg (how the sensors sit in the probe body, not measured off the pipe): "
        + ", ".join(f"{name} {calmod.mount_std_deg(cal, name, tol):.3f}" for name in cal.sensors)
        + f" deg (--mount-tolerance-deg {tol:g})",
        file=out,
    )

    header = (
        f"CPE accelerometer calibration from {path.name}, {datetime.now(timezone.utc):%Y-%m-%d %H:%M} UTC\n"
        "corrected = accel_matrix @ (raw - accel_bias_mps2); sensors.s1.mount is R_BS1 = R_BS0 R_S0S1"
    )
    if args.config:
        tree = calmod.merge_calibration(config.to_dict(), cal, tol)
    else:
        tree = calmod.calibration_tree(cal, tol)
        header += "\nmerge these sections into your configuration (or run with --config FILE for a complete one)"
    config_from_dict(tree)  # what we write must load
    try:
        Path(args.output).write_text(dumps_toml(tree, header), encoding="utf-8")
    except OSError as exc:
        raise ConfigurationError(f"cannot write {args.output}: {exc.strerror or exc}") from exc
    load_config(args.output)
    print(f"\nwrote {args.output}", file=out)
    return 0
