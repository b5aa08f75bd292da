"""Procedural cans: beverage cans (standard, slim, sleek, tall, stubby) and food tins.

A beverage can has a domed base standing on a ring, a straight printed wall, a necked-in
top with a seamed rim and a lid recessed below it, and a pull tab (its own part). A food
tin has seamed rims at both ends, recessed lids and circumferential beads, with an
optional ring-pull. Sizes follow real formats (e.g. 330 ml standard 66 x 115 mm, 500 ml
tall 66 x 168 mm, slim 58 x 146 mm) with a few percent jitter.

The printed wall carries a procedural label texture (UVs wrap once around). Collision:
the silhouette is filled to the rim (the lid recess and base dome are not needed by the
physics), split into a few full-revolution hulls.
"""

from __future__ import annotations

import numpy as np

from data.objects import materials as M
from data.objects.build import ModelDraft, PartDraft, weld
from data.objects.decompose import shell_hull_points
from data.objects.geometry import dedupe, extrude_convex, revolve, revolve_split

STYLES = ("standard", "slim", "sleek", "tall", "stubby", "food")
SEGMENTS = 48
FORMATS = {  # (radius, height) in metres
    "standard": (0.033, 0.1155),
    "slim": (0.029, 0.146),
    "sleek": (0.029, 0.134),
    "tall": (0.033, 0.168),
    "stubby": (0.033, 0.092),
}


def sample_params(rng: np.random.Generator, index: int) -> dict:
    """Generator parameters of can number ``index`` (style cycles with the index)."""
    style = STYLES[index % len(STYLES)]
    u = rng.uniform
    if style == "food":
        R, H = u(0.036, 0.05), u(0.075, 0.12)
        p = {"style": style, "radius": R, "height": H, "beads": int(rng.integers(0, 7)), "bead_depth": u(0.0006, 0.0012),
             "lid_recess": u(0.002, 0.0035), "ring_pull": bool(rng.random() < 0.5)}
    else:
        R0, H0 = FORMATS[style]
        p = {"style": style, "radius": R0 * u(0.97, 1.03), "height": H0 * u(0.97, 1.03),
             "neck_height": u(0.011, 0.017), "neck_ratio": u(0.82, 0.88), "lid_recess": u(0.004, 0.0065),
             "dome_depth": u(0.007, 0.011), "tab_angle": u(0.0, 2 * np.pi)}
    return {k: (round(v, 6) if isinstance(v, float) else v) for k, v in p.items()}


def _beverage_profile(p: dict) -> tuple[np.ndarray, list[int], tuple[float, float], np.ndarray, float]:
    R, H = p["radius"], p["height"]
    ring = 0.76 * R
    dome = [(0.0, p["dome_depth"]), (0.35 * ring, 0.8 * p["dome_depth"]), (0.7 * ring, 0.35 * p["dome_depth"]),
            (0.93 * ring, 0.002)]
    base = [(ring, 0.0), (ring + 0.0025, 0.0), (0.9 * R, 0.003), (0.97 * R, 0.008), (R, 0.0135)]
    y_neck = H - p["neck_height"]
    wall = [(R, y) for y in np.linspace(0.0135, y_neck, 6)[1:]]
    rr = p["neck_ratio"] * R
    t = np.linspace(0.0, 1.0, 7)[1:]
    neck = [(R - (R - rr - 0.001) * (3 * s ** 2 - 2 * s ** 3), y_neck + (H - 0.0035 - y_neck) * s) for s in t]
    rim = [(rr + 0.0012, H - 0.0025), (rr + 0.001, H - 0.0004), (rr, H), (rr - 0.0012, H - 0.0006),
           (rr - 0.0016, H - 0.002)]
    y_lid = H - p["lid_recess"]
    lid = [(rr - 0.0026, y_lid + 0.0006), (rr - 0.0034, y_lid), (0.0, y_lid)]
    prof = dedupe(np.array(dome + base + wall + neck + rim + lid, dtype=np.float64))
    i_wall0 = int(np.flatnonzero(np.isclose(prof[:, 0], R) & np.isclose(prof[:, 1], 0.0135))[0])
    i_wall1 = int(np.flatnonzero(np.isclose(prof[:, 1], y_neck) & np.isclose(prof[:, 0], R))[0])
    silhouette = np.array(base + wall + neck + rim[:3], dtype=np.float64)
    return prof, [i_wall0, i_wall1], (0.0135, y_neck), silhouette, y_lid


def _food_profile(p: dict) -> tuple[np.ndarray, list[int], tuple[float, float], np.ndarray, float]:
    R, H = p["radius"], p["height"]
    rs, hs, rec = R + 0.0015, 0.0035, p["lid_recess"]
    bottom = [(0.0, rec), (R - 0.0025, rec), (R - 0.0018, 0.0003), (R - 0.001, 0.0), (rs - 0.0004, 0.0),
              (rs, 0.0008), (rs, hs - 0.0008), (R, hs)]
    lo, hi = hs + 0.004, H - hs - 0.004
    ys = np.linspace(hs, H - hs, 60)
    s = np.clip((ys - lo) / (hi - lo), 0.0, 1.0)
    r = R - p["bead_depth"] * np.sin(np.pi * s * p["beads"]) ** 2 * ((ys > lo) & (ys < hi)) if p["beads"] else ys * 0 + R
    wall = list(zip(r[1:-1], ys[1:-1], strict=True))
    top = [(R, H - hs), (rs, H - hs + 0.0008), (rs, H - 0.0008), (rs - 0.0004, H), (R - 0.001, H),
           (R - 0.0018, H - 0.0003), (R - 0.0025, H - rec), (0.0, H - rec)]
    prof = dedupe(np.array(bottom + wall + top, dtype=np.float64))
    i0 = len(bottom) - 1
    i1 = i0 + len(wall) + 1
    silhouette = np.array([(rs - 0.0004, 0.0), (rs, 0.0008), (rs, hs)] + wall + [(rs, H - 0.0008), (rs - 0.0004, H)])
    return prof, [i0, i1], (hs, H - hs), silhouette, H - rec


def _tab(p: dict, y_lid: float, angle: float, length: float, width: float) -> tuple:
    """A pull tab: a stadium plate on the lid, its long axis at ``angle`` from +x."""
    a = np.linspace(-np.pi / 2, np.pi / 2, 7)
    half = width / 2
    ends = np.vstack([np.stack([length - half + half * np.cos(a), half * np.sin(a)], 1),
                      np.stack([-0.004 + half * np.cos(a + np.pi), half * np.sin(a + np.pi)], 1)])
    c, s = np.cos(angle), np.sin(angle)
    xz = ends @ np.array([[c, s], [-s, c]])
    return extrude_convex(xz, y_lid - 0.0003, y_lid + 0.0009)


def generate(rng: np.random.Generator, index: int) -> ModelDraft:
    """A can draft (construction frame: bottom at y = 0, axis = y)."""
    p = sample_params(rng, index)
    food = p["style"] == "food"
    prof, cuts, wall_y, silhouette, y_lid = (_food_profile if food else _beverage_profile)(p)
    bottom, wall, top = revolve_split(prof, cuts, SEGMENTS, v_ranges=[None, wall_y, None])
    metal_name, metal = M.pick(rng, M.METAL if not food else {"tin": M.METAL["tin"], "steel": M.METAL["steel"],
                                                              "gold": M.METAL["gold"]})
    metal_mat = M.material(metal, rng.uniform(0.2, 0.4), rng.uniform(0.8, 1.0))
    circumference = 2 * np.pi * p["radius"]
    tex = M.label_texture(rng, 512, max(64, int(round(512 * (wall_y[1] - wall_y[0]) / circumference))))
    label_mat = M.material((1.0, 1.0, 1.0), rng.uniform(0.25, 0.5) if not food else rng.uniform(0.5, 0.8),
                           rng.uniform(0.3, 0.7) if not food else 0.0)
    parts = [PartDraft("bottom", bottom, metal_mat), PartDraft("body", wall, label_mat, tex),
             PartDraft("lid", top, metal_mat)]
    solids = [weld([bottom, wall, top])]
    if not food or p["ring_pull"]:
        tab = _tab(p, y_lid, p.get("tab_angle", rng.uniform(0, 2 * np.pi)), 0.018 if not food else 0.022,
                   0.011 if not food else 0.014)
        parts.append(PartDraft("tab", tab, M.material(M.METAL["aluminium"], 0.3, 0.9)))
        solids.append(tab.geometry())
        rivet = revolve(np.array([(0.0, y_lid - 0.0003), (0.002, y_lid - 0.0003), (0.002, y_lid + 0.0013),
                                  (0.0, y_lid + 0.0013)]), 16)
        parts.append(PartDraft("tab", rivet, M.material(M.METAL["aluminium"], 0.3, 0.9)))
        solids.append(rivet.geometry())
    p.update(metal=metal_name)

    sil = np.vstack([silhouette[:1] * [1, 0], silhouette])
    axis = np.stack([np.zeros(len(sil)), sil[:, 1]], axis=1)
    hulls = shell_hull_points(sil, axis, segments=SEGMENTS, tol=0.001, chord_tol=1.0, max_parts=8)
    probes = {"wall": [[0.0, p["height"] / 2, 0.0]]}
    return ModelDraft("can", p, parts, solids, hulls, probes=probes)
