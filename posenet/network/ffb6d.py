"""FFB6D (He et al., CVPR 2021) adapted to category-level pose: FFB6D-8OBB.

An RGB branch (ResNet-34-style encoder + PSP decoder) and a point branch (RandLA-Net) run
side by side and exchange features at the 4 encoder and 3 decoder stages through
:class:`~posenet.network.fusion.BidirectionalFusion`. The final per-point features (point
features concatenated with the full-resolution image features at each point's pixel) feed
three heads: semantic class, centre offset and the offsets to the 8 corners of the object's
oriented bounding box (the thesis's keypoints, NOCS corner order).

Stage layout (strides of the image features; point levels ``N / 4^i``):

====================  ==================  ======================
stage                 image (stride)      points (level)
====================  ==================  ======================
encoder 0             layer1 (4)          block 0 -> level 1
encoder 1             layer2 (8)          block 1 -> level 2
encoder 2             layer3+layer4 (8)   block 2 -> level 3
encoder 3             pyramid pooling (8) block 3 -> level 4
decoder 0             up (4)              decoder 0 @ level 3
decoder 1             up (2)              decoder 1 @ level 2
decoder 2             1x1 refine (2)      decoder 2 @ level 1
final (no fusion)     up (1)              decoder 3 @ level 0
====================  ==================  ======================

All neighbour indices are computed in ``forward`` from ``cloud`` and ``xyz_map``.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import asdict, dataclass, fields

import torch
from torch import nn

from posenet.network.fusion import BidirectionalFusion, fusion_links
from posenet.network.heads import PoseHeads
from posenet.network.neighbors import DEFAULT_CHUNK_ELEMENTS, build_point_pyramid, level_sizes
from posenet.network.psp import PSPDecoder, PyramidPooling
from posenet.network.randla import RandLANet, max_pool_neighbors, nearest_upsample
from posenet.network.resnet import ResNetEncoder

ENCODER_STRIDES = (4, 8, 8, 8)
DECODER_STRIDES = (4, 2, 2)
IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)
CLOUD_CHANNELS = 9  # xyz (m), rgb in [0, 1], unit normal


@dataclass
class FFB6DConfig:
    """Sizes of the FFB6D-8OBB network; :meth:`full` is FFB6D's, :meth:`tiny` trains on a CPU.

    Attributes:
        num_classes: segmentation classes including background (NOCS: 7).
        image_height, image_width: image size the data module and predictor produce (the
            network itself accepts any size).
        n_points: points sampled per frame (FFB6D: 12800 = 640 * 480 / 24).
        resnet_width: channels of the first ResNet stage (64 = ResNet-34); stages use
            w, 2w, 4w, 8w.
        resnet_blocks: residual blocks per stage ((3, 4, 6, 3) = ResNet-34).
        psp_channels: output channels of the pyramid pooling module.
        psp_bins: pyramid pooling grid sizes.
        rgb_decoder_channels: the three fused decoder stages' widths.
        randla_stem_channels: width of the point stem (per-point 1x1 conv on the 9 inputs).
        randla_d_out: RandLA-Net layer widths (block outputs are twice these).
        k_neighbors: neighbours per point in RandLA-Net and for pixel -> point fusion.
        sub_sampling_ratio: random sub-sampling factor between point levels.
        head_width, head_layers: the heads' shared MLP (FFB6D: 3 layers of 128).
        num_keypoints: voted keypoints per object (8 box corners).
        psp_dropout, decoder_dropout: channel dropout after pyramid pooling / decoder stages.
        knn_chunk_elements: memory bound of the neighbour search (distances held at once).
    """

    num_classes: int = 7
    image_height: int = 480
    image_width: int = 640
    n_points: int = 12800
    resnet_width: int = 64
    resnet_blocks: tuple[int, int, int, int] = (3, 4, 6, 3)
    psp_channels: int = 1024
    psp_bins: tuple[int, ...] = (1, 2, 3, 6)
    rgb_decoder_channels: tuple[int, int, int] = (256, 64, 64)
    randla_stem_channels: int = 8
    randla_d_out: tuple[int, int, int, int] = (32, 64, 128, 256)
    k_neighbors: int = 16
    sub_sampling_ratio: int = 4
    head_width: int = 128
    head_layers: int = 3
    num_keypoints: int = 8
    psp_dropout: float = 0.3
    decoder_dropout: float = 0.15
    knn_chunk_elements: int = DEFAULT_CHUNK_ELEMENTS

    def __post_init__(self) -> None:
        for name in ("resnet_blocks", "psp_bins", "rgb_decoder_channels", "randla_d_out"):
            setattr(self, name, tuple(int(v) for v in getattr(self, name)))

        def need(cond: bool, msg: str) -> None:
            if not cond:
                raise ValueError(f"FFB6DConfig: {msg}")

        need(self.num_classes >= 2, f"num_classes must be >= 2 (background + 1), got {self.num_classes}")
        need(self.image_height >= 8 and self.image_width >= 8, f"image size {self.image_width}x{self.image_height} too small")
        need(len(self.resnet_blocks) == 4 and min(self.resnet_blocks) >= 1, f"resnet_blocks must be 4 counts >= 1, got {self.resnet_blocks}")
        need(len(self.randla_d_out) == 4, f"randla_d_out must have 4 widths (one per fusion stage), got {self.randla_d_out}")
        need(all(d >= 2 and d % 2 == 0 for d in self.randla_d_out), f"randla_d_out must be even widths, got {self.randla_d_out}")
        need(len(self.rgb_decoder_channels) == 3, f"rgb_decoder_channels must have 3 widths, got {self.rgb_decoder_channels}")
        need(self.resnet_width >= 1 and self.psp_channels >= 1 and self.head_width >= 1, "widths must be positive")
        need(self.k_neighbors >= 1 and self.sub_sampling_ratio >= 2, f"need k_neighbors >= 1 and sub_sampling_ratio >= 2, got {self.k_neighbors}, {self.sub_sampling_ratio}")
        need(self.num_keypoints >= 1, f"num_keypoints must be positive, got {self.num_keypoints}")
        need(0 <= self.psp_dropout < 1 and 0 <= self.decoder_dropout < 1, "dropout must be in [0, 1)")
        sizes = level_sizes(self.n_points, 4, self.sub_sampling_ratio)
        need(
            sizes[3] >= self.k_neighbors and sizes[4] >= 1,
            f"n_points={self.n_points} gives point levels {sizes}; levels 0..3 need >= k_neighbors="
            f"{self.k_neighbors} points (n_points >= {self.k_neighbors * self.sub_sampling_ratio ** 3})",
        )

    @classmethod
    def full(cls, **overrides) -> FFB6DConfig:
        """FFB6D's sizes: ResNet-34, PSP 1024, RandLA 32/64/128/256, 640x480, 12800 points."""
        return cls(**overrides)

    @classmethod
    def tiny(cls, **overrides) -> FFB6DConfig:
        """A narrow model for laptop CPUs: 160x120 image, 2048 points, one block per stage."""
        base = dict(
            image_height=120,
            image_width=160,
            n_points=2048,
            resnet_width=16,
            resnet_blocks=(1, 1, 1, 1),
            psp_channels=128,
            rgb_decoder_channels=(64, 32, 32),
            randla_d_out=(16, 32, 64, 128),
            head_width=64,
            psp_dropout=0.1,
            decoder_dropout=0.0,
        )
        base.update(overrides)
        return cls(**base)

    def to_dict(self) -> dict:
        """Plain-JSON form (tuples as lists), e.g. for an exported bundle."""
        return {k: list(v) if isinstance(v, tuple) else v for k, v in asdict(self).items()}

    @classmethod
    def from_dict(cls, d: Mapping) -> FFB6DConfig:
        """Inverse of :meth:`to_dict`; unknown keys are an error naming them."""
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(d) - known)
        if unknown:
            raise ValueError(f"FFB6DConfig: unknown fields {unknown}")
        return cls(**dict(d))


class FFB6D(nn.Module):
    """The FFB6D-8OBB network. ``forward(batch)`` with the data module's batch keys:

    * ``rgb`` (B, 3, H, W) float in [0, 1] (normalised here with ImageNet statistics);
    * ``xyz_map`` (B, 3, H, W) camera-frame metres back-projected from depth, 0 where invalid;
    * ``cloud`` (B, N, 9): xyz (m), rgb [0, 1], unit normals, randomly ordered;
    * ``choose`` (B, N) int64: flat pixel index ``v * W + u`` of each point.

    Returns ``seg_logits`` (B, num_classes, N), ``ctr_offsets`` (B, N, 3) and
    ``kp_offsets`` (B, N, num_keypoints, 3), offsets being point minus target (metres).
    """

    def __init__(self, config: FFB6DConfig | None = None) -> None:
        super().__init__()
        cfg = config or FFB6DConfig()
        self.config = cfg
        self.register_buffer("rgb_mean", torch.tensor(IMAGENET_MEAN).view(1, 3, 1, 1), persistent=False)
        self.register_buffer("rgb_std", torch.tensor(IMAGENET_STD).view(1, 3, 1, 1), persistent=False)

        self.rgb_encoder = ResNetEncoder(cfg.resnet_width, cfg.resnet_blocks)
        w_ch = self.rgb_encoder.stage_channels
        self.psp = PyramidPooling(w_ch[3], cfg.psp_channels, cfg.psp_bins)
        self.psp_drop = nn.Dropout2d(cfg.psp_dropout) if cfg.psp_dropout > 0 else nn.Identity()
        self.rgb_decoder = PSPDecoder(cfg.psp_channels, cfg.rgb_decoder_channels, cfg.decoder_dropout)
        self.points = RandLANet(CLOUD_CHANNELS, cfg.randla_stem_channels, cfg.randla_d_out)

        rgb_enc_ch = (w_ch[0], w_ch[1], w_ch[3], cfg.psp_channels)
        pt_enc_ch = self.points.encoder_channels
        self.encoder_fusion = nn.ModuleList(BidirectionalFusion(r, p) for r, p in zip(rgb_enc_ch, pt_enc_ch, strict=True))
        rgb_dec_ch = self.rgb_decoder.out_channels[:3]
        pt_dec_ch = self.points.decoder_channels[:3]
        self.decoder_fusion = nn.ModuleList(BidirectionalFusion(r, p) for r, p in zip(rgb_dec_ch, pt_dec_ch, strict=True))

        feat_ch = self.points.decoder_channels[3] + self.rgb_decoder.out_channels[3]
        self.heads = PoseHeads(feat_ch, cfg.num_classes, cfg.num_keypoints, cfg.head_width, cfg.head_layers)

    def num_parameters(self) -> int:
        return sum(p.numel() for p in self.parameters())

    def _rgb_encoder_stage(self, i: int, x: torch.Tensor) -> torch.Tensor:
        e = self.rgb_encoder
        if i == 0:
            return e.layer1(x)
        if i == 1:
            return e.layer2(x)
        if i == 2:
            return e.layer4(e.layer3(x))
        return self.psp_drop(self.psp(x))

    def forward(self, batch: Mapping[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        rgb, xyz_map, cloud, choose = check_inputs(batch, self.config)
        cfg = self.config
        B, _, H, W = rgb.shape
        L = self.points.num_layers
        with torch.no_grad():
            pyr = build_point_pyramid(cloud[..., :3], L, cfg.sub_sampling_ratio, cfg.k_neighbors, cfg.knn_chunk_elements)
            enc_links = [
                fusion_links(xyz_map, s, pyr.xyz[i + 1], cfg.k_neighbors, cfg.knn_chunk_elements)
                for i, s in enumerate(ENCODER_STRIDES)
            ]
            dec_links = [
                fusion_links(xyz_map, s, pyr.xyz[L - 1 - j], cfg.k_neighbors, cfg.knn_chunk_elements)
                for j, s in enumerate(DECODER_STRIDES)
            ]

        x = self.rgb_encoder.stem((rgb - self.rgb_mean) / self.rgb_std)
        p = self.points.stem(cloud.transpose(1, 2))
        skips = []
        for i in range(L):
            x0 = self._rgb_encoder_stage(i, x)
            f_enc = self.points.encoder[i](p, pyr.xyz[i], pyr.neighbors[i])
            if i == 0:
                skips.append(f_enc)
            p0 = max_pool_neighbors(f_enc, pyr.pool[i])
            x, p = self.encoder_fusion[i](x0, p0, enc_links[i])
            skips.append(p)

        for j, s in enumerate(DECODER_STRIDES):
            x0 = self.rgb_decoder.stage(j, x, (math.ceil(H / s), math.ceil(W / s)))
            level = L - 1 - j
            p0 = self.points.decoder[j](torch.cat([skips[level], nearest_upsample(p, pyr.upsample[level])], dim=1))
            x, p = self.decoder_fusion[j](x0, p0, dec_links[j])

        x = self.rgb_decoder.stage(3, x, (H, W))
        p = self.points.decoder[L - 1](torch.cat([skips[0], nearest_upsample(p, pyr.upsample[0])], dim=1))
        C = x.shape[1]
        rgb_at_points = x.flatten(2).gather(2, choose[:, None, :].expand(B, C, choose.shape[1]))
        return self.heads(torch.cat([p, rgb_at_points], dim=1))


def check_inputs(
    batch: Mapping[str, torch.Tensor], config: FFB6DConfig
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """The network's four inputs from a batch, validated; ``ValueError`` naming the field."""
    for key in ("rgb", "xyz_map", "cloud", "choose"):
        if key not in batch:
            raise ValueError(f"FFB6D: batch has no {key!r} (keys: {sorted(batch)})")
        if not isinstance(batch[key], torch.Tensor):
            raise ValueError(f"FFB6D: batch[{key!r}] must be a tensor, got {type(batch[key]).__name__}")
    rgb, xyz_map, cloud, choose = batch["rgb"], batch["xyz_map"], batch["cloud"], batch["choose"]
    if rgb.ndim != 4 or rgb.shape[1] != 3:
        raise ValueError(f"FFB6D: 'rgb' must be (B, 3, H, W), got {tuple(rgb.shape)}")
    B, _, H, W = rgb.shape
    if tuple(xyz_map.shape) != (B, 3, H, W):
        raise ValueError(f"FFB6D: 'xyz_map' must be {(B, 3, H, W)} like 'rgb', got {tuple(xyz_map.shape)}")
    if cloud.ndim != 3 or cloud.shape[0] != B or cloud.shape[2] != CLOUD_CHANNELS:
        raise ValueError(f"FFB6D: 'cloud' must be (B={B}, N, {CLOUD_CHANNELS}), got {tuple(cloud.shape)}")
    N = cloud.shape[1]
    if tuple(choose.shape) != (B, N):
        raise ValueError(f"FFB6D: 'choose' must be (B, N) = {(B, N)}, got {tuple(choose.shape)}")
    if choose.dtype not in (torch.int64, torch.int32):
        raise ValueError(f"FFB6D: 'choose' must be int64 pixel indices, got {choose.dtype}")
    sizes = level_sizes(N, 4, config.sub_sampling_ratio)
    if sizes[3] < config.k_neighbors or sizes[4] < 1:
        raise ValueError(
            f"FFB6D: 'cloud' has {N} points, too few for 4 levels (sizes {sizes}) with k={config.k_neighbors}"
        )
    for key, t in (("rgb", rgb), ("xyz_map", xyz_map), ("cloud", cloud)):
        if not t.is_floating_point():
            raise ValueError(f"FFB6D: {key!r} must be floating point, got {t.dtype}")
        if not bool(torch.isfinite(t).all()):
            raise ValueError(f"FFB6D: {key!r} contains NaN or inf")
    if N and (int(choose.min()) < 0 or int(choose.max()) >= H * W):
        raise ValueError(
            f"FFB6D: 'choose' holds pixel indices outside [0, {H * W}) (H={H}, W={W}): "
            f"min {int(choose.min())}, max {int(choose.max())}"
        )
    return rgb, xyz_map, cloud, choose.long()
