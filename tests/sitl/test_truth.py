import dataclasses
from typing import Any

import numpy as np
import pytest

from sitl.truth import VehicleTruth, make_vehicle_truth, positional_constructor


def _values() -> tuple[Any, ...]:
    return (1.25, np.array([1.0, 2.0, -3.0]), np.array([0.5, 0.0, 0.1]), np.array([1.0, 0.0, 0.0, 0.0]),
            np.zeros(3), np.array([0.0, 0.0, 9.81]), np.array([0.0, 0.0, -9.81]), np.full(4, 0.5), True)


def test_positional_constructor_gives_the_dataclass_it_would_build() -> None:
    values = _values()
    fast, slow = make_vehicle_truth(*values), VehicleTruth(*values)
    assert type(fast) is VehicleTruth
    for f in dataclasses.fields(VehicleTruth):
        assert getattr(fast, f.name) is getattr(slow, f.name)
    with pytest.raises(dataclasses.FrozenInstanceError):
        fast.t_s = 2.0  # type: ignore[misc]


def test_positional_constructor_refuses_a_class_without_slots() -> None:
    @dataclasses.dataclass(frozen=True)
    class Plain:
        x: float

    with pytest.raises(TypeError):
        positional_constructor(Plain)
    with pytest.raises(TypeError):
        make_vehicle_truth(1.0)  # every field is required
