"""``python -m posenet fit|validate|test|predict --config configs/posenet/<name>.yaml``.

A :class:`~lightning.pytorch.cli.LightningCLI` over :class:`~posenet.module.PoseModule` and
:class:`~data.datamodule.PoseDataModule`. Besides ``trainer``, ``model`` and ``data`` the
configs have three callback groups, each always present:

* ``checkpoint`` (:class:`~lightning.pytorch.callbacks.ModelCheckpoint`): by default the best
  ``val/exact/10deg5cm`` (overwritten by a new run, no ``-v1`` copies);
* ``last_checkpoint`` (:class:`~posenet.checkpoints.LastCheckpoint`): ``last.ckpt`` in the same
  folder, the newest training state (every ``every_n_train_steps`` steps, each epoch end and
  the stop); give ``checkpoint.dirpath`` so that ``fit --ckpt_path last`` finds it;
* ``lr_monitor`` (:class:`~lightning.pytorch.callbacks.LearningRateMonitor`, per step, as ``train/lr``);
* ``results`` (:class:`~posenet.results_writer.PoseResultWriter`): ``predict`` writes one JSON per
  frame into ``results.output_dir``/{pred,gtseg}/ for ``python -m posenet evaluate``.

``data.image_size`` and ``data.n_points`` are linked from ``model.network`` (one source of
truth for what the network expects). Examples::

    python -m posenet fit --config configs/posenet/tiny.yaml
    python -m posenet fit --config configs/posenet/tiny.yaml --ckpt_path last        # resume
    python -m posenet predict --config configs/posenet/tiny.yaml \\
        --ckpt_path outputs/posenet/tiny/checkpoints/last.ckpt --results.output_dir outputs/posenet/tiny/test
    python -m posenet evaluate outputs/posenet/tiny/test/pred --iou exact,nocs --out outputs/posenet/tiny/eval
    python -m posenet fit --config configs/posenet/tiny.yaml --print_config           # everything resolved
"""

from __future__ import annotations

from typing import Any

from lightning.pytorch.callbacks import LearningRateMonitor, ModelCheckpoint
from lightning.pytorch.cli import LightningArgumentParser, LightningCLI

from data.datamodule import PoseDataModule
from posenet.checkpoints import LastCheckpoint
from posenet.module import PoseModule
from posenet.results_writer import PoseResultWriter

DEFAULT_MONITOR = "val/exact/10deg5cm"


class LoggedLearningRate(LearningRateMonitor):
    """``LearningRateMonitor`` that does nothing without a logger (``--trainer.logger false``)
    instead of refusing to train."""

    def on_train_start(self, trainer: Any, *args: Any, **kwargs: Any) -> None:
        if trainer.loggers:
            super().on_train_start(trainer, *args, **kwargs)

    def on_train_batch_start(self, trainer: Any, *args: Any, **kwargs: Any) -> None:
        if trainer.loggers:
            super().on_train_batch_start(trainer, *args, **kwargs)

    def on_train_epoch_start(self, trainer: Any, *args: Any, **kwargs: Any) -> None:
        if trainer.loggers:
            super().on_train_epoch_start(trainer, *args, **kwargs)


def image_size_of(width: int, height: int) -> tuple[int, int]:
    """``data.image_size`` (width, height) from the network config's fields."""
    return (int(width), int(height))


class PoseCLI(LightningCLI):
    """LightningCLI with the project's callbacks and argument links (see the module docstring)."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        kwargs.setdefault("save_config_kwargs", {"overwrite": True})
        kwargs.setdefault("auto_configure_optimizers", False)  # PoseModule owns its optimiser and schedule
        super().__init__(PoseModule, PoseDataModule, *args, **kwargs)

    def add_arguments_to_parser(self, parser: LightningArgumentParser) -> None:
        parser.add_lightning_class_args(ModelCheckpoint, "checkpoint")
        parser.set_defaults({
            "checkpoint.monitor": DEFAULT_MONITOR,
            "checkpoint.mode": "max",
            # last.ckpt belongs to last_checkpoint: Lightning's save_last beside a monitor
            # only refreshes it when the score improves.
            "checkpoint.save_last": False,
            "checkpoint.filename": "epoch{epoch:03d}-step{step:07d}",
            "checkpoint.auto_insert_metric_name": False,
            # A new run overwrites last.ckpt instead of writing last-v1.ckpt next to a stale one.
            "checkpoint.enable_version_counter": False,
        })
        parser.add_lightning_class_args(LastCheckpoint, "last_checkpoint")
        parser.link_arguments("checkpoint.dirpath", "last_checkpoint.dirpath")
        parser.add_lightning_class_args(LoggedLearningRate, "lr_monitor")
        parser.set_defaults({"lr_monitor.logging_interval": "step"})
        parser.add_lightning_class_args(PoseResultWriter, "results")
        parser.link_arguments(("model.network.image_width", "model.network.image_height"), "data.image_size",
                              compute_fn=image_size_of)
        parser.link_arguments("model.network.n_points", "data.n_points")


def main(argv: list[str] | None = None) -> int:
    """Run a LightningCLI subcommand (``argv`` starts with fit/validate/test/predict)."""
    PoseCLI(args=argv)
    return 0
