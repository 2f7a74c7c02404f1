"""The downward camera of the SITL: 752x480 gray frames of the ground, the platform and its tag.

Every surface is a plane, so a frame is a few perspective warps (OpenCV), no per-pixel Python:
the ground (z = 0, a textured surface generated once from the seed, with the decoys painted on it:
white squares, disks, road markings) and the pad on the platform's deck (z = -deck height), over the
dark silhouette of the vehicle's body. Textures are mip-mapped, and the level whose texel matches the
pixel footprint is warped, so that small far-away patterns do not alias. Two settings trade
fidelity for speed, both off by default (benchmarks/lockstep.md has what each gives): ``ground_scale``
below 1 warps the ground at that fraction of the resolution and upsamples it (the platform and the
pad stay at full resolution); ``fast_warp`` takes OpenCV's vectorised constant-border paths (a
ground warp whose every pixel samples inside its texture, the pad through a mask) and saturates
the noisy frame straight to uint8: every pixel within two gray levels of the exact path (nearly
all within one) but along the pad's one-pixel edge. Then, in float32: motion blur (a line kernel
along the image motion of the tag during the exposure), exposure gain, vignetting and sensor noise
(drawn from a buffer made once). With distortion in the calibration the ideal pinhole
image is rendered on a larger canvas and remapped through precomputed maps.

Frames: camera optical (x right, y down, z along the axis); world NED; {P} = the platform frame of
CONTRACTS.md. The camera pose is ``R_wc = R_wb R_bc`` and ``C = p + R_wb t_bc``.
"""

from __future__ import annotations

import math
import queue
import threading
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from companion.geometry import quat_from_rotvec_floats, quat_mul_floats, quat_to_rot, quat_to_rot_floats
from companion.messages import Frame
from companion.vision.calibration import CameraCalibration
from companion.vision.tag import TagGeometry
from sitl import ground_cache
from sitl.config import RenderConfig
from sitl.platform import PlatformTruth
from sitl.truth import VehicleTruth

# reflectances (0..1) and the gray level of a reflectance of 1 at exposure gain 1
WHITE = 0.90
BLACK = 0.05
PAD = 0.15
BODY = 0.20
PAINT = 0.85
FULL_SCALE = 255.0

PAD_TEXELS = 2048  # the finest pad texture level: 1.5 m over 2048 texels (0.7 mm)
GROUND_RES_M = 0.025  # the finest ground texel
GROUND_MARGIN_M = 25.0  # ground texture beyond the mission area on each side
# the textured square's side at most (before the margins), centred on the mission area: beyond it
# the ground mirrors (BORDER_REFLECT). A campaign's straight road needs a 900 m area: textured
# whole at GROUND_RES_M that was 1.4 G texels, 18 GB while it was made, and two of them at once
# stalled the machine
GROUND_MAX_SIDE_M = 150.0
GROUND_CACHE_SIZE = 2  # ground textures kept for the next renderer (~26 MB each at the default area)


def _border_for(h_src_to_dst: np.ndarray, size: tuple[int, int], src_shape: tuple[int, ...]) -> int:
    """The border mode of a warp whose outside mirrors the source (BORDER_REFLECT): when every
    output pixel samples inside the source the border is never read, and OpenCV's constant-border
    warp (OpenCV 5's vectorised path; its rounding differs by at most one gray level) is used."""
    (a, b, c), (d, e, f), (g, k, m) = h_src_to_dst.tolist()
    # the adjugate maps output pixels back to the source (the inverse up to a scale; the sign of
    # the scale is the determinant's, so that the depths below keep theirs)
    inv = ((e * m - f * k, c * k - b * m, b * f - c * e),
           (f * g - d * m, a * m - c * g, c * d - a * f),
           (d * k - e * g, b * g - a * k, a * e - b * d))  # fmt: skip
    det = a * inv[0][0] + b * inv[1][0] + c * inv[2][0]
    if not math.isfinite(det) or det == 0.0:
        return cv2.BORDER_REFLECT
    rows, cols = src_shape[0], src_shape[1]
    w, h = size
    for x, y in ((0.0, 0.0), (w - 1.0, 0.0), (w - 1.0, h - 1.0), (0.0, h - 1.0)):
        z = (inv[2][0] * x + inv[2][1] * y + inv[2][2]) / det
        if z <= 1e-12:  # the horizon is in view: the source's preimage is not bounded
            return cv2.BORDER_REFLECT
        u = (inv[0][0] * x + inv[0][1] * y + inv[0][2]) / det / z
        v = (inv[1][0] * x + inv[1][1] * y + inv[1][2]) / det / z
        # the output rectangle's preimage is the convex quadrilateral of its corners; bilinear
        # sampling reads the texel after each coordinate, so one texel of margin on the far sides
        if not (0.0 <= u <= cols - 2.0 and 0.0 <= v <= rows - 2.0):
            return cv2.BORDER_REFLECT
    return cv2.BORDER_CONSTANT


@dataclass(frozen=True, slots=True)
class Decoy:
    """A pattern painted on the ground (world NED x, y in m; size in m; angle in rad)."""

    kind: str  # square | disk | square_dot | stripe | dashes | zebra | ring
    x_m: float
    y_m: float
    size_m: float
    angle_rad: float


OCTAVES = ((6, 1.0), (25, 0.6), (100, 0.45), (400, 0.35), (1600, 0.3))  # (cells, amplitude)
FINE_AMP = 0.25  # the per-texel noise


# (shape, origin, decoys, generator state) -> (pyramid levels, decoys, generator state after)
_GroundEntry = tuple[list[np.ndarray], tuple[Decoy, ...], Any]
_GROUND_CACHE: dict[tuple[Any, ...], _GroundEntry] = {}


def _capped(span_m: tuple[float, float]) -> tuple[float, float]:
    """One axis of the mission area, cut to ``GROUND_MAX_SIDE_M`` round its centre (m)."""
    lo, hi = float(span_m[0]), float(span_m[1])
    if hi - lo <= GROUND_MAX_SIDE_M:
        return lo, hi
    mid = 0.5 * (lo + hi)
    return mid - 0.5 * GROUND_MAX_SIDE_M, mid + 0.5 * GROUND_MAX_SIDE_M


def _octave_grid_shape(shape: tuple[int, int], cells: int) -> tuple[int, int]:
    h, w = shape
    return max(2, h * cells // max(h, w)), max(2, w * cells // max(h, w))


def _ground_u8(shape: tuple[int, int], rng: np.random.Generator) -> np.ndarray:
    """The ground's gray levels before the decoys: ``(0.34 + 0.10 * noise) * 255`` clipped to
    uint8, where ``noise`` is multi-octave value noise in [-1, 1] (the ``OCTAVES`` grids drawn in
    order, upsampled bicubic and summed with their amplitudes, plus ``FINE_AMP`` per-texel noise
    drawn in row blocks, over the amplitudes' sum, clipped): an asphalt / grass-like ground. Element
    for element the float32 operations of those plain expressions (tests/sitl/test_camera.py keeps
    them as the reference), and ``rng`` left where they leave it.

    The ~20 M texels are made while a run starts, so the work is split and fused: a thread makes
    the random draws in their order (the octave grids, then the per-texel noise in row blocks;
    numpy releases the GIL while it draws) while this one upsamples the grids and sums them in
    place (the first octave straight into the sum: 0 + x is x), then finishes each row block
    (per-texel noise, scale, clip, offset, clip, uint8) while it is in the cache."""
    h, w = shape
    block = max(1, (1 << 20) // max(w, 1))
    grids: queue.Queue[Any] = queue.Queue()
    fines: queue.Queue[Any] = queue.Queue()

    def draw() -> None:
        try:
            for cells, _ in OCTAVES:
                grids.put(rng.standard_normal(_octave_grid_shape(shape, cells)).astype(np.float32))
            for r0 in range(0, h, block):
                fine = rng.standard_normal((min(block, h - r0), w)).astype(np.float32)
                fine *= FINE_AMP
                fines.put(fine)
        except BaseException as exc:  # handed to the consumer, which raises it
            grids.put(exc)
            fines.put(exc)

    def take(q: queue.Queue[Any]) -> np.ndarray:
        item = q.get()
        if isinstance(item, BaseException):
            raise item
        return item  # type: ignore[no-any-return]

    drawer = threading.Thread(target=draw, name="ground-draws", daemon=True)
    drawer.start()
    try:
        out = np.empty(shape, np.float32)
        buf = np.empty(shape, np.float32)
        amp_total = 0.0
        for i, (_, amp) in enumerate(OCTAVES):
            dst = out if i == 0 else buf
            cv2.resize(take(grids), (w, h), dst=dst, interpolation=cv2.INTER_CUBIC)
            np.multiply(dst, amp, out=dst)
            if i:
                out += buf
            amp_total += amp
        del buf
        ground = np.empty(shape, np.uint8)
        for r0 in range(0, h, block):
            fine = take(fines)
            rows = out[r0 : r0 + fine.shape[0]]
            rows += fine
            rows /= amp_total
            np.clip(rows, -1.0, 1.0, out=rows)
            rows *= 0.10
            rows += 0.34
            rows *= FULL_SCALE
            np.clip(rows, 0, 255, out=rows)
            ground[r0 : r0 + fine.shape[0]] = rows  # float32 -> uint8 truncates, as astype does
    finally:
        drawer.join()
    return ground


def _pyramid(img: np.ndarray, min_size: int) -> list[np.ndarray]:
    levels = [img]
    while min(levels[-1].shape) // 2 >= min_size:
        levels.append(cv2.pyrDown(levels[-1]))
    return levels


def tag_texture(geometry: TagGeometry, texels: int = PAD_TEXELS) -> np.ndarray:
    """The pad with the ring-and-cross tag, as reflectance x 255 (uint8), top row = {P} +x."""
    s = geometry.pad_m / texels
    c = (texels - 1) / 2.0
    shift = 4
    one = 1 << shift

    def px(x_m: float, y_m: float) -> tuple[int, int]:
        return int(round((y_m / s + c) * one)), int(round((c - x_m / s) * one))

    tex = np.full((texels, texels), int(PAD * FULL_SCALE), np.uint8)
    white, black = int(WHITE * FULL_SCALE), int(BLACK * FULL_SCALE)
    sq = geometry.square_corners()[:, :2]
    cv2.fillPoly(tex, [np.array([px(x, y) for x, y in sq], np.int32)], white, cv2.LINE_AA, shift)
    centre = px(0.0, 0.0)
    cv2.circle(tex, centre, int(round(geometry.ring_outer_radius_m / s * one)), black, -1, cv2.LINE_AA, shift)
    cv2.circle(tex, centre, int(round(geometry.ring_inner_radius_m / s * one)), white, -1, cv2.LINE_AA, shift)
    cross = geometry.cross_corners()[:, :2]
    cv2.fillPoly(tex, [np.array([px(x, y) for x, y in cross], np.int32)], black, cv2.LINE_AA, shift)
    return tex


def apriltag_texture(geometry: TagGeometry, tag_id: int, texels: int = PAD_TEXELS) -> np.ndarray:
    """The pad with an AprilTag 36h11 of side ``apriltag_m`` (black border outer edge) on a white
    quiet zone filling the rest of the pad; top row of the print = {P} +x."""
    tex = np.full((texels, texels), int(PAD * FULL_SCALE), np.uint8)
    quiet = min(geometry.pad_m, geometry.apriltag_m * 10.0 / 8.0)
    q_px = int(round(quiet / geometry.pad_m * texels))
    o = (texels - q_px) // 2
    tex[o : o + q_px, o : o + q_px] = int(WHITE * FULL_SCALE)
    cell = int(round(geometry.apriltag_m / geometry.pad_m * texels / 8.0))
    dictionary = cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_APRILTAG_36h11)
    marker = cv2.aruco.generateImageMarker(dictionary, tag_id, 8 * cell, borderBits=1)
    levels = np.where(marker > 127, int(WHITE * FULL_SCALE), int(BLACK * FULL_SCALE)).astype(np.uint8)
    m = 8 * cell
    o = (texels - m) // 2
    tex[o : o + m, o : o + m] = levels
    return tex


class CameraRenderer:
    """Renders the downward camera from the vehicle's true pose (see the module docstring).

    ``render_cfg`` gives the image effects; ``calib`` the intrinsics and distortion; ``r_body_cam``
    (3x3, columns = camera axes in body FRD) and ``t_body_cam_m`` the mount; ``geometry`` the pad
    and tag; ``area_m`` the mission area ((x_lo, x_hi), (y_lo, y_hi)) the ground texture covers;
    ``deck_height_m`` and ``body_size_m`` (length, width) the platform; ``rng`` every random draw.
    """

    def __init__(
        self,
        render_cfg: RenderConfig,
        calib: CameraCalibration,
        r_body_cam: np.ndarray,
        t_body_cam_m: np.ndarray,
        geometry: TagGeometry,
        rng: np.random.Generator,
        area_m: tuple[tuple[float, float], tuple[float, float]] = ((-30.0, 30.0), (-30.0, 30.0)),
        deck_height_m: float = 0.5,
        body_size_m: tuple[float, float] = (1.9, 1.6),
        apriltag_id: int = 0,
    ) -> None:
        self.cfg = render_cfg
        self.calib = calib
        self.r_bc = np.asarray(r_body_cam, float).reshape(3, 3)
        self.t_bc = np.asarray(t_body_cam_m, float).reshape(3)
        self.geometry = geometry
        self.rng = rng
        self.deck_height_m = deck_height_m
        self.body_size_m = body_size_m
        self.width, self.height = calib.width, calib.height
        self._canvas_setup()
        self._k_rows = self.k_ideal.tolist()
        pad = (
            apriltag_texture(geometry, apriltag_id)
            if render_cfg.pad_texture == "apriltag"
            else tag_texture(geometry)
        )
        self._pad_levels = _pyramid(pad, 16)
        self.decoys: list[Decoy] = []
        (ax0, ax1), (ay0, ay1) = _capped(area_m[0]), _capped(area_m[1])
        self._ground_origin = (ax0 - GROUND_MARGIN_M, ay0 - GROUND_MARGIN_M)
        size_x = ax1 - ax0 + 2 * GROUND_MARGIN_M
        size_y = ay1 - ay0 + 2 * GROUND_MARGIN_M
        shape = (int(size_x / GROUND_RES_M), int(size_y / GROUND_RES_M))
        # the ground is a function of the generator's state, the area and the decoy count: a run
        # that starts from the same ones (the same scenario and seed again in this process) takes
        # the texture made before and leaves the generator where making it would have
        key = (shape, self._ground_origin, render_cfg.decoys, repr(rng.bit_generator.state))
        cached = _GROUND_CACHE.pop(key, None)
        if cached is None:  # made before in another process? (sitl/ground_cache.py)
            name = ground_cache.entry_name(key, Path(__file__))
            cached = ground_cache.load(name)
            if cached is None:
                levels = _pyramid(self._make_ground(shape), 64)
                cached = (levels, tuple(self.decoys), rng.bit_generator.state)
                ground_cache.store(name, cached)
            for level in cached[0]:
                level.flags.writeable = False  # shared by the renderers of this key
        made: _GroundEntry = cached
        rng.bit_generator.state = made[2]
        _GROUND_CACHE[key] = made
        while len(_GROUND_CACHE) > GROUND_CACHE_SIZE:
            del _GROUND_CACHE[next(iter(_GROUND_CACHE))]  # the least recently used
        self._ground_levels = list(made[0])
        self.decoys = list(made[1])
        n = self.canvas_w * self.canvas_h
        self._noise = (rng.standard_normal(n + 8192) * render_cfg.noise_std).astype(np.float32)
        if render_cfg.fast_warp:
            self._noise -= np.float32(0.5)  # see render
        yy, xx = np.mgrid[0 : self.height, 0 : self.width].astype(np.float32)
        r2 = ((xx - calib.k[0, 2]) / (0.5 * self.width)) ** 2 + ((yy - calib.k[1, 2]) / (0.5 * self.width)) ** 2
        r2_corner = ((0.5 * self.width) ** 2 + (0.5 * self.height) ** 2) / (0.5 * self.width) ** 2
        # cos^4-like fall-off, scaled so that the corners lose ``vignetting`` of their brightness
        self._vignette = (1.0 - render_cfg.vignetting * r2 / r2_corner).astype(np.float32)

    # ---------------------------------------------------------------- set-up
    def _canvas_setup(self) -> None:
        """The ideal pinhole canvas (larger than the image when the lens distorts) and the remap."""
        k = self.calib.k
        self._maps = None
        if not self.calib.has_distortion:
            self.k_ideal = k.copy()
            self.canvas_w, self.canvas_h = self.width, self.height
            return
        ys, xs = np.mgrid[0 : self.height, 0 : self.width].astype(np.float32)
        pts = np.stack([xs.ravel(), ys.ravel()], axis=1).reshape(-1, 1, 2)
        ideal = cv2.undistortPoints(pts, k, self.calib.dist, P=k).reshape(-1, 2)
        lo = np.floor(ideal.min(axis=0)) - 2
        hi = np.ceil(ideal.max(axis=0)) + 2
        lo = np.maximum(lo, [-self.width, -self.height])
        hi = np.minimum(hi, [2 * self.width, 2 * self.height])
        self.k_ideal = k.copy()
        self.k_ideal[0, 2] -= lo[0]
        self.k_ideal[1, 2] -= lo[1]
        self.canvas_w, self.canvas_h = int(hi[0] - lo[0]), int(hi[1] - lo[1])
        map_x = (ideal[:, 0] - lo[0]).reshape(self.height, self.width).astype(np.float32)
        map_y = (ideal[:, 1] - lo[1]).reshape(self.height, self.width).astype(np.float32)
        self._maps = cv2.convertMaps(map_x, map_y, cv2.CV_16SC2)

    def _make_ground(self, shape: tuple[int, int]) -> np.ndarray:
        rng = self.rng
        ground_u8 = _ground_u8(shape, rng)
        x0, y0 = self._ground_origin
        h, w = shape
        kinds = ("square", "disk", "square_dot", "stripe", "dashes", "zebra", "ring")
        for _ in range(self.cfg.decoys):
            kind = kinds[int(rng.integers(len(kinds)))]
            x = float(rng.uniform(x0 + GROUND_MARGIN_M, x0 + h * GROUND_RES_M - GROUND_MARGIN_M))
            y = float(rng.uniform(y0 + GROUND_MARGIN_M, y0 + w * GROUND_RES_M - GROUND_MARGIN_M))
            size = float(rng.uniform(0.4, 2.0))
            decoy = Decoy(kind, x, y, size, float(rng.uniform(0.0, math.pi)))
            self.decoys.append(decoy)
            self._paint(ground_u8, decoy, rng)
        return ground_u8

    def _paint(self, img: np.ndarray, d: Decoy, rng: np.random.Generator) -> None:
        """Paint one decoy into the ground texture (rows = world x, columns = world y)."""
        x0, y0 = self._ground_origin
        shift, one = 4, 16
        paint = int(PAINT * FULL_SCALE * rng.uniform(0.8, 1.05))
        dark = int(BLACK * FULL_SCALE * 2)
        c, s = math.cos(d.angle_rad), math.sin(d.angle_rad)

        def px(dx: float, dy: float) -> tuple[int, int]:
            wx, wy = d.x_m + c * dx - s * dy, d.y_m + s * dx + c * dy
            return int(round((wy - y0) / GROUND_RES_M * one)), int(round((wx - x0) / GROUND_RES_M * one))

        def rect(cx: float, cy: float, lx: float, ly: float, value: int) -> None:
            pts = [px(cx + a * lx / 2, cy + b * ly / 2) for a, b in ((1, 1), (-1, 1), (-1, -1), (1, -1))]
            cv2.fillPoly(img, [np.array(pts, np.int32)], value, cv2.LINE_AA, shift)

        r_px = int(round(d.size_m / 2 / GROUND_RES_M * one))
        if d.kind == "square":
            rect(0, 0, d.size_m, d.size_m, paint)
        elif d.kind == "square_dot":  # a white square with a dark disk: not the tag's ring and cross
            rect(0, 0, d.size_m, d.size_m, paint)
            cv2.circle(img, px(0, 0), int(r_px * 0.4), dark, -1, cv2.LINE_AA, shift)
        elif d.kind == "disk":
            cv2.circle(img, px(0, 0), r_px, paint, -1, cv2.LINE_AA, shift)
        elif d.kind == "ring":  # a white disk with a dark ring, no cross
            cv2.circle(img, px(0, 0), r_px, paint, -1, cv2.LINE_AA, shift)
            cv2.circle(img, px(0, 0), int(r_px * 0.8), dark, -1, cv2.LINE_AA, shift)
            cv2.circle(img, px(0, 0), int(r_px * 0.6), paint, -1, cv2.LINE_AA, shift)
        elif d.kind == "stripe":
            rect(0, 0, 8.0 * d.size_m, 0.15, paint)
        elif d.kind == "dashes":
            for i in range(-3, 4):
                rect(i * 3.0, 0, 1.5, 0.15, paint)
        else:  # zebra crossing
            for i in range(-3, 4):
                rect(0, i * 0.9, 3.0, 0.45, paint)

    # ---------------------------------------------------------------- geometry
    def camera_pose(self, truth: VehicleTruth) -> tuple[np.ndarray, np.ndarray]:
        """(R_wc, C_w): camera-to-world rotation and the camera centre in world NED."""
        r_wb = quat_to_rot(truth.q_wxyz)
        return r_wb @ self.r_bc, truth.p_m + r_wb @ self.t_bc

    def project(self, r_wc: np.ndarray, c_w: np.ndarray, pts_w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Ideal-canvas pixels (N, 2) and depths (N,) of world points (N, 3)."""
        p_c = (pts_w - c_w) @ r_wc
        z = p_c[:, 2]
        uv = (p_c @ self.k_ideal.T)[:, :2] / np.where(np.abs(z) < 1e-9, 1e-9, z)[:, None]
        return uv, z

    def _pixel(self, r_wc: list[list[float]], c_w: list[float], p_w: list[float]) -> tuple[float, float, float]:
        """``project`` of one point, in floats: (u, v, depth)."""
        dx, dy, dz = p_w[0] - c_w[0], p_w[1] - c_w[1], p_w[2] - c_w[2]
        xc = dx * r_wc[0][0] + dy * r_wc[1][0] + dz * r_wc[2][0]
        yc = dx * r_wc[0][1] + dy * r_wc[1][1] + dz * r_wc[2][1]
        zc = dx * r_wc[0][2] + dy * r_wc[1][2] + dz * r_wc[2][2]
        (k00, k01, k02), (k10, k11, k12), _ = self._k_rows
        zz = 1e-9 if abs(zc) < 1e-9 else zc
        return (k00 * xc + k01 * yc + k02 * zc) / zz, (k10 * xc + k11 * yc + k12 * zc) / zz, zc

    def _plane_h(self, r_wc: np.ndarray, c_w: np.ndarray, z0: float) -> np.ndarray:
        """Homography from world plane (x, y) at height z0 (NED) to canvas pixels."""
        m = np.array([[1.0, 0.0, -c_w[0]], [0.0, 1.0, -c_w[1]], [0.0, 0.0, z0 - c_w[2]]])
        return self.k_ideal @ r_wc.T @ m

    @staticmethod
    def _level(levels: list[np.ndarray], texel_m: float, footprint_m: float) -> tuple[np.ndarray, float]:
        idx = 0
        while idx + 1 < len(levels) and texel_m * 2 ** (idx + 1) <= footprint_m:
            idx += 1
        return levels[idx], texel_m * levels[0].shape[0] / levels[idx].shape[0]

    # ---------------------------------------------------------------- render
    def render(
        self,
        truth: VehicleTruth,
        platform: PlatformTruth | None,
        t_s: float,
        gain: float | None = None,
    ) -> np.ndarray:
        """A (height, width) uint8 frame captured at ``t_s`` from ``truth``'s pose (``platform`` None:
        no platform in the world). ``gain`` overrides the random exposure gain."""
        del t_s  # the truth and platform are already sampled at the capture time
        r_wc, c_w = self.camera_pose(truth)
        height_m = max(0.05, -c_w[2])
        axis_cos = max(0.2, r_wc[2, 2])
        footprint = height_m / axis_cos / self.k_ideal[0, 0]
        size = (self.canvas_w, self.canvas_h)

        img = self._ground(r_wc, c_w, footprint, size)
        if platform is not None:
            self._draw_platform(img, r_wc, c_w, platform)
        fast = self.cfg.fast_warp
        # fast: three passes over the frame, the blur (float32 out), gain and vignetting (float32
        # out), noise with the conversion to uint8 (saturated: the noise buffer then carries the
        # -0.5 that makes OpenCV's rounding the truncation of the exact path's clip-and-cast)
        work: np.ndarray = img if fast else img.astype(np.float32)
        if self.cfg.motion_blur and self.cfg.exposure_s > 0.0:
            work = self._blur(work, truth, platform, r_wc, c_w)
        if self._maps is not None:
            work = np.asarray(cv2.remap(work.astype(np.float32), self._maps[0], self._maps[1], cv2.INTER_LINEAR),
                              np.float32)
        g = float(np.exp(self.rng.normal(0.0, self.cfg.exposure_jitter))) if gain is None else gain
        n = self.width * self.height
        if fast:
            work = cv2.multiply(work, self._vignette, dtype=cv2.CV_32F, scale=g)
            off = int(self.rng.integers(0, self._noise.size - n))
            return cv2.add(work, self._noise[off : off + n].reshape(self.height, self.width), dtype=cv2.CV_8U)
        cv2.multiply(work, self._vignette, dst=work, scale=g)
        off = int(self.rng.integers(0, self._noise.size - n))
        cv2.add(work, self._noise[off : off + n].reshape(self.height, self.width), dst=work)
        np.clip(work, 0.0, 255.0, out=work)
        return work.astype(np.uint8)

    def _ground(self, r_wc: np.ndarray, c_w: np.ndarray, footprint_m: float, size: tuple[int, int]) -> np.ndarray:
        """The ground seen from the camera: a warp of the texture level that matches the pixel
        footprint, at ``cfg.ground_scale`` of the canvas and upsampled to it (with ``fast_warp``
        through OpenCV's constant-border path where the texture covers the whole view)."""
        scale = self.cfg.ground_scale
        out = size
        s_mat = None
        if scale < 1.0:
            out = (max(2, round(size[0] * scale)), max(2, round(size[1] * scale)))
            sx, sy = out[0] / size[0], out[1] / size[1]
            # canvas pixel X -> small pixel (X + 0.5) s - 0.5: the centres cv2.resize aligns
            s_mat = np.array([[sx, 0.0, 0.5 * sx - 0.5], [0.0, sy, 0.5 * sy - 0.5], [0.0, 0.0, 1.0]])
            footprint_m /= min(sx, sy)
        tex, texel = self._level(self._ground_levels, GROUND_RES_M, footprint_m)
        x0, y0 = self._ground_origin
        a_g = np.array([[0.0, texel, x0], [texel, 0.0, y0], [0.0, 0.0, 1.0]])
        h_tex = self._plane_h(r_wc, c_w, 0.0) @ a_g
        if s_mat is not None:
            h_tex = s_mat @ h_tex
        border = _border_for(h_tex, out, tex.shape) if self.cfg.fast_warp else cv2.BORDER_REFLECT
        img = cv2.warpPerspective(tex, h_tex, out, flags=cv2.INTER_LINEAR, borderMode=border)
        if s_mat is not None:
            img = cv2.resize(img, size, interpolation=cv2.INTER_LINEAR)
        return img

    def skip(self, truth: VehicleTruth, platform: PlatformTruth | None, t_s: float, gain: float | None = None) -> None:
        """Make the random draws of ``render`` without the image: for a frame nobody will see (a
        lost frame in the camera worker), so that the frames after it are the ones ``render``
        would have given."""
        del truth, platform, t_s
        if gain is None:
            self.rng.normal(0.0, self.cfg.exposure_jitter)
        self.rng.integers(0, self._noise.size - self.width * self.height)

    def render_frame(self, truth: VehicleTruth, platform: PlatformTruth | None, t_s: float, seq: int) -> Frame:
        """The frame as the companion receives it: the image and its capture time ``t_s``."""
        return Frame(t_s=t_s, seq=seq, image=self.render(truth, platform, t_s))

    def pad_corners_w(self, platform: PlatformTruth, half_m: float) -> np.ndarray:
        """(4, 3) world corners of a square of half side ``half_m`` centred on the tag, on the deck."""
        c, s = math.cos(platform.heading_rad), math.sin(platform.heading_rad)
        pts = []
        for a, b in ((1, 1), (-1, 1), (-1, -1), (1, -1)):
            x, y = a * half_m, b * half_m
            pts.append([platform.p_m[0] + c * x - s * y, platform.p_m[1] + s * x + c * y, platform.p_m[2]])
        return np.array(pts)

    def _draw_platform(self, img: np.ndarray, r_wc: np.ndarray, c_w: np.ndarray, platform: PlatformTruth) -> None:
        c, s = math.cos(platform.heading_rad), math.sin(platform.heading_rad)
        lx, ly = 0.5 * self.body_size_m[0], 0.5 * self.body_size_m[1]
        box = []
        for z in (platform.p_m[2], 0.0):
            for a, b in ((1, 1), (-1, 1), (-1, -1), (1, -1)):
                x, y = a * lx, b * ly
                box.append([platform.p_m[0] + c * x - s * y, platform.p_m[1] + s * x + c * y, z])
        uv, z = self.project(r_wc, c_w, np.array(box))
        if np.any(z <= 0.05):
            return  # the platform is beside or behind the camera: nothing sensible to draw
        hull = cv2.convexHull(np.round(uv * 16).astype(np.int32))
        cv2.fillConvexPoly(img, hull, int(BODY * FULL_SCALE), cv2.LINE_AA, 4)

        corners_uv, _ = self.project(r_wc, c_w, self.pad_corners_w(platform, 0.5 * self.geometry.pad_m))
        lo = np.maximum(np.floor(corners_uv.min(axis=0)) - 1, 0).astype(int)
        hi = np.minimum(np.ceil(corners_uv.max(axis=0)) + 2, [self.canvas_w, self.canvas_h]).astype(int)
        if np.any(hi <= lo):
            return
        depth = float(np.linalg.norm(platform.p_m - c_w))
        footprint = depth / self.k_ideal[0, 0]
        tex, texel = self._level(self._pad_levels, self.geometry.pad_m / PAD_TEXELS, footprint)
        n = tex.shape[0]
        cc = (n - 1) / 2.0
        # texel (u = column, v = row) -> {P}: x = (cc - v) texel, y = (u - cc) texel
        a_p = np.array([[0.0, -texel, cc * texel], [texel, 0.0, -cc * texel], [0.0, 0.0, 1.0]])
        p_to_w = np.array([[c, -s, platform.p_m[0]], [s, c, platform.p_m[1]], [0.0, 0.0, 1.0]])
        shift = np.array([[1.0, 0.0, -lo[0]], [0.0, 1.0, -lo[1]], [0.0, 0.0, 1.0]])
        h = shift @ self._plane_h(r_wc, c_w, platform.p_m[2]) @ p_to_w @ a_p
        roi_size = (int(hi[0] - lo[0]), int(hi[1] - lo[1]))
        if not self.cfg.fast_warp:
            roi = img[lo[1] : hi[1], lo[0] : hi[0]].copy()
            cv2.warpPerspective(tex, h, roi_size, dst=roi, flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_TRANSPARENT)
            img[lo[1] : hi[1], lo[0] : hi[0]] = roi
            return
        # fast: the pad over what is there from a constant-border warp (OpenCV's vectorised path; a
        # transparent-border warp takes twice as long) copied through the mask of the pixels whose
        # centres fall inside the texture's square, the pixels a transparent border would write;
        # the border value is the pad's own edge texel, so the edge pixels blend with it, not black
        pad_img = cv2.warpPerspective(tex, h, roi_size, flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT,
                                      borderValue=int(tex[0, 0]))
        e = n - 1.0
        square = np.array([[0.0, e, e, 0.0], [0.0, 0.0, e, e], [1.0, 1.0, 1.0, 1.0]])
        q = h @ square
        mask = np.zeros((roi_size[1], roi_size[0]), np.uint8)
        quad = np.round((q[:2] / q[2]).T * 16.0).astype(np.int32)
        cv2.fillConvexPoly(mask, quad, 255, cv2.LINE_8, 4)
        cv2.copyTo(pad_img, mask, img[lo[1] : hi[1], lo[0] : hi[0]])

    def _blur(
        self,
        work: np.ndarray,
        truth: VehicleTruth,
        platform: PlatformTruth | None,
        r_wc: np.ndarray,
        c_w: np.ndarray,
    ) -> np.ndarray:
        """Linear motion blur along the image motion of the tag centre (or of the ground point on the
        optical axis when no platform is in view) over the exposure: one kernel for the frame.
        ``work`` (uint8 or float32) comes back float32 when blurred, unchanged when the motion is
        under a pixel."""
        # in floats (a few points and one rotation per frame: numpy's per-call cost dominated)
        dt = self.cfg.exposure_s
        q2 = quat_mul_floats(truth.q_wxyz.tolist(), quat_from_rotvec_floats(*(truth.rates_rad_s * dt).tolist()))
        r = quat_to_rot_floats(q2)
        r_wb2 = [r[0:3], r[3:6], r[6:9]]
        r_bc, t_bc = self.r_bc.tolist(), self.t_bc.tolist()
        r_wc2 = [[sum(r_wb2[i][m] * r_bc[m][j] for m in range(3)) for j in range(3)] for i in range(3)]
        p, v = truth.p_m.tolist(), truth.v_m_s.tolist()
        c_w2 = [p[i] + v[i] * dt + sum(r_wb2[i][m] * t_bc[m] for m in range(3)) for i in range(3)]
        rc, cw = r_wc.tolist(), c_w.tolist()
        target = target2 = None
        if platform is not None:
            pp = platform.p_m.tolist()
            u0, v0, z0 = self._pixel(rc, cw, pp)
            if z0 > 0.1 and 0 <= u0 < self.canvas_w and 0 <= v0 < self.canvas_h:
                pv = platform.v_m_s.tolist()
                target, target2 = pp, [pp[i] + pv[i] * dt for i in range(3)]
        if target is None or target2 is None:
            axis = [rc[0][2], rc[1][2], rc[2][2]]
            lam = -cw[2] / axis[2] if axis[2] > 1e-3 else 10.0
            target = target2 = [cw[i] + lam * axis[i] for i in range(3)]
        u1, v1, _ = self._pixel(rc, cw, target)
        u2, v2, _ = self._pixel(r_wc2, c_w2, target2)
        d = np.array([u2 - u1, v2 - v1])
        length = float(np.hypot(d[0], d[1]))
        if not math.isfinite(length) or length < 1.0:
            return work
        length = min(length, 40.0)
        k = 2 * int(math.ceil(length / 2)) + 1
        kernel = np.zeros((k, k), np.float32)
        u = d / max(np.hypot(d[0], d[1]), 1e-9) * length / 2
        cc = k // 2
        p1 = (int(round((cc - u[0]) * 16)), int(round((cc - u[1]) * 16)))
        p2 = (int(round((cc + u[0]) * 16)), int(round((cc + u[1]) * 16)))
        cv2.line(kernel, p1, p2, 1.0, 1, cv2.LINE_AA, 4)
        kernel /= kernel.sum()
        # float32 in: OpenCV's uint8-to-float32 filter has no vectorised path (15x slower)
        return cv2.filter2D(work.astype(np.float32, copy=False), -1, kernel, borderType=cv2.BORDER_REFLECT)
