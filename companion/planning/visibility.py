"""Will the camera still see the platform along a candidate? (perception-aware selection)

A quadrotor's camera is fixed to its body and the body tilts with the thrust: an intercept that
accelerates hard towards a platform near the edge of the view tilts the camera away from it, the
detections stop, and the filter's young prediction is then flown blind (Falanga et al.'s group
made the view part of the optimisation itself in their later work, PAMPC, RA-L 2018). Here the
candidates of one planning cycle are scored by how many of a few sample instants over the next
second would have the platform outside the image, and the selection takes the cheapest of those
that lose it least often (``CandidateSearch.plan``'s ``view``).

Along a candidate the body's z axis is the thrust direction's opposite, ``-(a - g) / |a - g|``
(the differential flatness of the quadrotor), its x axis the tracking heading projected off it; the
camera's axes in the body come from the mount (``r_body_cam``, columns = camera x, y, z in body
FRD). A point is in view when it is in front of the camera and inside the image's half-angles,
shrunk by a margin so that the whole pad, not just its centre, is in the image. After a candidate's
end the vehicle is on the platform's predicted state at the tracking offset, above it: those
instants count as seen.

World NED, metres, seconds from the planning cycle's start.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from companion.planning.primitive import PlanningInputError, PrimitiveBatch


@dataclass(frozen=True, eq=False)
class CameraView:
    """The camera as the planner needs it: the mount and the image's half-angle tangents.

    ``tan_half_x`` is (width / 2) / fx times the margin, ``tan_half_y`` (height / 2) / fy times it."""

    r_body_cam: np.ndarray
    tan_half_x: float
    tan_half_y: float

    @classmethod
    def from_intrinsics(
        cls, r_body_cam: np.ndarray, width_px: int, height_px: int, fx_px: float, fy_px: float, margin: float
    ) -> CameraView:
        if not (width_px > 0 and height_px > 0 and fx_px > 0.0 and fy_px > 0.0):
            raise PlanningInputError("camera view: the image size and focal lengths must be positive")
        if not 0.0 < margin <= 1.0:
            raise PlanningInputError(f"camera view: margin must be in (0, 1], got {margin!r}")
        r = np.asarray(r_body_cam, dtype=float).reshape(3, 3)
        return cls(r, margin * 0.5 * width_px / fx_px, margin * 0.5 * height_px / fy_px)


@dataclass(frozen=True, eq=False)
class ViewTarget:
    """What to keep in view in one planning cycle: the platform's predicted positions ``p_m`` (K, 3)
    at ``times_s`` (K,) after the cycle's start, seen by ``camera`` with the body's heading
    ``yaw_rad``."""

    times_s: np.ndarray
    p_m: np.ndarray
    yaw_rad: float
    camera: CameraView


def view_misses(prims: PrimitiveBatch, view: ViewTarget, gravity_m_s2: np.ndarray) -> np.ndarray:
    """(N,) the number of the K sample instants at which each candidate has the target out of view."""
    times = np.asarray(view.times_s, dtype=float)
    target = np.asarray(view.p_m, dtype=float)
    if times.ndim != 1 or target.shape != (times.shape[0], 3):
        raise PlanningInputError(
            f"view target: need (K,) times and (K, 3) positions, got {times.shape} and {target.shape}"
        )
    n = len(prims)
    if n == 0 or times.shape[0] == 0:
        return np.zeros(n, dtype=np.intp)
    during = times[None, :] < prims.duration_s[:, None]  # (N, K): after the end counts as seen
    t = np.minimum(times[None, :], prims.duration_s[:, None])
    p = prims.position_m(t)  # (N, K, 3)
    f = prims.acceleration_m_s2(t) - np.asarray(gravity_m_s2, dtype=float)  # the thrust vector
    norm = np.sqrt(np.einsum("nki,nki->nk", f, f))
    bz = -f / np.maximum(norm, 1e-9)[..., None]
    heading = np.array([math.cos(view.yaw_rad), math.sin(view.yaw_rad), 0.0])
    bx = heading - np.einsum("nki,i->nk", bz, heading)[..., None] * bz
    bx /= np.maximum(np.sqrt(np.einsum("nki,nki->nk", bx, bx)), 1e-9)[..., None]
    by = np.cross(bz, bx)
    d = target[None, :, :] - p
    body = np.stack(
        (np.einsum("nki,nki->nk", d, bx), np.einsum("nki,nki->nk", d, by), np.einsum("nki,nki->nk", d, bz)),
        axis=-1,
    )
    cam = body @ view.camera.r_body_cam  # the camera axes are r_body_cam's columns
    depth = cam[..., 2]
    seen = (
        (depth > 0.0)
        & (np.abs(cam[..., 0]) <= view.camera.tan_half_x * depth)
        & (np.abs(cam[..., 1]) <= view.camera.tan_half_y * depth)
    )
    return np.count_nonzero(during & ~seen, axis=1)
