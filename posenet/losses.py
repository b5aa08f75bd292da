"""Training losses of FFB6D-8OBB: focal segmentation loss and masked L1 offset losses.

FFB6D's objective is ``2 * focal(seg) + L1(keypoint offsets) + L1(centre offsets)``, the
offset terms restricted to foreground points (label > 0). The focal loss optionally
weights classes (``alpha``), the class-imbalance weighting the thesis proposes (4.1);
:func:`inverse_frequency_weights` computes such weights from label counts.

Shapes follow the network: logits (B, C, N), labels (B, N), offsets (B, N, 3) or
(B, N, K, 3), metres.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import torch
import torch.nn.functional as F
from torch import nn


def focal_loss(
    logits: torch.Tensor,
    labels: torch.Tensor,
    gamma: float = 2.0,
    alpha: torch.Tensor | Sequence[float] | None = None,
    reduction: str = "mean",
) -> torch.Tensor:
    """Focal loss ``-alpha_y (1 - p_y)^gamma log p_y`` (Lin et al. 2017) per point.

    Args:
        logits: (B, C, N) unnormalised class scores (or (M, C)).
        labels: (B, N) (or (M,)) class ids in ``[0, C)``.
        gamma: focusing parameter; 0 gives (weighted) cross-entropy.
        alpha: optional (C,) per-class weights.
        reduction: "mean" over points (as FFB6D), "sum" or "none".

    Unlike FFB6D's implementation, the modulating factor is differentiated too (the
    textbook focal loss), so the gradient is that of the stated function.
    """
    if logits.ndim == 2:
        logits = logits.T[None]
        labels = labels[None]
    if logits.ndim != 3 or labels.shape != (logits.shape[0], logits.shape[2]):
        raise ValueError(f"focal_loss: logits (B, C, N) and labels (B, N) expected, got {tuple(logits.shape)}, {tuple(labels.shape)}")
    C = logits.shape[1]
    labels = labels.long()
    if labels.numel() and (int(labels.min()) < 0 or int(labels.max()) >= C):
        raise ValueError(f"focal_loss: labels must be in [0, {C}), got range [{int(labels.min())}, {int(labels.max())}]")
    logp = F.log_softmax(logits, dim=1)
    logp_y = logp.gather(1, labels[:, None, :])[:, 0]  # (B, N)
    p_y = logp_y.exp()
    loss = -((1.0 - p_y).clamp_min(0.0) ** gamma) * logp_y
    if alpha is not None:
        a = torch.as_tensor(alpha, dtype=logits.dtype, device=logits.device)
        if a.shape != (C,):
            raise ValueError(f"focal_loss: alpha must have one weight per class ({C}), got shape {tuple(a.shape)}")
        loss = loss * a[labels]
    if reduction == "mean":
        return loss.mean()
    if reduction == "sum":
        return loss.sum()
    if reduction == "none":
        return loss
    raise ValueError(f"focal_loss: reduction must be mean, sum or none, got {reduction!r}")


def class_counts(labels: torch.Tensor, num_classes: int) -> torch.Tensor:
    """Points per class (num_classes,) int64 of a label tensor of any shape."""
    labels = labels.reshape(-1).long()
    if labels.numel() and (int(labels.min()) < 0 or int(labels.max()) >= num_classes):
        raise ValueError(f"class_counts: labels outside [0, {num_classes})")
    return torch.bincount(labels, minlength=num_classes)


def inverse_frequency_weights(counts: torch.Tensor | Sequence[int], power: float = 1.0) -> torch.Tensor:
    """Per-class weights ``w_c ~ frequency_c^-power`` (float32, (C,)).

    Normalised so that the expected weight of a point is 1 (``sum_c f_c w_c = 1``), which
    keeps the loss on the scale of the unweighted one. ``power`` 1 is plain inverse
    frequency, 0.5 a milder inverse square root. Classes never seen (count 0) get the
    largest weight of the seen ones (they are at least as rare). Raises ``ValueError`` when
    every count is zero or any is negative.
    """
    c = torch.as_tensor(counts, dtype=torch.float64).reshape(-1)
    if bool((c < 0).any()):
        raise ValueError(f"inverse_frequency_weights: negative count in {c.tolist()}")
    total = float(c.sum())
    if total <= 0:
        raise ValueError("inverse_frequency_weights: all class counts are zero")
    f = c / total
    seen = f > 0
    w = torch.zeros_like(f)
    w[seen] = f[seen] ** (-power)
    w = w / (f * w).sum()
    w[~seen] = w[seen].max()
    return w.float()


def offset_l1_loss(pred: torch.Tensor, target: torch.Tensor, labels: torch.Tensor, eps: float = 1e-3) -> torch.Tensor:
    """FFB6D's masked L1 on per-point offsets.

    ``pred``, ``target``: (B, N, 3) or (B, N, K, 3); ``labels`` (B, N), foreground where
    > 0. Per sample (and keypoint): the sum over foreground points of ``|pred - target|``
    (summed over x, y, z) divided by the number of foreground points (+ ``eps``, so a
    sample without foreground contributes 0); then the mean over keypoints and samples.
    Metres.
    """
    if pred.shape != target.shape:
        raise ValueError(f"offset_l1_loss: pred {tuple(pred.shape)} and target {tuple(target.shape)} differ")
    if pred.ndim == 3:
        pred, target = pred[:, :, None], target[:, :, None]
    if pred.ndim != 4 or pred.shape[-1] != 3 or labels.shape != pred.shape[:2]:
        raise ValueError(f"offset_l1_loss: expected (B, N[, K], 3) offsets and (B, N) labels, got {tuple(pred.shape)}, {tuple(labels.shape)}")
    fg = (labels > 0).to(pred.dtype)  # (B, N)
    l1 = (pred - target).abs().sum(-1)  # (B, N, K)
    per_sample = (l1 * fg[..., None]).sum(1) / (fg.sum(1, keepdim=True) + eps)  # (B, K)
    return per_sample.mean()


class PoseLoss(nn.Module):
    """``seg_weight * focal + kp_weight * L1(kp) + ctr_weight * L1(ctr)`` (FFB6D: 2, 1, 1).

    ``forward(outputs, batch)`` takes the network outputs (``seg_logits``, ``kp_offsets``,
    ``ctr_offsets``) and the batch targets (``labels``, ``kp_offsets``, ``ctr_offsets``)
    and returns ``{"loss": total, "seg": focal, "kp": L1, "ctr": L1}`` (unweighted terms).
    ``class_weights`` (C,) are the focal loss's ``alpha``; None for none.
    """

    def __init__(
        self,
        seg_weight: float = 2.0,
        kp_weight: float = 1.0,
        ctr_weight: float = 1.0,
        gamma: float = 2.0,
        class_weights: Sequence[float] | None = None,
    ) -> None:
        super().__init__()
        for name, v in (("seg_weight", seg_weight), ("kp_weight", kp_weight), ("ctr_weight", ctr_weight), ("gamma", gamma)):
            if not v >= 0:
                raise ValueError(f"PoseLoss: {name} must be >= 0, got {v}")
        self.seg_weight, self.kp_weight, self.ctr_weight, self.gamma = seg_weight, kp_weight, ctr_weight, gamma
        if class_weights is not None:
            cw = torch.as_tensor(class_weights, dtype=torch.float32)
            if cw.ndim != 1 or bool((cw < 0).any()):
                raise ValueError(f"PoseLoss: class_weights must be a non-negative (C,) list, got {class_weights}")
            self.register_buffer("class_weights", cw)
        else:
            self.class_weights = None

    def forward(self, outputs: Mapping[str, torch.Tensor], batch: Mapping[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        for key in ("labels", "kp_offsets", "ctr_offsets"):
            if key not in batch:
                raise ValueError(f"PoseLoss: batch has no target {key!r}")
        labels = batch["labels"]
        seg = focal_loss(outputs["seg_logits"], labels, self.gamma, self.class_weights)
        kp = offset_l1_loss(outputs["kp_offsets"], batch["kp_offsets"].to(outputs["kp_offsets"].dtype), labels)
        ctr = offset_l1_loss(outputs["ctr_offsets"], batch["ctr_offsets"].to(outputs["ctr_offsets"].dtype), labels)
        total = self.seg_weight * seg + self.kp_weight * kp + self.ctr_weight * ctr
        return {"loss": total, "seg": seg, "kp": kp, "ctr": ctr}
