import numpy as np

from companion.vision.config import VisionConfig
from companion.vision.tag import TagGeometry


def test_contract_geometry():
    g = TagGeometry.from_config(VisionConfig())
    np.testing.assert_allclose(np.abs(g.square_corners()[:, :2]), 0.6)
    np.testing.assert_allclose(np.abs(g.cross_inner_corners()[:, :2]), 0.06)
    assert g.ring_outer_radius_m == 0.5 and abs(g.ring_inner_radius_m - 0.4) < 1e-12
    ends = np.abs(g.cross_corners()[:, :2]).max(axis=1)
    assert np.isclose(ends, 0.3).sum() == 8


def test_cross_outline_is_counter_clockwise_and_simple():
    pts = TagGeometry().cross_corners()[:, :2]
    area = 0.5 * np.sum(pts[:, 0] * np.roll(pts[:, 1], -1) - np.roll(pts[:, 0], -1) * pts[:, 1])
    assert np.isclose(area, 2 * 0.6 * 0.12 - 0.12**2)
