"""The ground textures' disk cache (sitl/ground_cache.py): a hit gives the texture and the
generator state a fresh make gives; bad entries are made again; the folder stays bounded."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from sitl import camera, ground_cache
from sitl.mission_sim import build_renderer
from sitl.scenario import load_scenario


def test_roundtrip_pruning_and_bad_entries(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("DECKLAND_CACHE_DIR", str(tmp_path))
    src = tmp_path / "maker.py"
    src.write_text("one")
    name = ground_cache.entry_name(("k", 1), src)
    assert ground_cache.load(name) is None
    ground_cache.store(name, ([np.arange(4, dtype=np.uint8)], (), {"s": 1}))
    levels, decoys, state = ground_cache.load(name)
    assert levels[0].tolist() == [0, 1, 2, 3] and decoys == () and state == {"s": 1}
    src.write_text("two")  # other code, another name: never a stale texture
    assert ground_cache.entry_name(("k", 1), src) != name
    (tmp_path / name).write_bytes(b"\x80\x05cut short")
    assert ground_cache.load(name) is None
    for i in range(ground_cache.MAX_ENTRIES + 3):
        ground_cache.store(f"ground-{i:04d}.pkl", i)
    assert len(list(tmp_path.glob("ground-*.pkl"))) == ground_cache.MAX_ENTRIES
    monkeypatch.setenv("DECKLAND_CACHE_DIR", "off")
    assert ground_cache.cache_dir() is None and ground_cache.load("ground-0010.pkl") is None


def test_a_cached_ground_is_the_one_made_fresh(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from companion.config.companion import load_companion_config
    from sitl.config import load_sitl_config

    scenario = load_scenario("paper_fig9")
    cfg, sitl_cfg = load_companion_config(), load_sitl_config()

    def renderer_after_draw() -> tuple[list[np.ndarray], float]:
        camera._GROUND_CACHE.clear()  # not from this process's memory
        rng = np.random.default_rng(5)
        r = build_renderer(sitl_cfg, cfg, scenario, rng)
        return r._ground_levels, float(rng.random())

    monkeypatch.setenv("DECKLAND_CACHE_DIR", "off")
    fresh, next_draw = renderer_after_draw()
    monkeypatch.setenv("DECKLAND_CACHE_DIR", str(tmp_path))
    renderer_after_draw()  # makes and stores
    assert len(list(tmp_path.glob("ground-*.pkl"))) == 1
    cached, cached_next = renderer_after_draw()  # loads
    assert cached_next == next_draw
    assert len(cached) == len(fresh) and all(np.array_equal(a, b) for a, b in zip(cached, fresh, strict=True))
    assert not cached[0].flags.writeable
