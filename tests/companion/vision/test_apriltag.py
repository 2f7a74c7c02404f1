import numpy as np

from companion.messages import DetectionMethod
from companion.vision.apriltag import AprilTagDetector, make_detector
from companion.vision.calibration import CameraCalibration
from companion.vision.config import VisionConfig
from companion.vision.detector import TagDetector
from tests.companion.vision.conftest import make_platform, make_truth, true_t_cam


def test_apriltag_pad_detected_with_position_and_yaw(april_renderer):
    det = AprilTagDetector(VisionConfig(), CameraCalibration())
    plat = make_platform((0.0, 0.0), heading=0.5)
    truth = make_truth([0.4, -0.3, -5.0], (0.1, 0.05, 0.0))
    d = det.detect(april_renderer.render(truth, plat, 0.0, gain=1.0), 1.0, 2)
    assert d is not None and d.method is DetectionMethod.APRILTAG
    true = true_t_cam(april_renderer, truth, plat)
    assert np.linalg.norm(d.t_cam_m - true) / np.linalg.norm(true) < 0.01
    # camera x = body right = east at yaw 0, so the platform's heading (0.5 rad from north)
    # appears in the image plane as the angle of {P} x in camera axes
    r_wc, _ = april_renderer.camera_pose(truth)
    x_p_cam = r_wc.T @ np.array([np.cos(0.5), np.sin(0.5), 0.0])
    assert abs(np.angle(np.exp(1j * (d.yaw_cam_rad - np.arctan2(x_p_cam[1], x_p_cam[0]))))) < 0.05
    assert set(d.stage_ms) == {"detect", "pnp", "total"}


def test_ring_tag_is_not_an_apriltag(renderer):
    det = AprilTagDetector(VisionConfig(), CameraCalibration())
    truth = make_truth([0.0, 0.0, -4.0])
    assert det.detect(renderer.render(truth, make_platform(), 0.0), 0.0, 0) is None


def test_config_chooses_the_detector():
    assert isinstance(make_detector(VisionConfig(detector="apriltag"), CameraCalibration()), AprilTagDetector)
    assert isinstance(make_detector(VisionConfig(), CameraCalibration()), TagDetector)
