"""The PX4 emulator: a vehicle that a MAVLink client cannot tell from PX4 SITL, stepped in lockstep.

``Px4Emulator(cfg, scenario, rng)`` owns the world (dynamics, surface with the moving deck, wind,
battery, sensors) and PX4's side (parameters, commander, land detector, position and attitude
control, rate control, mixer, MAVLink endpoint). The caller advances time with ``step(dt_s)`` and
moves bytes with ``receive(data, t_s, link)`` / ``drain(link)``; nothing here reads a clock, and a
seed gives the same run every time (all randomness comes from ``rng``, split once per model).

One step at time t (state at t -> t + dt): sensors sample the truth (PX4's estimate every step; IMU,
rangefinder, VIO on their schedules; delivered VIO poses go out as ODOMETRY from component 197);
the commander (every ``COMMANDER_PERIOD_S``, and at once when a command waits, as PX4's loop)
handles the commands and setpoints received since its last cycle; the setpoint source is the
offboard setpoint in OFFBOARD (body rates + thrust, or attitude + thrust) and the internal position
control in Hold / Land / Takeoff / Return / the fallbacks, nothing when disarmed or terminated; rate
control -> mixer -> ``Multirotor.step``; battery; land detector (every ``LAND_DETECTOR_PERIOD_S``);
telemetry due at t + dt; a ground-truth sample every ``RECORD_PERIOD_S``.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from companion.geometry import euler_from_quat
from sitl.battery import Battery
from sitl.config import SitlConfig
from sitl.dynamics import Multirotor, Touchdown
from sitl.mixer import mix_floats
from sitl.platform import PlatformPath, PlatformTruth
from sitl.px4.commander import (
    UNSUPPORTED,
    Commander,
    CommanderInputs,
    CommanderOutput,
    NavState,
    VehicleCommand,
)
from sitl.px4.endpoint import AttitudeTarget, Px4Endpoint, Telemetry, VioMeasurement
from sitl.px4.land_detector import LandDetector, LandDetectorInputs
from sitl.px4.params import ParamStore
from sitl.px4.position_control import AutoInputs, AutoSetpoints, PositionControl, attitude_rates
from sitl.rate_control import RateControl, RateGains
from sitl.scenario import Scenario
from sitl.sensors import Imu, ImuReading, Px4Estimate, Rangefinder, RangeReading, VisualInertialOdometry
from sitl.surface import Surface
from sitl.truth import VehicleTruth, positional_constructor
from sitl.wind import Wind

log = logging.getLogger(__name__)
_make_telemetry = positional_constructor(Telemetry)  # Telemetry(*fields) without its frozen __init__

RECORD_PERIOD_S = 0.02  # ground truth at 50 Hz
# PX4's loop periods: the commander sleeps COMMANDER_MONITORING_INTERVAL (10 ms) between cycles
# unless a vehicle command is waiting (then it runs at once); the land detector runs on
# LAND_DETECTOR_UPDATE_INTERVAL (20 ms)
COMMANDER_PERIOD_S = 0.01
LAND_DETECTOR_PERIOD_S = 0.02
_NAN3 = np.full(3, np.nan)  # copied where a vector is unknown (np.full itself costs a few us)
ONBOARD_CONTROLLER = 18  # MAV_TYPE_ONBOARD_CONTROLLER
LINKS = ("api", "gcs")

# MAV_LANDED_STATE
LANDED_ON_GROUND, LANDED_IN_AIR, LANDED_TAKEOFF, LANDED_LANDING = 1, 2, 3, 4

_AUTO_MODE = {
    NavState.AUTO_LOITER: "hold",
    NavState.POSCTL: "hold",  # without RC the fallbacks hold position
    NavState.ALTCTL: "hold",
    NavState.STAB: "hold",
    NavState.AUTO_TAKEOFF: "takeoff",
    NavState.AUTO_LAND: "land",
    NavState.DESCEND: "land",
    NavState.AUTO_RTL: "rtl",
}


@dataclass(frozen=True, slots=True, eq=False)
class TruthSample:
    """One ground-truth record (world NED)."""

    t_s: float
    p_m: np.ndarray
    v_m_s: np.ndarray
    q_wxyz: np.ndarray
    platform_p_m: np.ndarray
    platform_v_m_s: np.ndarray
    nav_state: int
    armed: bool


_make_commander_inputs = positional_constructor(CommanderInputs)  # see sitl/truth.py
_make_land_inputs = positional_constructor(LandDetectorInputs)
_make_truth_sample = positional_constructor(TruthSample)  # every record (50 Hz): see sitl/truth.py


def battery_warning(remaining: float, params: ParamStore, previous: int) -> int:
    """PX4's battery warning level from the remaining fraction (latched: it never improves)."""
    emergency, critical, low = params.floats(("BAT_EMERGEN_THR", "BAT_CRIT_THR", "BAT_LOW_THR"))
    level = 0
    if remaining < emergency:
        level = 3
    elif remaining < critical:
        level = 2
    elif remaining < low:
        level = 1
    return max(level, previous)


class Px4Emulator:
    """PX4 SITL in a box (see the module docstring). Links are "api" (14540) and "gcs" (14550)."""

    def __init__(self, cfg: SitlConfig, scenario: Scenario, rng: np.random.Generator,
                 params_source: str = "config/sitl.yaml") -> None:
        self.cfg = cfg
        self.scenario = scenario
        self.params = ParamStore(cfg.params, params_source)
        self.params.set("MAV_SYS_ID", cfg.link.system_id)
        self.params.set("MAV_COMP_ID", cfg.link.component_id)
        (r_dyn, r_imu, r_est, r_vio, r_range, r_wind) = rng.spawn(6)
        noise = scenario.noise.scale
        self._platform = scenario.platform_path()
        self._surface = Surface(self._platform, scenario.platform.pad_size_m)
        # resting on its feet on whatever is below the start point (the ground, or the deck):
        # the centre of mass is gear_height_m above that surface
        x0, y0 = scenario.vehicle.start_xy_m
        below = self._surface.below(x0, y0, 0.0)
        start = np.array([x0, y0, below.z_m - cfg.vehicle.gear_height_m])
        self._dyn = Multirotor(cfg.vehicle, start, math.radians(scenario.vehicle.start_yaw_deg), r_dyn)
        if below.kind == "deck":  # carried by the deck from the start, not dropped onto it at rest
            self._dyn.reset(start, math.radians(scenario.vehicle.start_yaw_deg), v_m_s=below.v_m_s)
        self._imu = Imu(cfg.sensors, r_imu, noise)
        self._estimate = Px4Estimate(cfg.sensors, r_est, noise)
        self._vio = VisualInertialOdometry(cfg.sensors, r_vio, noise)
        self._range = Rangefinder(cfg.sensors, r_range, noise)
        self._wind = Wind(scenario.wind.mean_m_s, scenario.wind.direction_deg, scenario.wind.gust_m_s, r_wind)
        self._battery = Battery(cfg.battery)
        self.endpoint = Px4Endpoint(cfg.link, cfg.origin, self.params)
        self.commander = Commander(self.params)
        self.endpoint.signing.attach_store(cfg.signing.key_file)  # MAVLink signing (sitl/px4/signing.py)
        self.endpoint.is_armed = lambda: self.commander.armed  # SETUP_SIGNING is refused while armed
        self.land_detector = LandDetector(self.params)
        self._pos_ctl = PositionControl(self.params)
        self._auto = AutoSetpoints(self.params)
        self._rate_ctl = RateControl(self._rate_gains())
        self._param_wind_m_s = self._wind_from_params()
        self._param_wind_floats = self._param_wind_m_s.tolist()
        self._params_version = self.params.version
        self._t_s = 0.0
        self._home_m = start.copy()
        self._commands: list[VehicleCommand] = []
        self._setpoint_times: list[float] = []
        self._setpoint: AttitudeTarget | None = None
        self._setpoint_checked: AttitudeTarget | None = None  # the setpoint _setpoint_has_attitude is of
        self._setpoint_has_attitude = False
        self._imu_last: ImuReading | None = None
        self._range_last: RangeReading | None = None
        self._battery_warning = 0
        self._std_src: tuple[Any, Any] = (None, None)  # the variance arrays ``_std`` is of
        self._std = (math.nan, math.nan)
        self._thrust = 0.0
        self._descent = False
        self._climb_controlled = False
        self._flying = False  # PX4's takeoff state "flight" (mc_pos_control Takeoff)
        self._last_position_control_s = -math.inf  # PX4's hover thrust estimate lives 1 s after
        self._next_record_s = 0.0
        self._next_commander_s = 0.0
        self._next_land_detector_s = 0.0
        self._obc_lost = False
        self.unsupported_commands: dict[int, int] = {}  # MAV_CMD id -> times answered UNSUPPORTED
        self.recorder: list[TruthSample] = []
        # fault injection (sitl/faults.py FaultInjector): None in a run without faults
        self.faults: Any = None
        self.output: CommanderOutput = self.commander.update(0.0, CommanderInputs())
        self._est = self._estimate.sample(self._dyn.truth, 0.0)

    def _wind_from_params(self) -> np.ndarray:
        """The steady wind of SIM_WIND_N / SIM_WIND_E (world NED, m/s)."""
        return np.array([self.params["SIM_WIND_N"], self.params["SIM_WIND_E"], 0.0])

    def _rate_gains(self) -> RateGains:
        names = ("ROLLRATE", "PITCHRATE", "YAWRATE")
        values = {f"MC_{n}_{k}": self.params[f"MC_{n}_{k}"] for n in names for k in ("P", "I", "D", "FF", "K")}
        values.update({f"MC_{s}_INT_LIM": self.params[f"MC_{s}_INT_LIM"] for s in ("RR", "PR", "YR")})
        return RateGains.from_params(values)

    # ---------------------------------------------------------------------------- properties
    @property
    def t_s(self) -> float:
        return self._t_s

    @property
    def truth(self) -> VehicleTruth:
        return self._dyn.truth

    @property
    def platform_truth(self) -> PlatformTruth:
        return self._platform.state(self._t_s)

    @property
    def platform_path(self) -> PlatformPath:
        """The platform's path (a fault may have replaced the scenario's)."""
        return self._platform

    def set_platform_path(self, path: PlatformPath) -> None:
        """Replace the platform's path from now on (fault injection: braking, a hard turn); the new
        path must agree with the old one up to now so that the deck does not jump."""
        self._platform = path
        self._surface.platform = path

    @property
    def imu(self) -> Imu:
        return self._imu

    @property
    def surface(self) -> Surface:
        return self._surface

    @property
    def touchdowns(self) -> list[Touchdown]:
        return list(self._dyn.touchdowns)

    @property
    def home_m(self) -> np.ndarray:
        return self._home_m.copy()

    # ------------------------------------------------------------------------------- links
    def receive(self, data: bytes, t_s: float, link: str = "api") -> None:
        """Bytes from a peer on ``link`` ("api" | "gcs"), heard at ``t_s`` (handled next step)."""
        if link not in LINKS:
            raise ValueError(f"link must be one of {LINKS}, not {link!r}")
        got = self.endpoint.receive(data, t_s, link)
        self._commands.extend(got.commands)
        for sp in got.setpoints:
            self._setpoint = sp
            self._setpoint_times.append(t_s)

    def drain(self, link: str = "api") -> list[bytes]:
        """The MAVLink packets queued for ``link`` since the last drain, in order."""
        return self.endpoint.drain(link)

    # -------------------------------------------------------------------------------- step
    def step(self, dt_s: float) -> None:
        """Advance the world and the autopilot by ``dt_s`` seconds."""
        if not dt_s > 0.0:
            raise ValueError(f"dt_s must be positive, not {dt_s}")
        t = self._t_s
        truth = self._dyn.truth
        est = self._estimate.sample(truth, t)
        self._est = est
        imu = self._imu.poll(truth, t)
        if imu is not None:
            self._imu_last = imu
        rng_reading = self._range.poll(truth, t, self._surface)
        if rng_reading is not None and self.faults is not None:
            rng_reading = self.faults.range_reading(rng_reading, t)
        if rng_reading is not None:
            self._range_last = rng_reading
        for vio in self._vio.poll(truth, t):
            if self.faults is not None:
                vio = self.faults.vio_reading(vio, t)
                if vio is None:
                    continue
            self.endpoint.send_vio(VioMeasurement(
                vio.t_s, vio.p_m, vio.q_wxyz, _NAN3.copy(), _NAN3.copy(),
                math.sqrt(float(vio.pos_var_m2[0])), math.sqrt(float(vio.att_var_rad2[0])),
            ))

        if self._commands or t + 1e-9 >= self._next_commander_s:
            out = self._commander_step(t)
            self._next_commander_s = t + COMMANDER_PERIOD_S
        else:
            out = self.output
        rates_sp, thrust = self._setpoint_source(t, dt_s, out)
        if self.params.version != self._params_version:  # a PARAM_SET since the last step
            self._rate_ctl.set_gains(self._rate_gains())
            self._param_wind_m_s = self._wind_from_params()
            self._param_wind_floats = self._param_wind_m_s.tolist()
            self._params_version = self.params.version
        flags = self.land_detector.flags
        # rate control, mixer, wind and motors in plain floats (the same values as their numpy
        # forms: this runs every physics step, where numpy's cost per 3-vector would dominate)
        motors: Any
        if out.armed and not out.terminated:
            rs = rates_sp.tolist() if type(rates_sp) is np.ndarray else [float(x) for x in rates_sp]
            torque = self._rate_ctl.update_floats(rs, est.rates_rad_s.tolist(), self._dyn.angular_accel_floats(),
                                                  dt_s, flags.landed or flags.maybe_landed)
            motors, _, sat_pos, sat_neg = mix_floats(float(thrust), torque[0], torque[1], torque[2])
            self._rate_ctl.set_saturation(sat_pos, sat_neg)
            if self.faults is not None:
                motors = self.faults.motors(np.array(motors), t)
        else:
            self._rate_ctl.reset()
            motors = (0.0, 0.0, 0.0, 0.0)
            thrust = 0.0
        self._thrust = thrust
        w0, w1, w2 = self._wind.at_floats(t)
        p0, p1, p2 = self._param_wind_floats
        wind: Any = [w0 + p0, w1 + p1, w2 + p2]
        if self.faults is not None:
            wind = np.array(wind) + self.faults.wind(t)
        self._dyn.step(dt_s, motors, wind, self._surface, t)
        if type(motors) is tuple:  # mix_floats' floats (or the idle zeros)
            m0, m1, m2, m3 = motors
        else:
            m0, m1, m2, m3 = motors.tolist() if type(motors) is np.ndarray else [float(m) for m in motors]
        self._battery.step(dt_s, (((m0 + m1) + m2) + m3) / 4.0)  # np.mean's sum order, bit for bit
        self._t_s = t + dt_s
        if self._t_s + 1e-9 >= self._next_land_detector_s:
            self.land_detector.update(self._t_s, _make_land_inputs(
                out.armed and not out.terminated,
                est.v_m_s,
                est.rates_rad_s,
                self._dyn.truth.specific_force_m_s2,
                thrust,
                self._climb_controlled,
                self._descent,
                self._t_s - self._last_position_control_s < 1.0,
            ))
            self._next_land_detector_s = self._t_s + LAND_DETECTOR_PERIOD_S
        self._check_onboard_computer()
        if self.endpoint.due(self._t_s):
            self.endpoint.emit(self._telemetry())
        if self._t_s + 1e-9 >= self._next_record_s:
            self._record()

    def _commander_step(self, t: float) -> CommanderOutput:
        remaining = self._battery.remaining_frac
        self._battery_warning = battery_warning(remaining, self.params, self._battery_warning)
        was_armed = self.output.armed
        out = self.commander.update(t, _make_commander_inputs(
            self.land_detector.flags,
            tuple(self._commands),
            tuple(self._setpoint_times),
            self._battery_warning,
            float(self._home_m[2] - self._est.p_m[2]),
            self.cfg.origin.alt_m - float(self._home_m[2]),
        ))
        self._commands = []
        self._setpoint_times = []
        for reply in out.replies:
            self.endpoint.ack(reply.link, reply.command, reply.result, reply.source_system, reply.source_component)
            if reply.result == UNSUPPORTED:
                self.unsupported_commands[reply.command] = self.unsupported_commands.get(reply.command, 0) + 1
        for severity, text in out.texts:
            self.endpoint.statustext(severity, text)
        if out.armed and not was_armed:
            self._home_m = self._est.p_m.copy()  # PX4 sets home when it arms on the ground
        # PX4's takeoff state: flight once a takeoff (or offboard control) starts, back on the ground
        # when the land detector says landed; armed on the ground in Hold it idles (ready for takeoff)
        if not out.armed or self.land_detector.flags.landed:
            self._flying = False
        if out.armed and out.nav_state in (NavState.AUTO_TAKEOFF, NavState.OFFBOARD):
            self._flying = True
        self.output = out
        return out

    def _setpoint_source(self, t: float, dt_s: float, out: CommanderOutput) -> tuple[np.ndarray, float]:
        e = self._est
        self._climb_controlled = False
        self._descent = False
        if not out.armed or out.terminated:
            self._pos_ctl.reset()
            return np.zeros(3), 0.0
        if out.nav_state == NavState.OFFBOARD and self._setpoint is not None:
            self._pos_ctl.reset()
            sp = self._setpoint
            if sp is not self._setpoint_checked:  # a setpoint is used for several steps: test it once
                self._setpoint_checked = sp
                self._setpoint_has_attitude = all(math.isfinite(c) for c in sp.q_wxyz.tolist())
            if self._setpoint_has_attitude:
                rates = attitude_rates(e.q_wxyz, sp.q_wxyz, self.params, float(sp.rates_rad_s[2]))
                return rates, sp.thrust
            return sp.rates_rad_s, sp.thrust  # only read (the step takes its floats)
        mode = _AUTO_MODE.get(out.nav_state)
        if mode is None:  # no controller for this state: motors idle
            return np.zeros(3), 0.0
        flags = self.land_detector.flags
        rng_m = self._range_last.distance_m if self._range_last is not None else math.nan
        auto = self._auto.setpoint(AutoInputs(
            t_s=t, mode=mode, mode_entered_t_s=out.mode_entered_t_s, p_m=e.p_m, v_m_s=e.v_m_s,
            yaw_rad=euler_from_quat(e.q_wxyz)[2], home_m=self._home_m, takeoff_height_m=out.takeoff_height_m,
            distance_bottom_m=rng_m, ground_contact=flags.ground_contact, maybe_landed=flags.maybe_landed,
            landed=flags.landed, flying=self._flying,
        ))
        cmd = self._pos_ctl.update(dt_s, e.p_m, e.v_m_s, e.q_wxyz, auto)
        self._climb_controlled = True
        if not auto.idle:
            self._last_position_control_s = t
        self._descent = bool(cmd.v_sp_m_s[2] > 0.9 * float(self.params["MPC_LAND_CRWL"])) or auto.idle
        return cmd.rates_rad_s, cmd.thrust

    def _check_onboard_computer(self) -> None:
        """COM_OBC_LOSS_T: an onboard computer's heartbeat loss is only reported, as in PX4."""
        last = self.endpoint.last_heartbeat_s("api", ONBOARD_CONTROLLER)
        if last is None:
            return
        lost = self._t_s - last > self.params.floats(("COM_OBC_LOSS_T",))[0]
        if lost and not self._obc_lost:
            self.endpoint.statustext(2, "Connection to mission computer lost")
        elif self._obc_lost and not lost:
            self.endpoint.statustext(6, "Mission computer regained")
        self._obc_lost = lost

    # --------------------------------------------------------------------------- telemetry
    def _landed_state(self) -> int:
        if self.land_detector.flags.landed:
            return LANDED_ON_GROUND
        nav = self.output.nav_state
        if nav == NavState.AUTO_TAKEOFF:
            return LANDED_TAKEOFF
        if nav in (NavState.AUTO_LAND, NavState.DESCEND):
            return LANDED_LANDING
        return LANDED_IN_AIR

    def _telemetry(self) -> Telemetry:
        e = self._est
        if self._imu_last is not None:
            accel, gyro = self._imu_last.accel_m_s2, self._imu_last.gyro_rad_s
        else:
            truth = self._dyn.truth
            accel, gyro = truth.specific_force_m_s2, truth.rates_rad_s
        rng = self._range_last
        out = self.output
        bat = self._battery
        sensors = self.cfg.sensors
        return _make_telemetry(
            self._t_s,
            out.armed,
            out.nav_state,
            out.custom_mode,
            out.system_status,
            self._landed_state(),
            e.p_m,
            e.v_m_s,
            e.q_wxyz,
            e.rates_rad_s,
            accel,
            gyro,
            rng.distance_m if rng is not None else math.nan,
            sensors.range_min_m,
            sensors.range_max_m,
            bat.voltage_v,
            bat.current_a,
            bat.remaining_frac,
            bat.used_mah,
            self._battery_warning,
            self._home_m,
            self.cfg.battery.cells,
            *self._std_of(e),
        )

    def _std_of(self, e: Any) -> tuple[float, float]:
        """(position, velocity) 1-sigma of the estimate's variances, kept while they are the same
        arrays (the estimate's are constant: every step would take the same square roots)."""
        if e.pos_var_m2 is not self._std_src[0] or e.vel_var_m2_s2 is not self._std_src[1]:
            self._std_src = (e.pos_var_m2, e.vel_var_m2_s2)
            self._std = (math.sqrt(float(e.pos_var_m2[0])), math.sqrt(float(e.vel_var_m2_s2[0])))
        return self._std

    def _record(self) -> None:
        truth = self._dyn.truth
        plat = self._platform.state(self._t_s)
        self.recorder.append(_make_truth_sample(
            self._t_s, truth.p_m.copy(), truth.v_m_s.copy(), truth.q_wxyz.copy(), plat.p_m.copy(),
            plat.v_m_s.copy(), int(self.output.nav_state), self.output.armed,
        ))
        self._next_record_s += RECORD_PERIOD_S
        if self._next_record_s < self._t_s:
            self._next_record_s = self._t_s + RECORD_PERIOD_S
