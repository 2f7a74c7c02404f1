"""Typed, validated configuration: frozen dataclasses filled from YAML mappings.

Every section of a config file is a frozen dataclass. A field states its bounds in its metadata
(``bounded(default, lo, hi, unit)``, ``choice(default, options)``); the loader checks types, bounds,
choices and unknown keys, and raises one ``ConfigError`` naming the file, the dotted key and what is
allowed. Nothing here reads the clock or the environment.
"""

from __future__ import annotations

import dataclasses
import math
import types
import typing
from pathlib import Path
from typing import Any, TypeVar, Union, get_args, get_origin, get_type_hints

import yaml

T = TypeVar("T")


class ConfigError(ValueError):
    """A configuration value is missing, unknown, of the wrong type or out of range."""

    def __init__(self, source: str, key: str, problem: str) -> None:
        self.source = source
        self.key = key
        self.problem = problem
        super().__init__(f"{source}: {key}: {problem}")


def bounded(default: Any, lo: float | None = None, hi: float | None = None, unit: str = "") -> Any:
    """A numeric field (or tuple of numbers) with inclusive bounds checked on load."""
    meta = {"lo": lo, "hi": hi, "unit": unit}
    if isinstance(default, (list, tuple)):
        return dataclasses.field(default_factory=lambda: tuple(default), metadata=meta)
    return dataclasses.field(default=default, metadata=meta)


def choice(default: str, options: tuple[str, ...]) -> Any:
    """A string field that must be one of ``options``."""
    return dataclasses.field(default=default, metadata={"choices": options})


def section(cls: type[T]) -> Any:
    """A nested section field whose default is the section's defaults."""
    return dataclasses.field(default_factory=cls)


def _describe(hint: Any) -> str:
    origin = get_origin(hint)
    if origin in (tuple, list):
        args = [a for a in get_args(hint) if a is not Ellipsis]
        return f"a list of {_describe(args[0]) if args else 'values'}"
    if origin in (Union, types.UnionType):
        return " or ".join(_describe(a) for a in get_args(hint))
    if hint is type(None):
        return "null"
    if dataclasses.is_dataclass(hint):
        return "a mapping"
    return {float: "a number", int: "an integer", bool: "true or false", str: "a string"}.get(
        hint, str(hint)
    )


def _check_bounds(value: float, meta: typing.Mapping[str, Any], source: str, key: str) -> None:
    lo, hi, unit = meta.get("lo"), meta.get("hi"), meta.get("unit", "")
    if lo is None and hi is None:
        return
    if (lo is not None and value < lo) or (hi is not None and value > hi):
        rng = f"[{'-inf' if lo is None else lo}, {'inf' if hi is None else hi}]"
        raise ConfigError(source, key, f"{value!r} is out of range; allowed {rng} {unit}".rstrip())


def _convert(hint: Any, value: Any, meta: typing.Mapping[str, Any], source: str, key: str) -> Any:
    origin = get_origin(hint)
    if origin in (Union, types.UnionType):
        args = get_args(hint)
        if value is None and type(None) in args:
            return None
        errors = []
        for arg in args:
            if arg is type(None):
                continue
            try:
                return _convert(arg, value, meta, source, key)
            except ConfigError as exc:
                errors.append(exc.problem)
        raise ConfigError(source, key, f"expected {_describe(hint)}, got {value!r}")
    if dataclasses.is_dataclass(hint):
        if not isinstance(value, dict):
            raise ConfigError(source, key, f"expected a mapping, got {type(value).__name__}")
        return from_mapping(typing.cast(type, hint), value, source, prefix=key)
    if origin is dict:
        if not isinstance(value, dict):
            raise ConfigError(source, key, f"expected a mapping, got {value!r}")
        k_hint, v_hint = get_args(hint) or (str, Any)
        return {
            _convert(k_hint, k, {}, source, f"{key}"): _convert(v_hint, v, meta, source, f"{key}.{k}")
            for k, v in value.items()
        }
    if origin in (tuple, list):
        if not isinstance(value, (list, tuple)):
            raise ConfigError(source, key, f"expected {_describe(hint)}, got {value!r}")
        args = get_args(hint)
        if len(args) == 2 and args[1] is Ellipsis:
            items = [
                _convert(args[0], v, meta, source, f"{key}[{i}]") for i, v in enumerate(value)
            ]
        elif args:
            if len(args) != len(value):
                raise ConfigError(source, key, f"expected {len(args)} values, got {len(value)}")
            items = [
                _convert(a, v, meta, source, f"{key}[{i}]")
                for i, (a, v) in enumerate(zip(args, value, strict=True))
            ]
        else:
            items = list(value)
        return tuple(items)
    if hint is bool:
        if not isinstance(value, bool):
            raise ConfigError(source, key, f"expected true or false, got {value!r}")
        return value
    if hint is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(source, key, f"expected an integer, got {value!r}")
        _check_bounds(value, meta, source, key)
        return value
    if hint is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(source, key, f"expected a number, got {value!r}")
        if not math.isfinite(float(value)):
            raise ConfigError(source, key, f"expected a finite number, got {value!r}")
        _check_bounds(float(value), meta, source, key)
        return float(value)
    if hint is str:
        if not isinstance(value, str):
            raise ConfigError(source, key, f"expected a string, got {value!r}")
        options = meta.get("choices")
        if options and value not in options:
            raise ConfigError(source, key, f"{value!r} is not allowed; allowed: {', '.join(options)}")
        return value
    if hint is Any:
        return value
    raise ConfigError(source, key, f"unsupported type {hint!r} in the schema")


def from_mapping(cls: type[T], data: typing.Mapping[str, Any] | None, source: str, prefix: str = "") -> T:
    """Build section ``cls`` from ``data``; missing keys keep their defaults."""
    data = {} if data is None else data
    if not isinstance(data, dict):
        raise ConfigError(source, prefix or "(top level)", "expected a mapping")
    hints = get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(typing.cast(Any, cls))}
    kwargs: dict[str, Any] = {}
    for key, value in data.items():
        dotted = f"{prefix}.{key}" if prefix else str(key)
        if key not in fields:
            raise ConfigError(source, dotted, f"unknown key; allowed: {', '.join(sorted(fields))}")
        kwargs[key] = _convert(hints[key], value, fields[key].metadata, source, dotted)
    try:
        obj = cls(**kwargs)
    except ConfigError:
        raise
    except (TypeError, ValueError) as exc:
        raise ConfigError(source, prefix or "(top level)", str(exc)) from exc
    check = getattr(obj, "validate", None)
    if check is not None:
        problem = check()
        if problem:
            key, _, what = problem.partition(": ")
            raise ConfigError(source, f"{prefix}.{key}" if prefix else key, what)
    return obj


def read_yaml(path: Path | str) -> dict[str, Any]:
    """Read a YAML mapping; a missing, unreadable or malformed file raises ConfigError."""
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as exc:
        raise ConfigError(str(path), "(file)", f"cannot be read: {exc.strerror or exc}") from exc
    except UnicodeDecodeError as exc:
        raise ConfigError(str(path), "(file)", f"is not UTF-8 text: {exc}") from exc
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise ConfigError(str(path), "(file)", f"is not valid YAML: {exc}") from exc
    except (ValueError, TypeError, RecursionError) as exc:  # PyYAML's constructors: a bad date, nesting
        raise ConfigError(str(path), "(file)", f"is not valid YAML: {type(exc).__name__}: {exc}") from exc
    if data is None:
        return {}
    if not isinstance(data, dict):
        raise ConfigError(str(path), "(top level)", "expected a mapping")
    return data


def load(cls: type[T], path: Path | str) -> T:
    """Read ``path`` and build ``cls`` from it."""
    return from_mapping(cls, read_yaml(path), str(path))


def load_layered(
    cls: type[T], default_path: Path | str, path: Path | str | None = None, overrides: dict[str, Any] | None = None
) -> T:
    """``cls`` from the embedded defaults at ``default_path``, with the user's file ``path`` and then
    ``overrides`` deep-merged over them; errors name the user's file when there is one."""
    data = read_yaml(default_path)
    source = str(default_path)
    if path is not None:
        data = merged(data, read_yaml(path))
        source = str(path)
    if overrides:
        data = merged(data, overrides)
    return from_mapping(cls, data, source)


def to_mapping(obj: Any) -> Any:
    """The plain-data form of a config object (tuples as lists), for logs and round trips."""
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return {f.name: to_mapping(getattr(obj, f.name)) for f in dataclasses.fields(obj)}
    if isinstance(obj, (tuple, list)):
        return [to_mapping(v) for v in obj]
    return obj


def merged(base: dict[str, Any], override: typing.Mapping[str, Any]) -> dict[str, Any]:
    """Deep-merge ``override`` into a copy of ``base`` (mappings merge, everything else replaces)."""
    out = dict(base)
    for key, value in override.items():
        if isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = merged(out[key], value)
        else:
            out[key] = value
    return out
