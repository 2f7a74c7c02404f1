"""Rendered frames for the vision tests (a small world, so that set-up stays fast)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from companion.geometry import quat_from_euler
from companion.vision.calibration import CameraCalibration
from companion.vision.config import CameraConfig, VisionConfig
from companion.vision.tag import TagGeometry
from sitl.camera import CameraRenderer
from sitl.config import RenderConfig
from sitl.platform import PlatformTruth
from sitl.truth import VehicleTruth


def make_truth(p, rpy=(0.0, 0.0, 0.0), v=(0.0, 0.0, 0.0), w=(0.0, 0.0, 0.0)) -> VehicleTruth:
    z = np.zeros(3)
    return VehicleTruth(0.0, np.array(p, float), np.array(v, float), quat_from_euler(*rpy),
                        np.array(w, float), z, z, np.zeros(4), False)  # fmt: skip


def make_platform(xy=(0.0, 0.0), heading=0.3, speed=2.0) -> PlatformTruth:
    v = speed * np.array([math.cos(heading), math.sin(heading), 0.0])
    return PlatformTruth(0.0, np.array([xy[0], xy[1], -0.5]), v, np.zeros(3), heading, speed, 0.0)


def make_renderer(seed=3, pad_texture="tag", decoys=20, **kw) -> CameraRenderer:
    cam = CameraConfig()
    return CameraRenderer(
        RenderConfig(decoys=decoys, pad_texture=pad_texture, **kw),
        CameraCalibration(),
        np.asarray(cam.r_body_cam).reshape(3, 3),
        np.asarray(cam.t_body_cam_m),
        TagGeometry.from_config(VisionConfig()),
        np.random.default_rng(seed),
        area_m=((-6.0, 6.0), (-6.0, 6.0)),
    )


@pytest.fixture(scope="session")
def renderer() -> CameraRenderer:
    return make_renderer()


@pytest.fixture(scope="session")
def april_renderer() -> CameraRenderer:
    return make_renderer(pad_texture="apriltag", decoys=0)


def true_t_cam(renderer: CameraRenderer, truth: VehicleTruth, plat: PlatformTruth) -> np.ndarray:
    r_wc, c_w = renderer.camera_pose(truth)
    return (plat.p_m - c_w) @ r_wc
