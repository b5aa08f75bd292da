"""Where generated artefacts live by default.

Everything the project generates (object databases, datasets, checkpoints, robot asset
caches) goes under one cache folder, ``$TABLETOP_TWIN_CACHE`` or ``./cache``, which
``.gitignore`` covers. Every CLI also takes an explicit path.
"""

from __future__ import annotations

import os
from pathlib import Path


def cache_dir() -> Path:
    """The project's cache folder (created on demand)."""
    root = Path(os.environ.get("TABLETOP_TWIN_CACHE", "cache")).expanduser()
    root.mkdir(parents=True, exist_ok=True)
    return root


def default_object_db(seed: int = 0, counts_scale: float = 1.0) -> Path:
    """Folder of the procedural object database built from ``seed`` with ``counts_scale``
    times the thesis's model counts (a scaled database gets its own folder, so building
    the demo's never replaces the full one)."""
    suffix = "" if counts_scale == 1.0 else f"-x{counts_scale:g}"
    return cache_dir() / "objects" / f"procedural-seed{seed}{suffix}"
