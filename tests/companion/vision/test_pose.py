import math

import numpy as np

from companion.geometry import quat_from_euler
from companion.messages import DetectionMethod, TagDetection
from companion.vision.pose import camera_pose_cov, to_world

R_BC = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])


def _det(t_cam, cov=None):
    return TagDetection(0.5, 3, DetectionMethod.CIRCLE, np.array(t_cam, float),
                        np.diag([1e-4, 4e-4, 9e-4]) if cov is None else cov, math.nan, {})  # fmt: skip


def test_level_vehicle_looking_down():
    # camera x = body right, y = body back; yaw 0: body right = east, back = south
    d = to_world(_det([1.0, 2.0, 5.0]), np.array([10.0, 20.0, -6.0]), quat_from_euler(0, 0, 0), R_BC,
                 np.array([0.0, 0.0, 0.05]))  # fmt: skip
    np.testing.assert_allclose(d.p_world_m, [10.0 - 2.0, 20.0 + 1.0, -6.0 + 5.05])
    np.testing.assert_allclose(np.diag(d.cov_world_m2), [4e-4, 1e-4, 9e-4])
    assert d.t_s == 0.5 and d.seq == 3


def test_yaw_rotates_position_and_covariance():
    q = quat_from_euler(0, 0, math.pi / 2)  # facing east: body right = south
    d = to_world(_det([1.0, 0.0, 4.0]), np.zeros(3), q, R_BC, np.zeros(3))
    np.testing.assert_allclose(d.p_world_m, [-1.0, 0.0, 4.0], atol=1e-12)
    np.testing.assert_allclose(np.diag(d.cov_world_m2), [1e-4, 4e-4, 9e-4], atol=1e-15)


def test_attitude_uncertainty_inflates_horizontal_covariance():
    base = to_world(_det([0.0, 0.0, 10.0]), np.zeros(3), quat_from_euler(0, 0, 0), R_BC, np.zeros(3))
    att = np.diag([0.01**2, 0.01**2, 0.0])
    d = to_world(_det([0.0, 0.0, 10.0]), np.zeros(3), quat_from_euler(0, 0, 0), R_BC, np.zeros(3), att)
    # 10 m lever, 0.01 rad: 0.1 m more in north and east
    np.testing.assert_allclose(np.diag(d.cov_world_m2 - base.cov_world_m2), [0.01, 0.01, 0.0], atol=1e-12)


def test_camera_pose_cov_grows_with_the_time_uncertainty_times_rates_and_speed():
    att, pos = camera_pose_cov(0.2, 0.005, np.array([0.0, 2.0, 0.0]), np.array([3.0, 4.0, 0.0]))
    # 0.2 deg of alignment plus 5 ms at 2 rad/s (0.01 rad); 5 ms at 5 m/s moves the camera 2.5 cm
    np.testing.assert_allclose(np.diag(att), [math.radians(0.2) ** 2 + 0.01**2] * 3)
    np.testing.assert_allclose(np.diag(pos), [0.025**2] * 3)
    assert np.count_nonzero(att - np.diag(np.diag(att))) == 0
    # no time uncertainty known (NaN) or no motion: the alignment alone, no position term
    for dt, w, v in ((math.nan, [0.0, 2.0, 0.0], [5.0, 0.0, 0.0]), (0.005, [0.0] * 3, [0.0] * 3)):
        att, pos = camera_pose_cov(0.2, dt, np.array(w), np.array(v))
        np.testing.assert_allclose(np.diag(att), [math.radians(0.2) ** 2] * 3)
        assert not pos.any()
    # a non-finite estimate adds nothing rather than poisoning the covariance
    att, pos = camera_pose_cov(0.0, 0.005, np.full(3, np.nan), np.array([np.inf, 0.0, 0.0]))
    assert not att.any() and not pos.any()


def test_time_uncertainty_at_13_m_outweighs_the_detector():
    det = _det([0.0, 0.0, 13.0], cov=np.diag([2e-4, 2e-4, 1e-3]))  # about 1.4 cm, as at 13 m
    att, pos = camera_pose_cov(0.2, 0.005, np.array([2.0, 0.0, 0.0]), np.zeros(3))
    d = to_world(det, np.zeros(3), quat_from_euler(0, 0, 0), R_BC, np.zeros(3), att, pos)
    sigma_h = math.sqrt(d.cov_world_m2[0, 0])
    assert 0.12 < sigma_h < 0.15  # 13 m x 0.0107 rad, with the detector's 1.4 cm beside it
