"""Ground truth the emulator records and its parts share (world NED, body FRD)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True, slots=True, eq=False)
class VehicleTruth:
    """The vehicle's true state at ``t_s``."""

    t_s: float
    p_m: np.ndarray  # centre of mass, world NED
    v_m_s: np.ndarray  # world NED
    q_wxyz: np.ndarray  # body FRD -> world NED
    rates_rad_s: np.ndarray  # body FRD
    accel_m_s2: np.ndarray  # world NED acceleration (gravity included in the motion)
    specific_force_m_s2: np.ndarray  # body FRD, what an ideal accelerometer reads
    motors: np.ndarray  # the four motor commands 0..1 as applied (after the motor lag)
    on_ground: bool  # resting on the ground or on the deck
