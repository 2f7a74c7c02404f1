"""Will the camera still see the platform? A perception check on the candidate trajectories.

While the platform filter is young (a few detections, the turn not yet known) every missed frame
costs the estimate, and the intercept's own tilt is what most often takes the platform out of the
view: at the exploration height a platform first seen at the image's edge is 45 degrees off the
camera's axis, and a hard acceleration that is not exactly towards it swings the camera away
(campaign seed 2018, run 79: a circle at 5.1 m/s, first seen at the edge, lost 0.4 s later at a
36-degree bank). The test here asks of each candidate whether the platform, where the target
predicts it, stays inside the image along the candidate's first ``horizon`` seconds, with the
attitude the candidate flies by differential flatness: the thrust axis along a - g and the
reference's heading, body y kept level (ZYX yaw, Mellinger-Kumar 2011). The controller
(control/controller.py, ``attitude_from_thrust``) keeps body x perpendicular to the heading's y
axis instead (rpg's form); the two differ only by a small turn about the thrust axis when the
vehicle is tilted both ways, which this test does not resolve. It is vectorised over candidates and
samples, where the controller's is one attitude in floats.

World NED, body FRD, camera optical (x right, y down, z along the axis), metres and seconds.
The camera mount is ``r_body_cam`` (3x3, columns = camera axes in the body) and ``t_body_cam_m``;
``tan_half_x`` and ``tan_half_y`` are the image's half-width and half-height over the focal length
(752 / 2 / 420 and 480 / 2 / 420 for CONTRACTS.md's camera).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from companion.planning.primitive import PlanningInputError, PrimitiveBatch


@dataclass(frozen=True, eq=False)
class CameraView:
    """The downward camera's mount and field of view (see the module docstring)."""

    r_body_cam: np.ndarray
    t_body_cam_m: np.ndarray
    tan_half_x: float
    tan_half_y: float

    def __post_init__(self) -> None:
        r = np.asarray(self.r_body_cam, dtype=float)
        t = np.asarray(self.t_body_cam_m, dtype=float)
        if r.shape != (3, 3) or not np.isfinite(r).all():
            raise PlanningInputError("r_body_cam: expected a finite 3x3 rotation")
        if t.shape != (3,) or not np.isfinite(t).all():
            raise PlanningInputError("t_body_cam_m: expected 3 finite values")
        if not (self.tan_half_x > 0.0 and self.tan_half_y > 0.0):
            raise PlanningInputError("tan_half_x, tan_half_y: the field of view must be positive")
        object.__setattr__(self, "r_body_cam", r)
        object.__setattr__(self, "t_body_cam_m", t)

    @classmethod
    def from_intrinsics(
        cls, r_body_cam: np.ndarray, t_body_cam_m: np.ndarray, width_px: int, height_px: int, fx_px: float,
        fy_px: float,
    ) -> CameraView:
        return cls(np.asarray(r_body_cam, float).reshape(3, 3), np.asarray(t_body_cam_m, float),
                   0.5 * width_px / fx_px, 0.5 * height_px / fy_px)


def flat_attitude(a_m_s2: np.ndarray, yaw_rad: float, gravity_m_s2: np.ndarray) -> np.ndarray:
    """Body-to-world rotations (..., 3, 3) of accelerations (..., 3) flown at ``yaw_rad``: body z
    against the thrust a - g, body x in the vertical plane of the heading."""
    f = np.asarray(a_m_s2, dtype=float) - np.asarray(gravity_m_s2, dtype=float)
    z_b = -f / np.maximum(np.linalg.norm(f, axis=-1, keepdims=True), 1e-9)
    x_c = np.array([np.cos(yaw_rad), np.sin(yaw_rad), 0.0])
    y_b = np.cross(z_b, x_c)
    y_b /= np.maximum(np.linalg.norm(y_b, axis=-1, keepdims=True), 1e-9)
    x_b = np.cross(y_b, z_b)
    return np.stack([x_b, y_b, z_b], axis=-1)


def samples_in_view(
    batch: PrimitiveBatch,
    times_s: np.ndarray,
    target_p_m: np.ndarray,
    yaw_rad: float,
    view: CameraView,
    gravity_m_s2: np.ndarray,
    margin: float = 1.0,
) -> np.ndarray:
    """(N, K) True where candidate n, at ``times_s[k]`` after its start (held at its end state past
    its duration), sees ``target_p_m[k]`` (world NED) inside ``margin`` of the image's half-sizes."""
    tau = np.asarray(times_s, dtype=float)
    target = np.asarray(target_p_m, dtype=float)
    if tau.ndim != 1 or target.shape != (tau.shape[0], 3):
        raise PlanningInputError(f"times_s (K,) and target_p_m (K, 3) expected, got {tau.shape} and {target.shape}")
    t = np.minimum(tau[None, :], batch.duration_s[:, None])
    p = batch.position_m(t)  # (N, K, 3)
    r_wb = flat_attitude(batch.acceleration_m_s2(t), yaw_rad, gravity_m_s2)  # (N, K, 3, 3)
    cam_w = p + r_wb @ view.t_body_cam_m
    d_w = target[None, :, :] - cam_w
    # camera coordinates: R_wc^T d = r_bc^T R_wb^T d
    d_b = np.einsum("nkji,nkj->nki", r_wb, d_w)
    c = d_b @ view.r_body_cam
    depth = c[..., 2]
    return (
        (depth > 0.0)
        & (np.abs(c[..., 0]) <= margin * view.tan_half_x * depth)
        & (np.abs(c[..., 1]) <= margin * view.tan_half_y * depth)
    )
