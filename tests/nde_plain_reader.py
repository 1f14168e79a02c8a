"""Read a CPE .nde file with h5py, numpy, json and the official schemas only -- no CPE code.

What a C-scan tool vendor would write from the format's documentation and
``docs/nde.md``.  ``python tests/nde_plain_reader.py FILE SCHEMA_DIR`` prints a
JSON object: the validation result, the cycles (positions from the Encoder
datasets and the motion devices, CPE's per-cycle values) and the grid.  It
asserts at the end that nothing of CPE was imported.
"""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path

import fastjsonschema
import h5py
import numpy as np


def _open(path):
    try:
        return h5py.File(path, "r")
    except OSError:
        return h5py.File(path, "r", swmr=True, libver="latest")  # a live file left open by its writer


def _text(ds) -> str:
    raw = ds[()]
    return (raw.tobytes() if isinstance(raw, np.ndarray) else raw).rstrip(b"\0").decode("utf-8")


def read(path: str, schema_dir: str) -> dict:
    out: dict = {}
    with _open(path) as f:
        setup = json.loads(_text(f["Public/Setup"]))
        props = json.loads(_text(f["Properties"]))
        for name, doc in (("Setup", setup), ("Properties", props)):
            schema = json.loads((Path(schema_dir) / f"{name}-Schema-4.3.0.json").read_text())
            try:
                fastjsonschema.compile(schema)(doc)
                out[f"{name}_valid"] = True
            except fastjsonschema.JsonSchemaException as exc:
                out[f"{name}_valid"] = str(exc)
        devices = {d["id"]: d["encoder"] for d in setup["motionDevices"]}
        maps = {next(k for k in ("discreteGrid", "allCycle") if k in m): m for m in setup["dataMappings"]}
        cycles: dict = {}
        if "allCycle" in maps:
            for d in maps["allCycle"]["allCycle"]["datasets"]:
                dim = d["dimensions"][0]
                data = f[d["path"]][: dim["quantity"]]
                if d.get("dataClass") == "Encoder":
                    enc = devices[dim["motionDeviceId"]]
                    v = d["dataValue"]
                    x = data.astype(float)
                    x[(data < v["unitMin"]) | (data > v["unitMax"])] = np.nan
                    if enc["unit"] == "StepPerMeter":
                        cycles["encoder_axial_mm"] = (x / enc["stepResolution"] * 1e3).tolist()
                    else:
                        cycles["encoder_omega_deg"] = (x / enc["stepResolution"] * 360.0).tolist()
                elif d["name"] == "Quality":
                    names = {v: k for k, v in h5py.check_enum_dtype(f[d["path"]].dtype).items()}
                    cycles["quality"] = [names[int(q)] for q in data]
                else:
                    cycles[d["name"]] = [None if isinstance(x, float) and math.isnan(x) else x for x in data.tolist()]
            n = len(cycles["Time"])
            priv = f["Private/CPE/Cycles"]
            flag_rows = json.loads(_text(f["Private/CPE/FlagSets"]))
            cycles["axial_mm"] = [None if math.isnan(x) else x for x in priv["Axial"][:n].tolist()]
            cycles["seq"] = priv["Sequence"][:n].tolist()
            state = priv["State"][:n]
            cycles["on_pipe"] = (state & 1 > 0).tolist()
            cycles["scanning"] = (state & 2 > 0).tolist()
            cycles["flags"] = [flag_rows[int(i)].split(",") if flag_rows[int(i)] else [] for i in priv["Flags"][:n]]
        out["cycles"] = cycles
        u, v = maps["discreteGrid"]["discreteGrid"]["dimensions"]
        status = f["Public/Groups/0/Datasets/0-CScanStatus"][: u["quantity"], : v["quantity"]]
        passes = f["Private/CPE/Grid/PassCount"][: u["quantity"], : v["quantity"]]
        gaps = f["Private/CPE/Grid/Gaps"][: u["quantity"], : v["quantity"]]
        out["grid"] = {
            "u": u,
            "v": v,
            "swept": status.tolist(),
            "passes": passes.tolist(),
            "gaps": gaps.tolist(),
        }
        out["radius_m"] = setup["specimens"][0]["pipeGeometry"]["outerRadius"]
        out["coverage"] = json.loads(_text(f["Private/CPE/Coverage"]))
    assert not any(m == "cpe_service" or m.startswith("cpe_service.") for m in sys.modules), "CPE was imported"
    return out


if __name__ == "__main__":
    json.dump(read(sys.argv[1], sys.argv[2]), sys.stdout)
