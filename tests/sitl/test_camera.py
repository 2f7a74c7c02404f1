import cv2
import numpy as np

from companion.vision.calibration import CameraCalibration
from companion.vision.config import CameraConfig, VisionConfig
from companion.vision.tag import TagGeometry
from sitl import camera
from sitl.camera import CameraRenderer
from sitl.config import RenderConfig
from tests.companion.vision.conftest import make_platform, make_renderer, make_truth


def test_frame_shape_and_capture_time():
    r = make_renderer(seed=5, decoys=5)
    f = r.render_frame(make_truth([0.0, 0.0, -4.0]), make_platform(), 2.5, 9)
    assert f.image.shape == (480, 752) and f.image.dtype == np.uint8
    assert f.t_s == 2.5 and f.seq == 9


def test_same_seed_same_frames_and_textured_ground():
    a, b = make_renderer(seed=5, decoys=5), make_renderer(seed=5, decoys=5)
    truth = make_truth([1.0, -2.0, -6.0], (0.1, 0.0, 0.3))
    ia, ib = a.render(truth, None, 0.0), b.render(truth, None, 0.0)
    np.testing.assert_array_equal(ia, ib)
    assert a.decoys == b.decoys and len(a.decoys) == 5
    assert ia.std() > 8.0  # a textured surface, not a flat colour


def test_tag_appears_where_it_is_projected():
    r = make_renderer(seed=5, decoys=0, noise_std=0.0, vignetting=0.0, exposure_jitter=0.0)
    plat = make_platform((0.0, 0.0), heading=0.0)
    img = r.render(make_truth([0.0, 0.0, -3.0]), plat, 0.0)
    # straight above: the tag centre (the cross, black) at the principal point, the white square
    # 0.45 m off centre along x (between the ring and the square's edge)
    assert img[239, 375] < 40
    assert img[239 - int(0.55 / 2.45 * 420), 375] > 200
    assert img[239 - int(0.45 / 2.45 * 420), 375] < 40  # the ring


def test_motion_blur_and_gain():
    r = make_renderer(seed=5, decoys=0, noise_std=0.0, exposure_jitter=0.0, exposure_s=0.02)
    plat = make_platform((0.0, 0.0), heading=0.0, speed=0.0)
    still = r.render(make_truth([0.0, 0.0, -3.0]), plat, 0.0).astype(float)
    moving = r.render(make_truth([0.0, 0.0, -3.0], v=(5.0, 0.0, 0.0)), plat, 0.0).astype(float)
    grad = lambda im: np.abs(np.diff(im, axis=0)).mean()  # noqa: E731
    assert grad(moving) < 0.8 * grad(still)  # blurred along the image's vertical (body forward)
    bright = r.render(make_truth([0.0, 0.0, -3.0]), plat, 0.0, gain=1.5).astype(float)
    assert 1.3 < bright.mean() / still.mean() < 1.55


def test_distorted_camera_renders_through_the_remap():
    calib = CameraCalibration(dist=np.array([-0.25, 0.07, 0.0, 0.0, 0.0]))
    cam = CameraConfig()
    r = CameraRenderer(RenderConfig(decoys=0), calib, np.asarray(cam.r_body_cam).reshape(3, 3),
                       np.asarray(cam.t_body_cam_m), TagGeometry.from_config(VisionConfig()),
                       np.random.default_rng(1), area_m=((-5, 5), (-5, 5)))  # fmt: skip
    assert r.canvas_w > 752 and r.canvas_h > 480
    img = r.render(make_truth([0.0, 0.0, -3.0]), make_platform(), 0.0)
    assert img.shape == (480, 752) and img.min() < 40 and img.max() > 180


def test_skip_draws_what_render_draws():
    """A frame skipped (lost before detection in the camera worker) leaves the next frames as if
    it had been rendered."""
    a, b = make_renderer(seed=5, decoys=5), make_renderer(seed=5, decoys=5)
    truth, plat = make_truth([0.5, 0.2, -3.0], (0.05, 0.0, 0.2)), make_platform()
    a.render(truth, plat, 0.0)
    b.skip(truth, plat, 0.0)
    state_a, state_b = a.rng.bit_generator.state, b.rng.bit_generator.state
    assert state_a == state_b
    np.testing.assert_array_equal(a.render(truth, plat, 0.05), b.render(truth, plat, 0.05))
    a.render(truth, plat, 0.1, gain=1.2)
    b.skip(truth, plat, 0.1, gain=1.2)  # a fixed gain draws no exposure jitter
    assert a.rng.bit_generator.state == b.rng.bit_generator.state


def _plain_value_noise(shape: tuple[int, int], rng: np.random.Generator) -> np.ndarray:
    """The ground's value noise as plain float32 expressions over the whole texture, the reference
    for ``camera._ground_u8``: the octave grids upsampled (bicubic) and summed with their
    amplitudes, plus per-texel noise drawn in row blocks (the same draws in the same order as one
    draw of the whole shape), over the amplitudes' sum, clipped to [-1, 1]."""
    h, w = shape
    out = np.zeros(shape, np.float32)
    buf = np.empty(shape, np.float32)
    amp_total = 0.0
    for cells, amp in camera.OCTAVES:
        grid = rng.standard_normal(camera._octave_grid_shape(shape, cells)).astype(np.float32)
        cv2.resize(grid, (w, h), dst=buf, interpolation=cv2.INTER_CUBIC)
        np.multiply(buf, amp, out=buf)
        out += buf
        amp_total += amp
    block = max(1, (1 << 20) // max(w, 1))
    for r0 in range(0, h, block):
        fine = rng.standard_normal((min(block, h - r0), w)).astype(np.float32)
        fine *= camera.FINE_AMP
        out[r0 : r0 + fine.shape[0]] += fine
    out /= amp_total
    return np.clip(out, -1.0, 1.0, out=out)


def test_fused_ground_equals_the_plain_expressions():
    """The ground builder (a drawing thread, fused row blocks) gives the texels and leaves the
    generator as the plain float32 expressions over the whole texture do."""
    for shape, seed in (((300, 517), 2), ((1000, 37), 3), ((2, 2), 4)):
        ra, rb = np.random.default_rng(seed), np.random.default_rng(seed)
        plain = _plain_value_noise(shape, ra)
        plain *= 0.10
        plain += 0.34
        plain *= camera.FULL_SCALE
        expected = np.clip(plain, 0, 255, out=plain).astype(np.uint8)
        got = camera._ground_u8(shape, rb)
        np.testing.assert_array_equal(got, expected)
        assert ra.bit_generator.state == rb.bit_generator.state


def test_ground_reused_for_the_same_generator_state():
    """A second renderer from the same seed takes the first one's ground texture (the same arrays,
    read-only) and leaves its generator where building the texture would: the frames are those of
    a renderer built from scratch."""
    camera._GROUND_CACHE.clear()
    cold = make_renderer(seed=11, decoys=6)
    cold_state = cold.rng.bit_generator.state
    warm = make_renderer(seed=11, decoys=6)
    assert warm._ground_levels[0] is cold._ground_levels[0] and not warm._ground_levels[0].flags.writeable
    assert warm.rng.bit_generator.state == cold_state and warm.decoys == cold.decoys
    camera._GROUND_CACHE.clear()
    fresh = make_renderer(seed=11, decoys=6)
    assert fresh._ground_levels[0] is not cold._ground_levels[0]
    truth, plat = make_truth([0.5, 0.2, -4.0], (0.05, 0.0, 0.2)), make_platform()
    np.testing.assert_array_equal(warm.render(truth, plat, 0.0), fresh.render(truth, plat, 0.0))
    other = make_renderer(seed=12, decoys=6)  # another seed: another texture
    assert other._ground_levels[0] is not fresh._ground_levels[0]
    assert len(camera._GROUND_CACHE) <= camera.GROUND_CACHE_SIZE


def test_a_very_large_mission_area_gets_a_capped_ground_texture() -> None:
    # a campaign's straight road: a 900 m square area; textured whole at 2.5 cm it was 1.4 G texels
    from sitl import camera as camera_module

    assert camera_module._capped((-455.0, 455.0)) == (-75.0, 75.0)
    assert camera_module._capped((-40.0, 40.0)) == (-40.0, 40.0)  # the usual areas: unchanged
    assert camera_module._capped((100.0, 400.0)) == (175.0, 325.0)  # round the area's centre


def test_constant_border_only_where_the_warp_stays_inside_the_texture():
    size, shape = (752, 480), (4400, 4400)
    inside = np.array([[0.5, 0.0, -400.0], [0.0, 0.5, -500.0], [0.0, 0.0, 1.0]])  # texture -> image
    assert camera._border_for(inside, size, shape) == cv2.BORDER_CONSTANT
    off_edge = np.array([[0.5, 0.0, 100.0], [0.0, 0.5, 0.0], [0.0, 0.0, 1.0]])  # image x < 100 is left of it
    assert camera._border_for(off_edge, size, shape) == cv2.BORDER_REFLECT
    horizon = inside.copy()
    horizon[2, :2] = [-0.002, 0.0]  # the plane's vanishing line crosses the image
    assert camera._border_for(horizon, size, shape) == cv2.BORDER_REFLECT
    assert camera._border_for(np.zeros((3, 3)), size, shape) == cv2.BORDER_REFLECT


def test_the_constant_border_warp_matches_the_reflecting_one_inside():
    tex = cv2.GaussianBlur((np.random.default_rng(2).random((900, 900)) * 255).astype(np.uint8), (0, 0), 1.5)
    h = np.array([[0.9, 0.2, -150.0], [-0.15, 1.1, -120.0], [1e-5, -2e-5, 1.0]])
    assert camera._border_for(h, (400, 300), tex.shape) == cv2.BORDER_CONSTANT
    fast = cv2.warpPerspective(tex, h, (400, 300), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT)
    ref = cv2.warpPerspective(tex, h, (400, 300), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)
    assert np.abs(fast.astype(int) - ref.astype(int)).max() <= 1


def test_half_resolution_ground_keeps_the_pad_and_the_ground_statistics():
    kw = dict(seed=5, decoys=5, noise_std=0.0, exposure_jitter=0.0, motion_blur=False, fast_warp=True)
    full, half = make_renderer(ground_scale=1.0, **kw), make_renderer(ground_scale=0.5, **kw)
    truth, plat = make_truth([0.3, -0.2, -4.0], (0.05, -0.03, 0.4)), make_platform((0.0, 0.0), heading=0.3)
    a, b = full.render(truth, plat, 0.0).astype(float), half.render(truth, plat, 0.0).astype(float)
    assert b.shape == (480, 752)
    # the pad and tag are drawn at full resolution over either ground: the same pixels there
    corners, _ = full.project(*full.camera_pose(truth), full.pad_corners_w(plat, 0.35))
    lo, hi = corners.min(axis=0).astype(int), corners.max(axis=0).astype(int)
    np.testing.assert_array_equal(a[lo[1] : hi[1], lo[0] : hi[0]], b[lo[1] : hi[1], lo[0] : hi[0]])
    # the ground: the same picture, smoother (half its detail), not shifted
    assert abs(a.mean() - b.mean()) < 1.0
    assert np.abs(np.diff(b, axis=1)).mean() < np.abs(np.diff(a, axis=1)).mean()
    sa, sb = cv2.GaussianBlur(a, (0, 0), 3.0), cv2.GaussianBlur(b, (0, 0), 3.0)
    assert np.abs(sa - sb).mean() < 2.0


def test_the_pad_edge_has_no_dark_fringe():
    """The pad is composited from a constant-border warp: its edge pixels blend with the pad's own
    gray, not with black (a fringe the detector could take for an edge)."""
    r = make_renderer(seed=5, decoys=0, noise_std=0.0, vignetting=0.0, exposure_jitter=0.0, motion_blur=False,
                      fast_warp=True)
    plat = make_platform((0.0, 0.0), heading=0.35)
    img = r.render(make_truth([0.0, 0.0, -2.5]), plat, 0.0)
    pad_gray = int(round(camera.PAD * camera.FULL_SCALE))
    body_gray = int(round(camera.BODY * camera.FULL_SCALE))
    corners, _ = r.project(*r.camera_pose(make_truth([0.0, 0.0, -2.5])), r.pad_corners_w(plat, 0.5 * r.geometry.pad_m))
    ring = np.zeros(img.shape, np.uint8)
    cv2.polylines(ring, [np.round(corners).astype(np.int32)], True, 255, 3)
    edge = img[ring > 0]
    assert edge.min() >= min(pad_gray, body_gray) - 2


def test_fast_warp_frames_are_within_two_gray_levels_of_the_exact_ones():
    """fast_warp changes how the frame is computed, not what it shows: the same draws, and every
    pixel within two gray levels of the exact frame (one from the warp's rounding, one from the
    conversion; nearly all within one) but along the pad's edge, a line a pixel or two wide (there
    the mask and the transparent border decide the half-covered pixels differently)."""
    kw = dict(seed=5, decoys=5)
    exact, fast = make_renderer(fast_warp=False, **kw), make_renderer(fast_warp=True, **kw)
    for truth, plat in (
        (make_truth([0.5, 0.2, -3.0], (0.05, 0.0, 0.2)), make_platform()),
        (make_truth([1.0, -2.0, -8.0], (0.1, -0.05, 0.3), v=(3.0, 1.0, 0.0)), make_platform((2.0, -1.0), 0.7)),
        (make_truth([0.0, 0.0, -1.5]), make_platform((0.2, 0.1), 1.1)),
    ):
        a, b = exact.render(truth, plat, 0.0).astype(int), fast.render(truth, plat, 0.0).astype(int)
        assert exact.rng.bit_generator.state == fast.rng.bit_generator.state
        corners, _ = exact.project(*exact.camera_pose(truth), exact.pad_corners_w(plat, 0.5 * exact.geometry.pad_m))
        edge = np.zeros(a.shape, np.uint8)
        cv2.polylines(edge, [np.round(corners).astype(np.int32)], True, 255, 7)  # the blur spreads it
        off_edge = np.abs(a - b)[edge == 0]
        assert off_edge.max() <= 2 and np.mean(off_edge > 1) < 1e-4
        assert np.mean(a != b) < 0.05


def test_default_render_settings_are_the_fast_warp_at_full_resolution():
    cfg = RenderConfig()
    assert cfg.ground_scale == 1.0 and cfg.fast_warp is True
    # the shipped variants turn one setting each
    from companion.config import default_config_path
    from sitl.config import load_sitl_config

    assert load_sitl_config(default_config_path("sitl_exact_render.yaml")).render.fast_warp is False
    fast = load_sitl_config(default_config_path("sitl_fast_render.yaml")).render
    assert fast.ground_scale == 0.5 and fast.fast_warp is True
    assert load_sitl_config(default_config_path("sitl_detect_5ms.yaml")).render.detect_time_s == 0.005
