"""Learning: the tiny FFB6D-8OBB overfits a handful of frames to >= 90% 10°5cm mAP.

The classic overfitting check: the 4 rendered frames of the first training scene of the
``tiny_dataset`` fixture (5-6 objects, 4 views, clean depth), the same point sample every
epoch (``deterministic``), evaluated on exactly those inputs with the predicted segmentation.
(Both scenes' 8 frames cost twice the time per step and test nothing more: measured 1.0
10°5cm mAP on the 4.) ``STEPS`` full-batch optimiser steps (all 4 frames: BatchNorm's batch statistics are then
those of the evaluated inputs, which matters much more here than more, noisier steps) with
one triangular CyclicLR cycle (up, then down to a low rate for the last, precise part). Then the exported bundle, run by ``Predictor`` on the
same inputs, must reproduce the module's mAP.
"""

from __future__ import annotations

import shutil

import lightning as L
import numpy as np
import pytest
import torch

from data.datamodule import PoseDataModule
from data.sampling import prepare_inputs
from posenet.export import bundle_from_checkpoint
from posenet.metrics import compute_pose_map_modes
from posenet.metrics.tables import reported_values
from posenet.module import PoseModule, frame_results
from posenet.network import FFB6DConfig
from posenet.predictor import Predictor

pytestmark = [pytest.mark.slow, pytest.mark.render]

STEPS = 200
NET = FFB6DConfig.tiny(image_width=80, image_height=60, n_points=1024, psp_dropout=0.0)


@pytest.fixture
def _cpu_settings():
    """Two threads, and no oneDNN: its convolution backward is ~4x slower than the native
    kernels at this input size on a 2-core CPU (the whole step twice as slow)."""
    threads = torch.get_num_threads()
    torch.set_num_threads(2)
    with torch.backends.mkldnn.flags(enabled=False):
        yield
    torch.set_num_threads(threads)


def test_overfitting_four_frames_reaches_90_percent_10deg5cm(tiny_dataset, tmp_path, _cpu_settings):
    L.seed_everything(0)
    scenes = sorted(p for p in (tiny_dataset / "train").iterdir() if p.is_dir())
    one_scene = tmp_path / "one_scene"
    shutil.copytree(scenes[0], one_scene / scenes[0].name)
    for p in (tiny_dataset / "train").iterdir():  # the split's own files, if any
        if p.is_file():
            shutil.copy2(p, one_scene / p.name)
    train = str(one_scene)
    dm = PoseDataModule(train_root=train, val_root=train, image_size=(80, 60), n_points=1024, depth="clean",
                        eval_depth="clean", batch_size=4, eval_batch_size=4, num_workers=0)
    dm.setup("fit")
    for part in dm.pose_datasets("train"):
        part.deterministic = True  # the evaluated inputs, every epoch
    module = PoseModule(network=NET, lr=4e-3, base_lr=4e-5, lr_schedule="cyclic", cycle_step_size=STEPS // 2)
    trainer = L.Trainer(accelerator="cpu", max_steps=STEPS, check_val_every_n_epoch=10**6, logger=False,
                        enable_checkpointing=False, enable_progress_bar=False, enable_model_summary=False,
                        num_sanity_val_steps=0)
    trainer.fit(module, dm)
    trainer.validate(module, dm, verbose=False)
    values = module.pose_map_values["val"]
    gtseg = module.pose_map_values["val_gtseg"]
    summary = {k: round(v, 3) for k, v in values.items()}
    print("predicted segmentation:", summary, "\nGT segmentation:", {k: round(v, 3) for k, v in gtseg.items()})
    assert values["exact/10deg5cm"] >= 0.9, summary
    assert values["nocs/10deg5cm"] >= 0.9, summary
    # The bar is the 10°5cm one; the boxes must also overlap their GT (measured 0.73 on
    # these frames: a wrong size on one class costs that class's IoU AP, not its pose AP).
    assert values["exact/iou25"] >= 0.5, summary

    # The exported bundle through the Predictor on the same inputs gives the same mAP.
    ckpt = tmp_path / "overfit.ckpt"
    trainer.save_checkpoint(ckpt)
    pred = Predictor.from_bundle(bundle_from_checkpoint(ckpt))
    ds = dm.pose_datasets("val")[0]
    frames = []
    for i in range(len(ds)):
        frame, sample = ds.frames[i], ds[i]
        prepared = prepare_inputs(frame.rgb, frame.depth, frame.intrinsics, pred.inputs,
                                  np.random.default_rng([ds.seed, 0, i]))
        assert np.array_equal(prepared["choose"], sample["choose"].numpy())  # the very same points
        _, voted = pred.infer([prepared])
        gt = {k: v[None] for k, v in sample.items() if k.startswith("gt_")}
        frames += frame_results({**gt, "frame_id": [sample["frame_id"]]}, voted)
    res = compute_pose_map_modes(frames, iou_modes=("exact",), class_ids=(1, 2, 4, 6))
    assert reported_values(res["exact"])["10deg5cm"] == pytest.approx(values["exact/10deg5cm"], abs=1e-9)
