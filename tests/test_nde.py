"""The .nde export (issue 16): schemas, round trip with plain h5py, frames, the C-scan example, live writing.

Every file written here is checked by :func:`_assert_valid` with the official
schemas through ``tests/nde_plain_reader.py`` (h5py + fastjsonschema, no CPE
code): the first invalid one fails its test.
"""

from __future__ import annotations

import importlib.util
import json
import math
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

h5py = pytest.importorskip("h5py")
pytest.importorskip("fastjsonschema")

from cpe_service.cli import main as cpe  # noqa: E402
from cpe_service.config import load_config  # noqa: E402
from cpe_service.records import make_pose, read_poses  # noqa: E402
from cpe_service.report.nde import GridSnapshot, NdeWriter, read_nde, schema_dir, write_nde  # noqa: E402
from cpe_service.report.nde.layout import AROUND_STEPS_PER_REV, AXIAL_STEPS_PER_M, NO_POSITION  # noqa: E402
from cpe_service.report.plot import coverage_from_poses  # noqa: E402

from .stream_support import free_port, spawn, stop, wait_until  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
PLAIN = REPO / "tests" / "nde_plain_reader.py"
SHARED_NDE = [os.environ.get("CPE_NDE_REF"), REPO.parent / "shared" / "nde", Path("/work/shared/nde")]


def _shared() -> Path | None:
    for c in SHARED_NDE:
        if c and (Path(c) / "Setup-Schema-4.3.0.json").is_file():
            return Path(c)
    return None


def plain_read(path: Path) -> dict:
    """The file as tests/nde_plain_reader.py (no CPE import) reads it."""
    res = subprocess.run([sys.executable, str(PLAIN), str(path), str(schema_dir())], capture_output=True, text=True,
                         timeout=120)
    assert res.returncode == 0, res.stderr[-2000:]
    return json.loads(res.stdout)


def _assert_valid(doc: dict, path: Path) -> None:
    assert doc["Setup"+"_valid"] is True, f"{path}: Setup invalid: {doc['Setup_valid']}"
    assert doc["Properties_valid"] is True, f"{path}: Properties invalid: {doc['Properties_valid']}"


# --------------------------------------------------------------------------- the schemas


def test_shipped_schemas_are_the_official_ones():
    ref = _shared()
    if ref is None:
        pytest.skip("no shared nde folder beside the repository")
    for name in ("Setup-Schema-4.3.0.json", "Properties-Schema-4.3.0.json", "LICENSE"):
        assert (schema_dir() / name).read_bytes() == (ref / name).read_bytes(), f"schemas/{name} differs"


def test_schemas_are_installed_package_data():
    text = (REPO / "pyproject.toml").read_text()
    assert '"cpe_service.report.nde" = ["schemas/*.json", "schemas/LICENSE"]' in text
    assert "MIT License" in (schema_dir() / "LICENSE").read_text()


# --------------------------------------------------------------------------- synthetic sessions


def _poses(n: int = 400, *, encoder: bool = True, seed: int = 1) -> list[dict]:
    """A scan with every kind of pose: ok, degraded (flags), lost (lifted, uncertain), no sigma."""
    rng = np.random.default_rng(seed)
    out = []
    for i in range(n):
        t = 0.01 * i
        quality, flags, on_pipe = "ok", [], True
        if 100 <= i < 130:
            quality, flags, on_pipe = "lost", ["lifted"], False
        elif 200 <= i < 220:
            quality, flags = "degraded", ["one_sensor", "motion"]
        elif i == 300:
            quality, flags = "lost", ["uncertain"]
        axial = 0.002 * i + 1e-5 * rng.standard_normal() if encoder else None
        w = math.radians((350.0 + 0.1 * i) % 360.0)  # crosses 12:00
        p = make_pose(t_s=t, seq=i, omega_rad=w, alpha_rad=math.radians(3.0 * math.sin(i / 50)),
                      omega_std_rad=math.radians(0.2 + 0.01 * i) if i != 250 else math.nan,
                      alpha_std_rad=math.radians(1.0), radius_m=0.2535, quality=quality, flags=flags,
                      axial_m=axial, encoder_ticks=(1000 + 8 * i) if encoder else None, on_pipe=on_pipe,
                      scanning=i >= 10, track=1 if i < 100 else (2 if i >= 130 else None),
                      rates_hz={"pose": 100.0}, stamp_ns=1_800_000_000_000_000_000 + i * 10_000_000)
        out.append(p)
    return out


@pytest.fixture(scope="module")
def cfg():
    return load_config(None, ["pipe.wall_mm=12.7"])


def _compare_plain(poses: list[dict], doc: dict) -> None:
    c = doc["cycles"]
    assert len(c["Time"]) == len(poses)
    r = doc["radius_m"]
    for i, p in enumerate(poses):
        got = {
            "t_s": c["Time"][i], "stamp_ns": c["HostTime"][i], "seq": c["seq"][i], "omega_deg": c["Omega"][i],
            "alpha_deg": c["Heading"][i], "omega_std_deg": c["OmegaSigma"][i], "alpha_std_deg": c["HeadingSigma"][i],
            "axial_mm": c["axial_mm"][i], "arc_mm": round(r * math.radians(c["Omega"][i]) * 1e3, 3),
            "encoder_ticks": None if c["EncoderTicks"][i] == -(2**63) else c["EncoderTicks"][i],
            "quality": c["quality"][i], "flags": c["flags"][i], "on_pipe": c["on_pipe"][i],
            "scanning": c["scanning"][i], "track": c["Track"][i] or None,
        }
        want = {k: p[k] for k in got}
        assert got == want, f"cycle {i}"
        # the positions a C-scan tool uses: none for lost cycles or without an encoder
        placeable = p["quality"] != "lost"
        ax, w = c["encoder_axial_mm"][i], c["encoder_omega_deg"][i]
        if placeable and p["axial_mm"] is not None:
            assert ax == pytest.approx(p["axial_mm"], abs=5e-4)  # 1 um steps
        else:
            assert ax is None or math.isnan(ax)
        if placeable:
            assert w == pytest.approx(p["omega_deg"], abs=5e-5)  # 1e-4 deg steps
        else:
            assert math.isnan(w)


@pytest.mark.parametrize("encoder", [True, False], ids=["encoder", "no-encoder"])
def test_round_trip_with_plain_h5py(tmp_path, cfg, encoder):
    poses = _poses(encoder=encoder)
    grid = GridSnapshot.from_map(coverage_from_poses(poses, cfg))
    path = tmp_path / "s.nde"
    w = write_nde(path, poses, cfg, grid)
    doc = plain_read(path)
    _assert_valid(doc, path)
    _compare_plain(poses, doc)
    g = doc["grid"]
    assert np.array_equal(np.array(g["passes"]).T, w.grid.padded().counts)
    assert np.array_equal(np.array(g["swept"]), (np.array(g["passes"]) > 0).astype(int))
    if not encoder:
        assert np.array(g["passes"]).sum() == 0 and g["u"]["quantity"] == 1  # nothing can be painted
    # CPE's reader gives the records back too (rates_hz, a diagnostic, is not kept)
    back = read_nde(path).poses
    assert [{k: v for k, v in p.items() if k != "rates_hz"} for p in back] == [
        {k: v for k, v in p.items() if k != "rates_hz"} for p in poses
    ]


def test_frames_and_signs_on_the_format(tmp_path, cfg):
    """CONVENTIONS -> the format: U along +X (axial_mm), V along increasing omega (arc_mm), V = 0 at 12:00."""
    poses = [make_pose(t_s=0.01 * i, seq=i, omega_rad=math.radians(90.0), alpha_rad=0.0, omega_std_rad=0.001,
                       alpha_std_rad=0.01, radius_m=0.2535, quality="ok", axial_m=0.1 + 0.001 * i, scanning=True,
                       track=1) for i in range(50)]
    path = tmp_path / "f.nde"
    write_nde(path, poses, cfg, GridSnapshot.from_map(coverage_from_poses(poses, cfg)))
    doc = plain_read(path)
    _assert_valid(doc, path)
    with h5py.File(path, "r") as f:
        setup = json.loads(f["Public/Setup"][()])
        ax = f["Public/DataMappings/1/Datasets/0-Encoder"][:]
        ck = f["Public/DataMappings/1/Datasets/1-Encoder"][:]
    assert setup["scenario"] == "General Mapping"
    grid = next(m for m in setup["dataMappings"] if "discreteGrid" in m)["discreteGrid"]
    assert grid["uCoordinateOrientation"] == "Along"
    u, v = grid["dimensions"]
    assert (u["axis"], u["motionDeviceId"], v["axis"], v["motionDeviceId"]) == ("UCoordinate", 0, "VCoordinate", 1)
    pipe = setup["specimens"][0]["pipeGeometry"]
    assert pipe["outerRadius"] == pytest.approx(0.2535) and pipe["thickness"] == pytest.approx(0.0127)
    assert v["quantity"] * v["resolution"] == pytest.approx(2 * math.pi * pipe["outerRadius"])  # V: the circumference
    dev = {d["id"]: d["encoder"] for d in setup["motionDevices"]}
    assert (dev[0]["unit"], dev[0]["stepResolution"]) == ("StepPerMeter", AXIAL_STEPS_PER_M)
    assert (dev[1]["unit"], dev[1]["stepResolution"]) == ("StepPerRevolution", AROUND_STEPS_PER_REV)
    assert ax[0] == 100_000 and ax[-1] == 149_000  # 100 mm .. 149 mm downstream, 1 um steps
    assert set(ck.tolist()) == {900_000}  # 3:00 is a quarter turn clockwise (looking downstream) from 12:00
    # the swept cells sit at 3:00 on V: arc = r * pi / 2 from V = 0 (12:00), in the columns of 100..149 mm
    swept = np.argwhere(np.array(doc["grid"]["swept"]) > 0)
    arc_m = (swept[:, 1] + 0.5) * v["resolution"]
    assert np.abs(arc_m - 0.2535 * math.pi / 2).max() < 0.045 + v["resolution"]  # the 90 mm footprint around it
    axial_m = u["offset"] + (swept[:, 0] + 0.5) * u["resolution"]
    assert axial_m.min() >= 0.1 - u["resolution"] and axial_m.max() <= 0.149 + u["resolution"]


def test_empty_session_is_a_valid_file(tmp_path, cfg):
    path = tmp_path / "empty.nde"
    w = NdeWriter(path, cfg)
    w.close()
    doc = plain_read(path)
    _assert_valid(doc, path)
    assert doc["cycles"] == {} and doc["grid"]["u"]["quantity"] == 1


def test_wall_placeholder_is_said(tmp_path):
    cfg = load_config(None)
    path = tmp_path / "w.nde"
    w = write_nde(path, _poses(50), cfg)
    assert w.wall_placeholder
    with h5py.File(path, "r") as f:
        props = json.loads(f["Properties"][()])
        setup = json.loads(f["Public/Setup"][()])
    assert "pipe.wall_mm" in props["file"]["notice"] and setup["specimens"][0]["pipeGeometry"]["thickness"] == 0.01
    _assert_valid(plain_read(path), path)


# --------------------------------------------------------------------------- the simulated session


@pytest.fixture(scope="module")
def session(tmp_path_factory):
    """`cpe sim axial-tracks`, `cpe process --coverage --nde`, `cpe export`: as a new user runs them."""
    d = tmp_path_factory.mktemp("nde_session")
    assert cpe(["sim", "axial-tracks", "-o", str(d / "c.bin"), "--truth", str(d / "t.csv"),
                "--config-out", str(d / "c.toml")]) == 0
    assert cpe(["process", str(d / "c.bin"), "--config", str(d / "c.toml"), "-o", str(d / "poses.jsonl"),
                "--coverage", str(d / "coverage.json"), "--nde", str(d / "processed.nde"), "--no-progress"]) == 0
    assert cpe(["export", str(d / "poses.jsonl"), "--config", str(d / "c.toml"), "--coverage",
                str(d / "coverage.json"), "-o", str(d / "session.nde")]) == 0
    return d


def _example():
    spec = importlib.util.spec_from_file_location("cscan_integration", REPO / "examples" / "cscan_integration.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_exported_and_processed_sessions(session):
    poses = list(read_poses(session / "poses.jsonl"))
    record = json.loads((session / "coverage.json").read_text())
    for name in ("session.nde", "processed.nde"):
        path = session / name
        doc = plain_read(path)
        _assert_valid(doc, path)
        _compare_plain(poses, doc)
        assert doc["coverage"]["gaps"] == record["gaps"] and doc["coverage"]["tracks"] == record["tracks"]
        gaps = np.array(doc["grid"]["gaps"])
        assert set(np.unique(gaps)) == {0, 1} and len(record["gaps"]) == 1  # the under-lapped pair's gap
        assert not (gaps > 0)[np.array(doc["grid"]["swept"]) > 0].any()  # a gap cell is never swept


def test_plot_of_an_nde_file_is_the_plot_of_the_records(session, tmp_path):
    pytest.importorskip("matplotlib")
    import matplotlib.image as mpimg

    a, b = tmp_path / "a.png", tmp_path / "b.png"
    assert cpe(["plot", str(session / "session.nde"), "-o", str(a)]) == 0
    assert cpe(["plot", str(session / "poses.jsonl"), "--coverage", str(session / "coverage.json"), "--config",
                str(session / "c.toml"), "-o", str(b)]) == 0
    assert np.array_equal(mpimg.imread(a), mpimg.imread(b))


def test_example_cscan_defect_lands_in_its_cell(session, tmp_path):
    path = tmp_path / "cscan.nde"
    shutil.copy(session / "session.nde", path)
    ex = _example()
    res = ex.nde_cscan(path, session / "t.csv", 250.0, 105.0)
    assert res["cells_off"] <= 1, res
    assert res["peak_pct"] > 50.0
    doc = plain_read(path)
    _assert_valid(doc, path)
    with h5py.File(path, "r") as f:
        setup = json.loads(f["Public/Setup"][()])
        peak = f["Public/Groups/1/Datasets/0-CScanPeak"][:]
    group = next(g for g in setup["groups"] if g["id"] == 1)
    assert [d["dataClass"] for d in group["datasets"]] == ["CScanPeak", "CScanStatus"]
    j, i = np.unravel_index(np.argmax(peak), peak.shape)
    assert (j, i) == res["peak_cell"]
    # a second defect elsewhere, and the example run again on the same file: the group is replaced
    res2 = ex.nde_cscan(path, session / "t.csv", 120.0, 70.0, seed=3)
    assert res2["cells_off"] <= 1, res2
    _assert_valid(plain_read(path), path)


# --------------------------------------------------------------------------- live writing

_CHILD = r"""
import math, sys, time
from cpe_service.config import load_config
from cpe_service.records import make_pose
from cpe_service.report.nde.live import LiveNdeWriter
w = LiveNdeWriter(sys.argv[1], load_config(None, ["pipe.wall_mm=10"]))
print("open", flush=True)
t0 = time.monotonic(); i = 0
while True:
    due = int((time.monotonic() - t0) * 100)
    batch = []
    while i < due:
        batch.append(make_pose(t_s=0.01 * i, seq=i, omega_rad=math.radians((0.05 * i) % 360), alpha_rad=0.0,
                               omega_std_rad=0.002, alpha_std_rad=0.02, radius_m=0.2535, quality="ok",
                               axial_m=0.001 * i, scanning=True, track=1, stamp_ns=i))
        i += 1
    w.add_poses(batch)
    print("handed", i, flush=True)
    time.sleep(0.01)
"""


def test_live_writer_killed_loses_at_most_the_last_second(tmp_path):
    """SIGKILL a live writer at 100 Hz: the file reads back with everything up to about 1 s before the kill."""
    path = tmp_path / "live.nde"
    child = subprocess.Popen([sys.executable, "-c", _CHILD, str(path)], stdout=subprocess.PIPE, text=True, cwd=REPO)
    handed = 0
    try:
        assert child.stdout.readline().strip() == "open"
        end = time.monotonic() + 3.4
        while time.monotonic() < end:
            line = child.stdout.readline()
            if line.startswith("handed"):
                handed = int(line.split()[1])
    finally:
        child.send_signal(signal.SIGKILL)
        child.wait(10)
        child.stdout.close()
    doc = plain_read(path)  # opens it in SWMR read mode: the writer never closed it
    _assert_valid(doc, path)
    n = len(doc["cycles"]["Time"])
    assert handed - 100 * 1.5 <= n <= handed, (n, handed)  # 1 s between flushes, plus the loaded machine's slack
    assert doc["cycles"]["seq"] == list(range(n)) and doc["cycles"]["Time"] == [round(0.01 * i, 6) for i in range(n)]
    fixed = tmp_path / "fixed.nde"  # rewritten as an ordinary file, the coverage recomputed from its cycles
    assert cpe(["export", str(path), "-o", str(fixed)]) == 0
    with h5py.File(fixed, "r") as f:
        assert f["Public/DataMappings/1/Datasets/4-Time"].shape == (n,)
    _assert_valid(plain_read(fixed), fixed)
    if shutil.which("h5clear"):
        assert subprocess.run(["h5clear", "-s", str(path)], capture_output=True).returncode == 0
        with h5py.File(path, "r") as f:  # an ordinary file again
            assert f["Public/DataMappings/1/Datasets/4-Time"].shape[0] >= n


def test_cpe_run_nde_closes_valid_on_sigterm(tmp_path):
    path = tmp_path / "run.nde"
    port = free_port()
    daemon = spawn([sys.executable, "-m", "cpe_service", "run", "--listen", f"tcp/127.0.0.1:{port}", "--nde", str(path),
                    "--set", "pipe.wall_mm=9.5"])
    try:
        def cycles() -> int:
            try:
                return len(read_nde(path).poses)
            except Exception:  # noqa: BLE001 - not created yet, or between the writer's first objects
                return 0

        assert wait_until(lambda: cycles() > 450, 40.0), daemon.stderr.read() if daemon.poll() is not None else ""
        assert stop(daemon, signal.SIGTERM) < 5.0 and daemon.returncode == 0
    finally:
        stop(daemon, signal.SIGKILL)
        daemon.stdout.close()
        daemon.stderr.close()
    with h5py.File(path, "r") as f:  # closed: an ordinary file, no SWMR flag left
        assert f["Public/Setup"].dtype.itemsize == len(f["Public/Setup"][()])  # the Setup at its exact length
    doc = plain_read(path)
    _assert_valid(doc, path)
    s = read_nde(path)
    assert len(s.poses) > 450 and s.record is not None and s.grid.counts.any()
    assert [p["seq"] for p in s.poses] == list(range(len(s.poses)))
    assert np.array(doc["cycles"]["encoder_axial_mm"])[np.isfinite(doc["cycles"]["encoder_axial_mm"])].size > 0
    with h5py.File(path, "r") as f:
        assert (f["Public/DataMappings/1/Datasets/0-Encoder"][:] != NO_POSITION).any()


def test_cpe_run_with_an_unwritable_nde_path_says_so(tmp_path):
    res = subprocess.run([sys.executable, "-m", "cpe_service", "run", "--listen", f"tcp/127.0.0.1:{free_port()}",
                          "--nde", str(tmp_path / "no" / "such" / "dir.nde")], cwd=REPO, capture_output=True,
                         text=True, timeout=60)
    assert res.returncode == 2 and "nde.path: cannot create" in res.stderr, res.stderr[-1000:]
