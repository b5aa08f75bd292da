"""Shapes over batch sizes and reference values for the network's blocks."""

from __future__ import annotations

import math

import pytest
import torch

from posenet.network.heads import PoseHeads
from posenet.network.neighbors import build_point_pyramid
from posenet.network.psp import PSPDecoder, PyramidPooling
from posenet.network.randla import (
    AttentivePooling,
    DilatedResidualBlock,
    RandLANet,
    max_pool_neighbors,
    nearest_upsample,
    relative_position_encoding,
)
from posenet.network.resnet import BasicBlock, ResNetEncoder


@pytest.mark.parametrize("B", [1, 2, 3])
@pytest.mark.parametrize("H,W", [(64, 96), (50, 70)])
def test_resnet_encoder_shapes(B: int, H: int, W: int) -> None:
    enc = ResNetEncoder(width=8, blocks=(2, 1, 1, 1))
    feats = enc(torch.randn(B, 3, H, W))
    assert enc.stage_channels == (8, 16, 32, 64)
    for f, c, s in zip(feats, enc.stage_channels, (4, 8, 8, 8), strict=True):
        assert f.shape == (B, c, math.ceil(H / s), math.ceil(W / s))


def test_resnet34_parameter_count() -> None:
    """Our ResNet-34 trunk has torchvision's resnet34 conv/BN parameter count (21.28 M
    without the classifier: 21,797,672 - 513,000)."""
    enc = ResNetEncoder(width=64, blocks=(3, 4, 6, 3))
    assert sum(p.numel() for p in enc.parameters()) == 21_797_672 - 513_000


def test_basic_block_starts_as_identity_on_non_negative_input() -> None:
    """ResNetEncoder zero-initialises the last BN (``bn2``) of every residual branch, so each
    fresh block with an identity shortcut returns its input unchanged when that input is
    non-negative (the final ReLU keeps it), in training and in eval mode alike."""
    torch.manual_seed(0)
    enc = ResNetEncoder(width=4, blocks=(2, 2, 3, 2))
    identity_blocks = [b for layer in (enc.layer1, enc.layer2, enc.layer3, enc.layer4) for b in layer
                       if isinstance(b.shortcut, torch.nn.Identity)]
    assert len(identity_blocks) == 6  # every block but the first of stages 2-4 (they change the width)
    for blk in identity_blocks:
        assert torch.count_nonzero(blk.bn2.weight) == 0
        c = blk.conv1.in_channels
        # zeros, small and large values, a spatially varying map
        x = torch.cat([torch.zeros(1, c, 9, 11), 5.0 * torch.rand(2, c, 9, 11)])
        x[1, :, 3:6, 4:8] = 100.0
        for train in (True, False):
            blk.train(train)
            torch.testing.assert_close(blk(x.clone()), x, rtol=0.0, atol=1e-6)
    # Whole stages made of such blocks are the identity too.
    enc.eval()
    x = torch.rand(2, 4, 9, 11)
    torch.testing.assert_close(enc.layer1(x), x, rtol=0.0, atol=1e-6)
    # The property comes from the encoder's init: a bare BasicBlock (bn2 weight 1) is not the
    # identity, and negative input is clipped by the final ReLU.
    bare = BasicBlock(4, 4).eval()
    assert not torch.allclose(bare(x), x, atol=1e-3)
    neg = -torch.rand(1, 4, 9, 11) - 0.1
    torch.testing.assert_close(enc.layer1[0](neg), torch.zeros_like(neg))


@pytest.mark.parametrize("B", [1, 2])
def test_pyramid_pooling_and_decoder_shapes(B: int) -> None:
    psp = PyramidPooling(16, 24, bins=(1, 2, 3, 6))
    x = torch.randn(B, 16, 8, 10)
    y = psp(x)
    assert y.shape == (B, 24, 8, 10)
    dec = PSPDecoder(24, (12, 8, 6), dropout=0.1)
    H, W = 60, 78
    sizes = [(math.ceil(H / 4), math.ceil(W / 4)), (30, 39), (30, 39), (H, W)]
    z = y
    for i, size in enumerate(sizes):
        z = dec.stage(i, z, size)
        assert z.shape == (B, dec.out_channels[i], *size)
    with pytest.raises(IndexError):
        dec.stage(4, z, (H, W))


def test_pyramid_pooling_sees_global_context() -> None:
    """Changing one corner pixel changes the output at the opposite corner (bin 1)."""
    torch.manual_seed(0)
    psp = PyramidPooling(4, 4).eval()
    x = torch.randn(1, 4, 12, 12)
    x2 = x.clone()
    x2[0, :, 0, 0] += 10.0
    with torch.no_grad():
        assert not torch.allclose(psp(x)[0, :, -1, -1], psp(x2)[0, :, -1, -1])


def test_relative_position_encoding_values() -> None:
    xyz = torch.tensor([[[0.0, 0.0, 1.0], [0.3, 0.4, 1.0], [1.0, 0.0, 1.0]]])
    nbr = torch.tensor([[[0, 1], [1, 0], [2, 1]]])
    enc = relative_position_encoding(xyz, nbr)  # (1, 10, 3, 2)
    assert enc.shape == (1, 10, 3, 2)
    # Point 0, neighbour 1: distance 0.5, offset centre - neighbour = (-0.3, -0.4, 0).
    torch.testing.assert_close(enc[0, :, 0, 1], torch.tensor([0.5, -0.3, -0.4, 0.0, 0.0, 0.0, 1.0, 0.3, 0.4, 1.0]))
    assert enc[0, 0, 0, 0] == 0.0  # self


def test_attentive_pooling_is_a_convex_combination_before_the_mlp() -> None:
    ap = AttentivePooling(3, 3)
    f = torch.randn(2, 3, 5, 4)
    w = torch.softmax(ap.score(f), dim=-1)
    assert torch.allclose(w.sum(-1), torch.ones(2, 3, 5))
    ap.eval()
    torch.testing.assert_close(ap(f), ap.mlp((f * w).sum(-1)))


def test_pool_and_upsample_match_loops() -> None:
    g = torch.Generator().manual_seed(0)
    f = torch.randn(2, 3, 12, generator=g)
    idx = torch.randint(0, 12, (2, 5, 4), generator=g)
    pooled = max_pool_neighbors(f, idx)
    up = nearest_upsample(f, idx[..., :1])
    for b in range(2):
        for q in range(5):
            torch.testing.assert_close(pooled[b, :, q], f[b][:, idx[b, q]].max(1).values)
            torch.testing.assert_close(up[b, :, q], f[b, :, idx[b, q, 0]])


@pytest.mark.parametrize("B", [1, 2, 3])
def test_randla_shapes(B: int) -> None:
    N = 1024
    xyz = torch.rand(B, N, 3)
    pyr = build_point_pyramid(xyz, num_layers=4, ratio=4, k=16)
    net = RandLANet(in_channels=9, stem_channels=8, d_out=(8, 16, 32, 64))
    assert net.encoder_channels == (16, 32, 64, 128)
    assert net.decoder_channels == (64, 32, 16, 16)
    blk = net.encoder[0]
    assert isinstance(blk, DilatedResidualBlock)
    f0 = blk(net.stem(torch.randn(B, 9, N)), pyr.xyz[0], pyr.neighbors[0])
    assert f0.shape == (B, 16, N)
    out = net(torch.randn(B, 9, N), pyr)
    assert out.shape == (B, 16, N)
    with pytest.raises(ValueError, match="even"):
        DilatedResidualBlock(4, 5)


def test_randla_is_invariant_to_neighbour_order() -> None:
    """Attentive pooling and max pooling are symmetric functions of the neighbourhood."""
    torch.manual_seed(0)
    xyz = torch.rand(1, 256, 3)
    pyr = build_point_pyramid(xyz, num_layers=4, ratio=4, k=4)
    net = RandLANet(9, 8, (4, 8, 8, 8)).eval()
    feats = torch.randn(1, 9, 256)
    with torch.no_grad():
        ref = net(feats, pyr)
        perm = torch.randperm(4)
        pyr.neighbors = [n[..., perm] for n in pyr.neighbors]
        pyr.pool = [p[..., perm] for p in pyr.pool]
        torch.testing.assert_close(net(feats, pyr), ref, atol=1e-5, rtol=1e-5)


@pytest.mark.parametrize("B", [1, 2])
def test_heads_shapes(B: int) -> None:
    heads = PoseHeads(20, num_classes=7, num_keypoints=8, width=16, layers=3)
    out = heads(torch.randn(B, 20, 50))
    assert out["seg_logits"].shape == (B, 7, 50)
    assert out["ctr_offsets"].shape == (B, 50, 3)
    assert out["kp_offsets"].shape == (B, 50, 8, 3)


def test_heads_keypoint_layout() -> None:
    """kp_offsets[b, n, k, :] are channels 3k..3k+2 of the keypoint head at point n."""
    heads = PoseHeads(4, num_classes=2, num_keypoints=8, width=4, layers=1).eval()
    x = torch.randn(1, 4, 6)
    with torch.no_grad():
        raw = heads.kp(x)  # (1, 24, 6)
        out = heads(x)["kp_offsets"]
    torch.testing.assert_close(out[0, 5, 3], raw[0, 9:12, 5])
