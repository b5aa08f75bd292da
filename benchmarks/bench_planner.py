"""Grasp-stage speed: MPlib planning, antipodal sampling and SAPIEN physics with the Panda.

Run ``python -m benchmarks.bench_planner``; prints a Markdown section and writes it to
``benchmarks/results/planner.md``. Takes well under a minute.

* planning: ``GraspPlanner.plan_to_pose`` (IK + RRTConnect + dense re-check + TOPP-RA)
  and MPlib's own ``Planner.plan_pose`` on the same goals, straight 0.2 m approaches
  (``plan_straight``, Cartesian CLIK waypoints) beside MPlib's ``plan_screw``, all with a
  tabletop point cloud as obstacle;
* antipodal sampling on a synthetic tabletop cloud (8 objects, 5 mm voxels);
* SAPIEN physics steps per second with the robot under gravity compensation, alone and
  with the table and 8 resting objects.
"""

from __future__ import annotations

import os

from benchmarks.harness import cpu_model, pin_threads, write_section

pin_threads()  # one thread each: before numpy / torch create their pools

import argparse  # noqa: E402
import platform  # noqa: E402
import statistics  # noqa: E402
import time  # noqa: E402
from collections.abc import Callable  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

RESULTS = Path(__file__).resolve().parent / "results" / "planner.md"

# (x, y, radius, height) of the tabletop objects (cylinders standing on z = 0)
OBJECTS = [(-0.12, -0.10, 0.030, 0.12), (0.00, -0.14, 0.040, 0.08), (0.12, -0.08, 0.025, 0.20),
           (-0.14, 0.06, 0.035, 0.10), (0.02, 0.02, 0.033, 0.12), (0.14, 0.08, 0.028, 0.15),
           (-0.04, 0.15, 0.045, 0.07), (0.10, 0.18, 0.030, 0.10)]


def timed(fn: Callable[[], object]) -> tuple[float, float, object]:
    """(wall ms, this thread's CPU ms, result) of one call."""
    c0, t0 = time.thread_time(), time.perf_counter()
    out = fn()
    return (time.perf_counter() - t0) * 1e3, (time.thread_time() - c0) * 1e3, out


def summary(wall: list[float], cpu: list[float]) -> str:
    return f"{statistics.median(cpu):.1f} | {statistics.median(wall):.1f} | {max(wall):.1f} | {len(wall)}"


def tabletop_cloud(rng: np.random.Generator, per_object: int = 6000):
    """Raw surface points, outward normals and object labels of the 8 cylinders."""
    pts, nrm, lab = [], [], []
    for k, (x, y, r, h) in enumerate(OBJECTS):
        n_side, n_top = per_object, int(per_object * r / h / 2) + 200
        th, z = rng.uniform(0, 2 * np.pi, n_side), rng.uniform(0, h, n_side)
        pts.append(np.stack([x + r * np.cos(th), y + r * np.sin(th), z], 1))
        nrm.append(np.stack([np.cos(th), np.sin(th), 0 * z], 1))
        rr, tt = np.sqrt(rng.uniform(0, r * r, n_top)), rng.uniform(0, 2 * np.pi, n_top)
        pts.append(np.stack([x + rr * np.cos(tt), y + rr * np.sin(tt), np.full(n_top, h)], 1))
        nrm.append(np.tile([0.0, 0.0, 1.0], (n_top, 1)))
        lab.append(np.full(n_side + n_top, k))
    return np.vstack(pts), np.vstack(nrm), np.concatenate(lab)


def top_down(x: float, y: float, z: float, yaw: float) -> np.ndarray:
    from data.conventions import rot_z

    T = np.eye(4)
    T[:3, :3] = rot_z(yaw) @ np.diag([1.0, -1.0, -1.0])
    T[:3, 3] = (x, y, z)
    return T


def bench_planning(rows: list[str], cloud: np.ndarray) -> None:
    import mplib

    from grasp.planner import GraspPlanner, pose_to_mplib
    from grasp.robot import RobotConfig

    rest = np.array(RobotConfig().rest_qpos)
    wall, cpu, planner = timed(GraspPlanner)
    rows.append(f"| `GraspPlanner()` (load URDF + SRDF, cached assets) | {cpu:.1f} | {wall:.1f} | {wall:.1f} | 1 |")
    planner.set_point_cloud(cloud)
    # grasp-like goals above the objects (pre-grasp heights), varied yaw
    goals = [top_down(x, y, h + 0.2, yaw) for (x, y, _, h), yaw in zip(OBJECTS, np.linspace(-1.2, 1.2, 8),
                                                                         strict=True)]
    res = [timed(lambda g=g: planner.plan_to_pose(g, rest)) for g in goals]
    ok = sum(r[2].ok for r in res)
    rows.append(f"| `plan_to_pose` (ours: IK, RRTConnect, dense re-check, TOPP-RA), {ok}/{len(goals)} ok | "
                f"{summary([r[0] for r in res], [r[1] for r in res])} |")
    base_inv = np.linalg.inv(planner.base_pose)
    raw = [timed(lambda g=g: planner.planner.plan_pose(pose_to_mplib(base_inv @ g), rest, time_step=0.01,
                                                       wrt_world=False)) for g in goals]
    ok_raw = sum(r[2]["status"] == "Success" for r in raw)
    rows.append(f"| MPlib `Planner.plan_pose` (no dense re-check), {ok_raw}/{len(goals)} ok | "
                f"{summary([r[0] for r in raw], [r[1] for r in raw])} |")
    # straight 0.2 m descents from the pre-grasp poses
    starts = [r[2] for r in res if r[2].ok]
    lines, screws = [], []
    for traj, g in zip(starts, goals, strict=False):
        q = rest.copy()
        q[:7] = traj.final
        target = g.copy()
        target[2, 3] -= 0.2
        with planner.without_clouds(["scene"]):  # the target's own points are not obstacles here
            lines.append(timed(lambda t=target, q=q: planner.plan_straight(t, q)))
            screws.append(timed(lambda t=target, q=q: planner.plan_screw(t, q)))
    err = [np.linalg.norm(planner.fk(np.r_[r[2].final, rest[7:]])[:3, 3] - (g[:3, 3] - [0, 0, 0.2]))
           for r, g in zip(lines, goals, strict=False) if r[2].ok]
    err_s = [np.linalg.norm(planner.fk(np.r_[r[2].final, rest[7:]])[:3, 3] - (g[:3, 3] - [0, 0, 0.2]))
             for r, g in zip(screws, goals, strict=False) if r[2].ok]
    rows.append(f"| `plan_straight` 0.2 m (ours: CLIK waypoints every 5 mm), end error "
                f"{1e3 * max(err):.3f} mm | {summary([r[0] for r in lines], [r[1] for r in lines])} |")
    rows.append(f"| MPlib `plan_screw` 0.2 m, end error {1e3 * max(err_s):.2f} mm | "
                f"{summary([r[0] for r in screws], [r[1] for r in screws])} |")
    _ = mplib


def bench_antipodal(rows: list[str], raw: tuple[np.ndarray, np.ndarray, np.ndarray]) -> dict[str, float]:
    from grasp.antipodal import AntipodalConfig, AntipodalSampler, preprocess_cloud

    points, normals, labels = raw
    view = np.array([-0.5, 0.45, 0.7])
    cfg = AntipodalConfig()
    wall, cpu, (p, n, lab) = timed(lambda: preprocess_cloud(points, cfg, labels=labels, viewpoints=view))
    info = {"raw": len(points), "voxels": len(p)}
    rows.append(f"| preprocess {len(points)} raw points: 5 mm voxels + Open3D normals -> {len(p)} points | "
                f"{cpu:.1f} | {wall:.1f} | {wall:.1f} | 1 |")
    sampler = AntipodalSampler(cfg)
    sampler.sample(p, n, lab == 4, table_z=0.0)  # warm-up (imports)
    for seeds in (16, 64, 128):
        s = AntipodalSampler(AntipodalConfig(num_seeds=seeds))
        res = [timed(lambda k=k, s=s: s.sample(p, n, lab == k, table_z=0.0)) for k in range(len(OBJECTS))]
        valid = int(np.median([len(r[2]) for r in res]))
        rows.append(f"| antipodal `sample`, one target, {seeds} seeds x 8 rolls = {seeds * 8} candidates "
                    f"(median {valid} valid) | {summary([r[0] for r in res], [r[1] for r in res])} |")
    return info


def bench_physics(rows: list[str]) -> None:
    import sapien

    from grasp.robot import load_panda

    for with_objects in (False, True):
        scene = sapien.Scene([sapien.physx.PhysxCpuSystem()])
        scene.set_timestep(1 / 500)
        robot = load_panda(scene)
        if with_objects:
            table = scene.create_actor_builder()
            table.add_box_collision(half_size=[0.6, 0.5, 0.025])
            table.build_static("table").set_pose(sapien.Pose([0, 0, -0.025]))
            for x, y, r, h in OBJECTS:
                b = scene.create_actor_builder()
                b.add_cylinder_collision(radius=r, half_length=h / 2)
                b.build("object").set_pose(sapien.Pose([x, y, h / 2], [0.7071068, 0, 0.7071068, 0]))
            robot.step(250)  # settle
        steps = 1000
        wall, cpu, _ = timed(lambda r=robot, k=steps: r.step(k))
        what = "robot + table + 8 resting cylinders" if with_objects else "robot alone"
        rows.append(f"| SAPIEN {steps} steps at 500 Hz with gravity compensation, {what}: "
                    f"**{steps / wall * 1e3:.0f} steps/s** ({steps / 500 / wall * 1e3:.0f}x real time) | "
                    f"{cpu / steps:.3f} | {wall / steps:.3f} | - | {steps} |")


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog="python -m benchmarks.bench_planner", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--no-write", action="store_true", help="print only; do not update the results file")
    args = parser.parse_args(argv)

    import mplib
    import open3d
    import sapien
    import torch

    from grasp.antipodal import AntipodalConfig, preprocess_cloud
    from grasp.panda_assets import PandaAssets

    load0 = os.getloadavg()[0]
    PandaAssets.ensure()
    rng = np.random.default_rng(0)
    raw = tabletop_cloud(rng)
    cloud = preprocess_cloud(raw[0], AntipodalConfig(), normals=raw[1])[0]

    rows_plan: list[str] = []
    bench_planning(rows_plan, cloud)
    rows_grasp: list[str] = []
    info = bench_antipodal(rows_grasp, raw)
    rows_phys: list[str] = []
    bench_physics(rows_phys)
    load1 = os.getloadavg()[0]

    header = "| what | CPU ms (median) | wall ms (median) | wall ms (max) | calls |\n| --- | ---: | ---: | ---: | ---: |"
    section = "\n".join([
        "## Grasp stage: planning, antipodal sampling, physics",
        "",
        f"Machine: {cpu_model()}, {os.cpu_count()} logical cores; numpy/BLAS pinned to one thread; "
        f"Python {platform.python_version()}, numpy {np.__version__}, torch {torch.__version__}, "
        f"sapien {sapien.__version__}, mplib {mplib.__version__}, open3d {open3d.__version__}. "
        f"Load average before / after: {load0:.2f} / {load1:.2f} (other jobs share these cores, so wall "
        "times are inflated when it exceeds about 1; CPU time is this thread's own).",
        "",
        f"Scene: 8 cylinders (r 2.5-4.5 cm, h 7-20 cm) on a table at z = 0, {info['raw']} surface points, "
        f"{info['voxels']} after 5 mm voxels; robot base at (-0.615, 0, 0). Planning goals: top-down TCP "
        "poses 0.2 m above each object (the pre-grasps), the voxelised cloud as obstacle "
        "(5 mm octree), start at the rest pose; the straight lines descend 0.2 m from there.",
        "",
        "### Planning",
        "",
        header,
        *rows_plan,
        "",
        "### Antipodal grasp proposals",
        "",
        header,
        *rows_grasp,
        "",
        "### Physics (SAPIEN 3, PhysX CPU, physics-only scene)",
        "",
        "| what | CPU ms / step | wall ms / step | - | steps |\n| --- | ---: | ---: | ---: | ---: |",
        *rows_phys,
        "",
    ])
    print(section)
    if not args.no_write:
        write_section(RESULTS, section)


if __name__ == "__main__":
    main()
