"""Fuzzing the MAVLink input paths: the companion's codec and link, the emulator's endpoint.

Random bytes and real packets with bytes replaced, cut or followed by junk: nothing raises, the bad
bytes are counted and dropped, and the valid packets around them still decode.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from companion.config.companion import load_companion_config
from px4_bridge.link import AutopilotLink
from tests.fuzz.fuzzing import fuzz, seeds
from tests.fuzz.traffic import mutate, traffic

flips = st.lists(st.tuples(st.integers(0, 400), st.integers(0, 255)), max_size=6)
cuts = st.none() | st.integers(0, 300)
junk = st.binary(max_size=64)


@st.composite
def datagrams(draw: st.DrawFn, which: int) -> bytes:
    """One datagram: random bytes, or a few real packets (mutated or not) back to back."""
    if draw(st.booleans()):
        return draw(st.binary(max_size=600))
    pool = traffic()[which]
    parts = []
    for _ in range(draw(st.integers(1, 4))):
        pkt = draw(st.sampled_from(pool))
        parts.append(mutate(pkt, draw(flips), draw(cuts), draw(junk)) if draw(st.booleans()) else pkt)
    return b"".join(parts)


BRIDGE = load_companion_config().bridge


def new_link() -> AutopilotLink:
    return AutopilotLink(BRIDGE, datagrams=True)


@fuzz(200)
@given(data=st.lists(datagrams(0), min_size=1, max_size=5), t0=st.floats(0.0, 1e6))
def test_companion_link_takes_any_bytes(data: list[bytes], t0: float) -> None:
    link = new_link()
    for i, d in enumerate(data):
        before = sum(link.codec.stats.values())
        msgs = link.receive(d, t0 + 0.01 * i)
        link.tick(t0 + 0.01 * i, True)
        # every message is typed and timed; every non-empty datagram leaves a count (packets or garbage)
        assert all(isinstance(m.t_s, float) for m in msgs)
        assert sum(link.codec.stats.values()) > before or not d
    assert all(isinstance(p, bytes) for p in link.drain())


def test_valid_traffic_still_decodes_after_junk() -> None:
    down, _ = traffic()
    link = new_link()
    link.receive(b"\xfd\xff\x00garbage" + bytes(range(256)), 0.01)
    heard = []
    for i, pkt in enumerate(down[:200]):
        heard += link.receive(pkt, 0.02 + 0.001 * i)
    assert len(heard) >= 150  # the real packets after the junk are decoded
    assert link.autopilot_connected(0.3)


@pytest.mark.parametrize("path", seeds(".mavlink"), ids=lambda p: p.name)
def test_seed_datagrams(path) -> None:  # type: ignore[no-untyped-def]
    from sitl.config import load_sitl_config
    from sitl.emulator import Px4Emulator
    from sitl.scenario import load_scenario

    data = path.read_bytes()
    new_link().receive(data, 1.0)
    em = Px4Emulator(load_sitl_config(), load_scenario("paper_fig9"), np.random.default_rng(0))
    em.receive(data, 0.0, "api")
    em.step(1.0 / 400.0)


@pytest.fixture(scope="module")
def emulator():  # type: ignore[no-untyped-def]
    from sitl.config import load_sitl_config
    from sitl.emulator import Px4Emulator
    from sitl.scenario import load_scenario

    return Px4Emulator(load_sitl_config(), load_scenario("paper_fig9"), np.random.default_rng(0))


@fuzz(100)
@given(data=st.lists(datagrams(1), min_size=1, max_size=4), link=st.sampled_from(["api", "gcs"]))
def test_emulator_endpoint_takes_any_bytes(emulator, data: list[bytes], link: str) -> None:  # type: ignore[no-untyped-def]
    # one emulator across examples: the endpoint and the commander keep whatever state the bytes left
    for d in data:
        emulator.receive(d, emulator.t_s, link)
        emulator.step(1.0 / 400.0)
    emulator.drain("api")
    emulator.drain("gcs")
    assert np.all(np.isfinite(emulator.truth.p_m))
