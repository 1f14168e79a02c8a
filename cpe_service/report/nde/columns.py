"""Pose records <-> the per-cycle columns of the .nde file.

One pose record is one acquisition cycle.  :func:`pose_columns` turns a batch
of records into numpy columns (one per dataset of :data:`.layout.CHANNELS`
and :data:`.layout.PRIVATE_CHANNELS`), :func:`poses_from_columns` turns
columns read back into records.  What is kept: every field of CONVENTIONS'
pose record and ARCHITECTURE's ``on_pipe``, ``scanning``, ``track``; ``clock``
and ``arc_mm`` are recomputed from omega (and the pipe's radius, the clock
view), ``rates_hz`` (a rate diagnostic) is not stored.

Positions as encoder steps (``axial_steps``, ``clock_steps``): ``axial_mm``
times :data:`.layout.AXIAL_STEPS_PER_M` / 1000 and ``omega_deg`` times
:data:`.layout.AROUND_STEPS_PER_REV` / 360, rounded (exact at the records'
1e-3 mm and 1e-4 deg); :data:`.layout.NO_POSITION` where a C-scan tool must not
place data: no axial encoder (``axial_mm`` null), or a ``lost`` pose (lifted,
uncertain, no accelerometer) for both axes.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np

from ...contact.geometry import clock_string
from .layout import (
    AROUND_STEPS_PER_REV,
    AXIAL_STEPS_PER_M,
    INT32_MAX,
    NO_POSITION,
    NO_TICKS,
    QUALITY_CODES,
    STATE_ON_PIPE,
    STATE_SCANNING,
)

_QUALITY_NAMES = {v: k for k, v in QUALITY_CODES.items()}


class FlagTable:
    """The distinct flag lists seen so far; a pose's ``flags`` is stored as a row index.

    Row 0 is the empty list.  :attr:`rows` holds each list as a comma-joined string
    (flag names never hold commas).
    """

    def __init__(self) -> None:
        self.rows: list[str] = [""]
        self._index: dict[tuple[str, ...], int] = {(): 0}

    def index(self, flags: Sequence[str]) -> int:
        key = tuple(flags)
        i = self._index.get(key)
        if i is None:
            i = len(self.rows)
            self._index[key] = i
            self.rows.append(",".join(key))
        return i


def _floats(poses: Sequence[dict[str, Any]], key: str) -> np.ndarray:
    nan = math.nan
    return np.fromiter(
        (nan if (v := p.get(key)) is None else v for p in poses), dtype=np.float64, count=len(poses)
    )


def _ints(poses: Sequence[dict[str, Any]], key: str, missing: int) -> np.ndarray:
    return np.fromiter(
        (missing if (v := p.get(key)) is None else v for p in poses), dtype=np.int64, count=len(poses)
    )


def pose_columns(poses: Sequence[dict[str, Any]], flags: FlagTable) -> dict[str, np.ndarray]:
    """Columns of a batch of pose records (see the module's docstring); ``flags`` grows."""
    n = len(poses)
    axial_mm = _floats(poses, "axial_mm")
    omega = _floats(poses, "omega_deg")
    quality = np.fromiter((QUALITY_CODES[p["quality"]] for p in poses), dtype=np.uint8, count=n)
    placeable = quality != QUALITY_CODES["lost"]
    steps = np.rint(axial_mm * (AXIAL_STEPS_PER_M / 1000.0))
    ok_axial = placeable & np.isfinite(steps) & (np.abs(steps) <= INT32_MAX)
    axial_steps = np.where(ok_axial, steps, NO_POSITION).astype(np.int32)
    csteps = np.mod(np.rint(omega * (AROUND_STEPS_PER_REV / 360.0)), AROUND_STEPS_PER_REV)
    ok_clock = placeable & np.isfinite(csteps)
    clock_steps = np.where(ok_clock, csteps, NO_POSITION).astype(np.int32)
    state = np.fromiter(
        ((STATE_ON_PIPE if p.get("on_pipe", True) else 0) | (STATE_SCANNING if p.get("scanning") else 0) for p in poses),
        dtype=np.uint8,
        count=n,
    )
    return {
        "axial_steps": axial_steps,
        "clock_steps": clock_steps,
        "omega_deg": omega,
        "omega_std_deg": _floats(poses, "omega_std_deg"),
        "t_s": _floats(poses, "t_s"),
        "alpha_deg": _floats(poses, "alpha_deg"),
        "alpha_std_deg": _floats(poses, "alpha_std_deg"),
        "quality": quality,
        "track": _ints(poses, "track", 0).astype(np.uint32),
        "encoder_ticks": _ints(poses, "encoder_ticks", NO_TICKS),
        "stamp_ns": _ints(poses, "stamp_ns", 0),
        "axial_mm": axial_mm,
        "seq": _ints(poses, "seq", -1),
        "state": state,
        "flags": np.fromiter((flags.index(p.get("flags") or ()) for p in poses), dtype=np.uint32, count=n),
    }


def _num(x: float) -> float | None:
    return None if not math.isfinite(x) else float(x)


def poses_from_columns(
    cols: dict[str, np.ndarray], flag_rows: Sequence[str], radius_m: float, upstream_view: bool = False
) -> list[dict[str, Any]]:
    """Pose records from columns read back (the inverse of :func:`pose_columns`, less ``rates_hz``).

    Args:
        flag_rows: the flag table (row i: comma-joined flags).
        radius_m: the pipe's outer radius (``arc_mm = r * omega``, as the estimator computes it).
        upstream_view: clock strings as seen looking upstream (``display.clock_view``).
    """
    flag_lists = [row.split(",") if row else [] for row in flag_rows]
    omega = cols["omega_deg"]
    out = []
    for i in range(len(omega)):
        w = float(omega[i])
        ticks = int(cols["encoder_ticks"][i])
        track = int(cols["track"][i])
        st = int(cols["state"][i])
        out.append(
            {
                "t_s": float(cols["t_s"][i]),
                "stamp_ns": int(cols["stamp_ns"][i]),
                "seq": int(cols["seq"][i]),
                "omega_deg": w,
                "alpha_deg": float(cols["alpha_deg"][i]),
                "omega_std_deg": _num(cols["omega_std_deg"][i]),
                "alpha_std_deg": _num(cols["alpha_std_deg"][i]),
                "clock": clock_string(w, upstream=upstream_view),
                "axial_mm": _num(cols["axial_mm"][i]),
                "arc_mm": round(radius_m * math.radians(w) * 1e3, 3),
                "encoder_ticks": None if ticks == NO_TICKS else ticks,
                "quality": _QUALITY_NAMES[int(cols["quality"][i])],
                "flags": list(flag_lists[int(cols["flags"][i])]),
                "on_pipe": bool(st & STATE_ON_PIPE),
                "scanning": bool(st & STATE_SCANNING),
                "track": track or None,
                "rates_hz": {},
            }
        )
    return out
