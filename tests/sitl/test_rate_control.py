"""PX4 rate controller: the PID terms, integrator rules, and closed loop with mixer and dynamics."""

from __future__ import annotations

import numpy as np
import pytest

from sitl.config import VehicleModelConfig
from sitl.dynamics import Multirotor
from sitl.mixer import mix
from sitl.rate_control import RateControl, RateGains
from sitl.surface import Surface

Z3 = np.zeros(3)


def test_gains_from_params_apply_k_and_defaults() -> None:
    g = RateGains.from_params({"MC_ROLLRATE_K": 2.0, "MC_YAWRATE_FF": 0.1, "UNRELATED": 5.0})
    assert g.p == (0.30, 0.15, 0.2)
    assert g.i == (0.4, 0.2, 0.1)
    assert g.d == (0.006, 0.003, 0.0)
    assert g.ff == (0.0, 0.0, 0.1)
    assert g.int_lim == (0.3, 0.3, 0.3)
    with pytest.raises(ValueError, match="MC_PITCHRATE_P"):
        RateGains.from_params({"MC_PITCHRATE_P": -1.0})


def test_p_ff_and_d_on_measured_rate() -> None:
    rc = RateControl(RateGains.from_params({"MC_ROLLRATE_FF": 0.05, "MC_ROLLRATE_I": 0.0}))
    tq = rc.update(np.array([1.0, 0.0, 0.0]), np.array([0.4, 0.0, 0.0]), np.array([10.0, 0.0, 0.0]), 0.0025, False)
    assert tq[0] == pytest.approx(0.15 * 0.6 - 0.003 * 10.0 + 0.05 * 1.0)


def test_integrator_limit_frozen_when_landed_and_reset() -> None:
    rc = RateControl()
    sp = np.array([0.0, 0.0, 1.0])
    for _ in range(100):
        rc.update(sp, Z3, Z3, 0.01, landed=True)
    assert np.array_equal(rc.integrator, Z3)
    for _ in range(10):
        rc.update(sp, Z3, Z3, 0.01, landed=False)
    assert rc.integrator[2] == pytest.approx(10 * 0.1 * 1.0 * 0.01 * (1 - (1.0 / np.radians(400)) ** 2))
    for _ in range(10000):
        rc.update(sp, Z3, Z3, 0.01, landed=False)
    assert rc.integrator[2] == pytest.approx(0.3)  # MC_YR_INT_LIM
    rc.reset()
    assert np.array_equal(rc.integrator, Z3)


def test_anti_windup_only_unwinds_when_saturated() -> None:
    rc = RateControl()
    rc.set_saturation((True, False, False), (False, True, False))
    rc.update(np.array([1.0, -1.0, 0.0]), Z3, Z3, 0.01, False)
    assert rc.integrator[0] == 0.0 and rc.integrator[1] == 0.0
    rc.update(np.array([-1.0, 1.0, 0.0]), Z3, Z3, 0.01, False)
    assert rc.integrator[0] < 0.0 and rc.integrator[1] > 0.0


def step_response(axis: int, seconds: float = 1.5) -> tuple[np.ndarray, np.ndarray]:
    """Body-rate step of 1 rad/s at t = 0.1 s in hover; the loop runs at the physics rate, as PX4's."""
    cfg = VehicleModelConfig()
    dt = 1.0 / cfg.physics_rate_hz
    hover = 1.0 / cfg.thrust_to_weight
    mr = Multirotor(cfg, np.array([0.0, 0.0, -30.0]), 0.0, np.random.default_rng(0))
    mr.reset(np.array([0.0, 0.0, -30.0]), motors=np.full(4, hover))
    rc, ground = RateControl(), Surface(None, 1.5)
    ts, rates = [], []
    t = 0.0
    for _ in range(int(seconds / dt)):
        sp = np.zeros(3)
        if t >= 0.1:
            sp[axis] = 1.0
        tr = mr.truth
        out = mix(hover, rc.update(sp, tr.rates_rad_s, mr.angular_accel_rad_s2, dt, False))
        rc.set_saturation(out.saturation_positive, out.saturation_negative)
        mr.step(dt, out.motors, Z3, ground, t)
        t += dt
        ts.append(t)
        rates.append(mr.truth.rates_rad_s.copy())
    return np.array(ts), np.array(rates)


# PX4's default gains; yaw is slow on this vehicle because its rotor drag torque is small
# (yaw_moment_coeff_m 0.016 m against PX4's generic CA_ROTOR_KM 0.05)
@pytest.mark.parametrize("axis, seconds, rise_max_s", [(0, 1.5, 0.2), (1, 1.5, 0.2), (2, 2.5, 1.0)])
def test_closed_loop_tracks_rate_step(axis: int, seconds: float, rise_max_s: float) -> None:
    ts, rates = step_response(axis, seconds)
    r = rates[:, axis]
    after = ts >= 0.1
    rise_s = ts[after][np.argmax(r[after] >= 0.9)] - 0.1  # to 90 % from rest
    assert 0.02 < rise_s < rise_max_s
    assert r.max() < 1.25  # overshoot below 25 %
    assert abs(np.mean(r[ts > seconds - 0.3]) - 1.0) < 0.03  # steady error with the integrator
    others = [i for i in range(3) if i != axis]
    assert np.max(np.abs(rates[:, others])) < 0.02  # the axes stay decoupled
