"""PX4 parameter table and PARAM_* protocol, round-tripped through pymavlink bytes."""

from __future__ import annotations

import math
import struct

import pytest
from pymavlink.dialects.v20 import development as mavlink

from companion.config.schema import ConfigError
from sitl.config import LinkConfig, OriginConfig
from sitl.px4.endpoint import Px4Endpoint
from sitl.px4.params import (
    MAV_PARAM_TYPE_INT32,
    MAV_PARAM_TYPE_REAL32,
    PARAMS,
    ParamStore,
    decode_value,
    encode_value,
    spec,
)

REQUIRED = (
    "COM_OF_LOSS_T COM_OBL_RC_ACT COM_FAIL_ACT_T COM_DISARM_LAND COM_DISARM_PRFLT COM_RCL_EXCEPT COM_OBC_LOSS_T "
    "NAV_RCL_ACT MPC_LAND_SPEED MPC_TKO_SPEED MIS_TAKEOFF_ALT MPC_XY_VEL_MAX MPC_Z_VEL_MAX_UP MPC_Z_VEL_MAX_DN "
    "LNDMC_Z_VEL_MAX LNDMC_XY_VEL_MAX LNDMC_ROT_MAX LNDMC_TRIG_TIME MC_ROLLRATE_P MC_ROLLRATE_I MC_ROLLRATE_D "
    "MC_ROLLRATE_FF MC_PITCHRATE_P MC_PITCHRATE_I MC_PITCHRATE_D MC_PITCHRATE_FF MC_YAWRATE_P MC_YAWRATE_I "
    "MC_YAWRATE_D MC_YAWRATE_FF MC_RR_INT_LIM MC_PR_INT_LIM MC_YR_INT_LIM MPC_THR_HOVER SYS_AUTOSTART MAV_SYS_ID "
    "BAT_LOW_THR BAT_CRIT_THR BAT_EMERGEN_THR SIM_WIND_N"
).split()


class Gcs:
    """A ground station speaking to the endpoint through real bytes."""

    def __init__(self) -> None:
        self.mav = mavlink.MAVLink(None, 255, 190)
        self.endpoint = Px4Endpoint(LinkConfig(), OriginConfig(), ParamStore({"COM_OBL_RC_ACT": 4}))

    def send(self, msg: mavlink.MAVLink_message) -> list[mavlink.MAVLink_message]:
        self.endpoint.receive(msg.pack(self.mav), 1.0, "api")
        out = []
        for pkt in self.endpoint.drain("api"):
            out.extend(self.mav.parse_buffer(pkt) or [])
        return [m for m in out if m.get_type() == "PARAM_VALUE"]


def test_table_has_every_required_parameter_with_px4_defaults() -> None:
    names = {p.name for p in PARAMS}
    assert set(REQUIRED) <= names
    assert len(names) == len(PARAMS)
    defaults = {"COM_OF_LOSS_T": 1.0, "COM_OBL_RC_ACT": 0, "COM_FAIL_ACT_T": 5.0, "COM_DISARM_LAND": 2.0,
                "COM_DISARM_PRFLT": 10.0, "NAV_RCL_ACT": 2, "MPC_LAND_SPEED": 0.7, "MPC_TKO_SPEED": 1.5,
                "MIS_TAKEOFF_ALT": 2.5, "LNDMC_Z_VEL_MAX": 0.25, "LNDMC_XY_VEL_MAX": 1.5, "LNDMC_ROT_MAX": 20.0,
                "MC_ROLLRATE_P": 0.15, "MC_ROLLRATE_D": 0.003, "MC_YAWRATE_P": 0.2, "MPC_THR_HOVER": 0.5,
                "BAT_CRIT_THR": 0.07}
    for name, value in defaults.items():
        assert spec(name).default == value, name
    for p in PARAMS:
        assert p.kind in ("int32", "float") and len(p.name) <= 16 and p.description
        assert (p.min is None or p.default >= p.min) and (p.max is None or p.default <= p.max), p.name


def test_int32_is_encoded_bytewise_like_px4() -> None:
    field = encode_value("int32", 4)
    assert struct.pack("<f", field) == struct.pack("<i", 4)
    assert decode_value("int32", field) == 4.0
    assert decode_value("int32", encode_value("int32", -1)) == -1.0
    assert encode_value("float", 0.7) == 0.7


def test_config_overrides_and_errors_name_the_key() -> None:
    store = ParamStore({"COM_FAIL_ACT_T": 2.0})
    assert store["COM_FAIL_ACT_T"] == 2.0
    with pytest.raises(ConfigError, match=r"params\.COM_NOPE: unknown PX4 parameter"):
        ParamStore({"COM_NOPE": 1.0}, "my.yaml")
    with pytest.raises(ConfigError, match=r"my.yaml: params\.COM_OBL_RC_ACT: .*int32"):
        ParamStore({"COM_OBL_RC_ACT": 4.5}, "my.yaml")
    with pytest.raises(ConfigError, match=r"params\.COM_FAIL_ACT_T: 30.0 is out of range"):
        ParamStore({"COM_FAIL_ACT_T": 30.0})


def test_request_list_streams_every_parameter_with_index_and_count() -> None:
    gcs = Gcs()
    values = gcs.send(gcs.mav.param_request_list_encode(1, 1))
    assert len(values) == len(PARAMS)
    assert [v.param_index for v in values] == list(range(len(PARAMS)))
    assert {v.param_count for v in values} == {len(PARAMS)}
    by_name = {v.param_id: v for v in values}
    obl = by_name["COM_OBL_RC_ACT"]
    assert obl.param_type == MAV_PARAM_TYPE_INT32
    assert struct.unpack("<i", struct.pack("<f", obl.param_value))[0] == 4
    assert by_name["COM_OF_LOSS_T"].param_type == MAV_PARAM_TYPE_REAL32
    assert by_name["COM_OF_LOSS_T"].param_value == pytest.approx(1.0)


def test_request_read_by_name_and_by_index() -> None:
    gcs = Gcs()
    (v,) = gcs.send(gcs.mav.param_request_read_encode(1, 1, b"MPC_LAND_SPEED", -1))
    assert v.param_id == "MPC_LAND_SPEED" and v.param_value == pytest.approx(0.7)
    (w,) = gcs.send(gcs.mav.param_request_read_encode(1, 1, b"", v.param_index))
    assert w.param_id == "MPC_LAND_SPEED"
    assert gcs.send(gcs.mav.param_request_read_encode(1, 1, b"NOT_A_PARAM", -1)) == []
    assert gcs.send(gcs.mav.param_request_read_encode(1, 1, b"", 10_000)) == []


def test_set_validates_type_and_range_and_answers() -> None:
    gcs = Gcs()
    store = gcs.endpoint.params
    (v,) = gcs.send(gcs.mav.param_set_encode(1, 1, b"COM_OF_LOSS_T", 0.5, MAV_PARAM_TYPE_REAL32))
    assert v.param_value == pytest.approx(0.5) and store["COM_OF_LOSS_T"] == 0.5
    (v,) = gcs.send(gcs.mav.param_set_encode(1, 1, b"COM_OBL_RC_ACT", encode_value("int32", 5),
                                             MAV_PARAM_TYPE_INT32))
    assert decode_value("int32", v.param_value) == 5 and store["COM_OBL_RC_ACT"] == 5
    # out of range: refused, answered with the unchanged value
    (v,) = gcs.send(gcs.mav.param_set_encode(1, 1, b"COM_OBL_RC_ACT", encode_value("int32", 9),
                                             MAV_PARAM_TYPE_INT32))
    assert decode_value("int32", v.param_value) == 5 and store["COM_OBL_RC_ACT"] == 5
    (v,) = gcs.send(gcs.mav.param_set_encode(1, 1, b"COM_OF_LOSS_T", math.nan, MAV_PARAM_TYPE_REAL32))
    assert store["COM_OF_LOSS_T"] == 0.5
    # wrong type or unknown name: no answer (as PX4)
    assert gcs.send(gcs.mav.param_set_encode(1, 1, b"COM_OBL_RC_ACT", 5.0, MAV_PARAM_TYPE_REAL32)) == []
    assert gcs.send(gcs.mav.param_set_encode(1, 1, b"NOT_A_PARAM", 1.0, MAV_PARAM_TYPE_REAL32)) == []
    assert gcs.endpoint.param_protocol.rejected == {"unknown": 1, "type": 1, "range": 2}
    # addressed to another system: ignored
    assert gcs.send(gcs.mav.param_request_list_encode(7, 1)) == []
