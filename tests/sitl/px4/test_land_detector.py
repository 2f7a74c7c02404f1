"""PX4's multicopter land detector stages, on made-up samples."""

from __future__ import annotations

import numpy as np
import pytest

from sitl.px4.land_detector import LandDetector, LandDetectorInputs
from sitl.px4.params import ParamStore

REST_F = np.array([0.0, 0.0, -9.81])


def sample(v=(0.0, 0.0, 0.0), thrust=0.0, rates=(0.0, 0.0, 0.0), armed=True, controlled=False, descent=False,
           force=REST_F) -> LandDetectorInputs:
    return LandDetectorInputs(armed, np.array(v, float), np.array(rates, float), np.asarray(force, float), thrust,
                              controlled, descent)


def run(det: LandDetector, inp: LandDetectorInputs, t0: float, seconds: float, dt: float = 0.01):
    flags = []
    t = t0
    while t < t0 + seconds - 1e-9:
        t = round(t + dt, 9)
        flags.append((t, det.update(t, inp)))
    return flags


def first(flags, attr: str) -> float:
    return next(t for t, f in flags if getattr(f, attr))


def test_disarmed_is_landed() -> None:
    det = LandDetector(ParamStore())
    f = det.update(0.0, sample(armed=False, v=(3.0, 0.0, 0.0)))
    assert f.landed and f.maybe_landed and f.ground_contact


def test_stages_each_take_a_third_of_the_trigger_time() -> None:
    det = LandDetector(ParamStore({"LNDMC_TRIG_TIME": 0.9}))
    run(det, sample(v=(0.0, 0.0, -1.0), thrust=0.6), 0.0, 1.0)  # flying: drops every stage
    assert not det.flags.ground_contact
    flags = run(det, sample(thrust=0.0), 1.0, 2.0)
    assert first(flags, "ground_contact") - 1.0 == pytest.approx(0.3, abs=0.011)
    assert first(flags, "maybe_landed") - 1.0 == pytest.approx(0.6, abs=0.021)
    assert first(flags, "landed") - 1.0 == pytest.approx(0.9, abs=0.031)


def test_earth_frame_speed_over_lndmc_xy_vel_max_never_lands() -> None:
    """On a deck driving at 4.2 m/s the vehicle rests on it, but PX4 sees 4.2 m/s: never landed."""
    det = LandDetector(ParamStore())
    flags = run(det, sample(v=(4.2, 0.0, 0.0), thrust=0.0), 0.0, 10.0)
    assert not any(f.landed or f.maybe_landed or f.ground_contact for _, f in flags)
    flags = run(det, sample(v=(1.4, 0.0, 0.0), thrust=0.0), 10.0, 2.0)
    assert flags[-1][1].landed


def test_thrust_rotation_and_descent_conditions() -> None:
    det = LandDetector(ParamStore())
    # thrust above the low-thrust limit (MPC_THR_MIN + 0.3 (hover - min) = 0.234)
    assert not run(det, sample(thrust=0.3), 0.0, 3.0)[-1][1].ground_contact
    # ground contact at low thrust, but rotating faster than LNDMC_ROT_MAX: not maybe landed
    flags = run(det, sample(thrust=0.0, rates=(0.5, 0.0, 0.0)), 3.0, 3.0)
    assert flags[-1][1].ground_contact and not flags[-1][1].maybe_landed
    # climb-rate controlled modes need a commanded descent for ground contact
    det2 = LandDetector(ParamStore())
    run(det2, sample(v=(0.0, 0.0, 1.0), thrust=0.5), 0.0, 1.0)
    assert not run(det2, sample(thrust=0.1, controlled=True), 1.0, 2.0)[-1][1].ground_contact
    assert run(det2, sample(thrust=0.1, controlled=True, descent=True), 3.0, 2.0)[-1][1].landed


def test_free_fall_blocks_maybe_landed() -> None:
    det = LandDetector(ParamStore())
    flags = run(det, sample(thrust=0.0, force=(0.0, 0.0, -0.5)), 0.0, 2.0)
    assert flags[-1][1].freefall and not flags[-1][1].maybe_landed
