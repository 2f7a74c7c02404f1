"""The rendered camera's ground textures kept on disk between processes.

A ground texture (sitl/camera.py: ~20 M texels of value noise and painted decoys, ~26 MB with its
pyramid) takes about a second to make, which a `deckland sim` of a 24 s landing would otherwise
pay every time it starts. It is a function of its key (the area's shape and origin, the decoy
count and the random generator's state) and of the code that makes it, so an entry is named by a
hash of the key and of the maker's source file and numpy's and OpenCV's versions: a change of any
of them makes another name, never a stale texture. An entry holds the pyramid, the decoys and the
generator's state after making them (pickled, written to a temporary file and renamed into place,
so a reader never sees half of one); one that does not load (cut short, from another version) is
ignored and made again. At most ``MAX_ENTRIES`` are kept, the least recently used go first.

Where: ``$DECKLAND_CACHE_DIR``, else ``$XDG_CACHE_HOME/deckland``, else ``~/.cache/deckland``;
``DECKLAND_CACHE_DIR=off`` turns it off. Daemonic processes (a campaign's pool workers, whose every
run has a seed of its own) read it but do not write to it.
"""

from __future__ import annotations

import hashlib
import logging
import multiprocessing
import os
import pickle
import tempfile
from pathlib import Path
from typing import Any

import cv2
import numpy as np

log = logging.getLogger(__name__)

MAX_ENTRIES = 6  # ~160 MB at the default area


def cache_dir() -> Path | None:
    """The cache's folder, None when turned off."""
    env = os.environ.get("DECKLAND_CACHE_DIR")
    if env is not None:
        return None if env.strip().lower() in ("", "off", "0", "none") else Path(env)
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "deckland"


def entry_name(key: Any, maker_source: Path) -> str:
    """The file name for ``key`` made by the code in ``maker_source``."""
    h = hashlib.sha256()
    h.update(repr(key).encode())
    h.update(maker_source.read_bytes())
    h.update(f"numpy {np.__version__} opencv {cv2.__version__}".encode())
    return f"ground-{h.hexdigest()[:24]}.pkl"


def load(name: str) -> Any | None:
    """The entry stored under ``name``, or None (absent, turned off, or unreadable)."""
    folder = cache_dir()
    if folder is None:
        return None
    path = folder / name
    try:
        with path.open("rb") as f:
            entry = pickle.load(f)
        os.utime(path)  # recently used
    except FileNotFoundError:
        return None
    except Exception as exc:  # cut short, or written by another version: made again
        log.warning("ground cache entry %s unreadable (%r): making it again", path, exc)
        return None
    return entry


def store(name: str, entry: Any) -> None:
    """Keep ``entry`` under ``name`` (not from daemonic processes; failures only logged: the
    cache is a convenience, a full disk must not stop a run)."""
    folder = cache_dir()
    if folder is None or multiprocessing.current_process().daemon:
        return
    try:
        folder.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=folder, prefix=".ground-", suffix=".tmp")
        try:
            with os.fdopen(fd, "wb") as f:
                pickle.dump(entry, f, protocol=pickle.HIGHEST_PROTOCOL)
            os.replace(tmp, folder / name)
        except BaseException:
            Path(tmp).unlink(missing_ok=True)
            raise
        entries = sorted(folder.glob("ground-*.pkl"), key=lambda p: p.stat().st_mtime, reverse=True)
        for old in entries[MAX_ENTRIES:]:
            old.unlink(missing_ok=True)
    except OSError as exc:
        log.warning("ground cache not written to %s: %r", folder, exc)
