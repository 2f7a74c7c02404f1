"""The platform EKF's acceptance numbers against sitl.platform ground truth (tools.eval_platform_ekf):
20 Hz detections, 30 % frame loss, a 2 s occlusion, 2 % outliers, range-dependent sigma."""

from __future__ import annotations

import pytest

from tools.eval_platform_ekf import (
    MODELS,
    PATHS,
    SPEEDS_M_S,
    exact_model_config,
    nees_straight,
    run_case,
)


@pytest.fixture(scope="module")
def results():
    # the same seeds as the committed table (benchmarks/platform_ekf.md)
    cases = [(k, s) for k in PATHS for s in SPEEDS_M_S]
    return {
        (kind, speed, model): run_case(kind, speed, model, 7 + i)
        for i, (kind, speed) in enumerate(cases)
        for model in MODELS
    }


@pytest.mark.parametrize("kind", PATHS)
@pytest.mark.parametrize("speed", SPEEDS_M_S)
def test_default_model_rmse(results, kind, speed):
    r = results[(kind, speed, "ctrv")]
    assert r.pos_rmse_m <= 0.10
    assert r.vel_rmse_m_s <= 0.20
    assert r.inits <= 2  # the occlusion and the outliers do not break the track
    if kind == "figure8":
        assert r.switches >= 1  # it follows the lobe changes (one in 60 s at 1 m/s) by switching


@pytest.mark.parametrize("kind", ["circle", "figure8"])
@pytest.mark.parametrize("speed", SPEEDS_M_S)
def test_constant_turn_rate_halves_the_one_second_prediction_error(results, kind, speed):
    ctrv = results[(kind, speed, "ctrv")].pred1_rms_m
    paper = results[(kind, speed, "nonholonomic")].pred1_rms_m
    assert ctrv <= 0.5 * paper


@pytest.mark.parametrize("speed", [1.0, 4.2])
def test_default_filter_is_consistent_on_the_straight_path(speed):
    """The default configuration's ANEES (40 runs of 30 s, as in the committed table) is inside the
    two-sided 95 % chi-square bounds: neither optimistic nor pessimistic."""
    n = nees_straight("ctrv", speed, runs=40, duration_s=30.0)
    assert n.lo <= n.anees <= n.hi


def test_nees_consistent_on_the_straight_path_with_the_exact_model():
    """The quiet mode alone, no process noise: the straight path's truth (the paper's model)."""
    n = nees_straight("nonholonomic", 4.2, runs=40, duration_s=30.0, cfg=exact_model_config())
    assert n.lo <= n.anees <= n.hi
    assert n.frac_inside >= 0.8
