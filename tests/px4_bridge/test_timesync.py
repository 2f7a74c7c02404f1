import math

import numpy as np
import pytest

from px4_bridge.timesync import AutopilotClockOffset


def test_running_minimum_rejects_latency_jitter():
    rng = np.random.default_rng(3)
    clock = AutopilotClockOffset(window_s=5.0)
    true_offset = 1234.5
    errors = []
    for k in range(2000):  # 200 Hz for 10 s
        t_ap = 30.0 + k * 0.005
        latency = 0.0004 + rng.exponential(0.003)  # 0.4 ms minimum, 3 ms mean jitter
        t_rx = t_ap + true_offset + latency
        clock.observe(t_ap, t_rx)
        errors.append(clock.to_companion(t_ap, t_rx) - (t_ap + true_offset))
    late = np.array(errors[200:])
    assert clock.offset_s - true_offset == pytest.approx(0.0004, abs=0.0002)
    assert np.max(np.abs(late)) < 0.001  # within 1 ms after the first second
    assert clock.reboots == 0


def test_offset_follows_drift_through_the_window():
    clock = AutopilotClockOffset(window_s=2.0)
    for k in range(1000):
        t_ap = k * 0.01
        drift = 50e-6 * t_ap  # 50 ppm
        clock.observe(t_ap, t_ap + 10.0 + drift + 0.001)
    assert clock.offset_s == pytest.approx(10.0 + 0.001 + 50e-6 * (9.99 - 2.0), abs=2e-5)


def test_reboot_resets_the_estimate():
    clock = AutopilotClockOffset(window_s=10.0, reboot_backstep_s=0.5)
    assert math.isnan(clock.offset_s) and clock.to_companion(5.0, 7.0) == 7.0
    for k in range(100):
        clock.observe(100.0 + k * 0.01, 200.0 + k * 0.01)
    assert clock.offset_s == pytest.approx(100.0)
    # a backward step inside the tolerance (a stream stamping its sample time) is not a reboot
    assert clock.observe(100.6, 201.0) is False
    # the autopilot rebooted: boot time 0.2 s at companion time 230 s
    assert clock.observe(0.2, 230.0) is True
    assert clock.reboots == 1
    assert clock.offset_s == pytest.approx(229.8)
    assert clock.to_companion(1.0, 231.0) == pytest.approx(230.8)
    # never later than the arrival
    assert clock.to_companion(5.0, 231.0) == 231.0


def test_round_trips_remove_the_one_way_latency_bias():
    rng = np.random.default_rng(5)
    one_way = AutopilotClockOffset(window_s=10.0)
    two_way = AutopilotClockOffset(window_s=10.0)
    offset = 50.0
    for k in range(2000):  # 10 s of 200 Hz telemetry with 2 ms minimum latency, 1 Hz TIMESYNC
        t_ap = 10.0 + k * 0.005
        t_rx = t_ap + offset + 0.002 + rng.exponential(0.001)
        one_way.observe(t_ap, t_rx)
        two_way.observe(t_ap, t_rx)
        if k % 200 == 0:
            t1 = t_rx
            tc = t1 - offset + 0.002 + rng.exponential(0.001)  # uplink: same latency law
            t2 = tc + offset + 0.002 + rng.exponential(0.001)
            two_way.observe_round_trip(t1, tc, t2)
    assert one_way.offset_s - offset == pytest.approx(0.002, abs=0.0003)
    assert abs(two_way.offset_s - offset) < 0.0005
    assert two_way.round_trips == 10
    # inconsistent bounds (a clock step) fall back to the upper bound
    c = AutopilotClockOffset()
    c.observe(1.0, 11.0)
    c.observe_round_trip(20.0, 1.5, 20.1)  # lower bound 18.5 > upper bound 10
    assert c.offset_s == 10.0


def test_offset_halfwidth_bounds_the_error_of_an_asymmetric_link():
    offset, up, down = 50.0, 0.010, 0.0  # the companion's packets late, the autopilot's not
    c = AutopilotClockOffset()
    assert math.isnan(c.offset_halfwidth_s)
    for k in range(400):
        t_ap = 10.0 + k * 0.005
        c.observe(t_ap, t_ap + offset + down)
    assert math.isnan(c.offset_halfwidth_s)  # upper bounds only: the downlink latency is unknown
    for k in range(10):
        t1 = 12.0 + 0.1 * k + offset
        tc = t1 - offset + up
        c.observe_round_trip(t1, tc, tc + offset + down)
    # the midpoint is off by half the asymmetry, which the half-width covers
    assert c.offset_s - offset == pytest.approx(-0.005, abs=1e-9)
    assert c.offset_halfwidth_s == pytest.approx(0.005, abs=1e-9)
    assert abs(c.offset_s - offset) <= c.offset_halfwidth_s + 1e-12
    # crossed bounds (a clock step): the upper bound alone, whose error is unknown again
    c.observe_round_trip(13.5 + offset + 5.0, 13.5, 13.6 + offset + 5.0)
    assert math.isnan(c.offset_halfwidth_s)
