"""Numerical pieces of the tag detector: the pose fits (IPPE with the planar ambiguity resolved,
Gauss-Newton on the reprojection error), sub-pixel quadrangle edges, and the ROI <-> image pixel map.

Pixels are undistorted image pixels unless stated; poses map {P} (metres) into the camera frame.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import NamedTuple

import cv2
import numpy as np


def _pose_rows(r: np.ndarray, t: np.ndarray) -> np.ndarray:
    """The (21, 4) matrix that maps a homogeneous model point (X, Y, Z, 1) to its camera-frame
    position pc = R X + t (3 rows) and to the three vectors P, S, Q (6 rows each) from which
    ``reprojection_rows`` builds the Jacobian: with a = R X, P = (0, a2, -a1, 1, 0, 0),
    S = (-a2, 0, a0, 0, 1, 0), Q = (a1, -a0, 0, 0, 0, 1), all linear in (X, Y, Z, 1). One matrix
    product then does the work of a dozen small numpy operations (their call overhead, not the
    arithmetic, is the cost for a few dozen points)."""
    (r00, r01, r02), (r10, r11, r12), (r20, r21, r22) = r.tolist()
    t0, t1, t2 = t.reshape(3).tolist()
    cols = [
        [a0, a1, a2, 0.0, a2, -a1, 0.0, 0.0, 0.0, -a2, 0.0, a0, 0.0, 0.0, 0.0, a1, -a0, 0.0, 0.0, 0.0, 0.0]
        for a0, a1, a2 in ((r00, r10, r20), (r01, r11, r21), (r02, r12, r22))
    ]
    cols.append([t0, t1, t2, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0])
    return np.array(cols).T


def model_rows(model: np.ndarray) -> np.ndarray:
    """Model points (n, 3) as the rows X, Y, Z, 1 of a (4, n) array."""
    out = np.empty((4, len(model)))
    out[:3] = model.T
    out[3] = 1.0
    return out


def image_offsets(img: np.ndarray, k: np.ndarray) -> np.ndarray:
    """(cx - u, then cy - v) of image points (n, 2): the observed part of the residuals."""
    n = len(img)
    out = np.empty(2 * n)
    np.subtract(float(k[0, 2]), img[:, 0], out=out[:n])
    np.subtract(float(k[1, 2]), img[:, 1], out=out[n:])
    return out


def reprojection_rows(
    rows: np.ndarray, offsets: np.ndarray, k: np.ndarray, r: np.ndarray, t: np.ndarray
) -> tuple[np.ndarray, np.ndarray] | None:
    """``reprojection`` of model points given as ``model_rows`` and image points as
    ``image_offsets``, with the Jacobian transposed, (6, 2n): the form the fits use (every
    operation on contiguous rows)."""
    fx, fy = float(k[0, 0]), float(k[1, 1])
    b = _pose_rows(r, t) @ rows
    z = b[2]
    if z.min() <= 1e-6:
        return None
    iz = 1.0 / z
    x, y = b[0] * iz, b[1] * iz  # normalised image coordinates
    n = len(z)
    res = np.empty(2 * n)
    np.multiply(x, fx, out=res[:n])
    np.multiply(y, fy, out=res[n:])
    res += offsets
    # d(u, v)/d(pc) = f / z (1, 0, -x) and f / z (0, 1, -y); times d(pc)/d(pose): P - x Q, S - y Q
    jt = np.empty((6, 2 * n))
    q = b[15:21]
    np.multiply(b[3:9] - x * q, fx * iz, out=jt[:, :n])
    np.multiply(b[9:15] - y * q, fy * iz, out=jt[:, n:])
    return res, jt


def residuals_rows(
    rows: np.ndarray, offsets: np.ndarray, k: np.ndarray, r: np.ndarray, t: np.ndarray
) -> np.ndarray | None:
    """The residuals of ``reprojection_rows`` alone."""
    b = _pose_rows(r, t)[:3] @ rows
    z = b[2]
    if z.min() <= 1e-6:
        return None
    n = len(z)
    res = b[:2].reshape(-1) / np.concatenate([z, z])
    res[:n] *= float(k[0, 0])
    res[n:] *= float(k[1, 1])
    res += offsets
    return res


def reprojection(
    model: np.ndarray, img: np.ndarray, k: np.ndarray, r: np.ndarray, t: np.ndarray
) -> tuple[np.ndarray, np.ndarray] | None:
    """Pinhole reprojection residuals (undistorted pixels, projected minus observed; all u
    residuals, then all v) of model points in {P} under the pose (R, t), and their Jacobian
    (2n, 6) over a rotation update on the left by exp([d]x) and a translation update (camera frame,
    m). None when a point is not in front of the camera."""
    out = reprojection_rows(model_rows(model), image_offsets(img, k), k, r, t)
    return None if out is None else (out[0], out[1].T)


def point_sq_errors(res: np.ndarray) -> np.ndarray:
    """Squared reprojection error per point (px^2) from ``reprojection``'s stacked residuals."""
    n = len(res) // 2
    return res[:n] * res[:n] + res[n:] * res[n:]


def gauss_newton_step(
    res: np.ndarray, jt: np.ndarray, r: np.ndarray, t: np.ndarray
) -> tuple[np.ndarray, np.ndarray] | None:
    """One Gauss-Newton update of the pose (R, t) from residuals and the transposed Jacobian
    (``reprojection_rows``); None when the normal equations are singular."""
    h = jt @ jt.T
    h.flat[::7] += 1e-9 * h.trace()  # the circle alone leaves the yaw free
    ok, step = cv2.solve(h, -(jt @ res).reshape(6, 1), flags=cv2.DECOMP_CHOLESKY)
    if not ok:
        return None
    step = step.ravel()
    return cv2.Rodrigues(step[:3])[0] @ r, t + step[3:]


def gauss_newton(
    model: np.ndarray, img: np.ndarray, k: np.ndarray, r: np.ndarray, t: np.ndarray, iterations: int
) -> tuple[np.ndarray, np.ndarray, float]:
    """Gauss-Newton steps of the pinhole reprojection error (undistorted pixels) over the pose
    (R, t), rotation updated on the left by exp([d]x). Written out because OpenCV's LM costs about
    0.3 ms a call in set-up alone, and the circle fit calls it once per re-assignment. Returns R, t
    and the mean squared residual (px^2) before the last step."""
    err = math.inf
    rows, offsets = model_rows(model), image_offsets(img, k)
    for _ in range(iterations):
        out = reprojection_rows(rows, offsets, k, r, t)
        if out is None:
            break
        res, jt = out
        err = float(res @ res) * 2.0 / len(res)
        stepped = gauss_newton_step(res, jt, r, t)
        if stepped is None:
            break
        r, t = stepped
    return r, t, err


def plane_points(img: np.ndarray, k: np.ndarray, r: np.ndarray, t: np.ndarray) -> np.ndarray | None:
    """Image points (undistorted pixels) mapped to the tag plane z = 0 of the pose (R, t): (x, y)
    in {P}, m. None when the plane is seen edge-on or a point maps to infinity."""
    # the homography K [r1 r2 t] written out (a pinhole K), on Python floats: 3x3 numpy algebra
    # costs more in call overhead than in arithmetic
    (r00, r01, _), (r10, r11, _), (r20, r21, _) = r.tolist()
    t0, t1, t2 = t.reshape(3).tolist()
    fx, fy, cx, cy = float(k[0, 0]), float(k[1, 1]), float(k[0, 2]), float(k[1, 2])
    a0, b0, c0 = fx * r00 + cx * r20, fx * r01 + cx * r21, fx * t0 + cx * t2
    a1, b1, c1 = fy * r10 + cy * r20, fy * r11 + cy * r21, fy * t1 + cy * t2
    a2, b2, c2 = r20, r21, t2
    # the inverse up to scale (the adjugate), which the division by the third coordinate cancels
    adj = np.array(
        [
            [b1 * c2 - c1 * b2, c0 * b2 - b0 * c2, b0 * c1 - c0 * b1],
            [c1 * a2 - a1 * c2, a0 * c2 - c0 * a2, c0 * a1 - a0 * c1],
            [a1 * b2 - b1 * a2, b0 * a2 - a0 * b2, a0 * b1 - b0 * a1],
        ]
    )
    p = img @ adj[:, :2].T + adj[:, 2]
    w = p[:, 2:3]
    if not np.all(np.abs(w) > 1e-12):
        return None
    return p[:, :2] / w


def circle_plane_error(
    ring_img: np.ndarray, radii: np.ndarray, k: np.ndarray, r: np.ndarray, t: np.ndarray
) -> float:
    """Mean squared distance (m^2) of image points, mapped into the plane z = 0 of the pose (R, t),
    from their circles (``radii``, m); inf when the plane is lost. For comparing poses at one
    distance it ranks like the reprojection error, at a fraction of the cost."""
    plane = plane_points(ring_img, k, r, t)
    if plane is None:
        return math.inf
    d = np.hypot(plane[:, 0], plane[:, 1]) - radii
    return float(d @ d) / len(d)


class CircleFit(NamedTuple):
    """A pose fitted to ring points and fixed points (``circle_fit``)."""

    model: np.ndarray  # (n, 3) model points in {P}: the circle ones as last assigned, then the fixed
    img: np.ndarray  # (n, 2) image points in the same order
    r: np.ndarray
    t: np.ndarray
    rows: np.ndarray  # the model points as ``model_rows``
    offsets: np.ndarray  # the image points as ``image_offsets``
    info: np.ndarray | None  # J^T J of the last Gauss-Newton step (at the pose before it)


def circle_fit(
    img: np.ndarray,
    radii: np.ndarray,
    fixed_model: np.ndarray,
    k: np.ndarray,
    r: np.ndarray,
    t: np.ndarray,
    iterations: int,
    plane: np.ndarray | None = None,
) -> CircleFit | None:
    """Pose from image points on concentric circles of the plane z = 0 (the first ``len(radii)``
    rows of ``img``; ``radii`` in m, one per point) and image points of known model points (the
    other rows, ``fixed_model``), by alternating the assignment of each circle point to the circle
    point nearest to it in the plane (a circle's points have no identity) with a Gauss-Newton step;
    ``iterations`` 0: the assignment alone. ``plane``: the circle points already mapped into the
    plane of the start pose (``plane_points``), if at hand. None when the plane is lost."""
    n = len(radii)
    ring_img = img[:n]
    rows = np.empty((4, len(img)))
    rows[2, :n] = 0.0
    rows[:3, n:] = fixed_model.T
    rows[3] = 1.0
    offsets = image_offsets(img, k)
    info = None
    for i in range(max(iterations, 1)):
        if i > 0 or plane is None:
            plane = plane_points(ring_img, k, r, t)
            if plane is None:
                return None
        scale = radii / np.maximum(np.hypot(plane[:, 0], plane[:, 1]), 1e-12)
        np.multiply(plane[:, 0], scale, out=rows[0, :n])
        np.multiply(plane[:, 1], scale, out=rows[1, :n])
        if iterations > 0:
            out = reprojection_rows(rows, offsets, k, r, t)
            if out is None:
                break
            stepped = gauss_newton_step(out[0], out[1], r, t)
            if stepped is None:
                break
            r, t = stepped
            info = out[1] @ out[1].T
    return CircleFit(rows[:3].T, img, r, t, rows, offsets, info)


def circle_icp(
    ring_img: np.ndarray,
    radii: np.ndarray,
    fixed_model: np.ndarray,
    fixed_img: np.ndarray,
    k: np.ndarray,
    r: np.ndarray,
    t: np.ndarray,
    iterations: int,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray] | None:
    """``circle_fit``'s model points (circle ones, then fixed ones), image points in the same
    order, R and t."""
    img = np.vstack([ring_img, fixed_img]) if len(fixed_img) else ring_img
    out = circle_fit(img, radii, fixed_model, k, r, t, iterations)
    return None if out is None else (out.model, out.img, out.r, out.t)


def circle_poses(
    ellipse: tuple[Sequence[float], Sequence[float], float], k: np.ndarray, radius_m: float
) -> list[tuple[np.ndarray, np.ndarray]]:
    """The two poses (R, t) of a circle of ``radius_m`` in the plane z = 0 whose image is
    ``ellipse`` (cv2.fitEllipse's centre, full axes and angle in degrees; undistorted pixels),
    from the eigen-decomposition of the cone through the ellipse (Chen, Wu, Wada 2004). Both have
    the plane's z axis pointing away from the camera; the rotation about it is arbitrary (the x
    axis is the camera's x projected onto the plane). Empty when the conic is not an ellipse in
    front of the camera."""
    (ex, ey), (a, b), ang = ellipse
    th = math.radians(ang)
    cth, sth = math.cos(th), math.sin(th)
    fx, fy, cx, cy = float(k[0, 0]), float(k[1, 1]), float(k[0, 2]), float(k[1, 2])
    ia, ib = 4.0 / (a * a), 4.0 / (b * b)
    m00 = ia * cth * cth + ib * sth * sth
    m01 = (ia - ib) * cth * sth
    m11 = ia * sth * sth + ib * cth * cth
    # the ellipse as a conic matrix in pixels, then in normalised camera coordinates (K^T Q K)
    q00, q01, q11 = m00 * fx * fx, m01 * fx * fy, m11 * fy * fy
    q02 = fx * (m00 * (cx - ex) + m01 * (cy - ey))
    q12 = fy * (m01 * (cx - ex) + m11 * (cy - ey))
    dx, dy = cx - ex, cy - ey
    q22 = m00 * dx * dx + 2 * m01 * dx * dy + m11 * dy * dy - 1.0
    q = np.array([[q00, q01, q02], [q01, q11, q12], [q02, q12, q22]])
    ok, lam, vec = cv2.eigen(q)  # descending, rows are eigenvectors
    if not ok:
        return []
    l1, l2, l3 = lam.ravel().tolist()
    rows = vec.tolist()
    if l2 < 0:  # the conic's sign is arbitrary: make two eigenvalues positive
        l1, l2, l3, rows = -l3, -l2, -l1, rows[::-1]
    if not (l3 < 0 < l2 <= l1):
        return []
    (e10, e11, e12), (e30, e31, e32) = rows[0], rows[2]
    # the two normals and centre directions: e1, e3 mixed with the signs of the two solutions
    # (3-vectors on Python floats: numpy's call overhead would cost more than the arithmetic)
    g = math.sqrt((l1 - l2) / (l1 - l3))
    h = math.sqrt((l2 - l3) / (l1 - l3))
    ha, hb = 0.5 * a, 0.5 * b
    # the axis ends as rays; their distance from the centre on the plane n.X = 1 scales the pose
    ends = (
        (ex + ha * cth, ey + ha * sth), (ex - ha * cth, ey - ha * sth), (ex - hb * sth, ey + hb * cth),
        (ex + hb * sth, ey - hb * cth),
    )  # fmt: skip
    rays = [((u - cx) / fx, (v - cy) / fy) for u, v in ends]
    out = []
    for s2 in (1.0, -1.0):
        gn, gd, hd = s2 * g, s2 * (l3 / l2) * g, (l1 / l2) * h
        n0, n1, n2 = gn * e10 - h * e30, gn * e11 - h * e31, gn * e12 - h * e32
        d0, d1, d2 = gd * e10 - hd * e30, gd * e11 - hd * e31, gd * e12 - hd * e32
        if d2 < 0:
            d0, d1, d2 = -d0, -d1, -d2
        nd = n0 * d0 + n1 * d1 + n2 * d2
        if nd < 0:
            n0, n1, n2, nd = -n0, -n1, -n2, -nd
        c0, c1, c2 = d0 / nd, d1 / nd, d2 / nd  # the centre on the plane n.X = 1
        rho1 = 0.0
        for rx, ry in rays:
            w = n0 * rx + n1 * ry + n2
            rho1 += math.sqrt((rx / w - c0) ** 2 + (ry / w - c1) ** 2 + (1.0 / w - c2) ** 2)
        scale = radius_m / (0.25 * rho1)
        t = np.array([c0 * scale, c1 * scale, c2 * scale])
        x0, x1, x2 = 1.0 - n0 * n0, -n0 * n1, -n0 * n2
        s = 1.0 / math.sqrt(x0 * x0 + x1 * x1 + x2 * x2)
        x0, x1, x2 = x0 * s, x1 * s, x2 * s
        r = np.array([[x0, n1 * x2 - n2 * x1, n0], [x1, n2 * x0 - n0 * x2, n1], [x2, n0 * x1 - n1 * x0, n2]])
        out.append((r, t))
    return out


def mean_sq_reprojection(model: np.ndarray, img: np.ndarray, k: np.ndarray, r: np.ndarray, t: np.ndarray) -> float:
    """Mean squared reprojection error (px^2) of model points under the pose (R, t)."""
    pc = model @ r.T + t
    z = np.maximum(pc[:, 2], 1e-9)
    du = k[0, 0] * pc[:, 0] / z + k[0, 2] - img[:, 0]
    dv = k[1, 1] * pc[:, 1] / z + k[1, 2] - img[:, 1]
    return float(np.mean(du * du + dv * dv))


def exp_so3(w: np.ndarray) -> np.ndarray:
    """Rotation matrix of the rotation vector ``w`` (Rodrigues' formula)."""
    angle = float(np.linalg.norm(w))
    if angle < 1e-12:
        return np.eye(3)
    a = w / angle
    kx = np.array([[0.0, -a[2], a[1]], [a[2], 0.0, -a[0]], [-a[1], a[0], 0.0]])
    return np.eye(3) + math.sin(angle) * kx + (1.0 - math.cos(angle)) * (kx @ kx)


def refine_quad_edges(gray: np.ndarray, poly: np.ndarray) -> np.ndarray | None:
    """Sub-pixel corners of a bright quadrangle on a dark surround: along each side, the mid-level
    crossing of the gray profile across the edge (which blur, being symmetric, does not move) at a
    dozen places, a line through them, and the corners where the lines meet. None when a side has
    no clear edge."""
    n_side, half = 12, 0.05  # samples per side; profile half-length as a fraction of the side
    p = np.asarray(poly, np.float64)
    centre = p.mean(axis=0)
    lines = []
    for i in range(4):
        a, b = p[i], p[(i + 1) % 4]
        d = b - a
        length = float(np.hypot(d[0], d[1]))
        if length < 8.0:
            return None
        u = d / length
        nrm = np.array([-u[1], u[0]])
        if np.dot(nrm, centre - a) > 0:
            nrm = -nrm  # pointing out of the quadrangle
        r = max(2.0, half * length)
        steps = np.linspace(-r, r, int(4 * r) + 1)
        s = np.linspace(0.15, 0.85, n_side)
        base = a + s[:, None] * d
        pts = base[:, None, :] + steps[None, :, None] * nrm
        prof = cv2.remap(
            gray, pts[..., 0].astype(np.float32), pts[..., 1].astype(np.float32), cv2.INTER_LINEAR,
            borderMode=cv2.BORDER_REPLICATE,
        ).astype(np.float64)  # fmt: skip
        lo, hi = prof.min(axis=1), prof.max(axis=1)
        mid = 0.5 * (lo + hi)
        good = (hi - lo) > 20.0
        found = []
        for k in np.flatnonzero(good):
            row = prof[k]
            above = row >= mid[k]
            # the last light-to-dark change going outwards: the square's own edge
            idx = np.flatnonzero(above[:-1] & ~above[1:])
            if len(idx) == 0:
                continue
            j = idx[-1]
            f = (row[j] - mid[k]) / max(row[j] - row[j + 1], 1e-9)
            found.append(base[k] + (steps[j] + f * (steps[1] - steps[0])) * nrm)
        if len(found) < 4:
            return None
        q = np.array(found)
        m = q.mean(axis=0)
        _, _, vt = np.linalg.svd(q - m)
        lines.append((m, vt[0]))
    corners = []
    for i in range(4):
        (m1, d1), (m2, d2) = lines[i - 1], lines[i]
        a_mat = np.column_stack([d1, -d2])
        if abs(np.linalg.det(a_mat)) < 1e-6:
            return None
        t = np.linalg.solve(a_mat, m2 - m1)
        corners.append(m1 + t[0] * d1)
    out = np.array(corners)
    if np.max(np.linalg.norm(out - p, axis=1)) > 0.15 * np.sqrt(abs(cv2.contourArea(p.astype(np.float32)))):
        return None  # moved too far: the edges found are not this quadrangle's
    return out


class RoiFrame:
    """Pixels of a (possibly enlarged) ROI <-> pixels of the full image (pixel centres aligned)."""

    def __init__(self, offset: np.ndarray, scale: float) -> None:
        self.offset = offset
        self.scale = scale
        self._shift = offset + (0.5 / scale - 0.5)
        self.shift: tuple[float, float] = (float(self._shift[0]), float(self._shift[1]))

    def to_full(self, pts: np.ndarray) -> np.ndarray:
        return pts / self.scale + self._shift

    def to_roi(self, pts: np.ndarray) -> np.ndarray:
        return (pts - self._shift) * self.scale


def ippe_oriented(
    model: np.ndarray, pts: np.ndarray, k: np.ndarray
) -> tuple[bool, np.ndarray, np.ndarray, np.ndarray]:
    """IPPE on a closed outline whose traversal direction in the image is unknown.

    Both orderings (as found, and mirrored about the first point) and both IPPE solutions of each
    are tried; the tag must face the camera. A small planar target has two poses of nearly equal
    residual (the normal reflected about the line of sight); when the residuals are within a factor
    of 2, the pose facing the camera more squarely is taken, as a downward camera sees the deck from
    above. Returns ok, rvec, tvec and the points in model order.
    """
    n = len(pts)
    mirror = np.r_[1, 0, np.arange(n - 1, 1, -1)] if n == 12 else np.r_[0, np.arange(n - 1, 0, -1)]
    sols = []
    for cand in (pts, pts[mirror]):
        ok, rvecs, tvecs, errs = cv2.solvePnPGeneric(model, cand, k, None, flags=cv2.SOLVEPNP_IPPE)
        if not ok:
            continue
        for rvec, tvec, err in zip(rvecs, tvecs, np.ravel(errs), strict=True):
            facing = cv2.Rodrigues(rvec)[0][2, 2]
            if tvec[2, 0] > 0 and facing > 0.0:
                sols.append((float(err), float(facing), rvec, tvec, cand))
    if not sols:
        return False, np.zeros((3, 1)), np.zeros((3, 1)), pts
    sols.sort(key=lambda x: x[0])
    best = sols[0]
    for other in sols[1:]:
        if other[0] < 2.0 * max(best[0], 0.3) and other[1] > best[1]:
            best = other
    return True, best[2], best[3], best[4]
