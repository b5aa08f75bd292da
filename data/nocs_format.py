"""Frames on disk in the NOCS layout, plus a JSON sidecar with the full 9-DoF labels.

Per frame ``{id}``::

    {id}_color.png        8-bit RGB (stored BGR by OpenCV)
    {id}_depth.png        uint16 millimetres, 0 = invalid (clean render)
    {id}_depth_noisy.png  uint16 millimetres, SimKinect noise (when generated)
    {id}_mask.png         uint8, 255 background, 1-based instance ids
    {id}_coord.png        NOCS coordinate map, encoded so that NOCS's decoding returns
                          the normalised canonical coordinates ``inverse(sRT) @ p``
    {id}_meta.txt         ``inst_id cls_id synset_id model_id`` per instance (NOCS CAMERA)
    {id}_meta.json        intrinsics (3x3), camera_pose (4x4, world from OpenCV camera),
                          instances [{instance_id, class_id, model_id, sRT, scales,
                          handle_visible, visible_pixels}], scene/view ids

The sidecar is written last, each file through a temporary name and a rename, so a frame
whose ``_meta.json`` exists is complete; a generator killed half-way leaves no partial file
and resumes from the first frame without a sidecar.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from data.atomic import write_atomic, write_json_atomic, write_text_atomic
from data.conventions import (
    DEPTH_PNG_SCALE,
    MASK_BACKGROUND,
    SHAPENET_SYNSETS,
    category_name,
    decode_nocs_coord_bgr,
    encode_nocs_coord_bgr,
)
from data.jsonio import read_json

SIDECAR_VERSION = 1


@dataclass
class InstanceLabel:
    """Ground truth of one object in one frame (camera frame, NOCS 9-DoF form)."""

    instance_id: int
    class_id: int
    model_id: str
    sRT: np.ndarray
    scales: np.ndarray
    handle_visible: bool = True
    visible_pixels: int = -1

    def to_json(self) -> dict[str, Any]:
        return {
            "instance_id": int(self.instance_id),
            "class_id": int(self.class_id),
            "model_id": str(self.model_id),
            "sRT": np.asarray(self.sRT, dtype=np.float64).tolist(),
            "scales": np.asarray(self.scales, dtype=np.float64).tolist(),
            "handle_visible": bool(self.handle_visible),
            "visible_pixels": int(self.visible_pixels),
        }

    @classmethod
    def from_json(cls, d: dict[str, Any], where: str = "") -> InstanceLabel:
        try:
            sRT = np.asarray(d["sRT"], dtype=np.float64)
            scales = np.asarray(d["scales"], dtype=np.float64)
            label = cls(
                instance_id=int(d["instance_id"]),
                class_id=int(d["class_id"]),
                model_id=str(d["model_id"]),
                sRT=sRT,
                scales=scales,
                handle_visible=bool(d.get("handle_visible", True)),
                visible_pixels=int(d.get("visible_pixels", -1)),
            )
        except KeyError as e:
            raise ValueError(f"{where}: instance is missing field {e.args[0]!r}") from None
        if sRT.shape != (4, 4) or scales.shape != (3,):
            raise ValueError(f"{where}: instance {label.instance_id}: sRT must be 4x4 and scales 3, got {sRT.shape}, {scales.shape}")
        if not (np.isfinite(sRT).all() and np.isfinite(scales).all()):
            raise ValueError(f"{where}: instance {label.instance_id}: non-finite sRT or scales")
        return label


@dataclass
class Frame:
    """One RGB-D frame with its labels, in memory.

    ``rgb`` uint8 (H, W, 3) RGB; ``depth`` float32 (H, W) metres, 0 invalid; ``mask`` int32
    (H, W) instance ids, 0 background; ``coord`` float32 (H, W, 3) normalised canonical
    coordinates in [-0.5, 0.5] (0 outside objects) or None; ``intrinsics`` (3, 3);
    ``camera_pose`` (4, 4) ``T_world_from_cv`` or None when unknown.
    """

    rgb: np.ndarray
    depth: np.ndarray
    mask: np.ndarray
    intrinsics: np.ndarray
    instances: list[InstanceLabel] = field(default_factory=list)
    coord: np.ndarray | None = None
    camera_pose: np.ndarray | None = None
    depth_noisy: np.ndarray | None = None
    frame_id: str = ""
    info: dict[str, Any] = field(default_factory=dict)

    @property
    def shape(self) -> tuple[int, int]:
        return self.depth.shape  # type: ignore[return-value]

    def validate(self, where: str = "frame") -> None:
        """Raise ``ValueError`` naming the mismatching field."""
        h, w = self.depth.shape
        checks = {"rgb": self.rgb.shape[:2], "mask": self.mask.shape}
        if self.coord is not None:
            checks["coord"] = self.coord.shape[:2]
        if self.depth_noisy is not None:
            checks["depth_noisy"] = self.depth_noisy.shape
        for name, shp in checks.items():
            if tuple(shp) != (h, w):
                raise ValueError(f"{where}: {name} is {tuple(shp)} but depth is {(h, w)}")
        if self.intrinsics.shape != (3, 3):
            raise ValueError(f"{where}: intrinsics must be 3x3, got {self.intrinsics.shape}")


# --------------------------------------------------------------------------- writing


def frame_paths(folder: str | os.PathLike[str], frame_id: str) -> dict[str, Path]:
    """Paths of every file of a frame."""
    folder = Path(folder)
    names = ("color", "depth", "depth_noisy", "mask", "coord", "meta_txt", "meta_json")
    files = ("color.png", "depth.png", "depth_noisy.png", "mask.png", "coord.png", "meta.txt", "meta.json")
    return {n: folder / f"{frame_id}_{f}" for n, f in zip(names, files, strict=True)}


def is_frame_complete(folder: str | os.PathLike[str], frame_id: str) -> bool:
    """True when the frame's sidecar (written last) exists."""
    return frame_paths(folder, frame_id)["meta_json"].exists()


def _write_png(path: Path, img: np.ndarray, compression: int) -> None:
    ok, buf = cv2.imencode(".png", img, [cv2.IMWRITE_PNG_COMPRESSION, compression])
    if not ok:
        raise OSError(f"could not encode {path}")

    def _w(tmp: str) -> None:
        with open(tmp, "wb") as f:
            f.write(buf.tobytes())

    write_atomic(path, _w)


def depth_to_png(depth: np.ndarray) -> np.ndarray:
    """uint16 millimetres of float metres (invalid and out-of-range values become 0)."""
    d = np.asarray(depth, dtype=np.float64)
    mm = np.rint(np.where(np.isfinite(d) & (d > 0), d, 0.0) * DEPTH_PNG_SCALE)
    mm[mm > 65535] = 0
    return mm.astype(np.uint16)


def write_frame(folder: str | os.PathLike[str], frame_id: str, frame: Frame, *, png_compression: int = 1) -> None:
    """Write all files of ``frame``; the JSON sidecar last (it marks the frame complete)."""
    frame.validate(f"frame {frame_id}")
    p = frame_paths(folder, frame_id)
    _write_png(p["color"], np.ascontiguousarray(frame.rgb[..., ::-1]), png_compression)
    _write_png(p["depth"], depth_to_png(frame.depth), png_compression)
    if frame.depth_noisy is not None:
        _write_png(p["depth_noisy"], depth_to_png(frame.depth_noisy), png_compression)
    if frame.mask.max(initial=0) >= MASK_BACKGROUND:
        raise ValueError(f"frame {frame_id}: at most 254 instances fit a NOCS mask")
    mask = np.where(frame.mask > 0, frame.mask, MASK_BACKGROUND).astype(np.uint8)
    _write_png(p["mask"], mask, png_compression)
    if frame.coord is not None:
        _write_png(p["coord"], encode_nocs_coord_bgr(frame.coord, frame.mask > 0), png_compression)
    lines = []
    for inst in frame.instances:
        name = category_name(inst.class_id)
        lines.append(f"{inst.instance_id} {inst.class_id} {SHAPENET_SYNSETS[name]} {inst.model_id}")
    write_text_atomic(p["meta_txt"], "\n".join(lines) + ("\n" if lines else ""))
    sidecar = {
        "version": SIDECAR_VERSION,
        "frame_id": frame_id,
        "height": int(frame.depth.shape[0]),
        "width": int(frame.depth.shape[1]),
        "intrinsics": np.asarray(frame.intrinsics, dtype=np.float64).tolist(),
        "camera_pose": None if frame.camera_pose is None else np.asarray(frame.camera_pose).tolist(),
        "instances": [inst.to_json() for inst in frame.instances],
        "has_depth_noisy": frame.depth_noisy is not None,
        **{k: v for k, v in frame.info.items() if k not in ("instances", "intrinsics", "camera_pose")},
    }
    write_json_atomic(p["meta_json"], sidecar)


# --------------------------------------------------------------------------- reading


def read_png(path: Path, flags: int = cv2.IMREAD_UNCHANGED) -> np.ndarray:
    """Read a PNG with OpenCV; ``ValueError`` naming the file if missing or corrupt."""
    if not path.exists():
        raise FileNotFoundError(f"missing image: {path}")
    img = cv2.imread(str(path), flags)
    if img is None:
        raise ValueError(f"corrupt or unreadable image: {path}")
    return img


def read_depth_png(path: Path) -> np.ndarray:
    """float32 metres of a depth PNG: uint16 mm, or NOCS CAMERA's 3-channel
    ``ch1 * 256 + ch2`` (OpenCV's BGR order), whose value 32001 means no depth.
    A single-channel 8-bit PNG is refused (it cannot hold millimetres)."""
    img = read_png(path)
    if img.ndim == 2 and img.dtype != np.uint16:
        raise ValueError(f"{path}: depth PNG is {img.dtype}, but depth PNGs must be 16-bit (uint16) millimetres")
    if img.ndim == 3:
        img = img[..., 1].astype(np.uint32) * 256 + img[..., 2].astype(np.uint32)
        img = np.where(img == 32001, 0, img)
    if img.ndim != 2:
        raise ValueError(f"{path}: expected a single-channel depth image, got shape {img.shape}")
    return img.astype(np.float32) / DEPTH_PNG_SCALE


def check_depth(depth: np.ndarray, where: str = "depth") -> np.ndarray:
    """``depth`` as float32 metres, 0 = invalid; ``ValueError`` naming ``where`` when it
    holds NaN / inf or negative values (invalid pixels must be 0)."""
    d = np.asarray(depth, dtype=np.float32)
    bad = ~np.isfinite(d)
    if bad.any():
        raise ValueError(f"{where}: {int(bad.sum())} depth values are NaN or inf; mark invalid pixels with 0")
    if (d < 0).any():
        raise ValueError(f"{where}: {int((d < 0).sum())} depth values are negative (min {float(d.min()):g}); "
                         f"depth is metres, 0 = invalid")
    return d


def check_intrinsics(K: np.ndarray, where: str = "intrinsics") -> np.ndarray:
    """``K`` as a float64 3x3 pinhole matrix ``[[fx, s, cx], [0, fy, cy], [0, 0, 1]]``;
    ``ValueError`` naming ``where`` otherwise (a transposed matrix is named as such)."""
    K = np.asarray(K, dtype=np.float64)
    if K.shape != (3, 3) or not np.isfinite(K).all():
        raise ValueError(f"{where}: intrinsics must be a finite 3x3 matrix, got {K.tolist()}")
    if not (K[0, 0] > 0 and K[1, 1] > 0):
        raise ValueError(f"{where}: intrinsics need positive focal lengths, got {K.tolist()}")
    if K[1, 0] != 0 or K[2].tolist() != [0.0, 0.0, 1.0]:
        hint = " (transposed? cx, cy belong in the last column)" if K[:2, 2].tolist() == [0.0, 0.0] else ""
        raise ValueError(f"{where}: intrinsics must be [[fx, 0, cx], [0, fy, cy], [0, 0, 1]], got {K.tolist()}{hint}")
    return K


def read_mask_png(path: Path) -> np.ndarray:
    """int32 instance ids (0 background) of a NOCS mask PNG (channel 2 when 3-channel)."""
    img = read_png(path)
    if img.ndim == 3:
        img = img[..., 2]
    m = img.astype(np.int32)
    m[m == MASK_BACKGROUND] = 0
    return m


def read_sidecar(path: Path) -> dict[str, Any]:
    """The parsed ``_meta.json``; clear errors for a missing, corrupt or incomplete file."""
    d = read_json(path, "frame sidecar")
    for key in ("intrinsics", "instances"):
        if key not in d:
            raise ValueError(f"{path}: sidecar has no field {key!r}")
    return d


def read_frame(folder: str | os.PathLike[str], frame_id: str, *, load_coord: bool = True,
               load_noisy: bool = True) -> Frame:
    """Read a frame written by :func:`write_frame` (the project's SAPIEN layout)."""
    p = frame_paths(folder, frame_id)
    side = read_sidecar(p["meta_json"])
    where = str(p["meta_json"])
    rgb = read_png(p["color"], cv2.IMREAD_COLOR)[..., ::-1].copy()
    depth = read_depth_png(p["depth"])
    mask = read_mask_png(p["mask"])
    coord = decode_nocs_coord_bgr(read_png(p["coord"], cv2.IMREAD_COLOR)) if load_coord and p["coord"].exists() else None
    noisy = read_depth_png(p["depth_noisy"]) if load_noisy and side.get("has_depth_noisy") else None
    try:
        K = np.asarray(side["intrinsics"], dtype=np.float64)
    except (TypeError, ValueError):  # ragged lists or text make no matrix
        raise ValueError(f"{where}: field 'intrinsics' must be a finite 3x3 matrix") from None
    K = check_intrinsics(K, f"{where}: field 'intrinsics'")
    pose = side.get("camera_pose")
    frame = Frame(
        rgb=rgb,
        depth=depth,
        mask=mask,
        coord=coord,
        intrinsics=K,
        camera_pose=None if pose is None else np.asarray(pose, dtype=np.float64),
        instances=[InstanceLabel.from_json(d, where) for d in side["instances"]],
        depth_noisy=noisy,
        frame_id=frame_id,
        info={k: v for k, v in side.items() if k not in ("instances", "intrinsics", "camera_pose")},
    )
    frame.validate(str(p["meta_json"].parent / frame_id))
    return frame
