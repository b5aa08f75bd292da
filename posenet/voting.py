"""From per-point network outputs to 9-DoF detections: clustering, corner voting, box fit.

Pipeline, per sample (batched torch inside, on the outputs' device; Python loops only over
classes, clustering rounds and the few instances):

1. **Classes.** ``argmax`` of the segmentation logits (or given ground-truth labels, the
   thesis's "GTseg" rows). Background (0) is skipped.
2. **Instances.** Each point of class ``c`` votes for its object centre,
   ``vote = xyz - ctr_offset``. Mean shift with a Gaussian kernel (``bandwidth``, 0.03 m;
   FFB6D's 0.04 merged mugs that touch, seen from above) runs from up to ``max_seeds``
   seeds drawn from the votes; the modes are merged greedily by density (modes closer than
   ``merge_radius`` are one instance), and each point joins its nearest mode if within
   ``assign_radius``. Points left unassigned seed another round (``max_rounds``), so small
   objects are not missed when seeds are sub-sampled. With ground-truth instance labels
   this step is replaced by them.
3. **Corners.** For each instance, each of the 8 corners gets the votes
   ``xyz - kp_offset[k]`` of the instance's points; mean shift from up to
   ``corner_seeds`` seeds, and the densest mode is the corner.
4. **Box fit.** The voted corners ``Y`` (8, 3) are fitted by an axis-scaled unit cube:
   ``Y_k ~ t + R diag(e) c_k`` with ``c_k = NOCS_CORNER_SIGNS[k] / 2``. Because the cube's
   corners satisfy ``sum_k c_k = 0`` and ``sum_k c_k c_k^T = 2 I``, ``t`` is the corner mean;
   Umeyama between the cube and ``Y`` (with the reflection fix) gives the initial ``R``;
   then ``e_j = (R^T M)_jj / 2`` with ``M = sum_k (Y_k - t) c_k^T`` (the least-squares extents
   for that rotation: the corners projected on R's axes) and ``R`` re-solved as the
   Procrustes rotation of ``M diag(e)``, alternating ``refine_iterations`` times (each step
   is an exact minimisation over one block, so the residual never increases: an
   anisotropic Procrustes). Finally ``s = |e|``, ``scales = e / s`` and ``sRT = [[s R, t],
   [0, 1]]``, the NOCS form of :mod:`data.conventions`.
5. **Symmetric classes** (bottle, bowl, can): the rotation about canonical y is arbitrary,
   which the metrics allow for; their bodies of revolution have equal x and z extents, so
   with ``symmetric_equal_xz`` those two extents are replaced by their mean.
6. **Score** = mean predicted probability of the class over the instance's points (1 in
   GT-segmentation mode) x the mean over corners of the fraction of the instance's corner
   votes within ``inlier_radius`` of the voted corner (how much the votes agree).

Degenerate cases -- too few points, corners coincident or collinear (Umeyama rank test),
an extent below ``min_extent``, any non-finite value -- drop the detection; the reason is
logged (DEBUG) and, if a list is passed, recorded as a :class:`DroppedInstance`. No NaN
ever leaves this module.
"""

from __future__ import annotations

import logging
from collections.abc import Mapping
from dataclasses import dataclass, field, replace

import numpy as np
import torch

from data.conventions import ALWAYS_SYMMETRIC_CLASS_IDS, NOCS_CORNER_SIGNS
from data.rotations import project_to_rotation_torch
from data.umeyama import umeyama_batched
from posenet.tabletop import TabletopPrior, apply_tabletop_prior

logger = logging.getLogger(__name__)


@dataclass
class VotingConfig:
    """Parameters of :func:`vote_poses` (metres).

    Attributes:
        bandwidth: Gaussian kernel sigma of the centre mean shift.
        corner_bandwidth: kernel sigma of the corner mean shift (None: ``bandwidth``).
        assign_radius: a point belongs to its nearest centre mode within this distance.
        merge_radius: centre modes closer than this are one instance (None: ``bandwidth``).
        max_seeds: centre mean-shift seeds per class and round.
        corner_seeds: mean-shift seeds per corner.
        max_iterations, tolerance: mean-shift stopping (largest seed move below tolerance).
        max_rounds: clustering rounds seeded from still unassigned points.
        min_points: instances with fewer points are dropped.
        inlier_radius: corner-vote agreement radius of the score (None: 2 x corner bandwidth).
        min_extent: boxes thinner than this along any axis are dropped (degenerate corners).
        refine_iterations: alternations of the anisotropic box fit.
        symmetric_equal_xz: average the x and z extents of always-symmetric classes.
        tabletop: the tabletop prior applied to every sample's detections
            (:mod:`posenet.tabletop`: upright on the fitted table, a mug's yaw from its
            handle's points); None (default) leaves the boxes as voted. A mapping is
            read as :class:`~posenet.tabletop.TabletopPrior` fields.
    """

    bandwidth: float = 0.03
    corner_bandwidth: float | None = None
    assign_radius: float = 0.06
    merge_radius: float | None = None
    max_seeds: int = 256
    corner_seeds: int = 32
    max_iterations: int = 30
    tolerance: float = 1e-4
    max_rounds: int = 3
    min_points: int = 10
    inlier_radius: float | None = None
    min_extent: float = 0.005
    refine_iterations: int = 10
    symmetric_equal_xz: bool = True
    tabletop: TabletopPrior | None = None

    def __post_init__(self) -> None:
        if isinstance(self.tabletop, Mapping):
            self.tabletop = TabletopPrior(**dict(self.tabletop))
        elif self.tabletop is not None and not isinstance(self.tabletop, TabletopPrior):
            raise ValueError(f"VotingConfig: tabletop must be a TabletopPrior, a mapping or None, got {self.tabletop!r}")
        for name in ("bandwidth", "assign_radius", "tolerance", "min_extent"):
            if not getattr(self, name) > 0:
                raise ValueError(f"VotingConfig: {name} must be > 0, got {getattr(self, name)}")
        for name in ("corner_bandwidth", "merge_radius", "inlier_radius"):
            v = getattr(self, name)
            if v is not None and not v > 0:
                raise ValueError(f"VotingConfig: {name} must be > 0 or None, got {v}")
        for name in ("max_seeds", "corner_seeds", "max_iterations", "max_rounds", "min_points"):
            if getattr(self, name) < 1:
                raise ValueError(f"VotingConfig: {name} must be >= 1, got {getattr(self, name)}")
        if self.refine_iterations < 0:
            raise ValueError(f"VotingConfig: refine_iterations must be >= 0, got {self.refine_iterations}")

    @property
    def corner_sigma(self) -> float:
        return self.corner_bandwidth if self.corner_bandwidth is not None else self.bandwidth

    @property
    def merge_distance(self) -> float:
        return self.merge_radius if self.merge_radius is not None else self.bandwidth

    @property
    def inlier_distance(self) -> float:
        return self.inlier_radius if self.inlier_radius is not None else 2.0 * self.corner_sigma


TABLETOP_CHOICES = ("bundle", "on", "off")
"""``--tabletop`` of the commands that run a bundle: as the bundle says, on with this package's
default settings, off."""


def with_tabletop(cfg: VotingConfig, choice: str) -> VotingConfig:
    """``cfg`` with the tabletop prior as ``choice`` (:data:`TABLETOP_CHOICES`) says; "on" is
    :class:`~posenet.tabletop.TabletopPrior`'s defaults, whatever the bundle stored (a bundle
    written by an older version keeps its own settings under "bundle")."""
    if choice not in TABLETOP_CHOICES:
        raise ValueError(f"tabletop must be one of {TABLETOP_CHOICES}, got {choice!r}")
    if choice == "bundle":
        return cfg
    if choice == "off":
        return replace(cfg, tabletop=None)
    return replace(cfg, tabletop=TabletopPrior())


@dataclass
class VotedInstance:
    """One detection, camera frame (OpenCV), metres; plain numpy.

    Attributes:
        class_id: NOCS class id (1..6).
        score: in [0, 1], see the module docstring.
        sRT: (4, 4) ``[[s R, t], [0, 1]]`` of the unit-diagonal box, ``t`` its centre.
        scales: (3,) unit-norm box extents (aspect ratio); metric extents ``= s * scales``.
        point_indices: (n,) indices of the instance's points in the sample's cloud.
        corners: (8, 3) the voted corners (NOCS corner order), the box fit's input.
        centre_vote: (3,) the centre mode of the instance's votes.
        fit_rmse: RMS distance between the voted corners and the fitted box's corners.
        table: (4,) ``(n, d)`` of the table plane that the tabletop prior set this box on
            (its y axis is ``n``, its base at ``n . p + d = 0``); None when the prior did
            not (off, no table found, or a box leaning past its limit).
    """

    class_id: int
    score: float
    sRT: np.ndarray
    scales: np.ndarray
    point_indices: np.ndarray
    corners: np.ndarray
    centre_vote: np.ndarray = field(default_factory=lambda: np.zeros(3))
    fit_rmse: float = 0.0
    table: np.ndarray | None = None


@dataclass
class DroppedInstance:
    """A candidate that did not become a detection, and why.

    ``point_indices`` (its points in the sample's cloud) and ``centre_vote`` (its centre
    mode; None for a class with too few points, which is never clustered) say which
    object the candidate came from (:mod:`posenet.diagnostics`); they take no part in
    comparisons.
    """

    sample: int
    class_id: int
    n_points: int
    reason: str
    point_indices: np.ndarray | None = field(default=None, compare=False, repr=False)
    centre_vote: np.ndarray | None = field(default=None, compare=False, repr=False)


# --------------------------------------------------------------------------- mean shift


def _distances(x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
    """Pairwise distances (..., P, Q); from coordinate differences on CUDA, where a TF32
    matmul setting would make the matrix-product form inaccurate at millimetre scale."""
    if x.is_cuda:
        return torch.cdist(x, y, compute_mode="donot_use_mm_for_euclid_dist")
    return torch.cdist(x, y)


@torch.no_grad()
def mean_shift(
    seeds: torch.Tensor,
    points: torch.Tensor,
    bandwidth: float,
    mask: torch.Tensor | None = None,
    max_iterations: int = 30,
    tolerance: float = 1e-4,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Gaussian mean shift of many seeds over many point sets at once.

    Args:
        seeds: (G, S, 3) start positions, one group per point set.
        points: (G, n, 3) the votes; ``mask`` (G, n) bool marks real ones (padding False).
        bandwidth: kernel sigma, ``w = exp(-|x - p|^2 / (2 sigma^2))``.

    Returns:
        modes (G, S, 3) and their kernel density (G, S) (sum of weights, unnormalised).
        A seed with no point within reach (all weights underflow) stays where it is.
    """
    inv = -0.5 / (bandwidth * bandwidth)
    m = torch.ones(points.shape[:2], dtype=torch.bool, device=points.device) if mask is None else mask
    mf = m.float()
    # Work relative to each group's mean: votes sit ~1 m from the camera, and squared
    # distances by matrix products lose precision far from the origin in float32.
    origin = (points.float() * mf[..., None]).sum(1, keepdim=True) / mf.sum(1).clamp_min(1.0)[:, None, None]
    pts = points.float() - origin
    x = seeds.float() - origin
    for _ in range(max_iterations):
        w = torch.exp(_distances(x, pts).square() * inv) * mf[:, None, :]
        wsum = w.sum(-1, keepdim=True)
        new = torch.where(wsum > 1e-30, (w @ pts) / wsum.clamp_min(1e-30), x)
        shift = (new - x).norm(dim=-1).max()
        x = new
        if float(shift) < tolerance:
            break
    density = (torch.exp(_distances(x, pts).square() * inv) * mf[:, None, :]).sum(-1)
    return x + origin, density


def _spread_indices(n: int, k: int, device: torch.device) -> torch.Tensor:
    """min(n, k) indices spread evenly over range(n) (the votes are in random order)."""
    if n <= k:
        return torch.arange(n, device=device)
    return torch.linspace(0, n - 1, k, device=device).round().long()


def _merge_modes(modes: np.ndarray, density: np.ndarray, radius: float, keep: np.ndarray | None = None) -> np.ndarray:
    """Greedy non-maximum suppression of modes (S, 3) by density; ``keep`` modes go first.

    Returns the indices of the surviving modes.
    """
    order = list(np.argsort(-density, kind="stable"))
    if keep is not None:
        order = [int(i) for i in keep] + [i for i in order if i not in set(keep.tolist())]
    kept: list[int] = []
    for i in order:
        if not kept or np.min(np.linalg.norm(modes[kept] - modes[i], axis=1)) > radius:
            kept.append(int(i))
    return np.asarray(kept, dtype=np.int64)


@torch.no_grad()
def cluster_centre_votes(votes: torch.Tensor, cfg: VotingConfig) -> tuple[torch.Tensor, torch.Tensor]:
    """Instances among one class's centre votes (n, 3).

    Returns the centre modes (M, 3) and each vote's mode index (n,), -1 when no mode is
    within ``assign_radius``.
    """
    n = votes.shape[0]
    dev = votes.device
    modes = torch.empty(0, 3, device=dev)
    dens = torch.empty(0, device=dev)
    assign = torch.full((n,), -1, dtype=torch.long, device=dev)
    for _ in range(cfg.max_rounds):
        free = torch.nonzero(assign < 0)[:, 0]
        if free.numel() < cfg.min_points and modes.shape[0] > 0:
            break
        if free.numel() == 0:
            break
        seeds = votes[free[_spread_indices(free.numel(), cfg.max_seeds, dev)]]
        new_modes, new_dens = mean_shift(
            seeds[None], votes[None], cfg.bandwidth, None, cfg.max_iterations, cfg.tolerance
        )
        all_modes = torch.cat([modes, new_modes[0]])
        all_dens = torch.cat([dens, new_dens[0]])
        keep_first = np.arange(modes.shape[0])
        kept = _merge_modes(all_modes.cpu().numpy(), all_dens.cpu().numpy(), cfg.merge_distance, keep_first)
        kept_t = torch.from_numpy(kept).to(dev)
        modes, dens = all_modes[kept_t], all_dens[kept_t]
        d = _distances(votes.float(), modes)  # (n, M)
        dmin, arg = d.min(1)
        assign = torch.where(dmin <= cfg.assign_radius, arg, torch.full_like(arg, -1))
    return modes, assign


# --------------------------------------------------------------------------- box fit


@dataclass
class BoxFit:
    """Result of :func:`fit_boxes_to_corners` for ``n_box`` boxes (float64): ``R`` (n_box, 3, 3),
    ``t`` (n_box, 3) and ``extents`` (n_box, 3) metres, ``rmse`` (n_box,), ``valid`` (n_box,) and
    ``reason`` (one string per box, empty when valid). Invalid boxes hold identity/zeros."""

    R: torch.Tensor
    t: torch.Tensor
    extents: torch.Tensor
    rmse: torch.Tensor
    valid: torch.Tensor
    reason: list[str]


@torch.no_grad()
def fit_boxes_to_corners(
    corners: torch.Tensor,
    refine_iterations: int = 10,
    min_extent: float = 0.005,
) -> BoxFit:
    """Fit ``Y_k ~ t + R diag(e) c_k`` (c = unit-cube corners, NOCS order) to (n_box, 8, 3) corners.

    See the module docstring for the method. Float64 internally.
    """
    Y = corners.double()
    n_box = Y.shape[0]
    C = torch.as_tensor(NOCS_CORNER_SIGNS / 2.0, dtype=torch.float64, device=Y.device)
    finite = torch.isfinite(Y).all(-1).all(-1)
    Y = torch.where(finite[:, None, None], Y, torch.zeros_like(Y))
    init = umeyama_batched(C.expand(n_box, 8, 3), Y)
    t = Y.mean(1)
    Yc = Y - t[:, None]
    M = Yc.transpose(1, 2) @ C  # (n_box, 3, 3) = sum_k y_k c_k^T
    R = init.transform.R
    ext = torch.diagonal(R.transpose(1, 2) @ M, dim1=1, dim2=2) / 2.0
    for _ in range(refine_iterations):
        R = project_to_rotation_torch(M * ext[:, None, :])  # M diag(e)
        ext = torch.diagonal(R.transpose(1, 2) @ M, dim1=1, dim2=2) / 2.0
    fitted = t[:, None] + (C[None] * ext[:, None, :]) @ R.transpose(1, 2)
    rmse = ((fitted - Y) ** 2).sum(-1).mean(-1).sqrt()
    ok_ext = (ext > min_extent).all(-1)
    good = torch.isfinite(R).all(-1).all(-1) & torch.isfinite(ext).all(-1) & torch.isfinite(rmse)
    valid = finite & init.valid & ok_ext & good
    reasons = []
    fin, rank, okx, gd = finite.tolist(), init.valid.tolist(), ok_ext.tolist(), good.tolist()
    for i in range(n_box):
        if not fin[i]:
            reasons.append("non-finite voted corners")
        elif not rank[i]:
            reasons.append("degenerate corners (coincident or collinear)")
        elif not okx[i]:
            reasons.append(f"flat box: extents {[round(v, 4) for v in ext[i].tolist()]} m below min_extent {min_extent}")
        elif not gd[i]:
            reasons.append("non-finite box fit")
        else:
            reasons.append("")
    eye = torch.eye(3, dtype=torch.float64, device=Y.device).expand(n_box, 3, 3)
    R = torch.where(valid[:, None, None], R, eye)
    ext = torch.where(valid[:, None], ext, torch.zeros_like(ext))
    rmse = torch.where(valid, rmse, torch.zeros_like(rmse))
    return BoxFit(R, t, ext, rmse, valid, reasons)


# --------------------------------------------------------------------------- voting


def _check(outputs: Mapping[str, torch.Tensor], cloud_xyz: torch.Tensor) -> tuple[int, int]:
    for key in ("ctr_offsets", "kp_offsets"):
        if key not in outputs:
            raise ValueError(f"vote_poses: outputs has no {key!r}")
    if cloud_xyz.ndim != 3 or cloud_xyz.shape[-1] < 3:
        raise ValueError(f"vote_poses: cloud_xyz must be (B, N, 3) (or the (B, N, 9) cloud), got {tuple(cloud_xyz.shape)}")
    B, N = cloud_xyz.shape[:2]
    if tuple(outputs["ctr_offsets"].shape) != (B, N, 3):
        raise ValueError(f"vote_poses: ctr_offsets must be {(B, N, 3)}, got {tuple(outputs['ctr_offsets'].shape)}")
    kp = outputs["kp_offsets"]
    if kp.ndim != 4 or tuple(kp.shape[:2]) != (B, N) or kp.shape[2] != 8 or kp.shape[3] != 3:
        raise ValueError(f"vote_poses: kp_offsets must be (B, N, 8, 3) = {(B, N, 8, 3)}, got {tuple(kp.shape)}")
    return B, N


@torch.no_grad()
def vote_poses(
    outputs: Mapping[str, torch.Tensor],
    cloud_xyz: torch.Tensor,
    config: VotingConfig | None = None,
    labels: torch.Tensor | None = None,
    instance_labels: torch.Tensor | None = None,
    dropped: list[DroppedInstance] | None = None,
) -> list[list[VotedInstance]]:
    """Detections of a batch, one list per sample.

    Args:
        outputs: the network's ``seg_logits`` (B, C, N) (not needed with ``labels``),
            ``ctr_offsets`` (B, N, 3) and ``kp_offsets`` (B, N, 8, 3), point minus target, m.
        cloud_xyz: (B, N, 3) point coordinates (or the whole (B, N, 9) cloud), camera frame.
        config: voting parameters.
        labels: optional (B, N) ground-truth classes replacing the predicted segmentation
            (GT-segmentation evaluation); the score's probability factor is then 1.
        instance_labels: optional (B, N) ground-truth instance ids (0 background), with
            ``labels``: instances are taken from them instead of centre clustering.
        dropped: if given, rejected candidates are appended to it.
    """
    cfg = config or VotingConfig()
    B, N = _check(outputs, cloud_xyz)
    xyz = cloud_xyz[..., :3].float()
    ctr = outputs["ctr_offsets"].float()
    kp = outputs["kp_offsets"].float()
    if labels is None:
        if "seg_logits" not in outputs:
            raise ValueError("vote_poses: need outputs['seg_logits'] or ground-truth labels")
        logits = outputs["seg_logits"].float()
        if logits.ndim != 3 or logits.shape[0] != B or logits.shape[2] != N:
            raise ValueError(f"vote_poses: seg_logits must be (B, C, N) with B={B}, N={N}, got {tuple(logits.shape)}")
        prob = torch.softmax(logits, dim=1)
        conf, cls = prob.max(1)  # (B, N)
    else:
        if tuple(labels.shape) != (B, N):
            raise ValueError(f"vote_poses: labels must be {(B, N)}, got {tuple(labels.shape)}")
        cls = labels.to(xyz.device).long()
        conf = torch.ones(B, N, device=xyz.device)
    if instance_labels is not None:
        if labels is None:
            raise ValueError("vote_poses: instance_labels need the ground-truth labels too")
        if tuple(instance_labels.shape) != (B, N):
            raise ValueError(f"vote_poses: instance_labels must be {(B, N)}, got {tuple(instance_labels.shape)}")
        instance_labels = instance_labels.to(xyz.device).long()

    results: list[list[VotedInstance]] = []
    for b in range(B):
        # Candidates: (class id, point indices (n,), centre mode (3,)).
        cands: list[tuple[int, torch.Tensor, torch.Tensor]] = []
        for c in torch.unique(cls[b]).tolist():
            if c == 0:
                continue
            idx = torch.nonzero(cls[b] == c)[:, 0]
            votes = xyz[b, idx] - ctr[b, idx]
            if instance_labels is not None:
                for iid in torch.unique(instance_labels[b, idx]).tolist():
                    if iid == 0:
                        continue
                    sel = idx[instance_labels[b, idx] == iid]
                    cands.append((c, sel, (xyz[b, sel] - ctr[b, sel]).mean(0)))
            else:
                if idx.numel() < cfg.min_points:
                    _drop(dropped, b, c, idx.numel(), "too few points of the class", idx)
                    continue
                modes, assign = cluster_centre_votes(votes, cfg)
                for m in range(modes.shape[0]):
                    cands.append((c, idx[assign == m], modes[m]))
        kept = []
        for c, sel, centre in cands:
            if sel.numel() < cfg.min_points:
                _drop(dropped, b, c, sel.numel(), f"fewer than min_points={cfg.min_points} points", sel, centre)
            else:
                kept.append((c, sel, centre))
        found = _instances_from_candidates(b, kept, xyz[b], kp[b], conf[b], cfg, dropped)
        if cfg.tabletop is not None and found:
            found = apply_tabletop_prior(found, xyz[b].cpu().numpy(), cls[b].cpu().numpy(), cfg.tabletop)
        results.append(found)
    return results


def _drop(dropped: list[DroppedInstance] | None, b: int, c: int, n: int, reason: str,
          sel: torch.Tensor | None = None, centre: torch.Tensor | None = None) -> None:
    logger.debug("voting: dropped a class-%d candidate of sample %d (%d points): %s", c, b, n, reason)
    if dropped is not None:
        dropped.append(DroppedInstance(
            b, c, int(n), reason,
            point_indices=None if sel is None else sel.cpu().numpy().astype(np.int64),
            centre_vote=None if centre is None else centre.double().cpu().numpy(),
        ))


def _instances_from_candidates(
    b: int,
    cands: list[tuple[int, torch.Tensor, torch.Tensor]],
    xyz: torch.Tensor,
    kp: torch.Tensor,
    conf: torch.Tensor,
    cfg: VotingConfig,
    dropped: list[DroppedInstance] | None,
) -> list[VotedInstance]:
    """Corner voting, box fit and scoring of one sample's candidates, batched over them."""
    if not cands:
        return []
    dev = xyz.device
    n_box = len(cands)
    n_max = max(sel.numel() for _, sel, _ in cands)
    # Padded corner votes: (n_box * 8, n_max, 3) with a mask.
    votes = torch.zeros(n_box, 8, n_max, 3, device=dev)
    mask = torch.zeros(n_box, 8, n_max, dtype=torch.bool, device=dev)
    seeds = torch.zeros(n_box, 8, min(cfg.corner_seeds, n_max), 3, device=dev)
    for i, (_, sel, _) in enumerate(cands):
        n = sel.numel()
        v = (xyz[sel][:, None, :] - kp[sel]).transpose(0, 1)  # (8, n, 3)
        votes[i, :, :n] = v
        mask[i, :, :n] = True
        s_idx = _spread_indices(n, seeds.shape[2], dev)
        # Pad the seed list by repeating (duplicates converge to the same mode).
        s_idx = s_idx[torch.arange(seeds.shape[2], device=dev) % s_idx.numel()]
        seeds[i] = v[:, s_idx]
    G = n_box * 8
    modes, density = mean_shift(
        seeds.view(G, -1, 3), votes.view(G, n_max, 3), cfg.corner_sigma, mask.view(G, n_max),
        cfg.max_iterations, cfg.tolerance,
    )
    best = density.argmax(1)
    corners = modes[torch.arange(G, device=dev), best].view(n_box, 8, 3)
    near = (votes - corners[:, :, None, :]).norm(dim=-1) <= cfg.inlier_distance  # (n_box, 8, n_max)
    n_pts = mask[:, 0].sum(-1).float()  # (n_box,)
    inlier_frac = ((near & mask).sum(-1).float() / n_pts[:, None]).mean(-1)  # (n_box,)
    mean_conf = torch.stack([conf[sel].mean() for _, sel, _ in cands])

    fit = fit_boxes_to_corners(corners, cfg.refine_iterations, cfg.min_extent)
    ext = fit.extents.clone()
    sym = torch.tensor([c in ALWAYS_SYMMETRIC_CLASS_IDS for c, _, _ in cands], device=dev)
    if cfg.symmetric_equal_xz:
        xz = 0.5 * (ext[:, 0] + ext[:, 2])
        ext[:, 0] = torch.where(sym, xz, ext[:, 0])
        ext[:, 2] = torch.where(sym, xz, ext[:, 2])
    score = (mean_conf * inlier_frac).double()
    finite = torch.isfinite(score) & torch.isfinite(corners).all(-1).all(-1)

    # One transfer to the host for everything.
    R_np, t_np, ext_np = fit.R.cpu().numpy(), fit.t.cpu().numpy(), ext.cpu().numpy()
    rmse_np, valid_np = fit.rmse.cpu().numpy(), (fit.valid & finite).cpu().numpy()
    score_np, corners_np = score.cpu().numpy(), corners.double().cpu().numpy()
    out = []
    for i, (c, sel, centre) in enumerate(cands):
        if not valid_np[i]:
            _drop(dropped, b, c, sel.numel(), fit.reason[i] or "non-finite score or corners", sel, centre)
            continue
        s = float(np.linalg.norm(ext_np[i]))
        sRT = np.eye(4)
        sRT[:3, :3] = s * R_np[i]
        sRT[:3, 3] = t_np[i]
        out.append(
            VotedInstance(
                class_id=int(c),
                score=float(np.clip(score_np[i], 0.0, 1.0)),
                sRT=sRT,
                scales=ext_np[i] / s,
                point_indices=sel.cpu().numpy().astype(np.int64),
                corners=corners_np[i],
                centre_vote=centre.double().cpu().numpy(),
                fit_rmse=float(rmse_np[i]),
            )
        )
    return out
