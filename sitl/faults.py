"""Fault injection for the lockstep SITL: what can go wrong, when, and how hard.

A scenario's ``faults:`` mapping names faults by kind; each has a start time ``t_s`` and a
``duration_s`` (default: to the end of the run) and its own severity numbers, all in sim seconds,
world NED metres and the units in the names. ``FaultSpec.parse`` validates it with the config
schema (an unknown fault or a bad value raises ``ConfigError`` naming ``faults.<kind>.<key>``).
``FaultInjector`` applies the faults at the lockstep boundaries:

- MAVLink byte path (sitl/lockstep.py), per packet, with its own seeded generator; "down" is PX4 ->
  companion, "up" is companion -> PX4: ``link_loss_*`` (drop with ``probability``),
  ``link_latency_*`` (each packet ``latency_s`` later), ``link_outage_*`` (every packet dropped);
- the rendered camera frame, before detection: ``camera_lost`` (frames dropped with
  ``probability``), ``camera_frozen`` (the frame of the fault's start delivered again and again,
  with new capture times), ``camera_black`` (all zero), ``camera_overexposed`` (gray levels times
  ``gain``, clipped); ``false_detection``: a second, identical, standing pad ``offset_m`` (world
  x, y) from where the platform was at the fault's start, drawn by the renderer's own ``render``
  and pasted into the frame over the decoy's projected outline;
- the emulator's sensors, through ``Px4Emulator.faults`` (the hooks below): ``range_dropout``
  (readings invalid with ``probability``), ``range_spike`` (readings replaced, with
  ``probability``, by a short return drawn in ``distance_m``), ``vio_jump`` (the VIO origin
  shifted by ``offset_m``), ``vio_drift`` (the origin moving at ``rate_m_s``; the drift stays after
  the fault), ``vio_loss`` (no VIO poses), ``imu_bias`` (a bias step, ``Imu.set_bias_step``);
- the vehicle: ``weak_motor`` (motor ``motor``'s command, and so its thrust, times ``scale``, after
  the mixer and before the dynamics), ``gust`` (a 1 - cos gust of peak ``velocity_m_s`` rising and
  falling over ``rise_s``, added to the scenario's wind);
- the platform: ``platform_brake`` (to ``speed_m_s`` at ``accel_m_s2``, back to the cruise speed
  at the end), ``platform_turn`` (a hard turn of ``radius_m`` to the ``direction`` side, straight
  on along the tangent at the end): both change the emulator's platform path at the fault's start,
  so they can be triggered at run time as well.

``FaultInjector.trigger(kind, t_s, **values)`` adds a fault while a run is going on (tests, a
real-time console); it is validated the same way. Nothing here reads a clock.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np

from companion.config.schema import ConfigError, bounded, choice, from_mapping
from sitl.platform import PlatformPath, PlatformTruth, SpeedEvent, SpeedProfile

FOREVER_S = 1e5


# ------------------------------------------------------------------------------------- the specs


@dataclass(frozen=True)
class WindowSpec:
    """When a fault acts: from ``t_s`` for ``duration_s`` (sim seconds)."""

    t_s: float = bounded(0.0, 0.0, FOREVER_S, "s")
    duration_s: float = bounded(FOREVER_S, 0.0, FOREVER_S, "s")

    @property
    def end_s(self) -> float:
        return self.t_s + self.duration_s

    def active(self, t_s: float) -> bool:
        return self.t_s <= t_s < self.end_s


@dataclass(frozen=True)
class LossSpec(WindowSpec):
    probability: float = bounded(0.5, 0.0, 1.0)


@dataclass(frozen=True)
class LatencySpec(WindowSpec):
    latency_s: float = bounded(0.2, 0.0, 10.0, "s")


@dataclass(frozen=True)
class GainSpec(WindowSpec):
    gain: float = bounded(6.0, 1.0, 100.0)


@dataclass(frozen=True)
class DecoySpec(WindowSpec):
    offset_m: tuple[float, float] = bounded((4.0, 0.0), -100.0, 100.0, "m")


@dataclass(frozen=True)
class RangeSpikeSpec(WindowSpec):
    probability: float = bounded(0.3, 0.0, 1.0)
    distance_m: tuple[float, float] = bounded((0.2, 1.0), 0.0, 20.0, "m")

    def validate(self) -> str:
        if self.distance_m[0] > self.distance_m[1]:
            return "distance_m: the first bound must not be above the second"
        return ""


@dataclass(frozen=True)
class OffsetSpec(WindowSpec):
    offset_m: tuple[float, float, float] = bounded((1.0, 0.0, 0.0), -100.0, 100.0, "m")


@dataclass(frozen=True)
class DriftSpec(WindowSpec):
    rate_m_s: tuple[float, float, float] = bounded((0.1, 0.0, 0.0), -10.0, 10.0, "m/s")


@dataclass(frozen=True)
class ImuBiasSpec(WindowSpec):
    accel_m_s2: tuple[float, float, float] = bounded((0.0, 0.0, 0.0), -20.0, 20.0, "m/s^2")
    gyro_rad_s: tuple[float, float, float] = bounded((0.0, 0.0, 0.0), -2.0, 2.0, "rad/s")


@dataclass(frozen=True)
class WeakMotorSpec(WindowSpec):
    motor: int = bounded(0, 0, 3)  # PX4 quad-x order
    scale: float = bounded(0.7, 0.0, 1.0)


@dataclass(frozen=True)
class GustSpec(WindowSpec):
    duration_s: float = bounded(4.0, 0.0, FOREVER_S, "s")
    velocity_m_s: tuple[float, float, float] = bounded((5.0, 0.0, 0.0), -40.0, 40.0, "m/s")
    rise_s: float = bounded(1.0, 0.01, 60.0, "s")

    def at(self, t_s: float) -> np.ndarray:
        """The gust's air velocity at ``t_s`` (world NED, m/s): 1 - cos up, hold, 1 - cos down."""
        if not self.active(t_s):
            return np.zeros(3)
        x = min(1.0, (t_s - self.t_s) / self.rise_s, (self.end_s - t_s) / self.rise_s)
        return np.asarray(self.velocity_m_s, float) * (0.5 * (1.0 - math.cos(math.pi * x)))


@dataclass(frozen=True)
class BrakeSpec(WindowSpec):
    speed_m_s: float = bounded(0.0, 0.0, 30.0, "m/s")
    accel_m_s2: float = bounded(3.0, 0.01, 20.0, "m/s^2")


@dataclass(frozen=True)
class TurnSpec(WindowSpec):
    radius_m: float = bounded(4.0, 0.5, 1000.0, "m")
    direction: str = choice("right", ("right", "left"))


FAULT_KINDS: dict[str, type[WindowSpec]] = {
    "link_loss_up": LossSpec,
    "link_loss_down": LossSpec,
    "link_latency_up": LatencySpec,
    "link_latency_down": LatencySpec,
    "link_outage_up": WindowSpec,
    "link_outage_down": WindowSpec,
    "camera_lost": LossSpec,
    "camera_frozen": WindowSpec,
    "camera_black": WindowSpec,
    "camera_overexposed": GainSpec,
    "false_detection": DecoySpec,
    "range_dropout": LossSpec,
    "range_spike": RangeSpikeSpec,
    "vio_jump": OffsetSpec,
    "vio_drift": DriftSpec,
    "vio_loss": WindowSpec,
    "imu_bias": ImuBiasSpec,
    "weak_motor": WeakMotorSpec,
    "gust": GustSpec,
    "platform_brake": BrakeSpec,
    "platform_turn": TurnSpec,
}


@dataclass(frozen=True)
class Fault:
    kind: str
    spec: Any  # one of the *Spec classes above, by FAULT_KINDS[kind]


@dataclass(frozen=True)
class FaultSpec:
    """The validated ``faults:`` of a scenario: one fault per kind."""

    faults: tuple[Fault, ...] = ()

    @staticmethod
    def parse(data: Any, source: str = "scenario") -> FaultSpec:
        if data is None:
            return FaultSpec()
        if not isinstance(data, dict):
            raise ConfigError(source, "faults", f"expected a mapping, got {type(data).__name__}")
        out = []
        for kind, values in data.items():
            out.append(Fault(str(kind), parse_fault(kind, values, source)))
        return FaultSpec(tuple(out))

    def kinds(self) -> tuple[str, ...]:
        return tuple(f.kind for f in self.faults)


def parse_fault(kind: Any, values: Any, source: str = "scenario") -> WindowSpec:
    """One fault's spec from its mapping; ConfigError names ``faults.<kind>[.<key>]``."""
    cls = FAULT_KINDS.get(kind) if isinstance(kind, str) else None
    if cls is None:
        raise ConfigError(source, f"faults.{kind}", f"unknown fault; allowed: {', '.join(sorted(FAULT_KINDS))}")
    if values is None:
        values = {}
    if not isinstance(values, dict):
        raise ConfigError(source, f"faults.{kind}", f"expected a mapping, got {type(values).__name__}")
    return from_mapping(cls, values, source, prefix=f"faults.{kind}")


# ---------------------------------------------------------------------------- the hard turn path


@dataclass(frozen=True, slots=True)
class TurnedPath:
    """``base`` until ``t_turn_s``, then an arc of ``radius_m`` (``sign`` +1 right, -1 left) at the
    base's speed, then (from ``t_straight_s``) straight on along the tangent. Position and heading
    are continuous; the curvature steps (a hard turn). Duck-types ``PlatformPath`` for the Surface."""

    base: Any  # PlatformPath or another TurnedPath
    t_turn_s: float
    radius_m: float
    sign: float
    t_straight_s: float = math.inf

    @property
    def deck_height_m(self) -> float:
        return float(self.base.deck_height_m)

    @property
    def speed(self) -> SpeedProfile:
        return self.base.speed  # type: ignore[no-any-return]

    def _arc(self, t_s: float) -> float:
        return float(self.speed.at(t_s)[0])

    def state(self, t_s: float) -> PlatformTruth:
        if t_s < self.t_turn_s:
            return self.base.state(t_s)  # type: ignore[no-any-return]
        st0 = self.base.state(self.t_turn_s)
        s_now, v, a_t = self.speed.at(t_s)
        ds = s_now - self._arc(self.t_turn_s)
        r, k = self.radius_m, self.sign
        h0 = st0.heading_rad
        ds_arc = ds if t_s < self.t_straight_s else self._arc(self.t_straight_s) - self._arc(self.t_turn_s)
        # the centre is to the side of the turn; the heading turns by ds / r
        cx = st0.p_m[0] - k * r * math.sin(h0)
        cy = st0.p_m[1] + k * r * math.cos(h0)
        h = h0 + k * ds_arc / r
        x = cx + k * r * math.sin(h)
        y = cy - k * r * math.cos(h)
        kappa = k / r
        if t_s >= self.t_straight_s:
            rest = ds - ds_arc
            x, y, kappa = x + rest * math.cos(h), y + rest * math.sin(h), 0.0
        h = math.atan2(math.sin(h), math.cos(h))
        c, sn = math.cos(h), math.sin(h)
        a_n = kappa * v * v
        return PlatformTruth(
            t_s=t_s, p_m=np.array([x, y, st0.p_m[2]]), v_m_s=np.array([v * c, v * sn, 0.0]),
            a_m_s2=np.array([a_t * c - a_n * sn, a_t * sn + a_n * c, 0.0]), heading_rad=h, speed_m_s=v,
            turn_rate_rad_s=kappa * v,
        )


def with_speed_events(path: Any, events: tuple[SpeedEvent, ...]) -> Any:
    """The same path with more speed events (a PlatformPath, or a TurnedPath around one)."""
    if isinstance(path, TurnedPath):
        return dataclasses.replace(path, base=with_speed_events(path.base, events))
    assert isinstance(path, PlatformPath)
    speed = SpeedProfile(path.speed.speed_m_s, tuple(path.speed.events) + tuple(events))
    return dataclasses.replace(path, speed=speed)


# ---------------------------------------------------------------------------------- the injector


class FaultInjector:
    """Applies a ``FaultSpec`` (and faults triggered at run time) at the lockstep boundaries.

    ``rng`` gives every random draw (packet loss, frame loss, range faults) so a seeded run with
    faults is as deterministic as one without. ``attach(emulator, renderer)`` connects the emulator's
    hooks (``Px4Emulator.faults``) and, for ``false_detection``, the camera renderer.
    """

    def __init__(self, spec: FaultSpec, rng: np.random.Generator) -> None:
        self.rng = rng
        self.faults: list[Fault] = list(spec.faults)
        self.emulator: Any = None
        self.renderer: Any = None
        self.counts: dict[str, int] = {}  # how often each fault acted (packets, frames, readings)
        self._started: set[int] = set()
        self._ended: set[int] = set()
        self._frozen: dict[int, np.ndarray] = {}
        self._decoy: dict[int, PlatformTruth] = {}
        self._drift_m = np.zeros(3)
        self._drift_t_s: float | None = None
        self._cruise_m_s: float | None = None

    # -------------------------------------------------------------------- set-up and run time
    def attach(self, emulator: Any, renderer: Any = None) -> None:
        self.emulator = emulator
        self.renderer = renderer
        emulator.faults = self

    def trigger(self, kind: str, t_s: float, **values: Any) -> WindowSpec:
        """Add fault ``kind`` from ``t_s`` on (``duration_s`` and the severity in ``values``)."""
        spec = parse_fault(kind, {**values, "t_s": float(t_s)}, "trigger")
        self.faults.append(Fault(kind, spec))
        return spec

    def _active(self, kind: str, t_s: float) -> list[tuple[int, Any]]:
        return [(i, f.spec) for i, f in enumerate(self.faults) if f.kind == kind and f.spec.active(t_s)]

    def _count(self, kind: str) -> None:
        self.counts[kind] = self.counts.get(kind, 0) + 1

    # -------------------------------------------------------------------- once per physics step
    def before_step(self, t_s: float) -> None:
        """Edge-triggered faults (IMU bias, platform path changes) at their start and end."""
        for i, f in enumerate(self.faults):
            spec = f.spec
            if i not in self._started and t_s >= spec.t_s:
                self._started.add(i)
                self._start(f, t_s)
            if i in self._started and i not in self._ended and t_s >= spec.end_s:
                self._ended.add(i)
                self._end(f)

    def _start(self, f: Fault, t_s: float) -> None:
        emu, spec = self.emulator, f.spec
        self._count(f.kind)
        if emu is None:
            return
        if f.kind == "imu_bias":
            emu.imu.set_bias_step(np.asarray(spec.accel_m_s2, float), np.asarray(spec.gyro_rad_s, float))
        elif f.kind == "platform_brake":
            path = emu.platform_path
            self._cruise_m_s = float(path.speed.at(t_s)[1])
            events = [SpeedEvent(t_s, spec.speed_m_s, spec.accel_m_s2)]
            if spec.end_s < FOREVER_S:
                events.append(SpeedEvent(spec.end_s, self._cruise_m_s, spec.accel_m_s2))
            emu.set_platform_path(with_speed_events(path, tuple(events)))
        elif f.kind == "platform_turn":
            sign = 1.0 if spec.direction == "right" else -1.0
            emu.set_platform_path(TurnedPath(emu.platform_path, t_s, spec.radius_m, sign, spec.end_s))

    def _end(self, f: Fault) -> None:
        if f.kind == "imu_bias" and self.emulator is not None:
            self.emulator.imu.set_bias_step(np.zeros(3), np.zeros(3))

    # -------------------------------------------------------------------- MAVLink byte path
    def link(self, direction: str, t_s: float) -> float | None:
        """The extra delay of one packet on ``direction`` ("up" | "down") sent at ``t_s``, or None
        when it is lost."""
        if self._active(f"link_outage_{direction}", t_s):
            self._count(f"link_outage_{direction}")
            return None
        for _, spec in self._active(f"link_loss_{direction}", t_s):
            if self.rng.random() < spec.probability:
                self._count(f"link_loss_{direction}")
                return None
        delay = 0.0
        for _, spec in self._active(f"link_latency_{direction}", t_s):
            delay += spec.latency_s
        return delay

    # -------------------------------------------------------------------- camera
    def frame(self, image: np.ndarray, t_s: float, truth: Any, platform: PlatformTruth | None) -> np.ndarray | None:
        """The frame as the fault leaves it (a new array when changed), or None when lost."""
        for _, spec in self._active("camera_lost", t_s):
            if self.rng.random() < spec.probability:
                self._count("camera_lost")
                return None
        for i, _ in self._active("false_detection", t_s):
            image = self._paste_decoy(i, image, t_s, truth, platform)
        for i, _ in self._active("camera_frozen", t_s):
            if i not in self._frozen:
                self._frozen[i] = image.copy()
            self._count("camera_frozen")
            image = self._frozen[i]
        for _, spec in self._active("camera_overexposed", t_s):
            self._count("camera_overexposed")
            image = cv2.convertScaleAbs(image, alpha=spec.gain)
        if self._active("camera_black", t_s):
            self._count("camera_black")
            image = np.zeros_like(image)
        return image

    def _paste_decoy(
        self, index: int, image: np.ndarray, t_s: float, truth: Any, platform: PlatformTruth | None
    ) -> np.ndarray:
        r = self.renderer
        if r is None:
            return image
        decoy = self._decoy.get(index)
        if decoy is None:
            spec = self.faults[index].spec
            base = platform if platform is not None else self.emulator.platform_truth
            p = np.array([base.p_m[0] + spec.offset_m[0], base.p_m[1] + spec.offset_m[1], base.p_m[2]])
            decoy = PlatformTruth(t_s, p, np.zeros(3), np.zeros(3), base.heading_rad, 0.0, 0.0)
            self._decoy[index] = decoy
        # the decoy's outline (its body from the deck down to the ground) in the image
        r_wc, c_w = r.camera_pose(truth)
        lx, ly = 0.5 * r.body_size_m[0], 0.5 * r.body_size_m[1]
        c, s = math.cos(decoy.heading_rad), math.sin(decoy.heading_rad)
        box = [
            [decoy.p_m[0] + c * a * lx - s * b * ly, decoy.p_m[1] + s * a * lx + c * b * ly, z]
            for z in (decoy.p_m[2], 0.0)
            for a, b in ((1, 1), (-1, 1), (-1, -1), (1, -1))
        ]
        uv, z = r.project(r_wc, c_w, np.array(box))
        if np.any(z <= 0.05) or not np.all(np.isfinite(uv)):
            return image
        hull = cv2.convexHull(np.round(uv).astype(np.int32))
        mask = np.zeros(image.shape[:2], np.uint8)
        cv2.fillConvexPoly(mask, hull, 255)
        if not mask.any():
            return image
        self._count("false_detection")
        # the renderer's own picture of the decoy pad (the same tag), pasted over its outline
        other = r.render(truth, decoy, t_s, gain=1.0)
        out = image.copy()
        out[mask > 0] = other[mask > 0]
        return out

    # -------------------------------------------------------------------- emulator hooks
    def range_reading(self, reading: Any, t_s: float) -> Any:
        """A rangefinder reading (sitl.sensors.RangeReading) as the faults leave it."""
        for _, spec in self._active("range_dropout", t_s):
            if self.rng.random() < spec.probability:
                self._count("range_dropout")
                return dataclasses.replace(reading, distance_m=math.nan, signal_quality=1)
        for _, spec in self._active("range_spike", t_s):
            if self.rng.random() < spec.probability:
                self._count("range_spike")
                d = float(self.rng.uniform(*spec.distance_m))
                d = max(reading.min_m, min(reading.max_m, d))
                return dataclasses.replace(reading, distance_m=d, signal_quality=100)
        return reading

    def vio_reading(self, reading: Any, t_s: float) -> Any:
        """A visual-inertial pose (sitl.sensors.VioReading), shifted, or None when lost."""
        if self._active("vio_loss", t_s):
            self._count("vio_loss")
            return None
        if self._drift_t_s is not None:
            # the drift over the part of (last reading, now] inside each drift window
            for f in self.faults:
                if f.kind == "vio_drift":
                    dt = min(t_s, f.spec.end_s) - max(self._drift_t_s, f.spec.t_s)
                    if dt > 0.0:
                        self._drift_m = self._drift_m + np.asarray(f.spec.rate_m_s, float) * dt
        self._drift_t_s = t_s
        offset = self._drift_m.copy()
        for _, spec in self._active("vio_jump", t_s):
            offset = offset + np.asarray(spec.offset_m, float)
        if not np.any(offset):
            return reading
        self._count("vio_offset")
        return dataclasses.replace(reading, p_m=reading.p_m + offset)

    def motors(self, motors: np.ndarray, t_s: float) -> np.ndarray:
        """The four motor commands (0..1, PX4 order) after the weak-motor faults."""
        weak = self._active("weak_motor", t_s)
        if not weak:
            return motors
        out = np.array(motors, float)
        for _, spec in weak:
            out[spec.motor] *= spec.scale
        return out

    def wind(self, t_s: float) -> np.ndarray:
        """The gusts' air velocity added to the scenario's wind (world NED, m/s)."""
        total = np.zeros(3)
        for _, spec in self._active("gust", t_s):
            total = total + spec.at(t_s)
        return total


__all__ = ["FAULT_KINDS", "Fault", "FaultInjector", "FaultSpec", "TurnedPath", "parse_fault"]
