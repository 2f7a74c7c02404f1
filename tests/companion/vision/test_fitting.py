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


def _project(model: np.ndarray, r: np.ndarray, t: np.ndarray) -> np.ndarray:
    pc = model @ r.T + t
    return (pc @ K.T)[:, :2] / pc[:, 2:3]


def _circle(radius_m: float, n: int, phase: float = 0.0) -> np.ndarray:
    th = np.linspace(0, 2 * np.pi, n, endpoint=False) + phase
    return np.c_[radius_m * np.cos(th), radius_m * np.sin(th), np.zeros(n)]


def test_circle_poses_one_of_the_two_is_the_true_pose():
    rng = np.random.default_rng(3)
    for _ in range(20):
        r_true = fit.exp_so3(rng.normal(0.0, 0.3, 3))
        if r_true[2, 2] < 0:
            r_true = r_true @ np.diag([1.0, -1.0, -1.0])
        t_true = np.array([rng.uniform(-2, 2), rng.uniform(-1, 1), rng.uniform(3, 12)])
        img = _project(_circle(0.5, 64), r_true, t_true)
        poses = fit.circle_poses(cv2.fitEllipseDirect(img.astype(np.float32)), K, 0.5)
        assert len(poses) == 2
        for r, t in poses:
            np.testing.assert_allclose(r @ r.T, np.eye(3), atol=1e-9)
            assert np.linalg.det(r) > 0 and r[2, 2] > 0  # the plane's z axis away from the camera
            # both poses put the circle on the same ellipse: its points reproject onto the image
            # outline (to the fit's accuracy), whatever the rotation about the normal
            back = _project(_circle(0.5, 360), r, t)
            d = np.min(np.linalg.norm(back[:, None, :] - img[None, :, :], axis=2), axis=0)
            assert d.max() < 0.05 * np.linalg.norm(img.max(axis=0) - img.min(axis=0))
        err_n = min(np.linalg.norm(r[:, 2] - r_true[:, 2]) for r, _ in poses)
        err_t = min(np.linalg.norm(t - t_true) for _, t in poses)
        assert err_n < 1e-3
        assert err_t < 1e-3 * np.linalg.norm(t_true)


def test_circle_icp_fits_the_ring_and_cross_corners():
    r_true = fit.exp_so3(np.array([0.25, -0.15, 1.1]))
    t_true = np.array([0.7, -0.4, 7.0])
    # circle points have no identity: the image points are sampled at other angles than the model
    outer, inner = _project(_circle(0.5, 32, 0.05), r_true, t_true), _project(_circle(0.4, 32, 0.11), r_true, t_true)
    corners = np.array([[0.3, 0.06, 0.0], [0.06, 0.3, 0.0], [-0.06, -0.06, 0.0], [0.06, -0.06, 0.0]])
    ring = np.vstack([outer, inner])
    radii = np.r_[np.full(32, 0.5), np.full(32, 0.4)]
    start_r = fit.exp_so3(np.array([0.2, -0.1, 1.1]))
    out = fit.circle_icp(ring, radii, corners, _project(corners, r_true, t_true), K, start_r, t_true * 1.03, 6)
    assert out is not None
    model, img, r, t = out
    assert model.shape == (68, 3) and img.shape == (68, 2)
    np.testing.assert_allclose(t, t_true, atol=2e-3)
    np.testing.assert_allclose(r[:, 2], r_true[:, 2], atol=2e-3)
    res = fit.reprojection(model, img, K, r, t)
    assert res is not None
    assert fit.point_sq_errors(res[0]).max() < 0.05  # px^2: within a quarter pixel


def test_reprojection_jacobian_matches_finite_differences():
    model = np.vstack([_circle(0.5, 8), [[0.3, 0.06, 0.0]]])
    r = fit.exp_so3(np.array([0.2, -0.1, 0.7]))
    t = np.array([0.4, -0.3, 6.0])
    img = _project(model, r, t) + 0.5
    out = fit.reprojection(model, img, K, r, t)
    assert out is not None
    res, jac = out
    eps = 1e-6
    for j in range(6):
        d = np.zeros(6)
        d[j] = eps
        moved = fit.reprojection(model, img, K, fit.exp_so3(d[:3]) @ r, t + d[3:])
        assert moved is not None
        np.testing.assert_allclose((moved[0] - res) / eps, jac[:, j], rtol=1e-4, atol=1e-3)
    assert fit.reprojection(model, img, K, r, np.array([0.0, 0.0, -6.0])) is None


def test_circle_plane_error_ranks_the_true_pose_first():
    r_true = fit.exp_so3(np.array([0.3, 0.2, 0.4]))
    t_true = np.array([1.0, -0.5, 6.0])
    ring = np.vstack([_project(_circle(0.5, 32), r_true, t_true), _project(_circle(0.4, 32, 0.1), r_true, t_true)])
    radii = np.r_[np.full(32, 0.5), np.full(32, 0.4)]
    assert fit.circle_plane_error(ring, radii, K, r_true, t_true) < 1e-20
    poses = fit.circle_poses(cv2.fitEllipseDirect(ring[:32].astype(np.float32)), K, 0.5)
    errs = [fit.circle_plane_error(ring, radii, K, r, t) for r, t in poses]
    best_r = poses[int(np.argmin(errs))][0]
    np.testing.assert_allclose(best_r[:, 2], r_true[:, 2], atol=1e-3)
    assert max(errs) > 100 * min(errs)


def test_reprojection_rows_match_reprojection_and_residuals_alone():
    model = np.vstack([_circle(0.5, 8), [[0.3, 0.06, 0.0], [-0.06, 0.3, 0.0]]])
    r = fit.exp_so3(np.array([0.2, -0.1, 0.7]))
    t = np.array([0.4, -0.3, 6.0])
    img = _project(model, r, t) + np.linspace(-0.7, 0.9, len(model))[:, None]
    res, jac = fit.reprojection(model, img, K, r, t)
    rows, offsets = fit.model_rows(model), fit.image_offsets(img, K)
    out = fit.reprojection_rows(rows, offsets, K, r, t)
    assert out is not None
    np.testing.assert_allclose(out[0], res, atol=1e-12)
    np.testing.assert_allclose(out[1], jac.T, atol=1e-12)
    only = fit.residuals_rows(rows, offsets, K, r, t)
    assert only is not None
    np.testing.assert_allclose(only, res, atol=1e-12)
    # the residuals are projected minus observed: u's first, then v's
    n = len(model)
    np.testing.assert_allclose(res[:n], -np.linspace(-0.7, 0.9, n), atol=1e-9)
    assert fit.residuals_rows(rows, offsets, K, r, np.array([0.0, 0.0, -6.0])) is None


def test_circle_fit_information_matches_the_jacobian_at_the_fitted_pose():
    r_true = fit.exp_so3(np.array([0.25, -0.15, 1.1]))
    t_true = np.array([0.7, -0.4, 7.0])
    outer, inner = _project(_circle(0.5, 32, 0.05), r_true, t_true), _project(_circle(0.4, 32, 0.11), r_true, t_true)
    corners = np.array([[0.3, 0.06, 0.0], [0.06, 0.3, 0.0], [-0.06, -0.06, 0.0], [0.06, -0.06, 0.0]])
    img = np.vstack([outer, inner, _project(corners, r_true, t_true)])
    radii = np.r_[np.full(32, 0.5), np.full(32, 0.4)]
    start_r = fit.exp_so3(np.array([0.2, -0.1, 1.1]))
    out = fit.circle_fit(img, radii, corners, K, start_r, t_true * 1.03, 6)
    assert out is not None and out.info is not None
    np.testing.assert_allclose(out.t, t_true, atol=2e-3)
    _, jac = fit.reprojection(out.model, out.img, K, out.r, out.t)
    # J^T J of the last step (taken at the pose just before it) is that of the fitted pose
    jtj = jac.T @ jac
    assert np.linalg.norm(out.info - jtj) < 1e-3 * np.linalg.norm(jtj)
    # with the start pose's plane points given, the first assignment uses them
    plane = fit.plane_points(img[:64], K, start_r, t_true * 1.03)
    again = fit.circle_fit(img, radii, corners, K, start_r, t_true * 1.03, 6, plane)
    assert again is not None
    np.testing.assert_allclose(again.t, out.t, atol=1e-12)
