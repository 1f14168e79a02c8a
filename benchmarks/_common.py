"""Shared pieces of the accuracy and throughput benchmarks.

Metrics of pose estimates against simulated truth, in degrees:

* truth is interpolated at the estimate times (angles unwrapped first, so the
  0/360 and +-180 wraps interpolate correctly; ``on_pipe`` is the truth sample
  at or before the time);
* only estimates on the pipe and at least ``settle_s`` (0.5 s) after the
  latest placement count (:func:`evaluation_mask`);
* omega and alpha errors are wrapped to +-180 deg;
* NEES is the mean of ``(e_omega/s_omega)^2 + (e_alpha/s_alpha)^2`` divided
  by the 2 degrees of freedom (1 for a filter whose sigma matches its error).

Everything is numpy-vectorized; the only loop is over pose records when they
are turned into arrays.
"""

from __future__ import annotations

import math
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

#: Thesis ch. 5, experiment: maximum errors of the optimisation (b = 180 mm).
THESIS_MAX_OMEGA_DEG = 4.17
THESIS_MAX_ALPHA_DEG = 3.40

#: Goals of issue 5, item 10.
GOALS = {
    "omega_rmse_still_deg": 0.3,
    "omega_rmse_scan_deg": 0.5,
    "omega_max_deg": 2.0,
    "alpha_rmse_deg": 1.0,
    "alpha_rmse_poles_deg": 2.0,
    "nees_min": 0.5,
    "nees_max": 2.0,
}

#: alpha near 12:00 / 6:00: omega within this of 0 or 180 deg.
POLE_DEG = 20.0


def wrap180(deg: Any) -> np.ndarray:
    """Angle difference wrapped to [-180, 180) degrees."""
    return np.mod(np.asarray(deg, dtype=float) + 180.0, 360.0) - 180.0


def interp_angle_deg(t: np.ndarray, t_ref: np.ndarray, angle_ref_deg: np.ndarray) -> np.ndarray:
    """Interpolate an angle series (deg) at times t through its unwrapped form."""
    un = np.degrees(np.unwrap(np.radians(np.asarray(angle_ref_deg, dtype=float))))
    return np.interp(t, t_ref, un)


def placement_times(truth: dict[str, np.ndarray]) -> np.ndarray:
    """Times (s) at which the probe is put on the pipe (a start on the pipe counts)."""
    on = np.asarray(truth["on_pipe"]).astype(bool)
    t = np.asarray(truth["t_s"], dtype=float)
    starts = np.flatnonzero(on & ~np.concatenate([[False], on[:-1]]))
    return t[starts]


def truth_at(truth: dict[str, np.ndarray], t: np.ndarray) -> dict[str, np.ndarray]:
    """Truth at times t: omega_deg in [0, 360), alpha_deg, on_pipe (previous sample),
    since_placed_s (time since the latest placement, -inf before the first)."""
    t = np.asarray(t, dtype=float)
    tt = np.asarray(truth["t_s"], dtype=float)
    on = np.asarray(truth["on_pipe"]).astype(bool)
    idx = np.clip(np.searchsorted(tt, t, side="right") - 1, 0, len(tt) - 1)
    on_t = on[idx] & (t >= tt[0]) & (t <= tt[-1])
    places = placement_times(truth)
    k = np.searchsorted(places, t, side="right") - 1
    since = np.where(k >= 0, t - places[np.clip(k, 0, None)] if len(places) else np.inf, -np.inf)
    out = {
        "omega_deg": np.mod(interp_angle_deg(t, tt, truth["omega_deg"]), 360.0),
        "alpha_deg": wrap180(interp_angle_deg(t, tt, truth["alpha_deg"])),
        "on_pipe": on_t,
        "since_placed_s": since,
    }
    return out


def moving_at(truth: dict[str, np.ndarray], t: np.ndarray, smooth_s: float = 0.2) -> np.ndarray:
    """True where the probe moves: |d omega/dt| or |d alpha/dt| > 0.5 deg/s, or axial speed > 5 mm/s."""
    tt = np.asarray(truth["t_s"], dtype=float)
    if len(tt) < 3:
        return np.zeros(len(np.atleast_1d(t)), dtype=bool)
    rates = []
    for key, lim in (("omega_deg", 0.5), ("alpha_deg", 0.5), ("axial_mm", 5.0)):
        if key not in truth:
            continue
        v = np.asarray(truth[key], dtype=float)
        if key != "axial_mm":
            v = np.degrees(np.unwrap(np.radians(v)))
        v = np.nan_to_num(v)
        # rate over +-smooth_s
        t_lo, t_hi = t - smooth_s, t + smooth_s
        dv = np.interp(t_hi, tt, v) - np.interp(t_lo, tt, v)
        rates.append(np.abs(dv) / (2 * smooth_s) > lim)
    return np.any(rates, axis=0)


def evaluation_mask(truth: dict[str, np.ndarray], t: np.ndarray, settle_s: float = 0.5) -> np.ndarray:
    """Estimates that count: truth on the pipe and >= settle_s after the latest placement."""
    tr = truth_at(truth, t)
    return tr["on_pipe"] & (tr["since_placed_s"] >= settle_s)


def pose_arrays(poses: list[dict[str, Any]]) -> dict[str, np.ndarray]:
    """Pose records -> arrays (NaN where a field is null)."""

    def col(key: str) -> np.ndarray:
        return np.array([np.nan if p.get(key) is None else float(p[key]) for p in poses], dtype=float)

    return {
        "t_s": col("t_s"),
        "omega_deg": col("omega_deg"),
        "alpha_deg": col("alpha_deg"),
        "omega_std_deg": col("omega_std_deg"),
        "alpha_std_deg": col("alpha_std_deg"),
        "lost": np.array([p.get("quality") == "lost" for p in poses], dtype=bool),
    }


@dataclass
class Stats:
    """Error statistics (deg) over n samples; NaN when n == 0."""

    n: int
    rmse: float
    p99: float
    max: float


def stats(err: np.ndarray) -> Stats:
    e = np.abs(np.asarray(err, dtype=float))
    e = e[np.isfinite(e)]
    if len(e) == 0:
        return Stats(0, math.nan, math.nan, math.nan)
    return Stats(len(e), float(np.sqrt(np.mean(e * e))), float(np.percentile(e, 99)), float(e.max()))


def nees(err_omega: np.ndarray, std_omega: np.ndarray, err_alpha: np.ndarray, std_alpha: np.ndarray) -> float:
    """Mean normalized estimation error squared per degree of freedom (1 = consistent sigma)."""
    with np.errstate(divide="ignore", invalid="ignore"):
        q = (np.asarray(err_omega) / np.asarray(std_omega)) ** 2 + (np.asarray(err_alpha) / np.asarray(std_alpha)) ** 2
    q = q[np.isfinite(q)]
    return float(np.mean(q) / 2.0) if len(q) else math.nan


@dataclass
class Accuracy:
    """Accuracy of one run against truth (deg)."""

    n: int
    lost_fraction: float
    omega: Stats
    omega_still: Stats
    omega_scan: Stats
    alpha: Stats  # away from 12:00 / 6:00
    alpha_poles: Stats  # within POLE_DEG of 12:00 / 6:00
    alpha_all: Stats
    nees: float


def accuracy(est: dict[str, np.ndarray], truth: dict[str, np.ndarray], settle_s: float = 0.5) -> Accuracy:
    """Compare estimates (arrays as from :func:`pose_arrays`) with truth."""
    t = est["t_s"]
    mask = evaluation_mask(truth, t, settle_s)
    lost = est.get("lost", np.zeros(len(t), dtype=bool)) | ~np.isfinite(est["omega_deg"])
    n = int(mask.sum())
    lost_frac = float((mask & lost).sum() / n) if n else math.nan
    use = mask & ~lost
    tr = truth_at(truth, t[use])
    e_w = wrap180(est["omega_deg"][use] - tr["omega_deg"])
    has_alpha = "alpha_deg" in est and np.any(np.isfinite(est["alpha_deg"][use]))
    e_a = wrap180(est["alpha_deg"][use] - tr["alpha_deg"]) if has_alpha else np.full(len(e_w), np.nan)
    moving = moving_at(truth, t[use])
    d_pole = np.minimum(np.abs(wrap180(tr["omega_deg"])), np.abs(wrap180(tr["omega_deg"] - 180.0)))
    pole = d_pole <= POLE_DEG
    if "omega_std_deg" in est and has_alpha:
        q = nees(e_w, est["omega_std_deg"][use], e_a, est["alpha_std_deg"][use])
    else:
        q = math.nan
    return Accuracy(
        n=n,
        lost_fraction=lost_frac,
        omega=stats(e_w),
        omega_still=stats(e_w[~moving]),
        omega_scan=stats(e_w[moving]),
        alpha=stats(e_a[~pole]),
        alpha_poles=stats(e_a[pole]),
        alpha_all=stats(e_a),
        nees=q,
    )


def misses(acc: Accuracy) -> list[str]:
    """The goals a run misses (empty: all met).  A statistic without samples is not judged."""
    out = []

    def over(value: float, goal: float, name: str) -> None:
        if np.isfinite(value) and value > goal:
            out.append(f"{name} {value:.2f}>{goal:g}")

    over(acc.omega_still.rmse, GOALS["omega_rmse_still_deg"], "w_rmse_still")
    over(acc.omega_scan.rmse, GOALS["omega_rmse_scan_deg"], "w_rmse_scan")
    over(acc.omega.max, GOALS["omega_max_deg"], "w_max")
    over(acc.alpha.rmse, GOALS["alpha_rmse_deg"], "a_rmse")
    over(acc.alpha_poles.rmse, GOALS["alpha_rmse_poles_deg"], "a_rmse_12/6")
    if np.isfinite(acc.nees) and not GOALS["nees_min"] <= acc.nees <= GOALS["nees_max"]:
        out.append(f"NEES {acc.nees:.2f}")
    if not acc.n:
        out.append("no samples")
    elif np.isfinite(acc.lost_fraction) and acc.lost_fraction > 0.05:
        out.append(f"lost {acc.lost_fraction:.0%}")
    return out


def table(headers: list[str], rows: list[list[Any]], floatfmt: str = ".2f") -> str:
    """A plain-text table: right-aligned columns except the first."""

    def cell(v: Any) -> str:
        if isinstance(v, float):
            return "-" if not math.isfinite(v) else format(v, floatfmt)
        return str(v)

    cells = [[cell(v) for v in row] for row in rows]
    widths = [max(len(h), *(len(r[i]) for r in cells)) if cells else len(h) for i, h in enumerate(headers)]
    fmt = lambda r: "  ".join(  # noqa: E731
        (c.ljust(w) if i == 0 else c.rjust(w)) for i, (c, w) in enumerate(zip(r, widths))
    )
    lines = [fmt(headers), "  ".join("-" * w for w in widths)]
    lines += [fmt(r) for r in cells]
    return "\n".join(lines)


def run_engine(capture: bytes, config, chunk_bytes: int = 1 << 16) -> tuple[list[dict], list[dict]]:
    """Feed a capture through :class:`cpe_service.engine.Engine` as ``cpe process`` does
    (64 KiB chunks, coverage on, a final flush).

    Returns (poses, events).  ``config`` is a Config or a TOML tree (dict).
    """
    from cpe_service.config import Config, config_from_dict
    from cpe_service.engine import Engine

    cfg = config if isinstance(config, Config) else config_from_dict(config)
    engine = Engine(cfg, coverage=True)
    poses: list[dict] = []
    events: list[dict] = []
    for i in range(0, len(capture), chunk_bytes):
        out = engine.feed(capture[i : i + chunk_bytes])
        poses.extend(out.poses)
        events.extend(out.events)
    out = engine.flush()
    poses.extend(out.poses)
    events.extend(out.events)
    return poses, events


def load_truth_csv(path: str | Path) -> dict[str, np.ndarray]:
    """A truth CSV (t_s, omega_deg, alpha_deg, axial_mm, on_pipe, ...) as arrays."""
    data = np.genfromtxt(path, delimiter=",", names=True)
    return {name: np.asarray(data[name], dtype=float) for name in data.dtype.names}
