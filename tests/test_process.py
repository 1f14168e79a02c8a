"""``cpe process CAPTURE --config FILE -o POSES``: files in, pose records out."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from cpe_service.cli import main
from cpe_service.config import load_config
from cpe_service.engine import Engine
from cpe_service.records import POSE_FIELDS, read_poses

from .shared_vectors import SAMPLE
CAPTURE = SAMPLE / "capture.bin"
CONFIG = SAMPLE / "cpe.toml"

pytestmark = pytest.mark.skipif(not CAPTURE.exists(), reason="sample capture not available")


@pytest.fixture(scope="module")
def processed(tmp_path_factory):
    """One run of ``cpe process`` on the sample capture with every output."""
    d = tmp_path_factory.mktemp("process")
    out = d / "poses.jsonl"
    rc = main(["process", str(CAPTURE), "--config", str(CONFIG), "-o", str(out), "--stats", str(d / "stats.json"),
               "--coverage", str(d / "coverage.json"), "--events", str(d / "events.jsonl")])
    return rc, d


def test_jsonl_poses_stats_coverage_and_events(processed):
    rc, d = processed
    assert rc == 0
    poses = list(read_poses(d / "poses.jsonl"))
    assert len(poses) > 1400  # 15 s at 100 Hz, from the placement on
    assert all(tuple(p) == POSE_FIELDS for p in poses)
    assert [p["seq"] for p in poses] == list(range(len(poses)))
    assert poses[-1]["axial_mm"] == pytest.approx(500.0, abs=1.0)  # 0.5 m push, 20000 ticks/m
    stats = json.loads((d / "stats.json").read_text())
    for key in ("packets_ok", "crc_errors", "framing_errors", "lost_by_seq"):
        assert isinstance(stats[key], int)
    assert stats["packets_ok"] > 6000 and stats["crc_errors"] == 0 and stats["poses"] == len(poses)
    cov = json.loads((d / "coverage.json").read_text())
    assert 0.0 < cov["covered_fraction"] <= 1.0 and "tracks" in cov
    events = [json.loads(line) for line in (d / "events.jsonl").read_text().splitlines()]
    names = [e["event"] for e in events]
    assert names[:3] == ["contact", "scan_start", "placed"] and "scan_stop" in names


def test_output_is_what_the_engine_publishes(processed):
    _, d = processed
    eng = Engine(load_config(CONFIG))
    data = CAPTURE.read_bytes()
    want = []
    for i in range(0, len(data), 1 << 16):
        want += eng.feed(data[i : i + (1 << 16)]).poses
    want += eng.flush().poses
    got = list(read_poses(d / "poses.jsonl"))
    strip = lambda ps: [{k: v for k, v in p.items() if k != "stamp_ns"} for p in ps]  # noqa: E731
    assert strip(got) == strip(want)


def test_csv_output_has_the_same_records(processed, tmp_path):
    _, d = processed
    out = tmp_path / "poses.csv"
    assert main(["process", str(CAPTURE), "--config", str(CONFIG), "-o", str(out)]) == 0
    assert out.read_text().splitlines()[0] == ",".join(POSE_FIELDS)
    strip = lambda ps: [{k: v for k, v in p.items() if k != "stamp_ns"} for p in ps]  # noqa: E731
    assert strip(read_poses(out)) == strip(read_poses(d / "poses.jsonl"))


def test_no_progress_bar_when_stderr_is_not_a_terminal(tmp_path, capsys):
    assert main(["process", str(CAPTURE), "--config", str(CONFIG), "-o", str(tmp_path / "p.jsonl")]) == 0
    assert capsys.readouterr().err == ""


def test_usage_errors_exit_2_and_say_what_to_fix(tmp_path, capsys):
    assert main(["process", str(CAPTURE), "--config", str(CONFIG), "-o", str(tmp_path / "p.txt")]) == 2
    assert ".jsonl or .csv" in capsys.readouterr().err
    bad = tmp_path / "bad.toml"
    bad.write_text("[pipe]\nod_mm = -3\n")
    assert main(["process", str(CAPTURE), "--config", str(bad), "-o", str(tmp_path / "p.jsonl")]) == 2
    assert "pipe.od_mm" in capsys.readouterr().err


def test_runtime_errors_exit_1(tmp_path, capsys):
    assert main(["process", str(tmp_path / "missing.bin"), "-o", str(tmp_path / "p.jsonl")]) == 1
    assert "cannot read capture" in capsys.readouterr().err
    junk = tmp_path / "junk.bin"
    junk.write_bytes(bytes(range(256)) * 40)
    assert main(["process", str(junk), "-o", str(tmp_path / "p.jsonl")]) == 1
    assert "no pose" in capsys.readouterr().err


def test_the_installed_command_runs(tmp_path):
    out = tmp_path / "p.jsonl"
    r = subprocess.run(
        [sys.executable, "-m", "cpe_service", "process", str(CAPTURE), "-c", str(CONFIG), "-o", str(out)],
        capture_output=True, text=True, timeout=120,
    )
    assert r.returncode == 0, r.stderr
    assert sum(1 for _ in out.open()) > 1400


def test_smooth_writes_the_smoothed_session(tmp_path, processed):
    """``cpe process --smooth``: every pose on the pipe smoothed (flag), the placement back-filled
    from the contact, seq still counting by one; the coverage painted from them, with its grid,
    drawn by ``cpe plot``."""
    _, d = processed
    out = tmp_path / "smoothed.jsonl"
    rc = main(["process", str(CAPTURE), "--config", str(CONFIG), "-o", str(out), "--smooth", "--stats",
               str(tmp_path / "stats.json"), "--coverage", str(tmp_path / "cov.json"), "--no-progress"])
    assert rc == 0
    poses = list(read_poses(out))
    plain = list(read_poses(d / "poses.jsonl"))
    assert all(tuple(p) == POSE_FIELDS for p in poses)
    assert [b["seq"] - a["seq"] for a, b in zip(poses, poses[1:])] == [1] * (len(poses) - 1)
    filled = [p for p in poses if "backfill" in p["flags"]]
    assert filled and poses[: len(filled)] == filled and filled[-1]["seq"] == -1  # before the first placement
    assert len(poses) == len(plain) + len(filled)
    on = [p for p in poses[len(filled):] if p["on_pipe"]]
    assert on and all("smoothed" in p["flags"] for p in on)
    assert [p["t_s"] for p in poses[len(filled):]] == [p["t_s"] for p in plain]
    assert {p["axial_mm"] for p in poses[len(filled):]} == {p["axial_mm"] for p in plain}
    stats = json.loads((tmp_path / "stats.json").read_text())
    assert stats["smoothed"]["poses_backfilled"] == len(filled) and stats["smoothed"]["poses_smoothed"] == len(on)
    cov = json.loads((tmp_path / "cov.json").read_text())
    assert "grid" in cov and cov["covered_fraction"] > 0
    pytest.importorskip("matplotlib")
    png = tmp_path / "map.png"
    assert main(["plot", str(out), "--config", str(CONFIG), "-o", str(png)]) == 0 and png.stat().st_size > 10000
