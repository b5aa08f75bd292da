"""``Predictor``: RGB-D image in, 9-DoF :class:`~posenet.detection.Detection` list out.

What the reconstruction stage calls::

    predictor = Predictor.from_checkpoint("model.pt", device="cuda")   # bundle or .ckpt
    detections = predictor.predict(rgb, depth, K)

Steps per image:

1. :func:`data.sampling.prepare_inputs` with the bundle's input config (the same function the
   data module trains with), its point sample drawn from ``default_rng(seed)``;
2. the network, then :func:`posenet.voting.vote_poses` (on the predictor's device), with
   the bundle's tabletop prior when it has one (:mod:`posenet.tabletop`); with the prior,
   each box it set on the table is fitted again to its full-resolution pixels (those of
   step 3), and each mug's handle looked for among them,
   :func:`posenet.tabletop.refine_on_pixels`, whatever ``dense`` says; in a view from above,
   the mugs that the rings of dropped depth round their rims show and no detection holds are
   added (:func:`posenet.recover.recover_top_down_mugs`; their ``points`` are the pixels
   inside their boxes, ``num_points_sampled`` 0, ``info["voted_index"]`` None, where a
   network detection's is its index among the voted instances);
3. dense instance points: every valid depth pixel of the *original* image is back-projected
   with the original intrinsics and takes the instance label of its nearest sampled point
   (3D, ``scipy.spatial.cKDTree``) if that point is within ``dense_radius``; a pixel whose
   nearest sampled point is background or an undetected object stays unlabelled. The
   sampled points lie in the same camera frame (resizing changes the pixel grid, not the
   camera), so ``Detection.points`` (camera frame, metres) and ``Detection.mask``
   (original H x W) describe the full-resolution observation.

``dense_radius=None`` picks three times the median spacing between a sampled point and its
nearest neighbour (clipped to [5 mm, 5 cm]): about the largest gap a pixel of a sampled
surface can have to the nearest sample, while a pixel far from every sample (an unsampled
surface behind a depth edge) is left out.
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
import torch

from data.sampling import InputConfig, prepare_inputs
from posenet.detection import Detection
from posenet.export import bundle_configs, bundle_from_checkpoint, check_bundle, read_torch_file
from posenet.network import FFB6D, FFB6DConfig
from posenet.pixels import auto_dense_radius, propagate_labels
from posenet.recover import recover_top_down_mugs
from posenet.tabletop import refine_on_pixels
from posenet.voting import DroppedInstance, VotedInstance, VotingConfig, vote_poses

NETWORK_KEYS = ("rgb", "xyz_map", "cloud", "choose")


class Predictor:
    """FFB6D-8OBB inference on single RGB-D images (or batches of same-size images).

    Args:
        network: the network (put in eval mode and moved to ``device``).
        inputs: the input config it was trained with (image size, points).
        voting: voting parameters.
        class_names: names by class id.
        device: torch device for the network and the voting.
        seed: default seed of the point sample (each call draws from ``default_rng(seed)``,
            so the same image gives the same detections).
        dense_radius: metres, see the module docstring; None = automatic.
        info: provenance copied into every detection's ``info`` (bundle versions, source).
    """

    def __init__(
        self,
        network: FFB6D,
        inputs: InputConfig,
        voting: VotingConfig | None = None,
        class_names: Sequence[str] | None = None,
        device: str | torch.device = "cpu",
        seed: int = 0,
        dense_radius: float | None = None,
        info: Mapping[str, Any] | None = None,
    ) -> None:
        if dense_radius is not None and not dense_radius > 0:
            raise ValueError(f"Predictor: dense_radius must be > 0 or None, got {dense_radius}")
        self.device = torch.device(device)
        self.network = network.to(self.device).eval()
        self.inputs = inputs
        self.voting = voting or VotingConfig()
        self.class_names = list(class_names) if class_names is not None else None
        self.seed = int(seed)
        self.dense_radius = dense_radius
        self.info = dict(info or {})

    # ------------------------------------------------------------------ construction

    @classmethod
    def from_checkpoint(cls, path: str | os.PathLike[str], device: str | torch.device = "cpu", **kwargs: Any) -> Predictor:
        """From an exported bundle (``python -m posenet export``) or a PoseModule ``.ckpt``.

        Both are read with ``torch.load(weights_only=True)``; a bundle of another format or
        format major version raises :class:`~posenet.export.IncompatibleBundleError`.
        ``kwargs`` go to the constructor (``seed``, ``dense_radius``, ``voting``). ``path``
        may also be the name of a model shipped under ``models/`` (:mod:`posenet.shipped`).
        """
        from posenet.shipped import resolve_model

        path = resolve_model(path)
        obj = read_torch_file(path)
        if isinstance(obj, Mapping) and "format" in obj:
            bundle = check_bundle(obj, str(path))
        elif isinstance(obj, Mapping) and "state_dict" in obj and "hyper_parameters" in obj:
            bundle = bundle_from_checkpoint(obj, source=str(path))
        else:
            raise ValueError(f"{path}: neither a posenet bundle nor a PoseModule Lightning checkpoint")
        return cls.from_bundle(bundle, device=device, source=str(path), **kwargs)

    @classmethod
    def from_bundle(cls, bundle: Mapping[str, Any], device: str | torch.device = "cpu", source: str = "<bundle>",
                    **kwargs: Any) -> Predictor:
        """From a bundle dict (already loaded); see :mod:`posenet.export`."""
        bundle = check_bundle(bundle, source)
        net_cfg, inputs, voting = bundle_configs(bundle, source)
        network = FFB6D(net_cfg)
        try:
            network.load_state_dict(bundle["state_dict"])
        except RuntimeError as err:
            raise ValueError(f"{source}: weights do not fit the bundle's network config: {err}") from None
        kwargs.setdefault("voting", voting)
        info = {
            "model": source,
            "bundle_format_version": bundle["format_version"],
            "bundle_package_version": bundle["package_version"],
        }
        return cls(network, inputs, class_names=bundle["class_names"], device=device, info=info, **kwargs)

    @property
    def network_config(self) -> FFB6DConfig:
        return self.network.config

    # ------------------------------------------------------------------ inference

    def prepare(self, rgb: np.ndarray, depth: np.ndarray, intrinsics: np.ndarray, seed: int | None = None,
                label_maps: tuple[np.ndarray, ...] = ()) -> dict[str, np.ndarray]:
        """The network inputs of one image (:func:`data.sampling.prepare_inputs`, seeded).

        ``label_maps`` (e.g. the ground-truth instance mask) come back sampled at the points
        as ``label_maps``; they do not change the sample.
        """
        rng = np.random.default_rng(self.seed if seed is None else seed)
        return prepare_inputs(rgb, depth, intrinsics, self.inputs, rng, label_maps=label_maps)

    @torch.inference_mode()
    def infer(self, prepared: Sequence[Mapping[str, np.ndarray]], dropped: list[DroppedInstance] | None = None,
              ) -> tuple[dict[str, torch.Tensor], list[list[VotedInstance]]]:
        """Network outputs and voted instances of prepared inputs (same image size); the
        voting's rejected candidates are appended to ``dropped`` if given."""
        batch = {k: torch.from_numpy(np.stack([p[k] for p in prepared])).to(self.device) for k in NETWORK_KEYS}
        outputs = self.network(batch)
        return outputs, vote_poses(outputs, batch["cloud"], self.voting, dropped=dropped)

    def predict(self, rgb: np.ndarray, depth: np.ndarray, intrinsics: np.ndarray, *, seed: int | None = None,
                dense: bool = True) -> list[Detection]:
        """Detections of one image.

        Args:
            rgb: uint8 (H, W, 3) RGB.
            depth: float32 (H, W) metres, 0 = invalid.
            intrinsics: (3, 3) pinhole matrix of this image (OpenCV camera frame).
            seed: point-sample seed (default: the predictor's).
            dense: propagate instances to every valid pixel (else ``points`` are the
                instance's sampled points and ``mask`` marks their pixels only).
        """
        return self.predict_batch([(rgb, depth, intrinsics)], seeds=None if seed is None else [seed], dense=dense)[0]

    def predict_batch(self, frames: Sequence[tuple[np.ndarray, np.ndarray, np.ndarray]], *,
                      seeds: Sequence[int] | None = None, dense: bool = True) -> list[list[Detection]]:
        """Detections of several images in one network call (``frames`` of ``(rgb, depth, K)``)."""
        if seeds is not None and len(seeds) != len(frames):
            raise ValueError(f"predict_batch: {len(seeds)} seeds for {len(frames)} frames")
        if not frames:
            return []
        prepared = [self.prepare(*f, seed=None if seeds is None else seeds[i]) for i, f in enumerate(frames)]
        _, voted = self.infer(prepared)
        return [
            self.detections(frames[i][1], frames[i][2], prepared[i], voted[i], dense=dense)
            for i in range(len(frames))
        ]

    def detections(self, depth: np.ndarray, intrinsics: np.ndarray, prepared: Mapping[str, np.ndarray],
                   voted: Sequence[VotedInstance], dense: bool = True) -> list[Detection]:
        """:class:`Detection` objects of one image's voted instances (see the module docstring)."""
        depth = np.asarray(depth, dtype=np.float32)
        K = np.asarray(intrinsics, dtype=np.float64)
        H0, W0 = depth.shape
        xyz_s = prepared["cloud"][:, :3].astype(np.float64)
        n = len(xyz_s)
        labels_s = np.zeros(n, dtype=np.int64)
        for k, v in enumerate(voted):
            labels_s[v.point_indices] = k + 1
        radius = self.dense_radius if self.dense_radius is not None else auto_dense_radius(xyz_s)
        on_table = self.voting.tabletop is not None and any(v.table is not None for v in voted)
        origins: list[int | None] = list(range(len(voted)))
        if (dense or on_table) and voted:
            pix_label, pix_xyz = propagate_labels(depth, K, xyz_s, labels_s, radius, self.inputs)
            if on_table:
                dense_points = [pix_xyz[pix_label == k + 1] for k in range(len(voted))]
                voted = refine_on_pixels(voted, dense_points, self.voting.tabletop, depth, K)
                voted, pix_label, origins = recover_top_down_mugs(voted, pix_label, pix_xyz, depth, K,
                                                                  self.voting.tabletop)
        if not (dense and voted):
            pix_label = pix_xyz = None
            w, h = self.inputs.image_size
            choose = prepared["choose"]
            # Sampled pixels of the resized grid, mapped to the original one.
            u0 = np.clip(np.round(((choose % w) + 0.5) * W0 / w - 0.5), 0, W0 - 1).astype(np.int64)
            v0 = np.clip(np.round(((choose // w) + 0.5) * H0 / h - 0.5), 0, H0 - 1).astype(np.int64)
        out = []
        for k, v in enumerate(voted):
            if pix_label is not None:
                mask = pix_label == k + 1
                points = pix_xyz[mask]
            else:
                mask = np.zeros((H0, W0), dtype=bool)
                mask[v0[v.point_indices], u0[v.point_indices]] = True
                points = xyz_s[v.point_indices]
            info = {
                **self.info,
                "fit_rmse": float(v.fit_rmse),
                "num_points_sampled": int(len(v.point_indices)),
                "num_points_dense": int(len(points)),
                "dense_radius": float(radius),
                "voted_corners": v.corners.tolist(),
                "centre_vote": np.asarray(v.centre_vote).tolist(),
                "voted_index": origins[k],
            }
            out.append(Detection(class_id=v.class_id, score=v.score, sRT=v.sRT, scales=v.scales, points=points,
                                 mask=mask, handle_visible=None, instance_id=k + 1, info=info))
        return out
