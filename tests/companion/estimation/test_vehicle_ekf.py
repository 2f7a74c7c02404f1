"""VehicleEkf on a synthetic lissajous flight with SensorConfig-default IMU, VIO and rangefinder."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from companion.estimation.config import VehicleEstimationConfig
from companion.estimation.vehicle_ekf import VehicleEkf
from companion.geometry import quat_conj, quat_mul, quat_to_rotvec, rot_to_quat
from companion.messages import ImuSample, RangeSample, VisualPose
from tests.companion.estimation.synthetic_flight import (
    Lissajous,
    SensorStreams,
    Takeoff,
    simulate_sensors,
)


def feed(ekf: VehicleEkf, msg: object) -> None:
    if isinstance(msg, ImuSample):
        ekf.on_imu(msg)
    elif isinstance(msg, VisualPose):
        ekf.on_visual_pose(msg)
    elif isinstance(msg, RangeSample):
        ekf.on_range(msg)


def run(streams: SensorStreams, cfg: VehicleEstimationConfig | None = None):
    """Feed every message in arrival order; after each IMU sample record the state at its time."""
    ekf = VehicleEkf(cfg or VehicleEstimationConfig())
    rows = []
    k = 0
    for _, msg in streams.events:
        feed(ekf, msg)
        if isinstance(msg, ImuSample):
            fp = streams.truth[k]
            k += 1
            st = ekf.state(msg.t_s)
            att = quat_to_rotvec(quat_mul(quat_conj(rot_to_quat(fp.rot)), st.q_wxyz))
            rows.append((msg.t_s, st.p_m - fp.p_m, st.v_m_s - fp.v_m_s, float(np.linalg.norm(att)), st))
    return ekf, rows


def rmse(vectors: list[np.ndarray]) -> float:
    return math.sqrt(float(np.mean([float(v @ v) for v in vectors])))


@pytest.fixture(scope="module")
def flight_run():
    streams = simulate_sensors(Lissajous(), 20.0, np.random.default_rng(11))
    return streams, *run(streams)


def test_lissajous_position_velocity_attitude_rmse(flight_run):
    _, ekf, rows = flight_run
    settled = [r for r in rows if r[0] >= 3.0]
    pos = rmse([r[1] for r in settled])
    vel = rmse([r[2] for r in settled])
    att_deg = math.degrees(math.sqrt(float(np.mean([r[3] ** 2 for r in settled]))))
    assert pos <= 0.05
    assert vel <= 0.10
    assert att_deg <= 0.5
    assert ekf.counters.vio_resets == 1  # anchored once on the first pose, never lost
    assert not any(r[4].estimate_invalid for r in settled)


def test_biases_are_learned(flight_run):
    streams, ekf, _ = flight_run
    ba, bg = ekf.biases
    assert np.max(np.abs(bg - streams.gyro_bias_rad_s)) < 0.001
    assert np.max(np.abs(ba - streams.accel_bias_m_s2)) < 0.03


def test_one_second_visual_gap_keeps_a_usable_estimate():
    streams = simulate_sensors(Lissajous(), 15.0, np.random.default_rng(5), vio_gap_s=(11.0, 12.0))
    ekf, rows = run(streams)
    gap = [r for r in rows if 11.0 <= r[0] <= 12.1]
    worst_p = max(float(np.linalg.norm(r[1])) for r in gap)
    worst_v = max(float(np.linalg.norm(r[2])) for r in gap)
    assert worst_p < 0.10
    assert worst_v < 0.15
    assert not any(r[4].estimate_invalid for r in gap)
    after = [r for r in rows if r[0] >= 13.0]
    assert rmse([r[1] for r in after]) < 0.05
    assert ekf.counters.vio_resets == 1  # the pose after the gap is fused, not re-anchored


def test_late_poses_give_the_same_estimate_as_timely_ones():
    """The buffer and replay make a 30 ms late pose equivalent to one on time."""
    a = simulate_sensors(Lissajous(), 4.0, np.random.default_rng(2), vio_latency_s=0.03)
    b = simulate_sensors(Lissajous(), 4.0, np.random.default_rng(2), vio_latency_s=0.0)
    ekf_a, _ = run(a)
    ekf_b, _ = run(b)
    sa, sb = ekf_a.state(4.0), ekf_b.state(4.0)
    assert ekf_a.counters.vio_fused == ekf_b.counters.vio_fused > 100
    assert np.max(np.abs(sa.p_m - sb.p_m)) < 1e-9
    assert np.max(np.abs(sa.v_m_s - sb.v_m_s)) < 1e-9
    assert np.max(np.abs(ekf_a.covariance - ekf_b.covariance)) < 1e-12


def test_takeoff_on_rangefinder_then_visual_pose():
    streams = simulate_sensors(Takeoff(), 8.0, np.random.default_rng(3), vio_start_s=6.0, with_range=True)
    ekf = VehicleEkf(VehicleEstimationConfig())
    k = 0
    z_err = []
    for _, msg in streams.events:
        feed(ekf, msg)
        if isinstance(msg, ImuSample):
            fp = streams.truth[k]
            k += 1
            st = ekf.state(msg.t_s)
            if 1.5 <= msg.t_s < 6.0:  # in the air, before the first visual pose
                z_err.append(st.p_m[2] - fp.p_m[2])
                assert ekf.health(msg.t_s).height_only
                assert not st.estimate_invalid
    assert max(abs(e) for e in z_err) < 0.10
    assert ekf.counters.range_fused > 150
    final = ekf.state(8.0)
    assert not ekf.health(8.0).height_only
    assert np.linalg.norm(final.p_m - streams.truth[-1].p_m) < 0.05


def test_outlier_pose_is_gated_and_ignored(flight_run):
    streams, _, _ = flight_run
    ekf = VehicleEkf(VehicleEstimationConfig())
    outlier_t = None
    for _, msg in streams.events:
        if isinstance(msg, VisualPose) and 10.0 < msg.t_s and outlier_t is None:
            outlier_t = msg.t_s
            msg = replace_pose(msg, msg.p_m + np.array([1.0, 0.0, 0.0]))
        feed(ekf, msg)
        if isinstance(msg, ImuSample) and msg.t_s >= 12.0:
            break
    assert ekf.counters.vio_rejected >= 1
    k = int(round(12.0 * 200))
    assert np.linalg.norm(ekf.state(12.0).p_m - streams.truth[k].p_m) < 0.05


def replace_pose(pose: VisualPose, p_m: np.ndarray) -> VisualPose:
    return VisualPose(pose.t_s, p_m, pose.q_wxyz, pose.pos_var_m2, pose.att_var_rad2, pose.t_received_s)


def test_visual_frame_jump_raises_divergence_then_reanchors(flight_run):
    """A VIO relocalisation (the whole frame shifts 2 m): gated, flagged, then followed."""
    streams, _, _ = flight_run
    cfg = VehicleEstimationConfig()
    ekf = VehicleEkf(cfg)
    shift = np.array([0.0, 2.0, 0.0])
    flagged = False
    for _, msg in streams.events:
        if isinstance(msg, VisualPose) and msg.t_s >= 8.0:
            msg = replace_pose(msg, msg.p_m + shift)
        feed(ekf, msg)
        if isinstance(msg, ImuSample):
            flagged |= ekf.health(msg.t_s).innovation_diverged
            if msg.t_s >= 10.0:
                break
    assert flagged
    assert ekf.counters.vio_rejected >= cfg.vio_reset_after
    assert ekf.counters.vio_resets == 2
    k = int(round(10.0 * 200))
    assert np.linalg.norm(ekf.state(10.0).p_m - (streams.truth[k].p_m + shift)) < 0.05
    assert not ekf.health(10.0).innovation_diverged


def test_health_flags_when_inputs_stop(flight_run):
    streams, _, _ = flight_run
    cfg = VehicleEstimationConfig()
    ekf = VehicleEkf(cfg)
    assert ekf.health(0.0).not_initialised and ekf.state(0.0).estimate_invalid
    t_vio_stop = 10.0
    for _, msg in streams.events:
        if isinstance(msg, VisualPose) and msg.t_s >= t_vio_stop:
            continue
        feed(ekf, msg)
        if isinstance(msg, ImuSample) and msg.t_s >= 14.0:
            break
    t_imu = 14.0
    h = ekf.health(t_vio_stop + cfg.vio_timeout_s - 0.1)
    assert not h.vio_lost and not h.estimate_invalid
    h = ekf.health(t_imu)
    assert h.vio_lost and h.estimate_invalid and not h.input_stale
    h = ekf.health(t_imu + cfg.input_timeout_s + 0.01)
    assert h.input_stale
    assert ekf.state(t_imu + 5.0).estimate_invalid


def test_state_prediction_does_not_change_the_filter(flight_run):
    streams, _, _ = flight_run
    ekf = VehicleEkf(VehicleEstimationConfig())
    t_last = 0.0
    for _, msg in streams.events[:2000]:
        feed(ekf, msg)
        if isinstance(msg, ImuSample):
            t_last = msg.t_s
    before_cov = ekf.covariance
    s1 = ekf.state(t_last)
    ahead = ekf.state(t_last + 0.3)
    s2 = ekf.state(t_last)
    assert np.array_equal(s1.p_m, s2.p_m) and np.array_equal(s1.q_wxyz, s2.q_wxyz)
    assert np.array_equal(before_cov, ekf.covariance)
    assert np.linalg.norm(ahead.p_m - s2.p_m) > 0.3  # it flies at about 2.5 m/s


def test_prediction_between_imu_samples_tracks_the_truth(flight_run):
    """The controller asks at 100 Hz between IMU samples: the prediction is good there too."""
    streams, _, _ = flight_run
    ekf = VehicleEkf(VehicleEstimationConfig())
    flight = Lissajous()
    errs = []
    for _, msg in streams.events:
        feed(ekf, msg)
        if isinstance(msg, ImuSample) and msg.t_s > 3.0 and round(msg.t_s * 200) % 2 == 0:
            t_q = msg.t_s + 0.0025
            errs.append(ekf.state(t_q).p_m - flight.at(t_q).p_m)
        if isinstance(msg, ImuSample) and msg.t_s > 10.0:
            break
    assert rmse(errs) < 0.05


def test_pose_older_than_the_buffer_is_dropped(flight_run):
    streams, _, _ = flight_run
    cfg = replace(VehicleEstimationConfig(), buffer_s=0.1)
    ekf = VehicleEkf(cfg)
    held = None
    for _, msg in streams.events:
        if isinstance(msg, VisualPose) and held is None and msg.t_s > 2.0:
            held = msg
            continue
        feed(ekf, msg)
        if isinstance(msg, ImuSample) and msg.t_s > 3.0:
            break
    assert held is not None
    ekf.on_visual_pose(held)
    assert ekf.counters.vio_too_old == 1


def test_bad_inputs_are_ignored():
    ekf = VehicleEkf(VehicleEstimationConfig())
    ekf.on_imu(ImuSample(0.0, np.array([0.0, 0.0, -9.81]), np.zeros(3), 0.0))
    ekf.on_imu(ImuSample(0.005, np.array([np.nan, 0.0, -9.81]), np.zeros(3), 0.005))
    ekf.on_imu(ImuSample(0.0, np.array([0.0, 0.0, -9.81]), np.zeros(3), 0.0))  # repeated time
    ekf.on_range(RangeSample(0.0, math.nan, 0.2, 14.0, 0))
    assert ekf.counters.imu == 1 and ekf.counters.imu_out_of_order == 2
    assert np.all(np.isfinite(ekf.state(0.01).p_m))


def test_visual_pose_lost_then_back_reanchors(flight_run):
    streams, _, _ = flight_run
    cfg = VehicleEstimationConfig()
    ekf = VehicleEkf(cfg)
    gap = (6.0, 6.0 + cfg.vio_timeout_s + 1.0)
    lost_seen = False
    k = 0
    for _, msg in streams.events:
        if isinstance(msg, VisualPose) and gap[0] <= msg.t_s < gap[1]:
            continue
        feed(ekf, msg)
        if isinstance(msg, ImuSample):
            k += 1
            lost_seen |= ekf.health(msg.t_s).vio_lost
            if msg.t_s >= gap[1] + 1.0:
                break
    t = streams.truth[k - 1].t_s
    assert lost_seen
    assert ekf.counters.vio_resets == 2  # the first pose after the loss re-anchors
    h = ekf.health(t)
    assert not h.vio_lost and not h.estimate_invalid
    assert np.linalg.norm(ekf.state(t).p_m - streams.truth[k - 1].p_m) < 0.05


def test_process_noise_kept_per_step_length():
    """Q over each IMU step length is made once and equals the formula (Q = Q_rate dt, plus the
    integrated velocity noise dt^3 / 3 on the position block), for step lengths a few ulps apart."""
    ekf = VehicleEkf(VehicleEstimationConfig())
    a, b = 0.005000000000002558, 0.004999999999999005  # timestamp differences seen in flight
    qa, qb = ekf._process_noise(a), ekf._process_noise(b)
    assert ekf._process_noise(a) is qa and ekf._process_noise(b) is qb
    for dt, q in ((a, qa), (b, qb)):
        expected = ekf._q_rate * dt
        expected[0:3, 0:3] += np.eye(3) * (ekf._q_dens[0] * dt**3 / 3.0)
        assert np.array_equal(q, expected)
    assert not np.array_equal(qa, qb)


def test_state_invalid_flag_is_the_health_verdict(flight_run):
    """``state`` decides ``estimate_invalid`` without building the health flags: the same verdict
    as ``health`` while the visual pose is trusted, after it stops, and after the IMU stops."""
    streams, _, _ = flight_run
    cfg = VehicleEstimationConfig()
    ekf = VehicleEkf(cfg)
    verdicts = []
    for _, msg in streams.events:
        if isinstance(msg, VisualPose) and msg.t_s >= 10.0:
            continue
        feed(ekf, msg)
        if isinstance(msg, ImuSample):
            if msg.t_s >= 14.0:
                break
            for dt in (0.0, 0.003):
                verdicts.append((ekf.state(msg.t_s + dt).estimate_invalid, ekf.health(msg.t_s + dt).estimate_invalid))
    for t in (14.0, 14.0 + cfg.input_timeout_s + 0.01, 20.0):
        verdicts.append((ekf.state(t).estimate_invalid, ekf.health(t).estimate_invalid))
    assert all(a == b for a, b in verdicts)
    # both verdicts occur: valid while the pose is trusted, invalid once it is lost
    assert {b for _, b in verdicts} == {False, True}


def test_float_quaternion_steps_are_geometry_bit_for_bit():
    """The visual-pose residual and the update's attitude step in floats give companion.geometry's
    numbers exactly (random attitudes, both signs of the error's scalar part, a tiny error)."""
    from companion.estimation.vehicle_ekf import _attitude_residual, _mul_normalised, _rotvec_quat
    from companion.geometry import quat_from_rotvec

    rng = np.random.default_rng(5)
    for k in range(2000):
        q = rng.normal(size=4)
        q /= np.linalg.norm(q)
        qm = q + rng.normal(0.0, 1e-14 if k % 50 == 0 else 0.3, 4)
        qm /= np.linalg.norm(qm)
        ref = quat_to_rotvec(quat_mul(quat_conj(q), qm))
        assert np.array(_attitude_residual(q.tolist(), qm.tolist())).tobytes() == ref.tobytes()
        th = rng.normal(0.0, 1e-13 if k % 50 == 1 else 0.05, 3)
        qn = quat_mul(q, quat_from_rotvec(th))
        ref = qn / math.sqrt(qn @ qn)
        got = np.array(_mul_normalised(*q.tolist(), *_rotvec_quat(*th.tolist())))
        assert got.tobytes() == ref.tobytes()


def test_np_dot_is_the_at_operator_for_the_filters_products():
    """The filters use np.dot for their matrix products (less dispatch than @) on the premise that
    both make the same BLAS calls: the same numbers for every shape they use."""
    rng = np.random.default_rng(8)
    for _ in range(300):
        for n in (15, 6, 5):
            f = np.eye(n)
            f.flat[rng.integers(0, n * n, 12)] = rng.normal(size=12)
            a = rng.normal(size=(n, n))
            p = a @ a.T
            assert np.dot(np.dot(f, p), f.T).tobytes() == (f @ p @ f.T).tobytes()
        k, s, v = rng.normal(size=(15, 6)), rng.normal(size=(6, 6)), rng.normal(size=6)
        assert np.dot(np.dot(k, s), k.T).tobytes() == (k @ s @ k.T).tobytes()
        assert np.dot(np.dot(v, s), v) == v @ s @ v and np.dot(k, v).tobytes() == (k @ v).tobytes()
        r, w = rng.normal(size=(3, 3)), rng.normal(size=3)
        assert np.dot(r, w).tobytes() == (r @ w).tobytes()
        assert np.dot(r, s[:3, :3]).tobytes() == (r @ s[:3, :3]).tobytes()


def _trace(streams: SensorStreams, horizon_s: float) -> tuple[VehicleEkf, list[tuple[float, ...]], int]:
    """Every state after every IMU sample, in floats, and how many covariance steps were computed."""
    ekf = VehicleEkf(VehicleEstimationConfig(covariance_horizon_s=horizon_s))
    steps = [0]
    inner = ekf._propagate_cov

    def counted(*args):
        steps[0] += 1
        return inner(*args)

    ekf._propagate_cov = counted  # type: ignore[method-assign]
    states = []
    for _, msg in streams.events:
        feed(ekf, msg)
        if isinstance(msg, ImuSample):
            st = ekf.state(msg.t_s)
            states.append((*st.p_m.tolist(), *st.v_m_s.tolist(), *st.q_wxyz.tolist(), *st.rates_rad_s.tolist()))
    return ekf, states, steps[0]


@pytest.mark.parametrize("with_range", [False, True])
def test_the_lazy_covariance_gives_the_eager_estimate_bit_for_bit_with_each_step_once(with_range: bool) -> None:
    """The covariance propagated only to the fusion horizon (EKF2's delayed horizon) changes no state:
    every step is computed once, from the states it follows, instead of again in every replay."""
    if with_range:  # takeoff on the rangefinder, then the visual pose (range measurements in the buffer)
        streams = simulate_sensors(Takeoff(), 8.0, np.random.default_rng(3), vio_start_s=6.0, with_range=True)
    else:
        streams = simulate_sensors(Lissajous(), 6.0, np.random.default_rng(5), vio_latency_s=0.03)
    eager, eager_states, eager_steps = _trace(streams, 0.0)
    lazy, lazy_states, lazy_steps = _trace(streams, 0.05)
    assert lazy_states == eager_states  # floats compared exactly
    assert asdict_counters(lazy) == asdict_counters(eager)
    np.testing.assert_array_equal(lazy.covariance, eager.covariance)
    n_imu = eager.counters.imu
    assert lazy_steps <= n_imu + eager.counters.vio_fused + eager.counters.vio_resets + eager.counters.range_fused
    if not with_range:
        assert eager_steps > 2 * n_imu  # a replay of six steps for each 30 ms late pose at 40 Hz
    # the health flags judge the covariance at the horizon: within 50 ms of the newest one
    assert lazy.health(6.0) == eager.health(6.0)


def asdict_counters(ekf: VehicleEkf) -> dict[str, int]:
    from dataclasses import asdict

    return asdict(ekf.counters)


def test_the_covariance_horizon_follows_the_newest_sample_and_health_sees_a_diverging_covariance() -> None:
    streams = simulate_sensors(Lissajous(), 3.0, np.random.default_rng(7), vio_latency_s=0.03)
    ekf = VehicleEkf(VehicleEstimationConfig(covariance_horizon_s=0.05, max_pos_std_m=0.5))
    for _, msg in streams.events:
        feed(ekf, msg)
    newest = ekf._buf[-1].t_s
    horizon = ekf._buf[ekf._n_cov - 1].t_s
    # at least to 50 ms before the newest sample (and to the newest measurement fused, past it)
    assert newest - 0.05 - 0.005 - 1e-9 <= horizon < newest
    assert not ekf.health(newest).covariance_diverged
    # dead reckoning on the IMU alone: the position sigma grows past 0.5 m and the flag follows it
    last = next(m for _, m in reversed(streams.events) if isinstance(m, ImuSample))
    t = last.t_s
    while t < last.t_s + 20.0:
        t += 0.005
        ekf.on_imu(ImuSample(t, last.accel_m_s2, last.gyro_rad_s, t))
        if ekf.health(t).covariance_diverged:
            break
    assert ekf.health(t).covariance_diverged
    assert t < last.t_s + 20.0
