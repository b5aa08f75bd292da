"""One frame loader for NOCS CAMERA, NOCS REAL and the project's generated SAPIEN frames.

Layouts (``layout=`` argument, or ``"auto"`` to detect):

``sapien``
    ``<root>/<scene>/<view>_{color,depth,mask,coord}.png`` + ``_meta.json`` sidecar with full
    9-DoF labels (written by :mod:`data.nocs_format`); ``<root>`` may hold split folders.
``camera`` (NOCS CAMERA)
    ``<root>/%05d/%04d_*.png``, 3-channel depth (``ch1 * 256 + ch2`` in OpenCV's BGR order),
    meta lines ``inst_id cls_id synset_id model_id``, fx = fy = 577.5, c = (319.5, 239.5).
``real`` (NOCS REAL)
    ``<root>/scene_*/%04d_*.png``, uint16 depth, meta lines ``inst_id cls_id model_name``,
    fx = 591.0125, fy = 590.16775, c = (322.525, 244.11084).

For NOCS frames the 9-DoF label is recovered from the coordinate map and the depth with
Umeyama + RANSAC (``scales`` from the coordinate extents: NOCS models are box-centred, so
each extent is twice the largest absolute coordinate seen). NOCS's pickled ground truth
(``gts/*.pkl``) is read only with ``trust_pickle=True``: unpickling runs code. Without it a
mug's ``handle_visible`` is unknown and set True (the mug is treated as asymmetric).
"""

from __future__ import annotations

import logging
import os
import pickle
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import numpy as np

from data.conventions import (
    NOCS_CAMERA_INTRINSICS,
    NOCS_REAL_INTRINSICS,
    backproject,
    decode_nocs_coord_bgr,
    make_sRT,
)
from data.nocs_format import (
    Frame,
    InstanceLabel,
    frame_paths,
    read_depth_png,
    read_frame,
    read_mask_png,
    read_png,
    read_sidecar,
)

log = logging.getLogger(__name__)

Layout = Literal["auto", "sapien", "camera", "real"]


@dataclass(frozen=True)
class FrameRef:
    """Where one frame lives: its folder and id (file name prefix)."""

    folder: Path
    frame_id: str

    @property
    def name(self) -> str:
        return f"{self.folder.name}/{self.frame_id}"


def detect_layout(root: Path) -> str:
    """``sapien`` if JSON sidecars exist, else ``real`` for ``scene_*`` folders, else ``camera``."""
    root = Path(root)
    if not root.exists():
        raise FileNotFoundError(f"dataset root not found: {root}")
    if next(root.rglob("*_meta.json"), None) is not None:
        return "sapien"
    if next(root.rglob("scene_*"), None) is not None:
        return "real"
    if next(root.rglob("*_meta.txt"), None) is not None:
        return "camera"
    raise ValueError(f"{root}: no frames found (no *_meta.json or *_meta.txt)")


def discover_frames(root: str | os.PathLike[str], layout: str) -> list[FrameRef]:
    """All complete frames under ``root``, sorted by folder and id."""
    root = Path(root)
    suffix = "_meta.json" if layout == "sapien" else "_meta.txt"
    refs = []
    for meta in sorted(root.rglob(f"*{suffix}")):
        fid = meta.name[: -len(suffix)]
        if fid.startswith("."):
            continue  # a temporary file of an interrupted writer
        if layout != "sapien" and not (meta.parent / f"{fid}_color.png").exists():
            continue
        refs.append(FrameRef(meta.parent, fid))
    refs.sort(key=lambda r: (str(r.folder), r.frame_id))
    return refs


def _parse_meta_txt(path: Path, layout: str) -> dict[int, tuple[int, str]]:
    """``{inst_id: (cls_id, model_id)}`` of a NOCS meta.txt; ``ValueError`` names the line."""
    out: dict[int, tuple[int, str]] = {}
    for lineno, line in enumerate(path.read_text().splitlines(), start=1):
        parts = line.split()
        if not parts:
            continue
        want = 4 if layout == "camera" else 3
        if len(parts) < want:
            raise ValueError(f"{path}:{lineno}: expected {want} fields for the {layout} layout, got {line!r}")
        try:
            inst, cls = int(parts[0]), int(parts[1])
        except ValueError:
            raise ValueError(f"{path}:{lineno}: instance and class ids must be integers: {line!r}") from None
        out[inst] = (cls, parts[-1])
    return out


def pose_from_coord_map(coord: np.ndarray, points: np.ndarray, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray] | None:
    """``(sRT, scales)`` of one instance from its NOCS coordinates (n, 3) and camera points (n, 3).

    Umeyama + RANSAC maps the normalised canonical coordinates onto the points; ``scales``
    are twice the 99th-percentile absolute coordinate per axis, normalised to unit norm (the
    rotation of ``sRT`` is unaffected by that normalisation). None when degenerate.
    """
    from data.umeyama import umeyama_ransac

    if len(coord) < 8:
        return None
    try:
        fit = umeyama_ransac(coord.astype(np.float64), points.astype(np.float64), generator=rng).transform
    except ValueError as e:
        log.info("pose recovery failed: %s", e)
        return None
    R, t, s = (np.asarray(fit.R), np.asarray(fit.t), float(fit.s))
    extent = 2.0 * np.percentile(np.abs(coord), 99.0, axis=0)
    n = float(np.linalg.norm(extent))
    if not np.isfinite(n) or n <= 1e-6:
        return None
    return make_sRT(R, t, s), extent / n


class FrameDataset:
    """Map-style dataset of :class:`~data.nocs_format.Frame` objects in any supported layout.

    ``views`` optionally keeps only frames whose id (an integer view index) is in the set
    (e.g. ``{0}`` for the top-down view of generated scenes).
    """

    def __init__(self, root: str | os.PathLike[str], layout: Layout = "auto", *, views: set[int] | None = None,
                 trust_pickle: bool = False, load_coord: bool = True, seed: int = 0) -> None:
        self.root = Path(root)
        self.layout = detect_layout(self.root) if layout == "auto" else layout
        if self.layout not in ("sapien", "camera", "real"):
            raise ValueError(f"unknown layout {layout!r}; expected auto, sapien, camera or real")
        refs = discover_frames(self.root, self.layout)
        if views is not None:
            refs = [r for r in refs if r.frame_id.isdigit() and int(r.frame_id) in views]
        if not refs:
            raise ValueError(f"{self.root}: no {self.layout} frames found")
        self.refs = refs
        self.trust_pickle = trust_pickle
        self.load_coord = load_coord
        self.seed = seed

    def __len__(self) -> int:
        return len(self.refs)

    def __getitem__(self, i: int) -> Frame:
        ref = self.refs[i]
        if self.layout == "sapien":
            return read_frame(ref.folder, ref.frame_id, load_coord=self.load_coord)
        return self._read_nocs(ref, i)

    def camera_pose(self, i: int) -> np.ndarray | None:
        """``T_world_from_cv`` (4, 4) of frame ``i`` from its sidecar alone (no images read);
        None for layouts without one (NOCS CAMERA / REAL)."""
        if self.layout != "sapien":
            return None
        ref = self.refs[i]
        pose = read_sidecar(frame_paths(ref.folder, ref.frame_id)["meta_json"]).get("camera_pose")
        return None if pose is None else np.asarray(pose, dtype=np.float64)

    # ------------------------------------------------------------------ NOCS
    def _read_nocs(self, ref: FrameRef, index: int) -> Frame:
        base = ref.folder / ref.frame_id
        rgb = read_png(Path(f"{base}_color.png"))
        if rgb.ndim == 2:
            rgb = np.repeat(rgb[..., None], 3, axis=2)
        rgb = rgb[..., :3][..., ::-1].copy()
        depth = read_depth_png(Path(f"{base}_depth.png"))
        mask = read_mask_png(Path(f"{base}_mask.png"))
        coord = decode_nocs_coord_bgr(read_png(Path(f"{base}_coord.png")))
        if not (rgb.shape[:2] == depth.shape == mask.shape == coord.shape[:2]):
            raise ValueError(f"{base}: image sizes differ: color {rgb.shape[:2]}, depth {depth.shape}, "
                             f"mask {mask.shape}, coord {coord.shape[:2]}")
        K = NOCS_CAMERA_INTRINSICS if self.layout == "camera" else NOCS_REAL_INTRINSICS
        meta = _parse_meta_txt(Path(f"{base}_meta.txt"), self.layout)
        pickled = self._pickled_gt(ref) if self.trust_pickle else None
        instances: list[InstanceLabel] = []
        # Distractors (class 0) and ids absent from meta.txt become background.
        labelled = np.zeros_like(mask)
        xyz = backproject(depth, K)
        rng = np.random.default_rng([self.seed, index])
        for inst_id, (cls, model) in sorted(meta.items()):
            sel = (mask == inst_id) & (depth > 0)
            if cls == 0 or not sel.any():
                continue
            labelled[mask == inst_id] = inst_id
            handle = True
            if pickled is not None and inst_id in pickled:
                sRT, scales, handle = pickled[inst_id]
            else:
                fit = pose_from_coord_map(coord[sel], xyz[sel], rng)
                if fit is None:
                    log.info("%s: instance %d: no pose recovered from the coordinate map", base, inst_id)
                    continue
                sRT, scales = fit
            instances.append(InstanceLabel(inst_id, cls, model, sRT, scales, handle, int(sel.sum())))
        return Frame(rgb=rgb, depth=depth, mask=labelled, coord=coord, intrinsics=K.copy(),
                     instances=instances, frame_id=ref.frame_id,
                     info={"layout": self.layout, "source": str(base)})

    def _pickled_gt(self, ref: FrameRef) -> dict[int, tuple[np.ndarray, np.ndarray, bool]] | None:
        """NOCS ``gts`` pickle labels of a frame, keyed by instance id, if such a file exists.

        NOCS stores them as ``<data>/gts/<split>/results_<split>_<scene>_<frame>.pkl`` with
        ``gt_RTs``, ``gt_scales``, ``gt_handle_visibility`` and ``gt_class_ids``, listed in
        instance order of the frame's meta.txt (distractors excluded).
        """
        candidates = list(self.root.parent.rglob(f"results_*_{ref.folder.name}_{ref.frame_id}.pkl"))
        if not candidates:
            return None
        with open(candidates[0], "rb") as f:
            gt = pickle.load(f)  # noqa: S301 - explicitly trusted by the user
        meta = _parse_meta_txt(ref.folder / f"{ref.frame_id}_meta.txt", self.layout)
        ids = [i for i, (c, _) in sorted(meta.items()) if c != 0]
        out = {}
        for k, inst in enumerate(ids[: len(gt["gt_RTs"])]):
            out[inst] = (np.asarray(gt["gt_RTs"][k], dtype=np.float64),
                         np.asarray(gt["gt_scales"][k], dtype=np.float64),
                         bool(gt.get("gt_handle_visibility", [1] * len(ids))[k]))
        return out
