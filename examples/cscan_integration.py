"""Example: a C-scan tool that places its NDT samples with CPE poses.

An inspection instrument (UT, eddy current, ...) produces samples; each must be
drawn on the unrolled pipe surface at the probe's position when it was taken.
CPE publishes that position (``cpe/<id>/pose``: ``axial_mm``, ``arc_mm``,
``omega_deg``, ``encoder_ticks``, ``t_s``, ``stamp_ns``).  Two ways to match an
NDT sample to a pose:

- **by encoder count** (best): the instrument reads the same axial encoder as
  the probe and tags each sample with its count.  The sample sits between the
  two poses whose ``encoder_ticks`` bracket it, interpolated.  No clocks involved.
- **by time**: the instrument tags samples with host UTC time (``time.time_ns()``
  on a machine synchronised with the daemon's by NTP/PTP); the sample sits
  between the poses whose ``stamp_ns`` bracket it.  Or with the probe's device
  time ``t_s`` if the instrument is triggered by the probe.

Run ``cpe run`` (the simulated probe will do), then::

    python examples/cscan_integration.py --mode encoder --seconds 20 -o cscan.pgm
    python examples/cscan_integration.py --mode time --seconds 20 -o cscan.pgm

It writes the C-scan as a greyscale PGM image (rows: arc from 12:00 downward,
columns: axial; unvisited cells black) and prints what it placed.  The
"instrument" here is a stand-in that reads a made-up wall-thickness map; swap
:class:`FakeInstrument` for your acquisition and keep :class:`PoseTrack`.
"""

from __future__ import annotations

import argparse
import math
import sys
import threading
import time
from collections import deque
from pathlib import Path

import numpy as np

from cpe_service.client import Client, Pose


class PoseTrack:
    """The last ``maxlen`` poses, and the position at an encoder count or an instant.

    ``at_ticks`` and ``at_time`` return ``(axial_mm, arc_mm, omega_deg)`` interpolated
    between the two bracketing poses (omega through its unwrapped form, so 359 -> 1 deg
    passes through 0), or None when the request is outside what the buffer holds.
    Thread-safe: ``add`` is called from the subscription's thread.
    """

    def __init__(self, od_mm: float, maxlen: int = 5000) -> None:
        self.r_mm = od_mm / 2.0
        self._poses: deque[Pose] = deque(maxlen=maxlen)
        self._lock = threading.Lock()

    def add(self, pose: Pose) -> None:
        if pose.quality == "lost" or pose.on_pipe is False:
            return  # not on the pipe: nothing to place samples on
        with self._lock:
            self._poses.append(pose)

    def _arrays(self, key: str) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
        with self._lock:
            poses = [p for p in self._poses if getattr(p, key) is not None and p.axial_mm is not None]
        if len(poses) < 2:
            return None
        if key == "stamp_ns":
            # stamp_ns is when the daemon made the estimate, some ms after the instant t_s it
            # describes.  The instant in host time: t_s plus the device-to-host clock offset,
            # estimated as the smallest (stamp_ns - t_s) seen (the least delayed estimate).
            t = np.array([p.t_s for p in poses]) * 1e9
            offset = np.min(np.array([p.stamp_ns for p in poses], dtype=float) - t)
            x = t + offset
        else:
            x = np.array([float(getattr(p, key)) for p in poses])
        axial = np.array([p.axial_mm for p in poses])
        omega = np.degrees(np.unwrap(np.radians([p.omega_deg for p in poses])))
        return x, axial, omega

    def _place(self, key: str, value: float) -> tuple[float, float, float] | None:
        arr = self._arrays(key)
        if arr is None:
            return None
        x, axial, omega = arr
        # The latest segment that brackets the value (the probe may go back and forth).
        lo, hi = np.minimum(x[:-1], x[1:]), np.maximum(x[:-1], x[1:])
        hits = np.nonzero((lo <= value) & (value <= hi))[0]
        if hits.size == 0:
            return None
        i = int(hits[-1])
        span = x[i + 1] - x[i]
        f = 0.0 if span == 0 else (value - x[i]) / span
        a = axial[i] + f * (axial[i + 1] - axial[i])
        w = (omega[i] + f * (omega[i + 1] - omega[i])) % 360.0
        return float(a), float(self.r_mm * math.radians(w)), float(w)

    def at_ticks(self, ticks: int) -> tuple[float, float, float] | None:
        """Position at an axial encoder count."""
        return self._place("encoder_ticks", ticks)

    def at_time(self, stamp_ns: int) -> tuple[float, float, float] | None:
        """Position at a host UTC instant (ns since the epoch)."""
        return self._place("stamp_ns", stamp_ns)

    def latest(self) -> Pose | None:
        with self._lock:
            return self._poses[-1] if self._poses else None

    def covers(self, mode: str, key: float) -> bool:
        """True once a pose at or past ``key`` (a time in ns, or a count) has arrived, so a
        sample there can be placed now -- or never, if it still is not."""
        p = self.latest()
        if p is None:
            return False
        if mode == "time":  # the latest estimate describes an instant some ms before its stamp
            return p.stamp_ns >= key + 100_000_000
        return p.encoder_ticks is not None


class CScan:
    """The unrolled surface as an image: ``cell_mm`` cells, arc rows from 12:00 down,
    axial columns from ``axial_min_mm``; each cell keeps the mean of its samples."""

    def __init__(self, od_mm: float, axial_min_mm: float, axial_max_mm: float, cell_mm: float = 5.0) -> None:
        self.cell = cell_mm
        self.axial_min = axial_min_mm
        self.rows = int(math.ceil(math.pi * od_mm / cell_mm))
        self.cols = int(math.ceil((axial_max_mm - axial_min_mm) / cell_mm))
        self.sum = np.zeros((self.rows, self.cols))
        self.count = np.zeros((self.rows, self.cols), dtype=np.int64)

    def add(self, axial_mm: float, arc_mm: float, value: float) -> bool:
        r = int(arc_mm // self.cell) % self.rows
        c = int((axial_mm - self.axial_min) // self.cell)
        if not 0 <= c < self.cols:
            return False
        self.sum[r, c] += value
        self.count[r, c] += 1
        return True

    def image(self) -> np.ndarray:
        with np.errstate(invalid="ignore", divide="ignore"):
            return np.where(self.count > 0, self.sum / np.maximum(self.count, 1), np.nan)

    def write_pgm(self, path: str | Path) -> None:
        """8-bit greyscale: low values dark, unvisited cells 0."""
        img = self.image()
        seen = np.isfinite(img)
        out = np.zeros(img.shape, dtype=np.uint8)
        if seen.any():
            lo, hi = np.nanmin(img), np.nanmax(img)
            out[seen] = (40 + 215 * (img[seen] - lo) / max(hi - lo, 1e-9)).astype(np.uint8)
        with open(path, "wb") as f:
            f.write(f"P5 {out.shape[1]} {out.shape[0]} 255\n".encode())
            f.write(out.tobytes())


class FakeInstrument:
    """Stands in for an NDT instrument: every ``period_s`` it "measures" the wall
    thickness (mm) under the probe, from a made-up map with a corrosion pit, and tags
    the sample with the host time and the axial encoder count it shares with the probe."""

    def __init__(self, track: PoseTrack, period_s: float = 0.005) -> None:
        self.track = track
        self.period_s = period_s

    @staticmethod
    def thickness_mm(axial_mm: float, omega_deg: float) -> float:
        pit = math.exp(-(((axial_mm - 200.0) / 30.0) ** 2 + ((omega_deg - 90.0) / 8.0) ** 2))
        return 12.7 - 4.0 * pit

    def samples(self, seconds: float):
        """Yield ``(stamp_ns, encoder_ticks, value)`` for ``seconds``."""
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            time.sleep(self.period_s)
            pose = self.track.latest()
            if pose is None or pose.axial_mm is None:
                continue
            yield time.time_ns(), pose.encoder_ticks, self.thickness_mm(pose.axial_mm, pose.omega_deg)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description="Place NDT samples on a C-scan with CPE poses.")
    ap.add_argument("probe", nargs="?", default=None, help="probe id (default: the first one alive)")
    ap.add_argument("--connect", default="tcp/127.0.0.1:7447", help="the daemon's zenoh endpoint")
    ap.add_argument("--mode", choices=["encoder", "time"], default="encoder", help="match samples by encoder count or by time")
    ap.add_argument("--seconds", type=float, default=20.0, help="how long to acquire")
    ap.add_argument("--od-mm", type=float, default=507.0, help="pipe outer diameter (mm)")
    ap.add_argument("--axial-mm", type=float, nargs=2, default=[-100.0, 900.0], metavar=("MIN", "MAX"))
    ap.add_argument("-o", "--output", default="cscan.pgm", help="C-scan image (PGM)")
    a = ap.parse_args(argv)

    track = PoseTrack(a.od_mm)
    cscan = CScan(a.od_mm, *a.axial_mm)
    placed = missed = 0
    with Client(connect=[a.connect]) as client:
        probe = a.probe
        if probe is None:
            found = client.probes(timeout=3.0)
            if not found:
                print("no CPE probe alive; start `cpe run` first", file=sys.stderr)
                return 1
            probe = found[0]
        client.subscribe(probe, on_pose=track.add)
        # A sample waits until the poses after it have arrived (they come some ms later).
        pending: deque[tuple[int, int | None, float]] = deque()
        for sample in FakeInstrument(track).samples(a.seconds):
            if a.mode == "encoder" and sample[1] is None:
                print("this probe has no axial encoder: use --mode time", file=sys.stderr)
                return 1
            pending.append(sample)
            while pending and track.covers(a.mode, pending[0][0]):
                stamp_ns, ticks, value = pending.popleft()
                where = track.at_ticks(ticks) if a.mode == "encoder" else track.at_time(stamp_ns)
                if where is not None and cscan.add(where[0], where[1], value):
                    placed += 1
                else:
                    missed += 1
    cscan.write_pgm(a.output)
    cells = int((cscan.count > 0).sum())
    print(f"{probe}: {placed} samples placed by {a.mode}, {missed} not placeable; "
          f"{cells} cells of {cscan.cell:g} mm visited; C-scan written to {a.output}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
