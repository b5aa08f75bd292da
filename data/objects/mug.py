"""Procedural mugs: a hollow cup of revolution and a swept handle on its +x side.

Variation (all real-world sized): total height 8-12 cm, body radius 3.4-5 cm with a taper
(wider or narrower top), optional barrel bulge, wall 3-5.5 mm, base 6-11 mm with a
recessed foot, rounded lip; handle shapes ``C`` (ellipse), ``D`` (squarer superellipse),
``square`` and ``ear`` (fuller at the top), with its span, vertical placement, reach and
elliptical cross-section drawn per model. The handle leaves a finger hole of >= 9 mm.

The handle is its own render part (role ``handle``) and its own chain of collision hulls,
so the hole stays open for physics; the cup's wall is split into angular wedges so that
the cup stays hollow.
"""

from __future__ import annotations

import numpy as np

from data.objects import materials as M
from data.objects.build import ModelDraft, PartDraft, weld
from data.objects.decompose import revolved_hull_points, shell_hull_points, tube_hull_points
from data.objects.geometry import arc, dedupe, revolve_split, sweep_tube

STYLES = ("classic", "tapered", "flared", "barrel", "tall", "squat")
HANDLE_SHAPES = ("C", "D", "square", "ear")
SEGMENTS = 48
MAX_PARTS = 40
HANDLE_HULLS = 8


def _style_params(rng: np.random.Generator, style: str) -> dict:
    u = rng.uniform
    if style == "classic":
        h, rb, taper, bulge = u(0.088, 0.105), u(0.038, 0.045), u(0.97, 1.04), 0.0
    elif style == "tapered":  # narrower at the top (tapers upwards)
        h, rb, taper, bulge = u(0.085, 0.11), u(0.042, 0.05), u(0.82, 0.92), 0.0
    elif style == "flared":  # conical, wider at the top
        h, rb, taper, bulge = u(0.085, 0.105), u(0.033, 0.039), u(1.12, 1.3), 0.0
    elif style == "barrel":
        h, rb, taper, bulge = u(0.085, 0.105), u(0.036, 0.042), u(0.95, 1.02), u(0.003, 0.006)
    elif style == "tall":
        h, rb, taper, bulge = u(0.105, 0.12), u(0.034, 0.04), u(0.95, 1.06), 0.0
    elif style == "squat":
        h, rb, taper, bulge = u(0.08, 0.088), u(0.043, 0.05), u(0.96, 1.1), 0.0
    else:
        raise ValueError(f"unknown mug style {style!r}; expected one of {STYLES}")
    return {"height": h, "radius_bottom": rb, "taper": taper, "bulge": bulge}


def sample_params(rng: np.random.Generator, index: int) -> dict:
    """Generator parameters of mug number ``index`` (style cycles with the index)."""
    style = STYLES[index % len(STYLES)]
    p = {"style": style, **_style_params(rng, style)}
    p["wall"] = rng.uniform(0.003, 0.0055)
    p["base"] = rng.uniform(0.006, 0.011)
    p["bottom_fillet"] = rng.uniform(0.002, 0.005)
    p["inner_fillet"] = rng.uniform(0.0015, 0.003)
    p["foot_recess"] = rng.uniform(0.0005, 0.002)
    shape = HANDLE_SHAPES[int(rng.integers(len(HANDLE_SHAPES)))]
    p["handle_shape"] = shape
    p["handle_exponent"] = {"C": 2.0, "D": 3.2, "square": 5.0, "ear": 2.2}[shape] * rng.uniform(0.95, 1.05)
    p["handle_span"] = rng.uniform(0.5, 0.78)  # of the height
    p["handle_top_margin"] = rng.uniform(0.009, 0.022)
    p["handle_half_width"] = rng.uniform(0.0035, 0.0055)  # in the handle's plane
    p["handle_half_depth"] = rng.uniform(0.005, 0.009)  # along z
    p["handle_reach"] = rng.uniform(0.022, 0.033)  # outward from the body's mid-wall
    p["handle_bottom_reach_ratio"] = rng.uniform(0.7, 0.85) if shape == "ear" else rng.uniform(0.92, 1.0)
    return {k: (round(v, 6) if isinstance(v, float) else v) for k, v in p.items()}


def outer_radius(p: dict, y: np.ndarray | float) -> np.ndarray:
    """Outer body radius (m) at height ``y`` above the mug's bottom."""
    s = np.asarray(y, dtype=np.float64) / p["height"]
    rb = p["radius_bottom"]
    return rb + rb * (p["taper"] - 1.0) * s + p["bulge"] * np.sin(np.pi * s)


def _profile(p: dict) -> tuple[np.ndarray, int, dict]:
    """CCW (r, y) profile, index of the rim top (body/interior cut), and rung arrays."""
    h, t, tb = p["height"], p["wall"], p["base"]
    f, fi, rec = p["bottom_fillet"], p["inner_fillet"], p["foot_recess"]
    rb = float(outer_radius(p, 0.0))
    ring_w = min(0.006, 0.25 * rb)
    bottom = [(0.0, rec), (rb - f - ring_w, rec), (rb - f - 0.5 * ring_w, 0.0)]
    # Bottom fillet: quarter circle from the flat bottom into the wall.
    fil = arc((rb - f, f), f, -np.pi / 2, 0.0, 6)
    fil[:, 0] += (outer_radius(p, fil[:, 1]) - rb) * (fil[:, 1] / f)  # bend onto the tapered wall
    y_top = h - t / 2
    ys = np.linspace(f, y_top, 24)[1:]
    outer_wall = np.stack([outer_radius(p, ys), ys], axis=1)
    r_o_top = float(outer_radius(p, y_top))
    lip = arc((r_o_top - t / 2, y_top), t / 2, 0.0, np.pi, 9)
    y_fl = tb + fi
    ys_in = np.linspace(y_top, y_fl, 24)
    inner_wall = np.stack([outer_radius(p, ys_in) - t, ys_in], axis=1)
    r_i_fl = float(outer_radius(p, y_fl)) - t
    inner_fil = arc((r_i_fl - fi, y_fl), fi, 0.0, -np.pi / 2, 6)
    floor = [(0.0, tb)]
    prof = dedupe(np.vstack([bottom, fil, outer_wall, lip, inner_wall[1:], inner_fil[1:], floor]))
    rim_top = int(np.argmin(np.abs(prof[:, 1] - h) + np.abs(prof[:, 0] - (r_o_top - t / 2))))
    # Collision: base disc (with the fillets) + wall rungs from the floor to below the lip.
    base_poly = np.vstack([[(0.0, 0.0)], [(rb - f, 0.0)], fil, [(float(outer_radius(p, y_fl)), y_fl)],
                           inner_fil, floor])
    wall_y = np.linspace(y_fl, y_top, 16)
    rungs = {"base": base_poly,
             "outer": np.stack([outer_radius(p, wall_y), wall_y], axis=1),
             "inner": np.stack([outer_radius(p, wall_y) - t, wall_y], axis=1),
             "lip": lip}
    return prof, rim_top, rungs


def handle_path(p: dict, n: int = 33) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Centre line (n, 3) of the handle in the plane z = 0, and its two semi-axes (n,).

    A superellipse half from the top attachment (phi = pi/2) to the bottom one; both ends
    sit at mid-wall, entering the wall horizontally.
    """
    h, t = p["height"], p["wall"]
    y_top = h - p["handle_top_margin"]
    y_bot = max(y_top - p["handle_span"] * h, p["base"] + p["handle_half_width"] + 0.004)
    yc, half = (y_top + y_bot) / 2, (y_top - y_bot) / 2
    e = 2.0 / p["handle_exponent"]
    phi = np.linspace(np.pi / 2, -np.pi / 2, n)
    s, c = np.sin(phi), np.cos(phi)
    y = yc + half * np.sign(s) * np.abs(s) ** e
    reach = p["handle_reach"] * (p["handle_bottom_reach_ratio"] + (1 - p["handle_bottom_reach_ratio"]) * (1 + s) / 2)
    x = outer_radius(p, y) - t / 2 + reach * np.abs(c) ** e
    path = np.stack([x, y, np.zeros(n)], axis=1)
    hw = np.full(n, p["handle_half_width"])
    hd = np.full(n, p["handle_half_depth"])
    return path, hw, hd


def generate(rng: np.random.Generator, index: int) -> ModelDraft:
    """A mug draft (construction frame: bottom at y = 0, cup axis = y axis, handle towards +x)."""
    p = sample_params(rng, index)
    prof, rim_top, rungs = _profile(p)
    body, interior = revolve_split(prof, [rim_top], SEGMENTS, v_ranges=[(0.0, p["height"]), None])
    path, hw, hd = handle_path(p)
    handle = sweep_tube(path, hw, hd, sides=20)

    glaze_name, glaze = M.pick(rng, M.CERAMIC)
    rough = float(rng.uniform(0.12, 0.35)) if rng.random() < 0.75 else float(rng.uniform(0.55, 0.8))
    two_tone = rng.random() < 0.4
    inside = M.CERAMIC["white"] if two_tone else glaze
    decor = M.stripe_texture(rng, glaze) if rng.random() < 0.35 else None
    body_mat = M.material((1.0, 1.0, 1.0) if decor is not None else glaze, rough, 0.0)
    parts = [
        PartDraft("body", body, body_mat, decor),
        PartDraft("interior", interior, M.material(inside, rough, 0.0)),
        PartDraft("handle", handle, M.material(glaze, rough, 0.0)),
    ]
    p.update(glaze=glaze_name, two_tone=bool(two_tone), decor=decor is not None)

    hulls = shell_hull_points(rungs["outer"], rungs["inner"], segments=SEGMENTS, tol=0.001, chord_tol=0.0008,
                              max_parts=MAX_PARTS - 1 - HANDLE_HULLS, extra_last=rungs["lip"])
    hulls = revolved_hull_points(rungs["base"], SEGMENTS, 1) + hulls
    hulls += tube_hull_points(path, hw, hd, chunks=HANDLE_HULLS)

    # Probe points (construction frame) for tests and users: inside the cup, in the hole.
    yc_hole = float(path[len(path) // 2, 1])
    x_body = float(outer_radius(p, yc_hole))
    x_inner_handle = float(path[len(path) // 2, 0]) - p["handle_half_width"]
    probes = {
        "cavity": [[0.0, (p["base"] + p["height"]) / 2, 0.0]],
        "handle_hole": [[(x_body + x_inner_handle) / 2, yc_hole, 0.0]],
        "wall": [[-(float(outer_radius(p, p["height"] / 2)) - p["wall"] / 2), p["height"] / 2, 0.0]],
    }
    solid = weld([body, interior])
    return ModelDraft("mug", p, parts, [solid, handle.geometry()], hulls, probes=probes)
