"""The full FFB6D network: config, shapes, input validation, batch independence, and a
tiny-model training smoke test."""

from __future__ import annotations

import pytest
import torch

from posenet.losses import PoseLoss
from posenet.network.ffb6d import FFB6D, FFB6DConfig
from posenet.network.synthetic import synthetic_box_batch

SMALL = dict(image_height=48, image_width=64, n_points=1024, resnet_width=8, psp_channels=32,
             rgb_decoder_channels=(16, 8, 8), randla_d_out=(8, 8, 16, 16), head_width=16)


def small_batch(B: int, H: int = 48, W: int = 64, N: int = 1024, seed: int = 0) -> dict[str, torch.Tensor]:
    return synthetic_box_batch(B, H, W, N, n_objects=2, seed=seed)


def test_presets_and_parameter_counts() -> None:
    full = FFB6DConfig.full()
    assert (full.image_width, full.image_height, full.n_points) == (640, 480, 12800)
    assert full.resnet_blocks == (3, 4, 6, 3) and full.randla_d_out == (32, 64, 128, 256)
    n_full = FFB6D(full).num_parameters()
    # FFB6D reports 33.8 M parameters (YCB, 22 classes); ours with 7 classes is the same size.
    assert abs(n_full - 33.8e6) < 0.02 * 33.8e6
    tiny = FFB6DConfig.tiny()
    assert (tiny.image_width, tiny.image_height) == (160, 120) and 1024 <= tiny.n_points <= 2048
    assert FFB6D(tiny).num_parameters() < 2e6
    assert FFB6DConfig.tiny(n_points=1024).n_points == 1024


def test_config_round_trip_and_validation() -> None:
    cfg = FFB6DConfig.tiny()
    d = cfg.to_dict()
    assert isinstance(d["resnet_blocks"], list)
    assert FFB6DConfig.from_dict(d) == cfg
    with pytest.raises(ValueError, match="unknown fields"):
        FFB6DConfig.from_dict({**d, "depth": 3})
    with pytest.raises(ValueError, match="n_points"):
        FFB6DConfig(n_points=512)
    with pytest.raises(ValueError, match="resnet_blocks"):
        FFB6DConfig(resnet_blocks=(1, 1, 1))
    with pytest.raises(ValueError, match="randla_d_out"):
        FFB6DConfig(randla_d_out=(8, 16, 32, 33))
    # YAML lists become tuples.
    assert FFB6DConfig(resnet_blocks=[1, 2, 1, 1]).resnet_blocks == (1, 2, 1, 1)


@pytest.mark.parametrize("B", [1, 2])
@pytest.mark.parametrize("H,W", [(48, 64), (38, 50)])
def test_forward_shapes(B: int, H: int, W: int) -> None:
    net = FFB6D(FFB6DConfig(**SMALL))
    out = net(small_batch(B, H, W))
    assert set(out) == {"seg_logits", "ctr_offsets", "kp_offsets"}
    assert out["seg_logits"].shape == (B, 7, 1024)
    assert out["ctr_offsets"].shape == (B, 1024, 3)
    assert out["kp_offsets"].shape == (B, 1024, 8, 3)
    assert all(torch.isfinite(v).all() for v in out.values())


def test_samples_are_independent_in_eval_mode() -> None:
    torch.manual_seed(0)
    net = FFB6D(FFB6DConfig(**SMALL))
    batch = small_batch(2, seed=3)
    net.train()
    net(batch)  # populate BN running statistics
    net.eval()
    with torch.no_grad():
        both = net(batch)
        one = net({k: v[1:] for k, v in batch.items()})
    for k in both:
        torch.testing.assert_close(both[k][1:], one[k], atol=1e-5, rtol=1e-4)


def test_input_validation_names_the_field() -> None:
    net = FFB6D(FFB6DConfig(**SMALL))
    batch = small_batch(1)
    with pytest.raises(ValueError, match="'xyz_map'"):
        net({k: v for k, v in batch.items() if k != "xyz_map"})
    bad = dict(batch, choose=batch["choose"].clone())
    bad["choose"][0, 0] = 48 * 64
    with pytest.raises(ValueError, match="'choose'"):
        net(bad)
    bad = dict(batch, cloud=batch["cloud"].clone())
    bad["cloud"][0, 3, 1] = float("nan")
    with pytest.raises(ValueError, match="'cloud' contains NaN"):
        net(bad)
    with pytest.raises(ValueError, match="'cloud' has 512 points"):
        net(dict(batch, cloud=batch["cloud"][:, :512], choose=batch["choose"][:, :512]))
    with pytest.raises(ValueError, match="'rgb'"):
        net(dict(batch, rgb=batch["rgb"][:, :1]))


def test_gradients_reach_every_parameter() -> None:
    net = FFB6D(FFB6DConfig(**SMALL))
    batch = small_batch(2)
    terms = PoseLoss()(net(batch), batch)
    terms["loss"].backward()
    missing = [n for n, p in net.named_parameters() if p.grad is None]
    assert not missing, f"no gradient for {missing[:5]}"
    assert all(torch.isfinite(p.grad).all() for p in net.parameters())


def test_tiny_model_training_reduces_the_loss() -> None:
    """A few Adam steps on one synthetic batch: every loss term goes down."""
    torch.manual_seed(0)
    cfg = FFB6DConfig.tiny(image_height=48, image_width=64, n_points=1024)
    net = FFB6D(cfg)
    batch = synthetic_box_batch(2, 48, 64, 1024, n_objects=2, seed=7)
    loss_fn = PoseLoss()
    opt = torch.optim.Adam(net.parameters(), lr=2e-3)
    history = []
    for _ in range(10):
        terms = loss_fn(net(batch), batch)
        opt.zero_grad()
        terms["loss"].backward()
        opt.step()
        history.append({k: float(v.detach()) for k, v in terms.items()})
    first, last = history[0], history[-1]
    assert last["loss"] < 0.6 * first["loss"], history
    assert last["seg"] < 0.6 * first["seg"], history
    assert last["kp"] < first["kp"] and last["ctr"] < first["ctr"], history


@pytest.mark.slow
def test_tiny_model_overfits_synthetic_frames_end_to_end() -> None:
    """Network + losses + voting together: after fitting a synthetic frame of four boxes,
    voting on the network's own outputs finds every box to within 2 cm and 5 degrees (one
    frame: a second costs twice the time per step and tests nothing more)."""
    import numpy as np

    from data.conventions import split_sRT
    from posenet.voting import VotingConfig, vote_poses

    torch.manual_seed(0)
    net = FFB6D(FFB6DConfig.tiny())
    batch = synthetic_box_batch(1, 120, 160, 2048, n_objects=4, seed=11)
    loss_fn = PoseLoss()
    opt = torch.optim.Adam(net.parameters(), lr=2e-3)
    # Without oneDNN: its convolution backward is several times slower than the native
    # kernels at this input size on a small CPU (as in tests/posenet/test_learning.py).
    with torch.backends.mkldnn.flags(enabled=False):
        for _ in range(200):
            loss = loss_fn(net(batch), batch)["loss"]
            opt.zero_grad()
            loss.backward()
            opt.step()
    net.eval()
    with torch.no_grad():
        out = net(batch)
    assert (out["seg_logits"].argmax(1) == batch["labels"]).float().mean() > 0.99
    results = vote_poses(out, batch["cloud"], VotingConfig())
    for b, dets in enumerate(results):
        assert sorted(d.class_id for d in dets) == sorted(batch["gt_class_ids"][b].tolist())
        for d in dets:
            R, t, _ = split_sRT(d.sRT)
            gts = [split_sRT(batch["gt_sRT"][b, m].double().numpy()) for m in range(4)]
            Rg, tg, _ = min(gts, key=lambda g: np.linalg.norm(g[1] - t))
            assert np.linalg.norm(t - tg) < 0.02
            assert np.degrees(np.arccos(np.clip((np.trace(R.T @ Rg) - 1) / 2, -1, 1))) < 5.0
