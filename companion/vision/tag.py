"""The landing tag's geometry in the platform frame {P} (CONTRACTS.md), from VisionConfig.

{P}: origin at the tag centre on the pad's top surface, x along the platform's heading, y to its
right, z down (so {P} is parallel to world NED when the heading is north). Every model point lies in
the plane z = 0; units are metres.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from companion.vision.config import VisionConfig


@dataclass(frozen=True, eq=False)
class TagGeometry:
    """Sizes of the tag (m) and its model points in {P}."""

    square_m: float = 1.20
    ring_outer_m: float = 1.00  # diameter
    ring_width_m: float = 0.10
    cross_length_m: float = 0.60
    cross_width_m: float = 0.12
    pad_m: float = 1.50
    apriltag_m: float = 1.20

    @classmethod
    def from_config(cls, cfg: VisionConfig, pad_m: float = 1.50) -> TagGeometry:
        return cls(
            square_m=cfg.tag_square_m,
            ring_outer_m=cfg.ring_outer_diameter_m,
            ring_width_m=cfg.ring_width_m,
            cross_length_m=cfg.cross_length_m,
            cross_width_m=cfg.cross_width_m,
            pad_m=pad_m,
            apriltag_m=cfg.apriltag_size_m,
        )

    @property
    def ring_outer_radius_m(self) -> float:
        return 0.5 * self.ring_outer_m

    @property
    def ring_inner_radius_m(self) -> float:
        return 0.5 * self.ring_outer_m - self.ring_width_m

    def square_corners(self) -> np.ndarray:
        """(4, 3) corners of the white square, counter-clockwise seen from above (+z down, so
        from -z): (+x,+y), (-x,+y), (-x,-y), (+x,-y)."""
        h = 0.5 * self.square_m
        return np.array([[h, h, 0.0], [-h, h, 0.0], [-h, -h, 0.0], [h, -h, 0.0]])

    def cross_corners(self) -> np.ndarray:
        """(12, 3) corners of the cross outline in order around it; the inner (concave) corners are
        rows 2, 5, 8 and 11, at (±w/2, ±w/2)."""
        a, w = 0.5 * self.cross_length_m, 0.5 * self.cross_width_m
        pts = [
            (a, -w), (a, w), (w, w), (w, a), (-w, a), (-w, w),
            (-a, w), (-a, -w), (-w, -w), (-w, -a), (w, -a), (w, -w),
        ]  # fmt: skip
        return np.array([[x, y, 0.0] for x, y in pts])

    def cross_inner_corners(self) -> np.ndarray:
        return self.cross_corners()[[2, 5, 8, 11]]

    def circle_points(self, radius_m: float, angles_rad: np.ndarray) -> np.ndarray:
        """Points on a circle of the ring at the given polar angles in {P}."""
        return np.stack(
            [radius_m * np.cos(angles_rad), radius_m * np.sin(angles_rad), np.zeros_like(angles_rad)], axis=1
        )

    def apriltag_corners(self) -> np.ndarray:
        """(4, 3) outer corners of the AprilTag's black border in OpenCV's ArUco order (top-left,
        top-right, bottom-right, bottom-left as printed, with the print's top towards +x)."""
        h = 0.5 * self.apriltag_m
        return np.array([[h, -h, 0.0], [h, h, 0.0], [-h, h, 0.0], [-h, -h, 0.0]])
