"""Fault injection (sitl/faults.py): the spec's validation and each fault's effect at its hook."""

from __future__ import annotations

import math

import numpy as np
import pytest

from companion.config.schema import ConfigError
from sitl.config import load_sitl_config
from sitl.emulator import Px4Emulator
from sitl.faults import FAULT_KINDS, FaultInjector, FaultSpec, TurnedPath, parse_fault
from sitl.platform import PlatformPath, SpeedProfile
from sitl.scenario import load_scenario
from sitl.sensors import RangeReading, VioReading


def injector(faults: dict, seed: int = 1) -> FaultInjector:
    return FaultInjector(FaultSpec.parse(faults, "test"), np.random.default_rng(seed))


# ------------------------------------------------------------------------------------- the spec


def test_every_kind_parses_with_its_defaults() -> None:
    spec = FaultSpec.parse({kind: {} for kind in FAULT_KINDS}, "test")
    assert spec.kinds() == tuple(FAULT_KINDS)
    assert all(f.spec.t_s == 0.0 for f in spec.faults)


def test_unknown_fault_names_its_key() -> None:
    with pytest.raises(ConfigError) as err:
        FaultSpec.parse({"camera_purple": {}}, "s.yaml")
    assert err.value.key == "faults.camera_purple"
    assert "camera_black" in err.value.problem


@pytest.mark.parametrize(
    ("faults", "key"),
    [
        ({"camera_lost": {"probability": 1.5}}, "faults.camera_lost.probability"),
        ({"link_latency_up": {"latency_s": "fast"}}, "faults.link_latency_up.latency_s"),
        ({"weak_motor": {"motor": 4}}, "faults.weak_motor.motor"),
        ({"vio_jump": {"offset_m": [1.0, 2.0]}}, "faults.vio_jump.offset_m"),
        ({"gust": {"colour": 1}}, "faults.gust.colour"),
        ({"platform_turn": {"direction": "up"}}, "faults.platform_turn.direction"),
        ({"range_spike": {"distance_m": [2.0, 1.0]}}, "faults.range_spike.distance_m"),
        ({"camera_black": 3}, "faults.camera_black"),
        ({"imu_bias": {"t_s": -1.0}}, "faults.imu_bias.t_s"),
    ],
)
def test_bad_values_name_the_key(faults: dict, key: str) -> None:
    with pytest.raises(ConfigError) as err:
        FaultSpec.parse(faults, "s.yaml")
    assert err.value.key == key
    assert err.value.source == "s.yaml"


def test_the_scenario_loader_validates_faults() -> None:
    with pytest.raises(ConfigError) as err:
        load_scenario("paper_fig9", {"faults": {"camera_lost": {"probability": -0.1}}})
    assert err.value.key == "faults.camera_lost.probability"
    s = load_scenario("paper_fig9", {"faults": {"camera_black": {"t_s": 3.0, "duration_s": 2.0}}})
    (fault,) = FaultSpec.parse(s.faults).faults
    assert (fault.kind, fault.spec.t_s, fault.spec.end_s) == ("camera_black", 3.0, 5.0)


# ------------------------------------------------------------------------------------- the link


def test_outage_drops_every_packet_in_its_window_only() -> None:
    inj = injector({"link_outage_down": {"t_s": 1.0, "duration_s": 2.0}})
    assert inj.link("down", 0.99) == 0.0
    assert inj.link("down", 1.0) is None
    assert inj.link("down", 2.99) is None
    assert inj.link("down", 3.0) == 0.0
    assert inj.link("up", 2.0) == 0.0  # the other direction is untouched


def test_loss_drops_about_its_probability_and_latency_adds() -> None:
    inj = injector({"link_loss_up": {"probability": 0.3}, "link_latency_up": {"latency_s": 0.25}})
    got = [inj.link("up", 1.0) for _ in range(4000)]
    lost = sum(1 for d in got if d is None) / len(got)
    assert 0.27 < lost < 0.33
    assert {d for d in got if d is not None} == {0.25}
    assert inj.counts["link_loss_up"] == sum(1 for d in got if d is None)


def test_a_seeded_injector_repeats_itself() -> None:
    a, b = (injector({"link_loss_down": {"probability": 0.5}}, seed=5) for _ in range(2))
    assert [a.link("down", 1.0) for _ in range(200)] == [b.link("down", 1.0) for _ in range(200)]


# ------------------------------------------------------------------------------------- the camera


def test_camera_faults_change_the_frame() -> None:
    img = np.full((48, 75), 100, np.uint8)
    img[10, 10] = 30
    inj = injector({
        "camera_black": {"t_s": 1.0, "duration_s": 1.0},
        "camera_overexposed": {"t_s": 3.0, "duration_s": 1.0, "gain": 2.0},
        "camera_lost": {"t_s": 5.0, "duration_s": 1.0, "probability": 1.0},
        "camera_frozen": {"t_s": 7.0, "duration_s": 1.0},
    })
    assert inj.frame(img, 0.5, None, None) is img
    assert not inj.frame(img, 1.5, None, None).any()
    bright = inj.frame(img, 3.5, None, None)
    assert bright[0, 0] == 200 and bright[10, 10] == 60
    assert inj.frame(img, 5.5, None, None) is None
    first = inj.frame(img, 7.0, None, None)
    later = inj.frame(np.zeros_like(img), 7.5, None, None)
    assert np.array_equal(first, img) and np.array_equal(later, img)  # the frame of the fault's start
    assert inj.frame(np.zeros_like(img), 8.0, None, None).max() == 0  # over: live frames again


def test_false_detection_draws_a_second_tag_the_detector_finds() -> None:
    from companion.config.companion import load_companion_config
    from companion.vision.pose import to_world
    from sitl.mission_sim import build_detector, build_renderer
    from sitl.truth import VehicleTruth

    cfg, sitl_cfg = load_companion_config(), load_sitl_config(overrides={"render": {"decoys": 0}})
    scenario = load_scenario("paper_fig9")
    renderer = build_renderer(sitl_cfg, cfg, scenario, np.random.default_rng(2))
    detector = build_detector(cfg)
    plat = scenario.platform_path().state(0.0)  # at (-10, 4), deck 0.5 m up
    z = np.zeros(3)
    # hovering 4 m above a point 3 m north of the platform: the real tag out of view
    truth = VehicleTruth(0.0, np.array([-7.0, 4.0, -4.0]), z, np.array([1.0, 0, 0, 0]), z, z,
                         np.array([0, 0, -9.81]), z, False)
    img = renderer.render(truth, plat, 0.0)
    assert detector.detect(img, 0.0, 1) is None
    inj = injector({"false_detection": {"offset_m": [3.0, 0.0]}})
    inj.attach(type("E", (), {"faults": None, "platform_truth": plat})(), renderer)
    det = detector.detect(inj.frame(img, 0.0, truth, plat), 0.0, 2)
    assert det is not None
    world = to_world(det, truth.p_m, truth.q_wxyz, np.asarray(cfg.camera.r_body_cam, float).reshape(3, 3),
                     np.asarray(cfg.camera.t_body_cam_m, float))
    # the decoy is where it was put: 3 m north of the platform, on a deck as high as the real one
    assert np.allclose(world.p_world_m[:2], [-7.0, 4.0], atol=0.15)
    assert inj.counts["false_detection"] == 1


# ------------------------------------------------------------------------------------- the sensors


def reading(d: float = 5.0) -> RangeReading:
    return RangeReading(1.0, d, 0.2, 14.0, 100, d, "ground")


def test_range_dropout_and_spike() -> None:
    drop = injector({"range_dropout": {"probability": 1.0}})
    r = drop.range_reading(reading(), 1.0)
    assert math.isnan(r.distance_m) and r.signal_quality == 1
    spike = injector({"range_spike": {"probability": 1.0, "distance_m": [0.3, 0.6]}})
    values = [spike.range_reading(reading(), 1.0).distance_m for _ in range(100)]
    assert min(values) >= 0.3 and max(values) <= 0.6
    none = injector({"range_spike": {"probability": 0.0}})
    assert none.range_reading(reading(), 1.0).distance_m == 5.0


def vio(t: float) -> VioReading:
    return VioReading(t, t + 0.02, np.array([1.0, 2.0, -3.0]), np.array([1.0, 0, 0, 0]), np.full(3, 1e-4),
                      np.full(3, 1e-5))


def test_vio_jump_drift_and_loss() -> None:
    inj = injector({
        "vio_jump": {"t_s": 1.0, "duration_s": 1.0, "offset_m": [0.5, 0.0, 0.0]},
        "vio_drift": {"t_s": 3.0, "duration_s": 2.0, "rate_m_s": [0.0, 0.2, 0.0]},
        "vio_loss": {"t_s": 6.0, "duration_s": 1.0},
    })
    assert np.allclose(inj.vio_reading(vio(0.5), 0.5).p_m, [1.0, 2.0, -3.0])
    assert np.allclose(inj.vio_reading(vio(1.5), 1.5).p_m, [1.5, 2.0, -3.0])
    assert np.allclose(inj.vio_reading(vio(2.5), 2.5).p_m, [1.0, 2.0, -3.0])
    for k in range(61):  # 30 Hz for 2 s
        inj.vio_reading(vio(3.0 + k / 30), 3.0 + k / 30)
    after = inj.vio_reading(vio(5.5), 5.5).p_m
    assert np.allclose(after, [1.0, 2.0 + 0.2 * 2.0, -3.0], atol=0.01)  # the drift stays
    assert inj.vio_reading(vio(6.5), 6.5) is None


def test_weak_motor_and_gust() -> None:
    inj = injector({"weak_motor": {"motor": 2, "scale": 0.5},
                    "gust": {"t_s": 1.0, "duration_s": 4.0, "velocity_m_s": [4.0, 0.0, 2.0], "rise_s": 1.0}})
    assert np.allclose(inj.motors(np.full(4, 0.6), 0.0), [0.6, 0.6, 0.3, 0.6])
    assert np.allclose(inj.wind(0.5), 0.0)
    assert np.allclose(inj.wind(1.5), [2.0, 0.0, 1.0])  # half way up the 1 - cos
    assert np.allclose(inj.wind(3.0), [4.0, 0.0, 2.0])
    assert np.allclose(inj.wind(4.5), [2.0, 0.0, 1.0])
    assert np.allclose(inj.wind(5.0), 0.0)


# ------------------------------------------------------------------------------------- the platform


def test_turned_path_is_continuous_and_turns_at_its_radius() -> None:
    base = PlatformPath("straight", (0.0, 0.0), 0.0, 8.0, 0.5, SpeedProfile(2.0))
    turn = TurnedPath(base, 3.0, 4.0, -1.0, t_straight_s=3.0 + math.pi)  # left, a quarter turn (2 m/s)
    before, at = base.state(2.999), turn.state(3.0)
    assert np.allclose(at.p_m, [6.0, 0.0, -0.5]) and np.linalg.norm(at.p_m - before.p_m) < 0.01
    mid = turn.state(3.0 + math.pi / 2)
    assert mid.turn_rate_rad_s == pytest.approx(-0.5)  # v / r, to the left
    assert np.linalg.norm(mid.p_m[:2] - [6.0, -4.0]) == pytest.approx(4.0)  # on the circle
    end = turn.state(3.0 + math.pi)
    assert end.heading_rad == pytest.approx(-math.pi / 2) and np.allclose(end.p_m[:2], [10.0, -4.0])
    later = turn.state(4.0 + math.pi)
    assert later.turn_rate_rad_s == 0.0 and np.allclose(later.p_m[:2], [10.0, -6.0])


def emulator() -> Px4Emulator:
    return Px4Emulator(load_sitl_config(), load_scenario("paper_fig9"), np.random.default_rng(3))


def test_brake_and_turn_change_the_emulators_platform_at_run_time() -> None:
    em = emulator()
    inj = injector({})
    inj.attach(em)
    inj.trigger("platform_brake", 2.0, speed_m_s=0.0, accel_m_s2=2.0, duration_s=3.0)
    inj.before_step(1.0)
    assert em.platform_path.speed.at(10.0)[1] == pytest.approx(1.2)  # not yet
    inj.before_step(2.0)
    assert em.platform_path.speed.at(1.9)[1] == pytest.approx(1.2)  # the past is unchanged
    assert em.platform_path.speed.at(2.6)[1] == pytest.approx(0.0)  # stopped 0.6 s later
    assert em.platform_path.speed.at(5.0 + 0.6)[1] == pytest.approx(1.2)  # back to cruise after
    assert em.surface.platform is em.platform_path
    p_before = em.platform_path.state(6.0).p_m.copy()
    inj.trigger("platform_turn", 6.0, radius_m=3.0)
    inj.before_step(6.0)
    assert isinstance(em.platform_path, TurnedPath)
    assert np.allclose(em.platform_path.state(6.0).p_m, p_before)
    assert em.platform_path.state(7.0).turn_rate_rad_s == pytest.approx(1.2 / 3.0)


def test_imu_bias_step_at_start_and_cleared_at_end() -> None:
    em = emulator()
    inj = injector({"imu_bias": {"t_s": 1.0, "duration_s": 1.0, "accel_m_s2": [0.5, 0, 0]}})
    inj.attach(em)
    truth = em.truth
    base = np.mean([em.imu.sample(truth, 0.0).accel_m_s2 for _ in range(200)], axis=0)
    inj.before_step(1.0)
    biased = np.mean([em.imu.sample(truth, 1.0).accel_m_s2 for _ in range(200)], axis=0)
    assert biased[0] - base[0] == pytest.approx(0.5, abs=0.02)
    inj.before_step(2.0)
    cleared = np.mean([em.imu.sample(truth, 2.0).accel_m_s2 for _ in range(200)], axis=0)
    assert cleared[0] - base[0] == pytest.approx(0.0, abs=0.02)


def test_trigger_validates_like_the_file() -> None:
    inj = injector({})
    with pytest.raises(ConfigError) as err:
        inj.trigger("weak_motor", 1.0, scale=2.0)
    assert err.value.key == "faults.weak_motor.scale"
    spec = inj.trigger("weak_motor", 1.0, motor=1, scale=0.5)
    assert spec == parse_fault("weak_motor", {"t_s": 1.0, "motor": 1, "scale": 0.5})
    assert np.allclose(inj.motors(np.ones(4), 1.5), [1.0, 0.5, 1.0, 1.0])


def test_the_embedded_fault_demo_scenario_loads() -> None:
    s = load_scenario("fault_demo")
    spec = FaultSpec.parse(s.faults, s.source)
    assert spec.kinds() == ("camera_black", "range_spike", "gust")
    gust = spec.faults[2].spec
    assert np.allclose(gust.at(13.5), [0.0, 3.0, 0.0])
