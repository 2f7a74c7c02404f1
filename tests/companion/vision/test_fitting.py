import cv2
import numpy as np

from companion.vision import fitting as fit

K = np.array([[420.0, 0.0, 375.5], [0.0, 420.0, 239.5], [0.0, 0.0, 1.0]])


def test_gauss_newton_recovers_the_pose():
    th = np.linspace(0, 2 * np.pi, 40, endpoint=False)
    model = np.c_[0.5 * np.cos(th), 0.5 * np.sin(th), np.zeros(40)]
    model = np.vstack([model, [[0.3, 0.06, 0], [-0.06, 0.3, 0], [0.06, -0.06, 0]]])
    r_true = fit.exp_so3(np.array([0.2, -0.1, 0.7]))
    t_true = np.array([0.4, -0.3, 6.0])
    pc = model @ r_true.T + t_true
    img = (pc @ K.T)[:, :2] / pc[:, 2:3]
    r, t, _ = fit.gauss_newton(model, img, K, fit.exp_so3(np.array([0.25, -0.05, 0.6])), t_true + 0.2, 6)
    np.testing.assert_allclose(t, t_true, atol=1e-6)
    np.testing.assert_allclose(r, r_true, atol=1e-6)
    assert fit.mean_sq_reprojection(model, img, K, r, t) < 1e-10


def test_exp_so3_is_a_rotation():
    r = fit.exp_so3(np.array([0.3, -1.2, 2.0]))
    np.testing.assert_allclose(r @ r.T, np.eye(3), atol=1e-12)
    np.testing.assert_allclose(cv2.Rodrigues(np.array([0.3, -1.2, 2.0]))[0], r, atol=1e-12)


def test_quad_edges_sub_pixel_under_blur():
    # drawn 8x larger without anti-aliasing, then averaged down: the edges are exact to 1/8 px
    n = 8
    big = np.full((480 * n, 480 * n), 40, np.uint8)
    true = np.array([[150.2, 130.6], [310.4, 150.1], [300.7, 320.3], [140.1, 300.9]])
    big_pts = (true + 0.5) * n - 0.5
    cv2.fillConvexPoly(big, np.round(big_pts * 16).astype(np.int32), 220, cv2.LINE_8, 4)
    img = cv2.GaussianBlur(cv2.resize(big, (480, 480), interpolation=cv2.INTER_AREA), (0, 0), 1.5)
    rough = np.round(true) + np.array([[1, -1], [-1, 1], [1, 1], [-1, -1]])
    out = fit.refine_quad_edges(img, rough)
    assert out is not None
    assert np.max(np.linalg.norm(out - true, axis=1)) < 0.2


def test_ippe_takes_the_pose_facing_the_camera():
    model = np.array([[0.6, 0.6, 0], [-0.6, 0.6, 0], [-0.6, -0.6, 0], [0.6, -0.6, 0]], float)
    rvec, tvec = np.array([[0.3], [0.1], [0.2]]), np.array([[0.5], [0.2], [8.0]])
    img, _ = cv2.projectPoints(model, rvec, tvec, K, None)
    ok, r, t, pts = fit.ippe_oriented(model, img.reshape(-1, 2)[::-1].copy(), K)
    assert ok and cv2.Rodrigues(r)[0][2, 2] > 0
    np.testing.assert_allclose(t.ravel(), tvec.ravel(), rtol=1e-3)


def test_roi_frame_round_trip():
    f = fit.RoiFrame(np.array([10.0, 20.0]), 2)
    p = np.array([[3.0, 4.0], [100.5, 7.25]])
    np.testing.assert_allclose(f.to_roi(f.to_full(p)), p)
    np.testing.assert_allclose(f.to_full(np.array([[0.5, 0.5]])), [[10.0, 20.0]])
