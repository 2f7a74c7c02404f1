"""The paper's tag detector (Falanga et al. 2017, Sec. II-B, Algorithm 1), with OpenCV.

1. threshold: the frame, halved (pyrDown), is thresholded against its local mean (51 px block):
   a pixel is black when clearly darker than its surroundings. Uniform areas, such as the inside of
   the white square even at close range, stay white; the dark pad border, ring and cross turn black.
2. quadrangle: white regions with holes; candidates are convex quadrangles (or regions cut by the
   image border: the tag partly out of view) clearly brighter than the pad around them, largest
   first, those holding a white region inside a hole (the inner disk in the ring) before the others;
   last, white elliptical disks holding a cross-sized hole (the ring's inner disk, when the square
   and the ring are cut by the image border).
3. circle: in the candidate at full resolution (enlarged twice below 90 px; an Otsu threshold
   inside the candidate puts the edges at the mid level between white and black; if that fails on a
   small candidate, a threshold against the local mean), the ring: a dark ellipse holding a white
   ellipse holding the dark cross (or, blurred, 2 to 4 white pieces that the cross cuts the disk
   into). The ring's two boundaries, sampled as polygons of 32 corners, are matched to the circles of
   radius 0.5 and 0.4 m by assigning each corner to the nearest circle point (a circle's points have
   no identity) and a Gauss-Newton pose step (ICP_ITERATIONS times), from the two poses of the
   circle whose image is the outer boundary's ellipse (fitted to the whole outline; closed form,
   fitting.circle_poses); the one whose assignment fits better is kept, and the cross corners join
   the fit once it has fixed the plane.
4. cross: the 12 corners of the cross outline (sub-pixel), its 4 inner corners at (±0.06, ±0.06);
   used alone when the circle is not whole (then checked against the tag's pattern around it), and
   with the circle when both are seen.
5. quad: the 4 corners of the white square, fitted to its edges, accepted only when the gray levels
   at 25 points of the tag's pattern (light corners and gaps, dark ring and cross) match, so that
   white decoys are rejected.
6. pnp: geometric verification of the fitted pose on all model/image correspondences (a candidate
   with less than 80 % of its points reprojected within ``ransac_reproj_px``, a residual above
   2.5 px or a tag not facing the camera is rejected; a RANSAC homography would find the same
   consensus at several times the cost), then the pose refined on the inliers. Covariance of the
   tag centre in the camera frame: the reprojection one, sigma^2 (J^T J)^-1 with sigma from the
   residuals (at least 0.3 px; for the circle with every point an inlier, J of the fit's last step),
   plus a range-scaled term (RANGE_SIGMA, lateral and along the line
   of sight) calibrated on the rendered evaluation set, whose errors come mostly from blur and
   threshold biases the residuals do not show.

Frames: image pixels, camera optical frame (x right, y down, z along the axis), tag frame {P}
(CONTRACTS.md). Pure and synchronous: ``detect(image, t_s, seq)`` does no IO and keeps no state
between frames (only the calibration scaled to the image size is cached).
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from typing import Any, NamedTuple

import cv2
import numpy as np
import numpy.ma  # np.median imports it on its first call: 8 ms of the first detection

from companion.messages import DetectionMethod, TagDetection
from companion.vision import fitting as fit
from companion.vision.calibration import CameraCalibration
from companion.vision.config import VisionConfig
from companion.vision.tag import TagGeometry

DOWNSAMPLE = 2
BLOCK_PX = 51  # adaptive threshold block on the halved image (102 px at full resolution)
DARK_MARGIN = 16  # gray levels darker than the local mean to count as black
MIN_INLIER_FRAC = 0.8
MAX_RMS_PX = 2.5
SIGMA_FLOOR_PX = 0.3
CHECK_RMS_PX = 0.8  # circle fits looser than this are also checked by a RANSAC homography
CIRCLE_POINTS = 32  # per ring boundary
ICP_ITERATIONS = 1  # ring fit re-assignments; a second one: 0.208 -> 0.195 % median error (eval seed 1), ~0.04 ms
MAX_CANDIDATES = 8
LOCAL_RETRY_MAX_FRAC = 1.0 / 16.0  # retry with a local threshold only for candidates this small
# candidates smaller than this (full-resolution px) are searched at 2x; at 120, the median error on
# the evaluation set (seed 1) was 0.189 instead of 0.196 % of the range, for ~0.02 ms more a frame
UPSAMPLE_BELOW_PX = 90
HALVE_ABOVE_PX = 400  # and larger than this at half resolution
# the range-scaled part of the covariance (1 sigma, fraction of the range): lateral, along the line
# of sight; calibrated on the evaluation set (benchmarks/vision_eval.md), where the errors are
# dominated by blur and threshold biases that the reprojection residuals do not show
RANGE_SIGMA = {"circle": (0.0015, 0.004), "cross": (0.002, 0.008), "quad": (0.003, 0.012)}

_EYE3 = np.eye(3)
_NONE3 = np.zeros((0, 3))
_NEXT12 = np.r_[1:12, 0]  # the next and the previous corner of a 12-gon
_PREV12 = np.r_[11, 0:11]
_ROLL12 = [np.roll(np.arange(12), -s) for s in range(12)]  # the 12 corners from corner s on

STAGES = ("threshold", "quadrangle", "circle", "cross", "pnp", "total")


def _ms(t0: float) -> float:
    return (time.perf_counter() - t0) * 1e3


def to_gray(image: np.ndarray) -> np.ndarray:
    """A uint8 single-channel view of ``image`` (gray, BGR or BGRA)."""
    if image.ndim == 3 and image.shape[2] == 1:
        image = image[:, :, 0]
    if image.ndim == 3:
        code = cv2.COLOR_BGRA2GRAY if image.shape[2] == 4 else cv2.COLOR_BGR2GRAY
        image = cv2.cvtColor(image, code)
    if image.dtype != np.uint8:
        if image.dtype == np.uint16:
            image = (image >> 8).astype(np.uint8)
        else:
            image = np.clip(image, 0, 255).astype(np.uint8)
    return image


def _touches_border(pts: np.ndarray, w: int, h: int, margin: float = 1.5) -> bool:
    (x0, y0), (x1, y1) = pts.min(axis=0).tolist(), pts.max(axis=0).tolist()
    return x0 <= margin or y0 <= margin or x1 >= w - 1 - margin or y1 >= h - 1 - margin


def _roi_touches_border(c: np.ndarray, frame: fit.RoiFrame, w: int, h: int, margin: float = 1.5) -> bool:
    """``_touches_border`` of an integer ROI contour mapped to the full image (the map is a shift
    and a scale, so the bounding box maps to the bounding box)."""
    x, y, bw, bh = cv2.boundingRect(c)
    s, (ox, oy) = frame.scale, frame.shift
    return (
        x / s + ox <= margin
        or y / s + oy <= margin
        or (x + bw - 1) / s + ox >= w - 1 - margin
        or (y + bh - 1) / s + oy >= h - 1 - margin
    )


def _ellipse_fill(contour: np.ndarray) -> tuple[float, tuple]:
    """How well a contour fills its fitted ellipse (1 = an ellipse) and the ellipse."""
    ell = cv2.fitEllipseDirect(contour)
    (_, _), (a, b), _ = ell
    area_e = math.pi * a * b / 4.0
    return (abs(cv2.contourArea(contour)) / area_e if area_e > 0 else 0.0), ell


def _sample(contour: np.ndarray, n: int) -> np.ndarray:
    pts = contour.reshape(-1, 2)
    m = len(pts)
    if m <= n:
        return pts.astype(np.float64)
    return pts[(np.arange(n) * m) // n].astype(np.float64)  # evenly along the outline


class _Ring(NamedTuple):
    """The ring found in a candidate: its boundaries (full-image pixels; ``inner`` None when the
    blurred cross joins the ring), the outer one's ellipse (cv2.fitEllipse form, full-image
    pixels) and its area in ROI pixels."""

    outer: np.ndarray
    inner: np.ndarray | None
    ellipse: tuple[Sequence[float], Sequence[float], float]
    area_roi_px2: float


class TagDetector:
    """Algorithm 1 on gray frames; ``detect`` returns the tag centre in the camera frame or None."""

    def __init__(self, vision_cfg: VisionConfig, calib: CameraCalibration, geometry: TagGeometry | None = None):
        self.cfg = vision_cfg
        self.calib = calib
        self.geometry = geometry or TagGeometry.from_config(vision_cfg)
        self._around_kernel = np.ones((7, 7), np.uint8)  # 3 px of surround on the halved image
        self._dilate5 = np.ones((5, 5), np.uint8)
        self._calib_for: dict[tuple[int, int], CameraCalibration] = {}
        self._distorted: dict[int, bool] = {}  # has_distortion of the calibrations in use, by id
        self.last_stage_ms: dict[str, float] = {}
        g = self.geometry
        self._cross_model = g.cross_corners()
        self._cross_xy_t = np.ascontiguousarray(self._cross_model[:, :2].T)
        self._cross_sq = np.sum(self._cross_model[:, :2] ** 2, axis=1)
        self._radii_for: dict[tuple[int, int], np.ndarray] = {}
        self._square_model = g.square_corners()
        # points of the tag in {P} (x, y) with their colour, for checking a quadrangle's inside
        h = 0.5 * g.square_m
        c_w = 0.5 * (h + g.ring_outer_radius_m)  # between the ring and the square's edge
        r_ring = g.ring_outer_radius_m - 0.5 * g.ring_width_m
        r_gap = 0.5 * (g.ring_inner_radius_m + 0.5 * g.cross_length_m)
        ang = np.arange(8) * np.pi / 4
        white_pts = [(a * (h + g.ring_outer_radius_m / math.sqrt(2)) / 2, b * (h + g.ring_outer_radius_m
                      / math.sqrt(2)) / 2) for a in (-1, 1) for b in (-1, 1)]  # fmt: skip
        white_pts += [(a * c_w, 0.0) for a in (-1, 1)] + [(0.0, b * c_w) for b in (-1, 1)]
        white_pts += [(r_gap * math.cos(t), r_gap * math.sin(t)) for t in ang[1::2]]
        dark_pts = [(r_ring * math.cos(t), r_ring * math.sin(t)) for t in ang]
        arm = 0.25 * g.cross_length_m
        dark_pts += [(0.0, 0.0), (arm, 0.0), (-arm, 0.0), (0.0, arm), (0.0, -arm)]
        self._template_pts = np.array(white_pts + dark_pts, np.float32)
        self._template_white = np.array([True] * len(white_pts) + [False] * len(dark_pts))

    # ------------------------------------------------------------------ public
    def detect(self, image: np.ndarray, t_s: float, seq: int) -> TagDetection | None:
        """Detect the tag in ``image`` (gray or colour) captured at ``t_s``."""
        t_total = time.perf_counter()
        ms = dict.fromkeys(STAGES, 0.0)
        gray = to_gray(image)
        h, w = gray.shape
        calib = self._calibration(w, h)

        t0 = time.perf_counter()
        small = cv2.pyrDown(gray, dstsize=(w // DOWNSAMPLE, h // DOWNSAMPLE))
        binary = cv2.adaptiveThreshold(
            small, 255, cv2.ADAPTIVE_THRESH_MEAN_C, cv2.THRESH_BINARY, BLOCK_PX, DARK_MARGIN
        )
        ms["threshold"] = _ms(t0)

        t0 = time.perf_counter()
        candidates = self._quadrangles(small, binary)
        ms["quadrangle"] = _ms(t0)

        result = None
        tried = 0
        for contour, box in candidates:
            t0 = time.perf_counter()
            bright = self._brighter_than_pad(small, contour, box)
            ms["quadrangle"] += _ms(t0)
            if not bright:
                continue
            found = self._verify(gray, contour.astype(np.float64) * DOWNSAMPLE, calib, ms)
            if found is not None:
                result = found
                break
            tried += 1
            if tried == MAX_CANDIDATES:
                break
        ms["total"] = _ms(t_total)
        self.last_stage_ms = ms
        if result is None:
            return None
        method, rvec, tvec, cov = result
        yaw = math.nan
        if method in (DetectionMethod.CROSS, DetectionMethod.QUAD):
            r = cv2.Rodrigues(rvec)[0]
            # the tag is symmetric under quarter turns: the yaw is known modulo 90 degrees
            yaw = (math.atan2(r[1, 0], r[0, 0]) + math.pi / 4) % (math.pi / 2) - math.pi / 4
        return TagDetection(
            t_s=t_s,
            seq=seq,
            method=method,
            t_cam_m=tvec.reshape(3).copy(),
            cov_cam_m2=cov,
            yaw_cam_rad=yaw,
            stage_ms=ms,
        )

    # ------------------------------------------------------------------ stages
    def _calibration(self, w: int, h: int) -> CameraCalibration:
        if (w, h) == (self.calib.width, self.calib.height):
            return self.calib
        if (w, h) not in self._calib_for:
            self._calib_for[(w, h)] = self.calib.scaled_to(w, h)
        return self._calib_for[(w, h)]

    def _quadrangles(
        self, small: np.ndarray, binary: np.ndarray
    ) -> list[tuple[np.ndarray, tuple[int, int, int, int]]]:
        """White components that may be the tag's square (halved-image pixels) with their bounding
        boxes: those holding a white region inside a hole first, then largest first."""
        contours, hierarchy = cv2.findContours(binary, cv2.RETR_TREE, cv2.CHAIN_APPROX_SIMPLE)
        if hierarchy is None:
            return []
        hier_np = hierarchy[0]
        hier = hier_np.tolist()  # nested lists: element access on them is several times faster
        h, w = small.shape
        min_area = 0.5 * (self.cfg.min_tag_px / DOWNSAMPLE) ** 2
        side_min = 0.5 * self.cfg.min_tag_px / DOWNSAMPLE
        out: list[tuple[float, float, tuple[int, int, int, int], np.ndarray]] = []
        # only contours with something inside can hold the pattern (most are texture speckle); the
        # cheap tests (size, nesting, holes) come before the polygon and the brightness ones
        for i in np.flatnonzero(hier_np[:, 2] != -1).tolist():
            c = contours[i]
            x, y, bw, bh = cv2.boundingRect(c)
            if bw < side_min or bh < side_min or (bw >= w - 2 and bh >= h - 2):
                continue  # too small, or the ground's own outline around the whole frame
            depth, p = 0, hier[i][3]
            while p != -1:
                depth, p = depth + 1, hier[p][3]
            if depth % 2 == 1:
                continue  # a hole
            area = cv2.contourArea(c)
            if area < min_area:
                continue
            biggest_hole, nested = 0.0, 0.0
            j = hier[i][2]
            while j != -1:
                a_hole = cv2.contourArea(contours[j])
                biggest_hole = max(biggest_hole, a_hole)
                if hier[j][2] != -1 and a_hole > 0.2 * area:
                    nested = 1.0  # a hole holding white: the ring around the inner disk
                j = hier[j][0]
            if biggest_hole < 0.02 * area:
                continue
            cut = x <= 1 or y <= 1 or x + bw >= w - 1 or y + bh >= h - 1  # cut by the image border
            if not cut:
                poly = cv2.approxPolyDP(c, 0.04 * cv2.arcLength(c, True), True)
                if len(poly) != 4 or not cv2.isContourConvex(poly):
                    # not a quadrangle; it may be the ring's inner disk holding the cross (the
                    # square and ring cut by the image border): tried after the quadrangles, where
                    # the cross alone can give the pose
                    if not (len(c) >= 5 and 0.1 < biggest_hole / area < 0.5):
                        continue
                    fill, _ = _ellipse_fill(c)
                    if not 0.9 < fill < 1.1:
                        continue
                    nested = -1.0
            out.append((nested, area, (x, y, bw, bh), c))
        out.sort(key=lambda a: (-a[0], -a[1]))
        return [(c, box) for _, _, box, c in out]

    def _brighter_than_pad(self, small: np.ndarray, c: np.ndarray, box: tuple[int, int, int, int]) -> bool:
        """Whether the white region ``c`` (halved-image pixels, bounding box ``box``) is much brighter
        than a 3 px band around it, as the tag's white square is than the dark pad. Tested on the
        candidates in their order, only until one is verified (it costs a mask per candidate)."""
        h, w = small.shape
        x, y, bw, bh = box
        m = 3
        xa, ya = max(0, x - m), max(0, y - m)
        xb, yb = min(w, x + bw + m), min(h, y + bh + m)
        mask = np.zeros((yb - ya, xb - xa), np.uint8)
        cv2.drawContours(mask, [c], 0, 255, -1, offset=(-xa, -ya))
        around = cv2.subtract(cv2.dilate(mask, self._around_kernel), mask)
        if cv2.countNonZero(around) < 8:
            return False
        patch = small[ya:yb, xa:xb]
        return bool(cv2.mean(patch, mask)[0] >= 1.4 * cv2.mean(patch, around)[0])

    def _verify(
        self, gray: np.ndarray, contour: np.ndarray, calib: CameraCalibration, ms: dict[str, float]
    ) -> tuple[DetectionMethod, np.ndarray, np.ndarray, np.ndarray] | None:
        """Find the pattern inside one candidate at full resolution and solve its pose."""
        t0 = time.perf_counter()
        h, w = gray.shape
        x, y, bw, bh = cv2.boundingRect(contour.astype(np.int32))
        m = 4
        x0, y0 = max(0, x - m), max(0, y - m)
        x1, y1 = min(w, x + bw + m + DOWNSAMPLE), min(h, y + bh + m + DOWNSAMPLE)
        roi = gray[y0:y1, x0:x1]
        # a small tag is searched in its ROI enlarged twice (bilinear): its thin ring and cross
        # then stay apart in the binary image, and the outlines follow the edges to half a pixel
        # and a large one at half resolution, where its ring is still 5 px wide or more
        size = max(bw, bh)
        scale = 2.0 if size < UPSAMPLE_BELOW_PX else (0.5 if size > HALVE_ABOVE_PX else 1.0)
        frame = fit.RoiFrame(np.array([x0, y0], np.float64), scale)
        if scale > 1.0:
            roi = cv2.resize(roi, None, fx=scale, fy=scale, interpolation=cv2.INTER_LINEAR)
        elif scale < 1.0:
            roi = cv2.resize(roi, (roi.shape[1] // 2, roi.shape[0] // 2), interpolation=cv2.INTER_AREA)
        mask: np.ndarray = np.zeros(roi.shape, np.uint8)
        cv2.drawContours(mask, [np.round(frame.to_roi(contour)).astype(np.int32)], 0, 255, -1)
        mask = cv2.dilate(mask, self._dilate5)
        # Otsu's level from every other row and column (the same level to a gray step or two, at a
        # quarter of the pixels)
        values = roi[::2, ::2][mask[::2, ::2] > 0]
        if values.size < 16:
            return None
        level, _ = cv2.threshold(values.reshape(1, -1), 0, 255, cv2.THRESH_BINARY + cv2.THRESH_OTSU)
        _, binary = cv2.threshold(roi, level, 255, cv2.THRESH_BINARY)
        binary = cv2.bitwise_and(binary, mask)
        ms["circle"] += _ms(t0)
        found = self._pattern_pose(gray, binary, frame, calib, ms, cross_alone=True)
        if found is None and bw * bh < LOCAL_RETRY_MAX_FRAC * w * h:
            # motion blur and low exposure can join the thin ring to the white around it at one
            # global level; a threshold against the local mean (a block of about a sixth of the tag)
            # still separates it, and its edges stay symmetric about the ring's centre line
            t0 = time.perf_counter()
            block = int(np.clip(math.sqrt(max(bw * bh, 1)) * scale / 6.0, 5, 51)) | 1
            local = cv2.adaptiveThreshold(roi, 255, cv2.ADAPTIVE_THRESH_MEAN_C, cv2.THRESH_BINARY, block, 2)
            local = cv2.bitwise_and(local, mask)
            ms["circle"] += _ms(t0)
            found = self._pattern_pose(gray, local, frame, calib, ms, cross_alone=True)
        if found is not None:
            return found
        t0 = time.perf_counter()
        contours, hierarchy = cv2.findContours(binary, cv2.RETR_TREE, cv2.CHAIN_APPROX_NONE)
        hier = hierarchy[0].tolist() if hierarchy is not None else []
        quad = self._find_quad(gray, contours, hier, contour, w, h, frame)
        ms["quadrangle"] += _ms(t0)
        if quad is not None:
            return self._solve_points(DetectionMethod.QUAD, self._square_model, quad, calib, ms, time.perf_counter())
        return None

    def _pattern_pose(
        self, gray: np.ndarray, binary: np.ndarray, frame: fit.RoiFrame, calib: CameraCalibration,
        ms: dict[str, float], cross_alone: bool,
    ) -> tuple[DetectionMethod, np.ndarray, np.ndarray, np.ndarray] | None:  # fmt: skip
        """The ring (and cross) in one binary image of a candidate, and the pose from them; the cross
        alone only if ``cross_alone``, and only when the tag's pattern around it agrees."""
        t0 = time.perf_counter()
        h, w = gray.shape
        contours, hierarchy = cv2.findContours(binary, cv2.RETR_TREE, cv2.CHAIN_APPROX_NONE)
        if hierarchy is None:
            ms["circle"] += _ms(t0)
            return None
        hier = hierarchy[0].tolist()  # nested lists: element access on them is several times faster
        ring = self._find_ring(contours, hier, w, h, frame)
        ms["circle"] += _ms(t0)
        t0 = time.perf_counter()
        cross_img = self._find_cross(gray, contours, hier, w, h, frame, ring)
        ms["cross"] += _ms(t0)
        t0 = time.perf_counter()
        if ring is not None:
            return self._solve_circle(ring, cross_img, calib, ms, t0)
        if cross_img is not None and cross_alone:
            found = self._solve_points(DetectionMethod.CROSS, self._cross_model, cross_img, calib, ms, t0)
            if found is not None and self._pose_pattern_matches(found[1], found[2], binary, frame, calib):
                return found
        return None

    def _pose_pattern_matches(
        self, rvec: np.ndarray, tvec: np.ndarray, binary: np.ndarray, frame: fit.RoiFrame, calib: CameraCalibration
    ) -> bool:
        """Whether the template points of the tag that fall inside the binary ROI have the colour
        the tag has there (at least 10 of them, 85 %)."""
        pts3 = np.column_stack([self._template_pts, np.zeros(len(self._template_pts))]).astype(np.float64)
        uv, _ = cv2.projectPoints(pts3, rvec, tvec, calib.k, calib.dist)
        uv = frame.to_roi(uv.reshape(-1, 2))
        ix, iy = np.round(uv[:, 0]).astype(int), np.round(uv[:, 1]).astype(int)
        inside = (ix >= 0) & (iy >= 0) & (ix < binary.shape[1]) & (iy < binary.shape[0])
        if inside.sum() < 10:
            return False
        white = binary[iy[inside], ix[inside]] > 0
        return float(np.mean(white == self._template_white[inside])) >= 0.85

    # ------------------------------------------------------------------ pattern
    def _find_ring(
        self, contours: Any, hier: list[list[int]], w: int, h: int, frame: fit.RoiFrame
    ) -> _Ring | None:
        """The ring's outer and inner boundaries (full-image pixels) when the ring is whole; the inner
        one is None when the cross, blurred, joins the ring."""
        g = self.geometry
        cross_ratio = (2 * g.cross_length_m * g.cross_width_m - g.cross_width_m**2) / (
            math.pi * g.ring_inner_radius_m**2
        )
        best: _Ring | None = None
        for i, c in enumerate(contours):
            parent = hier[i][3]
            if parent == -1 or len(c) < 12 or hier[i][2] == -1:
                continue
            # a hole (odd depth) holding a white disk
            depth, p = 0, parent
            while p != -1:
                depth, p = depth + 1, hier[p][3]
            if depth % 2 != 1:
                continue
            a_out = cv2.contourArea(c)
            j = hier[i][2]
            inner, a_in, a_white, n_white = -1, 0.0, 0.0, 0
            while j != -1:
                a = cv2.contourArea(contours[j])
                a_white += a
                n_white += 1
                if a > a_in:
                    inner, a_in = j, a
                j = hier[j][0]
            whole_inner = inner >= 0 and len(contours[inner]) >= 12 and 0.45 < a_in / max(a_out, 1e-9) < 0.85
            split_inner = 2 <= n_white <= 4 and 0.25 < a_white / max(a_out, 1e-9) < 0.7
            if not (whole_inner or split_inner):
                continue  # anything else inside the ring is not the tag (tested before the fits)
            if _roi_touches_border(c, frame, w, h):
                continue
            fill_out, ell_out = _ellipse_fill(c)
            if not 0.93 < fill_out < 1.07:
                continue
            outer_pts = frame.to_full(c.reshape(-1, 2))
            inner_pts = None
            if whole_inner:
                k = hier[inner][2]
                a_cross = 0.0
                while k != -1:
                    a_cross = max(a_cross, cv2.contourArea(contours[k]))
                    k = hier[k][0]
                fill_in, _ = _ellipse_fill(contours[inner])
                if not (0.5 * cross_ratio < a_cross / max(a_in, 1e-9) < 1.8 * cross_ratio and 0.9 < fill_in < 1.1):
                    continue
                inner_pts = frame.to_full(contours[inner].reshape(-1, 2))
            else:
                # blurred, the cross touches the ring and splits the inner disk into 2 to 4 pieces:
                # their outlines away from the cross are arcs of the ring's inner edge
                (ecx, ecy), (ea, eb), eang = ell_out
                ca, sa = math.cos(math.radians(eang)), math.sin(math.radians(eang))
                arcs = []
                j = hier[i][2]
                while j != -1:
                    q = frame.to_full(contours[j].reshape(-1, 2).astype(np.float64))
                    dx = frame.to_roi(q) - (ecx, ecy)
                    along = (dx[:, 0] * ca + dx[:, 1] * sa) / (0.5 * ea)
                    across = (-dx[:, 0] * sa + dx[:, 1] * ca) / (0.5 * eb)
                    rho = np.hypot(along, across)
                    # the cross reaches 0.61 of the outer radius, the inner edge lies at 0.8
                    arcs.append(q[rho > 0.7])
                    j = hier[j][0]
                arc_pts = np.vstack(arcs)
                if len(arc_pts) >= 12:
                    inner_pts = arc_pts
            if inner_pts is None:
                # the contour of a hole runs on the white pixels around it, half a (ROI) pixel
                # outside the edge; with both boundaries the offsets cancel, with the outer one
                # alone it is moved back
                d = outer_pts - outer_pts.mean(axis=0)
                outer_pts = outer_pts - 0.5 / frame.scale * d / np.maximum(
                    np.linalg.norm(d, axis=1, keepdims=True), 1e-9
                )
            if best is None or a_out > best.area_roi_px2:
                # the outer boundary's ellipse in full-image pixels, for the circle's closed-form
                # poses (moved in with the outline when that was)
                (ecx, ecy), (ea, eb), eang = ell_out
                shrink = 0.0 if inner_pts is not None else 1.0
                centre = frame.to_full(np.array([ecx, ecy])).tolist()
                ell_full = ((centre[0], centre[1]), (ea / frame.scale - shrink / frame.scale,
                            eb / frame.scale - shrink / frame.scale), eang)  # fmt: skip
                best = _Ring(outer_pts, inner_pts, ell_full, a_out)
        return best

    def _find_cross(
        self,
        gray: np.ndarray,
        contours: Any,
        hier: list[list[int]],
        w: int,
        h: int,
        frame: fit.RoiFrame,
        ring: _Ring | None,
    ) -> np.ndarray | None:
        """The cross outline's 12 corners in model order (full-image pixels, sub-pixel), or None."""
        best = None
        max_area = math.inf
        if ring is not None:
            # the cross covers a sixth of the ring's outer disk: a hole over half of it (the ring
            # itself) is not the cross (areas in ROI pixels)
            max_area = 0.5 * ring.area_roi_px2
            ring_size_px = math.sqrt(ring.area_roi_px2) / frame.scale
            (cx, cy) = ring.ellipse[0]
        for i, c in enumerate(contours):
            if hier[i][3] == -1 or len(c) < 12:
                continue
            depth, p = 0, hier[i][3]
            while p != -1:
                depth, p = depth + 1, hier[p][3]
            if depth % 2 != 1:
                continue  # the cross is a hole in white
            area = cv2.contourArea(c)
            if (best is not None and area <= best[0]) or area > max_area:
                continue
            peri = cv2.arcLength(c, True)
            poly = cv2.approxPolyDP(c, max(0.8, 0.015 * peri), True).reshape(-1, 2).astype(np.float64)
            if len(poly) != 12:
                continue
            pts = frame.to_full(poly)
            if _touches_border(pts, w, h):
                continue
            if ring is not None:
                mx, my = pts.mean(axis=0).tolist()
                if math.hypot(mx - cx, my - cy) > 0.16 * ring_size_px:
                    continue  # not at the ring's centre (within a fifth of its size, 0.8 sqrt(area))
            # alternating convexity: every third corner is concave (the inner corners)
            d1 = pts[_NEXT12] - pts
            d0 = pts - pts[_PREV12]
            turn = (d0[:, 0] * d1[:, 1] - d0[:, 1] * d1[:, 0]) > 0
            n_pos = int(np.count_nonzero(turn))
            if n_pos not in (4, 8):
                continue
            concave = np.flatnonzero(turn) if n_pos == 4 else np.flatnonzero(~turn)
            if np.any(concave % 3 != concave[0] % 3):
                continue
            # model order starts two corners before an inner corner
            pts = pts[_ROLL12[(int(concave[0]) - 2) % 12]]
            best = (area, pts)
        if best is None:
            return None
        pts = best[1]
        sides = np.sort(np.hypot(*(pts[_NEXT12] - pts).T))
        side = 0.5 * (sides[5] + sides[6])  # the median of the 12
        win = int(max(1, min(5, side * 0.35)))
        refined = cv2.cornerSubPix(
            gray,
            pts.astype(np.float32).reshape(-1, 1, 2),
            (win, win),
            (-1, -1),
            (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 8, 0.03),
        )
        return refined.reshape(-1, 2).astype(np.float64)

    def _find_quad(
        self,
        gray: np.ndarray,
        contours: Any,
        hier: list[list[int]],
        candidate: np.ndarray,
        w: int,
        h: int,
        frame: fit.RoiFrame,
    ) -> np.ndarray | None:
        """The white square's 4 corners (full-image pixels), if it is whole and shows the tag's
        dark pattern inside. The outline is the largest white region of the full-resolution
        binary image, or, when blur has broken that one, the candidate's own (coarse) outline."""
        polys = []
        best_i, best_a = -1, 0.0
        for i, c in enumerate(contours):
            if hier[i][3] == -1:
                a = cv2.contourArea(c)
                if a > best_a:
                    best_i, best_a = i, a
        if best_i >= 0:
            c = contours[best_i]
            polys.append(frame.to_full(cv2.approxPolyDP(c, 0.04 * cv2.arcLength(c, True), True).reshape(-1, 2)))
        cand = candidate.astype(np.float32).reshape(-1, 1, 2)
        polys.append(cv2.approxPolyDP(cand, 0.04 * cv2.arcLength(cand, True), True).reshape(-1, 2))
        for poly in polys:
            poly = poly.astype(np.float64)
            if len(poly) != 4 or not cv2.isContourConvex(poly.astype(np.float32).reshape(-1, 1, 2)):
                continue
            if _touches_border(poly, w, h):
                continue
            refined = fit.refine_quad_edges(gray, poly)
            if refined is not None and self._pattern_matches(refined, gray):
                return refined
        return None

    def _pattern_matches(self, poly: np.ndarray, gray: np.ndarray) -> bool:
        """Whether the gray image inside the quadrangle ``poly`` (full-image pixels) shows the tag's
        pattern: light in the square's corners and between cross and ring, dark on the ring and the
        cross, each judged against the light and dark levels found at those points (so blur and
        exposure only shrink the contrast). The tag is symmetric under quarter turns, so the corner
        order does not matter."""
        signed = 0.5 * np.sum(poly[:, 0] * np.roll(poly[:, 1], -1) - np.roll(poly[:, 0], -1) * poly[:, 1])
        pts = poly if signed > 0 else poly[::-1]
        hmg = cv2.getPerspectiveTransform(self._square_model[:, :2].astype(np.float32), pts.astype(np.float32))
        uv = cv2.perspectiveTransform(self._template_pts.reshape(-1, 1, 2), hmg).reshape(-1, 2)
        ix = np.clip(np.round(uv[:, 0]).astype(int), 0, gray.shape[1] - 1)
        iy = np.clip(np.round(uv[:, 1]).astype(int), 0, gray.shape[0] - 1)
        g = gray[iy, ix].astype(np.float64)
        light = float(np.median(g[self._template_white]))
        dark = float(np.min(g[~self._template_white]))
        if light - dark < 20.0:
            return False  # no contrast: not a printed pattern
        # light points must be above the middle level, dark points clearly below the light one
        # (blur along the thin ring lifts it towards the middle, never above three quarters)
        ok = np.where(self._template_white, g > dark + 0.5 * (light - dark), g < dark + 0.75 * (light - dark))
        return float(np.mean(ok)) >= 0.9

    # ------------------------------------------------------------------ pose
    def _is_distorted(self, calib: CameraCalibration) -> bool:
        distorted = self._distorted.get(id(calib))
        if distorted is None:
            distorted = self._distorted[id(calib)] = calib.has_distortion
        return distorted

    def _undistort(self, pts: np.ndarray, calib: CameraCalibration) -> np.ndarray:
        if not self._is_distorted(calib):
            return pts
        out = cv2.undistortPoints(pts.reshape(-1, 1, 2), calib.k, calib.dist, P=calib.k)
        return out.reshape(-1, 2).astype(np.float64)

    def _solve_points(
        self,
        method: DetectionMethod,
        model: np.ndarray,
        img: np.ndarray,
        calib: CameraCalibration,
        ms: dict[str, float],
        t0: float,
    ) -> tuple[DetectionMethod, np.ndarray, np.ndarray, np.ndarray] | None:
        """PnP on point correspondences with RANSAC verification (more than 4 points)."""
        k = calib.k
        ok, rvec, tvec, pts = fit.ippe_oriented(model, self._undistort(img, calib), k)
        if not ok:
            ms["pnp"] += _ms(t0)
            return None
        rot, t = cv2.Rodrigues(rvec)[0], tvec.reshape(3)
        inliers = np.ones(len(pts), bool)
        if len(pts) > 4:
            rot, t, _ = fit.gauss_newton(model, pts, k, rot, t, 1)
            consensus = self._inliers(model, pts, k, rot, t)
            if consensus is None:
                ms["pnp"] += _ms(t0)
                return None
            inliers = consensus
        rot, t, _ = fit.gauss_newton(model[inliers], pts[inliers], k, rot, t, 2)
        out = self._finish(method, model[inliers], pts[inliers], k, rot, t)
        ms["pnp"] += _ms(t0)
        return out

    def _inliers(
        self, model: np.ndarray, img: np.ndarray, k: np.ndarray, r: np.ndarray, t: np.ndarray
    ) -> np.ndarray | None:
        """Geometric verification: the points the pose reprojects within ``ransac_reproj_px``, or
        None when they are fewer than MIN_INLIER_FRAC of all (the pose, fitted to every point,
        already is the consensus a RANSAC homography would find, at a tenth of the cost)."""
        out = fit.reprojection(model, img, k, r, t)
        if out is None:
            return None
        inl = fit.point_sq_errors(out[0]) < self.cfg.ransac_reproj_px**2
        return inl if inl.mean() >= MIN_INLIER_FRAC else None

    def _solve_circle(
        self,
        ring: _Ring,
        cross_img: np.ndarray | None,
        calib: CameraCalibration,
        ms: dict[str, float],
        t0: float,
    ) -> tuple[DetectionMethod, np.ndarray, np.ndarray, np.ndarray] | None:
        g = self.geometry
        k = calib.k
        outer = self._undistort(_sample(ring[0], CIRCLE_POINTS), calib)
        parts = [outer]
        if ring[1] is not None:
            parts.append(self._undistort(_sample(ring[1], CIRCLE_POINTS), calib))
        n_ring = sum(len(p) for p in parts)
        radii = self._radii(len(outer), n_ring - len(outer))
        if cross_img is not None:
            parts.append(self._undistort(cross_img, calib))
        pts = np.vstack(parts) if len(parts) > 1 else outer
        # the two poses of the circle whose image is the outer boundary's ellipse (they differ in
        # the plane's tilt); the ring's points mapped into each plane, the one where they lie closer
        # to their circles (through the perspective of the concentric inner circle) is kept (for
        # comparing poses at one distance this ranks like the reprojection error, at a fraction of
        # the cost); the cross corners are mapped with them
        best = None
        # the outer boundary's ellipse, fitted to the whole outline in the ring search (refitted to
        # the undistorted points under lens distortion)
        ellipse = ring.ellipse
        if self._is_distorted(calib):
            ellipse = cv2.fitEllipseDirect(outer.astype(np.float32))
        inits = fit.circle_poses(ellipse, k, g.ring_outer_radius_m)
        for rot, t in inits:
            if rot[2, 2] <= 0:
                continue
            plane = fit.plane_points(pts, k, rot, t)
            if plane is None:
                continue
            d = np.hypot(plane[:n_ring, 0], plane[:n_ring, 1]) - radii
            err = float(d @ d)
            if best is None or err < best[0]:
                best = (err, rot, t, plane)
        if best is None:
            ms["pnp"] += _ms(t0)
            return None
        _, rot, t, plane = best
        extra_model, fit_pts = _NONE3, pts[:n_ring]
        if cross_img is not None:
            # the circle fixes the plane; each cross corner takes the nearest model corner in it
            # (the smallest |m|^2 - 2 p.m), and the cross corners then take part in the
            # re-assignment steps
            nearest = np.argmin(self._cross_sq - 2.0 * (plane[n_ring:] @ self._cross_xy_t), axis=1)
            if len(set(nearest.tolist())) == len(nearest):
                extra_model, fit_pts = self._cross_model[nearest], pts
        fitted = fit.circle_fit(fit_pts, radii, extra_model, k, rot, t, ICP_ITERATIONS, plane[:n_ring])
        if fitted is None:
            ms["pnp"] += _ms(t0)
            return None
        return self._verify_circle(fitted, k, ms, t0)

    def _radii(self, n_outer: int, n_inner: int) -> np.ndarray:
        """The circle radius (m) of each ring point: ``n_outer`` on the outer boundary, then
        ``n_inner`` on the inner one (cached: the counts are nearly always CIRCLE_POINTS)."""
        radii = self._radii_for.get((n_outer, n_inner))
        if radii is None:
            g = self.geometry
            radii = np.concatenate([np.full(n_outer, g.ring_outer_radius_m), np.full(n_inner, g.ring_inner_radius_m)])
            self._radii_for[(n_outer, n_inner)] = radii
        return radii

    def _verify_circle(
        self, fitted: fit.CircleFit, k: np.ndarray, ms: dict[str, float], t0: float
    ) -> tuple[DetectionMethod, np.ndarray, np.ndarray, np.ndarray] | None:
        """Geometric verification of the circle fit, a last step on the inliers, the covariance
        (with the information matrix of the fit's last step when every point is an inlier: that
        step is small, and J^T J hardly changes over it)."""
        all_model, all_img, rot, t = fitted.model, fitted.img, fitted.r, fitted.t
        res = fit.residuals_rows(fitted.rows, fitted.offsets, k, rot, t)
        if res is None:
            ms["pnp"] += _ms(t0)
            return None
        sq = fit.point_sq_errors(res)
        inl = sq < self.cfg.ransac_reproj_px**2
        n_inl = int(np.count_nonzero(inl))
        if n_inl < MIN_INLIER_FRAC * len(sq):
            ms["pnp"] += _ms(t0)
            return None
        if float(sq.sum()) > CHECK_RMS_PX**2 * len(sq):
            # a loose fit (a ring decoy of other proportions can be fitted to 1.5 px): the RANSAC
            # homography on the fit's correspondences must agree too
            _, mask = cv2.findHomography(all_model[:, :2], all_img, cv2.RANSAC, self.cfg.ransac_reproj_px)
            if mask is None or mask.mean() < MIN_INLIER_FRAC:
                ms["pnp"] += _ms(t0)
                return None
        if n_inl < len(sq) or fitted.info is None:
            all_model, all_img = all_model[inl], all_img[inl]
            rot, t, _ = fit.gauss_newton(all_model, all_img, k, rot, t, 1)
            out = self._finish(DetectionMethod.CIRCLE, all_model, all_img, k, rot, t)
        else:
            out = self._covariance(DetectionMethod.CIRCLE, res, fitted.info, rot, t)
        ms["pnp"] += _ms(t0)
        return out

    def _finish(
        self,
        method: DetectionMethod,
        model: np.ndarray,
        img: np.ndarray,
        k: np.ndarray,
        rot: np.ndarray,
        t: np.ndarray,
        reproj: tuple[np.ndarray, np.ndarray] | None = None,
    ) -> tuple[DetectionMethod, np.ndarray, np.ndarray, np.ndarray] | None:
        """Verify the residual and orientation; covariance of the tag centre (camera frame, m^2).
        ``reproj``: fit.reprojection at this pose, if already computed. The Jacobian is over a
        rotation update on the left: the translation's marginal covariance does not depend on how
        the rotation is parametrised."""
        out = reproj if reproj is not None else fit.reprojection(model, img, k, rot, t)
        if out is None:
            return None
        res, j = out
        return self._covariance(method, res, j.T @ j, rot, t)

    def _covariance(
        self, method: DetectionMethod, res: np.ndarray, info: np.ndarray, rot: np.ndarray, t: np.ndarray
    ) -> tuple[DetectionMethod, np.ndarray, np.ndarray, np.ndarray] | None:
        """``_finish`` from the residuals (px) and the information matrix J^T J of the pose."""
        n = len(res) // 2
        sq = float(res @ res)
        rms = math.sqrt(sq / n)
        if rms > MAX_RMS_PX or t[2] <= 0 or rot[2, 2] <= 0.2:
            return None
        dof = max(1, 2 * n - 6)
        sigma2 = max(sq / dof, SIGMA_FLOOR_PX**2)
        info = info.copy()
        info.flat[::7] += 1e-9 * info.trace()  # the circle alone leaves the yaw free
        ok, inv = cv2.invert(info, flags=cv2.DECOMP_CHOLESKY)
        if not ok:
            return None
        cov = (0.5 * sigma2) * (inv[3:, 3:] + inv[3:, 3:].T)
        s_lat, s_los = RANGE_SIGMA[method.value]
        # + (s_lat r)^2 (I - u u^T) + (s_los r)^2 u u^T, u the line of sight: r^2 u u^T = t t^T
        cov = cov + (s_lat**2 * float(t @ t)) * _EYE3 + (s_los**2 - s_lat**2) * (t[:, None] * t)
        return method, cv2.Rodrigues(rot)[0], t.reshape(3, 1).copy(), cov
