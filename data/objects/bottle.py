"""Procedural bottles in four styles: wine, water, soda and sauce (15-35 cm tall).

A bottle is a closed solid of revolution ``r(y)`` (monotone cubic through style-specific
knots: body, shoulder, neck, lip) with a bottom fillet (and a punt for wine), plus a cap
(screw cap, foil capsule or flip-top) and usually a paper label band; cap and label are
their own render parts. Glass is rendered as an opaque tinted colour (the renderer is a
rasteriser). Collision: a few full-revolution hulls over y-bands, split where the profile
stops being concave (the shoulder), plus the cap.
"""

from __future__ import annotations

import numpy as np
from scipy.interpolate import PchipInterpolator

from data.objects import materials as M
from data.objects.build import ModelDraft, PartDraft
from data.objects.decompose import revolved_hull_points, shell_hull_points
from data.objects.geometry import arc, dedupe, revolve

STYLES = ("wine", "water", "soda", "sauce")
SEGMENTS = 48


def sample_params(rng: np.random.Generator, index: int) -> dict:
    """Generator parameters of bottle number ``index`` (style cycles with the index)."""
    style = STYLES[index % len(STYLES)]
    u = rng.uniform
    p: dict = {"style": style}
    if style == "wine":
        sub = ("bordeaux", "burgundy")[int(rng.integers(2))]
        H, R = u(0.29, 0.33), u(0.036, 0.041)
        rn = u(0.0125, 0.0145)
        p.update(variant=sub, height=H, radius=R, neck_radius=rn,
                 shoulder_start=u(0.56, 0.64) if sub == "bordeaux" else u(0.42, 0.5),
                 shoulder_length=u(0.05, 0.07) if sub == "bordeaux" else u(0.09, 0.12),
                 neck_length=u(0.075, 0.1), punt=u(0.01, 0.025), cap="capsule",
                 cap_length=u(0.035, 0.05), label_low=u(0.12, 0.2), label_high=u(0.42, 0.55))
    elif style == "water":
        H = u(0.18, 0.26)
        R = u(0.029, 0.035)
        p.update(variant="still", height=H, radius=R, neck_radius=u(0.0125, 0.014),
                 shoulder_start=u(0.66, 0.74), shoulder_length=u(0.12, 0.17), neck_length=u(0.015, 0.022),
                 grooves=int(rng.integers(2, 6)), groove_depth=u(0.0008, 0.0016), punt=0.0, cap="screw",
                 cap_length=u(0.012, 0.018), label_low=u(0.4, 0.45), label_high=u(0.58, 0.64))
    elif style == "soda":
        H = u(0.23, 0.335)
        R = 0.031 + (H - 0.23) / 0.105 * 0.022 + u(-0.002, 0.002)  # 0.5 l ... 2 l
        p.update(variant="pet", height=H, radius=R, neck_radius=u(0.0125, 0.0138),
                 shoulder_start=u(0.6, 0.68), shoulder_length=u(0.17, 0.22), neck_length=u(0.012, 0.02),
                 waist=u(0.0, 0.003), punt=0.0, cap="screw", cap_length=u(0.012, 0.017),
                 label_low=u(0.3, 0.36), label_high=u(0.52, 0.58))
    elif style == "sauce":
        sub = ("squeeze", "hot_sauce")[int(rng.integers(2))]
        if sub == "squeeze":
            H, R = u(0.17, 0.22), u(0.028, 0.036)
            p.update(variant=sub, height=H, radius=R, neck_radius=R * u(0.5, 0.62), shoulder_start=u(0.7, 0.78),
                     shoulder_length=u(0.06, 0.09), neck_length=u(0.006, 0.01), body_taper=u(-0.004, 0.003),
                     punt=0.0, cap="flip", cap_length=u(0.022, 0.032), label_low=u(0.15, 0.22),
                     label_high=u(0.5, 0.6))
        else:
            H, R = u(0.15, 0.2), u(0.015, 0.02)
            p.update(variant=sub, height=H, radius=R, neck_radius=u(0.0075, 0.009), shoulder_start=u(0.5, 0.58),
                     shoulder_length=u(0.05, 0.07), neck_length=u(0.04, 0.06), body_taper=0.0, punt=0.0,
                     cap="screw", cap_length=u(0.018, 0.026), label_low=u(0.12, 0.18), label_high=u(0.42, 0.5))
    p["bottom_fillet"] = u(0.004, 0.008) if style != "sauce" else u(0.003, 0.005)
    p["label_high"] = min(p["label_high"], p["shoulder_start"] - 0.03)  # the label ends below the shoulder
    return {k: (round(v, 6) if isinstance(v, float) else v) for k, v in p.items()}


def radius_function(p: dict):
    """``r(y)`` (m) of the glass/PET body for y in [0, H - cap overlap], as a callable."""
    H, R, rn = p["height"], p["radius"], p["neck_radius"]
    ys0, sl, nl = p["shoulder_start"] * H, p["shoulder_length"], p["neck_length"]
    y_neck = min(ys0 + sl, H - nl)
    taper = p.get("body_taper", 0.0)
    knots = [(0.0, R), (ys0 * 0.5, R + taper * 0.5), (ys0, R + taper)]
    if p["style"] == "wine" and p["variant"] == "burgundy":  # long gentle S-shoulder
        knots += [(ys0 + 0.45 * sl, rn + 0.55 * (R - rn)), (y_neck, rn)]
    elif p["style"] == "soda":
        knots += [(ys0 + 0.5 * sl, rn + 0.6 * (R - rn)), (y_neck, rn)]
    else:
        knots += [(ys0 + 0.4 * sl, rn + 0.5 * (R + taper - rn)), (y_neck, rn)]
    knots += [(H, rn)]
    ky, kr = np.array(knots).T
    ky, idx = np.unique(ky, return_index=True)
    f = PchipInterpolator(ky, kr[idx])

    def r(y: np.ndarray) -> np.ndarray:
        y = np.asarray(y, dtype=np.float64)
        out = f(np.clip(y, 0.0, H))
        if p["style"] == "water":  # grip grooves on the lower body
            lo, hi = 0.1 * H, p["label_low"] * H - 0.01
            s = np.clip((y - lo) / max(hi - lo, 1e-6), 0.0, 1.0)
            out = out - p["groove_depth"] * np.sin(np.pi * s * p["grooves"]) ** 2 * ((s > 0) & (s < 1))
        if p["style"] == "soda" and p["waist"] > 0:  # grip waist below the (cylindrical) label band
            lo = p["label_low"] * H
            below = (y > 0.12 * H) & (y < lo)
            out = out - p["waist"] * np.sin(np.pi * np.clip((y - 0.12 * H) / (lo - 0.12 * H), 0, 1)) * below
        return out

    return r


def _body_profile(p: dict, r) -> tuple[np.ndarray, int]:
    """CCW profile of the body and the index of its first silhouette point (base ring edge)."""
    H, R, f = p["height"], p["radius"], p["bottom_fillet"]
    ys = np.concatenate([np.linspace(f, p["shoulder_start"] * H, 30),
                         np.linspace(p["shoulder_start"] * H, H, 40)[1:]])
    side = np.stack([r(ys), ys], axis=1)
    fil = arc((R - f, f), f, -np.pi / 2, 0.0, 7)[:-1]
    if p["punt"] > 0:  # concave base: the bottle stands on a ring
        pr = 0.72 * (R - f)
        a = np.linspace(0.0, 1.0, 9)
        punt = np.stack([pr * np.sin(a * np.pi / 2), p["punt"] * np.cos(a * np.pi / 2)], axis=1)
        bottom = np.vstack([punt, [(R - f, 0.0)]])
    else:
        bottom = np.array([(0.0, 0.0015), (0.6 * (R - f), 0.0), (R - f, 0.0)])
    lip_r = p["neck_radius"] + 0.0015
    top = np.array([(p["neck_radius"], H - 0.006), (lip_r, H - 0.005), (lip_r, H - 0.001), (lip_r - 0.001, H),
                    (0.0, H)])
    side = side[side[:, 1] < H - 0.006]
    prof = dedupe(np.vstack([bottom, fil, side, top]))
    return prof, int(np.flatnonzero(np.isclose(prof[:, 0], R - f) & (prof[:, 1] == 0.0))[0])


def _cap_profile(p: dict) -> np.ndarray:
    H, rn, L = p["height"], p["neck_radius"], p["cap_length"]
    if p["cap"] == "capsule":  # foil over the lip and the top of the neck
        rc, y0, y1 = rn + 0.0022, H - L, H + 0.0008
    elif p["cap"] == "flip":  # wide flip-top closure
        rc, y0, y1 = min(p["radius"] * 0.85, rn + 0.012), H - 0.008, H - 0.008 + L
    else:  # screw cap
        rc, y0, y1 = rn + 0.0028, H - 0.008, H - 0.008 + L
    e = min(0.0015, (y1 - y0) / 4)
    return np.array([(0.0, y0), (rc, y0), (rc, y1 - e), (rc - e, y1), (0.0, y1)])


def generate(rng: np.random.Generator, index: int) -> ModelDraft:
    """A bottle draft (construction frame: bottom at y = 0, axis = y)."""
    p = sample_params(rng, index)
    r = radius_function(p)
    prof, sil0 = _body_profile(p, r)
    body = revolve(prof, SEGMENTS)
    cap_prof = _cap_profile(p)
    cap = revolve(cap_prof, SEGMENTS)
    H = p["height"]

    style = p["style"]
    if style == "wine":
        gname, gcol = M.pick(rng, M.GLASS)
        body_mat = M.material(gcol, rng.uniform(0.05, 0.15), 0.0)
        cname, ccol = M.pick(rng, {**M.METAL, "red_foil": (0.6, 0.05, 0.08), "black_foil": (0.1, 0.1, 0.1)})
        cap_mat = M.material(ccol, rng.uniform(0.25, 0.45), rng.uniform(0.6, 0.9))
    elif style in ("water", "soda"):
        gname, gcol = M.pick(rng, M.PET)
        body_mat = M.material(gcol, rng.uniform(0.05, 0.2), 0.0)
        cname, ccol = M.pick(rng, M.PLASTIC)
        cap_mat = M.material(ccol, rng.uniform(0.35, 0.6), 0.0)
    else:
        gname, gcol = M.pick(rng, {**M.PLASTIC, **M.GLASS} if p["variant"] == "hot_sauce" else M.PLASTIC)
        body_mat = M.material(gcol, rng.uniform(0.15, 0.45), 0.0)
        cname, ccol = M.pick(rng, M.PLASTIC)
        cap_mat = M.material(ccol, rng.uniform(0.3, 0.6), 0.0)
    parts = [PartDraft("body", body, body_mat), PartDraft("cap", cap, cap_mat)]
    solids = [body.geometry(), cap.geometry()]
    has_label = style != "water" or rng.random() < 0.8
    # The label stays on the body below the shoulder and follows its profile (taper, grooves).
    label_y = (p["label_low"] * H, p["label_high"] * H)
    if has_label:
        ys = np.linspace(label_y[0], label_y[1], 12)
        ry = r(ys)
        band = np.vstack([np.stack([ry - 0.0003, ys], 1)[::-1][-1:], np.stack([ry + 0.0004, ys], 1),
                          np.stack([ry - 0.0003, ys], 1)[::-1][:-1]])
        label = revolve(band, SEGMENTS, closed_loop=True, v_range=label_y)
        tex = M.label_texture(rng, 512, max(64, int(512 * (label_y[1] - label_y[0]) / (2 * np.pi * float(ry.mean())))))
        parts.append(PartDraft("label", label, M.material((1.0, 1.0, 1.0), rng.uniform(0.4, 0.7), 0.0), tex))
        solids.append(label.geometry())
    p.update(glass=gname, cap_color=cname, label=bool(has_label))

    # Collision: the silhouette r(y) as rungs to the axis (the punt is filled), plus the cap.
    outer = prof[sil0:-1]
    axis = np.stack([np.zeros(len(outer)), outer[:, 1]], axis=1)
    hulls = shell_hull_points(outer, axis, segments=SEGMENTS, tol=0.001, chord_tol=1.0, max_parts=10)
    hulls += revolved_hull_points(cap_prof, SEGMENTS, 1)
    probes = {"wall": [[0.0, H * 0.3, 0.0], [0.0, H * 0.95, 0.0]]}
    return ModelDraft("bottle", p, parts, solids, hulls, probes=probes)
