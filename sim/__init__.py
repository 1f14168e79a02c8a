"""The simulated probe: a three-contact probe with two BMX160s moving on a pipe.

``simulate(name, seed=0, duration_s=None, **params) -> SimResult`` runs one
scenario of the library (``SCENARIOS``: name -> one-line description) and
returns the raw capture (CPE serial protocol bytes), the truth at every
sensor-0 sample, the configuration describing the probe (a TOML tree for
:mod:`cpe_service.config`, ``device.url = "file:capture.bin"``), the drawn
per-unit sensor errors and scenario metadata.  ``sim.device.SimDevice``
streams a scenario in real time; ``cpe sim`` is the command line.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from . import scenarios as _scenarios
from .stream import StreamGenerator

#: Scenario name -> one-line description.
SCENARIOS: dict[str, str] = _scenarios.names()

#: Truth columns, in CSV order.
TRUTH_COLUMNS = ("t_s", "omega_deg", "alpha_deg", "axial_mm", "arc_mm", "on_pipe", "on_model", "up_x", "up_y", "up_z")


@dataclass
class SimResult:
    """One simulated capture.

    Attributes:
        capture: the bytes as read from the serial port.
        truth: arrays per column of ``TRUTH_COLUMNS``, one row per sensor-0
            sample (``t_s``: device time since the first packet, s;
            ``omega_deg`` in [0, 360), ``alpha_deg`` in (-180, 180],
            ``axial_mm`` X of M, ``arc_mm`` = r_outer * omega, ``on_pipe`` bool:
            the probe touches the pipe (a lifted probe's omega and alpha are
            the pose it is carried above); ``on_model`` bool: it rests on
            three contacts, the pipe model holds and a pose may be claimed;
            off the model (rocked, twisted, one end raised) omega is the
            clock angle of M and alpha the heading of body x on the tangent
            plane; ``up_x, up_y, up_z``: the world's up direction in the body
            frame B (= sensor 0's, identity mount), the true orientation that
            any published pose can be scored against; a bare IMU with no
            pipe has omega and alpha NaN).
        config: TOML tree (probe, pipe, device, sensors) describing the probe.
        sensor_errors: per sensor (0, 1): ``accel_matrix`` A, ``accel_bias_mps2``
            b (m/s^2, at the run's mean temperature), ``gyro_matrix`` G,
            ``gyro_bias_dps``, ``mount_true`` (the R_BS used), temperature
            coefficients; before quantization ``accel = A @ f_S + b + noise`` and
            ``gyro_dps = G @ w_S + b_g + noise`` with ``f_S = f_B @ mount_true``.
        meta: scenario facts (track layout, placements, fault windows, ...).
    """

    capture: bytes
    truth: dict[str, np.ndarray]
    config: dict[str, Any]
    sensor_errors: dict[int, dict[str, Any]] = field(default_factory=dict)
    meta: dict[str, Any] = field(default_factory=dict)


def generator(scn: "_scenarios.Scenario", seed: int = 0) -> StreamGenerator:
    """A :class:`StreamGenerator` for a built scenario."""
    return StreamGenerator(
        traj=scn.trajectory,
        pipe=scn.pipe_true,
        lever_m=scn.lever_m,
        units=scn.units,
        sensor_spec=scn.sensor_spec,
        encoder_spec=scn.encoder_spec,
        device=scn.device,
        events=scn.events,
        faults=scn.faults,
        seed=seed,
        period_s=scn.period_s,
        wheel_scales=scn.wheel_scales,
    )


def simulate(name: str, seed: int = 0, duration_s: float | None = None, **params: Any) -> SimResult:
    """Run scenario ``name`` for ``duration_s`` seconds (default: the scenario's own).

    Raises:
        ConfigurationError: unknown scenario or parameter, or a bad value.
        GeometryError: a probe that cannot rest on the pipe.
    """
    scn = _scenarios.build(name, seed=seed, duration_s=duration_s, **params)
    gen = generator(scn, seed)
    capture, truth = gen.run(scn.duration_s)
    errors = {i: u.report(0.5 * scn.duration_s) for i, u in scn.units.items()}
    meta = {"scenario": name, "seed": seed, "duration_s": scn.duration_s, **scn.meta}
    if any(gen.fault_counts.values()):
        meta["faults_injected"] = dict(gen.fault_counts)
    if scn.encoder_spec is not None:
        meta["encoder"] = {
            "ticks_per_m": scn.encoder_spec.ticks_per_m,
            "channels": list(scn.encoder_spec.channels),
            "wheelbase_mm": scn.encoder_spec.wheelbase_m * 1e3,
            "slip": scn.encoder_spec.slip,
            "scale_true": {int(k): v for k, v in scn.wheel_scales.items()},
        }
    return SimResult(capture, truth, scn.config, errors, meta)


def truth_csv(truth: dict[str, np.ndarray]) -> str:
    """The truth as CSV text: header ``TRUTH_COLUMNS``, one row per sensor-0 sample
    (t_s and angles to 1e-6, mm to 1e-4, on_pipe and on_model 0/1, up to 1e-7;
    ``nan`` where undefined)."""
    cols = [
        np.char.mod("%.6f", truth["t_s"]),
        np.char.mod("%.6f", truth["omega_deg"]),
        np.char.mod("%.6f", truth["alpha_deg"]),
        np.char.mod("%.4f", truth["axial_mm"]),
        np.char.mod("%.4f", truth["arc_mm"]),
        np.asarray(truth["on_pipe"]).astype(int).astype(str),
        np.asarray(truth["on_model"]).astype(int).astype(str),
        np.char.mod("%.7f", truth["up_x"]),
        np.char.mod("%.7f", truth["up_y"]),
        np.char.mod("%.7f", truth["up_z"]),
    ]
    rows = [",".join(TRUTH_COLUMNS)]
    if len(truth["t_s"]):
        joined = cols[0]
        for c in cols[1:]:
            joined = np.char.add(np.char.add(joined, ","), c)
        rows.extend(joined.tolist())
    return "\n".join(rows) + "\n"


def read_truth_csv(text: str) -> dict[str, np.ndarray]:
    """Parse :func:`truth_csv` output (or sample_capture's truth.csv) back into arrays."""
    lines = [ln for ln in text.splitlines() if ln.strip()]
    header = lines[0].split(",")
    data = np.array([[float(v) for v in ln.split(",")] for ln in lines[1:]]).reshape(-1, len(header))
    out = {h: data[:, i] for i, h in enumerate(header)}
    for key in ("on_pipe", "on_model"):
        if key in out:
            out[key] = out[key].astype(bool)
    return out


__all__ = ["SCENARIOS", "SimResult", "simulate", "TRUTH_COLUMNS", "generator", "truth_csv", "read_truth_csv"]
