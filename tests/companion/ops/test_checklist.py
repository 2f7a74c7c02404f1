"""The checklist's pure logic: made-up observations in, PASS / WARN / FAIL items with reasons out."""

from __future__ import annotations

import json
import math
from dataclasses import replace

import numpy as np
import pytest

from companion.config import load_companion_config
from companion.estimation.config import VehicleEstimationConfig
from companion.messages import ImuSample, VisualPose
from companion.ops.checklist import (
    MANUAL_ITEMS,
    PARAM_RULES,
    TAG_MANUAL_KEY,
    BatteryObservation,
    CalibrationObservation,
    CameraObservation,
    DiskObservation,
    EstimatorObservation,
    LinkObservation,
    MavsdkObservation,
    Observations,
    Status,
    StreamObservation,
    estimator_observation,
    evaluate,
    exit_code,
    firmware_text,
    format_text,
    report_json,
)

CFG = load_companion_config()
GOOD_PARAMS: dict[str, float | None] = {
    "COM_OF_LOSS_T": 0.5, "COM_OBL_RC_ACT": 4, "COM_RCL_EXCEPT": 4, "COM_FAIL_ACT_T": 3.0, "COM_DISARM_LAND": 2.0,
    "COM_DISARM_PRFLT": 10.0,
    "MPC_LAND_SPEED": 0.7, "LNDMC_XY_VEL_MAX": 1.5, "COM_OBC_LOSS_T": 5.0, "NAV_DLL_ACT": 0, "BAT_CRIT_THR": 0.07,
    "MIS_TAKEOFF_ALT": 2.0,
}
PX4_1_15_4 = (1 << 24) | (15 << 16) | (4 << 8) | 255


def good() -> Observations:
    link = LinkObservation("udp://14540@127.0.0.1:14580", True, window_s=3.0, heartbeats=3, heartbeat_hz=1.0,
                           autopilot=12, vehicle_type=2, system_id=1, system_status=3,
                           flight_sw_version=PX4_1_15_4, signed_packets=2000, companion_signs=True,
                           key_file_mode=0o600, stream_requests={"HIGHRES_IMU": "confirmed"},
                           round_trips=30, round_trip_s=0.0012, offset_halfwidth_s=0.0006)
    streams = {
        "imu": StreamObservation("HIGHRES_IMU", 600, 3.0, 200.0, 200.0),
        "vio": StreamObservation("visual pose ODOMETRY", 120, 3.0, 0.0, 40.0),
        "range": StreamObservation("DISTANCE_SENSOR", 150, 3.0, 50.0, 50.0, valid=150),
    }
    return Observations(
        link=link, params=dict(GOOD_PARAMS), streams=streams,
        estimator=EstimatorObservation("ekf", (), False, 0.01, {"vio_fused": 100}),
        battery=BatteryObservation(12.5, 0.95, 3, 3),
        camera=CameraObservation(True, "", "device /dev/video0", 40, 20.0, 752, 480, 30, 1.2),
        calibration=CalibrationObservation("", True, width=752, height=480),
        disk=DiskObservation("/var/log/deckland", 5000.0, True),
        manual={k: True for k, _ in MANUAL_ITEMS},
    )


def by_key(obs: Observations) -> dict[str, object]:
    return {i.key: i for i in evaluate(obs, CFG)}


def test_all_good_passes() -> None:
    items = evaluate(good(), CFG)
    assert [i.key for i in items if i.status is not Status.PASS] == []
    assert exit_code(items) == 0
    assert len(items) == 7 + len(PARAM_RULES) + 3 + 2 + 3 + 1 + len(MANUAL_ITEMS)
    text = format_text(items)
    assert text.splitlines()[-1] == f"READY: {len(items)} pass, 0 warn, 0 fail"
    assert "PX4 firmware version: v1.15.4 (official)" in text


@pytest.mark.parametrize(
    ("name", "value", "status", "words"),
    [
        ("COM_OF_LOSS_T", 5.0, Status.FAIL, "outside [0.01, 1]"),
        ("COM_OF_LOSS_T", 1.0, Status.WARN, "flies the last body rates that long"),
        ("COM_OF_LOSS_T", 0.5, Status.PASS, "0.5 s"),
        ("COM_OBL_RC_ACT", 0, Status.FAIL, "0 (Position): without RC"),
        ("COM_OBL_RC_ACT", 5, Status.PASS, "5 (Hold)"),
        ("COM_RCL_EXCEPT", 3, Status.FAIL, "bit 2 not set"),
        ("COM_RCL_EXCEPT", 7, Status.PASS, "bit 2 set"),
        ("COM_FAIL_ACT_T", 10.0, Status.WARN, "holds this long"),
        ("COM_DISARM_LAND", -1.0, Status.WARN, "auto-disarm after landing is off"),
        ("MPC_LAND_SPEED", 1.5, Status.WARN, "descends fast"),
        ("COM_DISARM_PRFLT", 2.0, Status.WARN, "disarms this soon"),
        ("COM_DISARM_PRFLT", -1.0, Status.PASS, "(off)"),
        ("NAV_DLL_ACT", 2, Status.WARN, "ground-station link"),
        ("BAT_CRIT_THR", 0.25, Status.WARN, "before the mission's (0.2)"),
        ("MIS_TAKEOFF_ALT", 10.0, Status.WARN, "expects 2 m"),
        ("COM_OBC_LOSS_T", 0.0, Status.WARN, "warns late"),
    ],
)
def test_parameter_rules(name: str, value: float, status: Status, words: str) -> None:
    obs = good()
    obs.params[name] = value
    item = by_key(obs)[f"param.{name}"]
    assert item.status is status and words in item.reason, item.reason
    if status is not Status.PASS:
        assert next(r.why for r in PARAM_RULES if r.name == name) in item.reason  # the why comes along


def test_parameter_not_answered_fails() -> None:
    obs = good()
    obs.params["COM_OF_LOSS_T"] = None
    item = by_key(obs)["param.COM_OF_LOSS_T"]
    assert item.status is Status.FAIL and "not answered" in item.reason


def test_no_link_fails_everything_from_the_autopilot_but_checks_the_rest() -> None:
    obs = replace(good(), link=LinkObservation("udp://14540@127.0.0.1:14580", False, "no autopilot HEARTBEAT "
                                               "within 5 s"), params={}, streams={}, estimator=None, battery=None)
    items = by_key(obs)
    assert items["link"].status is Status.FAIL and "within 5 s" in items["link"].reason
    for key in ("param.COM_OF_LOSS_T", "rate.imu", "rate.vio", "estimator", "battery"):
        assert items[key].status is Status.FAIL and "no autopilot link" in items[key].reason
    assert items["camera"].status is Status.PASS and items["disk"].status is Status.PASS
    assert exit_code(list(items.values())) == 1


def test_rates_missing_slow_and_too_slow() -> None:
    obs = good()
    obs.streams["vio"] = StreamObservation("visual pose ODOMETRY", 0, 3.0, 0.0, 40.0)
    obs.streams["imu"] = StreamObservation("HIGHRES_IMU", 390, 3.0, 200.0, 200.0)  # 130 Hz: 65 %
    obs.streams["range"] = StreamObservation("DISTANCE_SENSOR", 30, 3.0, 50.0, 50.0, valid=0)  # 10 Hz
    items = by_key(obs)
    assert items["rate.vio"].status is Status.FAIL and items["rate.vio"].reason.startswith("missing: no visual pose")
    assert items["rate.imu"].status is Status.WARN and "130.0 Hz" in items["rate.imu"].reason
    assert items["rate.range"].status is Status.FAIL and "10.0 Hz" in items["rate.range"].reason
    assert "0 of 30 in range" in items["rate.range"].reason


def test_link_details() -> None:
    obs = good()
    obs = replace(obs, link=replace(obs.link, autopilot=3, flight_sw_version=None, armed=True,
                                    bad_frames={"bad_crc": 4}, statustexts=((4, "Preflight Fail: baro"), (6, "ok"))))
    items = by_key(obs)
    assert items["autopilot"].status is Status.FAIL and "PX4's modes only" in items["autopilot"].reason
    assert items["firmware"].status is Status.WARN
    assert items["vehicle_state"].status is Status.WARN and "armed" in items["vehicle_state"].reason
    assert items["link"].status is Status.WARN and "bad_crc 4" in items["link"].reason
    assert items["autopilot_messages"].reason == "Preflight Fail: baro"
    old = replace(good().link, flight_sw_version=(1 << 24) | (12 << 16) | (3 << 8) | 255, system_status=5)
    items = by_key(replace(good(), link=old))
    assert items["firmware"].status is Status.WARN and "v1.12.3" in items["firmware"].reason
    assert items["vehicle_state"].status is Status.FAIL


def test_heartbeat_rate() -> None:
    slow = replace(good().link, heartbeats=1, heartbeat_hz=0.33)
    assert by_key(replace(good(), link=slow))["link"].status is Status.FAIL


def test_signing_states() -> None:
    def item(**kw: object) -> object:
        return by_key(replace(good(), link=replace(good().link, **kw)))["signing"]

    both = item()
    assert both.status is Status.PASS and both.value == "signed" and "0600" in both.reason  # type: ignore[attr-defined]
    off = item(companion_signs=False, key_file_mode=None, signed_packets=0, unsigned_packets=2000)
    assert off.status is Status.WARN and off.value == "unsigned" and "2000 packets" in off.reason  # type: ignore[attr-defined]
    no_key = item(companion_signs=False, key_file_mode=None)
    assert no_key.status is Status.FAIL and "no key" in no_key.reason  # type: ignore[attr-defined]
    mixed = item(companion_signs=False, key_file_mode=None, signed_packets=100, unsigned_packets=3)
    assert mixed.status is Status.WARN  # type: ignore[attr-defined]
    wide = item(key_file_mode=0o644)
    assert wide.status is Status.FAIL and "0644" in wide.reason  # type: ignore[attr-defined]
    refused = item(signing_rejected={"bad_signature": 4, "replayed": 0})
    assert refused.status is Status.WARN and "bad_signature 4" in refused.reason  # type: ignore[attr-defined]
    assert "replayed" not in refused.reason  # type: ignore[attr-defined]


def test_battery() -> None:
    def item(b: BatteryObservation | None) -> object:
        return by_key(replace(good(), battery=b))["battery"]

    assert item(BatteryObservation(12.6, 0.15, 3, 2)).status is Status.FAIL  # below battery_low_frac 0.2
    low = item(BatteryObservation(11.0, 0.5, 3, 2))
    assert low.status is Status.WARN and "3.67 V/cell" in low.reason
    assert item(BatteryObservation(10.5, 0.9, 3, 2)).status is Status.WARN  # 3.5 V/cell
    assert item(BatteryObservation(12.0, math.nan, None, 2)).status is Status.WARN
    assert item(None).status is Status.FAIL


def test_estimator_states() -> None:
    bad = EstimatorObservation("ekf", ("vio_lost",), False, 0.5)
    item = by_key(replace(good(), estimator=bad))["estimator"]
    assert item.status is Status.FAIL and "vio_lost" in item.reason
    height = EstimatorObservation("ekf", (), True, 0.5)
    assert "no visual pose fused" in by_key(replace(good(), estimator=height))["estimator"].reason


def test_camera_and_tag() -> None:
    items = by_key(replace(good(), camera=CameraObservation(False, "cannot be opened", "device /dev/video9")))
    assert items["camera"].status is Status.FAIL and "cannot be opened" in items["camera"].reason
    assert items["tag"].status is Status.FAIL
    slow = by_key(replace(good(), camera=CameraObservation(True, "", "d", 10, 5.0, 752, 480, 10, 1.0)))
    assert slow["camera"].status is Status.FAIL and "expected 20 Hz" in slow["camera"].reason
    other_size = by_key(replace(good(), camera=CameraObservation(True, "", "d", 40, 20.0, 640, 480, 10, 1.0)))
    assert other_size["camera"].status is Status.FAIL and "aspect ratio" in other_size["camera"].reason
    half = by_key(replace(good(), camera=CameraObservation(True, "", "d", 40, 20.0, 376, 240, 10, 1.0)))
    assert half["camera"].status is Status.WARN and "rescales" in half["camera"].reason
    no_tag = replace(good(), camera=CameraObservation(True, "", "d", 40, 20.0, 752, 480, 0))
    assert by_key(no_tag)["tag"].status is Status.FAIL and "not confirmed" in by_key(no_tag)["tag"].reason
    no_tag_ok = replace(no_tag, manual={**no_tag.manual, TAG_MANUAL_KEY: True})
    assert by_key(no_tag_ok)["tag"].status is Status.WARN
    bad_calib = by_key(replace(good(), calibration=CalibrationObservation("c.yaml", False, "camera_matrix.data: "
                                                                          "missing")))
    assert bad_calib["calibration"].status is Status.FAIL and "c.yaml: camera_matrix.data" in \
        bad_calib["calibration"].reason


def test_disk() -> None:
    def item(d: DiskObservation) -> object:
        return by_key(replace(good(), disk=d))["disk"]

    assert item(DiskObservation("/l", 100.0, True)).status is Status.FAIL  # min_free_mb 200
    assert item(DiskObservation("/l", 300.0, True)).status is Status.WARN  # < 200 + max_file_mb 200
    assert item(DiskObservation("/l", 5000.0, False)).status is Status.FAIL


def test_manual_items() -> None:
    obs = replace(good(), manual={"propellers": False, "pad": True, "area": None})
    items = by_key(obs)
    assert items["manual.propellers"].reason == "answered no"
    assert items["manual.area"].reason == "not confirmed" and items["manual.battery_secured"].status is Status.FAIL
    assert items["manual.pad"].status is Status.PASS


def test_mavsdk_item() -> None:
    assert by_key(replace(good(), mavsdk=MavsdkObservation(False, error="no module")))["mavsdk"].status is Status.WARN
    assert by_key(replace(good(), mavsdk=MavsdkObservation(True, False, "timeout")))["mavsdk"].status is Status.FAIL
    ok = by_key(replace(good(), mavsdk=MavsdkObservation(True, True, details={"armed": False, "params": {
        "COM_OBL_RC_ACT": 4.0, "COM_OF_LOSS_T": 0.5}})))["mavsdk"]
    assert ok.status is Status.PASS and ok.reason.endswith("armed False; 2 parameters agree")
    differ = by_key(replace(good(), mavsdk=MavsdkObservation(True, True, details={"params": {"COM_OBL_RC_ACT": 0.0}})))
    assert differ["mavsdk"].status is Status.FAIL
    assert differ["mavsdk"].reason == "parameters differ: COM_OBL_RC_ACT: MAVSDK 0, checklist 4"


def test_report_json_round_trip() -> None:
    items = evaluate(good(), CFG)
    data = json.loads(report_json(items, {"url": "x"}))
    assert data["summary"] == {"PASS": len(items), "WARN": 0, "FAIL": 0}
    assert data["items"][0] == {"item": "link", "title": "autopilot link and heartbeat", "status": "PASS",
                                "reason": "udp://14540@127.0.0.1:14580: heartbeat 1.00 Hz from system 1",
                                "manual": False, "value": 1.0}


@pytest.mark.parametrize(
    ("round_trips", "rtt_s", "status", "words"),
    [
        (30, 0.0012, Status.PASS, "1.2 ms over 30 answers; clock offset within ±0.6 ms"),
        (30, 0.025, Status.PASS, "above control.attitude_fallback_delay_s (15 ms) the app flies attitude setpoints"),
        (30, 0.06, Status.WARN, "above 40 ms, the most the landings were measured with"),
        (30, 0.2, Status.FAIL, "above mission.max_link_delay_s (120 ms) it hands the vehicle to PX4"),
        (0, math.nan, Status.WARN, "no TIMESYNC answer"),
    ],
)
def test_link_round_trip(round_trips: int, rtt_s: float, status: Status, words: str) -> None:
    link = replace(good().link, round_trips=round_trips, round_trip_s=rtt_s, offset_halfwidth_s=0.5 * rtt_s)
    item = next(i for i in evaluate(replace(good(), link=link), CFG) if i.key == "link_timing")
    assert item.status is status and words in item.reason, item.reason
    # crossed bounds (a clock step) say so rather than "±nan ms"
    link = replace(good().link, offset_halfwidth_s=math.nan)
    item = next(i for i in evaluate(replace(good(), link=link), CFG) if i.key == "link_timing")
    assert "nan" not in item.reason and "clock offset bounds inconsistent" in item.reason
    # no link: no timing item (the link item fails already)
    down = replace(good(), link=LinkObservation("udp://x", False, "no heartbeat"))
    assert not [i for i in evaluate(down, CFG) if i.key == "link_timing"]


def test_firmware_text() -> None:
    assert firmware_text(PX4_1_15_4) == "v1.15.4 (official)"
    assert firmware_text((1 << 24) | (16 << 16) | (0 << 8) | 192) == "v1.16.0 (rc)"


def test_estimator_observation_from_samples() -> None:
    cfg = VehicleEstimationConfig()
    samples: list[object] = []
    for k in range(600):  # 3 s at rest, VIO at 40 Hz
        t = k * 0.005
        samples.append(ImuSample(t, np.array([0.0, 0.0, -9.81]), np.zeros(3), t))
        if k % 5 == 0:
            samples.append(VisualPose(t, np.zeros(3), np.array([1.0, 0, 0, 0]), np.full(3, 1e-4), np.full(3, 1e-5),
                                      t + 0.03))
    est = estimator_observation(cfg, samples, 3.0)
    assert est.invalid_reasons == () and not est.height_only and est.pos_std_m < 0.05
    assert est.counters["imu"] == 600 and est.counters["vio_fused"] + est.counters["vio_resets"] == 120
    imu_only = estimator_observation(cfg, [s for s in samples if isinstance(s, ImuSample)], 3.0)
    assert imu_only.height_only
    stale = estimator_observation(cfg, samples, 5.0)  # IMU silent for 2 s > input_timeout_s
    assert "input_stale" in stale.invalid_reasons
    assert estimator_observation(cfg, [], 1.0).invalid_reasons == ("not_initialised",)
