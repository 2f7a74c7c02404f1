"""What the vehicle can touch and see below it: the flat ground at z = 0 and the moving landing deck.

World NED (z down). The ground is the plane z = 0. The deck is a solid box: its top is the square
pad of side ``pad_size_m`` at z = -deck_height_m, centred on the platform's tag centre with its edges
along and across the platform's heading; its sides go down to the ground. The deck moves as a rigid
body with the platform (velocity of the tag centre plus the turn rate about world z), so a point on
the deck away from the centre has the velocity ``v_c + omega x r``.

Every query takes the time ``t_s``; the platform state is computed once per distinct time and kept,
because the dynamics asks several points (the four feet) at the same instant.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from sitl.platform import PlatformPath

GROUND = "ground"
DECK = "deck"


@dataclass(frozen=True, slots=True, eq=False)
class SurfacePoint:
    """The surface below a horizontal position at one time (world NED)."""

    z_m: float  # height of the surface as NED z: 0 on the ground, -deck_height_m on the deck
    v_m_s: np.ndarray  # velocity of the surface point, world NED
    kind: str  # "ground" | "deck"


@dataclass(frozen=True, slots=True)
class DeckPose:
    """The deck's rigid-body state at one time (world NED): centre, heading, velocity, turn rate."""

    x_m: float
    y_m: float
    z_m: float
    heading_rad: float
    cos_h: float
    sin_h: float
    vx_m_s: float
    vy_m_s: float
    turn_rate_rad_s: float


class Surface:
    """Ground plus an optional moving deck (``platform`` None: ground only)."""

    def __init__(self, platform: PlatformPath | None, pad_size_m: float) -> None:
        if not pad_size_m > 0.0:
            raise ValueError(f"pad_size_m must be positive, not {pad_size_m}")
        self.platform = platform
        self.pad_size_m = float(pad_size_m)
        self._half = 0.5 * self.pad_size_m
        self._deck_t_s = math.nan
        self._deck: DeckPose | None = None

    @property
    def top_z_m(self) -> float:
        """The highest surface point as NED z (the deck top, or 0 without a deck)."""
        if self.platform is None:
            return 0.0
        return -self.platform.deck_height_m

    def deck(self, t_s: float) -> DeckPose | None:
        """The deck's pose at ``t_s`` (None without a platform)."""
        if self.platform is None:
            return None
        if t_s != self._deck_t_s:
            st = self.platform.state(t_s)
            h = st.heading_rad
            self._deck = DeckPose(
                float(st.p_m[0]),
                float(st.p_m[1]),
                float(st.p_m[2]),
                h,
                math.cos(h),
                math.sin(h),
                float(st.v_m_s[0]),
                float(st.v_m_s[1]),
                st.turn_rate_rad_s,
            )
            self._deck_t_s = t_s
        return self._deck

    def to_deck(self, x_m: float, y_m: float, t_s: float) -> tuple[float, float]:
        """World (x, y) -> deck coordinates (u along the heading, v to the right), metres."""
        d = self.deck(t_s)
        if d is None:
            return x_m, y_m
        dx, dy = x_m - d.x_m, y_m - d.y_m
        return d.cos_h * dx + d.sin_h * dy, -d.sin_h * dx + d.cos_h * dy

    def from_deck(self, u_m: float, v_m: float, t_s: float) -> tuple[float, float]:
        """Deck coordinates -> world (x, y), metres."""
        d = self.deck(t_s)
        if d is None:
            return u_m, v_m
        return d.x_m + d.cos_h * u_m - d.sin_h * v_m, d.y_m + d.sin_h * u_m + d.cos_h * v_m

    def on_pad(self, x_m: float, y_m: float, t_s: float) -> bool:
        """Whether (x, y) lies over the pad square at ``t_s``."""
        if self.platform is None:
            return False
        u, v = self.to_deck(x_m, y_m, t_s)
        return abs(u) <= self._half and abs(v) <= self._half

    def below_fast(self, x_m: float, y_m: float, t_s: float) -> tuple[float, float, float, float, str]:
        """``below`` as plain floats for the dynamics' inner loop: (z, vx, vy, vz, kind)."""
        d = self.deck(t_s)
        if d is None:
            return 0.0, 0.0, 0.0, 0.0, GROUND
        dx, dy = x_m - d.x_m, y_m - d.y_m
        u = d.cos_h * dx + d.sin_h * dy
        v = -d.sin_h * dx + d.cos_h * dy
        if abs(u) > self._half or abs(v) > self._half:
            return 0.0, 0.0, 0.0, 0.0, GROUND
        w = d.turn_rate_rad_s  # about world z (down): positive turns north towards east
        return d.z_m, d.vx_m_s - w * dy, d.vy_m_s + w * dx, 0.0, DECK

    def below_many(
        self, points_xy_m: list[tuple[float, float]], t_s: float
    ) -> list[tuple[float, float, float, str, float, float]]:
        """``below`` for several points at one time, as floats: (z, vx, vy, kind, u, v) each.

        (u, v) are the point's deck coordinates when kind is "deck", its world (x, y) otherwise.
        The surface is horizontal and the deck moves in the plane, so the surface's vertical
        velocity is 0. One call per physics step for all the feet keeps the contact model cheap.
        """
        d = self.deck(t_s)
        if d is None:
            return [(0.0, 0.0, 0.0, GROUND, x, y) for x, y in points_xy_m]
        half, c, s, w = self._half, d.cos_h, d.sin_h, d.turn_rate_rad_s
        out = []
        for x, y in points_xy_m:
            dx, dy = x - d.x_m, y - d.y_m
            u, v = c * dx + s * dy, -s * dx + c * dy
            if -half <= u <= half and -half <= v <= half:
                out.append((d.z_m, d.vx_m_s - w * dy, d.vy_m_s + w * dx, DECK, u, v))
            else:
                out.append((0.0, 0.0, 0.0, GROUND, x, y))
        return out

    def below(self, x_m: float, y_m: float, t_s: float) -> SurfacePoint:
        """The surface directly below (or at) world (x, y) at ``t_s``."""
        z, vx, vy, vz, kind = self.below_fast(x_m, y_m, t_s)
        return SurfacePoint(z, np.array([vx, vy, vz]), kind)

    def height_above(self, x_m: float, y_m: float, z_m: float, t_s: float) -> float:
        """Vertical distance from NED point (x, y, z) down to the surface below it (m, positive above)."""
        return self.below_fast(x_m, y_m, t_s)[0] - z_m

    def ray_distance(
        self, origin_m: np.ndarray | Sequence[float], direction: np.ndarray | Sequence[float], t_s: float
    ) -> tuple[float, str]:
        """Distance along a ray (world NED, ``direction`` need not be unit) to the first surface hit.

        Returns (distance in metres, kind) or (inf, "") when the ray points level or up and misses the
        deck. The deck is a solid box, so a slanted ray can hit its side wall.
        """
        ox, oy, oz = float(origin_m[0]), float(origin_m[1]), float(origin_m[2])
        dx, dy, dz = float(direction[0]), float(direction[1]), float(direction[2])
        norm = math.sqrt(dx * dx + dy * dy + dz * dz)
        if norm == 0.0:
            raise ValueError("ray direction must be non-zero")
        dx, dy, dz = dx / norm, dy / norm, dz / norm
        best, kind = math.inf, ""
        if dz > 1e-9 and oz < 0.0:
            best, kind = -oz / dz, GROUND
        d = self.deck(t_s)
        if d is not None:
            hit = self._ray_box(ox - d.x_m, oy - d.y_m, oz, dx, dy, dz, d)
            if hit < best:
                best, kind = hit, DECK
        return best, kind

    def _ray_box(
        self, rx: float, ry: float, oz: float, dx: float, dy: float, dz: float, d: DeckPose
    ) -> float:
        """Slab intersection of a ray (origin relative to the deck centre) with the deck box."""
        c, s = d.cos_h, d.sin_h
        ou, ov = c * rx + s * ry, -s * rx + c * ry
        du, dv = c * dx + s * dy, -s * dx + c * dy
        t_near, t_far = 0.0, math.inf
        for o, dd, lo, hi in (
            (ou, du, -self._half, self._half),
            (ov, dv, -self._half, self._half),
            (oz, dz, d.z_m, 0.0),
        ):
            if abs(dd) < 1e-12:
                if o < lo or o > hi:
                    return math.inf
                continue
            t1, t2 = (lo - o) / dd, (hi - o) / dd
            if t1 > t2:
                t1, t2 = t2, t1
            t_near, t_far = max(t_near, t1), min(t_far, t2)
            if t_near > t_far:
                return math.inf
        return t_near
