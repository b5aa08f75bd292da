"""``PoseModule``: FFB6D-8OBB as a LightningModule (train, validate, test, predict).

The network (:class:`~posenet.network.FFB6D`), its loss (:class:`~posenet.losses.PoseLoss`)
and the voting (:func:`~posenet.voting.vote_poses`) are built from typed constructor
arguments, so a LightningCLI YAML (``configs/posenet/*.yaml``) describes a whole run.

One shared step
---------------
:meth:`PoseModule.shared_step` runs the network and the loss for every stage and logs the
loss terms; on validation and test it also votes poses twice -- from the predicted
segmentation and from the ground-truth segmentation and instances (the thesis's "GTseg"
rows, Table 3.2) -- and feeds two :class:`~posenet.metrics.PoseMAP` metrics, each with the
exact and the NOCS-compatible 3D IoU. ``predict`` returns the same per-frame results
(:class:`~posenet.metrics.FrameResult`), which :class:`~posenet.results_writer.PoseResultWriter`
writes as JSON for ``python -m posenet evaluate``.

Logged names
------------
``<stage>`` is ``train``, ``val`` or ``test``:

* ``<stage>/loss`` (weighted total) and ``<stage>/loss_seg``, ``<stage>/loss_kp``,
  ``<stage>/loss_ctr`` (unweighted terms); ``<stage>/seg_acc`` (per-point accuracy);
* ``<stage>/<iou>/<metric>``: pose mAP (AP in [0, 1], mean over ``eval_class_ids``) with
  the predicted segmentation, ``<iou>`` in ``exact`` | ``nocs`` (``aabb`` if asked for),
  ``<metric>`` in ``iou25 iou50 iou75 5deg2cm 5deg5cm 10deg2cm 10deg5cm 10deg10cm``;
* ``<stage>/gtseg/<iou>/<metric>``: the same with ground-truth segmentation;
* ``train/lr`` (through ``LearningRateMonitor``);
* images ``val/boxes/<i>``: GT (green) and predicted (red) boxes projected into the first
  validation batch's images (:func:`~posenet.overlay.draw_box_overlay`), once per epoch
  (TensorBoard loggers only).

e.g. ``val/exact/iou50``, ``val/gtseg/nocs/10deg5cm``. Checkpoints monitor
``val/exact/10deg5cm`` by default (``posenet.cli``).
"""

from __future__ import annotations

import logging
import math
from collections.abc import Mapping, Sequence
from dataclasses import asdict
from typing import Any, Literal

import lightning as L
import numpy as np
import torch
from lightning.pytorch.loggers import TensorBoardLogger
from torch import nn

from data.conventions import CLASS_NAMES
from data.sampling import InputConfig
from posenet.losses import PoseLoss, inverse_frequency_weights
from posenet.metrics import FrameResult
from posenet.metrics.pose_map import PoseMAP
from posenet.network import FFB6D, FFB6DConfig
from posenet.overlay import draw_box_overlay
from posenet.pixels import detection_pixels
from posenet.tabletop import refine_on_pixels
from posenet.voting import VotedInstance, VotingConfig, vote_poses

log = logging.getLogger(__name__)

Stage = Literal["train", "val", "test"]
FFB6D_CYCLES = 3
"""FFB6D's CyclicLR completes three triangular cycles over the run (step size = steps / 6)."""


def class_names(num_classes: int) -> list[str]:
    """Names indexed by class id (NOCS's ``synset_names``; ``class_<i>`` beyond them)."""
    return [CLASS_NAMES[i] if i < len(CLASS_NAMES) else f"class_{i}" for i in range(num_classes)]


class PoseModule(L.LightningModule):
    """FFB6D-8OBB training and evaluation.

    Args:
        network: network sizes (:meth:`FFB6DConfig.full` is FFB6D's, ``.tiny()`` a CPU model).
        seg_weight, kp_weight, ctr_weight: loss weights (FFB6D: 2, 1, 1).
        focal_gamma: focal loss focusing parameter (2).
        class_weights: per-class focal weights (one per class, background first), the
            string ``"inverse_frequency"`` (computed at the start of fitting from the label
            pixels of up to ``class_weight_frames`` training frames spread over the set:
            points are drawn uniformly from valid pixels, so pixel and point frequencies
            agree), or None.
        class_weight_power: exponent of the inverse frequency (1 plain, 0.5 square root).
        voting: clustering and box-fit parameters of the validation/test/predict voting.
        eval_class_ids: classes the mAP averages over (tabletop: 1 2 4 6; NOCS: 1..6);
            None = those present in the ground truth.
        eval_iou_modes: 3D IoU definitions of the mAP (``exact``, ``nocs``, ``aabb``).
        eval_gtseg: also evaluate with ground-truth segmentation (``<stage>/gtseg/...``).
        lr: Adam learning rate; the CyclicLR maximum (FFB6D: 1e-3).
        base_lr: CyclicLR minimum (FFB6D: 1e-5).
        lr_schedule: ``cyclic`` (triangular, per optimiser step, as FFB6D) or ``constant``.
        cycle_step_size: optimiser steps from the minimum to the maximum; None = a sixth of
            the run's steps (FFB6D's three cycles; needs ``max_steps`` or ``max_epochs``).
        weight_decay: Adam weight decay (FFB6D: 0).
        overlay_images: how many images of the first validation batch get box overlays.
    """

    def __init__(
        self,
        network: FFB6DConfig = FFB6DConfig(),
        seg_weight: float = 2.0,
        kp_weight: float = 1.0,
        ctr_weight: float = 1.0,
        focal_gamma: float = 2.0,
        class_weights: list[float] | Literal["inverse_frequency"] | None = None,
        class_weight_frames: int = 200,
        class_weight_power: float = 1.0,
        voting: VotingConfig = VotingConfig(),
        eval_class_ids: list[int] | None = [1, 2, 4, 6],  # noqa: B006 - never mutated; shown by --print_config
        eval_iou_modes: list[str] = ["exact", "nocs"],  # noqa: B006
        eval_gtseg: bool = True,
        lr: float = 1e-3,
        base_lr: float = 1e-5,
        lr_schedule: Literal["cyclic", "constant"] = "cyclic",
        cycle_step_size: int | None = None,
        weight_decay: float = 0.0,
        overlay_images: int = 4,
    ) -> None:
        super().__init__()
        net_cfg = network if isinstance(network, FFB6DConfig) else FFB6DConfig.from_dict(network)
        vote_cfg = voting if isinstance(voting, VotingConfig) else VotingConfig(**dict(voting))
        if lr_schedule not in ("cyclic", "constant"):
            raise ValueError(f"PoseModule: lr_schedule must be 'cyclic' or 'constant', got {lr_schedule!r}")
        if not (lr > 0 and base_lr > 0):
            raise ValueError(f"PoseModule: lr and base_lr must be > 0, got {lr}, {base_lr}")
        if lr_schedule == "cyclic" and base_lr > lr:
            raise ValueError(f"PoseModule: base_lr {base_lr} exceeds the cyclic maximum lr {lr}")
        if cycle_step_size is not None and cycle_step_size < 1:
            raise ValueError(f"PoseModule: cycle_step_size must be >= 1 or None, got {cycle_step_size}")
        if class_weight_frames < 1:
            raise ValueError(f"PoseModule: class_weight_frames must be >= 1, got {class_weight_frames}")
        if isinstance(class_weights, str) and class_weights != "inverse_frequency":
            raise ValueError(f"PoseModule: class_weights must be a list, 'inverse_frequency' or None, got {class_weights!r}")
        if isinstance(class_weights, Sequence) and not isinstance(class_weights, str) and len(class_weights) != net_cfg.num_classes:
            raise ValueError(
                f"PoseModule: class_weights has {len(class_weights)} entries, the network {net_cfg.num_classes} classes"
            )
        # Plain types only: a checkpoint must load with torch.load(weights_only=True).
        self.save_hyperparameters(
            {
                "network": net_cfg.to_dict(),
                "seg_weight": seg_weight,
                "kp_weight": kp_weight,
                "ctr_weight": ctr_weight,
                "focal_gamma": focal_gamma,
                "class_weights": list(class_weights) if isinstance(class_weights, Sequence) and not isinstance(class_weights, str) else class_weights,
                "class_weight_frames": class_weight_frames,
                "class_weight_power": class_weight_power,
                "voting": asdict(vote_cfg),
                "eval_class_ids": None if eval_class_ids is None else [int(c) for c in eval_class_ids],
                "eval_iou_modes": list(eval_iou_modes),
                "eval_gtseg": eval_gtseg,
                "lr": lr,
                "base_lr": base_lr,
                "lr_schedule": lr_schedule,
                "cycle_step_size": cycle_step_size,
                "weight_decay": weight_decay,
                "overlay_images": overlay_images,
            }
        )
        self.network_config = net_cfg
        self.voting = vote_cfg
        self.net = FFB6D(net_cfg)
        # With "inverse_frequency" the buffer exists from the start (ones until setup fills
        # it), so checkpoints always carry it and resume restores the fitted weights.
        initial_weights = (
            [1.0] * net_cfg.num_classes if class_weights == "inverse_frequency" else self.hparams.class_weights
        )
        self.loss = PoseLoss(seg_weight, kp_weight, ctr_weight, focal_gamma, initial_weights)
        self.input_config = InputConfig(
            image_size=(net_cfg.image_width, net_cfg.image_height), n_points=net_cfg.n_points
        )
        eval_ids = self.hparams.eval_class_ids
        self.metrics = nn.ModuleDict()
        for stage in ("val", "test"):
            self.metrics[stage] = PoseMAP(iou_modes=tuple(eval_iou_modes), class_ids=eval_ids)
            if eval_gtseg:
                self.metrics[f"{stage}_gtseg"] = PoseMAP(iou_modes=tuple(eval_iou_modes), class_ids=eval_ids)
        self.pose_map_values: dict[str, dict[str, float]] = {}
        """The last computed (synchronised) mAP per metric key (``val``, ``val_gtseg``, ...)."""
        self._class_weights_fitted = False

    # ------------------------------------------------------------------ setup

    def setup(self, stage: str) -> None:
        dm = self._datamodule()
        inputs = _datamodule_inputs(dm)
        if inputs is not None:
            want = (self.network_config.image_width, self.network_config.image_height), self.network_config.n_points
            got = tuple(inputs.image_size), inputs.n_points
            if got != want:
                raise ValueError(
                    f"PoseModule: the data module produces image_size {got[0]} and n_points {got[1]}, but the "
                    f"network config declares {want[0]} and {want[1]} (model.network.image_width/height, n_points)"
                )
            self.input_config = inputs
        if stage == "fit" and self.hparams.class_weights == "inverse_frequency" and not self._class_weights_fitted:
            if inputs is not None and inputs.foreground_fraction > 0:
                # Points are not drawn uniformly over the pixels: count the sampled points.
                counts = label_point_counts(_train_pose_datasets(dm), self.network_config.num_classes,
                                            self.hparams.class_weight_frames)
                what = "sampled points"
            else:
                counts = label_pixel_counts(_train_frame_sets(dm), self.network_config.num_classes,
                                            self.hparams.class_weight_frames)
                what = "label pixels"
            weights = inverse_frequency_weights(counts, self.hparams.class_weight_power)
            self.loss.class_weights.copy_(weights.to(self.loss.class_weights))
            self._class_weights_fitted = True
            log.info("class weights (inverse frequency of %s %s): %s", counts.tolist(), what,
                     [round(w, 4) for w in weights.tolist()])

    def on_fit_start(self) -> None:
        # Resumed runs start at a later epoch; the first epoch's loader was built before
        # on_train_epoch_start, so set the epoch here as well.
        self._set_data_epoch(self.current_epoch)

    def on_train_epoch_start(self) -> None:
        self._set_data_epoch(self.current_epoch)

    def _set_data_epoch(self, epoch: int) -> None:
        dm = self._datamodule()
        if dm is not None and hasattr(dm, "set_epoch"):
            dm.set_epoch(epoch)

    def _datamodule(self) -> Any:
        trainer = self._trainer
        return None if trainer is None else getattr(trainer, "datamodule", None)

    # ------------------------------------------------------------------ steps

    def forward(self, batch: Mapping[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        return self.net(batch)

    def shared_step(self, batch: Mapping[str, Any], stage: Stage, batch_idx: int = 0) -> torch.Tensor:
        """Network, loss and loss logging for any stage; voting and mAP updates on val/test."""
        outputs = self.net(batch)
        terms = self.loss(outputs, batch)
        bs = int(batch["cloud"].shape[0])
        train = stage == "train"
        kw = {"on_step": train, "on_epoch": True, "batch_size": bs, "sync_dist": True}
        self.log(f"{stage}/loss", terms["loss"], prog_bar=True, **kw)
        self.log_dict({f"{stage}/loss_{k}": terms[k].detach() for k in ("seg", "kp", "ctr")}, **kw)
        with torch.no_grad():
            acc = (outputs["seg_logits"].argmax(1) == batch["labels"]).float().mean()
        self.log(f"{stage}/seg_acc", acc, **kw)
        if not train:
            predicted = self.vote(outputs, batch)
            self.metrics[stage].update(frame_results(batch, predicted))
            if self.hparams.eval_gtseg:
                oracle = self.vote(outputs, batch, labels=batch["labels"], instance_labels=batch["instance_labels"])
                self.metrics[f"{stage}_gtseg"].update(frame_results(batch, oracle))
            if stage == "val" and batch_idx == 0:
                self._log_overlays(batch, predicted)
        return terms["loss"]

    def vote(self, outputs: Mapping[str, torch.Tensor], batch: Mapping[str, Any],
             **kwargs: Any) -> list[list[VotedInstance]]:
        """:func:`~posenet.voting.vote_poses` of a batch (``kwargs``: its ground-truth
        labels); with the tabletop prior, each box it set on the table is then fitted again
        to its pixels of the batch's ``xyz_map`` (the network's resized image: every valid
        pixel takes the detection of its nearest sampled point), as
        :class:`~posenet.Predictor` does at the original resolution
        (:func:`posenet.tabletop.refine_on_pixels`)."""
        voted = vote_poses(outputs, batch["cloud"], self.voting, **kwargs)
        prior = self.voting.tabletop
        if prior is None or "xyz_map" not in batch or "intrinsics" not in batch:
            return voted
        out = []
        for b, found in enumerate(voted):
            if not any(v.table is not None for v in found):
                out.append(found)
                continue
            depth = batch["xyz_map"][b, 2].detach().cpu().numpy().astype(np.float32)
            K = batch["intrinsics"][b].detach().cpu().numpy().astype(np.float64)
            xyz_s = batch["cloud"][b, :, :3].detach().cpu().numpy().astype(np.float64)
            out.append(refine_on_pixels(found, detection_pixels(depth, K, xyz_s, found, self.input_config), prior,
                                        depth, K))
        return out

    def training_step(self, batch: Mapping[str, Any], batch_idx: int) -> torch.Tensor:
        return self.shared_step(batch, "train", batch_idx)

    def validation_step(self, batch: Mapping[str, Any], batch_idx: int) -> None:
        self.shared_step(batch, "val", batch_idx)

    def test_step(self, batch: Mapping[str, Any], batch_idx: int) -> None:
        self.shared_step(batch, "test", batch_idx)

    def predict_step(self, batch: Mapping[str, Any], batch_idx: int, dataloader_idx: int = 0) -> dict[str, Any]:
        """``{"pred": [FrameResult], "gtseg": [FrameResult] | None}`` for the batch's frames."""
        outputs = self.net(batch)
        pred = frame_results(batch, self.vote(outputs, batch))
        gtseg = None
        if self.hparams.eval_gtseg:
            gtseg = frame_results(batch, self.vote(outputs, batch, labels=batch["labels"],
                                                   instance_labels=batch["instance_labels"]))
        return {"pred": pred, "gtseg": gtseg}

    # ------------------------------------------------------------------ epoch ends

    def on_validation_epoch_end(self) -> None:
        self._log_pose_map("val")

    def on_test_epoch_end(self) -> None:
        self._log_pose_map("test")

    def _log_pose_map(self, stage: str) -> None:
        for key, prefix in ((stage, f"{stage}/"), (f"{stage}_gtseg", f"{stage}/gtseg/")):
            if key not in self.metrics:
                continue
            metric = self.metrics[key]
            if not metric.update_called:
                continue
            values = metric.compute()  # synchronised over DDP ranks by torchmetrics
            self.pose_map_values[key] = {k: float(v) for k, v in values.items()}
            # Every rank holds the same synchronised values; the (mean) reduction of sync_dist
            # leaves them unchanged and tells Lightning they are global.
            self.log_dict({prefix + k: v.float() for k, v in values.items()}, sync_dist=True)
            metric.reset()

    # ------------------------------------------------------------------ optimisation

    def configure_optimizers(self) -> Any:
        hp = self.hparams
        opt = torch.optim.Adam(self.parameters(), lr=hp.lr, weight_decay=hp.weight_decay)
        if hp.lr_schedule == "constant":
            return opt
        step = hp.cycle_step_size or self._auto_cycle_step_size()
        sched = torch.optim.lr_scheduler.CyclicLR(
            opt, base_lr=hp.base_lr, max_lr=hp.lr, step_size_up=step, mode="triangular", cycle_momentum=False
        )
        return {"optimizer": opt, "lr_scheduler": {"scheduler": sched, "interval": "step", "name": "train/lr"}}

    def _auto_cycle_step_size(self) -> int:
        total = self.trainer.estimated_stepping_batches
        if not math.isfinite(total):
            raise ValueError(
                "PoseModule: cycle_step_size=None takes a sixth of the run's optimiser steps, but the run length is "
                "unbounded (trainer.max_steps = -1 and max_epochs = -1); set model.cycle_step_size or a finite "
                "trainer.max_steps / max_epochs"
            )
        return max(1, int(total) // (2 * FFB6D_CYCLES))

    # ------------------------------------------------------------------ checkpoints

    def on_save_checkpoint(self, checkpoint: dict[str, Any]) -> None:
        # What an exported bundle needs besides the weights (posenet.export).
        checkpoint["posenet"] = {
            "inputs": self.input_config.to_dict(),
            "class_names": class_names(self.network_config.num_classes),
        }

    def on_load_checkpoint(self, checkpoint: dict[str, Any]) -> None:
        extra = checkpoint.get("posenet")
        if extra and "inputs" in extra:
            self.input_config = InputConfig.from_dict(extra["inputs"])
        self._class_weights_fitted = self.hparams.class_weights == "inverse_frequency"

    # ------------------------------------------------------------------ images

    def _log_overlays(self, batch: Mapping[str, Any], predicted: Sequence[Sequence[VotedInstance]]) -> None:
        if self._trainer is None or self.trainer.sanity_checking or not self.trainer.is_global_zero:
            return
        loggers = [lg for lg in self.loggers if isinstance(lg, TensorBoardLogger)]
        if not loggers or self.hparams.overlay_images <= 0:
            return
        rgb = batch["rgb"].detach().float().cpu().numpy()
        K = batch["intrinsics"].detach().cpu().numpy()
        gt_cls = batch["gt_class_ids"].cpu().numpy()
        gt_sRT, gt_scales = batch["gt_sRT"].cpu().numpy(), batch["gt_scales"].cpu().numpy()
        for i in range(min(self.hparams.overlay_images, rgb.shape[0])):
            img = np.ascontiguousarray((rgb[i].transpose(1, 2, 0) * 255).clip(0, 255).astype(np.uint8))
            keep = gt_cls[i] > 0
            gt = list(zip(gt_sRT[i][keep], gt_scales[i][keep], strict=True))
            pred = [(d.sRT, d.scales) for d in predicted[i]]
            overlay = draw_box_overlay(img, K[i], gt, pred)
            for lg in loggers:
                lg.experiment.add_image(f"val/boxes/{i}", overlay, self.global_step, dataformats="HWC")


# --------------------------------------------------------------------------- helpers


def frame_results(batch: Mapping[str, Any], detections: Sequence[Sequence[VotedInstance]]) -> list[FrameResult]:
    """Per-frame :class:`FrameResult` (NOCS keys) from a batch's padded GT and its detections."""
    gt_cls = batch["gt_class_ids"].detach().cpu().numpy()
    gt_sRT = batch["gt_sRT"].detach().cpu().double().numpy()
    gt_scales = batch["gt_scales"].detach().cpu().double().numpy()
    gt_handle = batch["gt_handle_visible"].detach().cpu().numpy()
    frame_ids = batch.get("frame_id", [None] * len(gt_cls))
    out = []
    for b, dets in enumerate(detections):
        keep = gt_cls[b] > 0
        out.append(
            FrameResult(
                gt_class_ids=gt_cls[b][keep],
                gt_RTs=gt_sRT[b][keep],
                gt_scales=gt_scales[b][keep],
                gt_handle_visibility=gt_handle[b][keep].astype(np.int64),
                pred_class_ids=np.array([d.class_id for d in dets], dtype=np.int64),
                pred_scores=np.array([d.score for d in dets], dtype=np.float64),
                pred_RTs=np.array([d.sRT for d in dets], dtype=np.float64).reshape(-1, 4, 4),
                pred_scales=np.array([d.scales for d in dets], dtype=np.float64).reshape(-1, 3),
                image_id=frame_ids[b],
                source=f"frame {frame_ids[b]}",
            )
        )
    return out


def _datamodule_inputs(dm: Any) -> InputConfig | None:
    cfg = getattr(dm, "eval_cfg", None) or getattr(dm, "train_cfg", None)
    return getattr(cfg, "inputs", None)


def _train_pose_datasets(dm: Any) -> list[Any]:
    if dm is None or not hasattr(dm, "pose_datasets"):
        raise ValueError("PoseModule: class_weights='inverse_frequency' needs a PoseDataModule with a train set")
    if not dm.pose_datasets("train"):
        dm.setup("fit")
    parts = dm.pose_datasets("train")
    if not parts:
        raise ValueError("PoseModule: class_weights='inverse_frequency' needs training frames (data.train_root)")
    return parts


def _train_frame_sets(dm: Any) -> list[Any]:
    return [p.frames for p in _train_pose_datasets(dm)]


def label_point_counts(datasets: Sequence[Any], num_classes: int, max_frames: int) -> torch.Tensor:
    """(num_classes,) int64 class counts of the sampled points (``labels`` of the samples)
    of up to ``max_frames`` training samples spread evenly over the concatenated datasets."""
    index = [(s, i) for s, ds in enumerate(datasets) for i in range(len(ds))]
    if not index:
        raise ValueError("label_point_counts: no samples")
    picks = np.unique(np.linspace(0, len(index) - 1, min(len(index), max_frames)).round().astype(np.int64))
    counts = torch.zeros(num_classes, dtype=torch.int64)
    for p in picks:
        s, i = index[p]
        labels = datasets[s][i]["labels"]
        if labels.numel() and int(labels.max()) >= num_classes:
            raise ValueError(f"sample {i}: class id {int(labels.max())} outside the network's {num_classes} classes")
        counts += torch.bincount(labels.reshape(-1), minlength=num_classes)
    return counts


def label_pixel_counts(frame_sets: Sequence[Any], num_classes: int, max_frames: int) -> torch.Tensor:
    """(num_classes,) int64 class counts of the valid-depth pixels of up to ``max_frames``
    frames spread evenly over the concatenated frame sets (background = 0)."""
    index = [(s, i) for s, fs in enumerate(frame_sets) for i in range(len(fs))]
    if not index:
        raise ValueError("label_pixel_counts: no frames")
    picks = np.unique(np.linspace(0, len(index) - 1, min(len(index), max_frames)).round().astype(np.int64))
    counts = np.zeros(num_classes, dtype=np.int64)
    for p in picks:
        s, i = index[p]
        frame = frame_sets[s][i]
        cls_map = np.zeros(frame.mask.shape, dtype=np.int64)
        for inst in frame.instances:
            if not 0 < inst.class_id < num_classes:
                raise ValueError(
                    f"frame {frame.frame_id}: class id {inst.class_id} outside the network's {num_classes} classes"
                )
            cls_map[frame.mask == inst.instance_id] = inst.class_id
        counts += np.bincount(cls_map[frame.depth > 0], minlength=num_classes)
    return torch.from_numpy(counts)
