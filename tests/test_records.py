"""Pose records (CONVENTIONS "Pose record") and their JSONL / CSV files."""

from __future__ import annotations

import io
import json
import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from cpe_service.records import (
    POSE_FIELDS,
    PoseWriter,
    dumps_poses,
    make_event,
    make_pose,
    pose_format,
    read_poses,
)


def pose(**over):
    kw = dict(
        t_s=1.25,
        seq=7,
        omega_rad=math.radians(120.0),
        alpha_rad=math.radians(-10.0),
        omega_std_rad=math.radians(0.1),
        alpha_std_rad=math.radians(0.2),
        radius_m=0.2535,
        quality="ok",
        stamp_ns=1_700_000_000_000_000_000,
    )
    kw.update(over)
    return make_pose(**kw)


def test_pose_has_exactly_the_fields_in_order():
    p = pose()
    assert tuple(p) == POSE_FIELDS
    assert p["omega_deg"] == pytest.approx(120.0) and p["alpha_deg"] == pytest.approx(-10.0)
    assert p["clock"] == "4:00"
    assert p["arc_mm"] == pytest.approx(253.5 * math.radians(120.0), abs=1e-3)
    assert p["axial_mm"] is None and p["encoder_ticks"] is None and p["track"] is None
    assert p["flags"] == [] and p["on_pipe"] is True and p["scanning"] is False
    json.dumps(p)  # plain JSON types only


@pytest.mark.parametrize(
    "omega_deg,alpha_deg,want",
    [(-0.00001, 180.0, (0.0, 180.0)), (360.0, -180.0, (0.0, 180.0)), (719.9, 190.0, (359.9, -170.0)), (-90.0, -540.0, (270.0, 180.0))],
)
def test_angles_are_wrapped_to_the_conventions(omega_deg, alpha_deg, want):
    p = pose(omega_rad=math.radians(omega_deg), alpha_rad=math.radians(alpha_deg))
    assert 0.0 <= p["omega_deg"] < 360.0 and -180.0 < p["alpha_deg"] <= 180.0
    assert p["omega_deg"] == pytest.approx(want[0], abs=1e-4)
    assert p["alpha_deg"] == pytest.approx(want[1], abs=1e-4)


def test_upstream_view_flips_the_clock_string_only():
    p = pose(omega_rad=math.radians(90.0), upstream_view=True)
    assert p["clock"] == "9:00" and p["omega_deg"] == pytest.approx(90.0)


def test_encoder_fields_and_flags():
    p = pose(axial_m=0.12345, encoder_ticks=2469, flags=["s1_silent", "s1_silent", "motion"], quality="degraded", track=2)
    assert p["axial_mm"] == pytest.approx(123.45)
    assert p["encoder_ticks"] == 2469 and p["track"] == 2
    assert p["flags"] == ["s1_silent", "motion"]  # once each, in order


def test_bad_quality_and_event_names_raise():
    with pytest.raises(ValueError):
        pose(quality="fine")
    with pytest.raises(ValueError):
        make_event(0.0, "exploded")
    assert make_event(1.0, "contact", value=1) == {"t_s": 1.0, "event": "contact", "value": 1}


def test_pose_format_by_suffix():
    assert pose_format("a/b.JSONL") == "jsonl" and pose_format("x.csv") == "csv"
    with pytest.raises(ValueError, match=r"\.jsonl or \.csv"):
        pose_format("poses.txt")


@pytest.mark.parametrize("fmt", ["jsonl", "csv"])
def test_files_round_trip(tmp_path, fmt):
    poses = [pose(seq=i, t_s=0.01 * i, axial_m=0.001 * i, encoder_ticks=i, flags=["a"] if i % 2 else []) for i in range(5)]
    path = tmp_path / f"p.{fmt}"
    with PoseWriter(path) as w:
        w.write(poses[:2])
        w.write(poses[2:])
        assert w.count == 5
    back = list(read_poses(path))
    assert back == poses
    if fmt == "csv":
        assert path.read_text().splitlines()[0] == ",".join(POSE_FIELDS)


def test_reader_names_the_bad_line():
    text = dumps_poses([pose()], "jsonl") + "{not json\n"
    with pytest.raises(ValueError, match="line 2"):
        list(read_poses(io.StringIO(text), "jsonl"))
    bad_csv = ",".join(POSE_FIELDS) + "\n1,2,3\n"
    with pytest.raises(ValueError, match="line 2"):
        list(read_poses(io.StringIO(bad_csv), "csv"))


finite = st.floats(-1e4, 1e4, allow_nan=False)


@settings(deadline=None, max_examples=100)
@given(finite, finite, st.floats(0, 100), st.integers(0, 2**40), st.booleans(), st.lists(st.sampled_from(["a", "b,c", 'q"x']), max_size=3))
def test_csv_round_trip_property(w, a, t, ticks, on, flags):
    p = pose(omega_rad=w, alpha_rad=a, t_s=t, encoder_ticks=ticks, on_pipe=on, flags=flags)
    back = list(read_poses(io.StringIO(dumps_poses([p], "csv")), "csv"))
    assert back == [p]
