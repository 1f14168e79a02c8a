"""An uncalibrated unit on the pipe (issue 11, item 3 and deliverable 4).

A unit with accelerometer offsets of 40-130 mg and 1 % scale errors does not
fit the pipe model at rest: CPE must refuse it (claim no wrong pose) and say
why, with the numbers (|f| off g) and the fix (``cpe calibrate``).  After
``cpe calibrate`` on that unit's own calibration capture it meets the goals.
"""

from __future__ import annotations

import copy
import sys
from pathlib import Path

import pytest

import sim
from cpe_service.cli import main
from cpe_service.config import config_from_dict, write_config
from cpe_service.estimation import calibration as calmod

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))

import _common as bc  # noqa: E402

@pytest.fixture(scope="module")
def unit():
    return sim.simulate("uncalibrated", seed=0, duration_s=12.0)


def test_no_wrong_pose_is_claimed(unit):
    cfg = config_from_dict(unit.config)
    poses, _ = bc.run_engine(unit.capture, cfg)
    i = bc.integrity(bc.pose_arrays(poses), unit.truth, cfg.probe(), cfg.pipe())
    assert i.n_claimed == 0 or i.fraction >= 0.99


def test_cpe_process_says_why_and_what_to_do(unit, tmp_path, capsys):
    (tmp_path / "c.bin").write_bytes(unit.capture)
    tree = copy.deepcopy(unit.config)
    tree["device"]["url"] = "file:c.bin"
    write_config(tree, tmp_path / "c.toml")
    rc = main(["process", str(tmp_path / "c.bin"), "--config", str(tmp_path / "c.toml"), "-o", str(tmp_path / "p.jsonl")])
    err = capsys.readouterr().err
    assert rc != 0
    assert "cpe calibrate" in err, err
    assert "|f|" in err or "m/s^2" in err or "m/s²" in err, err  # the numbers: how far |f| is from g


def test_after_cpe_calibrate_the_unit_meets_the_goals(unit):
    cal = sim.simulate("calibration", seed=0, offsets_mg=(40.0, 130.0))
    fit = calmod.calibration_tree(calmod.calibrate(calmod.read_imu(cal.capture)))
    tree = copy.deepcopy(unit.config)
    for name, keys in fit["sensors"].items():  # the accelerometer keys (the mounts of another capture's unit)
        tree["sensors"][name].update({k: v for k, v in keys.items() if k != "mount"})
    cfg = config_from_dict(tree)
    poses, _ = bc.run_engine(unit.capture, cfg)
    est = bc.pose_arrays(poses)
    acc = bc.accuracy(est, unit.truth)
    i = bc.integrity(est, unit.truth, cfg.probe(), cfg.pipe())
    assert acc.omega.rmse <= 0.3 and acc.alpha.rmse <= 1.0  # met today: the calibration works
    assert bc.availability(est, unit.truth).fraction >= 0.98
    assert i.fraction >= 0.99, f"{100 * i.fraction:.1f} % within 3 sigma (NEES {acc.nees:.1f})"
