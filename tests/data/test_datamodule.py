import numpy as np
import pytest
import torch

from data.conventions import box_corners, make_sRT, rot_x, rot_y
from data.datamodule import PoseDataModule, PoseDataset, SampleConfig, collate, view_canonical_sRT
from data.datasets import FrameDataset
from data.sampling import InputConfig

pytestmark = pytest.mark.render


def test_sample_targets_match_the_labels(tiny_dataset):
    frames = FrameDataset(tiny_dataset / "train")
    ds = PoseDataset(frames, SampleConfig(InputConfig((80, 60), 256), max_instances=12, depth="clean"))
    s = ds[1]
    assert s["rgb"].shape == (3, 60, 80) and s["xyz_map"].shape == (3, 60, 80)
    assert s["cloud"].shape == (256, 9) and s["kp_offsets"].shape == (256, 8, 3)
    frame = frames[1]
    xyz = s["cloud"][:, :3].numpy()
    labels, inst = s["labels"].numpy(), s["instance_labels"].numpy()
    assert (labels > 0).any() and (labels == 0).any()
    for k, gt in enumerate(frame.instances):
        assert s["gt_class_ids"][k] == gt.class_id and s["gt_instance_ids"][k] == gt.instance_id
        sel = inst == gt.instance_id
        if not sel.any():
            continue
        assert (labels[sel] == gt.class_id).all()
        target = view_canonical_sRT(gt.sRT, gt.class_id, gt.handle_visible)
        corners = (target[:3, :3] @ box_corners(gt.scales).T).T + target[:3, 3]
        votes = xyz[sel][:, None, :] - s["kp_offsets"].numpy()[sel]
        np.testing.assert_allclose(votes, np.broadcast_to(corners, votes.shape), atol=1e-5)
        ctr = xyz[sel] - s["ctr_offsets"].numpy()[sel]
        np.testing.assert_allclose(ctr, np.broadcast_to(gt.sRT[:3, 3], ctr.shape), atol=1e-5)
    assert (s["gt_class_ids"][len(frame.instances):] == 0).all()
    assert (s["kp_offsets"][labels == 0] == 0).all()


def test_points_are_reproducible_and_change_with_the_epoch(tiny_dataset):
    frames = FrameDataset(tiny_dataset / "train")
    ds = PoseDataset(frames, SampleConfig(InputConfig((80, 60), 128)), seed=1)
    a, b = ds[0]["choose"], ds[0]["choose"]
    assert torch.equal(a, b)
    ds.set_epoch(1)
    assert not torch.equal(a, ds[0]["choose"])
    noisy = PoseDataset(frames, SampleConfig(InputConfig((80, 60), 128), depth="noisy"))[0]
    online = PoseDataset(frames, SampleConfig(InputConfig((80, 60), 128), depth="simkinect"))[0]
    assert noisy["cloud"].shape == online["cloud"].shape == (128, 9)


def test_datamodule_loaders_with_workers(tiny_dataset):
    dm = PoseDataModule(train_root=str(tiny_dataset / "train"), val_root=str(tiny_dataset / "test"),
                        image_size=(80, 60), n_points=128, batch_size=3, num_workers=2, depth="noisy")
    dm.setup("fit")
    batch = next(iter(dm.train_dataloader()))
    assert batch["cloud"].shape == (3, 128, 9) and batch["gt_sRT"].shape == (3, 16, 4, 4)
    assert len(batch["frame_id"]) == 3 and batch["frame_index"].shape == (3,)
    val = list(dm.val_dataloader())
    assert sum(len(b["frame_id"]) for b in val) == 2
    again = list(dm.val_dataloader())
    assert torch.equal(val[0]["choose"], again[0]["choose"])  # evaluation samples are fixed
    with pytest.raises(ValueError, match="no test dataset"):
        dm.test_dataloader()


def test_collate_stacks_and_lists():
    out = collate([{"a": torch.zeros(2), "s": "x", "i": 1}, {"a": torch.ones(2), "s": "y", "i": 2}])
    assert out["a"].shape == (2, 2) and out["s"] == ["x", "y"] and out["i"].tolist() == [1, 2]


def test_several_roots_are_concatenated(tiny_dataset):
    root = str(tiny_dataset / "train")
    dm = PoseDataModule(train_root=[root, str(tiny_dataset / "test")], image_size=(80, 60), n_points=64,
                        batch_size=2, num_workers=0)
    dm.setup("fit")
    assert len(dm.datasets["train"]) == 8 + 2
    assert len(dm.pose_datasets("train")) == 2
    dm.set_epoch(3)
    assert all(p.epoch == 3 for p in dm.pose_datasets("train"))


@pytest.mark.parametrize("class_id,handle_visible", [(1, True), (2, True), (4, False), (6, False)])
def test_symmetric_targets_do_not_depend_on_the_free_rotation(class_id, handle_visible):
    R = rot_x(0.6) @ rot_y(0.2)
    base = make_sRT(R, [0.05, -0.02, 0.7], 0.2)
    spun = make_sRT(R @ rot_y(1.9), [0.05, -0.02, 0.7], 0.2)
    a = view_canonical_sRT(base, class_id, handle_visible)
    b = view_canonical_sRT(spun, class_id, handle_visible)
    np.testing.assert_allclose(a, b, atol=1e-12)
    np.testing.assert_allclose(a[:3, 1], base[:3, 1], atol=1e-12)  # the symmetry axis is kept
    assert np.linalg.det(a[:3, :3]) == pytest.approx(0.2**3)
    to_cam = -a[:3, 3] / np.linalg.norm(a[:3, 3])
    if class_id == 6:  # the hidden handle (+x) points away from the camera
        assert a[:3, 0] @ to_cam < 0
    else:
        assert a[:3, 2] @ to_cam > 0


def test_asymmetric_targets_are_unchanged():
    sRT = make_sRT(rot_y(0.3), [0, 0, 1], 0.1)
    assert view_canonical_sRT(sRT, 6, True) is sRT


def test_mug_yaw_from_the_view_ignores_a_visible_handle():
    """``mug_yaw="view"``: a mug's target yaw is fixed by the view whichever way its handle
    turns (the hidden-handle target), so two spun copies get the same corners; bottles and
    the labelled mode are untouched."""
    R = rot_x(0.6) @ rot_y(0.2)
    base = make_sRT(R, [0.05, -0.02, 0.7], 0.2)
    spun = make_sRT(R @ rot_y(1.9), [0.05, -0.02, 0.7], 0.2)
    a = view_canonical_sRT(base, 6, True, mug_yaw="view")
    np.testing.assert_allclose(a, view_canonical_sRT(spun, 6, True, mug_yaw="view"), atol=1e-12)
    np.testing.assert_allclose(a, view_canonical_sRT(base, 6, False), atol=1e-12)
    assert view_canonical_sRT(base, 6, True, mug_yaw="label") is base
    np.testing.assert_allclose(view_canonical_sRT(base, 1, True, mug_yaw="view"),
                               view_canonical_sRT(base, 1, True), atol=1e-12)
    with pytest.raises(ValueError, match="mug_yaw"):
        PoseDataModule(mug_yaw="handle")  # type: ignore[arg-type]


def test_augmented_training_samples_keep_votes_on_their_objects(tiny_dataset):
    """Camera roll and colour jitter move labels with pixels: every object's centre votes
    still land on its (rolled) centre, and evaluation samples are never augmented."""
    from data.augment import AugmentConfig

    dm = PoseDataModule(train_root=str(tiny_dataset / "train"), val_root=str(tiny_dataset / "test"),
                        image_size=(80, 60), n_points=256, batch_size=2, num_workers=0, depth="clean",
                        foreground_fraction=0.5, augment=AugmentConfig(colour=0.3, roll_deg=20.0,
                                                                       full_roll_elevation_deg=80.0))
    dm.setup("fit")
    train = dm.datasets["train"]
    plain = PoseDataset(train.frames, SampleConfig(InputConfig((80, 60), 256), depth="clean"))
    s, p = train[0], plain[0]  # view 0: top-down, rolled anywhere
    assert not torch.allclose(s["gt_sRT"][0], p["gt_sRT"][0])
    labels = s["labels"].numpy()
    xyz = s["cloud"][:, :3].numpy()
    for k in range(int((s["gt_class_ids"] > 0).sum())):
        sel = s["instance_labels"].numpy() == int(s["gt_instance_ids"][k])
        if sel.sum() < 5:
            continue
        ctr = xyz[sel] - s["ctr_offsets"].numpy()[sel]
        np.testing.assert_allclose(ctr, np.broadcast_to(s["gt_sRT"][k][:3, 3].numpy(), ctr.shape), atol=1e-5)
        # the points really are on that object: within its box
        assert np.linalg.norm(xyz[sel] - s["gt_sRT"][k][:3, 3].numpy(), axis=1).max() < 0.25
    assert (labels > 0).mean() > (p["labels"].numpy() > 0).mean()  # focused sampling
    assert dm.eval_cfg.augment == AugmentConfig() and dm.eval_cfg.inputs.foreground_fraction == 0.5


def test_high_views_are_drawn_more_often(tiny_dataset):
    dm = PoseDataModule(train_root=str(tiny_dataset / "train"), image_size=(80, 60), n_points=64,
                        batch_size=1, num_workers=0, high_view_weight=5.0, high_view_elevation_deg=75.0)
    dm.setup("fit")
    weights = dm.train_view_weights()
    ids = [r.frame_id for r in dm.datasets["train"].frames.refs]
    assert [w for w, i in zip(weights, ids, strict=True) if int(i) == 0] == [5.0, 5.0]  # top-down views
    assert sorted(set(weights.tolist())) == [1.0, 5.0]
    loader = dm.train_dataloader()
    assert loader.sampler.num_samples == len(weights)
    with pytest.raises(ValueError, match="high_view_weight"):
        PoseDataModule(high_view_weight=0.0)
