"""A tag detection from the camera frame into the world (NED), with the vehicle's pose at the
frame's capture time and the camera's mount.

``p_world = p_vehicle + R_wb (R_bc t_cam + t_bc)``; the covariance is rotated the same way, plus
the vehicle's position covariance and, for an attitude uncertainty Sigma_att (world-frame small
angles, rad^2), ``S Sigma_att S^T`` with ``S = -[R_wb (R_bc t_cam + t_bc)]x``.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from companion.geometry import quat_to_rot, skew
from companion.messages import TagDetection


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
