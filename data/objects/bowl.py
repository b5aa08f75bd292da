"""Procedural bowls: a shell of revolution with a rounded lip and an optional foot ring.

The cavity is a superellipse quadrant (exponent 2: round like a rice bowl; up to 3.6: flat
floor and steep walls like a cereal bowl), optionally flared outward towards the rim; the
outside is the cavity offset by the wall thickness along its normals. Styles set the size
range (rim diameter 11-24 cm, depth 4-9 cm); foot ring height 0-9 mm.

Collision: the base disc is one hull, the wall a few bands cut into angular wedges (as
many as keep the chords across the cavity within 0.8 mm), the foot ring 6 wedges, so the
cavity stays empty for physics.
"""

from __future__ import annotations

import numpy as np

from data.objects import materials as M
from data.objects.build import ModelDraft, PartDraft, weld
from data.objects.decompose import revolved_hull_points, shell_hull_points
from data.objects.geometry import arc, dedupe, revolve_split

STYLES = ("rice", "cereal", "soup", "salad", "footed", "shallow")
SEGMENTS = 48
MAX_PARTS = 40
FOOT_WEDGES = 6


def sample_params(rng: np.random.Generator, index: int) -> dict:
    """Generator parameters of bowl number ``index`` (style cycles with the index)."""
    style = STYLES[index % len(STYLES)]
    u = rng.uniform
    # (rim radius, depth, exponent, flare) ranges per style; metres.
    if style == "rice":
        R, D, n, flare = u(0.055, 0.066), u(0.045, 0.06), u(2.0, 2.4), u(0.0, 0.006)
    elif style == "cereal":
        R, D, n, flare = u(0.07, 0.085), u(0.05, 0.07), u(2.6, 3.6), u(0.0, 0.008)
    elif style == "soup":
        R, D, n, flare = u(0.075, 0.095), u(0.045, 0.06), u(2.2, 3.0), u(0.008, 0.018)
    elif style == "salad":
        R, D, n, flare = u(0.095, 0.12), u(0.06, 0.09), u(2.0, 2.8), u(0.0, 0.012)
    elif style == "footed":
        R, D, n, flare = u(0.065, 0.09), u(0.045, 0.065), u(2.0, 2.6), u(0.004, 0.012)
    elif style == "shallow":
        R, D, n, flare = u(0.08, 0.11), u(0.035, 0.045), u(2.4, 3.4), u(0.005, 0.015)
    else:
        raise ValueError(f"unknown bowl style {style!r}; expected one of {STYLES}")
    wall = u(0.003, 0.0065)
    has_foot = style == "footed" or rng.random() < 0.7
    foot_h = (u(0.006, 0.009) if style == "footed" else u(0.003, 0.006)) if has_foot else 0.0
    p = {"style": style, "rim_radius": R, "depth": D, "exponent": n, "flare": flare, "wall": wall,
         "foot_height": foot_h, "foot_radius_fraction": u(0.38, 0.55), "foot_width": u(0.004, 0.008)}
    return {k: (round(v, 6) if isinstance(v, float) else v) for k, v in p.items()}


def cavity_curve(p: dict, m: int = 28) -> np.ndarray:
    """(m, 2) cavity (inner) curve from the floor centre (0, 0) to the inner rim, (r, y)."""
    R, D, n, flare = p["rim_radius"], p["depth"], p["exponent"], p["flare"]
    e = 2.0 / n
    phi = np.linspace(0.0, np.pi / 2, m)
    s = np.sin(phi) ** e
    y = D * (1.0 - np.cos(phi) ** e)
    r = (R - flare) * s + flare * (y / D) ** 3
    r[0], y[0] = 0.0, 0.0
    return np.stack([r, y], axis=1)


def _offset(curve: np.ndarray, t: float) -> np.ndarray:
    """Offset a curve traversed away from the axis by ``t`` to its right (outside the cavity)."""
    d = np.gradient(curve, axis=0)
    nrm = np.stack([d[:, 1], -d[:, 0]], axis=1)
    nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
    out = curve + t * nrm
    out[0, 0] = 0.0
    return out


def generate(rng: np.random.Generator, index: int) -> ModelDraft:
    """A bowl draft (construction frame: cavity floor at y = 0, axis = y)."""
    p = sample_params(rng, index)
    t = p["wall"]
    inner = cavity_curve(p)
    outer = _offset(inner, t)
    centre = (outer[-1] + inner[-1]) / 2
    a0 = float(np.arctan2(*(outer[-1] - centre)[::-1]))
    lip = arc(tuple(centre), t / 2, a0, a0 + np.pi, 9)

    under = outer
    foot_poly = None
    if p["foot_height"] > 0:
        r1 = p["foot_radius_fraction"] * p["rim_radius"]
        r2 = r1 + p["foot_width"]
        y1, y2 = np.interp([r1, r2], outer[:, 0], outer[:, 1])
        yb = y1 - p["foot_height"]
        ch = min(0.0012, p["foot_width"] / 4)
        foot = np.array([(r1, y1), (r1 + ch, yb), (r2 - ch, yb), (r2, y2)])
        keep_in, keep_out = outer[:, 0] < r1 - 1e-4, outer[:, 0] > r2 + 1e-4
        under = np.vstack([outer[keep_in], foot, outer[keep_out]])
        foot_poly = np.array([(r1, yb), (r2, yb), (r2, y2), (r1, y1)])
    prof = dedupe(np.vstack([under, lip[1:], inner[::-1][1:]]))
    rim_top = len(under) + len(lip) // 2 - 1
    body, interior = revolve_split(prof, [rim_top], SEGMENTS)

    glaze_name, glaze = M.pick(rng, M.CERAMIC)
    rough = float(rng.uniform(0.15, 0.4)) if rng.random() < 0.7 else float(rng.uniform(0.55, 0.85))
    two_tone = rng.random() < 0.35
    inside_name, inside = M.pick(rng, M.CERAMIC) if two_tone else (glaze_name, glaze)
    decor = M.stripe_texture(rng, glaze) if rng.random() < 0.3 else None
    parts = [
        PartDraft("body", body, M.material((1.0, 1.0, 1.0) if decor is not None else glaze, rough, 0.0), decor),
        PartDraft("interior", interior, M.material(inside, rough, 0.0)),
    ]
    p.update(glaze=glaze_name, interior_glaze=inside_name, decor=decor is not None)

    hulls = shell_hull_points(outer, inner, segments=SEGMENTS, tol=0.001, chord_tol=0.0008,
                              max_parts=MAX_PARTS - (FOOT_WEDGES if foot_poly is not None else 0), extra_last=lip)
    if foot_poly is not None:
        hulls += revolved_hull_points(foot_poly, SEGMENTS, FOOT_WEDGES)
    mid = len(inner) // 2
    probes = {
        "cavity": [[0.0, p["depth"] * 0.5, 0.0], [0.0, p["depth"] * 0.2, 0.0]],
        "wall": [[float((inner[mid, 0] + outer[mid, 0]) / 2), float((inner[mid, 1] + outer[mid, 1]) / 2), 0.0],
                 [0.0, -t / 2, 0.0]],
    }
    return ModelDraft("bowl", p, parts, [weld([body, interior])], hulls, probes=probes)
