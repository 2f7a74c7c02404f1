"""PlatformEkf unit behaviour: initialisation, gating, prediction without side effects, lost flag."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from companion.config.schema import ConfigError, from_mapping
from companion.estimation.config import EstimationConfig, PlatformEstimationConfig
from companion.estimation.platform_ekf import (
    PlatformEkf,
    _jacobian,
    _motion,
    _propagate,
    _propagate_batch,
    _propagate_steps,
    _step,
)
from companion.messages import DetectionMethod, TagDetection
from tools.eval_platform_ekf import make_path, nees_straight

SIGMA_M = 0.02


def detection(t_s: float, p_m: np.ndarray, sigma_m: float = SIGMA_M, seq: int = 0) -> TagDetection:
    cov = np.eye(3) * sigma_m**2
    return TagDetection(
        t_s=t_s,
        seq=seq,
        method=DetectionMethod.CROSS,
        t_cam_m=np.zeros(3),
        cov_cam_m2=cov,
        yaw_cam_rad=math.nan,
        stage_ms={},
        p_world_m=np.asarray(p_m, float),
        cov_world_m2=cov,
    )


def track(ekf: PlatformEkf, kind: str, speed: float, t_end: float, rng: np.random.Generator, t0: float = 0.0):
    path = make_path(kind, speed)
    t = t0
    while t < t_end:
        ekf.update(detection(t, path.state(t).p_m + rng.normal(0.0, SIGMA_M, 3)))
        t += 0.05
    return path, t - 0.05


@pytest.mark.parametrize("model", ["nonholonomic", "ctrv"])
def test_initialises_from_the_first_detections_with_unknown_speed_and_heading(model):
    cfg = replace(PlatformEstimationConfig(), model=model)
    ekf = PlatformEkf(cfg)
    path = make_path("straight", 4.0)
    rng = np.random.default_rng(0)
    for k in range(cfg.init_detections - 1):
        assert ekf.update(detection(0.05 * k, path.state(0.05 * k).p_m))
        assert ekf.predict(0.05 * k) is None
        assert not ekf.initialised
    t = 0.05 * (cfg.init_detections - 1)
    ekf.update(detection(t, path.state(t).p_m + rng.normal(0.0, 0.002, 3)))
    est = ekf.estimate(t)
    assert est is not None and ekf.initialised
    truth = path.state(t)
    assert np.linalg.norm(est.p_m - truth.p_m) < 0.02
    assert abs(est.speed_m_s - 4.0) < 0.3
    assert abs(math.remainder(est.heading_rad - truth.heading_rad, 2 * math.pi)) < 0.1
    assert est.cov.shape == (ekf.dim_x, ekf.dim_x)


@pytest.mark.parametrize("model", ["nonholonomic", "ctrv"])
def test_converges_on_a_circle(model):
    ekf = PlatformEkf(replace(PlatformEstimationConfig(), model=model))
    path, t = track(ekf, "circle", 2.5, 20.0, np.random.default_rng(1))
    est = ekf.estimate(t)
    truth = path.state(t)
    assert np.linalg.norm(est.p_m - truth.p_m) < 0.1
    assert abs(est.speed_m_s - 2.5) < 0.2
    if model == "ctrv":
        assert abs(est.turn_rate_rad_s - truth.turn_rate_rad_s) < 0.05
        assert np.linalg.norm(est.v_m_s - truth.v_m_s) < 0.1
    else:
        assert est.turn_rate_rad_s == 0.0


@pytest.mark.parametrize("model", ["nonholonomic", "ctrv"])
def test_prediction_leaves_the_filter_unchanged_and_matches_predict_many(model):
    ekf = PlatformEkf(replace(PlatformEstimationConfig(), model=model))
    _, t = track(ekf, "circle", 4.2, 10.0, np.random.default_rng(2))
    before = ekf.estimate(t)
    times = t + np.linspace(0.0, 3.0, 31)
    p, v, a = ekf.predict_many(times)
    assert p.shape == v.shape == a.shape == (31, 3)
    for i in (0, 10, 30):
        est = ekf.predict(float(times[i]))
        assert np.allclose(est.p_m, p[i], atol=1e-9)
        assert np.allclose(est.v_m_s, v[i], atol=1e-9)
    after = ekf.estimate(t)
    assert np.array_equal(before.p_m, after.p_m) and np.array_equal(before.cov, after.cov)
    # the covariance grows along a prediction
    assert np.trace(ekf.predict(t + 3.0).cov[0:2, 0:2]) > np.trace(before.cov[0:2, 0:2])
    if model == "ctrv":
        # centripetal acceleration towards the centre, v^2 / r
        assert abs(np.linalg.norm(a[0]) - 4.2**2 / 8.0) < 0.3
    else:
        assert np.all(a == 0.0)


def test_predict_many_is_nan_before_initialisation():
    p, v, a = PlatformEkf(PlatformEstimationConfig()).predict_many(np.array([0.0, 1.0]))
    assert p.shape == (2, 3) and np.all(np.isnan(p)) and np.all(np.isnan(v)) and np.all(np.isnan(a))


def test_outlier_detection_is_gated():
    ekf = PlatformEkf(PlatformEstimationConfig())
    path, t = track(ekf, "straight", 2.5, 5.0, np.random.default_rng(3))
    t += 0.05
    gated = ekf.counters.gated
    assert not ekf.update(detection(t, path.state(t).p_m + np.array([1.0, 0.5, 0.0])))
    assert ekf.counters.gated == gated + 1
    assert np.linalg.norm(ekf.estimate(t).p_m - path.state(t).p_m) < 0.05
    assert ekf.update(detection(t + 0.05, path.state(t + 0.05).p_m))


def test_lost_after_the_configured_time_then_reinitialised():
    cfg = PlatformEstimationConfig()
    ekf = PlatformEkf(cfg)
    path, t = track(ekf, "straight", 2.0, 3.0, np.random.default_rng(4))
    assert not ekf.estimate(t + cfg.lost_after_s - 0.1).lost
    assert ekf.estimate(t + cfg.lost_after_s + 0.1).lost
    assert ekf.lost(t + cfg.lost_after_s + 0.1)
    # a platform seen again far away (the old track is stale) starts a new track
    t2 = t + 10.0
    for k in range(cfg.init_detections):
        tk = t2 + 0.05 * k
        ekf.update(detection(tk, path.state(tk).p_m + np.array([20.0, 0.0, 0.0])))
    est = ekf.estimate(t2 + 0.05 * (cfg.init_detections - 1))
    assert ekf.counters.inits == 2 and not est.lost
    assert np.linalg.norm(est.p_m - (path.state(est.t_s).p_m + np.array([20.0, 0.0, 0.0]))) < 0.05


def test_persistent_disagreement_restarts_the_track():
    cfg = PlatformEstimationConfig()
    ekf = PlatformEkf(cfg)
    path, t = track(ekf, "straight", 2.0, 3.0, np.random.default_rng(5))
    jump = np.array([0.0, 3.0, 0.0])
    for k in range(1, cfg.reinit_after_rejections + cfg.init_detections + 1):
        tk = t + 0.05 * k
        ekf.update(detection(tk, path.state(tk).p_m + jump))
    tk = t + 0.05 * (cfg.reinit_after_rejections + cfg.init_detections)
    assert ekf.counters.inits == 2
    assert np.linalg.norm(ekf.estimate(tk).p_m - (path.state(tk).p_m + jump)) < 0.05


def test_invalid_and_out_of_order_detections_are_refused():
    ekf = PlatformEkf(PlatformEstimationConfig())
    assert not ekf.update(detection(0.0, np.array([np.nan, 0.0, 0.0])))
    bad_cov = replace(detection(0.0, np.zeros(3)), cov_world_m2=np.full((3, 3), np.nan))
    assert not ekf.update(bad_cov)
    assert ekf.counters.invalid == 2
    path, t = track(ekf, "straight", 2.0, 2.0, np.random.default_rng(6))
    assert not ekf.update(detection(t - 0.5, path.state(t - 0.5).p_m))
    assert ekf.counters.out_of_order == 1


def test_speed_stays_positive_when_the_platform_reverses():
    """Heading + pi with positive speed is the same motion as a negative speed: it is folded."""
    ekf = PlatformEkf(PlatformEstimationConfig())
    rng = np.random.default_rng(7)
    t = 0.0
    for _ in range(60):  # east at 1 m/s
        ekf.update(detection(t, np.array([0.0, 1.0 * t, -0.5]) + rng.normal(0.0, SIGMA_M, 3)))
        t += 0.05
    y_turn, t_turn = 1.0 * (t - 0.05), t
    for _ in range(200):  # then west at 1 m/s
        y = y_turn - 1.0 * (t - t_turn)
        ekf.update(detection(t, np.array([0.0, y, -0.5]) + rng.normal(0.0, SIGMA_M, 3)))
        t += 0.05
    est = ekf.estimate(t - 0.05)
    assert est.speed_m_s > 0.8
    assert abs(math.remainder(est.heading_rad + math.pi / 2, 2 * math.pi)) < 0.1
    assert est.v_m_s[1] < -0.8


def test_a_sharp_turn_switches_the_mode_and_is_followed():
    ekf = PlatformEkf(PlatformEstimationConfig())
    path, t = track(ekf, "straight", 4.0, 5.0, np.random.default_rng(8))
    assert ekf.counters.switches == 0 and not ekf.maneuvering
    # a hard turn: 1 rad/s from here on (the curvature steps)
    x0, h0 = path.state(t).p_m, path.state(t).heading_rad
    rng = np.random.default_rng(9)
    for k in range(1, 21):
        tau = 0.05 * k
        p = x0 + 4.0 * np.array([math.sin(h0 + tau) - math.sin(h0), math.cos(h0) - math.cos(h0 + tau), 0.0])
        ekf.update(detection(t + tau, p + rng.normal(0.0, SIGMA_M, 3)))
    est = ekf.estimate(t + 1.0)
    assert ekf.counters.switches >= 1
    assert abs(est.turn_rate_rad_s - 1.0) < 0.1
    v_true = 4.0 * np.array([math.cos(h0 + 1.0), math.sin(h0 + 1.0), 0.0])
    assert np.linalg.norm(est.v_m_s - v_true) < 0.2


def test_figure8_lobe_change_is_followed_within_half_a_second():
    """The turn rate steps from +v/r to -v/r where the lobes meet (sitl.platform)."""
    ekf = PlatformEkf(PlatformEstimationConfig())
    speed = 4.2
    t_change = 2.0 * math.pi * 8.0 / speed  # one lobe
    path, t = track(ekf, "figure8", speed, t_change + 0.5, np.random.default_rng(10))
    est, truth = ekf.estimate(t), path.state(t)
    assert truth.turn_rate_rad_s < 0.0 < ekf.counters.switches
    assert abs(est.turn_rate_rad_s - truth.turn_rate_rad_s) < 0.1
    assert np.linalg.norm(est.v_m_s - truth.v_m_s) < 0.2
    assert ekf.counters.inits == 1 and ekf.counters.gated == 0


def test_quiet_track_is_consistent_on_a_straight_line():
    """The default filter's NEES (run-averaged, 15 short runs) is inside the two-sided 95 %
    chi-square bounds: its covariance is neither optimistic nor much too pessimistic."""
    n = nees_straight("ctrv", 4.2, runs=15, duration_s=10.0)
    assert n.lo <= n.anees <= n.hi


def test_long_predictions_match_the_stepped_covariance():
    """A 3 s prediction (12 covariance steps) agrees with predicting 1.5 s twice over: the process
    noise integral does not depend on how the horizon is cut."""
    cfg = replace(PlatformEstimationConfig(), switching=False, turn_accel_noise_rad_s2=0.05, accel_noise_m_s2=0.2)
    ekf = PlatformEkf(cfg)
    _, t = track(ekf, "circle", 4.2, 6.0, np.random.default_rng(11))
    one = ekf.predict(t + 3.0).cov
    # the same horizon in steps of 0.1 s by hand, from the same state
    x, p = ekf._main.x.tolist(), ekf._main.p
    for _ in range(30):
        x, p = _propagate(x, p, 0.1, ekf._qc[0])
    assert np.allclose(one, p, rtol=0.02, atol=1e-9)


@pytest.mark.parametrize("dim_x", [5, 6])
def test_stacked_and_single_track_propagation_agree(dim_x):
    """The filter propagates its hypotheses stacked and its running track alone: same numbers."""
    rng = np.random.default_rng(13)
    xs = rng.normal(0.0, 1.0, (4, dim_x))
    xs[:, 4] = np.abs(xs[:, 4]) + 1.0
    if dim_x > 5:
        xs[0, 5] = 0.0  # the straight-line limit
    a = rng.normal(0.0, 0.1, (4, dim_x, dim_x))
    ps = a @ a.transpose(0, 2, 1) + np.eye(dim_x) * 1e-3
    qc = np.abs(rng.normal(0.0, 0.1, (4, dim_x)))
    xb, pb = _propagate_batch(xs, ps, 0.2, qc)
    for i in range(4):
        x1, p1 = _propagate(xs[i].tolist(), ps[i], 0.2, qc[i])
        assert np.allclose(xb[i], x1, atol=1e-12) and np.allclose(pb[i], p1, atol=1e-12)


@pytest.mark.parametrize("dim_x", [5, 6])
@pytest.mark.parametrize("n_steps", [2, 7, 40])
def test_long_prediction_in_one_stack_is_the_step_loop_bit_for_bit(dim_x, n_steps):
    """A long prediction computes all its Jacobians and noise matrices in one stack and then runs
    the covariance recursion: exactly the numbers of stepping ``_propagate`` one by one."""
    rng = np.random.default_rng(17 + n_steps)
    for trial in range(20):
        x = rng.normal(0.0, 1.0, dim_x).tolist()
        if dim_x > 5 and trial % 4 == 0:
            x[5] = 1e-9  # the straight-line limit of the arc
        a = rng.normal(0.0, 0.3, (dim_x, dim_x))
        p = a @ a.T
        qc = np.abs(rng.normal(0.0, 0.2, dim_x))
        h = float(rng.choice([0.2, 0.2499, -0.21]))
        xa, pa = x, p
        for _ in range(n_steps):
            xa, pa = _propagate(xa, pa, h, qc)
        xb, pb = _propagate_steps(x, p, h, n_steps, qc, np.diag(qc))
        assert xb == xa
        assert pb.tobytes() == pa.tobytes()


@pytest.mark.parametrize("w", [0.4, 1e-9])
def test_step_is_the_motion_and_the_jacobian(w):
    """``_step`` gives ``_motion``'s state and ``_jacobian``'s entries from one set of sines."""
    x = [1.0, -2.0, 0.5, 0.3, 4.2, w]
    x1, entries = _step(x, 0.25)
    assert x1 == _motion(x, 0.25)
    f = _jacobian(x, 0.25)
    assert entries == (f[0, 3], f[0, 4], f[0, 5], f[1, 3], f[1, 4], f[1, 5], f[3, 5])
    assert np.count_nonzero(f - np.diag(np.diag(f))) == sum(1 for e in entries if e != 0.0)


def test_estimate_is_cached_but_callers_get_their_own_arrays():
    ekf = PlatformEkf(PlatformEstimationConfig())
    _, t = track(ekf, "circle", 2.5, 3.0, np.random.default_rng(12))
    a = ekf.estimate(t + 0.02)
    a.p_m[0] += 100.0
    b = ekf.estimate(t + 0.02)
    assert abs(b.p_m[0] - (a.p_m[0] - 100.0)) < 1e-12


def test_config_section_is_validated():
    cfg = from_mapping(EstimationConfig, {"platform": {"model": "nonholonomic"}}, "test.yaml")
    assert cfg.platform.model == "nonholonomic" and cfg.vehicle.source == "ekf"
    with pytest.raises(ConfigError, match="platform.model"):
        from_mapping(EstimationConfig, {"platform": {"model": "unicycle"}}, "test.yaml")
    with pytest.raises(ConfigError, match="vehicle.vio_timeout_s"):
        from_mapping(EstimationConfig, {"vehicle": {"vio_timeout_s": -1.0}}, "test.yaml")
