"""The project's conventions, written down once.

Frames
------
* **World**: z up, metres (SAPIEN). The table top is the plane ``z = TableSpec.top_z``
  (0 by default) and the table centre is the origin in x and y.
* **Camera**: OpenCV for every image, intrinsics and pose on disk and in memory
  (x right, y down, z forward). SAPIEN's camera *entity* frame is x forward, y left,
  z up; :func:`opencv_from_sapien_entity` is the one conversion between the two.
  A camera pose ``camera_pose`` is always ``T_world_from_cv`` (4x4).
* **Object canonical frame** (NOCS): y up, origin at the centre of the tight axis-aligned
  bounding box of the model in this frame, metres. A mug's handle points along canonical
  +x (:data:`MUG_HANDLE_AXIS`). An object standing upright on the table has canonical +y
  along world +z: ``R_world_from_canonical = Rz(yaw) @ UPRIGHT``.
* **NOCS coordinates** of a canonical point ``p``: ``p / diag + 0.5`` where ``diag`` is the
  length of the box diagonal, so the box lies inside the unit cube centred at 0.5.

9-DoF pose
----------
Stored the NOCS way: ``sRT`` (4x4) = ``[[s R, t], [0, 1]]`` maps the *normalised* canonical
frame (box diagonal 1) into the camera frame, ``t`` being the box centre in metres, and
``scales`` (3,) = box extents / s, with unit norm (the thesis's aspect ratio). Hence
``s = diag`` (metres) and metric extents ``= s * scales``. Box corners are
``sRT @ (+-scales / 2)`` in :data:`NOCS_CORNER_SIGNS` order.

Categories and symmetry
-----------------------
Ids follow NOCS (0 background ... 6 mug); tabletop data uses bottle, bowl, can and mug.
Bottle, bowl and can are symmetric about canonical y; a mug only when its handle is not
visible in the view.

Depth
-----
In memory: float32 metres, 0 = invalid. On disk: 16-bit PNG in millimetres.
"""

from __future__ import annotations

import math
import os
from collections.abc import Iterable

import numpy as np

# --------------------------------------------------------------------------- categories

CATEGORY_IDS: dict[str, int] = {
    "bottle": 1,
    "bowl": 2,
    "camera": 3,
    "can": 4,
    "laptop": 5,
    "mug": 6,
}
"""NOCS class ids; 0 is background."""

CATEGORY_NAMES: dict[int, str] = {v: k for k, v in CATEGORY_IDS.items()}
CLASS_NAMES: tuple[str, ...] = ("BG", "bottle", "bowl", "camera", "can", "laptop", "mug")
"""Index = class id, as NOCS's ``synset_names``."""

TABLETOP_CATEGORIES: tuple[str, ...] = ("bottle", "bowl", "can", "mug")
"""The four categories of the thesis's tabletop scenes."""
TABLETOP_CLASS_IDS: tuple[int, ...] = tuple(CATEGORY_IDS[c] for c in TABLETOP_CATEGORIES)
"""Their class ids: (1, 2, 4, 6)."""

SHAPENET_SYNSETS: dict[str, str] = {
    "bottle": "02876657",
    "bowl": "02880940",
    "camera": "02942699",
    "can": "02946921",
    "laptop": "03642806",
    "mug": "03797390",
}
SYNSET_TO_CATEGORY: dict[str, str] = {v: k for k, v in SHAPENET_SYNSETS.items()}

ALWAYS_SYMMETRIC_CLASS_IDS: frozenset[int] = frozenset({1, 2, 4})
MUG_CLASS_ID = CATEGORY_IDS["mug"]
MUG_HANDLE_AXIS = np.array([1.0, 0.0, 0.0])
"""Unit vector along which a mug's handle points, in its canonical frame."""


def category_id(name: str) -> int:
    """Class id of a category name; ``ValueError`` naming the culprit if unknown."""
    try:
        return CATEGORY_IDS[name]
    except KeyError:
        raise ValueError(
            f"unknown category {name!r}; expected one of {sorted(CATEGORY_IDS)}"
        ) from None


def category_name(class_id: int) -> str:
    """Category name of a class id (1..6); ``ValueError`` if unknown."""
    try:
        return CATEGORY_NAMES[int(class_id)]
    except KeyError:
        raise ValueError(f"unknown class id {class_id!r}; expected 1..6") from None


def is_symmetric(class_id: int, handle_visible: bool = True) -> bool:
    """True when the pose is only defined up to a rotation about canonical y."""
    class_id = int(class_id)
    if class_id in ALWAYS_SYMMETRIC_CLASS_IDS:
        return True
    return class_id == MUG_CLASS_ID and not handle_visible


# --------------------------------------------------------------------------- rotations


def rot_x(angle: float) -> np.ndarray:
    """3x3 rotation about x by ``angle`` radians."""
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def rot_y(angle: float) -> np.ndarray:
    """3x3 rotation about y by ``angle`` radians."""
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def rot_z(angle: float) -> np.ndarray:
    """3x3 rotation about z by ``angle`` radians."""
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


UPRIGHT: np.ndarray = rot_x(math.pi / 2)
"""``R_world_from_canonical`` of an upright object with zero yaw: canonical y -> world z,
canonical z -> world -y, canonical x -> world x."""


def upright_pose(x: float, y: float, z: float, yaw: float) -> np.ndarray:
    """4x4 world pose of an upright object whose canonical origin is at (x, y, z) metres."""
    T = np.eye(4)
    T[:3, :3] = rot_z(yaw) @ UPRIGHT
    T[:3, 3] = (x, y, z)
    return T


def quat_wxyz_from_matrix(R: np.ndarray) -> np.ndarray:
    """Unit quaternion (w, x, y, z) with w >= 0 of a 3x3 rotation (SAPIEN's order)."""
    R = np.asarray(R, dtype=np.float64)
    tr = R[0, 0] + R[1, 1] + R[2, 2]
    if tr > 0:
        s = math.sqrt(tr + 1.0) * 2
        q = [0.25 * s, (R[2, 1] - R[1, 2]) / s, (R[0, 2] - R[2, 0]) / s, (R[1, 0] - R[0, 1]) / s]
    elif R[0, 0] > R[1, 1] and R[0, 0] > R[2, 2]:
        s = math.sqrt(1.0 + R[0, 0] - R[1, 1] - R[2, 2]) * 2
        q = [(R[2, 1] - R[1, 2]) / s, 0.25 * s, (R[0, 1] + R[1, 0]) / s, (R[0, 2] + R[2, 0]) / s]
    elif R[1, 1] > R[2, 2]:
        s = math.sqrt(1.0 + R[1, 1] - R[0, 0] - R[2, 2]) * 2
        q = [(R[0, 2] - R[2, 0]) / s, (R[0, 1] + R[1, 0]) / s, 0.25 * s, (R[1, 2] + R[2, 1]) / s]
    else:
        s = math.sqrt(1.0 + R[2, 2] - R[0, 0] - R[1, 1]) * 2
        q = [(R[1, 0] - R[0, 1]) / s, (R[0, 2] + R[2, 0]) / s, (R[1, 2] + R[2, 1]) / s, 0.25 * s]
    q = np.asarray(q)
    q /= np.linalg.norm(q)
    return -q if q[0] < 0 else q


def matrix_from_quat_wxyz(q: Iterable[float]) -> np.ndarray:
    """3x3 rotation of a quaternion (w, x, y, z); the quaternion is normalised first."""
    w, x, y, z = np.asarray(list(q), dtype=np.float64) / np.linalg.norm(list(q))
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def tilt_deg(R_world_from_canonical: np.ndarray) -> float:
    """Angle (degrees) between an object's canonical up axis (y) and world +z."""
    up = np.asarray(R_world_from_canonical)[:3, 1]
    c = float(np.clip(up[2] / max(np.linalg.norm(up), 1e-12), -1.0, 1.0))
    return math.degrees(math.acos(c))


# --------------------------------------------------------------------------- cameras

CV_FROM_SAPIEN_ENTITY: np.ndarray = np.array(
    [[0.0, -1.0, 0.0], [0.0, 0.0, -1.0], [1.0, 0.0, 0.0]]
)
"""Rotation taking vectors from SAPIEN's camera entity frame (x forward, y left, z up) to
the OpenCV camera frame (x right, y down, z forward)."""


def opencv_from_sapien_entity(T_world_from_entity: np.ndarray) -> np.ndarray:
    """``T_world_from_cv`` (4x4) of a camera whose SAPIEN entity pose is ``T_world_from_entity``.

    The single place where SAPIEN's camera convention meets OpenCV's; its inverse is
    :func:`sapien_entity_from_opencv`.
    """
    T = np.asarray(T_world_from_entity, dtype=np.float64).copy()
    T[:3, :3] = T[:3, :3] @ CV_FROM_SAPIEN_ENTITY.T
    return T


def sapien_entity_from_opencv(T_world_from_cv: np.ndarray) -> np.ndarray:
    """Inverse of :func:`opencv_from_sapien_entity`: the entity pose to give SAPIEN."""
    T = np.asarray(T_world_from_cv, dtype=np.float64).copy()
    T[:3, :3] = T[:3, :3] @ CV_FROM_SAPIEN_ENTITY
    return T


def look_at_opencv(eye: Iterable[float], target: Iterable[float], up_hint: Iterable[float] = (0, 0, 1)) -> np.ndarray:
    """``T_world_from_cv`` of a camera at ``eye`` looking at ``target`` (world, metres).

    The image's up direction (-y_cv) is the projection of ``up_hint``; when the view is
    parallel to ``up_hint`` (top-down), world +x is used as the image up direction.
    """
    eye = np.asarray(list(eye), dtype=np.float64)
    z = np.asarray(list(target), dtype=np.float64) - eye
    n = np.linalg.norm(z)
    if n < 1e-9:
        raise ValueError("look_at_opencv: eye and target coincide")
    z /= n
    up = np.asarray(list(up_hint), dtype=np.float64)
    if abs(float(np.dot(up / np.linalg.norm(up), z))) > 1 - 1e-6:
        up = np.array([1.0, 0.0, 0.0])
    x = np.cross(z, up)  # right = forward x up  (y_cv = down)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    T = np.eye(4)
    T[:3, 0], T[:3, 1], T[:3, 2], T[:3, 3] = x, y, z, eye
    return T


def intrinsics_from_fovy(width: int, height: int, fovy: float) -> np.ndarray:
    """3x3 OpenCV intrinsics of a SAPIEN camera with vertical field of view ``fovy`` (radians).

    fy = (h/2) / tan(fovy/2), fx = fy. SAPIEN reports the principal point as (w/2, h/2) in
    continuous image coordinates; in OpenCV's convention (pixel u's centre at u) that is
    (w/2 - 0.5, h/2 - 0.5), as in NOCS CAMERA's (319.5, 239.5). Verified against SAPIEN's
    'Position' picture in tests/data/test_render.py.
    """
    fy = (height / 2.0) / math.tan(fovy / 2.0)
    return np.array([[fy, 0.0, width / 2.0 - 0.5], [0.0, fy, height / 2.0 - 0.5], [0.0, 0.0, 1.0]])


# NOCS dataset intrinsics.
NOCS_CAMERA_INTRINSICS = np.array([[577.5, 0.0, 319.5], [0.0, 577.5, 239.5], [0.0, 0.0, 1.0]])
NOCS_REAL_INTRINSICS = np.array(
    [[591.0125, 0.0, 322.525], [0.0, 590.16775, 244.11084], [0.0, 0.0, 1.0]]
)


def backproject(depth: np.ndarray, K: np.ndarray) -> np.ndarray:
    """(H, W, 3) camera-frame points (metres, OpenCV) of a depth image; invalid pixels give 0."""
    depth = np.asarray(depth, dtype=np.float32)
    h, w = depth.shape
    u = np.arange(w, dtype=np.float32)[None, :]
    v = np.arange(h, dtype=np.float32)[:, None]
    x = (u - K[0, 2]) / K[0, 0] * depth
    y = (v - K[1, 2]) / K[1, 1] * depth
    return np.stack([x, y, depth], axis=-1)


# --------------------------------------------------------------------------- 9-DoF poses

NOCS_CORNER_SIGNS: np.ndarray = np.array(
    [
        [+1, +1, +1],
        [+1, +1, -1],
        [-1, +1, +1],
        [-1, +1, -1],
        [+1, -1, +1],
        [+1, -1, -1],
        [-1, -1, +1],
        [-1, -1, -1],
    ],
    dtype=np.float64,
)
"""NOCS box corner order (+x+y+z), (+x+y-z), (-x+y+z), (-x+y-z), (+x-y+z), (+x-y-z),
(-x-y+z), (-x-y-z); corner i of a box with ``scales`` is ``NOCS_CORNER_SIGNS[i] * scales / 2``."""


def box_corners(scales: np.ndarray) -> np.ndarray:
    """(8, 3) corners of a canonical box of extents ``scales``, NOCS order."""
    return NOCS_CORNER_SIGNS * (np.asarray(scales, dtype=np.float64) / 2.0)


def make_sRT(R: np.ndarray, t: np.ndarray, s: float) -> np.ndarray:
    """4x4 ``[[s R, t], [0, 1]]``."""
    T = np.eye(4)
    T[:3, :3] = s * np.asarray(R, dtype=np.float64)
    T[:3, 3] = t
    return T


def split_sRT(sRT: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
    """(R, t, s) of a similarity ``sRT``: ``s = cbrt(det(sR))``, ``R = sR / s``."""
    sRT = np.asarray(sRT, dtype=np.float64)
    sR = sRT[:3, :3]
    det = float(np.linalg.det(sR))
    if not np.isfinite(det) or det <= 0:
        raise ValueError(f"sRT is not a proper similarity (det(sR) = {det})")
    s = det ** (1.0 / 3.0)
    return sR / s, sRT[:3, 3].copy(), s


def nine_dof_from_metric(
    T_cam_from_canonical: np.ndarray, extents: np.ndarray, scale: float = 1.0
) -> tuple[np.ndarray, np.ndarray]:
    """NOCS ``(sRT, scales)`` of a box-centred object.

    ``T_cam_from_canonical`` is the rigid 4x4 placing the metric canonical frame in the
    camera frame; ``extents`` (3,) are the model's box extents in metres before the
    uniform ``scale`` factor applied to it in the scene.
    """
    ext = np.asarray(extents, dtype=np.float64) * float(scale)
    diag = float(np.linalg.norm(ext))
    if not np.isfinite(diag) or diag <= 0:
        raise ValueError(f"extents must be positive, got {extents!r}")
    T = np.asarray(T_cam_from_canonical, dtype=np.float64)
    return make_sRT(T[:3, :3], T[:3, 3], diag), ext / diag


def nocs_from_canonical(p: np.ndarray, diag: float) -> np.ndarray:
    """NOCS coordinates ``p / diag + 0.5`` of canonical points in metres."""
    return np.asarray(p) / diag + 0.5


# --------------------------------------------------------------------------- images on disk

DEPTH_PNG_SCALE = 1000.0
"""Depth PNG units per metre (millimetres)."""

MASK_BACKGROUND = 255
"""Background value of a NOCS mask PNG; instance ids are 1-based."""


def encode_nocs_coord_bgr(canonical_centred: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """uint8 (H, W, 3) BGR image of normalised canonical coordinates in [-0.5, 0.5].

    Written so that NOCS's decoding (BGR to RGB, /255, z = 1 - z, minus 0.5) returns them:
    R = (x + 0.5) * 255, G = (y + 0.5) * 255, B = (0.5 - z) * 255. Invalid pixels are 0.
    """
    c = np.asarray(canonical_centred, dtype=np.float64)
    rgb = np.stack([c[..., 0] + 0.5, c[..., 1] + 0.5, 0.5 - c[..., 2]], axis=-1)
    img = np.clip(np.rint(rgb * 255.0), 0, 255).astype(np.uint8)[..., ::-1]
    img[~valid] = 0
    return np.ascontiguousarray(img)


def decode_nocs_coord_bgr(img_bgr: np.ndarray) -> np.ndarray:
    """float32 (H, W, 3) canonical coordinates in [-0.5, 0.5] from a coord PNG read by OpenCV."""
    rgb = np.asarray(img_bgr)[..., :3][..., ::-1].astype(np.float32) / 255.0
    rgb[..., 2] = 1.0 - rgb[..., 2]
    return rgb - 0.5


# --------------------------------------------------------------------------- rendering env


def configure_cpu_vulkan() -> None:
    """Point Vulkan at Mesa's lavapipe when no GPU driver is configured.

    Called by :mod:`data.render` before SAPIEN creates a renderer, so that users never set
    ``VK_ICD_FILENAMES`` themselves. Leaves an explicit user setting, or an NVIDIA ICD on a
    GPU machine, untouched.
    """
    if os.environ.get("VK_ICD_FILENAMES") or os.environ.get("VK_DRIVER_FILES"):
        return
    icd_dirs = ("/usr/share/vulkan/icd.d", "/etc/vulkan/icd.d")
    for d in icd_dirs:
        if os.path.isdir(d) and any(f.startswith("nvidia") for f in os.listdir(d)):
            return
    for d in icd_dirs:
        if os.path.isdir(d):
            for f in sorted(os.listdir(d)):
                if f.startswith("lvp_icd"):
                    os.environ["VK_ICD_FILENAMES"] = os.path.join(d, f)
                    return
