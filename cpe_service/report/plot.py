"""Pictures of the coverage: the unrolled pipe (C-scan chart) and a clock face.

:func:`plot_coverage` draws, side by side:

* the unrolled pipe: axial mm across, the clock down the side (12:00 at the
  top, hour labels, as CONVENTIONS' chart: arc grows downward), the covered
  cells (darker where tracks overlap), the region of interest dashed, each
  gap outlined in red and labelled with its clock range, axial range and
  area, and each track's path (M) with its number, direction and drift;
* a clock face of the pipe's cross-section as the inspector sees it
  (``display.clock_view``), with the covered clock sectors at the probe's
  current axial position, the gaps there, and the probe at its last pose.

Poses files carry no events, so :func:`pose_events` rebuilds the track
boundaries from the pose fields: ``scanning`` edges become ``scan_start`` /
``scan_stop`` (when any pose is scanning), a change of ``track`` becomes
``index``.  matplotlib is imported inside the functions (Agg canvas, no
global backend switch).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ..contact.geometry import clock_string
from ..coverage import CoverageMap, decode_grid
from ..coverage.gaps import label_gap_cells

#: Colours: uncovered, covered once, twice, three times or more.
_CELL_COLOURS = ("#ffffff", "#a6cee3", "#4a90c2", "#1f4e8c")
_GAP_COLOUR = "#d62728"
_TRACK_COLOURS = ("#222222", "#6a3d9a", "#b15928", "#33a02c", "#e31a1c", "#ff7f00")


def pose_events(poses: Sequence[dict[str, Any]]) -> list[dict[str, Any]]:
    """Track-boundary events implied by the pose fields (``scanning``, ``track``)."""
    events: list[dict[str, Any]] = []
    use_scan = any(p.get("scanning") for p in poses)
    prev_scan = False
    prev_track = None
    for p in poses:
        t = p.get("t_s")
        if use_scan:
            s = bool(p.get("scanning"))
            if s != prev_scan:
                events.append({"t_s": t, "event": "scan_start" if s else "scan_stop"})
                prev_scan = s
        tr = p.get("track")
        if tr is not None and prev_track is not None and tr != prev_track:
            events.append({"t_s": t, "event": "index"})
        if tr is not None:
            prev_track = tr
    return events


def coverage_from_poses(poses: Sequence[dict[str, Any]], config: Any) -> CoverageMap:
    """A CoverageMap fed with the poses and the events :func:`pose_events` implies."""
    cmap = CoverageMap(config)
    cmap.update(list(poses), pose_events(poses))
    cmap.update([], [{"t_s": poses[-1].get("t_s") if poses else 0.0, "event": "scan_stop"}] if poses else [])
    return cmap


def _track_paths(
    poses: Sequence[dict[str, Any]], events: list[dict[str, Any]]
) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """(axial_mm, omega_deg, alpha_deg) of M per scanned stretch, split at the track boundaries."""
    t = np.array([p.get("t_s") or 0.0 for p in poses], dtype=float)
    ax = np.array([np.nan if p.get("axial_mm") is None else p["axial_mm"] for p in poses], dtype=float)
    om = np.array([np.nan if p.get("omega_deg") is None else p["omega_deg"] for p in poses], dtype=float)
    al = np.array([np.nan if p.get("alpha_deg") is None else p["alpha_deg"] for p in poses], dtype=float)
    on = np.array([p.get("on_pipe", True) is not False and p.get("quality") != "lost" for p in poses], dtype=bool)
    scanning = np.ones(len(poses), dtype=bool)
    if any(e["event"] in ("scan_start", "scan_stop") for e in events):
        scanning[:] = False
        state, k = False, 0
        ev = sorted(events, key=lambda e: e["t_s"])
        for i, ti in enumerate(t):
            while k < len(ev) and ev[k]["t_s"] <= ti:
                state = {"scan_start": True, "scan_stop": False}.get(ev[k]["event"], state)
                k += 1
            scanning[i] = state
    cuts = sorted({int(np.searchsorted(t, e["t_s"])) for e in events if e["event"] == "index"})
    keep = on & scanning & np.isfinite(ax) & np.isfinite(om)
    paths = []
    bounds = [0, *cuts, len(poses)]
    for a, b in zip(bounds[:-1], bounds[1:]):
        sel = np.flatnonzero(keep[a:b]) + a
        if sel.size >= 2:
            paths.append((ax[sel], om[sel], al[sel]))
    return paths


def _view(record: dict[str, Any]) -> tuple[float, float]:
    """(y0, span) of the chart in unwrapped degrees: the ROI with a margin, or the whole pipe."""
    roi = record.get("roi")
    if not roi:
        return 0.0, 360.0
    w0, w1 = roi["omega_min_deg"], roi["omega_max_deg"]
    span = (w1 - w0) % 360.0 or 360.0
    if span >= 270.0:
        return 0.0, 360.0
    margin = max(15.0, 0.15 * span)
    return w0 - margin, span + 2 * margin


def _unwrap_to(y: np.ndarray, y0: float) -> np.ndarray:
    return np.mod(y - y0, 360.0) + y0


def _gap_mask(covered: np.ndarray, gaps: list[dict[str, Any]], x_edges: np.ndarray, y_edges: np.ndarray) -> np.ndarray:
    """Cells of the uncovered regions that the record's gaps name (by their boxes)."""
    xc = 0.5 * (x_edges[:-1] + x_edges[1:])
    yc = 0.5 * (y_edges[:-1] + y_edges[1:])
    return label_gap_cells(covered, gaps, xc, yc) > 0


def plot_coverage(
    output: str | Path,
    poses: Sequence[dict[str, Any]],
    config: Any,
    record: dict[str, Any] | None = None,
    grid: dict[str, Any] | None = None,
    title: str | None = None,
    dpi: int = 150,
) -> dict[str, Any]:
    """Draw the coverage map and clock face to ``output`` (.png or .svg).

    Poses smoothed by ``cpe process --smooth`` (flag ``smoothed``) are drawn as
    any others; the subtitle says that they are.

    Args:
        poses: pose records (CONVENTIONS), in time order.
        config: the configuration (footprint, pipe, coverage, display).
        record: a coverage record to show (gaps, tracks, warnings); default:
            computed from the poses.
        grid: a grid payload (``CoverageMap.grid_payload()``) to show; default:
            computed from the poses.
        title: first line of the title; default from the record.

    Returns:
        The coverage record shown.
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.collections import LineCollection
    from matplotlib.colors import BoundaryNorm, ListedColormap
    from matplotlib.figure import Figure
    from matplotlib.patches import Rectangle
    from matplotlib.ticker import FuncFormatter

    upstream = config["display"]["clock_view"] == "upstream"
    cmap_obj = coverage_from_poses(poses, config) if (record is None or grid is None) else None
    if record is None:
        record = cmap_obj.record()
    if grid is None:
        grid = cmap_obj.grid_payload(with_counts=True)
    counts = decode_grid(grid, counts="counts" in grid).astype(np.uint8)
    n_rows, n_cols = counts.shape
    dpr = 360.0 / n_rows
    ax_cell = grid["axial_cell_mm"]
    c_origin = round(grid["origin"]["axial_mm"] / ax_cell)
    events = pose_events(poses)
    paths = _track_paths(poses, events)

    # ---------------------------------------------------------------- chart window
    y0, span = _view(record)
    y1 = y0 + span
    roi = record.get("roi")
    xs = [c_origin * ax_cell, (c_origin + n_cols) * ax_cell]
    if roi:
        xs += [roi["axial_min_mm"], roi["axial_max_mm"]]
    for pa, _, _ in paths:
        xs += [float(np.nanmin(pa)), float(np.nanmax(pa))]
    x_lo, x_hi = min(xs), max(xs)
    pad = max(20.0, 0.04 * (x_hi - x_lo))
    x_lo, x_hi = x_lo - pad, x_hi + pad
    c_lo, c_hi = math.floor(x_lo / ax_cell), math.ceil(x_hi / ax_cell)
    r_lo, r_hi = math.floor(y0 / dpr), math.ceil(y1 / dpr)
    img = np.zeros((r_hi - r_lo, c_hi - c_lo), dtype=np.uint8)
    a, b = max(c_lo, c_origin), min(c_hi, c_origin + n_cols)
    if b > a:
        rows = np.mod(np.arange(r_lo, r_hi), n_rows)
        img[:, a - c_lo : b - c_lo] = counts[rows][:, a - c_origin : b - c_origin]
    x_edges = np.arange(c_lo, c_hi + 1) * ax_cell
    y_edges = np.arange(r_lo, r_hi + 1) * dpr

    fig = Figure(figsize=(14.0, 6.6), dpi=dpi, layout="constrained")
    FigureCanvasAgg(fig)
    gs = fig.add_gridspec(1, 2, width_ratios=[3.1, 1.0])
    ax = fig.add_subplot(gs[0, 0])
    cax = fig.add_subplot(gs[0, 1], aspect="equal")

    # ---------------------------------------------------------------- covered cells
    cell_cmap = ListedColormap(_CELL_COLOURS)
    norm = BoundaryNorm([-0.5, 0.5, 1.5, 2.5, 256], cell_cmap.N)
    ax.pcolormesh(x_edges, y_edges, img, cmap=cell_cmap, norm=norm, shading="flat", rasterized=True)
    ax.set_facecolor("#ffffff")

    # ROI
    if roi:
        rw0 = _unwrap_to(np.array([roi["omega_min_deg"]]), y0)[0]
        rspan = (roi["omega_max_deg"] - roi["omega_min_deg"]) % 360.0 or 360.0
        ax.add_patch(
            Rectangle(
                (roi["axial_min_mm"], rw0), roi["axial_max_mm"] - roi["axial_min_mm"], rspan,
                fill=False, ls=(0, (5, 4)), lw=1.0, ec="#555555", zorder=3,
            )
        )

    # ---------------------------------------------------------------- gaps
    gaps = record.get("gaps") or []
    gap_mask = _gap_mask(img > 0, gaps, x_edges, y_edges) if gaps else np.zeros(img.shape, bool)
    if gap_mask.any():
        xc = 0.5 * (x_edges[:-1] + x_edges[1:])
        yc = 0.5 * (y_edges[:-1] + y_edges[1:])
        shade = np.ma.masked_where(~gap_mask, np.ones(img.shape))
        ax.pcolormesh(x_edges, y_edges, shade, cmap=ListedColormap([_GAP_COLOUR]), alpha=0.35, shading="flat",
                      rasterized=True, zorder=2)
        padded = np.pad(gap_mask.astype(float), 1)
        dx, dy = np.diff(x_edges).mean(), np.diff(y_edges).mean()
        ax.contour(np.r_[xc[0] - dx, xc, xc[-1] + dx], np.r_[yc[0] - dy, yc, yc[-1] + dy], padded, levels=[0.5],
                   colors=[_GAP_COLOUR], linewidths=1.6, zorder=4)
    for i, g in enumerate(gaps[:8], start=1):
        gw0 = _unwrap_to(np.array([g["omega_min_deg"]]), y0)[0]
        gspan = (g["omega_max_deg"] - g["omega_min_deg"]) % 360.0 or 360.0
        gx = 0.5 * (g["axial_min_mm"] + g["axial_max_mm"])
        inset = 0.12 * (x_hi - x_lo)
        tx = min(max(gx, x_lo + inset), x_hi - inset)
        gy = gw0 + 0.5 * gspan
        text = (
            f"gap {i}: {g['clock_from']}\u2013{g['clock_to']}\n"
            f"{g['axial_min_mm']:.0f}\u2013{g['axial_max_mm']:.0f} mm, {g['area_mm2'] / 100:.0f} cm\u00b2"
        )
        ty = gy + (0.12 if gy < y0 + 0.5 * span else -0.12) * span
        ax.annotate(
            text, (gx, gy), xytext=(tx, ty), ha="center", va="center", fontsize=9, color=_GAP_COLOUR, zorder=6,
            fontweight="bold",
            bbox={"boxstyle": "round,pad=0.3", "fc": "white", "ec": _GAP_COLOUR, "alpha": 0.92},
            arrowprops={"arrowstyle": "-|>", "color": _GAP_COLOUR, "lw": 1.2},
        )

    # ---------------------------------------------------------------- track lines
    tracks = record.get("tracks") or []
    circ = grid["circumference_mm"]
    for k, (pa, pw, pal) in enumerate(paths):
        colour = _TRACK_COLOURS[k % len(_TRACK_COLOURS)]
        yw = _unwrap_to(pw, y0)
        # steps along the scan direction solid; sliding sideways (repositioning) dashed
        du = np.diff(pa)
        dv = np.radians(np.diff(yw)) * circ / (2 * math.pi)
        a_rad = np.radians(np.nan_to_num(pal[:-1]))
        adv = np.abs(du * np.cos(a_rad) - dv * np.sin(a_rad))
        scan_step = adv >= 0.5 * np.hypot(du, dv)
        ok = np.abs(np.diff(yw)) < 180.0
        segs = np.stack([np.c_[pa[:-1], yw[:-1]], np.c_[pa[1:], yw[1:]]], axis=1)
        ax.add_collection(LineCollection(segs[ok & scan_step], colors=colour, linewidths=1.4, zorder=5))
        ax.add_collection(LineCollection(segs[ok & ~scan_step], colors=colour, linewidths=0.9, linestyles=(0, (2, 2)),
                                         zorder=5, alpha=0.7))
        n = len(pa)
        i0, i1 = int(0.55 * n), min(n - 1, int(0.55 * n) + max(2, n // 20))
        if abs(yw[i1] - yw[i0]) < 180.0 and (pa[i1] != pa[i0] or yw[i1] != yw[i0]):
            ax.annotate("", (pa[i1], yw[i1]), xytext=(pa[i0], yw[i0]), zorder=5,
                        arrowprops={"arrowstyle": "-|>", "color": colour, "lw": 1.4, "mutation_scale": 14})
        label = f"T{k + 1}"
        if k < len(tracks) and tracks[k].get("drift_deg_per_m") is not None:
            label += f"  {tracks[k]['drift_deg_per_m']:+.1f}\u00b0/m"
        ax.text(pa[0], yw[0], label, fontsize=8.5, color=colour, ha="left" if pa[0] <= pa[-1] else "right",
                va="bottom", zorder=6, bbox={"boxstyle": "round,pad=0.15", "fc": "white", "ec": "none", "alpha": 0.8})

    # ---------------------------------------------------------------- axes
    ax.set_xlim(x_lo, x_hi)
    ax.set_ylim(y1, y0)  # 12:00 (low omega) at the top, arc grows downward
    hour_step = 30.0 if span > 120.0 else 15.0
    ticks = np.arange(math.ceil(y0 / hour_step) * hour_step, y1 + 1e-9, hour_step)
    ax.set_yticks(ticks, [clock_string(t % 360.0, upstream) for t in ticks])
    minor = np.arange(math.ceil(y0 / 7.5) * 7.5, y1 + 1e-9, 7.5)
    ax.set_yticks(minor, minor=True)
    ax.grid(True, which="major", color="#bbbbbb", lw=0.5, ls=":")
    ax.set_xlabel("axial position (mm, downstream \u2192)")
    ax.set_ylabel(f"clock position (looking {'upstream' if upstream else 'downstream'})")
    sec = ax.secondary_yaxis("right", functions=(lambda y: y, lambda y: y))
    sec.yaxis.set_major_formatter(FuncFormatter(lambda y, _: f"{y % 360.0:.0f}"))
    sec.set_ylabel("\u03c9 (deg)")
    frac = record.get("covered_fraction", 0.0)
    head = title or "Coverage of the unrolled pipe"
    sub = f"{frac:.1%} of the region covered \u00b7 {len(tracks)} tracks \u00b7 {len(gaps)} gap{'s' if len(gaps) != 1 else ''}"
    n_smoothed = sum("smoothed" in (p.get("flags") or ()) for p in poses)
    if n_smoothed:
        # the session smoothed after the fact (cpe process --smooth)
        sub += " \u00b7 smoothed (RTS)"
    ax.set_title(f"{head}\n{sub}", loc="left", fontsize=12)
    warnings = record.get("warnings") or []
    if warnings:
        ax.text(1.0, 1.01, "\n".join("\u26a0 " + w for w in warnings[:4]), transform=ax.transAxes, ha="right",
                va="bottom", fontsize=9, color=_GAP_COLOUR)
    # legend
    from matplotlib.patches import Patch

    handles = [
        Patch(fc=_CELL_COLOURS[1], ec="#999999", label="covered"),
        Patch(fc=_CELL_COLOURS[2], ec="#999999", label="covered twice (overlap)"),
        Patch(fc=_GAP_COLOUR, alpha=0.45, ec=_GAP_COLOUR, label="gap"),
        Patch(fc="none", ec="#555555", ls="--", label="region of interest"),
    ]
    ax.legend(handles=handles, loc="lower right", fontsize=8, framealpha=0.9)

    # ---------------------------------------------------------------- clock face
    _clock_face(cax, poses, counts, c_origin, ax_cell, gaps, upstream)

    fig.savefig(str(output), dpi=dpi)
    return record


def _clock_face(ax, poses, counts, c_origin, ax_cell, gaps, upstream: bool) -> None:
    """Pipe cross-section with the coverage at the probe's axial position and the probe."""
    from matplotlib.patches import Circle, Wedge

    n_rows = counts.shape[0]
    sign = -1.0 if upstream else 1.0

    def xy(omega_deg, radius):
        w = np.radians(omega_deg)
        return sign * radius * np.sin(w), radius * np.cos(w)

    def theta(omega_deg):  # matplotlib angle (deg, counter-clockwise from +x) of a clock angle
        return 90.0 - sign * omega_deg

    ax.add_patch(Circle((0, 0), 1.0, fc="#eeeeee", ec="#444444", lw=1.5))
    ax.add_patch(Circle((0, 0), 0.86, fc="white", ec="#999999", lw=0.8))
    for h in range(12):
        w = h * 30.0
        x0, y0 = xy(w, 1.0)
        x1, y1 = xy(w, 0.93)
        ax.plot([x0, x1], [y0, y1], color="#444444", lw=1.2)
        tx, ty = xy(w, 0.74)
        ax.text(tx, ty, clock_string(w, upstream).split(":")[0], ha="center", va="center", fontsize=10)
    last = poses[-1] if poses else None
    col = None
    if last is not None and last.get("axial_mm") is not None:
        col = math.floor(last["axial_mm"] / ax_cell) - c_origin
        if col in (-1, counts.shape[1]):  # at the very edge of the scanned range: its last cell
            col = min(max(col, 0), counts.shape[1] - 1)
    ring = np.zeros(n_rows, dtype=np.uint8)
    if col is not None and 0 <= col < counts.shape[1]:
        ring = counts[:, col]
    dpr = 360.0 / n_rows
    # covered sectors at this axial position, merged into runs
    cov = ring > 0
    if cov.any():
        edges = np.flatnonzero(np.diff(np.r_[0, cov.astype(int), 0]))
        for r0, r1 in zip(edges[::2], edges[1::2]):
            a0, a1 = sorted((theta(r0 * dpr), theta(r1 * dpr)))
            ax.add_patch(Wedge((0, 0), 1.12, a0, a1, width=0.1, fc=_CELL_COLOURS[2], ec="none"))
    here = last["axial_mm"] if last is not None and last.get("axial_mm") is not None else None
    for g in gaps:
        if here is not None and g["axial_min_mm"] <= here <= g["axial_max_mm"]:
            span = (g["omega_max_deg"] - g["omega_min_deg"]) % 360.0 or 360.0
            a0, a1 = sorted((theta(g["omega_min_deg"]), theta(g["omega_min_deg"] + span)))
            ax.add_patch(Wedge((0, 0), 1.12, a0, a1, width=0.1, fc=_GAP_COLOUR, ec="none"))
    if last is not None and last.get("omega_deg") is not None:
        w = float(last["omega_deg"])
        hx, hy = xy(w, 0.88)
        ax.annotate("", (hx, hy), xytext=(0, 0), arrowprops={"arrowstyle": "-|>", "color": "#111111", "lw": 2.0})
        px, py = xy(w, 1.0)
        ax.add_patch(Circle((px, py), 0.06, fc="#ffcc00", ec="#111111", lw=1.2, zorder=5))
        lines = [clock_string(w, upstream), f"\u03c9 {w:.1f}\u00b0"]
        if last.get("alpha_deg") is not None:
            lines[-1] += f"   \u03b1 {float(last['alpha_deg']):+.1f}\u00b0"
        if here is not None:
            lines.append(f"axial {here:.0f} mm")
            lines.append("outer ring: covered here (blue), gaps (red)")
        ax.text(0, -1.33, "\n".join(lines), ha="center", va="top", fontsize=11)
    ax.set_xlim(-1.3, 1.3)
    ax.set_ylim(-1.75, 1.3)
    ax.set_axis_off()
    ax.set_title(f"now, looking {'upstream' if upstream else 'downstream'}", fontsize=11)
