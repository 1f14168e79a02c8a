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

**Offline, with an .nde file** (``cpe export``, ``cpe process --nde``, ``cpe run --nde``)::

    cpe sim axial-tracks -o c.bin --truth t.csv --config-out c.toml
    cpe process c.bin --config c.toml -o poses.jsonl --coverage coverage.json
    cpe export poses.jsonl --config c.toml --coverage coverage.json -o session.nde
    python examples/cscan_integration.py --nde session.nde --truth t.csv --png cscan.png

reads each acquisition cycle's positions from the file as any C-scan tool would
(plain h5py: the ``allCycle`` mapping's ``Encoder`` datasets and their motion
devices' step resolutions, the heading beside them), simulates a gated
amplitude per cycle and per element of a linear array (the probe's footprint)
over a defect at a known axial and clock position -- measured where the probe
truly was (``--truth``, from the simulator) -- places each amplitude on the
file's ``discreteGrid`` by CPE's positions, and writes the peak per cell into
the same file as a ``CScanPeak`` dataset (group 1, with its ``CScanStatus``),
the Setup updated and validated against the official schema.  The defect shows
where the simulator put it when CPE's positions are right.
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


# --------------------------------------------------------------------------- offline: an .nde file

#: Elements of the simulated linear array across the footprint, and the defect's response.
ARRAY_ELEMENTS = 32
DEFECT_RADIUS_MM = 6.0  # 1/e radius of the gated amplitude around the defect
DEFECT_PEAK_PCT = 80.0
NOISE_PCT = 4.0  # background and noise of the gated amplitude (% full screen height)
CSCAN_GROUP_ID = 1


def _open_h5(path: str | Path, mode: str = "r"):
    import h5py

    try:
        return h5py.File(path, mode)
    except OSError:
        if mode != "r":
            raise SystemExit(f"{path} is still marked open by a live writer that stopped: run `h5clear -s {path}`")
        return h5py.File(path, "r", swmr=True, libver="latest")  # a live file, being written or left by a crash


def nde_positions(f) -> dict:
    """Every acquisition cycle's position from an .nde file, as a C-scan tool reads it.

    Returns ``t_s``, ``axial_mm`` and ``omega_deg`` per cycle (NaN where the file gives no
    position: no encoder, or a cycle CPE marks lost), ``alpha_deg``, the pipe's radius and the
    discreteGrid's dimensions (U, V).
    """
    import json

    setup = json.loads(f["Public/Setup"][()])
    devices = {d["id"]: d["encoder"] for d in setup["motionDevices"]}
    mappings = {next(k for k in m if k in ("discreteGrid", "allCycle")): m for m in setup["dataMappings"]}
    datasets = mappings["allCycle"]["allCycle"]["datasets"]
    by_name = {d["name"]: d for d in datasets}
    out = {}
    for d in datasets:
        if d.get("dataClass") != "Encoder":
            continue
        dim = d["dimensions"][0]
        enc = devices[dim["motionDeviceId"]]
        steps = f[d["path"]][: dim["quantity"]].astype(float)
        v = d["dataValue"]
        steps[(steps < v["unitMin"]) | (steps > v["unitMax"])] = np.nan  # outside the range: no position
        if enc["unit"] == "StepPerMeter":
            out["axial_mm"] = steps / enc["stepResolution"] * 1e3
        else:
            out["omega_deg"] = steps / enc["stepResolution"] * 360.0
    n = len(out["axial_mm"])
    out["t_s"] = f[by_name["Time"]["path"]][:n]
    out["alpha_deg"] = f[by_name["Heading"]["path"]][:n]
    out["radius_mm"] = setup["specimens"][0]["pipeGeometry"]["outerRadius"] * 1e3
    u, v = mappings["discreteGrid"]["discreteGrid"]["dimensions"]
    out["grid"] = (u, v)
    out["setup"] = setup
    return out


def _array_points(axial_mm, arc_mm, alpha_deg, width_mm):
    """(u, v) mm of each element of a linear array across body y, centred at M; shape (N, E)."""
    a = np.radians(alpha_deg)[:, None]
    s = np.linspace(-0.5 * width_mm, 0.5 * width_mm, ARRAY_ELEMENTS)[None, :]
    # body y on the unrolled chart is (-sin a, -cos a) (CONVENTIONS: alpha = +90 deg points to decreasing omega)
    return axial_mm[:, None] - s * np.sin(a), arc_mm[:, None] - s * np.cos(a)


def _truth_at(truth_csv: str | Path, t_s: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The simulator's true (axial_mm, omega_deg, alpha_deg) at each cycle time (interpolated)."""
    tr = np.genfromtxt(truth_csv, delimiter=",", names=True)
    omega = np.degrees(np.unwrap(np.radians(tr["omega_deg"])))
    return (np.interp(t_s, tr["t_s"], tr["axial_mm"]), np.interp(t_s, tr["t_s"], omega) % 360.0,
            np.interp(t_s, tr["t_s"], tr["alpha_deg"]))


def nde_cscan(path: str | Path, truth_csv: str | Path | None, defect_axial_mm: float, defect_omega_deg: float,
              width_mm: float | None = None, seed: int = 0) -> dict:
    """Simulate, place and store the C-scan in the .nde file; returns where the defect landed.

    Returns a dict: ``peak_cell`` and ``defect_cell`` as (u index, v index) on the grid,
    ``peak_axial_mm``, ``peak_omega_deg``, ``cells_off`` (the larger of the two index
    distances, around the circumference), ``cscan`` (U, V) in percent, NaN where no data.
    """
    import json

    rng = np.random.default_rng(seed)
    with _open_h5(path) as f:
        pos = nde_positions(f)
        cfg = json.loads(bytes(f["Private/CPE/Config"][()]).decode()) if "Private/CPE/Config" in f else {}
    if width_mm is None:
        width_mm = float(cfg.get("probe", {}).get("footprint_width_mm", 90.0))
    r = pos["radius_mm"]
    circ = 2 * math.pi * r
    # the instrument measures where the probe truly is ...
    if truth_csv is not None:
        ta, tw, tal = _truth_at(truth_csv, pos["t_s"])
    else:
        ta, tw, tal = pos["axial_mm"], pos["omega_deg"], pos["alpha_deg"]
    tu, tv = _array_points(ta, np.radians(tw) * r, tal, width_mm)
    dv = np.mod(tv - math.radians(defect_omega_deg) * r + 0.5 * circ, circ) - 0.5 * circ
    d2 = (tu - defect_axial_mm) ** 2 + dv**2
    amp = DEFECT_PEAK_PCT * np.exp(-d2 / DEFECT_RADIUS_MM**2) + NOISE_PCT * rng.random(tu.shape)
    # ... and the C-scan tool places it where CPE says the probe is
    ok = np.isfinite(pos["axial_mm"]) & np.isfinite(pos["omega_deg"])
    pu, pv = _array_points(pos["axial_mm"][ok], np.radians(pos["omega_deg"][ok]) * r, pos["alpha_deg"][ok], width_mm)
    u, v = pos["grid"]
    j = np.floor((pu * 1e-3 - u["offset"]) / u["resolution"]).astype(int)
    i = np.floor(np.mod(pv * 1e-3, circ * 1e-3) / v["resolution"]).astype(int) % v["quantity"]
    inside = (j >= 0) & (j < u["quantity"])
    cscan = np.full((u["quantity"], v["quantity"]), -1.0)
    np.maximum.at(cscan, (j[inside], i[inside]), amp[ok][inside])
    has = cscan >= 0
    write_cscan(path, np.where(has, cscan, 0.0), has, pos)
    pj, pi = np.unravel_index(np.argmax(cscan), cscan.shape)
    dj = int(math.floor((defect_axial_mm * 1e-3 - u["offset"]) / u["resolution"]))
    di = int(math.floor(math.radians(defect_omega_deg) * r * 1e-3 / v["resolution"])) % v["quantity"]
    around = min(abs(int(pi) - di), v["quantity"] - abs(int(pi) - di))
    return {
        "peak_cell": (int(pj), int(pi)),
        "defect_cell": (dj, di),
        "cells_off": max(abs(int(pj) - dj), around),
        "peak_axial_mm": (u["offset"] + (pj + 0.5) * u["resolution"]) * 1e3,
        "peak_omega_deg": math.degrees((pi + 0.5) * v["resolution"] * 1e3 / r),
        "peak_pct": float(cscan.max()),
        "cscan": np.where(has, cscan, np.nan),
        "grid": pos["grid"],
        "radius_mm": r,
    }


def write_cscan(path: str | Path, peak_pct: np.ndarray, has_data: np.ndarray, pos: dict) -> None:
    """Store the C-scan as group 1 (``CScanPeak`` + ``CScanStatus`` on the discreteGrid) and validate the Setup."""
    import json

    import h5py

    from cpe_service.report.nde import load_validators

    u, v = pos["grid"]
    dims = [dict(u), dict(v)]
    setup = pos["setup"]
    base = f"/Public/Groups/{CSCAN_GROUP_ID}/Datasets"
    group = {
        "id": CSCAN_GROUP_ID,
        "name": "Synthetic C-scan (examples/cscan_integration.py)",
        "datasets": [
            {"id": 0, "name": "Gated peak amplitude", "dataClass": "CScanPeak", "storageMode": "Paintbrush",
             "dataValue": {"min": 0, "max": 32767, "unitMin": 0.0, "unitMax": 100.0, "unit": "Percent"},
             "path": f"{base}/0-CScanPeak", "dimensions": dims},
            {"id": 1, "name": "Cells with data", "dataClass": "CScanStatus",
             "dataValue": {"unit": "Bitfield", "hasData": 1}, "path": f"{base}/1-CScanStatus", "dimensions": dims},
        ],
    }
    setup["groups"] = [g for g in setup["groups"] if g["id"] != CSCAN_GROUP_ID] + [group]
    load_validators().setup(setup)  # raises naming the first violation
    text = json.dumps(setup, indent=2)
    with _open_h5(path, "r+") as f:
        if f"/Public/Groups/{CSCAN_GROUP_ID}" in f:
            del f[f"/Public/Groups/{CSCAN_GROUP_ID}"]
        f.create_dataset(f"{base}/0-CScanPeak", data=np.rint(np.clip(peak_pct, 0, 100) / 100.0 * 32767).astype(np.uint16))
        f.create_dataset(f"{base}/1-CScanStatus", data=has_data.astype(np.uint8))
        del f["Public/Setup"]
        f.create_dataset("Public/Setup", data=text, dtype=h5py.string_dtype("utf-8", len(text.encode())))


def draw_cscan(result: dict, defect_axial_mm: float, defect_omega_deg: float, png: str | Path) -> None:
    """The C-scan on the unrolled pipe (axial across, clock down, 12:00 at the top) with the true defect."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    u, v = result["grid"]
    r = result["radius_mm"]
    x0 = u["offset"] * 1e3
    x1 = x0 + u["quantity"] * u["resolution"] * 1e3
    deg_per_row = 360.0 / v["quantity"]
    img = result["cscan"].T  # rows = clock, columns = axial
    rows = np.flatnonzero(np.isfinite(img).any(axis=1))
    y0, y1 = max(0.0, rows.min() * deg_per_row - 10), min(360.0, (rows.max() + 1) * deg_per_row + 10)
    fig = Figure(figsize=(9.0, 5.0), dpi=120, layout="constrained")
    FigureCanvasAgg(fig)
    ax = fig.add_subplot()
    im = ax.imshow(np.ma.masked_invalid(img), extent=(x0, x1, 360.0, 0.0), aspect="auto", cmap="viridis",
                   vmin=0, vmax=100, interpolation="nearest")
    ax.set_ylim(y1, y0)
    ax.plot([defect_axial_mm], [defect_omega_deg], marker="o", ms=22, mfc="none", mec="red", mew=2)
    ax.annotate(f"simulated defect\n{defect_axial_mm:.0f} mm, {defect_omega_deg:.1f}\u00b0",
                (defect_axial_mm, defect_omega_deg), xytext=(25, -30), textcoords="offset points", color="red",
                fontsize=9)
    ax.set_xlabel("axial position (mm, downstream \u2192)")
    ax.set_ylabel("clock angle \u03c9 (deg from 12:00, looking downstream)")
    ax.set_title(f"CScanPeak placed by CPE's positions (peak {result['peak_axial_mm']:.0f} mm, "
                 f"{result['peak_omega_deg']:.1f}\u00b0; {result['cells_off']} cell(s) from the truth)",
                 fontsize=10, loc="left")
    fig.colorbar(im, ax=ax, label="gated amplitude (% FSH)")
    fig.savefig(str(png))


def main_nde(a: argparse.Namespace) -> int:
    res = nde_cscan(a.nde, a.truth, a.defect_axial_mm, a.defect_omega_deg, seed=a.seed)
    print(f"{a.nde}: CScanPeak written (group {CSCAN_GROUP_ID}); peak {res['peak_pct']:.0f} % at "
          f"{res['peak_axial_mm']:.1f} mm, {res['peak_omega_deg']:.2f} deg; the defect is at "
          f"{a.defect_axial_mm:.1f} mm, {a.defect_omega_deg:.2f} deg: {res['cells_off']} cell(s) off")
    if a.png:
        draw_cscan(res, a.defect_axial_mm, a.defect_omega_deg, a.png)
        print(f"picture: {a.png}")
    return 0


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description="Place NDT samples on a C-scan with CPE poses.")
    ap.add_argument("probe", nargs="?", default=None, help="probe id (default: the first one alive)")
    ap.add_argument("--connect", default="tcp/127.0.0.1:7447", help="the daemon's zenoh endpoint")
    ap.add_argument("--mode", choices=["encoder", "time"], default="encoder", help="match samples by encoder count or by time")
    ap.add_argument("--seconds", type=float, default=20.0, help="how long to acquire")
    ap.add_argument("--od-mm", type=float, default=507.0, help="pipe outer diameter (mm)")
    ap.add_argument("--axial-mm", type=float, nargs=2, default=[-100.0, 900.0], metavar=("MIN", "MAX"))
    ap.add_argument("-o", "--output", default="cscan.pgm", help="C-scan image (PGM)")
    ap.add_argument("--nde", metavar="SESSION.nde", help="offline: place a synthetic C-scan into this .nde file")
    ap.add_argument("--truth", metavar="CSV", help="with --nde: the simulator's truth (`cpe sim --truth`)")
    ap.add_argument("--defect-axial-mm", type=float, default=250.0, help="with --nde: the defect's axial position")
    ap.add_argument("--defect-omega-deg", type=float, default=105.0, help="with --nde: the defect's clock angle")
    ap.add_argument("--seed", type=int, default=0, help="with --nde: noise seed")
    ap.add_argument("--png", metavar="FILE", help="with --nde: draw the C-scan (needs matplotlib)")
    a = ap.parse_args(argv)
    if a.nde:
        return main_nde(a)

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
