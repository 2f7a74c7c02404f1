"""PX4's control allocation for a quad X with airmode disabled (MC_AIRMODE = 0).

Follows PX4's ControlAllocator: the effectiveness matrix of the rotors (ActuatorEffectivenessRotors:
thrust along body -z, moment = position x thrust - KM * thrust for the spin), its pseudo-inverse,
the normalisation of ControlAllocationPseudoInverse (roll and pitch columns scaled together, yaw by
its largest entry, thrust by the mean rotor thrust norm), then ControlAllocationSequentialDesaturation
::mixAirmodeDisabled: mix roll, pitch and thrust; desaturate by only lowering thrust; desaturate
roll, then pitch; add yaw and desaturate it alone (allowing 15 % headroom above the maximum); lower
thrust once more; clip to 0..1. Roll and pitch are kept before yaw, and thrust is never raised to
make room for a torque.

Motor order and spins: PX4 quad_x (sitl/models/quad.py): 1 front right CCW, 2 rear left CCW,
3 front left CW, 4 rear right CW. Torques are normalised -1..1 in body FRD (roll right, pitch nose
up, yaw nose right positive), thrust 0..1 (PX4's collective thrust, thrust_body z = -thrust).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sitl.models.quad import ROTOR_CCW, ROTOR_XY_UNIT

ROTOR_KM = 0.05  # PX4's CA_ROTORn_KM default; cancels out in the normalisation
YAW_HEADROOM = 0.15  # mixYaw lets yaw use 15 % above the maximum before desaturating


def quad_x_effectiveness() -> np.ndarray:
    """4 x 4 effectiveness (rows roll, pitch, yaw, thrust z; columns motors), unit thrust per motor."""
    e = np.zeros((4, 4))
    for i, ((ux, uy), ccw) in enumerate(zip(ROTOR_XY_UNIT, ROTOR_CCW, strict=True)):
        # position x axis with axis (0, 0, -1): (-y, x, 0); spin moment -KM * axis * ccw
        e[:, i] = (-uy, ux, ROTOR_KM * ccw, -1.0)
    return e


def _normalised_mix() -> np.ndarray:
    """PX4's normalised pseudo-inverse: 4 motors x (roll, pitch, yaw, thrust z)."""
    mix = np.linalg.pinv(quad_x_effectiveness())
    n_roll = int(np.sum(np.abs(mix[:, 0]) > 1e-3))
    n_pitch = int(np.sum(np.abs(mix[:, 1]) > 1e-3))
    roll_scale = np.sqrt(np.sum(mix[:, 0] ** 2) / (n_roll / 2.0))
    pitch_scale = np.sqrt(np.sum(mix[:, 1] ** 2) / (n_pitch / 2.0))
    rp_scale = max(roll_scale, pitch_scale)
    mix[:, 0] /= rp_scale
    mix[:, 1] /= rp_scale
    mix[:, 2] /= np.max(mix[:, 2])
    mix[:, 3] /= np.mean(np.abs(mix[:, 3]))
    mix[np.abs(mix) < 1e-3] = 0.0
    return mix


MIX = _normalised_mix()  # roll and pitch +-0.707, yaw +-1, thrust z -1 for the quad X


@dataclass(frozen=True, slots=True, eq=False)
class MixerOutput:
    """Motor commands 0..1 (PX4 order) and what the allocation could not deliver."""

    motors: np.ndarray
    unallocated_torque: np.ndarray  # requested minus allocated (roll, pitch, yaw), normalised units
    saturation_positive: tuple[bool, bool, bool]  # for RateControl.set_saturation
    saturation_negative: tuple[bool, bool, bool]


# The allocation runs once per physics step, so it works on plain floats (numpy's per-element
# overhead on 4-vectors would dominate the step).
_ROLL, _PITCH, _YAW, _THRUST = (tuple(float(v) for v in MIX[:, j]) for j in range(4))
_EFFECTIVENESS_NORMALISED = np.linalg.pinv(MIX)  # normalised torque (rows roll, pitch, yaw, -thrust)
_E_ROWS = tuple(tuple(float(v) for v in _EFFECTIVENESS_NORMALISED[j]) for j in range(3))


def _gain(vec: tuple[float, ...], sp: list[float], hi: float) -> float:
    """PX4 computeDesaturationGain: the step along ``vec`` that removes as much saturation as it can."""
    k_min = 0.0
    k_max = 0.0
    # (``if k < k_min: k_min = k`` is ``min(k_min, k)``, NaN included, without the calls)
    for v, x in zip(vec, sp, strict=True):
        if -0.2 < v < 0.2:  # weakly effective actuators are not used to desaturate
            continue
        if x < 0.0:
            k = -x / v
            if k < k_min:
                k_min = k
            if k > k_max:
                k_max = k
        if x > hi:
            k = (hi - x) / v
            if k < k_min:
                k_min = k
            if k > k_max:
                k_max = k
    return k_min + k_max


def _desaturate(sp: list[float], vec: tuple[float, ...], increase_only: bool = False, hi: float = 1.0) -> None:
    a, b, c, d = sp
    if not (a < 0.0 or b < 0.0 or c < 0.0 or d < 0.0 or a > hi or b > hi or c > hi or d > hi):
        return  # nothing saturated: the gain would be 0 (the usual case, so it is not computed)
    gain = _gain(vec, sp, hi)
    if gain == 0.0 or (increase_only and gain < 0.0):
        return  # nothing saturated along vec (then the second pass would not move either)
    for i in range(4):
        sp[i] += gain * vec[i]
    gain = 0.5 * _gain(vec, sp, hi)
    if gain != 0.0:
        for i in range(4):
            sp[i] += gain * vec[i]


def mix(thrust: float, torque: np.ndarray) -> MixerOutput:
    """Motor commands for collective ``thrust`` (0..1) and normalised body ``torque`` (3, -1..1)."""
    if type(torque) is np.ndarray:
        roll, pitch, yaw = torque.tolist()
    else:
        roll, pitch, yaw = float(torque[0]), float(torque[1]), float(torque[2])
    motors, unallocated, pos, neg = mix_floats(float(thrust), roll, pitch, yaw)
    return MixerOutput(np.array(motors), np.array(unallocated), pos, neg)


def mix_floats(
    thrust: float, roll: float, pitch: float, yaw: float
) -> tuple[tuple[float, float, float, float], list[float], tuple[bool, bool, bool], tuple[bool, bool, bool]]:
    """``mix`` on plain floats: (motors, unallocated torque, saturation_positive, saturation_negative)."""
    thrust_z = -thrust
    # written out (every physics step); ``_desaturate`` is called only when a motor is outside its
    # range, the test it starts with (so NaN counts as inside, as there)
    r0, r1, r2, r3 = _ROLL
    p0, p1, p2, p3 = _PITCH
    t0, t1, t2, t3 = _THRUST
    a = r0 * roll + p0 * pitch + t0 * thrust_z
    b = r1 * roll + p1 * pitch + t1 * thrust_z
    c = r2 * roll + p2 * pitch + t2 * thrust_z
    d = r3 * roll + p3 * pitch + t3 * thrust_z
    if a < 0.0 or b < 0.0 or c < 0.0 or d < 0.0 or a > 1.0 or b > 1.0 or c > 1.0 or d > 1.0:
        sp = [a, b, c, d]
        _desaturate(sp, _THRUST, increase_only=True)  # only lowers thrust (the column is negative)
        _desaturate(sp, _ROLL)
        _desaturate(sp, _PITCH)
        a, b, c, d = sp
    y0, y1, y2, y3 = _YAW
    a += y0 * yaw
    b += y1 * yaw
    c += y2 * yaw
    d += y3 * yaw
    hi = 1.0 + YAW_HEADROOM
    if a < 0.0 or b < 0.0 or c < 0.0 or d < 0.0 or a > hi or b > hi or c > hi or d > hi:
        sp = [a, b, c, d]
        _desaturate(sp, _YAW, hi=hi)
        a, b, c, d = sp
    if a < 0.0 or b < 0.0 or c < 0.0 or d < 0.0 or a > 1.0 or b > 1.0 or c > 1.0 or d > 1.0:
        sp = [a, b, c, d]
        _desaturate(sp, _THRUST, increase_only=True)
        a, b, c, d = sp
    m0 = 0.0 if a < 0.0 else (1.0 if a > 1.0 else a)
    m1 = 0.0 if b < 0.0 else (1.0 if b > 1.0 else b)
    m2 = 0.0 if c < 0.0 else (1.0 if c > 1.0 else c)
    m3 = 0.0 if d < 0.0 else (1.0 if d > 1.0 else d)
    er, ep, ey = _E_ROWS
    unallocated = [
        roll - (er[0] * m0 + er[1] * m1 + er[2] * m2 + er[3] * m3),
        pitch - (ep[0] * m0 + ep[1] * m1 + ep[2] * m2 + ep[3] * m3),
        yaw - (ey[0] * m0 + ey[1] * m1 + ey[2] * m2 + ey[3] * m3),
    ]
    pos = (unallocated[0] > 1e-6, unallocated[1] > 1e-6, unallocated[2] > 1e-6)
    neg = (unallocated[0] < -1e-6, unallocated[1] < -1e-6, unallocated[2] < -1e-6)
    return (m0, m1, m2, m3), unallocated, pos, neg


def quad_x_effectiveness_normalised() -> np.ndarray:
    """The effectiveness in the normalised units of ``MIX`` (its inverse): torque -1..1, thrust 0..1."""
    return _EFFECTIVENESS_NORMALISED.copy()
