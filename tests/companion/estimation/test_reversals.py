"""TurnReversals: reversals read off the platform estimate's turn rate, and the next one predicted."""

from __future__ import annotations

import math

import numpy as np
import pytest

from companion.estimation.reversals import TurnReversals
from companion.messages import PlatformEstimate


def _est(t_s: float, turn_rad_s: float, lost: bool = False) -> PlatformEstimate:
    return PlatformEstimate(t_s, np.zeros(3), 0.0, 5.0, turn_rad_s, np.eye(6) * 1e-4, lost=lost)


def _feed(rev: TurnReversals, t0_s: float, t1_s: float, turn_rad_s: float, dt_s: float = 0.02) -> None:
    for t in np.arange(t0_s, t1_s, dt_s):
        rev.update(_est(float(t), turn_rad_s))


def test_figure8_reversals_give_their_times_and_interval() -> None:
    rev = TurnReversals(min_turn_rad_s=0.2, min_interval_s=2.0)
    _feed(rev, 0.0, 5.0, 0.8)
    assert math.isnan(rev.last_s) and math.isnan(rev.interval_s) and math.isnan(rev.next_s())
    _feed(rev, 5.0, 12.6, -0.8)
    # one reversal: the interval is the prior lobe (a full turn) at the turn rate now
    assert rev.last_s == pytest.approx(5.0)
    assert rev.interval_s == pytest.approx(2.0 * math.pi / 0.8)
    _feed(rev, 12.6, 20.0, 0.8)
    assert rev.count == 2
    assert rev.last_s == pytest.approx(12.6)
    assert rev.interval_s == pytest.approx(7.6)
    assert rev.next_s() == pytest.approx(20.2)


def test_slow_turns_lost_estimates_and_flip_backs_are_no_reversals() -> None:
    rev = TurnReversals(min_turn_rad_s=0.2, min_interval_s=2.0)
    _feed(rev, 0.0, 3.0, 0.5)
    _feed(rev, 3.0, 6.0, -0.1)  # a straight road's noise around zero: below the threshold
    _feed(rev, 6.0, 8.0, 0.5)
    assert rev.count == 0
    for t in np.arange(8.0, 9.0, 0.02):
        rev.update(_est(float(t), -0.5, lost=True))  # a lost estimate says nothing
    assert rev.count == 0
    _feed(rev, 9.0, 9.5, -0.5)  # a hypothesis taken ...
    _feed(rev, 9.5, 12.0, 0.5)  # ... and dropped 0.5 s later
    assert rev.count == 0 and math.isnan(rev.last_s)
    _feed(rev, 12.0, 14.0, -0.5)
    assert rev.count == 1 and rev.last_s == pytest.approx(12.0)
    rev.reset()
    assert math.isnan(rev.last_s) and math.isnan(rev.interval_s)
