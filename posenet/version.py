"""Version numbers: the package's, and the exported-bundle format's.

``__version__`` is the installed ``tabletop-twin`` distribution's version (the one in
``pyproject.toml``). :data:`BUNDLE_FORMAT_VERSION` versions the exported inference bundle
(:mod:`posenet.export`) separately: its major number changes when a bundle written by one
release can no longer be read by another (renamed keys, a different network layout), its
minor number when keys are only added.
"""

from __future__ import annotations

from importlib import metadata

try:
    __version__ = metadata.version("tabletop-twin")
except metadata.PackageNotFoundError:  # pragma: no cover - running from a source tree that is not installed
    __version__ = "0.0.0+unknown"

BUNDLE_FORMAT = "tabletop-twin/ffb6d-8obb-bundle"
BUNDLE_FORMAT_VERSION = "1.5"  # 1.1: voting.tabletop (posenet.tabletop), optional; 1.2: its body-fit fields;
#                               1.3: its body_min_height_m; 1.4: its min_reach_ratio and free_space_* fields;
#                               1.5: its ring_* fields and free_space_table_tolerance_m


def major(version: str) -> int:
    """Major number of a ``"X.Y[...]"`` version string; ``ValueError`` naming it otherwise."""
    head = str(version).split(".", 1)[0]
    if not head.isdigit():
        raise ValueError(f"not a version number: {version!r}")
    return int(head)
