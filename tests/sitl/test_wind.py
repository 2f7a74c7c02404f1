"""Wind: mean from its direction, gust statistics, determinism independent of query order."""

from __future__ import annotations

import numpy as np
import pytest

from sitl.wind import Wind


def test_mean_blows_from_direction() -> None:
    w = Wind(5.0, 90.0, 0.0, np.random.default_rng(0))  # from the east
    assert np.allclose(w.at(12.3), [0.0, -5.0, 0.0], atol=1e-12)


def test_gust_sigma_and_correlation() -> None:
    w = Wind(2.0, 0.0, 1.5, np.random.default_rng(1))
    ts = np.arange(0.0, 3000.0, 0.5)
    g = np.array([w.gust_at(t) for t in ts])
    assert g[:, 0].std() == pytest.approx(1.5, rel=0.15)
    assert g[:, 1].std() == pytest.approx(1.5, rel=0.15)
    assert g[:, 2].std() == pytest.approx(0.75, rel=0.15)
    tau = w.correlation_s[0]  # 10 s at 2 m/s mean (30 m / 3 m/s floor)
    lag = int(round(tau / 0.5))
    x = g[:, 0]
    rho = np.corrcoef(x[:-lag], x[lag:])[0, 1]
    assert rho == pytest.approx(np.exp(-1.0), abs=0.1)


def test_same_seed_same_wind_in_any_query_order() -> None:
    a = Wind(3.0, 45.0, 1.0, np.random.default_rng(7))
    b = Wind(3.0, 45.0, 1.0, np.random.default_rng(7))
    times = [0.0, 1.234, 7.5, 20.0]
    forward = [a.at(t) for t in times]
    backward = [b.at(t) for t in reversed(times)][::-1]
    for x, y in zip(forward, backward, strict=True):
        assert np.array_equal(x, y)
    c = Wind(3.0, 45.0, 1.0, np.random.default_rng(8))
    assert not np.array_equal(c.at(7.5), forward[2])


def test_negative_values_rejected() -> None:
    with pytest.raises(ValueError):
        Wind(-1.0, 0.0, 0.0, np.random.default_rng(0))
