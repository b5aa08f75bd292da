"""Models shipped with the repository, by name.

``models/<name>.pt`` beside the packages holds exported bundles (``python -m posenet
export``) with a model card ``models/<name>.md``; :meth:`posenet.Predictor.from_checkpoint`
accepts the bare name as well as a path::

    Predictor.from_checkpoint("ffb6d_8obb_tabletop")    # models/ffb6d_8obb_tabletop.pt
"""

from __future__ import annotations

import os
from pathlib import Path

MODELS_DIR = Path(__file__).resolve().parents[1] / "models"
DEFAULT_MODEL = "ffb6d_8obb_tabletop"
"""The shipped pose network that reconstruction and the demo use by default."""


def shipped_models() -> list[str]:
    """Names of the bundles under ``models/`` (sorted)."""
    return sorted(p.stem for p in MODELS_DIR.glob("*.pt")) if MODELS_DIR.is_dir() else []


def resolve_model(name_or_path: str | os.PathLike[str]) -> Path:
    """The file a checkpoint argument names: an existing path as it is, else a shipped
    model's name (``models/<name>.pt``). ``FileNotFoundError`` lists the shipped names."""
    path = Path(name_or_path)
    if path.exists():
        return path
    text = str(name_or_path)
    if os.sep not in text and "/" not in text:
        shipped = MODELS_DIR / (text if text.endswith(".pt") else f"{text}.pt")
        if shipped.is_file():
            return shipped
    names = ", ".join(shipped_models()) or "none"
    raise FileNotFoundError(f"{text}: no such checkpoint file, nor a shipped model name (shipped: {names})")
