"""Antipodal sampling: cylinder grasps, an independent per-candidate oracle, collisions,
the table, width limits, the two cost variants (thesis Eq. 2.1 vs 4.3), preprocessing."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from grasp.antipodal import (
    AntipodalConfig,
    AntipodalSampler,
    evaluate_grasp,
    preprocess_cloud,
    voxel_downsample,
)
from grasp.gripper import PANDA_GRIPPER, GripperGeometry

# ----------------------------------------------------------------------------- synthetic clouds


def cylinder(rng: np.random.Generator, radius: float = 0.03, height: float = 0.12, centre=(0.05, 0.02),
             n_side: int = 20000, n_top: int = 3000) -> tuple[np.ndarray, np.ndarray]:
    """Points and outward normals of a closed-top cylinder standing on z = 0."""
    cx, cy = centre
    th, z = rng.uniform(0, 2 * np.pi, n_side), rng.uniform(0, height, n_side)
    side = np.stack([cx + radius * np.cos(th), cy + radius * np.sin(th), z], 1)
    side_n = np.stack([np.cos(th), np.sin(th), np.zeros_like(th)], 1)
    r, t = np.sqrt(rng.uniform(0, radius**2, n_top)), rng.uniform(0, 2 * np.pi, n_top)
    top = np.stack([cx + r * np.cos(t), cy + r * np.sin(t), np.full(n_top, height)], 1)
    return np.vstack([side, top]), np.vstack([side_n, np.tile([0.0, 0.0, 1.0], (n_top, 1))])


def box_surface(lo, hi, step: float = 0.0025) -> tuple[np.ndarray, np.ndarray]:
    """Points and outward normals on the six faces of an axis-aligned box."""
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    pts, nrm = [], []
    for axis in range(3):
        others = [a for a in range(3) if a != axis]
        g = np.meshgrid(*[np.arange(lo[a], hi[a] + 1e-9, step) for a in others], indexing="ij")
        for side, value in ((-1.0, lo[axis]), (1.0, hi[axis])):
            p = np.zeros((g[0].size, 3))
            p[:, others[0]], p[:, others[1]] = g[0].ravel(), g[1].ravel()
            p[:, axis] = value
            n = np.zeros_like(p)
            n[:, axis] = side
            pts.append(p)
            nrm.append(n)
    return np.vstack(pts), np.vstack(nrm)


@pytest.fixture(scope="module")
def can():
    p, n = cylinder(np.random.default_rng(0))
    return preprocess_cloud(p, normals=n)[:2]


# ----------------------------------------------------------------------------- the oracle


def naive_evaluate(T: np.ndarray, points: np.ndarray, normals: np.ndarray, cfg: AntipodalConfig,
                   g: GripperGeometry, table_z: float | None) -> dict:
    """Per-pose reference written from the GripperGeometry fields, point by point."""
    T_inv = np.linalg.inv(T)
    half, m = g.max_opening / 2, cfg.collision_margin
    between, pad, normals_y2, ys = [], [], [], []
    collides = False
    for p, n in zip(points, normals, strict=True):
        x, y, z = (T_inv @ np.append(p, 1.0))[:3]
        ys.append(y)
        normals_y2.append(float(np.dot(n, T[:3, 1])) ** 2)
        in_finger = (abs(x) <= g.finger_width / 2 + m and g.finger_z_min - m <= z <= g.finger_z_max + m
                     and half - m <= abs(y) <= half + g.finger_thickness + m)
        in_palm = (abs(x) <= g.palm_half_x + m and abs(y) <= g.palm_half_y + m
                   and g.palm_z_min - m <= z <= g.palm_z_max + m)
        collides |= in_finger or in_palm
        between.append(abs(x) <= g.finger_width / 2 and g.palm_z_max <= z <= g.finger_z_max and abs(y) <= half)
        pad.append(abs(x) <= g.pad_width / 2 and g.pad_z_min <= z <= g.pad_z_max and abs(y) <= half)
    between, pad, ys, w2 = map(np.asarray, (between, pad, ys, normals_y2))
    contact = np.zeros(len(points), dtype=bool)
    if pad.any():
        contact = pad & ((ys >= ys[pad].max() - cfg.contact_depth) | (ys <= ys[pad].min() + cfg.contact_depth))
    below = False
    if table_z is not None:
        corners = np.vstack([b.corners() for b in g.solid_boxes()])
        below = bool((corners @ T[:3, :3].T + T[:3, 3])[:, 2].min() < table_z + cfg.table_clearance)
    return dict(width=float(ys[between].max() - ys[between].min()) if between.any() else 0.0,
                n_between=int(between.sum()), n_contact=int(contact.sum()),
                cost_between_fingers=-float(w2[between].sum()), cost_contact_patch=-float(w2[contact].sum()),
                collides=bool(collides), below_table=below)


def test_vectorised_sampler_matches_the_naive_oracle(can):
    p, n = can
    # a neighbour box close to the can, so that collisions are exercised as well
    wall_p, wall_n = box_surface([0.095, -0.05, 0.0], [0.115, 0.09, 0.10], step=0.005)
    points, normals = np.vstack([p, wall_p]), np.vstack([n, wall_n])
    target = np.arange(len(points)) < len(p)
    cfg = AntipodalConfig(num_seeds=12, num_rolls=6)
    batch = AntipodalSampler(cfg).propose(points, normals, target_mask=target, table_z=0.0)
    assert len(batch) == 72
    keep = points[:, 2] >= cfg.table_point_tolerance  # what the sampler sees
    pts, nrm = points[keep], normals[keep]
    counts = batch.rejection_counts()
    assert counts["collides"] > 0 and counts["below_table"] > 0 and counts["valid"] > 0
    for k in range(len(batch)):
        ref = naive_evaluate(batch.poses[k], pts, nrm, cfg, PANDA_GRIPPER, 0.0)
        assert batch.n_between[k] == ref["n_between"] and batch.n_contact[k] == ref["n_contact"]
        assert batch.width[k] == pytest.approx(ref["width"], abs=1e-9)
        assert batch.cost_between_fingers[k] == pytest.approx(ref["cost_between_fingers"], abs=1e-9)
        assert batch.cost_contact_patch[k] == pytest.approx(ref["cost_contact_patch"], abs=1e-9)
        assert bool(batch.collides[k]) == ref["collides"] and bool(batch.below_table[k]) == ref["below_table"]
        # the library's single-pose evaluation agrees too
        ev = evaluate_grasp(batch.poses[k], points, normals, cfg, table_z=0.0)
        assert (ev.n_between_points, ev.collides, ev.below_table) == (ref["n_between"], ref["collides"],
                                                                       ref["below_table"])
        assert ev.valid == bool(batch.valid[k])
        # poses are rigid, with the seed's normal as closing axis
        R = batch.poses[k][:3, :3]
        assert np.allclose(R.T @ R, np.eye(3), atol=1e-9) and np.linalg.det(R) == pytest.approx(1.0)
    assert np.allclose(batch.poses[:, :3, 1], nrm[batch.seed_index], atol=1e-12)


# ----------------------------------------------------------------------------- grasps on a can


@pytest.mark.parametrize("cost", ["between_fingers", "contact_patch"])
def test_cylinder_grasp_goes_across_the_diameter(can, cost):
    p, n = can
    grasps = AntipodalSampler(AntipodalConfig(cost=cost)).sample(p, n, table_z=0.0)
    assert len(grasps) >= 10
    assert [g.cost for g in grasps] == sorted(g.cost for g in grasps)
    for g in grasps[:5]:
        T = g.pose_world
        assert g.width == pytest.approx(0.06, abs=0.004)  # the diameter
        assert abs(T[2, 1]) < 0.1  # closing axis perpendicular to the cylinder axis (world z)
        assert np.hypot(T[0, 3] - 0.05, T[1, 3] - 0.02) < 0.004  # centred on the axis
        assert 0.0 < T[2, 3] < 0.12
        assert g.n_contact_points >= 10 and g.cost < -10


def test_estimated_normals_give_the_same_kind_of_grasp():
    rng = np.random.default_rng(1)
    raw, true_n = cylinder(rng)
    views = np.array([[0.6, 0.5, 0.5], [-0.5, -0.5, 0.5], [0.6, -0.5, 0.5], [-0.5, 0.6, 0.5]])
    seen_from = views[np.argmax(((views[None] - raw[:, None]) * true_n[:, None]).sum(-1), axis=1)]
    p, n, _ = preprocess_cloud(raw, viewpoints=seen_from)
    ref_p, ref_n, _ = preprocess_cloud(raw, normals=true_n)
    assert np.allclose(p, ref_p)
    angle = np.degrees(np.arccos(np.clip((n * ref_n).sum(1), -1, 1)))
    assert np.median(angle) < 3 and np.mean(angle < 30) > 0.9  # outward, except at the rim
    best = AntipodalSampler().sample(p, n, table_z=0.0)[0]
    assert best.width == pytest.approx(0.06, abs=0.005) and abs(best.pose_world[2, 1]) < 0.15


def test_sampling_is_deterministic(can):
    p, n = can
    a = AntipodalSampler(AntipodalConfig(seed=3)).sample(p, n, table_z=0.0)
    b = AntipodalSampler(AntipodalConfig(seed=3)).sample(p, n, table_z=0.0)
    c = AntipodalSampler(AntipodalConfig(seed=4)).sample(p, n, table_z=0.0)
    assert len(a) == len(b) and all(np.array_equal(x.pose_world, y.pose_world) for x, y in zip(a, b, strict=True))
    assert not np.array_equal(a[0].pose_world, c[0].pose_world)


# ----------------------------------------------------------------------------- rejections


def test_grasps_colliding_with_a_neighbour_are_rejected(can):
    p, n = can
    alone = AntipodalSampler(AntipodalConfig(num_seeds=128)).sample(p, n, table_z=0.0)
    # a wall 1.5 cm from the can's surface on its +x side, taller than the can
    wall_p, wall_n = box_surface([0.095, -0.1, 0.0], [0.115, 0.14, 0.2], step=0.004)
    points, normals = np.vstack([p, wall_p]), np.vstack([n, wall_n])
    target = np.arange(len(points)) < len(p)
    crowded = AntipodalSampler(AntipodalConfig(num_seeds=128)).sample(points, normals, target, table_z=0.0)
    assert 0 < len(crowded) < len(alone)
    left, right, palm = PANDA_GRIPPER.solid_boxes()
    for g in crowded:
        local = (wall_p - g.pose_world[:3, 3]) @ g.pose_world[:3, :3]
        assert not (left.contains(local).any() or right.contains(local).any() or palm.contains(local).any())
    # the removed grasps are those whose gripper reaches into the wall
    hits = 0
    for g in alone:
        local = (wall_p - g.pose_world[:3, 3]) @ g.pose_world[:3, :3]
        hits += any(b.contains(local, 0.002).any() for b in (left, right, palm))
    assert hits == len(alone) - len(crowded)
    # a pose pinching the can along x puts a finger inside the wall
    T = np.eye(4)
    T[:3, :3] = np.column_stack([[0, 1, 0], [1, 0, 0], [0, 0, -1]])  # closing along x, approach down
    T[:3, 3] = (0.05, 0.02, 0.1)
    assert not evaluate_grasp(T, p, n, table_z=0.0).collides
    assert evaluate_grasp(T, points, normals, table_z=0.0).collides


def test_table_is_respected_and_table_points_are_ignored(can):
    p, n = can
    cfg = AntipodalConfig(num_seeds=32)
    batch = AntipodalSampler(cfg).propose(p, n, table_z=0.0)
    assert batch.below_table.any()  # e.g. approaches from below
    corners = np.vstack([b.corners() for b in PANDA_GRIPPER.solid_boxes()])
    for k in np.flatnonzero(batch.valid):
        world = corners @ batch.poses[k][:3, :3].T + batch.poses[k][:3, 3]
        assert world[:, 2].min() >= cfg.table_clearance - 1e-12
    # a table plane in the cloud changes nothing when table_z is given
    g = np.arange(-0.3, 0.3, 0.005)
    table = np.stack(np.meshgrid(g, g, indexing="ij") + [np.zeros((len(g), len(g)))], -1).reshape(-1, 3)
    with_table = AntipodalSampler(cfg).sample(np.vstack([p, table]), np.vstack([n, np.tile([0, 0, 1.0], (len(table), 1))]),
                                              table_z=0.0)
    without = AntipodalSampler(cfg).sample(p, n, table_z=0.0)
    assert len(with_table) == len(without) and np.allclose(with_table[0].pose_world, without[0].pose_world)
    # without the table check, grasps from below the table appear
    free = AntipodalSampler(cfg).propose(p, n, table_z=None)
    low = [free.poses[k] for k in np.flatnonzero(free.valid)]
    assert min((corners @ T[:3, :3].T + T[:3, 3])[:, 2].min() for T in low) < 0.0


def test_too_wide_objects_give_no_grasp_across():
    rng = np.random.default_rng(2)
    raw, raw_n = cylinder(rng, radius=0.05, height=0.1, centre=(0.0, 0.0))
    p, n = preprocess_cloud(raw, normals=raw_n)[:2]
    batch = AntipodalSampler(AntipodalConfig(num_seeds=64)).propose(p, n, table_z=0.0)
    assert not batch.valid.any()  # 0.1 m diameter, solid top: nothing fits in a 0.08 m hand
    # and a narrower limit removes the 6 cm can's grasps too
    raw, raw_n = cylinder(rng)
    q, m = preprocess_cloud(raw, normals=raw_n)[:2]
    assert len(AntipodalSampler(AntipodalConfig(max_width=0.08)).sample(q, m, table_z=0.0)) > 0
    narrow = AntipodalSampler(AntipodalConfig(max_width=0.05)).propose(q, m, table_z=0.0)
    assert narrow.too_wide.any() and all(w <= 0.05 for w in narrow.width[narrow.valid])
    with pytest.raises(ValueError, match="max_width"):
        AntipodalSampler(AntipodalConfig(max_width=0.09))


# ----------------------------------------------------------------------------- the two costs


def handle_case(tilt_deg: float, handle: bool) -> tuple[np.ndarray, np.ndarray]:
    """Points in the TCP frame: a contact patch on each pad, normals tilted by ``tilt_deg``
    from the closing axis, and optionally a thin handle between the fingers nearer the
    palm (both faces, normals along the closing axis), touching neither pad."""
    g = np.arange(-0.0075, 0.0076, 0.0025)
    xs, zs = np.meshgrid(g, g, indexing="ij")
    pts, nrm = [], []
    c, s = np.cos(np.radians(tilt_deg)), np.sin(np.radians(tilt_deg))
    for side in (1.0, -1.0):
        pts.append(np.stack([xs.ravel(), np.full(xs.size, 0.02 * side), zs.ravel()], 1))
        nrm.append(np.tile([0.0, c * side, s], (xs.size, 1)))
    if handle:
        hz = np.arange(-0.035, -0.0149, 0.0025)
        hx, hzz = np.meshgrid(g, hz, indexing="ij")
        for side in (1.0, -1.0):
            pts.append(np.stack([hx.ravel(), np.full(hx.size, 0.004 * side), hzz.ravel()], 1))
            nrm.append(np.tile([0.0, side, 0.0], (hx.size, 1)))
    return np.vstack(pts), np.vstack(nrm)


def test_contact_patch_cost_ranks_a_handle_mixed_grasp_differently():
    """Thesis Figure 2.7: points between the fingers that the pads never touch (a mug
    handle) make Eq. 2.1 prefer a grasp whose actual contacts are poor."""
    rng = np.random.default_rng(5)
    T_world = np.eye(4)
    T_world[:3, :3] = Rotation.random(random_state=rng.integers(1 << 31)).as_matrix()
    T_world[:3, 3] = rng.uniform(-0.5, 0.5, 3)

    def scored(points_tcp, normals_tcp):
        p = points_tcp @ T_world[:3, :3].T + T_world[:3, 3]
        n = normals_tcp @ T_world[:3, :3].T
        ev = evaluate_grasp(T_world, p, n, AntipodalConfig())
        assert not ev.collides and ev.valid
        return ev

    mixed = scored(*handle_case(tilt_deg=60.0, handle=True))  # poor pads + handle
    clean = scored(*handle_case(tilt_deg=0.0, handle=False))  # good pads only
    n_pad = 2 * 49
    assert mixed.n_contact_points == clean.n_contact_points == n_pad
    assert mixed.cost_contact_patch == pytest.approx(-n_pad * 0.25)
    assert clean.cost_contact_patch == pytest.approx(-n_pad)
    assert mixed.cost_between_fingers == pytest.approx(-n_pad * 0.25 - (mixed.n_between_points - n_pad))
    # Eq. 2.1 prefers the handle-mixed grasp, the contact-patch cost the clean one
    assert mixed.cost_between_fingers < clean.cost_between_fingers
    assert clean.cost_contact_patch < mixed.cost_contact_patch


def test_cost_variants_rank_a_mug_differently():
    """On a hollow mug Eq. 2.1 also counts the inner wall and bottom between the fingers."""
    rng = np.random.default_rng(0)
    R, wall, H = 0.035, 0.004, 0.09
    parts = []
    for radius, sign, n_pts in ((R, 1.0, 12000), (R - wall, -1.0, 12000)):
        th, z = rng.uniform(0, 2 * np.pi, n_pts), rng.uniform(0.005, H, n_pts)
        parts.append((np.stack([radius * np.cos(th), radius * np.sin(th), z], 1),
                      sign * np.stack([np.cos(th), np.sin(th), 0 * z], 1)))
    r, th = np.sqrt(rng.uniform(0, (R - wall) ** 2, 3000)), rng.uniform(0, 2 * np.pi, 3000)
    parts.append((np.stack([r * np.cos(th), r * np.sin(th), np.full(3000, 0.005)], 1), np.tile([0, 0, 1.0], (3000, 1))))
    p, n = preprocess_cloud(np.vstack([a for a, _ in parts]), normals=np.vstack([b for _, b in parts]))[:2]
    eq21 = AntipodalSampler(AntipodalConfig(cost="between_fingers", num_seeds=200)).sample(p, n, table_z=0.0)
    patch = AntipodalSampler(AntipodalConfig(cost="contact_patch", num_seeds=200)).sample(p, n, table_z=0.0)
    assert eq21 and patch
    assert not np.allclose(eq21[0].pose_world, patch[0].pose_world)
    assert patch[0].cost_contact_patch < eq21[0].cost_contact_patch
    assert eq21[0].cost_between_fingers < patch[0].cost_between_fingers


# ----------------------------------------------------------------------------- preprocessing


def test_voxel_downsample_matches_a_dictionary_reference():
    rng = np.random.default_rng(3)
    p = rng.uniform(-0.05, 0.05, (3000, 3))
    n = rng.normal(size=(3000, 3))
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    labels = rng.integers(0, 3, 3000)
    out, out_n, out_l, _ = voxel_downsample(p, 0.01, n, labels)
    groups: dict[tuple, list[int]] = {}
    for i, key in enumerate(map(tuple, np.floor(p / 0.01).astype(int))):
        groups.setdefault(key, []).append(i)
    assert len(out) == len(groups)
    for k, key in enumerate(sorted(groups)):
        idx = groups[key]
        assert np.allclose(out[k], p[idx].mean(0))
        mean_n = n[idx].sum(0)
        if np.linalg.norm(mean_n) > 1e-6:
            assert np.allclose(out_n[k], mean_n / np.linalg.norm(mean_n))
        counts = np.bincount(labels[idx], minlength=3)
        assert counts[out_l[k]] == counts.max()


def test_bad_input_is_rejected(can):
    p, n = can
    with pytest.raises(ValueError, match="points must be"):
        AntipodalSampler().sample(p[:, :2], n)
    with pytest.raises(ValueError, match="normals"):
        AntipodalSampler().sample(p, n[:-1])
    bad = p.copy()
    bad[0, 0] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        AntipodalSampler().sample(bad, n)
    with pytest.raises(ValueError, match="target_mask"):
        AntipodalSampler().sample(p, n, target_mask=np.ones(3, dtype=bool))
    with pytest.raises(ValueError, match="cost"):
        AntipodalConfig(cost="eq21")
    assert AntipodalSampler().sample(p, n, target_mask=np.zeros(len(p), dtype=bool)) == []
