"""AprilTag 36h11 as a second tag detector (OpenCV's ArUco module), behind TagDetector's interface.

The tag is ``apriltag_size_m`` across its black border's outer edge, centred on the pad, the top of
the print towards the platform's heading ({P} +x). Only the configured id is accepted. The pose is
solved with IPPE_SQUARE on the four corners, refined by LM; the covariance is the reprojection one
of companion.vision.detector plus the same kind of range-scaled term. Stages: detect, pnp, total.
"""

from __future__ import annotations

import math
import time

import cv2
import numpy as np

from companion.messages import DetectionMethod, TagDetection
from companion.vision.calibration import CameraCalibration
from companion.vision.config import VisionConfig
from companion.vision.detector import SIGMA_FLOOR_PX, to_gray
from companion.vision.tag import TagGeometry

RANGE_SIGMA_APRILTAG = (0.003, 0.012)  # lateral, along the line of sight (fraction of the range)


class AprilTagDetector:
    """``detect(image, t_s, seq) -> TagDetection | None`` with method "apriltag"."""

    def __init__(self, vision_cfg: VisionConfig, calib: CameraCalibration, geometry: TagGeometry | None = None):
        self.cfg = vision_cfg
        self.calib = calib
        self.geometry = geometry or TagGeometry.from_config(vision_cfg)
        dictionary = cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_APRILTAG_36h11)
        params = cv2.aruco.DetectorParameters()
        params.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_SUBPIX
        self._detector = cv2.aruco.ArucoDetector(dictionary, params)
        # the print as seen from above in IPPE_SQUARE's order: (-s/2, s/2), (s/2, s/2), (s/2, -s/2),
        # (-s/2, -s/2) in the tag's own axes; ArUco returns top-left, top-right, bottom-right,
        # bottom-left of the print, so the tag's own x is the print's right and its y the print's up
        half = 0.5 * self.geometry.apriltag_m
        self._model_square = np.array([[-half, half, 0], [half, half, 0], [half, -half, 0], [-half, -half, 0]])
        self.last_stage_ms: dict[str, float] = {}

    def detect(self, image: np.ndarray, t_s: float, seq: int) -> TagDetection | None:
        t_total = time.perf_counter()
        gray = to_gray(image)
        h, w = gray.shape
        calib = self.calib if (w, h) == (self.calib.width, self.calib.height) else self.calib.scaled_to(w, h)
        t0 = time.perf_counter()
        corners, ids, _ = self._detector.detectMarkers(gray)
        ms = {"detect": (time.perf_counter() - t0) * 1e3, "pnp": 0.0, "total": 0.0}
        result = None
        if ids is not None:
            for c, i in zip(corners, ids.ravel(), strict=True):
                if int(i) != self.cfg.apriltag_id:
                    continue
                t0 = time.perf_counter()
                result = self._pose(c.reshape(4, 2).astype(np.float64), calib)
                ms["pnp"] = (time.perf_counter() - t0) * 1e3
                break
        ms["total"] = (time.perf_counter() - t_total) * 1e3
        self.last_stage_ms = ms
        if result is None:
            return None
        t_cam, cov, yaw = result
        return TagDetection(
            t_s=t_s, seq=seq, method=DetectionMethod.APRILTAG, t_cam_m=t_cam, cov_cam_m2=cov,
            yaw_cam_rad=yaw, stage_ms=ms,
        )  # fmt: skip

    def _pose(self, img: np.ndarray, calib: CameraCalibration) -> tuple[np.ndarray, np.ndarray, float] | None:
        pts = img
        if calib.has_distortion:
            pts = cv2.undistortPoints(img.reshape(-1, 1, 2), calib.k, calib.dist, P=calib.k).reshape(-1, 2)
        k = calib.k
        ok, rvec, tvec = cv2.solvePnP(self._model_square, pts, k, None, flags=cv2.SOLVEPNP_IPPE_SQUARE)
        if not ok or tvec[2, 0] <= 0:
            return None
        rvec, tvec = cv2.solvePnPRefineLM(self._model_square, pts, k, None, rvec, tvec)
        proj, jac = cv2.projectPoints(self._model_square, rvec, tvec, k, None)
        res = proj.reshape(-1, 2) - pts
        sigma2 = max(float(np.sum(res**2)) / 2.0, SIGMA_FLOOR_PX**2)
        j = jac[:, :6]
        info = j.T @ j + 1e-9 * np.eye(6)
        cov: np.ndarray = sigma2 * np.linalg.inv(info)[3:, 3:]
        t = tvec.reshape(3).copy()
        rng_m = float(np.linalg.norm(t))
        u = t / rng_m
        los = np.outer(u, u)
        s_lat, s_los = RANGE_SIGMA_APRILTAG
        cov = 0.5 * (cov + cov.T) + (s_lat * rng_m) ** 2 * (np.eye(3) - los) + (s_los * rng_m) ** 2 * los
        r = cv2.Rodrigues(rvec)[0]
        # {P} +x is the print's top, i.e. the tag model's +y axis
        yaw = math.atan2(r[1, 1], r[0, 1])
        return t, cov, yaw


def make_detector(vision_cfg: VisionConfig, calib: CameraCalibration) -> object:
    """The configured detector (``vision.detector``: tag | apriltag)."""
    if vision_cfg.detector == "apriltag":
        return AprilTagDetector(vision_cfg, calib)
    from companion.vision.detector import TagDetector

    return TagDetector(vision_cfg, calib)
