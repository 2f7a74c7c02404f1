"""Both vehicle-state sources driven by the emulator's own sensor models (sitl.sensors) on the
synthetic lissajous flight, sampled on a 400 Hz physics clock as the emulator does."""

from __future__ import annotations

import math

import numpy as np
import pytest

from companion.estimation.config import VehicleEstimationConfig
from companion.estimation.px4_estimate import Px4EstimateSource
from companion.estimation.vehicle_ekf import VehicleEkf
from companion.geometry import GRAVITY_NED, rot_to_quat
from companion.messages import AttitudeSample, ImuSample, LocalPosition, Odometry, VisualPose
from sitl.config import SensorConfig
from sitl.sensors import Imu, Px4Estimate, VisualInertialOdometry
from sitl.truth import VehicleTruth
from tests.companion.estimation.synthetic_flight import Lissajous

PHYSICS_DT_S = 1.0 / 400.0


def truth_at(flight: Lissajous, t_s: float) -> VehicleTruth:
    fp = flight.at(t_s)
    return VehicleTruth(
        t_s=t_s,
        p_m=fp.p_m,
        v_m_s=fp.v_m_s,
        q_wxyz=rot_to_quat(fp.rot),
        rates_rad_s=fp.rates_rad_s,
        accel_m_s2=fp.a_m_s2,
        specific_force_m_s2=fp.rot.T @ (fp.a_m_s2 - GRAVITY_NED),
        motors=np.full(4, 0.5),
        on_ground=False,
    )


def rmse(errors: list[np.ndarray]) -> float:
    return math.sqrt(float(np.mean([float(e @ e) for e in errors])))


@pytest.fixture(scope="module")
def ekf_errors():
    rng = np.random.default_rng(21)
    cfg = SensorConfig()
    imu, vio = Imu(cfg, rng), VisualInertialOdometry(cfg, rng)
    flight = Lissajous()
    ekf = VehicleEkf(VehicleEstimationConfig())
    pos, vel = [], []
    for k in range(int(20.0 / PHYSICS_DT_S)):
        t = k * PHYSICS_DT_S
        truth = truth_at(flight, t)
        reading = imu.poll(truth, t)
        if reading is not None:
            ekf.on_imu(ImuSample(t, reading.accel_m_s2, reading.gyro_rad_s, t))
        for r in vio.poll(truth, t):
            ekf.on_visual_pose(VisualPose(r.t_s, r.p_m, r.q_wxyz, r.pos_var_m2, r.att_var_rad2, r.t_available_s))
        if t >= 3.0 and k % 4 == 0:  # the 100 Hz control loop asks
            st = ekf.state(t)
            pos.append(st.p_m - truth.p_m)
            vel.append(st.v_m_s - truth.v_m_s)
            assert not st.estimate_invalid
    return ekf, imu, pos, vel


def test_vehicle_ekf_meets_the_accuracy_targets_on_the_emulator_sensor_models(ekf_errors):
    ekf, imu, pos, vel = ekf_errors
    assert rmse(pos) <= 0.05
    assert rmse(vel) <= 0.10
    _, bg = ekf.biases
    assert np.max(np.abs(bg - imu.gyro_bias_rad_s)) < 0.001
    assert ekf.counters.vio_fused > 700


def test_px4_estimate_source_tracks_the_emulated_px4_estimate():
    rng = np.random.default_rng(22)
    cfg = SensorConfig()
    model = Px4Estimate(cfg, rng)
    flight = Lissajous()
    src = Px4EstimateSource(VehicleEstimationConfig())
    pos = []
    for k in range(int(10.0 / PHYSICS_DT_S)):
        t = k * PHYSICS_DT_S
        truth = truth_at(flight, t)
        if k % 8 == 0:  # 50 Hz, as position_rate_hz / attitude_rate_hz
            r = model.sample(truth, t)
            src.on_local_position(LocalPosition(t, r.p_m, r.v_m_s))
            src.on_attitude(AttitudeSample(t, r.q_wxyz, r.rates_rad_s))
        if t > 1.0 and k % 4 == 2:  # between samples
            st = src.state(t)
            assert not st.estimate_invalid
            pos.append(st.p_m - truth.p_m)
    # PX4's estimate wanders with estimate_pos_noise_m (0.02 m) per axis
    assert rmse(pos) < 4.0 * cfg.estimate_pos_noise_m


def test_px4_estimate_source_health_and_extrapolation():
    cfg = VehicleEstimationConfig()
    src = Px4EstimateSource(cfg)
    assert src.health(0.0).not_initialised and src.state(0.0).estimate_invalid
    q = np.array([1.0, 0.0, 0.0, 0.0])
    src.on_local_position(LocalPosition(0.0, np.zeros(3), np.array([1.0, 0.0, 0.0])))
    assert src.health(0.0).not_initialised  # no attitude yet
    src.on_attitude(AttitudeSample(0.0, q, np.array([0.0, 0.0, 0.5])))
    for k in range(1, 11):  # accelerating along y at 2 m/s^2
        t = 0.02 * k
        src.on_local_position(LocalPosition(t, np.array([t, t * t, 0.0]), np.array([1.0, 2.0 * t, 0.0])))
    st = src.state(0.21)
    assert np.allclose(st.p_m, [0.21, 0.21**2, 0.0], atol=2e-3)
    assert abs(st.accel_m_s2[1] - 2.0) < 0.5
    assert abs(st.q_wxyz[3] - math.sin(0.5 * 0.5 * 0.21)) < 1e-6  # yawed by the rate since t = 0
    assert not st.estimate_invalid
    assert src.health(0.2 + cfg.input_timeout_s + 0.01).input_stale
    far = src.state(100.0)  # stale: flagged, and not extrapolated into nonsense
    assert far.estimate_invalid and np.linalg.norm(far.p_m) < 5.0


def test_px4_estimate_source_from_odometry():
    src = Px4EstimateSource(VehicleEstimationConfig())
    q = np.array([math.cos(0.25), 0.0, 0.0, math.sin(0.25)])
    src.on_odometry(Odometry(1.0, np.array([1.0, 2.0, -3.0]), q, np.array([0.5, 0.0, 0.0]), np.zeros(3),
                             np.full(3, 0.01)))
    st = src.state(1.1)
    assert np.allclose(st.p_m, [1.05, 2.0, -3.0])
    assert np.allclose(st.q_wxyz, q)
    assert abs(st.pos_std_m - 0.1) < 1e-12
    assert not st.estimate_invalid
    src.on_odometry(Odometry(1.2, np.array([np.nan, 0.0, 0.0]), q, np.zeros(3), np.zeros(3), np.full(3, np.nan)))
    assert np.allclose(src.state(1.1).p_m, [1.05, 2.0, -3.0])  # the NaN position was ignored
