"""Fuzzing the config and scenario loaders: any YAML text, any mapping -> a value or ConfigError.

The text cases write a file and load it (the path of `deckland --config FILE` and `--scenario FILE`);
the mapping cases merge random trees over the defaults (keys from the real schema, so the fuzz
reaches the type and bound checks, and random keys). Nothing but ConfigError may come out, and the
error names the file and a key.
"""

from __future__ import annotations

import tempfile
from pathlib import Path
from typing import Any

import pytest
from hypothesis import given
from hypothesis import strategies as st

from companion.config.companion import load_companion_config
from companion.config.schema import ConfigError, to_mapping
from sitl.faults import FAULT_KINDS
from sitl.scenario import Scenario, load_scenario
from tests.fuzz.fuzzing import fuzz, seeds

DEFAULT_SCENARIO = to_mapping(Scenario())
SCENARIO_KEYS = sorted(k for k in DEFAULT_SCENARIO if k != "source")
COMPANION_KEYS = sorted(to_mapping(load_companion_config()))

scalars = (
    st.none() | st.booleans() | st.integers(-10**12, 10**12) | st.floats(allow_nan=True, allow_infinity=True)
    | st.text(max_size=12)
)
trees = st.recursive(
    scalars,
    lambda children: st.lists(children, max_size=4)
    | st.dictionaries(st.text(max_size=8) | st.sampled_from(["t_s", "seed", "path", "x", "speed_m_s"]), children,
                      max_size=4),
    max_leaves=12,
)
yaml_chars = st.sampled_from(list(":-[]{},#&*!|>'\"%@` \n\t?") + list("abcxyz019.e_") + ["\u00e9", "\x00"])
yaml_text = st.text(yaml_chars, max_size=200) | st.text(max_size=200)


def mapping_for(keys: list[str], defaults: dict[str, Any]) -> st.SearchStrategy[dict[str, Any]]:
    """A mapping of real section names to random trees, real leaf names, or the defaults."""
    def section(name: str) -> st.SearchStrategy[Any]:
        value = defaults.get(name)
        if isinstance(value, dict) and value:
            return st.dictionaries(st.sampled_from(sorted(value)), trees, max_size=3) | trees
        return trees
    return st.dictionaries(st.sampled_from(keys), st.deferred(lambda: trees), max_size=3).flatmap(
        lambda d: st.fixed_dictionaries({k: section(k) for k in d})
    )


def load_text(loader: Any, text: str) -> None:
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "fuzz.yaml"
        path.write_text(text, encoding="utf-8", errors="surrogatepass")
        try:
            loader(path)
        except ConfigError as exc:
            assert str(path) in str(exc) and exc.key


@fuzz(60)
@given(text=yaml_text)
def test_companion_config_file(text: str) -> None:
    load_text(load_companion_config, text)


@fuzz(60)
@given(text=yaml_text)
def test_scenario_file(text: str) -> None:
    load_text(load_scenario, text)


@fuzz(30)
@given(tree=mapping_for(COMPANION_KEYS, to_mapping(load_companion_config())))
def test_companion_config_mappings(tree: dict[str, Any]) -> None:
    try:
        load_companion_config(overrides=tree)
    except ConfigError as exc:
        assert exc.key


@fuzz(50)
@given(tree=mapping_for(SCENARIO_KEYS, DEFAULT_SCENARIO))
def test_scenario_mappings(tree: dict[str, Any]) -> None:
    try:
        load_scenario("paper_fig9", overrides=tree)
    except ConfigError as exc:
        assert exc.key


@fuzz(50)
@given(faults=st.dictionaries(st.sampled_from(sorted(FAULT_KINDS)) | st.text(max_size=6),
                              st.dictionaries(st.sampled_from(["t_s", "duration_s", "probability", "offset_m",
                                                               "gain", "motor", "scale", "direction"]),
                                              trees, max_size=3) | trees, max_size=3))
def test_scenario_faults(faults: dict[str, Any]) -> None:
    try:
        load_scenario("paper_fig9", overrides={"faults": faults})
    except ConfigError as exc:
        assert exc.key.startswith("faults")


@pytest.mark.parametrize("path", seeds(".yaml"), ids=lambda p: p.name)
def test_seed_files(path: Path) -> None:
    for loader in (load_companion_config, load_scenario):
        with pytest.raises(ConfigError) as err:
            loader(path)
        assert str(path) in str(err.value)
