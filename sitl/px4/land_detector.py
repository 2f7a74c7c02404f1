"""PX4's multicopter land detector (src/modules/land_detector/MulticopterLandDetector.cpp).

Three stages, each needing the previous one and holding for LNDMC_TRIG_TIME / 3 before it becomes
true (a failed condition drops the stage at once, like PX4's hysteresis ``set_hysteresis_time_from
(false, ...)``):

- ground contact: no vertical movement (|vz| <= LNDMC_Z_VEL_MAX, widened x2.5 once maybe-landed),
  no horizontal movement (earth-frame |v_xy| <= LNDMC_XY_VEL_MAX) and low thrust
  (<= MPC_THR_MIN + (MPC_THR_HOVER - MPC_THR_MIN) * 0.3, or * 0.6 while the hover thrust estimator
  is valid, i.e. in position-controlled modes); in climb-rate controlled modes it also needs a
  commanded descent until maybe-landed;
- maybe landed: ground contact, thrust <= MPC_THR_MIN + 0.1 (hover - min) (MPC_MANTHR_MIN + 0.01
  when the climb rate is not controlled, e.g. OFFBOARD body rates), roll/pitch rate below
  LNDMC_ROT_MAX (x2.5 once maybe-landed), not in free fall;
- landed: maybe landed, held once more.

Velocities are PX4's estimate in the earth frame, so a vehicle resting on a deck that moves faster
than LNDMC_XY_VEL_MAX never reports landed. Disarmed, PX4 reports landed. Free fall: specific force
norm below LNDMC_FFALL_THR for LNDMC_FFALL_TTRI. PX4's close-to-ground check by distance sensor
(and the factor 3 on the hysteresis it brings) is not modelled.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from sitl.px4.commander import LandFlags
from sitl.px4.params import ParamStore


@dataclass(frozen=True, slots=True)
class LandDetectorInputs:
    """One land-detector sample: PX4 estimate and controller outputs at ``t_s``."""

    armed: bool
    v_ned_m_s: np.ndarray  # PX4's velocity estimate, world NED
    rates_rad_s: np.ndarray  # body FRD angular velocity
    specific_force_m_s2: np.ndarray  # body FRD, accelerometer
    thrust: float  # collective thrust command 0..1
    climb_rate_controlled: bool  # position/velocity controlled mode (Hold, Land, Takeoff, RTL)
    descent_commanded: bool  # the vertical velocity setpoint asks for a descent
    hover_thrust_estimate_valid: bool = False  # PX4's hover thrust estimator runs (position control)


# the parameters read at every update, in the order ``update`` unpacks them
_PARAMS = ("LNDMC_TRIG_TIME", "LNDMC_FFALL_THR", "LNDMC_FFALL_TTRI", "MPC_THR_MIN", "MPC_THR_HOVER",
           "LNDMC_Z_VEL_MAX", "LNDMC_XY_VEL_MAX", "MPC_MANTHR_MIN", "LNDMC_ROT_MAX")


class _Hysteresis:
    """False -> true only after the condition held for ``delay_s``; true -> false at once."""

    def __init__(self) -> None:
        self.state = False
        self._since: float | None = None

    def update(self, t_s: float, condition: bool, delay_s: float) -> bool:
        if not condition:
            self.state = False
            self._since = None
            return False
        if self._since is None:
            self._since = t_s
        if t_s - self._since >= delay_s:
            self.state = True
        return self.state


class LandDetector:
    """``update(t_s, inputs) -> LandFlags``; see the module docstring for PX4's rules."""

    def __init__(self, params: ParamStore) -> None:
        self.params = params
        self._contact = _Hysteresis()
        self._maybe = _Hysteresis()
        self._landed = _Hysteresis()
        self._freefall = _Hysteresis()
        self.flags = LandFlags()

    def update(self, t_s: float, inp: LandDetectorInputs) -> LandFlags:
        (trig_time, ffall_thr, ffall_ttri, thr_min, hover, z_vel_max, xy_vel_max, manthr_min,
         rot_max) = self.params.floats(_PARAMS)
        trig = trig_time / 3.0
        # (plain floats: this runs every physics step; the norm is vec_norm's, bit for bit)
        fx, fy, fz = inp.specific_force_m_s2.tolist()
        freefall_now = math.sqrt(fx * fx + fy * fy + fz * fz) < ffall_thr
        freefall = self._freefall.update(t_s, inp.armed and freefall_now, ffall_ttri)
        if not inp.armed:
            self._contact.state = self._maybe.state = self._landed.state = True
            self._contact._since = self._maybe._since = self._landed._since = t_s - 1e3
            self.flags = LandFlags(landed=True, maybe_landed=True, ground_contact=True, freefall=False)
            return self.flags
        z_limit = z_vel_max * (2.5 if self._maybe.state else 1.0)
        vn, ve, vd = inp.v_ned_m_s.tolist()
        vertical_movement = abs(vd) > z_limit
        horizontal_movement = math.hypot(vn, ve) > xy_vel_max
        # 30 % of the range between min and hover thrust, 60 % while the hover thrust estimate is valid
        low_thrust = inp.thrust <= thr_min + (hover - thr_min) * (0.6 if inp.hover_thrust_estimate_valid else 0.3)
        contact_now = low_thrust and not vertical_movement and not horizontal_movement
        if inp.climb_rate_controlled and not self._maybe.state and not self._landed.state:
            contact_now = contact_now and inp.descent_commanded
        contact = self._contact.update(t_s, contact_now, trig)

        if inp.climb_rate_controlled:
            min_thrust = thr_min + (hover - thr_min) * 0.1
        else:
            min_thrust = manthr_min + 0.01
        rot_limit = math.radians(rot_max) * (2.5 if self._maybe.state else 1.0)
        wx, wy, _ = inp.rates_rad_s.tolist()
        rotating = math.hypot(wx, wy) > rot_limit
        maybe_now = inp.thrust <= min_thrust and not freefall and not rotating and contact
        maybe = self._maybe.update(t_s, maybe_now, trig)
        landed = self._landed.update(t_s, maybe, trig)
        self.flags = LandFlags(landed=landed, maybe_landed=maybe, ground_contact=contact, freefall=freefall)
        return self.flags
