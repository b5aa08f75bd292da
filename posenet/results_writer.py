"""``PoseResultWriter``: ``predict``'s per-frame pose results as JSON files (a Lightning callback).

The files are what ``python -m posenet evaluate`` reads (:func:`posenet.metrics.read_results_json`);
``python -m posenet predict`` adds this writer as the ``results`` group (``--results.output_dir``).
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import lightning as L
from lightning.pytorch.callbacks import BasePredictionWriter

from posenet.metrics import write_frame_json

log = logging.getLogger(__name__)


class PoseResultWriter(BasePredictionWriter):
    """Writes ``predict``'s per-frame results as JSON for ``python -m posenet evaluate``.

    ``<output_dir>/pred/<frame>.json`` (predicted segmentation) and, when the module
    evaluates GTseg, ``<output_dir>/gtseg/<frame>.json``; ``<frame>`` is the frame id with
    ``/`` replaced by ``__``. Nothing is written when ``output_dir`` is None.
    """

    def __init__(self, output_dir: str | None = None) -> None:
        super().__init__(write_interval="batch")
        self.output_dir = None if output_dir is None else Path(output_dir)
        self.written = 0

    def write_on_batch_end(self, trainer: L.Trainer, pl_module: L.LightningModule, prediction: Any,
                           batch_indices: Sequence[int] | None, batch: Any, batch_idx: int,
                           dataloader_idx: int) -> None:
        if self.output_dir is None:
            return
        for variant in ("pred", "gtseg"):
            for k, frame in enumerate(prediction.get(variant) or []):
                name = str(frame.image_id) if frame.image_id is not None else f"batch{batch_idx:06d}_{k:02d}"
                write_frame_json(self.output_dir / variant / f"{name.replace('/', '__')}.json", frame)
                self.written += variant == "pred"

    def on_predict_end(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        if self.output_dir is not None and trainer.is_global_zero:
            log.info("wrote %d frame results under %s (pred/, gtseg/)", self.written, self.output_dir)
