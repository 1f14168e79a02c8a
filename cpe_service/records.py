"""Pose records and event dicts (CONVENTIONS.md "Pose record"), and their files.

A pose record is a plain dict with exactly the fields of CONVENTIONS plus the
extra fields of ARCHITECTURE (``on_pipe``, ``scanning``, ``track``,
``rates_hz``).  The daemon adds :data:`RUN_ID` to every pose it publishes (a new
id at each start, so a subscriber sees a restart although ``seq`` and ``t_s``
start again); files written by ``cpe process`` have none.  Files hold one record per line (JSON Lines, ``.jsonl``) or
CSV with the same column names (``.csv``; lists and tables are written as
JSON text in their cell, null as an empty cell).

Units at this edge: degrees and mm, as the field names say.  Numbers are
rounded to what the instrument can resolve (1e-4 deg, 1e-3 mm) so files stay
small and diff-able.
"""

from __future__ import annotations

import csv
import io
import json
import math
import time
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import IO, Any

from .contact.geometry import clock_string, wrap_alpha_deg, wrap_omega_deg

#: Field order of a pose record (CONVENTIONS first, then ARCHITECTURE's extras).
POSE_FIELDS: tuple[str, ...] = (
    "t_s",
    "stamp_ns",
    "seq",
    "omega_deg",
    "alpha_deg",
    "omega_std_deg",
    "alpha_std_deg",
    "clock",
    "axial_mm",
    "arc_mm",
    "encoder_ticks",
    "quality",
    "flags",
    "on_pipe",
    "scanning",
    "track",
    "rates_hz",
)

#: The daemon's field naming its run (12 hex digits), in poses and status.
RUN_ID = "run_id"

QUALITIES: tuple[str, ...] = ("ok", "degraded", "lost")

#: The flags a pose record may carry (``flags``: why it is not ``ok``), and what each says.
#: ``s0_<fault>``/``s1_<fault>`` name a sensor and its fault (``silent``, ``stuck``,
#: ``not_responding``).  docs/estimation.md ("Flags") lists the same; a test checks it.
POSE_FLAGS: dict[str, str] = {
    "lifted": "off the pipe (contact switch, or a rotation the pipe model cannot make): quality lost, on_pipe false",
    "no_accel": "no usable accelerometer data for estimator.lost_after_s: quality lost",
    "uncertain": "the clock angle's sigma is above estimator.lost_std_deg: quality lost",
    "one_sensor": "one accelerometer left: degraded",
    "s0_silent": "sensor s0 sends nothing (fault): degraded",
    "s0_stuck": "sensor s0's raw readings do not change (fault): degraded",
    "s0_not_responding": "the device reports sensor s0 not responding: degraded",
    "s1_silent": "sensor s1 sends nothing (fault): degraded",
    "s1_stuck": "sensor s1's raw readings do not change (fault): degraded",
    "s1_not_responding": "the device reports sensor s1 not responding: degraded",
    "saturated": "an accelerometer sample was saturated: degraded",
    "no_gyro": "no gyroscope sample in this update: degraded",
    "data_gap": "no data before this update for more than one period: degraded",
    "gated": "this update's readings were rejected by the innovation gate (a tap, a push)",
    "motion": "readings rejected for more than 0.1 s: degraded",
    "reacquired": "the filter diverged and the pose is acquired again at the next update",
    "incline_mismatch": "the pipe's incline measured online differs from pipe.incline_deg: degraded",
    "inconsistent": "integrity: the innovations exceed their chi-square bound over 0.5 s; sigma widened, "
                    "degraded (lost beyond 10x)",
    "off_model": "integrity: the body rotates in a way the pipe model cannot (rocked on two contacts, twisted, "
                 "tilted, one end lifted); sigma widened by what it may have moved the pose, degraded (lost when fast)",
    "accelerating": "integrity: |f| is more than 0.1 g from g over the window: degraded",
}

#: The estimator's events (``cpe.event/1``) and their details.
ESTIMATOR_EVENTS: dict[str, str] = {
    "placed": "an acquisition on the pipe: omega_deg, alpha_deg",
    "lifted": "off the pipe: reason (contact, off_model)",
    "reacquired": "the filter restarted on the pipe (a segment boundary): reason (diverged, data_gap, "
                  "pipe_changed, filter_error), omega_deg, alpha_deg",
    "integrity": "the integrity monitor's verdict changed: state (ok, degraded, lost), causes, nis_ratio, "
                 "off_model_dps, tilt_deg, sigma_scale",
    "refused": "readings at rest fit no pose on the pipe: reason (magnitude, no_fit, carried), message (what to "
               "do), magnitude_mps2, residual_mps2 or mismatch_deg; on a change of reason, every 10 s while it lasts",
    "still_capture": "the average of a still period: pose, duration_s, samples, residual_mps2",
    "sensor_fault": "a sensor is out: sensor, reason",
    "sensor_back": "a sensor is back: sensor",
    "incline_mismatch": "the incline measured online: estimated_deg, std_deg, configured_deg",
}

#: Event names of ARCHITECTURE ("Pose records, events").
EVENT_NAMES: frozenset[str] = frozenset(
    {
        "index",
        "scan_start",
        "scan_stop",
        "contact",
        "placed",
        "lifted",
        "still_capture",
        "sensor_fault",
        "sensor_back",
        "device_lost",
        "device_back",
        "track_started",
        "track_ended",
        "gap_found",
        "overlap_warning",
        "drift_warning",
        "incline_mismatch",
        "run_started",
        "integrity",
        "reacquired",
        "refused",
    }
)

_INT_FIELDS = {"stamp_ns", "seq", "encoder_ticks", "track"}
_FLOAT_FIELDS = {"t_s", "omega_deg", "alpha_deg", "omega_std_deg", "alpha_std_deg", "axial_mm", "arc_mm"}
_BOOL_FIELDS = {"on_pipe", "scanning"}


def _round(x: float | None, nd: int) -> float | None:
    if x is None:
        return None
    x = float(x)
    if not math.isfinite(x):
        return None
    return round(x, nd)


def make_pose(
    *,
    t_s: float,
    seq: int,
    omega_rad: float,
    alpha_rad: float,
    omega_std_rad: float,
    alpha_std_rad: float,
    radius_m: float,
    quality: str,
    flags: Iterable[str] = (),
    axial_m: float | None = None,
    encoder_ticks: int | None = None,
    on_pipe: bool = True,
    scanning: bool = False,
    track: int | None = None,
    rates_hz: dict[str, float] | None = None,
    upstream_view: bool = False,
    stamp_ns: int | None = None,
) -> dict[str, Any]:
    """Build one pose record from SI values.

    Args:
        t_s: device time of the estimate (s since the first valid packet).
        omega_rad, alpha_rad: clock angle and heading (rad, any range; wrapped
            here to [0, 360) and (-180, 180] degrees).
        omega_std_rad, alpha_std_rad: 1-sigma (rad).
        radius_m: outer pipe radius r; ``arc_mm = r * omega``.
        axial_m: X position of M (m), None without an encoder.
        upstream_view: the clock string as seen looking upstream.
        stamp_ns: host UTC time (ns); now when None.
    """
    if quality not in QUALITIES:
        raise ValueError(f"quality must be one of {QUALITIES}, got {quality!r}")
    omega_deg = float(wrap_omega_deg(math.degrees(omega_rad)))
    omega_deg = round(omega_deg, 4) % 360.0
    alpha_deg = round(float(wrap_alpha_deg(math.degrees(alpha_rad))), 4)
    if alpha_deg <= -180.0:
        alpha_deg = 180.0
    return {
        "t_s": round(float(t_s), 6),
        "stamp_ns": int(time.time_ns() if stamp_ns is None else stamp_ns),
        "seq": int(seq),
        "omega_deg": omega_deg,
        "alpha_deg": alpha_deg,
        "omega_std_deg": _round(math.degrees(omega_std_rad), 4),
        "alpha_std_deg": _round(math.degrees(alpha_std_rad), 4),
        "clock": clock_string(omega_deg, upstream=upstream_view),
        "axial_mm": None if axial_m is None else _round(axial_m * 1e3, 3),
        "arc_mm": _round(radius_m * math.radians(omega_deg) * 1e3, 3),
        "encoder_ticks": None if encoder_ticks is None else int(encoder_ticks),
        "quality": quality,
        "flags": list(dict.fromkeys(flags)),
        "on_pipe": bool(on_pipe),
        "scanning": bool(scanning),
        "track": None if track is None else int(track),
        "rates_hz": dict(rates_hz or {}),
    }


def make_event(t_s: float, name: str, **details: Any) -> dict[str, Any]:
    """An event dict ``{"t_s": ..., "event": NAME, ...details}``."""
    if name not in EVENT_NAMES:
        raise ValueError(f"unknown event name {name!r}")
    return {"t_s": round(float(t_s), 6), "event": name, **details}


# --------------------------------------------------------------------------- files


def pose_format(path: str | Path) -> str:
    """``"jsonl"`` or ``"csv"`` from a file name's suffix.

    Raises:
        ValueError: another suffix.
    """
    suffix = Path(path).suffix.lower()
    if suffix in (".jsonl", ".ndjson", ".json"):
        return "jsonl"
    if suffix == ".csv":
        return "csv"
    raise ValueError(f"{path}: pose files end in .jsonl or .csv, got {suffix or 'no suffix'!r}")


class PoseWriter:
    """Writes pose records to an open text stream as JSON Lines or CSV.

    Use as a context manager or call :meth:`close` (which closes the stream
    only if the writer opened it).
    """

    def __init__(self, target: str | Path | IO[str], fmt: str | None = None) -> None:
        if isinstance(target, (str, Path)):
            self._fmt = fmt or pose_format(target)
            self._stream: IO[str] = open(target, "w", encoding="utf-8", newline="")
            self._own = True
        else:
            if fmt is None:
                raise ValueError("fmt ('jsonl' or 'csv') is required when writing to a stream")
            self._fmt = fmt
            self._stream = target
            self._own = False
        if self._fmt not in ("jsonl", "csv"):
            raise ValueError(f"fmt must be 'jsonl' or 'csv', got {self._fmt!r}")
        self._csv = None
        if self._fmt == "csv":
            self._csv = csv.writer(self._stream, lineterminator="\n")
            self._csv.writerow(POSE_FIELDS)
        self.count = 0

    def write(self, poses: Iterable[dict[str, Any]]) -> None:
        if self._csv is not None:
            rows = [[_csv_cell(p.get(k)) for k in POSE_FIELDS] for p in poses]
            self._csv.writerows(rows)
            self.count += len(rows)
            return
        lines = [json.dumps(p, separators=(",", ":"), ensure_ascii=False) for p in poses]
        if lines:
            self._stream.write("\n".join(lines) + "\n")
        self.count += len(lines)

    def close(self) -> None:
        if self._own:
            self._stream.close()

    def __enter__(self) -> "PoseWriter":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _csv_cell(v: Any) -> str:
    if v is None:
        return ""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (list, dict)):
        return json.dumps(v, separators=(",", ":"))
    return str(v)


def _from_cell(name: str, text: str) -> Any:
    if text == "":
        return [] if name == "flags" else ({} if name == "rates_hz" else None)
    if name in _INT_FIELDS:
        return int(text)
    if name in _FLOAT_FIELDS:
        return float(text)
    if name in _BOOL_FIELDS:
        if text not in ("true", "false"):
            raise ValueError(f"{name} must be true or false, got {text!r}")
        return text == "true"
    if name in ("flags", "rates_hz"):
        return json.loads(text)
    return text


def read_poses(source: str | Path | IO[str], fmt: str | None = None) -> Iterator[dict[str, Any]]:
    """Read pose records back from a ``.jsonl`` or ``.csv`` file (or stream).

    Raises:
        ValueError: a malformed line or cell (message names the line).
    """
    if isinstance(source, (str, Path)):
        fmt = fmt or pose_format(source)
        with open(source, encoding="utf-8", newline="") as f:
            yield from read_poses(f, fmt)
        return
    if fmt is None:
        raise ValueError("fmt ('jsonl' or 'csv') is required when reading a stream")
    if fmt == "jsonl":
        loads = _fast_loads()
        for n, line in enumerate(source, 1):
            if not line.strip():
                continue
            try:
                yield loads(line)
            except ValueError:  # orjson's error, or a line only the standard parser takes (NaN)
                try:
                    yield json.loads(line)
                except json.JSONDecodeError as exc:
                    raise ValueError(f"line {n}: not JSON: {exc}") from exc
        return
    reader = csv.reader(source)
    header = next(reader, None)
    if header is None:
        return
    for n, row in enumerate(reader, 2):
        if len(row) != len(header):
            raise ValueError(f"line {n}: {len(row)} cells, header has {len(header)}")
        try:
            yield {k: _from_cell(k, v) for k, v in zip(header, row)}
        except (ValueError, json.JSONDecodeError) as exc:
            raise ValueError(f"line {n}: {exc}") from exc


def _fast_loads():
    """``orjson.loads`` when installed (the ``nde`` extra: 1.6-1.9x faster on pose lines,
    which makes ``cpe export`` of an hour of poses fit its 5 s), else ``json.loads``."""
    try:
        import orjson
    except ImportError:
        return json.loads
    return orjson.loads


def dumps_poses(poses: Iterable[dict[str, Any]], fmt: str) -> str:
    """Pose records as JSON Lines or CSV text."""
    buf = io.StringIO()
    PoseWriter(buf, fmt).write(poses)
    return buf.getvalue()
