"""Small shared building blocks: 1x1 / kxk convolution + batch norm + activation."""

from __future__ import annotations

from torch import nn


def conv_bn_act(
    in_channels: int,
    out_channels: int,
    dims: int = 2,
    kernel_size: int = 1,
    activation: str | None = "relu",
    padding: int | None = None,
    dilation: int = 1,
) -> nn.Sequential:
    """``Conv{dims}d`` (no bias: the norm has one) + ``BatchNorm{dims}d`` + activation.

    ``dims`` 1 for per-point features (B, C, N), 2 for images (B, C, H, W) and for
    neighbourhood tensors (B, C, N, K). ``activation``: "relu", "leaky" (slope 0.2, as
    RandLA-Net), "prelu" or None.
    """
    conv_cls = {1: nn.Conv1d, 2: nn.Conv2d}[dims]
    bn_cls = {1: nn.BatchNorm1d, 2: nn.BatchNorm2d}[dims]
    if padding is None:
        padding = dilation * (kernel_size // 2)
    layers: list[nn.Module] = [
        conv_cls(in_channels, out_channels, kernel_size, padding=padding, dilation=dilation, bias=False),
        bn_cls(out_channels),
    ]
    if activation == "relu":
        layers.append(nn.ReLU(inplace=True))
    elif activation == "leaky":
        layers.append(nn.LeakyReLU(0.2, inplace=True))
    elif activation == "prelu":
        layers.append(nn.PReLU(out_channels))
    elif activation is not None:
        raise ValueError(f"unknown activation {activation!r}; expected relu, leaky, prelu or None")
    return nn.Sequential(*layers)
