"""Focal and masked-L1 losses: hand-computed values, reductions, weights, gradients."""

from __future__ import annotations

import math

import pytest
import torch

from posenet.losses import PoseLoss, class_counts, focal_loss, inverse_frequency_weights, offset_l1_loss


def test_focal_loss_hand_values() -> None:
    # Two points, two classes. Logits (0, 0): p = 1/2 for either label.
    # Logits (ln 3, 0): p(class 0) = 3/4.
    logits = torch.tensor([[[0.0, math.log(3.0)], [0.0, 0.0]]])  # (B=1, C=2, N=2)
    labels = torch.tensor([[1, 0]])
    l_a = -(0.5**2) * math.log(0.5)  # point 0, label 1, p = 1/2
    l_b = -(0.25**2) * math.log(0.75)  # point 1, label 0, p = 3/4
    per = focal_loss(logits, labels, gamma=2.0, reduction="none")
    torch.testing.assert_close(per, torch.tensor([[l_a, l_b]]))
    assert focal_loss(logits, labels).item() == pytest.approx((l_a + l_b) / 2)
    assert focal_loss(logits, labels, reduction="sum").item() == pytest.approx(l_a + l_b)
    alpha = [0.2, 3.0]
    assert focal_loss(logits, labels, alpha=alpha).item() == pytest.approx((3.0 * l_a + 0.2 * l_b) / 2)


def test_focal_gamma_zero_is_cross_entropy_and_confident_points_are_down_weighted() -> None:
    g = torch.Generator().manual_seed(0)
    logits = torch.randn(3, 5, 40, generator=g)
    labels = torch.randint(0, 5, (3, 40), generator=g)
    ce = torch.nn.functional.cross_entropy(logits, labels)
    torch.testing.assert_close(focal_loss(logits, labels, gamma=0.0), ce)
    w = torch.rand(5, generator=g)
    ce_w = torch.nn.functional.cross_entropy(logits, labels, weight=w, reduction="none").mean()
    torch.testing.assert_close(focal_loss(logits, labels, gamma=0.0, alpha=w), ce_w)
    assert focal_loss(logits, labels, gamma=2.0) < ce
    # (M, C) input is accepted as well.
    torch.testing.assert_close(focal_loss(logits[0].T, labels[0]), focal_loss(logits[:1], labels[:1]))


def test_focal_loss_gradcheck() -> None:
    g = torch.Generator().manual_seed(1)
    logits = torch.randn(2, 4, 6, dtype=torch.float64, generator=g, requires_grad=True)
    labels = torch.randint(0, 4, (2, 6), generator=g)
    alpha = torch.tensor([0.5, 1.0, 2.0, 0.1], dtype=torch.float64)
    assert torch.autograd.gradcheck(lambda x: focal_loss(x, labels, 2.0, alpha), (logits,))
    assert torch.autograd.gradcheck(lambda x: focal_loss(x, labels, 1.5, None, "none"), (logits,))


def test_focal_loss_rejects_bad_labels_and_alpha() -> None:
    logits = torch.zeros(1, 3, 4)
    with pytest.raises(ValueError, match="labels"):
        focal_loss(logits, torch.tensor([[0, 1, 3, 0]]))
    with pytest.raises(ValueError, match="alpha"):
        focal_loss(logits, torch.zeros(1, 4, dtype=torch.long), alpha=[1.0, 2.0])
    with pytest.raises(ValueError, match="reduction"):
        focal_loss(logits, torch.zeros(1, 4, dtype=torch.long), reduction="avg")


def test_offset_l1_hand_values() -> None:
    # Sample 0: points 0 and 2 foreground; sample 1: no foreground at all.
    pred = torch.zeros(2, 3, 3)
    target = torch.zeros(2, 3, 3)
    target[0, 0] = torch.tensor([0.1, -0.2, 0.0])  # L1 0.3
    target[0, 1] = torch.tensor([5.0, 5.0, 5.0])  # background: ignored
    target[0, 2] = torch.tensor([0.0, 0.0, 0.5])  # L1 0.5
    target[1] = 7.0  # no foreground: ignored
    labels = torch.tensor([[1, 0, 4], [0, 0, 0]])
    expected = ((0.3 + 0.5) / (2 + 1e-3) + 0.0) / 2
    assert offset_l1_loss(pred, target, labels).item() == pytest.approx(expected, rel=1e-6)
    # Keypoint form: each keypoint normalised separately, then averaged.
    kp_pred = torch.zeros(1, 2, 2, 3)
    kp_tgt = torch.zeros(1, 2, 2, 3)
    kp_tgt[0, 0, 0, 0] = 1.0
    kp_tgt[0, 1, 1, 2] = -3.0
    lab = torch.tensor([[2, 2]])
    assert offset_l1_loss(kp_pred, kp_tgt, lab, eps=0.0).item() == pytest.approx((1.0 / 2 + 3.0 / 2) / 2)


def test_offset_l1_gradcheck_and_mask() -> None:
    g = torch.Generator().manual_seed(2)
    pred = torch.randn(2, 5, 8, 3, dtype=torch.float64, generator=g, requires_grad=True)
    target = torch.randn(2, 5, 8, 3, dtype=torch.float64, generator=g)
    labels = torch.tensor([[0, 1, 2, 0, 6], [3, 0, 0, 0, 1]])
    assert torch.autograd.gradcheck(lambda p: offset_l1_loss(p, target, labels), (pred,))
    offset_l1_loss(pred, target, labels).backward()
    assert (pred.grad[labels == 0] == 0).all()
    assert (pred.grad[labels > 0] != 0).all()


def test_inverse_frequency_weights() -> None:
    counts = torch.tensor([600, 300, 100, 0])
    w = inverse_frequency_weights(counts)
    f = torch.tensor([0.6, 0.3, 0.1])
    raw = 1.0 / f
    ref = raw / (f * raw).sum()
    torch.testing.assert_close(w[:3], ref.float())
    assert w[3] == w[:3].max()  # unseen classes count as rarest
    assert float((f * w[:3]).sum()) == pytest.approx(1.0)
    assert (inverse_frequency_weights(counts, power=0.0)[:3] == 1.0).all()
    labels = torch.tensor([[0, 0, 1], [2, 0, 0]])
    assert class_counts(labels, 4).tolist() == [4, 1, 1, 0]
    with pytest.raises(ValueError, match="zero"):
        inverse_frequency_weights([0, 0])
    with pytest.raises(ValueError, match="negative"):
        inverse_frequency_weights([1, -1])


def test_pose_loss_combines_terms_with_weights() -> None:
    g = torch.Generator().manual_seed(3)
    B, C, N = 2, 7, 30
    out = {
        "seg_logits": torch.randn(B, C, N, generator=g, requires_grad=True),
        "ctr_offsets": torch.randn(B, N, 3, generator=g, requires_grad=True),
        "kp_offsets": torch.randn(B, N, 8, 3, generator=g, requires_grad=True),
    }
    batch = {
        "labels": torch.randint(0, C, (B, N), generator=g),
        "ctr_offsets": torch.randn(B, N, 3, generator=g),
        "kp_offsets": torch.randn(B, N, 8, 3, generator=g),
    }
    terms = PoseLoss()(out, batch)
    assert set(terms) == {"loss", "seg", "kp", "ctr"}
    torch.testing.assert_close(terms["seg"], focal_loss(out["seg_logits"], batch["labels"]))
    torch.testing.assert_close(terms["kp"], offset_l1_loss(out["kp_offsets"], batch["kp_offsets"], batch["labels"]))
    torch.testing.assert_close(terms["loss"], 2 * terms["seg"] + terms["kp"] + terms["ctr"])
    cw = [0.1] + [1.0] * 6
    t2 = PoseLoss(seg_weight=1.0, kp_weight=0.5, ctr_weight=3.0, class_weights=cw)(out, batch)
    torch.testing.assert_close(t2["seg"], focal_loss(out["seg_logits"], batch["labels"], alpha=cw))
    torch.testing.assert_close(t2["loss"], t2["seg"] + 0.5 * t2["kp"] + 3.0 * t2["ctr"])
    t2["loss"].backward()
    assert all(v.grad is not None and torch.isfinite(v.grad).all() for v in out.values())
    with pytest.raises(ValueError, match="labels"):
        PoseLoss()(out, {"kp_offsets": batch["kp_offsets"], "ctr_offsets": batch["ctr_offsets"]})
    with pytest.raises(ValueError, match="seg_weight"):
        PoseLoss(seg_weight=-1.0)
