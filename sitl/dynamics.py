"""The emulated quadrotor: JSBSim integrates the rigid body, this module applies the rotors and contact.

Frames: world NED (z down), body FRD; quaternions (w, x, y, z) body -> world (companion/geometry.py).

What each step applies (all from ``VehicleModelConfig``):
- Motors: a first-order lag of time constant ``motor_time_constant_s`` on each 0..1 command; thrust is
  linear in the lagged command (PX4's THR_MDL_FAC = 0), ``thrust_to_weight * m * g / 4`` per rotor at
  1, so the hover command is ``1 / thrust_to_weight``. The force applied over a step is the exact
  mean of the lagged thrust over that step.
- Rotor positions and spins as PX4's quad_x (sitl/models/quad.py); the rotor drag torque about body
  z is ``yaw_moment_coeff_m * thrust``, positive (nose right) for the CCW rotors 1 and 2.
- Linear drag on the air-relative velocity (JSBSim's aerodynamics with the wind set in its
  atmosphere) and the rotors' angular damping ``-angular_drag_nm_s_rad * rate`` per body axis.
- Contact: four landing feet, each a critically damped spring to the surface below it (ground or
  deck, ``sitl.surface.Surface``) and a stiction spring with Coulomb limit to an anchor that moves
  with that surface, so the vehicle rests on the ground and rides a moving, turning deck. JSBSim's
  own ground cannot move, so the contact is computed here and applied as external reactions.

A touchdown is recorded at the first contact after at least ``AIRBORNE_MIN_S`` without contact, so a
bounce does not make a second landing.
"""

from __future__ import annotations

import contextlib
import math
import os
import sys
import tempfile
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import jsbsim
import numpy as np

from companion.geometry import GRAVITY_M_S2
from sitl.config import VehicleModelConfig
from sitl.models.quad import (
    AIRCRAFT_NAME,
    M_TO_FT,
    N_TO_LBF,
    NM_TO_LBFFT,
    PLANET_RADIUS_M,
    ROTOR_CCW,
    aircraft_xml,
)
from sitl.surface import DECK, GROUND, Surface
from sitl.truth import VehicleTruth, make_vehicle_truth

AIRBORNE_MIN_S = 0.3  # time without contact before the next contact counts as a new landing
START_GAP_M = 0.02  # placed this close above a surface, the vehicle starts resting on it (no landing)
MAX_PENETRATION_M = 0.1  # deeper than this a foot is inside the deck's side, not on a surface
LBF_TO_N = 1.0 / N_TO_LBF


@dataclass(frozen=True, slots=True)
class Touchdown:
    """The first contact of one landing."""

    t_s: float
    offset_m: float  # horizontal distance, vehicle centre to pad centre (NaN without a platform)
    rel_speed_m_s: float  # vertical speed relative to the surface touched, positive descending
    tilt_deg: float  # angle between body z and world z
    on_pad: bool  # touched the deck with the centre over the pad square
    kind: str = DECK  # "deck" | "ground": which surface the first foot touched


@contextlib.contextmanager
def _quiet_fds() -> Iterator[None]:
    """Silence C++ output (JSBSim's banner and load messages go straight to fds 1 and 2)."""
    sys.stdout.flush()
    sys.stderr.flush()
    saved = [os.dup(1), os.dup(2)]
    devnull = os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(devnull, 1)
        os.dup2(devnull, 2)
        yield
    finally:
        os.dup2(saved[0], 1)
        os.dup2(saved[1], 2)
        for fd in (*saved, devnull):
            os.close(fd)


def _load_fdm(cfg: VehicleModelConfig) -> tuple[jsbsim.FGFDMExec, tempfile.TemporaryDirectory[str]]:
    tmp = tempfile.TemporaryDirectory(prefix="deckland-jsbsim-")
    aircraft_dir = Path(tmp.name) / "aircraft" / AIRCRAFT_NAME
    aircraft_dir.mkdir(parents=True)
    (aircraft_dir / f"{AIRCRAFT_NAME}.xml").write_text(aircraft_xml(cfg))
    with _quiet_fds():
        fdm = jsbsim.FGFDMExec(tmp.name, None)
        fdm.set_debug_level(0)
        if not fdm.load_model(AIRCRAFT_NAME):
            raise RuntimeError("JSBSim could not load the generated quadrotor model")
        fdm["simulation/gravity-model"] = 0  # spherical: exactly g at sea level
        # The forces are held over each step (zero-order hold), so Euler on the velocity is exact and
        # Adams-Bashforth 2 on the position nearly so; the multi-step defaults would also extrapolate
        # the force history through every motor command change and every contact transition.
        fdm["simulation/integrator/rate/translational"] = 1
        fdm["simulation/integrator/position/translational"] = 3
        fdm["simulation/integrator/rate/rotational"] = 1
    return fdm, tmp


def _rotation_of(phi: float, theta: float, psi: float) -> tuple[float, ...]:
    """Row-major body -> world rotation of ZYX Euler angles (rad)."""
    cf, sf = math.cos(phi), math.sin(phi)
    ct, st = math.cos(theta), math.sin(theta)
    cp, sp = math.cos(psi), math.sin(psi)
    return (
        ct * cp, sf * st * cp - cf * sp, cf * st * cp + sf * sp,
        ct * sp, sf * st * sp + cf * cp, cf * st * sp - sf * cp,
        -st, sf * ct, cf * ct,
    )  # fmt: skip


class Multirotor:
    """The quadrotor's dynamics (see the module docstring)."""

    _STATE = (
        "position/lat-gc-rad",
        "position/long-gc-rad",
        "position/h-sl-meters",
        "velocities/v-north-fps",
        "velocities/v-east-fps",
        "velocities/v-down-fps",
        "attitude/phi-rad",
        "attitude/theta-rad",
        "attitude/psi-rad",
        "velocities/p-rad_sec",
        "velocities/q-rad_sec",
        "velocities/r-rad_sec",
        "forces/fbx-total-lbs",
        "forces/fby-total-lbs",
        "forces/fbz-total-lbs",
        "accelerations/pdot-rad_sec2",
        "accelerations/qdot-rad_sec2",
        "accelerations/rdot-rad_sec2",
        "accelerations/gravity-ft_sec2",
    )

    def __init__(
        self, cfg: VehicleModelConfig, start_p_m: np.ndarray, start_yaw_rad: float, rng: np.random.Generator
    ) -> None:
        self.cfg = cfg
        self._mass_kg = cfg.mass_kg
        spread = rng.standard_normal(4) * cfg.motor_thrust_spread  # drawn always: same stream either way
        per_rotor_n = cfg.thrust_to_weight * cfg.mass_kg * GRAVITY_M_S2 / 4.0
        self.max_thrust_n = tuple(per_rotor_n * max(0.5, 1.0 + float(s)) for s in spread)
        s, h = cfg.gear_half_span_m, cfg.gear_height_m
        self._feet = ((s, s, h), (-s, -s, h), (s, -s, h), (-s, s, h))
        self._reach_m = h + s * math.sqrt(2.0) + 0.05
        # contact: per foot, a critically damped vertical spring (whole vehicle: natural frequency
        # omega_n, static compression g / omega_n^2, 2.7 mm at 400 Hz) and a softer stiction spring;
        # omega_n * dt stays at 0.15 so the explicit step is stable at any physics rate
        omega_n = min(60.0, 0.15 * cfg.physics_rate_hz)
        omega_t = 0.5 * omega_n
        m = cfg.mass_kg
        self._k_n, self._c_n = m * omega_n**2 / 4.0, 2.0 * m * omega_n / 4.0
        self._k_t, self._c_t = m * omega_t**2 / 4.0, 2.0 * m * omega_t / 4.0
        self._mu = cfg.contact_friction

        self._fdm, self._tmp = _load_fdm(cfg)
        pm = self._fdm.get_property_manager()

        def node(name: str) -> jsbsim.FGPropertyNode:
            # nodes are looked up once: a property access by name costs more than the whole step
            found = pm.get_node(name)
            if found is None:
                raise RuntimeError(f"JSBSim model has no property {name}")
            return found

        self._get = [node(n).get_double_value for n in self._STATE]
        self._set_rotor = [node(f"external_reactions/rotor{i}/magnitude").set_double_value for i in range(1, 5)]
        self._set_yaw = node("external_reactions/rotor_drag/n").set_double_value
        node("external_reactions/rotor_drag/magnitude-lbsft").set_double_value(1.0)
        self._set_wind = [node(f"atmosphere/wind-{d}-fps").set_double_value for d in ("north", "east", "down")]
        self._set_contact_f = [node(f"external_reactions/contact/{a}").set_double_value for a in "xyz"]
        node("external_reactions/contact/magnitude").set_double_value(1.0)
        self._set_contact_m = [node(f"external_reactions/contact_moment/{a}").set_double_value for a in "lmn"]
        node("external_reactions/contact_moment/magnitude-lbsft").set_double_value(1.0)
        self._dt_s = 1.0 / cfg.physics_rate_hz
        self._fdm.set_dt(self._dt_s)
        self._lag_dt_s = math.nan
        self._lag = (0.0, 0.0)
        self.touchdowns: list[Touchdown] = []
        self.reset(np.asarray(start_p_m, dtype=float), start_yaw_rad)

    # ------------------------------------------------------------------ state setting

    def reset(
        self,
        p_m: np.ndarray,
        yaw_rad: float = 0.0,
        *,
        roll_rad: float = 0.0,
        pitch_rad: float = 0.0,
        v_m_s: np.ndarray | None = None,
        rates_rad_s: np.ndarray | None = None,
        motors: np.ndarray | None = None,
        t_s: float = 0.0,
    ) -> None:
        """Teleport: put the centre of mass at ``p_m`` (NED) with this attitude, velocity and rates.

        ``motors`` sets the lagged motor state (default all stopped). Recorded touchdowns are kept.
        """
        fdm = self._fdm
        x, y, z = (float(c) for c in p_m)
        lat = x / PLANET_RADIUS_M
        fdm["ic/lat-gc-rad"] = lat
        fdm["ic/long-gc-rad"] = y / (PLANET_RADIUS_M * math.cos(lat))
        fdm["ic/h-sl-ft"] = -z * M_TO_FT
        fdm["ic/phi-rad"] = roll_rad
        fdm["ic/theta-rad"] = pitch_rad
        fdm["ic/psi-true-rad"] = yaw_rad
        v = np.zeros(3) if v_m_s is None else np.asarray(v_m_s, dtype=float)
        for name, val in zip(("ic/vn-fps", "ic/ve-fps", "ic/vd-fps"), v, strict=True):
            fdm[name] = float(val) * M_TO_FT
        w = np.zeros(3) if rates_rad_s is None else np.asarray(rates_rad_s, dtype=float)
        for name, val in zip(("ic/p-rad_sec", "ic/q-rad_sec", "ic/r-rad_sec"), w, strict=True):
            fdm[name] = float(val)
        for setter in (*self._set_rotor, self._set_yaw, *self._set_contact_f, *self._set_contact_m):
            setter(0.0)
        with _quiet_fds():
            fdm.run_ic()
        self._motors = [0.0] * 4 if motors is None else [min(1.0, max(0.0, float(c))) for c in motors]
        self._anchors: list[tuple[str, float, float] | None] = [None] * 4
        self._contact_set = False
        self._in_contact = False
        self._airborne_s = 0.0
        self._fresh = True
        self._t_s = float(t_s)
        self._truth: VehicleTruth | None = None

    # ------------------------------------------------------------------ stepping

    def step(
        self, dt_s: float, motors: np.ndarray, wind_m_s: np.ndarray, surface: Surface, t_s: float
    ) -> None:
        """Advance from ``t_s`` (the state's time) by ``dt_s``.

        ``motors``: the four commands 0..1 in PX4 order (NaN counts as 0); ``wind_m_s``: the air's
        velocity, world NED; ``surface``: what the feet can touch. Afterwards ``truth.t_s`` is
        ``t_s + dt_s``.
        """
        if not dt_s > 0.0:
            raise ValueError(f"dt_s must be positive, not {dt_s}")
        if dt_s != self._dt_s:
            self._dt_s = dt_s
            self._fdm.set_dt(dt_s)
        decay, mean_gain = self._lag if self._lag_dt_s == dt_s else self._motor_lag(dt_s)
        yaw_nm = 0.0
        k_yaw = self.cfg.yaw_moment_coeff_m
        # plain floats (one tolist instead of an element access per motor): this runs every step
        commands = motors.tolist() if type(motors) is np.ndarray else [float(m) for m in motors]
        lagged = self._motors
        for i, setter in enumerate(self._set_rotor):
            c = float(commands[i])
            c = c if c > 0.0 else 0.0  # also maps NaN to 0
            c = c if c < 1.0 else 1.0
            m0 = lagged[i]
            thrust_n = (c + (m0 - c) * mean_gain) * self.max_thrust_n[i]
            lagged[i] = c + (m0 - c) * decay
            setter(thrust_n * N_TO_LBF)
            yaw_nm += ROTOR_CCW[i] * k_yaw * thrust_n
        self._set_yaw(yaw_nm * NM_TO_LBFFT)
        w0, w1, w2 = wind_m_s.tolist() if type(wind_m_s) is np.ndarray else wind_m_s
        set_wind = self._set_wind
        set_wind[0](float(w0) * M_TO_FT)
        set_wind[1](float(w1) * M_TO_FT)
        set_wind[2](float(w2) * M_TO_FT)

        z_m = -self._get[2]()
        if surface.top_z_m - z_m < self._reach_m:
            n_contact, kind = self._apply_contact(surface, t_s)
        else:
            if self._contact_set:
                for setter in (*self._set_contact_f, *self._set_contact_m):
                    setter(0.0)
                self._contact_set = False
                self._anchors = [None] * 4
            n_contact, kind = 0, ""
        if self._fresh:  # first step after a reset: resting there is no landing, any later contact is
            self._fresh = False
            x_m, y_m, _ = self._position()
            gap_m = surface.below_fast(x_m, y_m, t_s)[0] - z_m - self.cfg.gear_height_m
            self._airborne_s = 0.0 if n_contact or gap_m < START_GAP_M else math.inf
        elif n_contact and not self._in_contact and self._airborne_s >= AIRBORNE_MIN_S:
            self._record_touchdown(surface, t_s, kind)
        self._in_contact = n_contact > 0
        self._airborne_s = 0.0 if self._in_contact else self._airborne_s + dt_s

        # JSBSim integrates first and then evaluates the forces of the new state, so a plain run()
        # would apply these inputs one step late (and the contact force to a state it was not
        # computed from). A run with the integration suspended re-evaluates the derivatives with the
        # inputs just set; the second run integrates them.
        fdm = self._fdm
        fdm.suspend_integration()
        fdm.run()
        fdm.resume_integration()
        fdm.run()
        self._t_s = t_s + dt_s
        self._truth = None

    def _motor_lag(self, dt_s: float) -> tuple[float, float]:
        """(decay, mean gain) of the motors' first-order lag over ``dt_s``, kept for the last dt."""
        if self._lag_dt_s != dt_s:
            tau = self.cfg.motor_time_constant_s
            if tau > 0.0:
                decay = math.exp(-dt_s / tau)
                mean_gain = tau / dt_s * (1.0 - decay)  # mean over the step of the exact lag response
            else:
                decay, mean_gain = 0.0, 0.0
            self._lag = (decay, mean_gain)
            self._lag_dt_s = dt_s
        return self._lag

    def _rotation(self) -> tuple[float, ...]:
        g = self._get
        return _rotation_of(g[6](), g[7](), g[8]())

    def _position(self) -> tuple[float, float, float]:
        lat, lon, h = self._get[0](), self._get[1](), self._get[2]()
        return lat * PLANET_RADIUS_M, lon * PLANET_RADIUS_M * math.cos(lat), -h

    def _apply_contact(self, surface: Surface, t_s: float) -> tuple[int, str]:
        """Foot forces from the state at ``t_s``; returns (feet in contact, kind of the first one)."""
        g = self._get
        px, py, pz = self._position()
        vx, vy, vz = g[3]() / M_TO_FT, g[4]() / M_TO_FT, g[5]() / M_TO_FT
        wp, wq, wr = g[9](), g[10](), g[11]()
        r11, r12, r13, r21, r22, r23, r31, r32, r33 = self._rotation()
        fx_sum = fy_sum = fz_sum = 0.0
        ml = mm = mn = 0.0
        n_contact, first_kind = 0, ""
        feet_w = [
            (
                px + r11 * bx + r12 * by + r13 * bz,
                py + r21 * bx + r22 * by + r23 * bz,
                pz + r31 * bx + r32 * by + r33 * bz,
            )
            for bx, by, bz in self._feet
        ]
        below = surface.below_many([(f[0], f[1]) for f in feet_w], t_s)
        deck = surface.deck(t_s)
        k_n, c_n, k_t, c_t, mu = self._k_n, self._c_n, self._k_t, self._c_t, self._mu
        anchors = self._anchors
        for i, (bx, by, bz) in enumerate(self._feet):
            fx_w, fy_w, fz_w = feet_w[i]
            zs, svx, svy, kind, fu, fv = below[i]
            pen = fz_w - zs
            if pen <= 0.0 or pen > MAX_PENETRATION_M:
                anchors[i] = None
                continue
            # foot velocity: v + R (omega x r)
            ox, oy, oz = wq * bz - wr * by, wr * bx - wp * bz, wp * by - wq * bx
            fvx = vx + r11 * ox + r12 * oy + r13 * oz
            fvy = vy + r21 * ox + r22 * oy + r23 * oz
            fvz = vz + r31 * ox + r32 * oy + r33 * oz
            normal = k_n * pen + c_n * fvz  # the surfaces do not move vertically
            if normal <= 0.0:  # separating faster than the spring pushes: no pull towards the surface
                anchors[i] = None
                continue
            anchor = anchors[i]
            if anchor is None or anchor[0] != kind:
                anchor = (kind, fu, fv)  # deck coordinates on the deck, world on the ground
            if kind == DECK and deck is not None:
                ax = deck.x_m + deck.cos_h * anchor[1] - deck.sin_h * anchor[2]
                ay = deck.y_m + deck.sin_h * anchor[1] + deck.cos_h * anchor[2]
            else:
                ax, ay = anchor[1], anchor[2]
            ftx = -k_t * (fx_w - ax) - c_t * (fvx - svx)
            fty = -k_t * (fy_w - ay) - c_t * (fvy - svy)
            limit = mu * normal
            mag = math.hypot(ftx, fty)
            if mag > limit:  # sliding: Coulomb force, the anchor follows the foot
                scale = limit / mag
                ftx, fty = ftx * scale, fty * scale
                ax, ay = fx_w + ftx / k_t, fy_w + fty / k_t
                au, av = surface.to_deck(ax, ay, t_s) if kind == DECK else (ax, ay)
                anchor = (kind, au, av)
            anchors[i] = anchor
            fzn = -normal
            fx_sum += ftx
            fy_sum += fty
            fz_sum += fzn
            # moment about the centre of mass in body axes: r x (R^T F)
            bfx = r11 * ftx + r21 * fty + r31 * fzn
            bfy = r12 * ftx + r22 * fty + r32 * fzn
            bfz = r13 * ftx + r23 * fty + r33 * fzn
            ml += by * bfz - bz * bfy
            mm += bz * bfx - bx * bfz
            mn += bx * bfy - by * bfx
            if kind == DECK or not first_kind:  # a landing counts as on the deck if any foot is
                first_kind = kind
            n_contact += 1
        for setter, val in zip(self._set_contact_f, (fx_sum, fy_sum, fz_sum), strict=True):
            setter(val * N_TO_LBF)
        for setter, val in zip(self._set_contact_m, (ml, mm, mn), strict=True):
            setter(val * NM_TO_LBFFT)
        self._contact_set = True
        return n_contact, first_kind

    def _record_touchdown(self, surface: Surface, t_s: float, kind: str) -> None:
        px, py, _ = self._position()
        vz = self._get[5]() / M_TO_FT
        deck = surface.deck(t_s)
        offset = math.hypot(px - deck.x_m, py - deck.y_m) if deck is not None else math.nan
        r33 = self._rotation()[8]
        tilt = math.degrees(math.acos(max(-1.0, min(1.0, r33))))
        on_pad = kind == DECK and surface.on_pad(px, py, t_s)
        self.touchdowns.append(Touchdown(t_s, offset, vz, tilt, on_pad, kind))

    # ------------------------------------------------------------------ outputs

    @property
    def t_s(self) -> float:
        return self._t_s

    @property
    def angular_accel_rad_s2(self) -> np.ndarray:
        """Body FRD angular acceleration (rad/s^2) at the current state under the last inputs."""
        return np.array(self.angular_accel_floats())

    def angular_accel_floats(self) -> list[float]:
        """``angular_accel_rad_s2`` as three floats."""
        g = self._get
        return [g[15](), g[16](), g[17]()]

    @property
    def truth(self) -> VehicleTruth:
        """The state after the last step, built once per step and shared: do not modify its arrays."""
        if self._truth is None:
            self._truth = self._make_truth()
        return self._truth

    def _make_truth(self) -> VehicleTruth:
        # plain floats until the end: truth is read every physics step
        g = self._get
        px, py, pz = self._position()
        phi, theta, psi = g[6](), g[7](), g[8]()
        cr, sr = math.cos(0.5 * phi), math.sin(0.5 * phi)
        cp, sp = math.cos(0.5 * theta), math.sin(0.5 * theta)
        cy, sy = math.cos(0.5 * psi), math.sin(0.5 * psi)
        q = (
            cr * cp * cy + sr * sp * sy,
            sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy,
            cr * cp * sy - sr * sp * cy,
        )
        k = LBF_TO_N / self._mass_kg
        fx, fy, fz = g[12]() * k, g[13]() * k, g[14]() * k
        r11, r12, r13, r21, r22, r23, r31, r32, r33 = _rotation_of(phi, theta, psi)
        grav = g[18]() / M_TO_FT
        array = np.array
        return make_vehicle_truth(
            self._t_s,
            array((px, py, pz)),
            array((g[3]() / M_TO_FT, g[4]() / M_TO_FT, g[5]() / M_TO_FT)),
            array(q),
            array((g[9](), g[10](), g[11]())),
            array((r11 * fx + r12 * fy + r13 * fz, r21 * fx + r22 * fy + r23 * fz,
                   r31 * fx + r32 * fy + r33 * fz + grav)),
            array((fx, fy, fz)),
            array(self._motors),
            self._in_contact,
        )


__all__ = ["GROUND", "DECK", "Multirotor", "Touchdown"]
