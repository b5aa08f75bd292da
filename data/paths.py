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


def default_object_db(seed: int = 0) -> Path:
    """Folder of the procedural object database built from ``seed``."""
    return cache_dir() / "objects" / f"procedural-seed{seed}"
