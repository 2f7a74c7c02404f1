"""Sensor models: IMU noise and bias, PX4 estimate errors, VIO latency and drift, rangefinder rays."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from companion.geometry import quat_conj, quat_from_euler, quat_mul, quat_to_rotvec
from sitl.config import SensorConfig
from sitl.platform import PlatformPath, SpeedProfile
from sitl.sensors import Imu, Px4Estimate, Rangefinder, VisualInertialOdometry
from sitl.surface import Surface
from sitl.truth import VehicleTruth

G = np.array([0.0, 0.0, -9.80665])


def truth_at(t_s: float, p=(0.0, 0.0, -2.0), q=None, rates=(0.0, 0.0, 0.0)) -> VehicleTruth:
    return VehicleTruth(
        t_s=t_s,
        p_m=np.array(p, dtype=float),
        v_m_s=np.zeros(3),
        q_wxyz=np.array([1.0, 0.0, 0.0, 0.0]) if q is None else np.asarray(q),
        rates_rad_s=np.array(rates, dtype=float),
        accel_m_s2=np.zeros(3),
        specific_force_m_s2=G.copy(),
        motors=np.zeros(4),
        on_ground=False,
    )


def test_imu_noise_bias_rate_and_bias_step() -> None:
    cfg = SensorConfig()
    imu = Imu(cfg, np.random.default_rng(3))
    tr = truth_at(0.0)
    t = 0.0
    samples = []
    while t < 10.0:
        s = imu.poll(tr, t)
        if s is not None:
            samples.append(s)
        t += 0.0025
    assert len(samples) == pytest.approx(10.0 * cfg.imu_rate_hz, abs=1)
    acc = np.array([s.accel_m_s2 for s in samples])
    gyro = np.array([s.gyro_rad_s for s in samples])
    assert np.allclose(acc.mean(axis=0), G + imu.accel_bias_m_s2, atol=0.01)
    assert np.allclose(gyro.mean(axis=0), imu.gyro_bias_rad_s, atol=0.001)
    assert np.allclose(acc.std(axis=0), cfg.accel_noise_m_s2, rtol=0.1)
    assert np.allclose(gyro.std(axis=0), cfg.gyro_noise_rad_s, rtol=0.1)
    imu.set_bias_step(gyro_rad_s=np.array([0.0, 0.0, 0.1]))
    g2 = np.array([imu.sample(tr, 10.0).gyro_rad_s for _ in range(400)])
    assert g2.mean(axis=0)[2] - imu.gyro_bias_rad_s[2] == pytest.approx(0.1, abs=0.002)


def test_noise_scale_zero_gives_truth() -> None:
    cfg = SensorConfig()
    tr = truth_at(1.0, rates=(0.1, -0.2, 0.3))
    s = Imu(cfg, np.random.default_rng(0), noise_scale=0.0).sample(tr, 1.0)
    assert np.array_equal(s.accel_m_s2, tr.specific_force_m_s2)
    assert np.array_equal(s.gyro_rad_s, tr.rates_rad_s)
    e = Px4Estimate(cfg, np.random.default_rng(0), noise_scale=0.0).sample(tr, 1.0)
    assert np.array_equal(e.p_m, tr.p_m) and np.allclose(e.q_wxyz, tr.q_wxyz)


def test_px4_estimate_errors_are_slow_and_sized_by_config() -> None:
    cfg = SensorConfig()
    est = Px4Estimate(cfg, np.random.default_rng(11))
    tr = truth_at(0.0)
    errs = np.array([est.sample(tr, k * 0.02).p_m - tr.p_m for k in range(20000)])
    assert np.allclose(errs.std(axis=0), cfg.estimate_pos_noise_m, rtol=0.25)
    step = np.diff(errs, axis=0)
    # correlated: consecutive samples 20 ms apart differ far less than independent draws would
    assert step.std() < 0.2 * errs.std()


def test_vio_latency_rate_and_measurement_time() -> None:
    cfg = SensorConfig()
    vio = VisualInertialOdometry(cfg, np.random.default_rng(0))
    t, dt, got = 0.0, 0.0025, []
    while t < 10.0:
        for r in vio.poll(truth_at(t, p=(t, 0.0, -2.0)), t):
            assert r.t_available_s == pytest.approx(r.t_s + cfg.vio_latency_s)
            assert t >= r.t_available_s - 1e-9 and t - r.t_available_s < dt + 1e-9  # delivered on time
            got.append(r)
        t += dt
    assert len(got) == pytest.approx(10.0 * cfg.vio_rate_hz, abs=3)
    assert np.allclose(np.diff([r.t_s for r in got]), 1.0 / cfg.vio_rate_hz, atol=dt)
    # each pose is the truth at its own measurement time (x = t), not at its delivery
    err = np.array([r.p_m[0] - r.t_s for r in got[:40]])
    assert np.all(np.abs(err) < 5 * cfg.vio_pos_noise_m + 0.01)


def test_vio_origin_drift_grows_as_random_walk() -> None:
    cfg = SensorConfig()
    duration_s, n_runs = 20.0, 60
    finals = []
    for seed in range(n_runs):
        vio = VisualInertialOdometry(cfg, np.random.default_rng(seed))
        tr = truth_at(0.0)
        for k in range(int(duration_s * cfg.vio_rate_hz) + 1):
            vio.sample(tr, k / cfg.vio_rate_hz)
        finals.append(vio.origin_drift_m)
    drift = np.array(finals)
    assert drift.std() == pytest.approx(cfg.vio_drift_m_s * math.sqrt(duration_s), rel=0.2)
    assert abs(drift.mean()) < 3 * drift.std() / math.sqrt(drift.size)


def test_vio_white_noise_size() -> None:
    cfg = SensorConfig(vio_drift_m_s=0.0)
    vio = VisualInertialOdometry(cfg, np.random.default_rng(2))
    tr = truth_at(0.0)
    samples = [vio.sample(tr, 0.0) for _ in range(4000)]
    pos = np.array([s.p_m for s in samples]) - tr.p_m
    att = np.array([quat_to_rotvec(quat_mul(quat_conj(tr.q_wxyz), s.q_wxyz)) for s in samples])
    assert np.allclose(pos.std(axis=0), cfg.vio_pos_noise_m, rtol=0.1)
    assert np.allclose(att.std(axis=0), cfg.vio_att_noise_rad, rtol=0.1)


def deck_surface() -> Surface:
    return Surface(PlatformPath("straight", (0.0, 0.0), 0.0, 8.0, 0.5, SpeedProfile(0.0)), 1.5)


def test_rangefinder_reads_deck_ground_and_tilt() -> None:
    cfg = SensorConfig(range_noise_m=0.0, range_dropout=0.0)
    rf = Rangefinder(cfg, np.random.default_rng(0))
    s = deck_surface()
    over_deck = rf.sample(truth_at(0.0, p=(0.0, 0.0, -3.0)), 0.0, s)
    assert over_deck.distance_m == pytest.approx(2.5) and over_deck.kind == "deck"
    over_ground = rf.sample(truth_at(0.0, p=(5.0, 0.0, -3.0)), 0.0, s)
    assert over_ground.distance_m == pytest.approx(3.0) and over_ground.kind == "ground"
    tilt = math.radians(20.0)
    tilted = rf.sample(truth_at(0.0, p=(5.0, 0.0, -3.0), q=quat_from_euler(tilt, 0.0, 0.0)), 0.0, s)
    assert tilted.distance_m == pytest.approx(3.0 / math.cos(tilt))
    # pitched nose up 30 deg (the ray looks forward) from 1.2 m behind the pad: it reaches the deck top
    q = quat_from_euler(0.0, math.radians(30.0), 0.0)
    p = (-0.75 - 1.2, 0.0, -3.0)
    slant = rf.sample(truth_at(0.0, p=p, q=q), 0.0, s)
    assert slant.kind == "deck" and slant.distance_m == pytest.approx(2.5 / math.cos(math.radians(30.0)))


def test_rangefinder_range_limits_dropouts_and_noise() -> None:
    cfg = SensorConfig()
    rf = Rangefinder(cfg, np.random.default_rng(4))
    s = Surface(None, 1.5)
    assert math.isnan(rf.sample(truth_at(0.0, p=(0.0, 0.0, -0.1)), 0.0, s).distance_m)  # below 0.2 m
    assert math.isnan(rf.sample(truth_at(0.0, p=(0.0, 0.0, -15.0)), 0.0, s).distance_m)  # beyond 14 m
    upside_down = rf.sample(truth_at(0.0, q=quat_from_euler(math.pi, 0.0, 0.0)), 0.0, s)
    assert math.isnan(upside_down.distance_m) and upside_down.signal_quality == 1
    readings = np.array([rf.sample(truth_at(0.0, p=(0.0, 0.0, -4.0)), 0.0, s).distance_m for _ in range(5000)])
    dropped = np.isnan(readings)
    assert dropped.mean() == pytest.approx(cfg.range_dropout, abs=0.005)
    assert np.std(readings[~dropped]) == pytest.approx(cfg.range_noise_m, rel=0.1)
    assert np.mean(readings[~dropped]) == pytest.approx(4.0, abs=0.002)


def test_sensors_are_deterministic_for_a_seed() -> None:
    cfg = SensorConfig()
    tr = truth_at(0.5)
    a = [Imu(cfg, np.random.default_rng(9)).sample(tr, 0.5) for _ in range(2)]
    for f in dataclasses.fields(a[0]):
        assert np.array_equal(getattr(a[0], f.name), getattr(a[1], f.name))
