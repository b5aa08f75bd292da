"""FFB6D-8OBB category-level 9-DoF pose network: model, training (LightningCLI), metrics,
export, and the inference API the README shows::

    import posenet
    detections = posenet.Predictor.from_checkpoint("model.pt").predict(rgb, depth, K)

or ``from posenet import Predictor, Detection, FFB6DConfig``. The names are resolved on first
use (module ``__getattr__``), so ``import posenet`` itself does not load torch; the metrics
live in :mod:`posenet.metrics`, the command line in ``python -m posenet``.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

_EXPORTS: dict[str, str] = {
    "Predictor": "posenet.predictor",
    "Detection": "posenet.detection",
    "FFB6D": "posenet.network",
    "FFB6DConfig": "posenet.network",
    "__version__": "posenet.version",
}
"""Public name -> the module that defines it."""

__all__ = ["Detection", "FFB6D", "FFB6DConfig", "Predictor", "__version__"]

if TYPE_CHECKING:  # static checkers and IDEs see the real objects
    from posenet.detection import Detection
    from posenet.network import FFB6D, FFB6DConfig
    from posenet.predictor import Predictor
    from posenet.version import __version__


def __getattr__(name: str) -> Any:
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value  # later look-ups skip this function
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
