"""The PX4 parameters the emulator implements, and PX4's side of the MAVLink parameter protocol.

Each parameter is data: name, type (int32 | float), default, min, max, unit, description. Defaults
are PX4's, checked against PX4-Autopilot's parameter definitions (commander_params.yaml,
land_detector_params_mc.yaml, mc_rate_control_params.yaml, multicopter_*_params.yaml,
mc_att_control, navigator and battery parameters); where PX4 gives no bound the table has None.
``SIM_*`` parameters are the emulator's own (PX4 SITL has ``SIM_*`` too, for its simulators).

Protocol (PX4's mavlink_parameters.cpp): PARAM_REQUEST_LIST streams every parameter with its index
and the count; PARAM_REQUEST_READ answers by name, or by index when ``param_index >= 0``; PARAM_SET
answers with PARAM_VALUE. PX4 encodes int32 values bytewise in the float field (MAVLink's
MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE): the four bytes of the int32 are the float's bytes.
MAVSDK decodes PX4's values that way. A set to an unknown name or with the wrong MAV_PARAM_TYPE gets
no answer (as PX4); an out-of-range or non-finite value is refused and answered with the unchanged
value (the MAVLink parameter protocol's rejection), where PX4 itself would store it.
"""

from __future__ import annotations

import math
import struct
from collections.abc import Mapping
from dataclasses import dataclass

from companion.config.schema import ConfigError

MAV_PARAM_TYPE_INT32 = 6
MAV_PARAM_TYPE_REAL32 = 9


@dataclass(frozen=True, slots=True)
class ParamSpec:
    """One parameter: ``kind`` is "int32" or "float"; bounds are inclusive, None = unbounded."""

    name: str
    kind: str
    default: float
    min: float | None
    max: float | None
    unit: str
    description: str


def _i(name: str, default: int, lo: float | None, hi: float | None, unit: str, desc: str) -> ParamSpec:
    return ParamSpec(name, "int32", default, lo, hi, unit, desc)


def _f(name: str, default: float, lo: float | None, hi: float | None, unit: str, desc: str) -> ParamSpec:
    return ParamSpec(name, "float", default, lo, hi, unit, desc)


# fmt: off
PARAMS: tuple[ParamSpec, ...] = (
    # commander: arming, failsafes
    _f("COM_OF_LOSS_T", 1.0, 0.0, 60.0, "s", "Offboard connection loss timeout"),
    _i("COM_OBL_RC_ACT", 0, 0, 7, "", "Offboard loss failsafe mode: 0 Position, 1 Altitude, 2 Stabilized, "
       "3 Return, 4 Land, 5 Hold, 6 Terminate, 7 Disarm"),
    _f("COM_FAIL_ACT_T", 5.0, 0.0, 25.0, "s", "Delay (in Hold) between failsafe condition and reaction"),
    _f("COM_DISARM_LAND", 2.0, None, None, "s", "Time-out for auto disarm after landing (<= 0 disables)"),
    _f("COM_DISARM_PRFLT", 10.0, None, None, "s", "Time-out for auto disarm if not taking off (< 0 disables)"),
    _f("COM_SPOOLUP_TIME", 1.0, 0.0, 30.0, "s", "Enforced delay between arming and further navigation"),
    _i("COM_RCL_EXCEPT", 0, 0, 31, "", "Manual control loss exceptions (bit 0 Mission, 1 Auto modes, 2 Offboard, "
       "3 External, 4 Altitude Cruise)"),
    _f("COM_OBC_LOSS_T", 5.0, 0.0, 60.0, "s", "Onboard computer heartbeat loss timeout (warning only)"),
    _i("COM_LOW_BAT_ACT", 0, 0, 3, "", "Battery failsafe mode: 0 Warning, 2 Land, 3 Return at critical, land at "
       "emergency"),
    _i("COM_RC_IN_MODE", 3, 0, 8, "", "Manual control input source (the emulator has none)"),
    _i("NAV_RCL_ACT", 2, 1, 6, "", "Manual control loss failsafe mode: 1 Hold, 2 Return, 3 Land, 5 Terminate, "
       "6 Disarm"),
    _i("NAV_DLL_ACT", 0, 0, 6, "", "GCS connection loss failsafe mode (0 disabled)"),
    _f("NAV_MC_ALT_RAD", 0.8, 0.05, 200.0, "m", "Altitude acceptance radius for multicopters"),
    _f("RTL_RETURN_ALT", 60.0, 0.0, 150.0, "m", "Return mode return altitude above home"),
    _f("MIS_TAKEOFF_ALT", 2.5, 0.0, None, "m", "Default take-off altitude above home"),
    # multicopter position control
    _f("MPC_LAND_SPEED", 0.7, 0.6, None, "m/s", "Landing descend rate"),
    _f("MPC_LAND_CRWL", 0.3, 0.1, None, "m/s", "Land crawl descend rate below MPC_LAND_ALT3 with a distance sensor"),
    _f("MPC_LAND_ALT1", 10.0, 0.0, 122.0, "m", "Altitude for the 1st step of slow landing"),
    _f("MPC_LAND_ALT2", 5.0, 0.0, 122.0, "m", "Altitude for the 2nd step of slow landing"),
    _f("MPC_LAND_ALT3", 1.0, 0.0, 122.0, "m", "Altitude for the 3rd step of slow landing (crawl)"),
    _f("MPC_TKO_SPEED", 1.5, 1.0, 5.0, "m/s", "Takeoff climb rate"),
    _f("MPC_TKO_RAMP_T", 3.0, 0.0, 5.0, "s", "Smooth takeoff ramp time constant"),
    _f("MPC_Z_V_AUTO_DN", 1.5, 0.5, 4.0, "m/s", "Automatic descent velocity"),
    _f("MPC_XY_VEL_MAX", 12.0, 0.0, 20.0, "m/s", "Maximum horizontal velocity"),
    _f("MPC_Z_VEL_MAX_UP", 3.0, 0.5, 8.0, "m/s", "Maximum ascent velocity"),
    _f("MPC_Z_VEL_MAX_DN", 1.5, 0.5, 4.0, "m/s", "Maximum descent velocity"),
    _f("MPC_XY_P", 0.95, 0.0, 2.0, "", "Horizontal position error gain (m/s per m)"),
    _f("MPC_Z_P", 1.0, 0.1, 1.5, "", "Vertical position error gain (m/s per m)"),
    _f("MPC_XY_VEL_P_ACC", 1.8, 1.2, 5.0, "", "Horizontal velocity error gain (m/s^2 per m/s)"),
    _f("MPC_XY_VEL_I_ACC", 0.4, 0.0, 60.0, "", "Horizontal velocity integral gain (m/s^2 per m)"),
    _f("MPC_XY_VEL_D_ACC", 0.2, 0.1, 2.0, "", "Horizontal velocity derivative gain (m/s^2 per m/s^2)"),
    _f("MPC_Z_VEL_P_ACC", 4.0, 2.0, 15.0, "", "Vertical velocity error gain (m/s^2 per m/s)"),
    _f("MPC_Z_VEL_I_ACC", 2.0, 0.2, 3.0, "", "Vertical velocity integral gain (m/s^2 per m)"),
    _f("MPC_Z_VEL_D_ACC", 0.0, 0.0, 2.0, "", "Vertical velocity derivative gain (m/s^2 per m/s^2)"),
    _f("MPC_TILTMAX_AIR", 45.0, 20.0, 89.0, "deg", "Maximum tilt angle in air"),
    _f("MPC_THR_MIN", 0.12, 0.05, 0.5, "norm", "Minimum collective thrust in climb rate controlled modes"),
    _f("MPC_THR_MAX", 1.0, 0.0, 1.0, "norm", "Maximum collective thrust in climb rate controlled modes"),
    _f("MPC_THR_HOVER", 0.5, 0.1, 0.8, "norm", "Hover thrust"),
    _f("MPC_MANTHR_MIN", 0.08, 0.0, 1.0, "norm", "Minimum manual thrust"),
    # land detector
    _f("LNDMC_Z_VEL_MAX", 0.25, 0.0, None, "m/s", "Multicopter vertical velocity threshold"),
    _f("LNDMC_XY_VEL_MAX", 1.5, None, None, "m/s", "Multicopter max horizontal velocity (earth frame)"),
    _f("LNDMC_ROT_MAX", 20.0, None, None, "deg/s", "Multicopter max rotational speed (roll, pitch)"),
    _f("LNDMC_TRIG_TIME", 1.0, 0.1, 10.0, "s", "Multicopter land detection trigger time (each stage a third)"),
    _f("LNDMC_FFALL_THR", 2.0, 0.1, 10.0, "m/s^2", "Multicopter specific force threshold for free fall"),
    _f("LNDMC_FFALL_TTRI", 0.3, 0.02, 5.0, "s", "Multicopter free-fall trigger time"),
    # attitude control (mc_att_control)
    _f("MC_ROLL_P", 6.5, 0.0, 12.0, "", "Roll P gain (rad/s per rad)"),
    _f("MC_PITCH_P", 6.5, 0.0, 12.0, "", "Pitch P gain (rad/s per rad)"),
    _f("MC_YAW_P", 2.8, 0.0, 5.0, "", "Yaw P gain (rad/s per rad)"),
    _f("MC_YAW_WEIGHT", 0.4, 0.0, 1.0, "", "Yaw weight in the tilt-prioritised attitude control"),
    _f("MC_ROLLRATE_MAX", 220.0, 0.0, 1800.0, "deg/s", "Max roll rate"),
    _f("MC_PITCHRATE_MAX", 220.0, 0.0, 1800.0, "deg/s", "Max pitch rate"),
    _f("MC_YAWRATE_MAX", 200.0, 0.0, 1800.0, "deg/s", "Max yaw rate"),
    # rate control (mc_rate_control)
    _f("MC_ROLLRATE_P", 0.15, 0.01, 0.5, "", "Roll rate P gain"),
    _f("MC_ROLLRATE_I", 0.2, 0.0, None, "", "Roll rate I gain"),
    _f("MC_ROLLRATE_D", 0.003, 0.0, 0.01, "", "Roll rate D gain"),
    _f("MC_ROLLRATE_FF", 0.0, 0.0, None, "", "Roll rate feedforward"),
    _f("MC_ROLLRATE_K", 1.0, 0.01, 5.0, "", "Roll rate controller gain"),
    _f("MC_RR_INT_LIM", 0.3, 0.0, None, "", "Roll rate integrator limit"),
    _f("MC_PITCHRATE_P", 0.15, 0.01, 0.6, "", "Pitch rate P gain"),
    _f("MC_PITCHRATE_I", 0.2, 0.0, None, "", "Pitch rate I gain"),
    _f("MC_PITCHRATE_D", 0.003, 0.0, None, "", "Pitch rate D gain"),
    _f("MC_PITCHRATE_FF", 0.0, 0.0, None, "", "Pitch rate feedforward"),
    _f("MC_PITCHRATE_K", 1.0, 0.01, 5.0, "", "Pitch rate controller gain"),
    _f("MC_PR_INT_LIM", 0.3, 0.0, None, "", "Pitch rate integrator limit"),
    _f("MC_YAWRATE_P", 0.2, 0.0, 0.6, "", "Yaw rate P gain"),
    _f("MC_YAWRATE_I", 0.1, 0.0, None, "", "Yaw rate I gain"),
    _f("MC_YAWRATE_D", 0.0, 0.0, None, "", "Yaw rate D gain"),
    _f("MC_YAWRATE_FF", 0.0, 0.0, None, "", "Yaw rate feedforward"),
    _f("MC_YAWRATE_K", 1.0, 0.01, 5.0, "", "Yaw rate controller gain"),
    _f("MC_YR_INT_LIM", 0.3, 0.0, None, "", "Yaw rate integrator limit"),
    # battery
    _f("BAT_LOW_THR", 0.15, 0.12, 0.5, "norm", "Low battery threshold"),
    _f("BAT_CRIT_THR", 0.07, 0.05, 0.5, "norm", "Critical battery threshold"),
    _f("BAT_EMERGEN_THR", 0.05, 0.03, 0.5, "norm", "Emergency battery threshold"),
    # system
    _i("SYS_AUTOSTART", 10040, 0, 9999999, "", "Airframe the emulator boots as (10040 sihsim_quadx; PX4's "
       "stored default is 0, the airframe sets it)"),
    _i("SYS_HITL", 0, -1, 2, "", "Hardware-in-the-loop mode (0 off)"),
    _i("MAV_SYS_ID", 1, 1, 250, "", "MAVLink system ID"),
    _i("MAV_COMP_ID", 1, 1, 250, "", "MAVLink component ID"),
    _i("MAV_TYPE", 2, 0, 30, "", "MAVLink vehicle type (2 quadrotor)"),
    _i("CAL_GYRO0_ID", 1310988, None, None, "", "Gyro 0 device id (non-zero: calibrated)"),
    _i("CAL_ACC0_ID", 1310988, None, None, "", "Accelerometer 0 device id (non-zero: calibrated)"),
    _i("CAL_MAG0_ID", 197388, None, None, "", "Magnetometer 0 device id (non-zero: calibrated)"),
    # the emulator's own
    _f("SIM_WIND_N", 0.0, -30.0, 30.0, "m/s", "Emulator: extra mean wind towards north"),
    _f("SIM_WIND_E", 0.0, -30.0, 30.0, "m/s", "Emulator: extra mean wind towards east"),
    _i("SIM_OFFB_STRICT", 1, 0, 1, "", "Emulator: entering OFFBOARD also needs setpoints above 2 Hz for more than "
       "1 s (PX4 documentation's rule; 0 = PX4 source's rule, a setpoint within COM_OF_LOSS_T)"),
)
# fmt: on

_BY_NAME: dict[str, int] = {p.name: i for i, p in enumerate(PARAMS)}


def spec(name: str) -> ParamSpec:
    """The spec of ``name``; KeyError if the emulator does not implement it."""
    return PARAMS[_BY_NAME[name]]


def encode_value(kind: str, value: float) -> float:
    """The PARAM_VALUE/PARAM_SET float field for a value: int32 bytewise (PX4), float as is."""
    if kind == "int32":
        return struct.unpack("<f", struct.pack("<i", int(value)))[0]
    return float(value)


def decode_value(kind: str, field: float) -> float:
    """The value carried in a PARAM_SET float field (inverse of ``encode_value``)."""
    if kind == "int32":
        return float(struct.unpack("<i", struct.pack("<f", field))[0])
    return float(field)


def mav_type(kind: str) -> int:
    return MAV_PARAM_TYPE_INT32 if kind == "int32" else MAV_PARAM_TYPE_REAL32


class ParamStore:
    """Current values of every parameter, by name and by index (the table's order).

    ``overrides`` (config/sitl.yaml ``params:``) replace defaults; an unknown name, an int32 given a
    fraction, or a value out of range raises ConfigError naming ``params.NAME``. ``version`` counts
    changes so that users can re-read values when it moves.
    """

    def __init__(self, overrides: Mapping[str, float] | None = None, source: str = "config/sitl.yaml") -> None:
        self._values: list[float] = [float(p.default) for p in PARAMS]
        self.version = 0
        self._groups: dict[tuple[str, ...], tuple[int, tuple[float, ...]]] = {}  # see ``floats``
        for name, value in (overrides or {}).items():
            key = f"params.{name}"
            if name not in _BY_NAME:
                raise ConfigError(source, key, "unknown PX4 parameter; the emulator implements: "
                                  + ", ".join(p.name for p in PARAMS))
            problem = self._problem(spec(name), value)
            if problem:
                raise ConfigError(source, key, problem)
            self._values[_BY_NAME[name]] = float(value)

    @staticmethod
    def _problem(p: ParamSpec, value: float) -> str:
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(float(value)):
            return f"expected a finite number, got {value!r}"
        if p.kind == "int32" and float(value) != int(value):
            return f"{p.name} is an int32 parameter, got {value!r}"
        if (p.min is not None and value < p.min) or (p.max is not None and value > p.max):
            return f"{value!r} is out of range; allowed [{p.min}, {p.max}] {p.unit}".rstrip()
        return ""

    def __len__(self) -> int:
        return len(PARAMS)

    def __contains__(self, name: object) -> bool:
        return name in _BY_NAME

    def __getitem__(self, name: str) -> float:
        return self._values[_BY_NAME[name]]

    def floats(self, names: tuple[str, ...]) -> tuple[float, ...]:
        """The values of ``names``, kept until the next change (the per-step readers ask each time)."""
        group = self._groups.get(names)
        if group is None or group[0] != self.version:
            group = (self.version, tuple(self._values[_BY_NAME[n]] for n in names))
            self._groups[names] = group
        return group[1]

    def get_int(self, name: str) -> int:
        return int(self._values[_BY_NAME[name]])

    def index_of(self, name: str) -> int:
        return _BY_NAME[name]

    def at(self, index: int) -> tuple[ParamSpec, float]:
        return PARAMS[index], self._values[index]

    def set(self, name: str, value: float) -> str:
        """Set ``name``; returns "" on success or why the value was refused (value unchanged)."""
        p = spec(name)
        problem = self._problem(p, value)
        if problem:
            return problem
        idx = _BY_NAME[name]
        if self._values[idx] != float(value):
            self._values[idx] = float(value)
            self.version += 1
        return ""


def _param_id(raw: bytes | str) -> str:
    if isinstance(raw, bytes):
        raw = raw.decode("ascii", errors="replace")
    return raw.split("\x00", 1)[0]


class ParamProtocol:
    """PX4's answers to PARAM_REQUEST_LIST / PARAM_REQUEST_READ / PARAM_SET.

    ``handle(msg)`` takes a decoded pymavlink message and returns the PARAM_VALUE answers as
    (name, value-field, type, count, index) tuples for the endpoint to encode; ``rejected`` counts
    sets that were refused (unknown name, wrong type, out of range).
    """

    def __init__(self, store: ParamStore, system_id: int, component_id: int) -> None:
        self.store = store
        self.system_id = system_id
        self.component_id = component_id
        self.rejected: dict[str, int] = {"unknown": 0, "type": 0, "range": 0}
        self.last_problem = ""

    def _targets_us(self, msg: object) -> bool:
        ts = getattr(msg, "target_system", 0)
        tc = getattr(msg, "target_component", 0)
        return ts in (0, self.system_id) and tc in (0, self.component_id)

    def value(self, index: int) -> tuple[str, float, int, int, int]:
        p, v = self.store.at(index)
        return p.name, encode_value(p.kind, v), mav_type(p.kind), len(self.store), index

    def handle(self, msg: object) -> list[tuple[str, float, int, int, int]]:
        kind = msg.get_type()  # type: ignore[attr-defined]
        if not self._targets_us(msg):
            return []
        if kind == "PARAM_REQUEST_LIST":
            return [self.value(i) for i in range(len(self.store))]
        if kind == "PARAM_REQUEST_READ":
            index = int(msg.param_index)  # type: ignore[attr-defined]
            if index >= 0:
                return [self.value(index)] if index < len(self.store) else []
            name = _param_id(msg.param_id)  # type: ignore[attr-defined]
            if name not in self.store:
                self.rejected["unknown"] += 1
                self.last_problem = f"unknown parameter {name!r}"
                return []
            return [self.value(self.store.index_of(name))]
        if kind == "PARAM_SET":
            name = _param_id(msg.param_id)  # type: ignore[attr-defined]
            if name not in self.store:
                self.rejected["unknown"] += 1
                self.last_problem = f"unknown parameter {name!r}"
                return []
            p = spec(name)
            if int(msg.param_type) != mav_type(p.kind):  # type: ignore[attr-defined]
                self.rejected["type"] += 1
                self.last_problem = f"{name}: param type {msg.param_type} does not match {p.kind}"  # type: ignore[attr-defined]
                return []
            problem = self.store.set(name, decode_value(p.kind, float(msg.param_value)))  # type: ignore[attr-defined]
            if problem:
                self.rejected["range"] += 1
                self.last_problem = f"{name}: {problem}"
            return [self.value(self.store.index_of(name))]
        return []
