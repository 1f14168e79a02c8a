"""The .nde layout CPE writes: HDF5 paths, encoder resolutions, and the JSON datasets.

The file follows the NDE open file format 4.3 (``schemas/`` holds its official
JSON Schemas, MIT licence).  See ``docs/nde.md`` for the frames and signs; in short:

* the pipe is ``specimens[0].pipeGeometry`` (``outerRadius`` = OD / 2, its
  ``Outside`` surface id 0); the General Mapping scenario's surface frame is
  U = axial position (CPE's +X, downstream), W = into the wall, V = W x U =
  the direction of increasing omega (clockwise looking downstream), V = 0 at
  12:00; so U is ``axial_mm`` and V is ``arc_mm`` (r * omega), in metres;
* motion device 0 is the axial (wheel) encoder: a linear encoder of
  :data:`AXIAL_STEPS_PER_M` steps per metre, one step per micrometre (pose
  records resolve 1e-3 mm); motion device 1 is CPE's clock position: a rotary
  encoder of :data:`AROUND_STEPS_PER_REV` steps per revolution, one step per
  1e-4 degree (the records' resolution), counting with omega;
* data mapping 0 is a ``discreteGrid`` at the coverage cell size, U = ``Along``
  (axial columns), V = around (arc rows, the whole circumference); data
  mapping 1 is an ``allCycle`` mapping: one acquisition cycle per pose record.

Everything is SI at the file's edge as the format wants (m, s, degrees); the
names below say their units.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from datetime import datetime, timezone
from typing import Any

FORMAT_VERSION = "4.3.0"
SETUP_SCHEMA = "Setup-Schema-4.3.0.json"
PROPERTIES_SCHEMA = "Properties-Schema-4.3.0.json"

#: Linear resolution of the axial encoder (motion device 0): 1 step = 1 um.
AXIAL_STEPS_PER_M = 1_000_000
#: Rotary resolution of the clock position (motion device 1): 1 step = 1e-4 deg.
AROUND_STEPS_PER_REV = 3_600_000
#: Encoder value of a cycle without a position (no encoder, or a ``lost`` pose): int32 min,
#: outside the declared ``unitMin``..``unitMax`` of the encoder datasets.
NO_POSITION = -(2**31)
#: ``EncoderTicks`` of a cycle whose pose had no encoder count (int64 min).
NO_TICKS = -(2**63)
INT32_MAX = 2**31 - 1
INT64_MAX = 2**63 - 1

QUALITY_CODES: dict[str, int] = {"ok": 0, "degraded": 1, "lost": 2}
#: ``/Private/CPE/Cycles/State`` bits.
STATE_ON_PIPE = 1
STATE_SCANNING = 2

GRID_MAPPING_ID = 0
CYCLE_MAPPING_ID = 1
AXIAL_DEVICE_ID = 0
CLOCK_DEVICE_ID = 1
COVERAGE_GROUP_ID = 0

CYCLES_PATH = f"/Public/DataMappings/{CYCLE_MAPPING_ID}/Datasets"
COVERAGE_STATUS_PATH = f"/Public/Groups/{COVERAGE_GROUP_ID}/Datasets/0-CScanStatus"
PRIVATE = "/Private/CPE"
PRIVATE_CYCLES = f"{PRIVATE}/Cycles"
PRIVATE_GRID = f"{PRIVATE}/Grid"
SETUP_PATH = "/Public/Setup"
PROPERTIES_PATH = "/Properties"
#: The live writer's Setup dataset is a fixed-length string of this capacity (bytes),
#: rewritten in place every second (SWMR allows no new objects); closed, it is exact.
SETUP_CAPACITY = 1 << 16


@dataclass(frozen=True)
class Channel:
    """One per-cycle dataset of the ``allCycle`` mapping.

    ``key`` names the column (:mod:`.columns`), ``unit`` the ``dataValue.unit``;
    the encoder datasets (``encoder``) carry ``dataClass: Encoder``, the others
    none (the schema allows it): they are CPE's values for the same cycles.
    """

    id: int
    key: str
    name: str
    unit: str
    dtype: str
    device: int
    encoder: bool = False

    @property
    def path(self) -> str:
        return f"{CYCLES_PATH}/{self.id}-{'Encoder' if self.encoder else self.name}"


CHANNELS: tuple[Channel, ...] = (
    Channel(0, "axial_steps", "AxialPosition", "Step", "<i4", AXIAL_DEVICE_ID, encoder=True),
    Channel(1, "clock_steps", "ClockPosition", "Step", "<i4", CLOCK_DEVICE_ID, encoder=True),
    Channel(2, "omega_deg", "Omega", "Degree", "<f8", CLOCK_DEVICE_ID),
    Channel(3, "omega_std_deg", "OmegaSigma", "Degree", "<f8", CLOCK_DEVICE_ID),
    Channel(4, "t_s", "Time", "Second", "<f8", CLOCK_DEVICE_ID),
    Channel(5, "alpha_deg", "Heading", "Degree", "<f8", CLOCK_DEVICE_ID),
    Channel(6, "alpha_std_deg", "HeadingSigma", "Degree", "<f8", CLOCK_DEVICE_ID),
    Channel(7, "quality", "Quality", "Enumeration", "u1", CLOCK_DEVICE_ID),
    Channel(8, "track", "Track", "Index", "<u4", CLOCK_DEVICE_ID),
    Channel(9, "encoder_ticks", "EncoderTicks", "Step", "<i8", AXIAL_DEVICE_ID),
    Channel(10, "stamp_ns", "HostTime", "Nanosecond", "<i8", CLOCK_DEVICE_ID),
)

#: CPE's own per-cycle columns under ``/Private/CPE/Cycles`` (name -> (column, dtype)).
PRIVATE_CHANNELS: dict[str, tuple[str, str]] = {
    "Axial": ("axial_mm", "<f8"),  # axial_mm of every pose (NaN: null), lost ones included
    "Sequence": ("seq", "<i8"),
    "State": ("state", "u1"),  # STATE_ON_PIPE | STATE_SCANNING
    "Flags": ("flags", "<u4"),  # row of FlagSets
}


@dataclass(frozen=True)
class GridInfo:
    """The coverage grid's geometry (CPE's: rows = arc from 12:00, columns = axial).

    Cell ``(column j, row i)`` spans axial ``[origin_axial_mm + j * axial_cell_mm, + axial_cell_mm)``
    and arc ``[i * arc_cell_mm, (i + 1) * arc_cell_mm)``.
    """

    origin_axial_mm: float
    axial_cell_mm: float
    arc_cell_mm: float
    n_cols: int
    n_rows: int


@dataclass(frozen=True)
class SessionInfo:
    """What the Setup says about the session, from the configuration."""

    od_mm: float
    wall_mm: float
    rate_hz: float
    probe_id: str
    method: str
    app_version: str

    @classmethod
    def from_config(cls, config: Any, app_version: str) -> "SessionInfo":
        pipe = config["pipe"]
        nde = config["nde"]
        return cls(
            od_mm=float(pipe["od_mm"]),
            wall_mm=float(pipe["wall_mm"]),
            rate_hz=float(config["estimator"]["rate_hz"]),
            probe_id=str(config["probe"]["id"]),
            method=str(nde["method"]),
            app_version=app_version,
        )


def now_rfc3339() -> str:
    """The current UTC time as an RFC 3339 date-time (the schemas' ``date``)."""
    return datetime.now(timezone.utc).isoformat(timespec="seconds")


def properties(info: SessionInfo, created: str) -> dict[str, Any]:
    """The ``Properties`` JSON dataset."""
    return {
        "$schema": f"./{PROPERTIES_SCHEMA}",
        "file": {
            "createdByAppName": "CPE",
            "createdByAppVersion": info.app_version,
            "creationDate": created,
            "creationFormatVersion": FORMAT_VERSION,
            "formatVersion": FORMAT_VERSION,
            "description": (
                f"CPE session of probe {info.probe_id}: every pose as an acquisition cycle "
                "(allCycle mapping) and the coverage on the unrolled pipe (discreteGrid mapping)"
            ),
        },
        "methods": [info.method],
    }


def _dim(axis: str, name: str, quantity: int, resolution_m: float, offset_m: float, device: int) -> dict[str, Any]:
    return {
        "axis": axis,
        "name": name,
        "quantity": int(quantity),
        "resolution": float(resolution_m),
        "offset": float(offset_m),
        "motionDeviceId": device,
        "unit": "Meter",
    }


def grid_dimensions(grid: GridInfo) -> list[dict[str, Any]]:
    """``[UCoordinate, VCoordinate]`` of the coverage grid (in the HDF5 datasets' order)."""
    return [
        _dim("UCoordinate", "Along", grid.n_cols, grid.axial_cell_mm * 1e-3, grid.origin_axial_mm * 1e-3,
             AXIAL_DEVICE_ID),
        _dim("VCoordinate", "Around", grid.n_rows, grid.arc_cell_mm * 1e-3, 0.0, CLOCK_DEVICE_ID),
    ]


def channel_value_range(ch: Channel, observed_max: dict[str, float]) -> tuple[float, float]:
    """``(min, max)`` a channel's values can take (stored = physical: identity mapping).

    Fixed for most; the sigmas, the time and the track grow with what was written
    (``observed_max``: column key -> largest finite value so far).
    """
    seen = observed_max.get(ch.key, 0.0)
    fixed = {
        "axial_steps": (-INT32_MAX, INT32_MAX),
        "clock_steps": (0, AROUND_STEPS_PER_REV - 1),
        "omega_deg": (0.0, 360.0),
        "alpha_deg": (-180.0, 180.0),
        "quality": (0, max(QUALITY_CODES.values())),
        "encoder_ticks": (-INT64_MAX, INT64_MAX),
        "stamp_ns": (0, INT64_MAX),
    }
    if ch.key in fixed:
        return fixed[ch.key]
    if ch.key in ("omega_std_deg", "alpha_std_deg"):
        return 0.0, max(360.0, math.ceil(seen))
    if ch.key == "track":
        return 0, max(1, int(seen))
    return 0.0, max(1.0, math.ceil(seen))  # t_s


def setup(
    info: SessionInfo,
    grid: GridInfo,
    n_cycles: int,
    observed_max: dict[str, float] | None = None,
    extra_groups: list[dict[str, Any]] | None = None,
) -> dict[str, Any]:
    """The ``Setup`` JSON dataset.

    Args:
        grid: the coverage grid's geometry (at least one cell each way).
        n_cycles: acquisition cycles (pose records) in the allCycle datasets;
            with none the allCycle mapping is left out (its quantity must be >= 1).
        observed_max: largest values written per column (see :func:`channel_value_range`).
        extra_groups: more inspection groups (e.g. a C-scan placed on the grid).
    """
    observed_max = observed_max or {}
    dims = grid_dimensions(grid)
    mappings: list[dict[str, Any]] = [
        {
            "id": GRID_MAPPING_ID,
            "specimenId": 0,
            "surfaceId": 0,
            "discreteGrid": {"scanPattern": "RasterScan", "uCoordinateOrientation": "Along", "dimensions": dims},
        }
    ]
    if n_cycles > 0:
        datasets = []
        for ch in CHANNELS:
            lo, hi = channel_value_range(ch, observed_max)
            ds: dict[str, Any] = {"id": ch.id}
            if ch.encoder:
                ds["dataClass"] = "Encoder"
            ds["name"] = ch.name
            ds["dataValue"] = {"unit": ch.unit, "unitMin": lo, "unitMax": hi, "min": lo, "max": hi}
            ds["dimensions"] = [{"axis": "AcquisitionCycle", "quantity": int(n_cycles), "motionDeviceId": ch.device}]
            ds["path"] = ch.path
            datasets.append(ds)
        mappings.append({"id": CYCLE_MAPPING_ID, "specimenId": 0, "surfaceId": 0, "allCycle": {"datasets": datasets}})
    coverage_group = {
        "id": COVERAGE_GROUP_ID,
        "name": "CPE coverage",
        "usage": "Coverage",
        "datasets": [
            {
                "id": 0,
                "name": "Swept cells",
                "dataClass": "CScanStatus",
                "dataValue": {"unit": "Bitfield", "hasData": 1},
                "path": COVERAGE_STATUS_PATH,
                "dimensions": dims,
            }
        ],
    }
    return {
        "$schema": f"./{SETUP_SCHEMA}",
        "version": FORMAT_VERSION,
        "scenario": "General Mapping",
        "groups": [coverage_group, *(extra_groups or [])],
        "dataMappings": mappings,
        "specimens": [
            {
                "id": 0,
                "pipeGeometry": {
                    "outerRadius": info.od_mm * 1e-3 / 2.0,
                    "thickness": info.wall_mm * 1e-3,
                    "angularOpening": 360.0,
                    "surfaces": [{"id": 0, "name": "Outside"}],
                },
            }
        ],
        "acquisitionUnits": [
            {
                "id": 0,
                "platform": "CPE",
                "model": f"CPE {info.app_version}",
                "name": info.probe_id,
                "acquisitionRate": info.rate_hz,
            }
        ],
        "motionDevices": [
            {
                "id": AXIAL_DEVICE_ID,
                "name": "Axial encoder (CPE axial_mm, +X downstream)",
                "encoder": {
                    "mode": "Quadrature",
                    "stepResolution": float(AXIAL_STEPS_PER_M),
                    "unit": "StepPerMeter",
                    "preset": 0.0,
                    "inverted": False,
                },
            },
            {
                "id": CLOCK_DEVICE_ID,
                "name": "CPE clock position (omega from 12:00, clockwise looking downstream)",
                "encoder": {
                    "mode": "Quadrature",
                    "stepResolution": float(AROUND_STEPS_PER_REV),
                    "unit": "StepPerRevolution",
                    "preset": 0.0,
                    "inverted": False,
                },
            },
        ],
    }
