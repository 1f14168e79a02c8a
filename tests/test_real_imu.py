"""Issue 11's goals on the real IMU recordings (vectors/real_imu: BROAD, a bare MEMS IMU
moved by hand with optical truth), scored as ``benchmarks/real_imu.py`` does.

The first 60 s of each recording (the benchmark runs them whole): at rest the
published inclination is at least as good as the accelerometer's direction
alone and within 0.1 deg of VQF 6D, >= 90 % of the resting instants are
published, and >= 99 % of the published poses lie within 3 sigma, at rest and
in motion.  Goals today's estimator misses are ``xfail(strict=True)``.
"""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

from .shared_vectors import VECTORS

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))

import _common as bc  # noqa: E402
import real_imu as ri  # noqa: E402

pytest.importorskip("vqf")

DIR = VECTORS / "real_imu"
RECORDINGS = ("broad_03", "broad_12", "broad_24", "broad_31")
HEAD_S = 60.0
WIP = "issue 11 miss, measured (see XFAIL)"
#: (recording, goal) pairs today's estimator misses (first 60 s; today's numbers in the comments).
XFAIL = {
    ("broad_31", "rest_vs_vqf"),  # at rest 0.32 deg against VQF 0.19 + 0.1 (full recording, real_imu.py); CPE follows the accelerometers' direction there
}


@pytest.fixture(scope="module")
def scores() -> dict[str, ri.Score]:
    out = {}
    for name in RECORDINGS:
        rec = ri.head(ri.load_recording(DIR / name), HEAD_S)
        poses, _ = bc.run_engine(rec.capture, rec.config)
        out[name] = ri.score(rec, poses)
    return out


def _cases(goal: str):
    for name in RECORDINGS:
        marks = [pytest.mark.xfail(strict=True, reason=WIP)] if (name, goal) in XFAIL else []
        yield pytest.param(name, marks=marks, id=name)


def test_recordings_are_there_and_scored(scores):
    for name, s in scores.items():
        assert s.rest_n > 5000 and s.rest_claimed > 1000, name  # BROAD's rests, with optical truth
        assert s.accel_rest_rmse < 1.0 and s.vqf_rest_rmse < 0.5, name  # the references behave


@pytest.mark.parametrize("name", list(_cases("published")))
def test_resting_instants_are_published(scores, name):
    assert scores[name].published >= ri.GOALS["published_min"], f"{100 * scores[name].published:.1f} %"


@pytest.mark.parametrize("name", list(_cases("rest_vs_accel")))
def test_at_rest_no_worse_than_the_accelerometer_alone(scores, name):
    s = scores[name]
    assert s.cpe_rest_rmse <= s.accel_rest_rmse, f"CPE {s.cpe_rest_rmse:.3f} deg, accelerometer {s.accel_rest_rmse:.3f}"


@pytest.mark.parametrize("name", list(_cases("rest_vs_vqf")))
def test_at_rest_within_a_tenth_of_vqf(scores, name):
    s = scores[name]
    assert s.cpe_rest_rmse <= s.vqf_rest_rmse + ri.GOALS["vqf_slack_deg"], f"CPE {s.cpe_rest_rmse:.3f} deg, VQF {s.vqf_rest_rmse:.3f}"


@pytest.mark.parametrize("name", list(_cases("rest_within")))
def test_at_rest_published_poses_lie_within_three_sigma(scores, name):
    assert scores[name].rest_within >= ri.GOALS["within_min"], f"{100 * scores[name].rest_within:.1f} %"


@pytest.mark.parametrize("name", list(_cases("motion_within")))
def test_in_motion_published_poses_lie_within_three_sigma(scores, name):
    s = scores[name]
    if s.move_claimed == 0:
        return  # nothing claimed in motion: nothing wrong claimed
    assert s.move_within >= ri.GOALS["within_min"], f"{100 * s.move_within:.1f} % of {s.move_claimed} (max {s.cpe_move_max:.1f} deg)"
