"""PoseModule: shared step, metric plumbing, schedules, class weights, overlays, epochs."""

from __future__ import annotations

import math

import lightning as L
import numpy as np
import pytest
import torch
from torch.utils.data import DataLoader

from data.conventions import NOCS_CORNER_SIGNS, box_corners
from posenet.losses import PoseLoss, inverse_frequency_weights
from posenet.metrics import compute_pose_map_modes
from posenet.metrics.pose_map import PoseMAP
from posenet.module import PoseModule, frame_results, label_pixel_counts
from posenet.network import FFB6DConfig
from posenet.network.synthetic import synthetic_box_batch
from posenet.overlay import BOX_EDGES, GT_COLOUR, PRED_COLOUR, draw_box_overlay
from posenet.voting import VotingConfig, vote_poses

TINY = FFB6DConfig.tiny(image_width=64, image_height=48, n_points=1024)


def gt_outputs(batch, noise=0.0, seed=0):
    """Network-shaped outputs equal to the batch targets (+ noise): an oracle network."""
    g = torch.Generator().manual_seed(seed)
    logits = torch.nn.functional.one_hot(batch["labels"], 7).permute(0, 2, 1).float() * 8.0
    ctr = batch["ctr_offsets"] + noise * torch.randn(batch["ctr_offsets"].shape, generator=g)
    kp = batch["kp_offsets"] + noise * torch.randn(batch["kp_offsets"].shape, generator=g)
    return {"seg_logits": logits, "ctr_offsets": ctr, "kp_offsets": kp}


def test_frame_results_carry_gt_and_detections_and_give_full_map_for_an_oracle():
    batch = synthetic_box_batch(3, 48, 64, 1024, n_objects=3, max_instances=5, seed=1)
    voted = vote_poses(gt_outputs(batch, noise=0.002), batch["cloud"], VotingConfig())
    frames = frame_results(batch, voted)
    assert len(frames) == 3
    for b, f in enumerate(frames):
        keep = batch["gt_class_ids"][b] > 0
        assert f.num_gt == int(keep.sum()) == 3  # padding (class 0) dropped
        np.testing.assert_allclose(f.gt_RTs, batch["gt_sRT"][b][keep].double().numpy())
        np.testing.assert_array_equal(f.gt_class_ids, batch["gt_class_ids"][b][keep].numpy())
        assert f.num_pred == len(voted[b])
        np.testing.assert_array_equal(f.pred_class_ids, [d.class_id for d in voted[b]])
        np.testing.assert_allclose(f.pred_RTs, np.array([d.sRT for d in voted[b]]))
    res = compute_pose_map_modes(frames, iou_modes=("exact",), class_ids=None)["exact"]
    assert res.num_frames == 3
    metric = PoseMAP(iou_modes=("exact", "nocs"))
    metric.update(frames)
    values = metric.compute()
    assert values["exact/10deg5cm"] == pytest.approx(1.0)
    assert values["exact/iou50"] == pytest.approx(1.0)


def test_frame_results_of_empty_detections():
    batch = synthetic_box_batch(2, 48, 64, 1024, n_objects=2, seed=2)
    frames = frame_results(batch, [[], []])
    assert [f.num_pred for f in frames] == [0, 0] and [f.num_gt for f in frames] == [2, 2]
    metric = PoseMAP(iou_modes=("exact",))
    metric.update(frames)
    assert float(metric.compute()["exact/iou25"]) == 0.0


@pytest.mark.filterwarnings("ignore:You are trying to `self.log\\(\\)`")
def test_shared_step_loss_equals_pose_loss_and_train_step_learns():
    torch.manual_seed(0)
    module = PoseModule(network=TINY, lr_schedule="constant", lr=1e-3)
    batch = synthetic_box_batch(2, 48, 64, 1024, n_objects=2, seed=3)
    module.eval()
    with torch.no_grad():
        expected = PoseLoss()(module.net(batch), batch)["loss"]
        got = module.shared_step(batch, "train")
    assert float(got) == pytest.approx(float(expected), rel=1e-6)
    module.train()
    opt = module.configure_optimizers()
    losses = []
    for _ in range(8):
        loss = module.training_step(batch, 0)
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(float(loss.detach()))
    assert losses[-1] < 0.8 * losses[0]


def test_validation_logs_the_documented_names_and_resets_the_metrics():
    torch.manual_seed(0)
    module = PoseModule(network=TINY, eval_class_ids=[1, 2, 4, 6])
    data = [synthetic_box_batch(1, 48, 64, 1024, n_objects=2, seed=s) for s in range(2)]
    loader = DataLoader(data, batch_size=None)
    trainer = _quiet_trainer()
    trainer.validate(module, loader, verbose=False)
    metrics = trainer.callback_metrics
    for name in ("val/loss", "val/loss_seg", "val/loss_kp", "val/loss_ctr", "val/seg_acc", "val/exact/iou50",
                 "val/nocs/iou50", "val/exact/10deg5cm", "val/gtseg/exact/10deg5cm", "val/gtseg/nocs/5deg2cm"):
        assert name in metrics, name
    assert set(module.pose_map_values) == {"val", "val_gtseg"}
    assert module.pose_map_values["val"]["exact/iou25"] == pytest.approx(float(metrics["val/exact/iou25"]))
    # The metric states were reset at the epoch end.
    assert not module.metrics["val"].update_called


def _quiet_trainer(**kw):
    return L.Trainer(accelerator="cpu", logger=False, enable_checkpointing=False, enable_progress_bar=False,
                     enable_model_summary=False, **kw)


def test_cyclic_schedule_is_ffb6d_triangular_with_a_sixth_of_the_steps():
    torch.manual_seed(0)
    module = PoseModule(network=TINY)
    data = [synthetic_box_batch(1, 48, 64, 1024, n_objects=2, seed=s) for s in range(3)]
    lrs = []

    class Record(L.Callback):
        def on_train_batch_start(self, trainer, pl_module, batch, batch_idx):
            lrs.append(trainer.optimizers[0].param_groups[0]["lr"])

    trainer = _quiet_trainer(max_epochs=2, limit_val_batches=0, callbacks=[Record()])
    trainer.fit(module, DataLoader(data, batch_size=None))
    sched = trainer.lr_scheduler_configs[0]
    assert isinstance(sched.scheduler, torch.optim.lr_scheduler.CyclicLR)
    assert sched.interval == "step" and sched.name == "train/lr"
    # 2 epochs x 3 batches = 6 steps; step size 6 // 6 = 1: base, max, base, max, ...
    assert sched.scheduler.total_size == 2
    np.testing.assert_allclose(lrs, [1e-5, 1e-3, 1e-5, 1e-3, 1e-5, 1e-3])


def test_explicit_step_size_and_constant_schedule_and_bad_arguments():
    cfg = PoseModule(network=TINY, cycle_step_size=7, lr=2e-3, base_lr=1e-4).configure_optimizers()
    assert cfg["lr_scheduler"]["scheduler"].total_size == 14
    assert cfg["lr_scheduler"]["scheduler"].base_lrs == [1e-4]
    opt = PoseModule(network=TINY, lr_schedule="constant", lr=5e-4).configure_optimizers()
    assert isinstance(opt, torch.optim.Adam) and opt.param_groups[0]["lr"] == 5e-4
    with pytest.raises(ValueError, match="lr_schedule"):
        PoseModule(network=TINY, lr_schedule="cosine")
    with pytest.raises(ValueError, match="base_lr"):
        PoseModule(network=TINY, lr=1e-5, base_lr=1e-3)
    with pytest.raises(ValueError, match="class_weights has 3 entries"):
        PoseModule(network=TINY, class_weights=[1.0, 2.0, 3.0])
    with pytest.raises(ValueError, match="class_weights must be"):
        PoseModule(network=TINY, class_weights="balanced")


def test_unbounded_run_needs_an_explicit_step_size():
    module = PoseModule(network=TINY)
    trainer = _quiet_trainer(max_epochs=-1, max_steps=-1, limit_val_batches=0)
    with pytest.raises(ValueError, match="cycle_step_size"):
        trainer.fit(module, DataLoader([synthetic_box_batch(1, 48, 64, 1024)], batch_size=None))


def test_hyperparameters_are_plain_and_reload():
    module = PoseModule(network=TINY, voting=VotingConfig(bandwidth=0.03), class_weights=[1.0] * 7)
    hp = dict(module.hparams)
    assert hp["network"] == TINY.to_dict() and hp["voting"]["bandwidth"] == 0.03

    def plain(x):
        if isinstance(x, dict):
            return all(isinstance(k, str) and plain(v) for k, v in x.items())
        if isinstance(x, (list, tuple)):
            return all(plain(v) for v in x)
        return x is None or isinstance(x, (str, int, float, bool))

    assert plain(hp)
    again = PoseModule(**hp)
    assert again.network_config == TINY and again.voting == VotingConfig(bandwidth=0.03)
    torch.testing.assert_close(again.loss.class_weights, torch.ones(7))


def test_box_edges_are_the_twelve_cube_edges():
    assert len(BOX_EDGES) == 12
    degree = np.bincount(np.array(BOX_EDGES).ravel(), minlength=8)
    assert (degree == 3).all()
    for i, j in BOX_EDGES:
        assert np.abs(NOCS_CORNER_SIGNS[i] - NOCS_CORNER_SIGNS[j]).sum() == 2


def test_overlay_draws_gt_and_prediction_at_the_projected_corners():
    img = np.zeros((120, 160, 3), dtype=np.uint8)
    K = np.array([[150.0, 0, 79.5], [0, 150.0, 59.5], [0, 0, 1]])
    sRT = np.eye(4)
    sRT[:3, :3] *= 0.3
    sRT[:3, 3] = [0.0, 0.0, 1.0]
    scales = np.array([1.0, 0.6, 0.2])
    scales /= np.linalg.norm(scales)
    pred = sRT.copy()
    pred[:3, 3] = [0.05, 0.0, 1.0]
    out = draw_box_overlay(img, K, [(sRT, scales)], [(pred, scales)])
    assert img.sum() == 0  # input untouched
    for box, channel in ((sRT, int(np.argmax(GT_COLOUR))), (pred, int(np.argmax(PRED_COLOUR)))):
        c = box_corners(scales) @ box[:3, :3].T + box[:3, 3]
        uv = c @ K.T
        uv = uv[:, :2] / uv[:, 2:]
        for u, v in uv:
            patch = out[int(round(v)) - 1 : int(round(v)) + 2, int(round(u)) - 1 : int(round(u)) + 2].reshape(-1, 3)
            # Some pixel next to each projected corner is drawn in the box's dominant channel.
            dominant = (patch.argmax(1) == channel) & (patch.max(1) > 60)
            assert dominant.any(), (u, v, patch)
    # A box behind the camera draws nothing.
    behind = sRT.copy()
    behind[2, 3] = -1.0
    assert draw_box_overlay(img, K, [(behind, scales)], []).sum() == 0


class _Frame:
    def __init__(self, mask, depth, instances):
        self.mask, self.depth, self.instances, self.frame_id = mask, depth, instances, "f"


class _Inst:
    def __init__(self, instance_id, class_id):
        self.instance_id, self.class_id = instance_id, class_id


def test_label_pixel_counts_by_hand():
    mask = np.array([[0, 1, 1], [2, 2, 0]], dtype=np.int32)
    depth = np.array([[1.0, 1.0, 0.0], [1.0, 1.0, 0.0]], dtype=np.float32)
    frames = [_Frame(mask, depth, [_Inst(1, 6), _Inst(2, 2)])] * 3
    counts = label_pixel_counts([frames], 7, max_frames=2)  # two of the three frames
    assert counts.tolist() == [2, 0, 4, 0, 0, 0, 2]
    with pytest.raises(ValueError, match="class id 9"):
        label_pixel_counts([[_Frame(mask, depth, [_Inst(1, 9)])]], 7, 1)


@pytest.mark.render
def test_fit_sets_the_data_epoch_and_fits_inverse_frequency_weights(tiny_dataset):
    from data.datamodule import PoseDataModule

    cfg = FFB6DConfig.tiny(image_width=80, image_height=60, n_points=1024)
    dm = PoseDataModule(train_root=str(tiny_dataset / "train"), image_size=(80, 60), n_points=1024,
                        batch_size=4, num_workers=0, depth="clean")
    module = PoseModule(network=cfg, class_weights="inverse_frequency", lr_schedule="constant")
    trainer = L.Trainer(accelerator="cpu", max_epochs=3, limit_train_batches=1, limit_val_batches=0,
                        logger=False, enable_checkpointing=False, enable_progress_bar=False,
                        enable_model_summary=False)
    seen = []

    class Record(L.Callback):
        def on_train_batch_start(self, trainer, pl_module, batch, batch_idx):
            seen.append((trainer.current_epoch, [p.epoch for p in dm.pose_datasets("train")], batch["choose"][0, :5]))

    trainer.callbacks.append(Record())
    trainer.fit(module, dm)
    assert [e for e, _, _ in seen] == [0, 1, 2]
    assert all(epochs == [e] for e, epochs, _ in seen)
    # Different epochs draw different points for the same frames.
    assert not torch.equal(seen[1][2], seen[2][2]) or not torch.equal(seen[0][2], seen[1][2])
    # Independent count over every frame's valid pixels.
    frames = dm.pose_datasets("train")[0].frames
    counts = np.zeros(7, dtype=np.int64)
    for i in range(len(frames)):
        f = frames[i]
        cls = np.zeros(f.mask.shape, dtype=np.int64)
        for inst in f.instances:
            cls[f.mask == inst.instance_id] = inst.class_id
        for c in range(7):
            counts[c] += int(((cls == c) & (f.depth > 0)).sum())
    expected = inverse_frequency_weights(torch.from_numpy(counts))
    torch.testing.assert_close(module.loss.class_weights, expected)
    assert math.isclose(float((expected * torch.from_numpy(counts / counts.sum()).float()).sum()), 1.0, rel_tol=1e-5)


@pytest.mark.render
def test_mismatched_input_size_is_refused(tiny_dataset):
    from data.datamodule import PoseDataModule

    dm = PoseDataModule(train_root=str(tiny_dataset / "train"), image_size=(80, 60), n_points=1024, num_workers=0)
    module = PoseModule(network=FFB6DConfig.tiny(image_width=160, image_height=120, n_points=1024))
    trainer = L.Trainer(accelerator="cpu", fast_dev_run=True, logger=False)
    with pytest.raises(ValueError, match=r"image_size \(80, 60\).*\(160, 120\)"):
        trainer.fit(module, dm)


def test_with_the_tabletop_prior_vote_refits_the_boxes_on_the_xyz_map_pixels():
    """``PoseModule.vote`` (val/test/predict): the voting and its prior on the sample, then
    :func:`refine_on_pixels` on each detection's pixels of the batch's ``xyz_map``, as
    ``Predictor`` does with the full-resolution depth (and its free space, on the
    ``xyz_map``'s depth); without the prior it is the voting."""
    from posenet.pixels import detection_pixels
    from posenet.tabletop import TabletopPrior, refine_on_pixels

    batch = synthetic_box_batch(2, 48, 64, 1024, n_objects=4, seed=3)
    outputs = gt_outputs(batch, noise=0.002)
    prior = TabletopPrior(max_tilt_deg=90.0, radius_gain=())  # every box stands on the background plane
    module = PoseModule(network=TINY, voting=VotingConfig(tabletop=prior))
    got = module.vote(outputs, batch)
    sampled = vote_poses(outputs, batch["cloud"], module.voting)
    assert sum(v.table is not None for frame in sampled for v in frame) >= 4
    changed = 0
    for b in range(2):
        depth = batch["xyz_map"][b, 2].numpy()
        K = batch["intrinsics"][b].double().numpy()
        pixels = detection_pixels(depth, K, batch["cloud"][b, :, :3].double().numpy(), sampled[b], module.input_config)
        assert all(len(p) > len(v.point_indices) for p, v in zip(pixels, sampled[b], strict=True))
        want = refine_on_pixels(sampled[b], pixels, prior, depth, K)
        assert len(got[b]) == len(want)
        for g, w, s in zip(got[b], want, sampled[b], strict=True):
            np.testing.assert_allclose(g.sRT, w.sRT)
            changed += not np.allclose(g.sRT, s.sRT)
    assert changed > 0
    plain = PoseModule(network=TINY).vote(outputs, batch)
    for p, v in zip(plain, vote_poses(outputs, batch["cloud"], VotingConfig()), strict=True):
        assert [d.sRT.tolist() for d in p] == [d.sRT.tolist() for d in v]
