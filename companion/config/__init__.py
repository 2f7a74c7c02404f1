"""Configuration: the schema (``companion.config.schema``) and the companion's file.

The names below are imported lazily so that a part's own ``config.py`` can import the schema
without importing every other part.
"""

from __future__ import annotations

from typing import Any

from companion.config.schema import ConfigError

__all__ = ["CompanionConfig", "ConfigError", "default_config_path", "load_companion_config"]


def __getattr__(name: str) -> Any:
    if name in ("CompanionConfig", "default_config_path", "load_companion_config"):
        from companion.config import companion

        return getattr(companion, name)
    raise AttributeError(name)
