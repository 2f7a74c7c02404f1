import cv2
import numpy as np
import pytest

from companion.messages import DetectionMethod
from companion.vision.calibration import CameraCalibration
from companion.vision.config import VisionConfig
from companion.vision.detector import STAGES, TagDetector
from tests.companion.vision.conftest import make_platform, make_truth, true_t_cam


@pytest.fixture(scope="module")
def detector():
    return TagDetector(VisionConfig(), CameraCalibration())


@pytest.mark.parametrize(
    "height_m, rpy, offset",
    [(2.0, (0.0, 0.0, 0.4), (0.0, 0.0)), (5.0, (0.2, -0.1, 1.0), (0.8, -0.5)),
     (9.0, (-0.3, 0.2, -2.0), (-1.5, 1.0)), (12.5, (0.05, 0.0, 0.0), (2.0, 2.0))],
)  # fmt: skip
def test_position_error_within_one_percent_of_range(renderer, detector, height_m, rpy, offset):
    plat = make_platform((0.5, -0.5))
    truth = make_truth([0.5 + offset[0], -0.5 + offset[1], -height_m], rpy, v=(1.0, 0.5, 0.0), w=(0.2, 0.1, 0.0))
    img = renderer.render(truth, plat, 0.0, gain=1.0)
    det = detector.detect(img, 3.25, 17)
    assert det is not None
    true = true_t_cam(renderer, truth, plat)
    assert np.linalg.norm(det.t_cam_m - true) / np.linalg.norm(true) < 0.01
    assert det.method is DetectionMethod.CIRCLE
    assert det.t_s == 3.25 and det.seq == 17
    assert set(det.stage_ms) == set(STAGES) and det.stage_ms["total"] > 0
    np.testing.assert_allclose(det.cov_cam_m2, det.cov_cam_m2.T)
    assert np.all(np.linalg.eigvalsh(det.cov_cam_m2) > 0)


def test_colour_image_gives_the_same_answer(renderer, detector):
    plat = make_platform()
    truth = make_truth([0.3, 0.2, -4.0])
    img = renderer.render(truth, plat, 0.0, gain=1.0)
    a = detector.detect(img, 0.0, 0)
    b = detector.detect(cv2.cvtColor(img, cv2.COLOR_GRAY2BGR), 0.0, 0)
    assert a is not None and b is not None
    np.testing.assert_allclose(a.t_cam_m, b.t_cam_m, atol=1e-6)


def test_no_platform_means_no_detection(renderer, detector):
    rng = np.random.default_rng(0)
    for d in renderer.decoys[:10]:
        truth = make_truth([d.x_m, d.y_m, -rng.uniform(2.0, 8.0)], (0.0, 0.0, rng.uniform(-3, 3)))
        assert detector.detect(renderer.render(truth, None, 0.0), 0.0, 0) is None


def test_blank_and_white_square_images_are_rejected(detector):
    assert detector.detect(np.zeros((480, 752), np.uint8), 0.0, 0) is None
    img = np.full((480, 752), 90, np.uint8)
    cv2.rectangle(img, (300, 150), (420, 270), 40, -1)
    cv2.rectangle(img, (310, 160), (410, 260), 230, -1)  # a white square on a dark pad, no pattern
    assert detector.detect(img, 0.0, 0) is None
    cv2.circle(img, (360, 210), 20, 20, -1)  # with a dark dot: still not the tag
    assert detector.detect(img, 0.0, 0) is None


def _tag_near_the_left_edge(renderer, detector, height_m: float, centre_px: float):
    """Detect the tag with its centre ``centre_px`` from the image's left edge, the vehicle
    ``height_m`` above the ground (image left = body left = west with the default mount); the
    detection and the true tag centre in the camera frame."""
    depth_m = height_m - 0.05 - 0.5
    truth = make_truth([0.0, (375.5 - centre_px) * depth_m / 420.0, -height_m])
    plat = make_platform((0.0, 0.0), heading=0.0)
    det = detector.detect(renderer.render(truth, plat, 0.0, gain=1.0), 0.0, 0)
    return det, true_t_cam(renderer, truth, plat)


def test_cross_used_when_the_ring_is_cut(renderer, detector):
    # the tag centre 85 px from the image's left edge at 1.95 m: the ring (108 px in radius) is
    # cut, the cross (65 px) is whole
    det, true = _tag_near_the_left_edge(renderer, detector, 2.5, 85.0)
    assert det is not None and det.method is DetectionMethod.CROSS
    assert np.linalg.norm(det.t_cam_m - true) / np.linalg.norm(true) < 0.03


def test_inner_disk_and_cross_used_when_square_and_ring_are_cut(renderer, detector):
    # at 5.45 m the ring's outer radius is 38.5 px and its inner one 31 px: with the tag centre 36 px
    # from the left edge, square and ring are cut and the inner disk holding the cross is whole
    det, true = _tag_near_the_left_edge(renderer, detector, 6.0, 36.0)
    assert det is not None and det.method is DetectionMethod.CROSS
    assert np.linalg.norm(det.t_cam_m - true) / np.linalg.norm(true) < 0.03


def test_distorted_lens_detected_through_the_calibration():
    from companion.vision.config import CameraConfig
    from companion.vision.tag import TagGeometry
    from sitl.camera import CameraRenderer
    from sitl.config import RenderConfig

    calib = CameraCalibration(dist=np.array([-0.25, 0.07, 0.0, 0.0, 0.0]))
    cam = CameraConfig()
    r = CameraRenderer(RenderConfig(decoys=0), calib, np.asarray(cam.r_body_cam).reshape(3, 3),
                       np.asarray(cam.t_body_cam_m), TagGeometry(), np.random.default_rng(2),
                       area_m=((-5, 5), (-5, 5)))  # fmt: skip
    plat = make_platform((1.0, 1.5))
    truth = make_truth([0.0, 0.0, -5.0], (0.1, 0.0, 0.0))
    det = TagDetector(VisionConfig(), calib).detect(r.render(truth, plat, 0.0, gain=1.0), 0.0, 0)
    assert det is not None
    true = true_t_cam(r, truth, plat)
    assert np.linalg.norm(det.t_cam_m - true) / np.linalg.norm(true) < 0.01


def test_strong_motion_blur_still_detected():
    from tests.companion.vision.conftest import make_renderer

    r = make_renderer(seed=4, decoys=0, exposure_s=0.006)
    plat = make_platform((0.0, 0.0), heading=0.4)
    det = TagDetector(VisionConfig(), CameraCalibration())
    errors = []
    for i, rates in enumerate([(2.0, 0.0, 0.0), (0.0, 2.0, 0.0), (1.4, 1.4, 0.5)]):
        truth = make_truth([0.6 * i, -0.4, -10.0], (0.1, -0.1, 0.3 * i), v=(3.0, 0.0, 0.0), w=rates)
        d = det.detect(r.render(truth, plat, 0.0, gain=0.8), 0.0, i)
        assert d is not None
        true = true_t_cam(r, truth, plat)
        errors.append(np.linalg.norm(d.t_cam_m - true) / np.linalg.norm(true))
    assert max(errors) < 0.03
