"""``last.ckpt`` that really is the last state of training.

Lightning's ``ModelCheckpoint(save_last=True)`` beside a monitored metric refreshes
``last.ckpt`` only when it also saves a top-k checkpoint, i.e. when the score improves: a
run whose score peaked early leaves ``last.ckpt`` at that early step. :class:`LastCheckpoint`
is a second, unmonitored callback that owns ``last.ckpt``: it writes it every
``every_n_train_steps`` optimiser steps (so a killed run loses at most that many), at the
end of every training epoch and when training stops (``max_time``, ``max_steps``,
``max_epochs`` or an interrupt that reaches ``on_train_end``).
"""

from __future__ import annotations

from typing import Any

from lightning.pytorch.callbacks import ModelCheckpoint


class LastCheckpoint(ModelCheckpoint):
    """Keeps ``<dirpath>/last.ckpt`` at the newest training state (see the module docstring).

    Args:
        dirpath: the folder (the monitored checkpoint's, so ``fit --ckpt_path last`` finds it).
        every_n_train_steps: optimiser steps between saves during an epoch (0: epoch ends only).
    """

    def __init__(self, dirpath: str | None = None, every_n_train_steps: int = 200) -> None:
        if every_n_train_steps < 0:
            raise ValueError(f"LastCheckpoint: every_n_train_steps must be >= 0, got {every_n_train_steps}")
        super().__init__(dirpath=dirpath, monitor=None, save_top_k=0, save_last=True,
                         every_n_train_steps=every_n_train_steps or None, enable_version_counter=False)

    @property
    def state_key(self) -> str:
        return "LastCheckpoint"

    def _save_last_now(self, trainer: Any) -> None:
        if not self._should_skip_saving_checkpoint(trainer):
            self._save_last_checkpoint(trainer, self._monitor_candidates(trainer))

    def on_train_epoch_end(self, trainer: Any, pl_module: Any) -> None:
        self._save_last_now(trainer)

    def on_validation_end(self, trainer: Any, pl_module: Any) -> None:
        # Validation inside an epoch must not write a stale last.ckpt; epoch ends do it.
        return

    def on_train_end(self, trainer: Any, pl_module: Any) -> None:
        self._save_last_now(trainer)
