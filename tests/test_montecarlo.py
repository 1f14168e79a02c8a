"""Tests of sim.montecarlo: the thesis's ch. 6 crawler Monte Carlo (DR vs EKF with angles)."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from cpe_service.errors import ConfigurationError
from sim.montecarlo import CASES, THESIS_STD_MM, StudyParams, build_path, run_study

PARAMS = StudyParams()
TRIALS = 600


@pytest.fixture(scope="module")
def studies() -> dict[tuple[str, bool], object]:
    """Every case, both estimators, same seed (so both see the same encoder noise)."""
    return {
        (case, wa): run_study(case, TRIALS, seed=11, with_angles=wa, params=PARAMS)
        for case in CASES
        for wa in (False, True)
    }


@pytest.mark.parametrize("case", CASES)
def test_ekf_with_angles_is_well_below_dead_reckoning(studies, case: str) -> None:
    dr, ekf = studies[(case, False)], studies[(case, True)]
    assert ekf.std_mm < 0.6 * dr.std_mm
    assert ekf.rms_mm < 0.6 * dr.rms_mm


def test_dead_reckoning_grows_with_path_length(studies) -> None:
    one, ten = studies[("1rev", False)], studies[("10rev", False)]
    # heading random walk: cross-track error ~ length^1.5, so 10x the path gives ~30x
    assert ten.std_mm > 15.0 * one.std_mm
    # the EKF's drift is only along the axis (heading is corrected): roughly sqrt(length)
    e1, e10 = studies[("1rev", True)], studies[("10rev", True)]
    assert 2.0 * e1.std_mm < e10.std_mm < 6.0 * e1.std_mm


def test_dead_reckoning_matches_closed_form_error_growth() -> None:
    """One revolution is a straight drive: along-track (arc) and cross-track (axial)
    variances have closed forms for white wheel-speed noise."""
    p = PARAMS
    res = run_study("1rev", 4000, seed=5, with_angles=False, params=p)
    n = res.steps
    dt, sig, b = p.dt_s, p.sigma_enc_m_s, p.wheelbase_m
    v = 2 * math.pi * p.pipe_radius_m / (n * dt)
    # arc: sum of n steps of ((n_r + n_l) / 2) dt
    var_arc = n * (sig * dt) ** 2 / 2
    # axial: v dt * sum_k delta_k, heading increments (n_r - n_l) dt / b
    var_axial = (v * dt) ** 2 * (2 * (sig * dt / b) ** 2) * sum(m * m for m in range(n))
    assert np.var(res.final_arc_err_m) == pytest.approx(var_arc, rel=0.12)
    assert np.var(res.final_axial_err_m) == pytest.approx(var_axial, rel=0.12)


@pytest.mark.parametrize("case", ["1rev", "raster"])
def test_ekf_covariance_is_consistent_with_its_errors(case: str) -> None:
    res = run_study(case, 3000, seed=3, with_angles=True, params=PARAMS)
    assert res.filter_arc_std_m is not None and res.filter_axial_std_m is not None
    assert np.std(res.final_arc_err_m) == pytest.approx(np.mean(res.filter_arc_std_m), rel=0.1)
    assert np.std(res.final_axial_err_m) == pytest.approx(
        np.mean(res.filter_axial_std_m), rel=0.1
    )


@pytest.mark.parametrize("with_angles", [False, True])
def test_same_seed_same_result_other_seed_differs(with_angles: bool) -> None:
    a = run_study("raster", 200, seed=7, with_angles=with_angles, params=PARAMS)
    b = run_study("raster", 200, seed=7, with_angles=with_angles, params=PARAMS)
    c = run_study("raster", 200, seed=8, with_angles=with_angles, params=PARAMS)
    np.testing.assert_array_equal(a.errors_m, b.errors_m)
    assert not np.array_equal(a.errors_m, c.errors_m)


@pytest.mark.parametrize("case", CASES)
@pytest.mark.parametrize("with_angles", [False, True])
def test_noise_free_run_has_zero_error(case: str, with_angles: bool) -> None:
    # sensors without noise, the filter still tuned for the thesis's noise
    quiet = replace(
        PARAMS,
        sigma_enc_m_s=0.0,
        sigma_angle_rad=0.0,
        filter_sigma_enc_m_s=PARAMS.sigma_enc_m_s,
        filter_sigma_angle_rad=PARAMS.sigma_angle_rad,
    )
    res = run_study(case, 20, seed=0, with_angles=with_angles, params=quiet)
    assert np.max(res.errors_m) < 1e-9


def test_one_revolution_reproduces_thesis_table_6_1() -> None:
    """Speed and wheelbase were chosen so that table 6.1 is reproduced (within 3 % at
    10,000 trials); allow 10 % for the smaller sample here."""
    th_dr, th_ekf = THESIS_STD_MM["1rev"]
    dr = run_study("1rev", 3000, seed=21, with_angles=False, params=PARAMS)
    ekf = run_study("1rev", 3000, seed=21, with_angles=True, params=PARAMS)
    assert dr.std_mm == pytest.approx(th_dr, rel=0.10)
    assert ekf.std_mm == pytest.approx(th_ekf, rel=0.10)


def test_ten_revolutions_ekf_predicts_thesis_table_6_2(studies) -> None:
    """A prediction with the 1-rev parameters: ours is ~11 % above the thesis's 10.11 mm.
    (The dead-reckoning row is not reproduced: see benchmarks/thesis_mc.py.)"""
    assert studies[("10rev", True)].std_mm == pytest.approx(THESIS_STD_MM["10rev"][1], rel=0.2)


def test_paths_end_where_the_thesis_says() -> None:
    p = PARAMS
    r = p.pipe_radius_m
    one = build_path("1rev", p)
    np.testing.assert_allclose(one.pose[-1], [0.0, 2 * math.pi * r, -math.pi / 2], atol=1e-12)
    ten = build_path("10rev", p)
    assert ten.pose[-1, 1] == pytest.approx(20 * math.pi * r, abs=1e-9)
    raster = build_path("raster", p)
    arc, axial = raster.pose[:, 1], raster.pose[:, 0]
    # a quarter circumference of arc, passes 50 mm apart
    assert arc.max() == pytest.approx(math.pi * r / 2, abs=1e-9)
    assert arc.min() == pytest.approx(0.0, abs=1e-9)
    assert axial[-1] == pytest.approx((p.raster_passes - 1) * p.raster_pitch_m, abs=1e-9)
    assert np.all(np.diff(axial) > -1e-12)


def test_bad_inputs_raise_configuration_errors() -> None:
    with pytest.raises(ConfigurationError, match="unknown Monte Carlo case"):
        run_study("spiral", 10)
    with pytest.raises(ConfigurationError, match="trials"):
        run_study("1rev", 1)
    with pytest.raises(ConfigurationError, match="wheelbase_m"):
        StudyParams(wheelbase_m=0.0)
