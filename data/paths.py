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


def object_db_root(root: str | os.PathLike[str] | None = None, *, db_id: str | None = None, seed: int = 0,
                   counts_scale: float = 1.0, shapenet: bool = False) -> Path:
    """Folder of an object database; nothing is opened or built. The first that applies:

    * ``root``, an explicit folder (a dataset config's ``objects.root``, ``--db``): as given;
    * ``db_id``, a database's id, which is its folder's name (a scene's ``object_db`` names
      its database so): ``<cache>/objects/<db_id>``;
    * else the default database of ``seed``: ``<cache>/objects/procedural-seed<seed>`` built
      with ``counts_scale`` times the thesis's model counts (a scaled database gets its own
      folder, ``...-x<counts_scale>``, so building the demo's never replaces the full one),
      or with ``shapenet`` the ShapeNet import ``<cache>/objects/shapenet-seed<seed>``.
    """
    if root:
        return Path(root)
    if db_id:
        return cache_dir() / "objects" / db_id
    if shapenet:
        return cache_dir() / "objects" / f"shapenet-seed{seed}"
    suffix = "" if counts_scale == 1.0 else f"-x{counts_scale:g}"
    return cache_dir() / "objects" / f"procedural-seed{seed}{suffix}"
