"""Synthetic scans for the coverage tests: straight tracks with a known drift and spacing.

A scan is a list of :class:`TrackSpec`; :func:`scan` turns it into pose dicts
(CONVENTIONS pose record fields plus ``on_pipe``/``scanning``) and the device
events that bracket each track (``scan_start``/``scan_stop``, or ``index``),
with the probe lifted and placed between tracks.  The truth is analytic: a
track's centre line is ``omega(axial) = omega0_deg + drift_deg_per_m * axial / 1000``
and its swept band is ``footprint_width_mm`` wide across it (heading 0).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class TrackSpec:
    omega0_deg: float  # clock angle of M at axial_min_mm
    drift_deg_per_m: float = 0.0
    axial_min_mm: float = 0.0
    axial_max_mm: float = 1000.0
    backward: bool = False  # scanned upstream
    alpha_deg: float | None = None  # heading; default 0 (or 180 when backward)


def band_arc_mm(spec: TrackSpec, axial_mm: np.ndarray, od_mm: float, width_mm: float) -> tuple[np.ndarray, np.ndarray]:
    """True (low, high) arc edges (mm, unwrapped) of a track's band at axial positions."""
    r = od_mm / 2.0
    centre = np.radians(spec.omega0_deg + spec.drift_deg_per_m * (axial_mm - spec.axial_min_mm) / 1000.0) * r
    return centre - width_mm / 2.0, centre + width_mm / 2.0


def scan(
    specs: list[TrackSpec],
    *,
    od_mm: float = 507.0,
    speed_mps: float = 0.2,
    rate_hz: float = 100.0,
    omega_noise_deg: float = 0.0,
    seed: int = 0,
    boundary: str = "scan",  # "scan": scan_start/stop per track; "index": index presses; "lift": lift/place; "none"
    pause_s: float = 2.0,
) -> tuple[list[dict], list[dict]]:
    """Poses and events of a scan of the given tracks."""
    rng = np.random.default_rng(seed)
    poses: list[dict] = []
    events: list[dict] = []
    t = 0.0
    r = od_mm / 2.0
    for k, s in enumerate(specs):
        length = s.axial_max_mm - s.axial_min_mm
        n = max(2, int(round(length / (speed_mps * 1000.0) * rate_hz)) + 1)
        ax = np.linspace(s.axial_min_mm, s.axial_max_mm, n)
        if s.backward:
            ax = ax[::-1]
        om = s.omega0_deg + s.drift_deg_per_m * (ax - s.axial_min_mm) / 1000.0
        om = om + omega_noise_deg * rng.standard_normal(n)
        alpha = s.alpha_deg if s.alpha_deg is not None else (180.0 if s.backward else 0.0)
        # the true heading follows the drift: the probe points along its path
        slope = math.degrees(math.atan(math.radians(s.drift_deg_per_m) * r / 1000.0))
        alpha_true = alpha - slope
        if boundary == "scan":
            events.append({"t_s": t, "event": "scan_start"})
        elif boundary == "index" and k > 0:
            events.append({"t_s": t, "event": "index"})
        elif boundary == "lift" and k > 0:
            events.append({"t_s": t, "event": "placed"})
        ts = t + 0.01 + np.arange(n) / rate_hz
        for tt, a, w in zip(ts, ax, om):
            wd = float(np.mod(w, 360.0))
            poses.append(
                {
                    "t_s": round(float(tt), 4),
                    "omega_deg": wd,
                    "alpha_deg": float(((alpha_true + 180.0) % 360.0) - 180.0),
                    "axial_mm": float(a),
                    "arc_mm": wd * math.pi / 180.0 * r,
                    "quality": "ok",
                    "flags": [],
                    "on_pipe": True,
                    "scanning": True,
                }
            )
        t = float(ts[-1]) + 0.01
        if boundary == "scan":
            events.append({"t_s": t, "event": "scan_stop"})
        if boundary == "lift":
            events.append({"t_s": t, "event": "lifted"})
        t += pause_s
    return poses, events


def feed(cmap, poses: list[dict], events: list[dict], batch: int = 10) -> list[dict]:
    """Feed poses in batches of ``batch`` with the events of each batch's interval, as the engine would."""
    out: list[dict] = []
    ev = sorted(events, key=lambda e: e["t_s"])
    j = 0
    for i in range(0, len(poses), batch):
        chunk = poses[i : i + batch]
        t_next = poses[i + batch]["t_s"] if i + batch < len(poses) else math.inf
        mine = []
        while j < len(ev) and ev[j]["t_s"] < t_next:
            mine.append(ev[j])
            j += 1
        out += cmap.update(chunk, mine)
    out += cmap.update([], ev[j:])
    return out
