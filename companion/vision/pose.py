"""A tag detection from the camera frame into the world (NED), with the vehicle's pose at the
frame's capture time and the camera's mount.

``p_world = p_vehicle + R_wb (R_bc t_cam + t_bc)``; the covariance is rotated the same way, plus
the vehicle's position covariance and, for an attitude uncertainty Sigma_att (world-frame small
angles, rad^2), ``S Sigma_att S^T`` with ``S = -[R_wb (R_bc t_cam + t_bc)]x``.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from companion.geometry import quat_to_rot, skew
from companion.messages import TagDetection


def camera_pose_cov(
    att_std_deg: float, time_std_s: float, rates_rad_s: np.ndarray, v_m_s: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """(attitude rad^2, position m^2) covariance of the camera pose a detection is placed with.

    ``att_std_deg``: the camera-to-IMU alignment and the attitude estimate. ``time_std_s``: how far
    the capture's stamp may be from the pose's time (NaN counts as 0). A stamp ``dt`` off turns the
    camera by ``|rates| dt`` and moves it by ``|v| dt``: at 13 m, 5 ms at 2 rad/s is 0.13 m on the
    ground, ten times the detector's own error there. A link whose latency differs up and down
    biases the TIMESYNC offset by up to its half-width, so without this term the platform filter
    took such detections at their word and its speed estimate swung by metres per second.
    Non-finite rates or velocity count as 0."""
    dt = time_std_s if math.isfinite(time_std_s) else 0.0
    w = math.sqrt(sum(x * x for x in np.asarray(rates_rad_s, float).tolist()))
    v = math.sqrt(sum(x * x for x in np.asarray(v_m_s, float).tolist()))
    w = w if math.isfinite(w) else 0.0
    v = v if math.isfinite(v) else 0.0
    att_var = math.radians(att_std_deg) ** 2 + (w * dt) ** 2
    return np.eye(3) * att_var, np.eye(3) * (v * dt) ** 2


def to_world(
    det: TagDetection,
    vehicle_p_m: np.ndarray,
    vehicle_q_wxyz: np.ndarray,
    r_body_cam: np.ndarray,
    t_body_cam_m: np.ndarray,
    att_cov_rad2: np.ndarray | None = None,
    pos_cov_m2: np.ndarray | None = None,
) -> TagDetection:
    """``det`` with ``p_world_m`` and ``cov_world_m2`` filled (world NED, m and m^2)."""
    r_wb = quat_to_rot(np.asarray(vehicle_q_wxyz, float))
    r_bc = np.asarray(r_body_cam, float).reshape(3, 3)
    r_wc = r_wb @ r_bc
    lever_w = r_wb @ (r_bc @ det.t_cam_m + np.asarray(t_body_cam_m, float).reshape(3))
    p_w = np.asarray(vehicle_p_m, float) + lever_w
    cov = r_wc @ det.cov_cam_m2 @ r_wc.T
    if att_cov_rad2 is not None:
        s = -skew(lever_w)
        cov = cov + s @ np.asarray(att_cov_rad2, float).reshape(3, 3) @ s.T
    if pos_cov_m2 is not None:
        cov = cov + np.asarray(pos_cov_m2, float).reshape(3, 3)
    return dataclasses.replace(det, p_world_m=p_w, cov_world_m2=0.5 * (cov + cov.T))
