"""Mesh primitives of the procedural generators: surfaces of revolution, swept tubes, prisms.

Every primitive returns a :class:`SurfaceMesh`: a render mesh whose vertices are split at
UV seams and sharp creases (so that per-vertex normals shade correctly) and whose
:meth:`SurfaceMesh.geometry` welds the duplicates back into a closed, watertight
``trimesh.Trimesh``.

Profiles are polylines in the half plane ``(r, y)``, ``r >= 0`` (metres, y up), traversed
counter-clockwise around the solid they bound (the solid lies on the left of the direction
of travel). Revolving maps ``(r, y)`` at angle ``theta`` to ``(r cos theta, y, r sin theta)``;
theta = 0 is canonical +x, the side a mug's handle sits on.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import trimesh

from data.atomic import write_text_atomic

AXIS_EPS = 1e-9
"""Profile points with ``r`` below this lie on the axis of revolution."""


@dataclass
class SurfaceMesh:
    """A triangle mesh for rendering.

    ``vertices`` (V, 3) metres, ``normals`` (V, 3) unit outward, ``uvs`` (V, 2) in [0, 1]
    (OBJ convention: v = 0 is the bottom row of the texture image) or None, ``faces`` (F, 3)
    int, counter-clockwise seen from outside.
    """

    vertices: np.ndarray
    normals: np.ndarray
    uvs: np.ndarray | None
    faces: np.ndarray

    def geometry(self) -> trimesh.Trimesh:
        """The same surface with coincident vertices welded (no normals, no UVs)."""
        mesh = trimesh.Trimesh(self.vertices.copy(), self.faces.copy(), process=False)
        mesh.merge_vertices(merge_tex=True, merge_norm=True)
        mesh.remove_unreferenced_vertices()
        return mesh

    def transformed(self, offset: np.ndarray) -> SurfaceMesh:
        """Translated copy (``offset`` (3,) metres)."""
        return SurfaceMesh(self.vertices + np.asarray(offset, dtype=np.float64), self.normals.copy(),
                           None if self.uvs is None else self.uvs.copy(), self.faces.copy())


def concatenate(meshes: list[SurfaceMesh]) -> SurfaceMesh:
    """One render mesh holding all of ``meshes`` (UVs kept only when all have them)."""
    offsets = np.cumsum([0] + [len(m.vertices) for m in meshes[:-1]])
    uvs = None
    if all(m.uvs is not None for m in meshes):
        uvs = np.concatenate([m.uvs for m in meshes])
    return SurfaceMesh(
        np.concatenate([m.vertices for m in meshes]),
        np.concatenate([m.normals for m in meshes]),
        uvs,
        np.concatenate([m.faces + o for m, o in zip(meshes, offsets, strict=True)]),
    )


# --------------------------------------------------------------------------- profiles


def arc(center: tuple[float, float], radius: float, a0: float, a1: float, n: int) -> np.ndarray:
    """(n, 2) points of a circular arc from angle ``a0`` to ``a1`` (radians, both included)."""
    a = np.linspace(a0, a1, n)
    return np.stack([center[0] + radius * np.cos(a), center[1] + radius * np.sin(a)], axis=1)


def dedupe(points: np.ndarray, tol: float = 1e-7) -> np.ndarray:
    """Drop consecutive points closer than ``tol`` (keeps the first of each run)."""
    points = np.asarray(points, dtype=np.float64)
    keep = np.ones(len(points), dtype=bool)
    keep[1:] = np.linalg.norm(np.diff(points, axis=0), axis=1) > tol
    return points[keep]


def profile_signed_area(profile: np.ndarray, closed_loop: bool) -> float:
    """Shoelace area of a profile; positive when counter-clockwise (solid on the left).

    An open profile is closed along the axis of revolution (its ends lie on it).
    """
    p = np.asarray(profile, dtype=np.float64)
    x, y = p[:, 0], p[:, 1]
    return 0.5 * float(np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y))


def _runs(profile: np.ndarray, closed_loop: bool, crease_deg: float) -> list[np.ndarray]:
    """Split a profile at creases into smooth runs (crease points belong to both sides)."""
    p = profile
    n = len(p)
    if closed_loop:
        d_in = p - np.roll(p, 1, axis=0)
        d_out = np.roll(p, -1, axis=0) - p
    else:
        d_in = np.vstack([p[1] - p[0], np.diff(p, axis=0)])
        d_out = np.vstack([np.diff(p, axis=0), p[-1] - p[-2]])
    cos = np.sum(d_in * d_out, axis=1) / np.maximum(
        np.linalg.norm(d_in, axis=1) * np.linalg.norm(d_out, axis=1), 1e-15)
    crease = cos < math.cos(math.radians(crease_deg))
    if not closed_loop:
        crease[0] = crease[-1] = False
        cuts = [0] + [i for i in range(1, n - 1) if crease[i]] + [n - 1]
        return [p[a:b + 1] for a, b in zip(cuts[:-1], cuts[1:], strict=True)]
    idx = np.flatnonzero(crease)
    if len(idx) == 0:
        return [np.vstack([p, p[:1]])]
    runs = []
    for a, b in zip(idx, np.roll(idx, -1), strict=True):
        if b <= a:
            b += n
        runs.append(np.vstack([p[np.arange(a, b + 1) % n]]))
    return runs


def revolve(
    profile: np.ndarray,
    segments: int = 48,
    *,
    closed_loop: bool = False,
    crease_deg: float = 35.0,
    v_range: tuple[float, float] | None = None,
    partial: bool = False,
) -> SurfaceMesh:
    """Surface of revolution of a counter-clockwise ``(r, y)`` profile about the y axis.

    An open profile must start and end on the axis (``r = 0``): the surface is then closed.
    A ``closed_loop`` profile (no point on the axis) gives a closed ring (a label band).
    UVs: ``u = theta / 2 pi``, ``v = (y - v_range[0]) / (v_range[1] - v_range[0])``
    (default: the profile's y extent). ``segments`` angular steps. ``partial``: the profile
    is one piece of a longer counter-clockwise profile (its ends need not lie on the axis);
    pieces revolved with the same ``segments`` share their boundary rings exactly.
    """
    p = dedupe(np.asarray(profile, dtype=np.float64))
    if closed_loop and np.linalg.norm(p[0] - p[-1]) < 1e-9:
        p = p[:-1]
    if len(p) < (3 if closed_loop else 2):
        raise ValueError(f"revolve: profile needs more points, got {len(p)}")
    if np.any(p[:, 0] < -AXIS_EPS):
        raise ValueError("revolve: profile has points with r < 0")
    if not closed_loop and not partial and (p[0, 0] > 1e-7 or p[-1, 0] > 1e-7):
        raise ValueError(f"revolve: an open profile must start and end on the axis, got r = {p[0, 0]}, {p[-1, 0]}")
    if not partial and profile_signed_area(p, closed_loop) <= 0:
        raise ValueError("revolve: profile must run counter-clockwise around the solid (r right, y up)")
    p[:, 0] = np.maximum(p[:, 0], 0.0)
    y0, y1 = v_range if v_range is not None else (float(p[:, 1].min()), float(p[:, 1].max()))
    theta = 2.0 * math.pi * np.arange(segments + 1) / segments
    cos_t, sin_t = np.cos(theta), np.sin(theta)
    cos_t[-1], sin_t[-1] = cos_t[0], sin_t[0]  # the seam column coincides exactly with the first

    verts, norms, uvs, faces = [], [], [], []
    base = 0
    for run in _runs(p, closed_loop, crease_deg):
        seg = np.diff(run, axis=0)
        seg_n = np.stack([seg[:, 1], -seg[:, 0]], axis=1)
        seg_n /= np.maximum(np.linalg.norm(seg_n, axis=1, keepdims=True), 1e-15)
        vn = np.vstack([seg_n[:1], seg_n[:-1] + seg_n[1:], seg_n[-1:]])
        vn /= np.maximum(np.linalg.norm(vn, axis=1, keepdims=True), 1e-15)
        k = len(run)
        r = run[:, 0][:, None]
        on_axis = run[:, 0] <= AXIS_EPS
        vx = r * cos_t[None, :]
        vz = r * sin_t[None, :]
        vy = np.broadcast_to(run[:, 1][:, None], vx.shape)
        verts.append(np.stack([vx, vy, vz], axis=-1).reshape(-1, 3))
        nn = np.stack([vn[:, :1] * cos_t[None, :], np.broadcast_to(vn[:, 1:2], vx.shape), vn[:, :1] * sin_t[None, :]],
                      axis=-1)
        for i in np.flatnonzero(on_axis):  # the pole of a cap: normal along the axis
            nn[i] = (0.0, 1.0 if vn[i, 1] >= 0 else -1.0, 0.0)
        norms.append(nn.reshape(-1, 3))
        u = np.broadcast_to(np.arange(segments + 1)[None, :] / segments, vx.shape)
        v = np.broadcast_to(((run[:, 1] - y0) / max(y1 - y0, 1e-12))[:, None], vx.shape)
        uvs.append(np.stack([u, v], axis=-1).reshape(-1, 2))
        w = segments + 1
        for i in range(k - 1):
            for j in range(segments):
                a, b = base + i * w + j, base + (i + 1) * w + j
                c, d = b + 1, a + 1
                if not on_axis[i + 1]:
                    faces.append((a, b, c))
                if not on_axis[i]:
                    faces.append((a, c, d))
        base += k * w
    return SurfaceMesh(np.concatenate(verts), np.concatenate(norms), np.concatenate(uvs),
                       np.asarray(faces, dtype=np.int64))


def sweep_tube(path: np.ndarray, half_width: np.ndarray, half_depth: np.ndarray, sides: int = 16) -> SurfaceMesh:
    """Closed tube of elliptical section along a polyline ``path`` (K, 3) in the plane z = 0.

    ``half_width`` (K,) is the semi-axis in the path's plane, ``half_depth`` (K,) the
    semi-axis along z. Both ends are capped flat. UVs: u along the path, v around.
    """
    path = np.asarray(path, dtype=np.float64)
    k = len(path)
    if k < 2 or np.any(np.abs(path[:, 2]) > 1e-12):
        raise ValueError("sweep_tube: path must have >= 2 points in the plane z = 0")
    a = np.broadcast_to(np.asarray(half_width, dtype=np.float64), (k,))
    b = np.broadcast_to(np.asarray(half_depth, dtype=np.float64), (k,))
    t = np.gradient(path, axis=0)
    t /= np.linalg.norm(t, axis=1, keepdims=True)
    n = np.stack([-t[:, 1], t[:, 0], np.zeros(k)], axis=1)
    bz = np.array([0.0, 0.0, 1.0])
    psi = 2.0 * math.pi * np.arange(sides + 1) / sides
    cp, sp = np.cos(psi), np.sin(psi)
    cp[-1], sp[-1] = cp[0], sp[0]
    ring = (path[:, None, :] + (a[:, None] * cp[None, :])[..., None] * n[:, None, :]
            + (b[:, None] * sp[None, :])[..., None] * bz[None, None, :])
    rn = (cp[None, :] / a[:, None])[..., None] * n[:, None, :] + (sp[None, :] / b[:, None])[..., None] * bz
    rn /= np.linalg.norm(rn, axis=-1, keepdims=True)
    w = sides + 1
    verts = [ring.reshape(-1, 3)]
    norms = [rn.reshape(-1, 3)]
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(path, axis=0), axis=1))])
    uv = np.stack(np.broadcast_arrays((s / s[-1])[:, None], (np.arange(w) / sides)[None, :]), axis=-1)
    uvs = [uv.reshape(-1, 2)]
    faces = []
    for i in range(k - 1):
        for j in range(sides):
            p0, p1 = i * w + j, (i + 1) * w + j
            faces += [(p0, p1 + 1, p1), (p0, p0 + 1, p1 + 1)]
    base = k * w
    for end, sign in ((0, -1.0), (k - 1, 1.0)):
        cap = np.vstack([path[end], ring[end, :sides]])
        verts.append(cap)
        norms.append(np.repeat(sign * t[end][None, :], sides + 1, axis=0))
        uvs.append(np.full((sides + 1, 2), 0.5))
        for j in range(sides):
            j1 = (j + 1) % sides
            faces.append((base, base + 1 + j1, base + 1 + j) if sign < 0 else (base, base + 1 + j, base + 1 + j1))
        base += sides + 1
    mesh = SurfaceMesh(np.concatenate(verts), np.concatenate(norms), np.concatenate(uvs),
                       np.asarray(faces, dtype=np.int64))
    if mesh.geometry().volume < 0:  # winding follows the handedness of the path's turn
        mesh.faces = mesh.faces[:, ::-1].copy()
    return mesh


def extrude_convex(polygon_xz: np.ndarray, y0: float, y1: float) -> SurfaceMesh:
    """Closed prism of a convex polygon (N, 2) in the (x, z) plane between heights y0 < y1."""
    poly = np.asarray(polygon_xz, dtype=np.float64)
    cx, cz = poly.mean(axis=0)
    ang = np.arctan2(poly[:, 1] - cz, poly[:, 0] - cx)
    poly = poly[np.argsort(ang)]
    m = len(poly)
    bottom = np.column_stack([poly[:, 0], np.full(m, y0), poly[:, 1]])
    top = np.column_stack([poly[:, 0], np.full(m, y1), poly[:, 1]])
    verts, norms, faces = [bottom, top], [np.tile([0, -1.0, 0], (m, 1)), np.tile([0, 1.0, 0], (m, 1))], []
    for j in range(1, m - 1):
        faces += [(0, j, j + 1), (m, m + j + 1, m + j)]
    base = 2 * m
    for j in range(m):
        j1 = (j + 1) % m
        quad = np.array([bottom[j], bottom[j1], top[j1], top[j]])
        e = poly[j1] - poly[j]
        nrm = np.array([e[1], 0.0, -e[0]])
        nrm /= np.linalg.norm(nrm)
        verts.append(quad)
        norms.append(np.tile(nrm, (4, 1)))
        faces += [(base, base + 2, base + 1), (base, base + 3, base + 2)]
        base += 4
    mesh = SurfaceMesh(np.concatenate(verts), np.concatenate(norms), None, np.asarray(faces, dtype=np.int64))
    if mesh.geometry().volume < 0:
        mesh.faces = mesh.faces[:, ::-1].copy()
    return mesh


# --------------------------------------------------------------------------- OBJ files


def _fmt_rows(fmt: str, rows: np.ndarray) -> str:
    rows = np.asarray(rows)
    if len(rows) == 0:
        return ""
    return (fmt * len(rows)) % tuple(rows.ravel().tolist())


def obj_text(vertices: np.ndarray, faces: np.ndarray, normals: np.ndarray | None = None,
             uvs: np.ndarray | None = None) -> str:
    """Wavefront OBJ text with fixed number formatting (1 micrometre), so output is reproducible."""
    vertices = np.asarray(vertices, dtype=np.float64) + 0.0  # + 0.0 turns -0.0 into 0.0
    parts = ["# tabletop-twin procedural mesh, metres, canonical frame (y up)\n",
             _fmt_rows("v %.6f %.6f %.6f\n", np.round(vertices, 6) + 0.0)]
    f = np.asarray(faces, dtype=np.int64) + 1
    if uvs is not None:
        parts.append(_fmt_rows("vt %.6f %.6f\n", np.round(uvs, 6) + 0.0))
    if normals is not None:
        parts.append(_fmt_rows("vn %.5f %.5f %.5f\n", np.round(normals, 5) + 0.0))
    if uvs is not None and normals is not None:
        parts.append(_fmt_rows("f %d/%d/%d %d/%d/%d %d/%d/%d\n", np.repeat(f, 3, axis=1)))
    elif normals is not None:
        parts.append(_fmt_rows("f %d//%d %d//%d %d//%d\n", np.repeat(f, 2, axis=1)))
    elif uvs is not None:
        parts.append(_fmt_rows("f %d/%d %d/%d %d/%d\n", np.repeat(f, 2, axis=1)))
    else:
        parts.append(_fmt_rows("f %d %d %d\n", f))
    return "".join(parts)


def write_surface_obj(path: Path, mesh: SurfaceMesh) -> Path:
    """Write a render mesh (positions, UVs, normals) as OBJ, atomically."""
    return write_text_atomic(path, obj_text(mesh.vertices, mesh.faces, mesh.normals, mesh.uvs))


def write_trimesh_obj(path: Path, mesh: trimesh.Trimesh) -> Path:
    """Write a plain mesh (positions and faces only) as OBJ, atomically."""
    return write_text_atomic(path, obj_text(mesh.vertices, mesh.faces))


def load_obj(path: Path, weld: bool = True) -> trimesh.Trimesh:
    """Load an OBJ written by this module as one mesh of positions and faces (no visuals).

    ``weld`` merges coincident vertices (render parts duplicate them at UV seams and
    creases); meshes written already welded (the visual union, hulls) load with
    ``weld=False`` so that vertices closer than the file's precision stay distinct.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"mesh file {path} does not exist")
    mesh = trimesh.load(path, force="mesh", process=False, skip_materials=True)
    if not isinstance(mesh, trimesh.Trimesh) or len(mesh.faces) == 0:
        raise ValueError(f"mesh file {path} holds no triangles")
    mesh = trimesh.Trimesh(np.asarray(mesh.vertices, dtype=np.float64), np.asarray(mesh.faces), process=False)
    if weld:
        mesh.merge_vertices(merge_tex=True, merge_norm=True)
    return mesh


def revolve_split(profile: np.ndarray, cuts: list[int], segments: int = 48, *,
                  v_ranges: list[tuple[float, float] | None] | None = None,
                  crease_deg: float = 35.0) -> list[SurfaceMesh]:
    """Revolve a full open profile (ends on the axis) as separate pieces.

    ``cuts`` are indices into ``profile`` where one piece ends and the next begins (the cut
    point belongs to both), e.g. ``[k]`` gives pieces ``profile[:k+1]`` and ``profile[k:]``.
    The pieces share their boundary rings, so welding them gives a closed surface.
    """
    p = np.asarray(profile, dtype=np.float64)
    if profile_signed_area(p, False) <= 0:
        raise ValueError("revolve_split: profile must run counter-clockwise around the solid")
    edges = [0, *cuts, len(p) - 1]
    if any(b <= a for a, b in zip(edges[:-1], edges[1:], strict=True)):
        raise ValueError(f"revolve_split: cuts {cuts} must increase strictly inside the profile")
    v_ranges = v_ranges or [None] * (len(edges) - 1)
    return [revolve(p[a:b + 1], segments, partial=True, crease_deg=crease_deg, v_range=vr)
            for (a, b), vr in zip(zip(edges[:-1], edges[1:], strict=True), v_ranges, strict=True)]
