"""Ground truth the emulator records and its parts share (world NED, body FRD)."""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, TypeVar

import numpy as np

_T = TypeVar("_T")


def positional_constructor(cls: type[_T]) -> Callable[..., _T]:
    """``make(*values)`` -> a ``cls`` with every field given in declaration order, for a frozen slots
    dataclass without ``__post_init__``: the object ``cls(*values)`` would be, built by setting the
    slots directly (a frozen ``__init__`` goes through ``object.__setattr__`` per field, which costs
    more than the values of the per-physics-step readings). The object stays frozen."""
    if not dataclasses.is_dataclass(cls) or "__post_init__" in vars(cls):
        raise TypeError(f"{cls.__name__} is not a dataclass without __post_init__")
    names = [f.name for f in dataclasses.fields(cls)]
    scope: dict[str, Any] = {"_new": object.__new__, "_cls": cls}
    for name in names:
        slot: Any = vars(cls).get(name)
        if type(slot).__name__ != "member_descriptor":
            raise TypeError(f"{cls.__name__}.{name} is not a slot")
        scope[f"_set_{name}"] = slot.__set__
    body = "".join(f"    _set_{n}(o, {n})\n" for n in names)
    src = f"def make({', '.join(names)}):\n    o = _new(_cls)\n{body}    return o\n"
    exec(compile(src, f"<positional constructor {cls.__name__}>", "exec"), scope)  # from the fields
    return scope["make"]  # type: ignore[no-any-return]


@dataclass(frozen=True, slots=True, eq=False)
class VehicleTruth:
    """The vehicle's true state at ``t_s``."""

    t_s: float
    p_m: np.ndarray  # centre of mass, world NED
    v_m_s: np.ndarray  # world NED
    q_wxyz: np.ndarray  # body FRD -> world NED
    rates_rad_s: np.ndarray  # body FRD
    accel_m_s2: np.ndarray  # world NED acceleration (gravity included in the motion)
    specific_force_m_s2: np.ndarray  # body FRD, what an ideal accelerometer reads
    motors: np.ndarray  # the four motor commands 0..1 as applied (after the motor lag)
    on_ground: bool  # resting on the ground or on the deck


make_vehicle_truth = positional_constructor(VehicleTruth)
