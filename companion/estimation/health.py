"""Health of a vehicle-state source: named flags, False means healthy (PX4's ``_lost`` / ``_invalid``)."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True, slots=True)
class EstimatorHealth:
    """Why a vehicle estimate may not be used, at ``t_s`` (companion clock, s).

    ``height_only`` is information, not a fault: the filter runs on IMU and rangefinder only (takeoff,
    before the first visual pose); the horizontal position is then dead-reckoned.
    """

    t_s: float
    not_initialised: bool = False  # no input yet
    input_stale: bool = False  # IMU (EKF) or PX4's estimate (px4 source) silent > input_timeout_s
    vio_lost: bool = False  # the visual pose was trusted, then absent > vio_timeout_s
    innovation_diverged: bool = False  # visual poses keep failing the gate
    covariance_diverged: bool = False  # position sigma above max_pos_std_m, or a non-finite state
    height_only: bool = False

    @property
    def estimate_invalid(self) -> bool:
        return (
            self.not_initialised
            or self.input_stale
            or self.vio_lost
            or self.innovation_diverged
            or self.covariance_diverged
        )
