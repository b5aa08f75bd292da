"""``PoseDataModule``: frames on disk -> batches for FFB6D-8OBB.

Per sample (see :func:`data.sampling.prepare_inputs` for the inputs):

* ``rgb`` (3, H, W), ``xyz_map`` (3, H, W), ``cloud`` (N, 9), ``choose`` (N,), ``intrinsics``;
* ``labels`` (N,) class id per point (0 background), ``instance_labels`` (N,);
* ``ctr_offsets`` (N, 3) = point - box centre and ``kp_offsets`` (N, 8, 3) = point -
  corner_k (NOCS corner order), zero on background: a vote is ``point - offset``; for
  symmetric objects the corners are those of :func:`view_canonical_sRT` (the free rotation
  about the symmetry axis fixed by the view), while ``gt_sRT`` keeps the original label;
* ``gt_class_ids`` (M,), ``gt_sRT`` (M, 4, 4), ``gt_scales`` (M, 3), ``gt_handle_visible``
  (M,), ``gt_instance_ids`` (M,), padded to ``max_instances`` with class 0;
* ``frame_id`` (str) and ``frame_index`` (int).

Depth: ``depth="clean"`` uses the rendered depth, ``"noisy"`` the stored SimKinect depth
(``{id}_depth_noisy.png``), ``"simkinect"`` draws fresh SimKinect noise per sample
(on-the-fly augmentation). Labels come from the clean render in every case; points whose
noisy depth is invalid are simply not sampled.

Randomness: the point sample of item ``i`` in epoch ``e`` is drawn from
``default_rng([seed, e, i])``, so runs are reproducible under any number of workers and
under DDP (Lightning's distributed sampler shards the indices).
"""

from __future__ import annotations

import dataclasses
import logging
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, Literal

import lightning as L
import numpy as np
import torch
from torch.utils.data import ConcatDataset, DataLoader, Dataset, WeightedRandomSampler

from data.augment import AugmentConfig, augment_frame, camera_elevation_deg
from data.conventions import MUG_CLASS_ID, box_corners, is_symmetric
from data.datasets import FrameDataset, Layout
from data.nocs_format import Frame
from data.sampling import InputConfig, prepare_inputs

log = logging.getLogger(__name__)

DepthSource = Literal["clean", "noisy", "simkinect"]
MugYaw = Literal["label", "view"]


@dataclass(frozen=True)
class SampleConfig:
    """How frames become samples: network inputs plus the label options."""

    inputs: InputConfig = InputConfig()
    max_instances: int = 16
    depth: DepthSource = "clean"
    augment: AugmentConfig = AugmentConfig()
    mug_yaw: MugYaw = "label"


def view_canonical_sRT(sRT: np.ndarray, class_id: int, handle_visible: bool,
                       mug_yaw: MugYaw = "label") -> np.ndarray:
    """The training-target pose of a symmetric object, its free rotation about canonical y
    fixed by the view.

    A bottle, bowl or can (or a mug whose handle is hidden) looks the same under any
    rotation about its own y axis, so corner offsets computed from the arbitrary GT
    rotation cannot be learnt. With ``y`` the object's up axis in the camera and ``u`` the
    direction to the camera projected off ``y``: symmetric bodies get ``z = u`` (their x and
    z extents are equal); a mug with a hidden handle gets its handle axis ``x = -u`` (a
    handle the camera cannot see points away from it). Other poses are returned unchanged.
    ``mug_yaw="view"`` gives every mug that hidden-handle target, its handle visible or not
    (see :class:`PoseDataModule`).
    """
    if mug_yaw == "view" and class_id == MUG_CLASS_ID:
        handle_visible = False
    if not is_symmetric(class_id, handle_visible):
        return sRT
    sR, t = sRT[:3, :3], sRT[:3, 3]
    s = np.cbrt(np.linalg.det(sR))
    y = sR[:, 1] / s
    v = -t / max(np.linalg.norm(t), 1e-12)
    u = v - (v @ y) * y
    if np.linalg.norm(u) < 1e-6:  # looking along the axis: any rotation is as good
        return sRT
    u /= np.linalg.norm(u)
    if class_id == MUG_CLASS_ID:
        x = -u
        z = np.cross(x, y)
    else:
        z = u
        x = np.cross(y, z)
    out = sRT.copy()
    out[:3, :3] = s * np.stack([x, y, z], axis=1)
    return out


def instance_targets(frame: Frame, inst_labels: np.ndarray, xyz: np.ndarray,
                     max_instances: int, mug_yaw: MugYaw = "label") -> dict[str, np.ndarray]:
    """Per-point semantic labels and offsets plus padded GT poses of one frame.

    ``inst_labels`` (N,) are the instance ids of the sampled points, ``xyz`` (N, 3) their
    camera-frame positions (metres); ``mug_yaw`` as :func:`view_canonical_sRT`.
    """
    n = len(inst_labels)
    labels = np.zeros(n, dtype=np.int64)
    ctr = np.zeros((n, 3), dtype=np.float32)
    kp = np.zeros((n, 8, 3), dtype=np.float32)
    m = max_instances
    gt_cls = np.zeros(m, dtype=np.int64)
    gt_sRT = np.tile(np.eye(4, dtype=np.float32), (m, 1, 1))
    gt_scales = np.zeros((m, 3), dtype=np.float32)
    gt_handle = np.zeros(m, dtype=bool)
    gt_ids = np.zeros(m, dtype=np.int64)
    if len(frame.instances) > m:
        raise ValueError(f"frame {frame.frame_id}: {len(frame.instances)} instances exceed max_instances={m}")
    unlabelled = sorted(set(np.unique(frame.mask).tolist()) - {0} - {inst.instance_id for inst in frame.instances})
    if unlabelled:
        raise ValueError(f"frame {frame.frame_id}: mask instance id(s) {unlabelled} have no label in the frame's "
                         f"meta (labelled: {sorted(inst.instance_id for inst in frame.instances)})")
    inst_out = np.zeros(n, dtype=np.int64)
    for k, inst in enumerate(frame.instances):
        gt_cls[k], gt_ids[k], gt_handle[k] = inst.class_id, inst.instance_id, inst.handle_visible
        gt_sRT[k] = inst.sRT
        gt_scales[k] = inst.scales
        sel = inst_labels == inst.instance_id
        if not sel.any():
            continue
        labels[sel] = inst.class_id
        inst_out[sel] = inst.instance_id
        target = view_canonical_sRT(inst.sRT, inst.class_id, inst.handle_visible, mug_yaw)
        corners = (target[:3, :3] @ box_corners(inst.scales).T).T + target[:3, 3]
        ctr[sel] = xyz[sel] - inst.sRT[:3, 3]
        kp[sel] = xyz[sel][:, None, :] - corners[None, :, :]
    return {
        "labels": labels,
        "instance_labels": inst_out,
        "ctr_offsets": ctr,
        "kp_offsets": kp,
        "gt_class_ids": gt_cls,
        "gt_sRT": gt_sRT,
        "gt_scales": gt_scales,
        "gt_handle_visible": gt_handle,
        "gt_instance_ids": gt_ids,
    }


class PoseDataset(Dataset):
    """Samples for the pose network built from a :class:`~data.datasets.FrameDataset`."""

    def __init__(self, frames: FrameDataset, cfg: SampleConfig = SampleConfig(), *, seed: int = 0,
                 deterministic: bool = False) -> None:
        self.frames = frames
        self.cfg = cfg
        self.seed = seed
        self.deterministic = deterministic
        self.epoch = 0

    def set_epoch(self, epoch: int) -> None:
        """Called each epoch for a fresh point sample (ignored when deterministic)."""
        self.epoch = epoch

    def __len__(self) -> int:
        return len(self.frames)

    def _depth(self, frame: Frame, rng: np.random.Generator) -> np.ndarray:
        if self.cfg.depth == "clean":
            return frame.depth
        if self.cfg.depth == "noisy":
            if frame.depth_noisy is None:
                raise ValueError(f"frame {frame.frame_id}: depth='noisy' but no _depth_noisy.png was generated")
            return frame.depth_noisy
        from data.simkinect import add_kinect_noise

        return add_kinect_noise(frame.depth, rng, focal_baseline=float(frame.intrinsics[0, 0]) * 0.075)

    def __getitem__(self, i: int) -> dict[str, Any]:
        try:
            return self._sample(i)
        except ValueError as e:
            ref = self.frames.refs[i]
            raise ValueError(f"sample {i} ({ref.folder / ref.frame_id}): {e}") from e

    def _sample(self, i: int) -> dict[str, Any]:
        frame = self.frames[i]
        rng = np.random.default_rng([self.seed, 0 if self.deterministic else self.epoch, i])
        depth = self._depth(frame, rng)
        if not self.deterministic and self.cfg.augment.enabled:
            # Only the depth the network sees is turned with the image.
            frame = augment_frame(dataclasses.replace(frame, depth=depth, depth_noisy=None), self.cfg.augment, rng,
                                  epoch=self.epoch)
            depth = frame.depth
        inp = prepare_inputs(frame.rgb, depth, frame.intrinsics, self.cfg.inputs, rng,
                             label_maps=(frame.mask.astype(np.int32),))
        inst = inp.pop("label_maps")[0]
        inp.pop("valid")
        sample: dict[str, Any] = {k: torch.from_numpy(v) for k, v in inp.items()}
        targets = instance_targets(frame, inst, inp["cloud"][:, :3], self.cfg.max_instances, self.cfg.mug_yaw)
        sample.update({k: torch.from_numpy(v) for k, v in targets.items()})
        sample["frame_id"] = f"{self.frames.refs[i].name}"
        sample["frame_index"] = i
        return sample


def collate(samples: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """Stack tensors; strings and ints become lists / a tensor."""
    out: dict[str, Any] = {}
    for k in samples[0]:
        vals = [s[k] for s in samples]
        if isinstance(vals[0], torch.Tensor):
            out[k] = torch.stack(vals)
        elif isinstance(vals[0], int):
            out[k] = torch.tensor(vals)
        else:
            out[k] = vals
    return out


class PoseDataModule(L.LightningDataModule):
    """Train / val / test frames for the pose network.

    Args:
        train_root, val_root, test_root: dataset folder, or list of folders (e.g. NOCS
            CAMERA train + REAL train), in any layout of :mod:`data.datasets`; None skips
            the stage.
        layout: ``auto`` | ``sapien`` | ``camera`` | ``real``.
        image_size: (width, height) the network sees; n_points: points per sample.
        depth: ``clean`` | ``noisy`` | ``simkinect`` (on-the-fly noise) for training;
            eval_depth: the same for validation and test.
        train_views / eval_views: view indices to keep (None: all; e.g. [0] top-down).
        max_instances: GT padding per frame.
        foreground_fraction: share of the points drawn from above the table plane
            (:class:`~data.sampling.InputConfig`; 0 = uniform, FFB6D); stored in the
            checkpoint and the exported bundle, so inference samples the same way.
        augment: training-only colour jitter and camera roll (:class:`~data.augment.AugmentConfig`).
        high_view_weight, high_view_elevation_deg: training frames whose camera is at least
            ``high_view_elevation_deg`` above the table are drawn ``high_view_weight`` times
            as often (1 = uniform shuffling); the twin is built from the top-down view.
        mug_yaw: the yaw of a mug's keypoint targets in training. ``label``: its labelled
            handle direction where the handle is visible, the view-canonical one (handle
            pointing away from the camera) where it is hidden (NOCS, the thesis). ``view``:
            the view-canonical one for every mug, for a network too coarse to see the handle
            (160x120): corner targets that follow a yaw it cannot see average out to a box
            far too narrow. Validation and test keep the labelled poses either way.
    """

    def __init__(
        self,
        train_root: str | list[str] | None = None,
        val_root: str | list[str] | None = None,
        test_root: str | list[str] | None = None,
        layout: Layout = "auto",
        image_size: tuple[int, int] = (640, 480),
        n_points: int = 12800,
        depth: DepthSource = "noisy",
        eval_depth: DepthSource = "noisy",
        train_views: list[int] | None = None,
        eval_views: list[int] | None = None,
        max_instances: int = 16,
        foreground_fraction: float = 0.0,
        augment: AugmentConfig = AugmentConfig(),
        high_view_weight: float = 1.0,
        high_view_elevation_deg: float = 75.0,
        mug_yaw: MugYaw = "label",
        batch_size: int = 4,
        eval_batch_size: int | None = None,
        num_workers: int = 2,
        seed: int = 0,
        trust_pickle: bool = False,
    ) -> None:
        super().__init__()
        self.save_hyperparameters()
        if not high_view_weight > 0:
            raise ValueError(f"PoseDataModule: high_view_weight must be > 0, got {high_view_weight}")
        if mug_yaw not in ("label", "view"):
            raise ValueError(f"PoseDataModule: mug_yaw must be 'label' or 'view', got {mug_yaw!r}")
        inputs = InputConfig(image_size=tuple(image_size), n_points=n_points,  # type: ignore[arg-type]
                             foreground_fraction=foreground_fraction)
        augment = augment if isinstance(augment, AugmentConfig) else AugmentConfig(**dict(augment))
        self.hparams["augment"] = dataclasses.asdict(augment)  # plain, so checkpoints load with weights_only=True
        self.train_cfg = SampleConfig(inputs, max_instances, depth, augment, mug_yaw)
        self.eval_cfg = SampleConfig(inputs, max_instances, eval_depth)
        self.datasets: dict[str, Dataset] = {}

    def _dataset(self, roots: str | list[str], views: list[int] | None, cfg: SampleConfig,
                 deterministic: bool) -> Dataset:
        hp = self.hparams
        parts = []
        for root in [roots] if isinstance(roots, str) else list(roots):
            frames = FrameDataset(root, hp.layout, views=None if views is None else set(views),
                                  trust_pickle=hp.trust_pickle, load_coord=False, seed=hp.seed)
            parts.append(PoseDataset(frames, cfg, seed=hp.seed + len(parts), deterministic=deterministic))
        return parts[0] if len(parts) == 1 else ConcatDataset(parts)

    def pose_datasets(self, name: str) -> list[PoseDataset]:
        """The :class:`PoseDataset` parts of a stage (one per root)."""
        ds = self.datasets.get(name)
        if ds is None:
            return []
        return list(ds.datasets) if isinstance(ds, ConcatDataset) else [ds]  # type: ignore[list-item]

    def set_epoch(self, epoch: int) -> None:
        """Fresh training point samples each epoch (call from ``on_train_epoch_start``)."""
        for ds in self.pose_datasets("train"):
            ds.set_epoch(epoch)

    def setup(self, stage: str | None = None) -> None:
        hp = self.hparams
        if stage in (None, "fit") and hp.train_root and "train" not in self.datasets:
            self.datasets["train"] = self._dataset(hp.train_root, hp.train_views, self.train_cfg, False)
        for name, root in (("val", hp.val_root), ("test", hp.test_root)):
            wanted = {"val": (None, "fit", "validate"), "test": (None, "test", "predict")}[name]
            if stage in wanted and root and name not in self.datasets:
                self.datasets[name] = self._dataset(root, hp.eval_views, self.eval_cfg, True)

    def _loader(self, name: str, shuffle: bool) -> DataLoader:
        if name not in self.datasets:
            raise ValueError(f"PoseDataModule: no {name} dataset configured ({name}_root is not set)")
        hp = self.hparams
        bs = hp.batch_size if name == "train" else (hp.eval_batch_size or hp.batch_size)
        return DataLoader(self.datasets[name], batch_size=bs, shuffle=shuffle, num_workers=hp.num_workers,
                          collate_fn=collate, persistent_workers=False, drop_last=False,
                          pin_memory=torch.cuda.is_available())

    def train_view_weights(self) -> np.ndarray:
        """(len(train),) sampling weight of each training frame: ``high_view_weight`` where
        the camera elevation is at least ``high_view_elevation_deg``, else 1 (frames
        without a camera pose count as ordinary)."""
        hp = self.hparams
        weights = []
        for ds in self.pose_datasets("train"):
            for i in range(len(ds.frames)):
                elevation = camera_elevation_deg(ds.frames.camera_pose(i))
                high = elevation is not None and elevation >= hp.high_view_elevation_deg
                weights.append(hp.high_view_weight if high else 1.0)
        return np.asarray(weights, dtype=np.float64)

    def train_dataloader(self) -> DataLoader:
        # Workers are not persistent, so an epoch set by the LightningModule's
        # on_train_epoch_start (PoseDataModule.set_epoch) reaches the next epoch's workers.
        if self.hparams.high_view_weight == 1.0:
            return self._loader("train", shuffle=True)
        hp = self.hparams
        weights = torch.as_tensor(self.train_view_weights())
        generator = torch.Generator().manual_seed(hp.seed + 1000 * self.pose_datasets("train")[0].epoch)
        sampler = WeightedRandomSampler(weights, num_samples=len(weights), replacement=True, generator=generator)
        return DataLoader(self.datasets["train"], batch_size=hp.batch_size, sampler=sampler,
                          num_workers=hp.num_workers, collate_fn=collate, persistent_workers=False,
                          drop_last=False, pin_memory=torch.cuda.is_available())

    def val_dataloader(self) -> DataLoader:
        return self._loader("val", shuffle=False)

    def test_dataloader(self) -> DataLoader:
        return self._loader("test", shuffle=False)

    def predict_dataloader(self) -> DataLoader:
        return self._loader("test", shuffle=False)
