"""The active-exploration baseline (thesis 2.4, [KSP+15]): the TSDF map, frontier
detection, the visibility model and its Kalman update, the view trajectory optimisation,
and an end-to-end attempt on a can hidden behind a box."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from data.conventions import UPRIGHT, look_at_opencv
from data.scene_spec import PlacedObject, SceneSpec
from grasp.baselines.frontiers import (
    FrontierConfig,
    OccludedRegion,
    OccluderBox,
    detect_frontiers,
    first_box_hit,
)
from grasp.baselines.tsdf_map import TSDFMap
from grasp.baselines.view_optimizer import (
    Pinhole,
    ViewOptimizerConfig,
    ViewTrajectoryProblem,
    ekf_update,
    initial_controls,
    measurement_variance,
    visibility_signed_distance,
)

W, H, F = 160, 120, 120.0
K = np.array([[F, 0.0, W / 2], [0.0, F, H / 2], [0.0, 0.0, 1.0]])
CAMERA = Pinhole(K, W, H, 0.05, 3.0)


def render_box_on_table(T_world_cv: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """Depth (H, W) m of an axis-aligned box [lo, hi] standing on the table z = 0, ray cast."""
    u, v = np.meshgrid(np.arange(W) + 0.5, np.arange(H) + 0.5)
    rays_cv = np.stack([(u - K[0, 2]) / F, (v - K[1, 2]) / F, np.ones_like(u)], axis=-1)
    d = rays_cv @ T_world_cv[:3, :3].T  # world direction per unit of depth
    o = T_world_cv[:3, 3]
    with np.errstate(divide="ignore", invalid="ignore"):
        t_table = np.where(d[..., 2] < 0, -o[2] / d[..., 2], np.inf)
        t1, t2 = (lo - o) / d, (hi - o) / d
    t_in = np.minimum(t1, t2).max(axis=-1)
    t_out = np.maximum(t1, t2).min(axis=-1)
    t_box = np.where((t_in <= t_out) & (t_in > 0), t_in, np.inf)
    depth = np.minimum(t_table, t_box)  # depth along the optical axis: rays_cv has z = 1
    return np.where(np.isfinite(depth), depth, 0.0).astype(np.float32)


LO, HI = np.array([-0.04, -0.05, 0.0]), np.array([0.04, 0.05, 0.12])
EYE = np.array([-0.5, 0.0, 0.35])


def mapped_box() -> TSDFMap:
    m = TSDFMap(np.array([-0.32, -0.32, -0.016]), 0.64, 80, 0.024)
    T = look_at_opencv(EYE, np.array([0.0, 0.0, 0.05]))
    m.integrate(render_box_on_table(T, LO, HI), K, T)
    return m


def test_tsdf_map_sees_the_front_of_a_box_and_not_its_shadow():
    m = mapped_box()
    g = m.grid()
    assert m.images == 1 and g.tsdf.shape == (80, 80, 80) and g.voxel == pytest.approx(0.008)

    def at(x: float, y: float, z: float) -> tuple[float, float]:
        i, j, k = np.floor((np.array([x, y, z]) - g.origin) / g.voxel).astype(int)
        assert np.allclose(g.centres(np.array([[i, j, k]]))[0], [x, y, z], atol=g.voxel / 2)
        return g.tsdf[i, j, k], g.weight[i, j, k]

    # along x at mid height: observed free space, the surface crossing at the front face
    # (x = -0.04), a truncation band behind it, then the box's shadow, never observed
    xs = np.arange(-0.124, 0.12, 0.008)
    profile = [at(x, 0.004, 0.06) for x in xs]
    tsdf, weight = np.array([t for t, _ in profile]), np.array([w for _, w in profile])
    assert np.all(weight[xs < -0.02] > 0) and np.all(tsdf[xs < -0.07] == pytest.approx(1.0))
    crossing = np.flatnonzero((tsdf[:-1] > 0) & (tsdf[1:] <= 0) & (weight[1:] > 0))
    assert len(crossing) == 1 and abs(xs[crossing[0]] + 0.04) <= g.voxel
    assert np.all(weight[xs > 0.0] == 0)
    # on the line of sight, halfway to the box: observed free space; above the camera: unseen
    assert at(-0.296, 0.004, 0.228) == (pytest.approx(1.0), pytest.approx(1.0))
    assert at(0.004, 0.004, 0.5)[1] == 0


def test_frontiers_find_the_box_and_the_space_it_hides():
    g = mapped_box().grid()
    f = detect_frontiers(g, EYE, 0.0, np.array([0.05, 0.0, 0.05]), FrontierConfig(focus_radius=0.25))
    assert len(f.boxes) == 1
    box = f.boxes[0]
    # only the faces the camera saw are surface: the box spans the front face and the top
    assert box.centre[1] == pytest.approx(0.0, abs=0.01) and box.half[1] == pytest.approx(0.05, abs=0.012)
    assert box.centre[2] + box.half[2] == pytest.approx(0.12, abs=0.012)
    faces = box.frontier_faces(EYE)
    assert any(n[0] < -0.9 for _, n in faces)  # the face towards the camera is a frontier
    assert len(f.regions) == 1
    r = f.regions[0]
    assert r.occluder == 0 and r.n_voxels >= 10
    assert r.mean[0] > 0.04  # behind the box, seen from the camera at x = -0.5
    assert np.all(np.linalg.eigvalsh(r.cov) > 0)


def test_first_box_hit_agrees_with_brute_force_sampling():
    rng = np.random.default_rng(0)
    boxes = [OccluderBox(np.array([0.0, 0.0, 0.05]), np.eye(3), np.array([0.03, 0.04, 0.05]), 10),
             OccluderBox(np.array([0.1, 0.05, 0.04]),
                         np.array([[math.cos(0.5), -math.sin(0.5), 0], [math.sin(0.5), math.cos(0.5), 0], [0, 0, 1]]),
                         np.array([0.02, 0.05, 0.04]), 10)]
    eye = np.array([-0.3, 0.02, 0.3])
    points = rng.uniform([-0.1, -0.15, 0.0], [0.25, 0.2, 0.15], (400, 3))
    hit = first_box_hit(eye, points, boxes)
    s = np.linspace(0.0, 1.0, 4001)[:, None]
    for p, h in zip(points, hit, strict=True):
        line = eye + s * (p - eye)
        inside = [np.flatnonzero(b.signed_distance(line) <= 0) for b in boxes]
        first = [idx[0] if len(idx) else np.inf for idx in inside]
        expect = -1 if not np.isfinite(min(first)) else int(np.argmin(first))
        if expect != h:  # only a grazing segment may disagree with the sampling
            assert min(b.signed_distance(line).min() for b in boxes) > -1e-3
    assert (hit >= 0).sum() > 20 and (hit == -1).sum() > 20


def test_visibility_is_negative_in_view_and_positive_behind_a_box_or_the_camera():
    T = look_at_opencv(np.array([-0.5, 0.0, 0.3]), np.array([0.0, 0.0, 0.05]))
    target = np.array([[0.1, 0.0, 0.05]])
    assert visibility_signed_distance(target, T, CAMERA, [])[0] < -0.01
    behind = np.array([[-0.9, 0.0, 0.5]])
    assert visibility_signed_distance(behind, T, CAMERA, [])[0] > 0.1
    wall = OccluderBox(np.array([-0.1, 0.0, 0.1]), np.eye(3), np.array([0.02, 0.1, 0.1]), 50)
    assert visibility_signed_distance(target, T, CAMERA, [wall])[0] > 0.01
    aside = dataclasses.replace(wall, centre=np.array([-0.1, 0.5, 0.1]))
    assert visibility_signed_distance(target, T, CAMERA, [aside])[0] < -0.01


def test_the_kalman_update_shrinks_what_is_seen_and_keeps_what_is_not():
    cfg = ViewOptimizerConfig()
    cov = np.diag([0.02, 0.01, 0.03]) ** 2
    seen = ekf_update(cov, measurement_variance(-0.05, cfg))
    hidden = ekf_update(cov, measurement_variance(0.05, cfg))
    r = cfg.sigma_visible_m ** 2
    assert np.allclose(np.diag(seen), np.diag(cov) * r / (np.diag(cov) + r), rtol=1e-3)  # scalar Kalman gain
    assert np.trace(seen) < 0.02 * np.trace(cov)
    assert np.trace(hidden) > 0.9 * np.trace(cov)
    assert measurement_variance(0.0, cfg) == pytest.approx(cfg.sigma_visible_m * cfg.sigma_hidden_m)  # geometric mean


def _pan_tilt_camera(q: np.ndarray) -> np.ndarray:
    """A camera on a 0.6 m circle around the origin: joint 0 its azimuth, joint 1 its height."""
    eye = np.array([0.6 * math.cos(q[0]), 0.6 * math.sin(q[0]), 0.3 + 0.2 * q[1]])
    return look_at_opencv(eye, np.array([0.0, 0.0, 0.05]))


def test_the_optimiser_moves_the_camera_until_the_hidden_region_is_seen():
    # a wall at x = 0.1 hides the region at x = 0.2 from the camera at azimuth pi (x = -0.6)
    wall = OccluderBox(np.array([0.1, 0.0, 0.1]), np.eye(3), np.array([0.02, 0.15, 0.1]), 50)
    region = OccludedRegion(np.array([0.2, 0.0, 0.05]), np.diag([0.02, 0.03, 0.02]) ** 2, 40, 0)
    limits = np.array([[-math.pi - 1, math.pi + 1]] + [[-2.0, 2.0]] * 6)
    cfg = ViewOptimizerConfig(max_joint_speed=1.0)
    q0 = np.array([math.pi, 0.0, 0, 0, 0, 0, 0])
    problem = ViewTrajectoryProblem(q0, [region], [wall], CAMERA, _pan_tilt_camera, limits, cfg)
    assert visibility_signed_distance(region.mean[None], _pan_tilt_camera(q0), CAMERA, [wall])[0] > 0
    goal = q0.copy()
    goal[0] = math.pi - 2.0  # a heuristic towards the far side, as the baseline's
    u0 = initial_controls(q0, goal, cfg)
    u = problem.solve(u0)
    assert problem.cost(u) <= problem.cost(u0) < problem.cost(np.zeros_like(u0))
    assert problem.uncertainty(u) < 0.05 * problem.prior_uncertainty()
    x = problem.states(u)
    assert np.all(np.abs(u) <= cfg.max_joint_speed + 1e-9)
    assert np.all(x >= limits[:, 0] + cfg.joint_margin - 1e-6) and np.all(x <= limits[:, 1] - cfg.joint_margin + 1e-6)
    # without any motion nothing is learnt: the optimiser has to move
    assert problem.uncertainty(np.zeros_like(u)) > 0.9 * problem.prior_uncertainty()


def test_the_method_is_registered_with_its_own_config_section():
    from grasp.config import LATE_SECTIONS, METHODS, NOISY_METHODS, GraspConfig

    assert "explore" in METHODS and "explore" in NOISY_METHODS and LATE_SECTIONS["active"] == "explore"
    cfg = GraspConfig()
    # the new section leaves the other methods' digests (and their cached attempts) as they were
    assert cfg.digest("antipodal") == cfg.digest() == "5637b7ef75d5"
    assert cfg.digest("explore") != cfg.digest()
    with pytest.raises(ValueError, match="map_resolution"):
        dataclasses.replace(cfg.active, map_resolution=4)


def _can_behind_a_box(db) -> SceneSpec:
    """A can with a bottle about 0.2 m tall between it and the robot, 0.12 m away."""
    can = db.get("can", "can-0001")
    T = np.eye(4)
    T[:3, :3] = UPRIGHT
    T[:3, 3] = (0.08, 0.0, can.extents[1] / 2 + 0.0005)
    objects = [PlacedObject.from_pose("can", "can-0001", T, instance_id=1)]
    bottle = min(db.models("bottle"), key=lambda m: abs(m.extents[1] - 0.2))
    bottle_id = bottle.model_id
    T2 = np.eye(4)
    T2[:3, :3] = UPRIGHT
    T2[:3, 3] = (-0.04, 0.0, bottle.extents[1] / 2 + 0.0005)
    objects.append(PlacedObject.from_pose("bottle", bottle_id, T2, instance_id=2))
    return SceneSpec("hidden-can", objects=objects)


@pytest.mark.render
@pytest.mark.slow
def test_an_attempt_explores_until_its_grasp_is_good_enough_then_grasps(small_db):
    from grasp.baselines.active_explore import run_explore
    from grasp.config import GraspConfig

    spec = _can_behind_a_box(small_db)
    cfg = GraspConfig()
    strict = dataclasses.replace(cfg, active=dataclasses.replace(cfg.active, grasp_cost_threshold=-1e3, max_rounds=1))
    result = run_explore(spec, small_db, 1, strict)
    o = result.outcome
    a = o.extra["active"]
    assert o.method == "explore" and a["rounds"] == 1
    detail = a["rounds_detail"][0]
    assert detail["regions"] >= 1 and detail["expected"] < detail["prior"]
    assert a["steps"] >= 1 and a["captures"] == 2 + a["steps"]
    phases = [n for n, _ in result.commands.phases]
    assert phases[0] == "explore" and phases[-1] == "hold"
    assert o.success, o.message
    # with the default threshold the first views already offer a good grasp of a lone can
    easy = run_explore(_can_behind_a_box(small_db), small_db, 2, cfg).outcome
    assert easy.extra["active"]["stop"] in ("grasp", "no occluded region")
