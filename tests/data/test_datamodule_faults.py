"""Training samples of bad frames fail with errors that name the frame (no rendering needed)."""

import numpy as np
import pytest

from data.conventions import make_sRT
from data.datamodule import PoseDataset, SampleConfig
from data.datasets import FrameDataset
from data.nocs_format import Frame, InstanceLabel, write_frame
from data.sampling import InputConfig


def write_synthetic(folder, frame_id, depth=1.2, extra_mask_id=None):
    """A 48x64 frame with one labelled instance (id 1), optionally a second, unlabelled id in the mask."""
    h, w = 48, 64
    mask = np.zeros((h, w), np.int32)
    mask[10:30, 20:40] = 1
    if extra_mask_id is not None:
        mask[35:45, 5:15] = extra_mask_id
    inst = InstanceLabel(1, 1, "bottle_0001", make_sRT(np.eye(3), [0.0, 0.0, 1.0], 0.3), np.array([0.4, 1.0, 0.4]))
    frame = Frame(rgb=np.zeros((h, w, 3), np.uint8), depth=np.full((h, w), depth, np.float32), mask=mask,
                  intrinsics=np.array([[60.0, 0, 31.5], [0, 60.0, 23.5], [0, 0, 1]]), instances=[inst],
                  camera_pose=np.eye(4))
    write_frame(folder / "scene_00000", frame_id, frame)


def dataset(tmp_path):
    return PoseDataset(FrameDataset(tmp_path), SampleConfig(InputConfig((32, 24), 32), depth="clean"),
                       deterministic=True)


def test_a_good_synthetic_frame_samples(tmp_path):
    write_synthetic(tmp_path, "0000")
    assert dataset(tmp_path)[0]["cloud"].shape == (32, 9)


def test_all_zero_depth_names_the_frame(tmp_path):
    write_synthetic(tmp_path, "0000")
    write_synthetic(tmp_path, "0003", depth=0.0)
    with pytest.raises(ValueError, match=r"sample 1 \(.*scene_00000/0003\): no valid depth pixel.*all zero"):
        dataset(tmp_path)[1]


def test_a_mask_id_without_a_label_is_an_error(tmp_path):
    write_synthetic(tmp_path, "0000", extra_mask_id=4)
    with pytest.raises(ValueError, match=r"scene_00000/0000\): .*mask instance id\(s\) \[4\] have no label"):
        dataset(tmp_path)[0]
