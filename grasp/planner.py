"""Motion planning for the Panda with MPlib 0.2.1 (thesis appendix A).

:class:`GraspPlanner` wraps ``mplib.Planner``: collision-aware IK with random restarts,
RRTConnect in joint space, straight-line Cartesian motions (waypoints solved by MPlib's
Pinocchio CLIK), and TOPP-RA time parameterisation. The scene is a set of named point clouds (MPlib builds an octree of
``resolution``-sized boxes from each) and, after closing, the grasped object attached
to the TCP link.

Frames: every pose and point passed in or returned is in the **world** frame; the
planner converts to the robot base frame, in which MPlib plans (its own base pose stays
the identity). Grasp poses are TCP poses (:mod:`grasp.gripper`: z approach, y closing).

Joint vectors: ``qpos`` arguments are the full 9-vector of :class:`grasp.robot.PandaRobot`
(7 arm joints, 2 finger joints in metres); the fingers take part in collision checks but
are not planned. Trajectories hold the 7 arm joints only.

Determinism: MPlib's global seed (``std::srand``, OMPL's and FCL's generators) is reset
to ``PlannerConfig.seed`` at the start of every planning call, so a call's result
depends only on its inputs, not on what was planned before.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from data.conventions import matrix_from_quat_wxyz, quat_wxyz_from_matrix
from grasp.panda_assets import TCP_LINK, PandaAssets
from grasp.robot import RobotConfig

STATUS_SUCCESS = "success"
STATUS_IK_FAILED = "ik_failed"
STATUS_PLANNING_FAILED = "planning_failed"


@dataclass(frozen=True)
class PlannerConfig:
    """Planner settings.

    * ``time_step`` (s): spacing of the returned trajectory samples.
    * ``planning_time`` (s) and ``rrt_range`` (rad) of RRTConnect.
    * ``ik_restarts``: IK attempts (the first from the current joints, then random);
      ``ik_tolerance``: MPlib's pose distance (position error + quaternion error norms).
    * ``straight_step`` (m, and rad of rotation): waypoint spacing of straight-line
      motions (each waypoint is collision-checked); ``straight_ik_eps`` /
      ``straight_ik_iters``: CLIK tolerance and iterations per waypoint;
      ``max_joint_step`` (rad): the largest joint change allowed between waypoints.
    * ``check_step`` (rad): largest joint change between two dense collision checks of a
      joint-space path; ``waypoint_step`` (rad): waypoint spacing handed to TOPP-RA so
      that its spline hugs the checked polyline; ``plan_attempts``: RRTConnect seeds.
    * ``screw_qpos_step`` (rad): step of MPlib's ``plan_screw`` (:meth:`GraspPlanner.plan_screw`).
    * ``cloud_resolution`` (m): octree voxel of the point-cloud obstacles (the thesis's
      5 mm voxels).
    * ``joint_vel_limits`` (rad/s) and ``joint_acc_limits`` (rad/s^2) of the seven arm
      joints for TOPP-RA.
    * ``pregrasp_distance`` (m): how far the pre-grasp backs off along the approach axis;
      ``lift_height`` (m): the lift after closing.
    * ``seed``: MPlib's global seed, reset before every call (OMPL refuses 0).
    """

    move_group: str = TCP_LINK
    time_step: float = 0.01
    planning_time: float = 1.0
    rrt_range: float = 0.1
    ik_restarts: int = 20
    ik_tolerance: float = 1e-3
    screw_qpos_step: float = 0.02
    straight_step: float = 0.005
    straight_ik_eps: float = 1e-6
    straight_ik_iters: int = 200
    max_joint_step: float = 0.2
    check_step: float = 0.01
    waypoint_step: float = 0.05
    plan_attempts: int = 3
    cloud_resolution: float = 0.005
    joint_vel_limits: tuple[float, ...] = (1.0,) * 7
    joint_acc_limits: tuple[float, ...] = (1.0,) * 7
    pregrasp_distance: float = 0.2
    lift_height: float = 0.2
    seed: int = 1

    def __post_init__(self) -> None:
        for name in ("time_step", "planning_time", "rrt_range", "ik_tolerance", "screw_qpos_step",
                     "cloud_resolution", "straight_step", "straight_ik_eps", "max_joint_step",
                     "check_step", "waypoint_step"):
            if not getattr(self, name) > 0:
                raise ValueError(f"PlannerConfig.{name} must be positive, got {getattr(self, name)!r}")
        if self.straight_ik_iters < 1:
            raise ValueError(f"PlannerConfig.straight_ik_iters must be >= 1, got {self.straight_ik_iters}")
        if self.plan_attempts < 1:
            raise ValueError(f"PlannerConfig.plan_attempts must be >= 1, got {self.plan_attempts}")
        if self.ik_restarts < 1:
            raise ValueError(f"PlannerConfig.ik_restarts must be >= 1, got {self.ik_restarts}")
        for name in ("joint_vel_limits", "joint_acc_limits"):
            v = getattr(self, name)
            if len(v) != 7 or min(v) <= 0:
                raise ValueError(f"PlannerConfig.{name} needs 7 positive values, got {v!r}")
        if self.pregrasp_distance < 0 or self.lift_height < 0:
            raise ValueError("PlannerConfig.pregrasp_distance and lift_height must be >= 0")
        if self.seed <= 0:
            raise ValueError(f"PlannerConfig.seed must be positive (OMPL rejects 0), got {self.seed}")


@dataclass
class Trajectory:
    """A time-parameterised arm trajectory, or the reason there is none.

    ``positions`` / ``velocities``: (T, 7) rad and rad/s of the arm joints sampled every
    ``time_step`` seconds, the first row the start and the last the goal; (0, 7) when
    ``status`` is not ``"success"``. ``status`` is ``"success"``, ``"ik_failed"`` or
    ``"planning_failed"``; ``message`` is MPlib's own wording (or ours). ``unreachable``:
    a failed straight line whose waypoint has no IK solution within the joint limits (its
    status stays ``"planning_failed"``; the grasp search counts such an approach as
    ``"ik_failed"``).
    """

    positions: np.ndarray
    velocities: np.ndarray
    time_step: float
    status: str
    message: str = ""
    unreachable: bool = False

    @property
    def ok(self) -> bool:
        return self.status == STATUS_SUCCESS

    @property
    def duration(self) -> float:
        """Seconds from the first to the last sample."""
        return max(len(self.positions) - 1, 0) * self.time_step

    @property
    def final(self) -> np.ndarray:
        """(7,) last arm configuration; ``ValueError`` on a failed trajectory."""
        if not len(self.positions):
            raise ValueError(f"trajectory has no samples (status {self.status!r}: {self.message})")
        return self.positions[-1]

    @classmethod
    def failure(cls, status: str, message: str, time_step: float, unreachable: bool = False) -> Trajectory:
        return cls(np.zeros((0, 7)), np.zeros((0, 7)), time_step, status, message, unreachable)


def status_from_mplib(message: str) -> str:
    """Map MPlib's status text to ``"success"``, ``"ik_failed"`` or ``"planning_failed"``."""
    if message == "Success":
        return STATUS_SUCCESS
    if message.startswith("IK Failed"):
        return STATUS_IK_FAILED
    return STATUS_PLANNING_FAILED


def pose_to_mplib(T: np.ndarray) -> Any:
    import mplib

    T = np.asarray(T, dtype=np.float64)
    return mplib.Pose(T[:3, 3], quat_wxyz_from_matrix(T[:3, :3]))


def pose_from_mplib(pose: Any) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = matrix_from_quat_wxyz(np.asarray(pose.q, dtype=np.float64))
    T[:3, 3] = np.asarray(pose.p, dtype=np.float64)
    return T


def _check_pose(T: np.ndarray, name: str) -> np.ndarray:
    T = np.asarray(T, dtype=np.float64)
    if T.shape != (4, 4) or not np.all(np.isfinite(T)):
        raise ValueError(f"{name} must be a finite 4x4 matrix, got shape {T.shape}")
    R = T[:3, :3]
    if not np.allclose(R @ R.T, np.eye(3), atol=1e-5) or np.linalg.det(R) < 0:
        raise ValueError(f"{name} has no proper rotation (R R^T != I or det < 0)")
    return T


class GraspPlanner:
    """MPlib planning for one Panda whose base sits at ``base_pose`` (4x4, world)."""

    def __init__(self, assets: PandaAssets | None = None, config: PlannerConfig | None = None,
                 base_pose: np.ndarray | None = None):
        import mplib

        self.config = config or PlannerConfig()
        self.assets = assets or PandaAssets.ensure()
        self.base_pose = _check_pose(RobotConfig().base_pose if base_pose is None else base_pose, "base_pose")
        self._base_inv = np.linalg.inv(self.base_pose)
        self.planner = mplib.Planner(
            str(self.assets.urdf), self.config.move_group, srdf=str(self.assets.srdf),
            joint_vel_limits=np.asarray(self.config.joint_vel_limits),
            joint_acc_limits=np.asarray(self.config.joint_acc_limits),
        )
        self.model = self.planner.pinocchio_model
        self._move_link = self.planner.link_name_2_idx[self.config.move_group]
        self._arm_idx = np.asarray(self.planner.move_group_joint_indices)
        self._n_joints = len(self.planner.joint_limits)
        self._clouds: dict[str, tuple[np.ndarray, float]] = {}
        self._attached: list[str] = []
        self._boxes: set[str] = set()

    # ------------------------------------------------------------------ frames

    def to_base(self, T_world: np.ndarray) -> np.ndarray:
        return self._base_inv @ T_world

    def fk(self, qpos: np.ndarray, link: str | None = None) -> np.ndarray:
        """4x4 world pose of ``link`` (default: the move group, the TCP) at ``qpos`` (9,)."""
        q = self._full_qpos(qpos)
        name = link or self.config.move_group
        if name not in self.planner.link_name_2_idx:
            raise ValueError(f"no link {name!r} in {self.assets.urdf}")
        self.model.compute_forward_kinematics(q)
        return self.base_pose @ pose_from_mplib(self.model.get_link_pose(self.planner.link_name_2_idx[name]))

    def arm_joint_limits(self) -> np.ndarray:
        """(7, 2) lower and upper limits (rad) of the arm joints."""
        return np.asarray(self.planner.joint_limits, dtype=np.float64)[self._arm_idx]

    def _full_qpos(self, qpos: np.ndarray) -> np.ndarray:
        q = np.asarray(qpos, dtype=np.float64).reshape(-1)
        if q.shape != (self._n_joints,) or not np.all(np.isfinite(q)):
            raise ValueError(f"qpos must be {self._n_joints} finite values (7 arm + 2 fingers), got {qpos!r}")
        return q

    # ------------------------------------------------------------------ environment

    def set_point_cloud(self, points_world: np.ndarray, name: str = "scene", resolution: float | None = None) -> None:
        """Add or replace obstacle cloud ``name`` ((N, 3) world points, m)."""
        p = np.asarray(points_world, dtype=np.float64)
        if p.ndim != 2 or p.shape[1] != 3 or not np.all(np.isfinite(p)):
            raise ValueError(f"point cloud {name!r} must be finite (N, 3), got shape {p.shape}")
        res = float(resolution or self.config.cloud_resolution)
        p_base = p @ self._base_inv[:3, :3].T + self._base_inv[:3, 3]
        self._clouds[name] = (p_base, res)
        self.planner.update_point_cloud(p_base, resolution=res, name=name)

    def remove_point_cloud(self, name: str = "scene") -> None:
        if self._clouds.pop(name, None) is not None:
            self.planner.remove_point_cloud(name)

    @property
    def cloud_names(self) -> tuple[str, ...]:
        return tuple(self._clouds)

    def set_box_obstacle(self, name: str, size: Sequence[float], T_world_box: np.ndarray,
                         allowed_links: Sequence[str] = ()) -> None:
        """Add or replace a box obstacle of ``size`` (3,) m centred at ``T_world_box`` (4x4).

        ``allowed_links`` may touch it (e.g. the base standing on the table).
        """
        import mplib
        from mplib.collision_detection import fcl

        size = np.asarray(size, dtype=np.float64)
        if size.shape != (3,) or np.any(size <= 0):
            raise ValueError(f"box obstacle {name!r}: size must be 3 positive values, got {size!r}")
        world = self.planner.planning_world
        if world.has_object(name):
            world.remove_object(name)
        pose = pose_to_mplib(self.to_base(_check_pose(T_world_box, "T_world_box")))
        world.add_object(fcl.FCLObject(name, pose, [fcl.CollisionObject(fcl.Box(size))], [mplib.Pose()]))
        acm = world.get_allowed_collision_matrix()
        for link in allowed_links:
            if link not in self.planner.link_name_2_idx:
                raise ValueError(f"allowed link {link!r} is not a link of {self.assets.urdf}")
            acm.set_entry(link, name, True)
        self._boxes.add(name)

    def set_table(self, top_z: float = 0.0, size: Sequence[float] = (1.2, 1.0), thickness: float = 0.05,
                  centre_xy: Sequence[float] = (0.0, 0.0), name: str = "table") -> None:
        """The table as a box obstacle whose top face is ``z = top_z`` (world, m).

        The robot base stands on the table's plane, so ``panda_link0`` may touch it.
        """
        T = np.eye(4)
        T[:3, 3] = (centre_xy[0], centre_xy[1], top_z - thickness / 2.0)
        self.set_box_obstacle(name, (size[0], size[1], thickness), T, allowed_links=("panda_link0",))

    def remove_obstacle(self, name: str) -> None:
        """Remove a box obstacle (no-op when absent)."""
        if name in self._boxes:
            self.planner.planning_world.remove_object(name)
            self._boxes.discard(name)

    @contextlib.contextmanager
    def without_clouds(self, names: Sequence[str]) -> Iterator[None]:
        """Temporarily remove the named clouds (e.g. the target's own points for the approach)."""
        saved = {n: self._clouds[n] for n in names if n in self._clouds}
        for n in saved:
            self.planner.remove_point_cloud(n)
        try:
            yield
        finally:
            for n, (p, res) in saved.items():
                self.planner.update_point_cloud(p, resolution=res, name=n)

    def attach_box(self, size: Sequence[float], T_tcp_object: np.ndarray, qpos: np.ndarray) -> None:
        """Attach a box of ``size`` (3,) m at ``T_tcp_object`` (4x4, TCP frame) to the TCP link.

        ``qpos`` (9,) is the grasp configuration: links touching the box there (the
        fingers) are allowed to touch it afterwards.
        """
        size = np.asarray(size, dtype=np.float64)
        if size.shape != (3,) or np.any(size <= 0):
            raise ValueError(f"box size must be 3 positive values, got {size!r}")
        self.detach()
        self.planner.robot.set_qpos(self._full_qpos(qpos), True)
        with self._recording_attachment():
            self.planner.update_attached_box(size, pose_to_mplib(_check_pose(T_tcp_object, "T_tcp_object")))

    def attach_mesh(self, mesh_path: str, T_tcp_object: np.ndarray, qpos: np.ndarray) -> None:
        """Attach a mesh file (object frame at ``T_tcp_object`` in the TCP frame) to the TCP link."""
        self.detach()
        self.planner.robot.set_qpos(self._full_qpos(qpos), True)
        with self._recording_attachment():
            self.planner.update_attached_mesh(str(mesh_path),
                                              pose_to_mplib(_check_pose(T_tcp_object, "T_tcp_object")))

    @contextlib.contextmanager
    def _recording_attachment(self) -> Iterator[None]:
        # MPlib names attached geometry itself ("panda_12_box"): note what appeared
        before = set(self.planner.planning_world.get_object_names())
        yield
        self._attached = sorted(set(self.planner.planning_world.get_object_names()) - before)

    def detach(self) -> None:
        """Drop the attached object, if any."""
        for name in self._attached:
            self.planner.detach_object(name, also_remove=True)
        self._attached = []

    def in_collision(self, qpos: np.ndarray) -> bool:
        """True when ``qpos`` (9,) collides with itself, the clouds or an attached object."""
        return len(self.planner.check_for_collision(self.planner.planning_world.check_collision,
                                                    self._full_qpos(qpos))) > 0

    # ------------------------------------------------------------------ planning

    def _seed(self) -> None:
        import mplib.pymp

        mplib.pymp.set_global_seed(self.config.seed)

    def ik(self, T_world_tcp: np.ndarray, qpos: np.ndarray) -> tuple[str, np.ndarray | None]:
        """Collision-free IK of a world TCP pose: (status, (9,) solution closest to ``qpos`` or None)."""
        self._seed()
        q = self._full_qpos(qpos)
        goal = pose_to_mplib(self.to_base(_check_pose(T_world_tcp, "T_world_tcp")))
        mask = np.ones(self._n_joints, dtype=bool)
        mask[self._arm_idx] = False  # the fingers keep their current values
        message, sols = self.planner.IK(goal, q, mask, n_init_qpos=self.config.ik_restarts,
                                        threshold=self.config.ik_tolerance, return_closest=True)
        return status_from_mplib(message), (None if sols is None else np.asarray(sols, dtype=np.float64))

    def plan_to_qpos(self, goal_qpos: np.ndarray, qpos: np.ndarray) -> Trajectory:
        """Collision-free joint-space motion from ``qpos`` to ``goal_qpos`` (both (9,)).

        MPlib's RRTConnect checks its edges only every 1% of the joint-space extent
        (~0.14 rad, several centimetres at the hand), and OMPL's shortcutting then cuts
        through thin obstacles such as the shell of points of an observed object: on a
        2 cm wall 9 of 10 simplified paths collided. So the unsimplified tree path is
        re-checked every ``check_step`` rad, shortcut with the same dense check,
        time-parameterised, and every trajectory sample is checked again; up to
        ``plan_attempts`` seeds are tried.
        """
        cfg = self.config
        q = self._full_qpos(qpos)
        goal = self._full_qpos(goal_qpos)
        start_hit = self._collisions(q)
        if start_hit:
            return Trajectory.failure(STATUS_PLANNING_FAILED, f"start state in collision: {start_hit}", cfg.time_step)
        message = "no attempt"
        for attempt in range(cfg.plan_attempts):
            import mplib.pymp

            mplib.pymp.set_global_seed(cfg.seed + attempt)
            self.planner.robot.set_qpos(q, True)
            status, raw = self.planner.planner.plan(
                q[self._arm_idx], [goal[self._arm_idx]], time=cfg.planning_time, range=cfg.rrt_range,
                fixed_joints=set(), simplify=False)
            if status != "Exact solution":
                message = f"RRTConnect failed: {status}"
                continue
            raw = np.asarray(raw, dtype=np.float64)
            if not self._path_free(raw, q):
                message = "RRTConnect path collides when checked densely"
                continue
            traj = self._time_parameterise(densify(self._shortcut(raw, q), cfg.waypoint_step), q)
            if traj.ok:
                return traj
            message = traj.message
        return Trajectory.failure(STATUS_PLANNING_FAILED, message, cfg.time_step)

    def plan_to_pose(self, T_world_tcp: np.ndarray, qpos: np.ndarray) -> Trajectory:
        """Collision-free motion to a world TCP pose: IK, then RRTConnect (``plan_pose``)."""
        status, goal = self.ik(T_world_tcp, qpos)
        if goal is None:
            return Trajectory.failure(status, "IK found no collision-free solution", self.config.time_step)
        return self.plan_to_qpos(goal, qpos)

    def plan_straight(self, T_world_tcp: np.ndarray, qpos: np.ndarray) -> Trajectory:
        """Straight-line TCP motion to a world pose (position linear, orientation slerp).

        Waypoints every ``straight_step`` m (and at most ``straight_step`` rad of rotation)
        are solved by Pinocchio's CLIK, each warm-started from the previous one, and
        collision-checked; a joint jump above ``max_joint_step`` between waypoints (a
        singularity or a branch flip) fails the plan. Unlike ``mplib``'s ``plan_screw``,
        which integrates the twist with first-order Jacobian steps and ends ~1.4 mm off
        over 0.2 m, this ends on the goal within the IK tolerance.
        """
        from scipy.spatial.transform import Rotation, Slerp

        cfg = self.config
        q = self._full_qpos(qpos)
        T_goal = self.to_base(_check_pose(T_world_tcp, "T_world_tcp"))
        T_start = self.to_base(self.fk(q))
        dist = float(np.linalg.norm(T_goal[:3, 3] - T_start[:3, 3]))
        rot = Rotation.from_matrix(np.stack([T_start[:3, :3], T_goal[:3, :3]]))
        angle = float((rot[0].inv() * rot[1]).magnitude())
        n = max(int(np.ceil(max(dist, angle) / cfg.straight_step)), 1)
        s = np.linspace(0.0, 1.0, n + 1)
        rots = Slerp([0.0, 1.0], rot)(s).as_matrix()
        mask = np.ones(self._n_joints, dtype=bool)
        mask[self._arm_idx] = False
        lo, hi = self.planner.joint_limits[:, 0], self.planner.joint_limits[:, 1]
        path = [q[self._arm_idx].copy()]
        current = q.copy()
        for k in range(1, n + 1):
            T = np.eye(4)
            T[:3, :3] = rots[k]
            T[:3, 3] = (1 - s[k]) * T_start[:3, 3] + s[k] * T_goal[:3, 3]
            sol, ok, _ = self.model.compute_IK_CLIK(self._move_link, pose_to_mplib(T), current, mask,
                                                    eps=cfg.straight_ik_eps, max_iter=cfg.straight_ik_iters)
            sol = np.asarray(sol, dtype=np.float64)
            if not ok:
                return Trajectory.failure(STATUS_PLANNING_FAILED, f"straight line: IK failed at waypoint {k}/{n}",
                                          cfg.time_step, unreachable=True)
            if np.any(sol < lo - 1e-6) or np.any(sol > hi + 1e-6):
                return Trajectory.failure(STATUS_PLANNING_FAILED, f"straight line: joint limit at waypoint {k}/{n}",
                                          cfg.time_step, unreachable=True)
            if np.abs(sol - current).max() > cfg.max_joint_step:
                return Trajectory.failure(STATUS_PLANNING_FAILED,
                                          f"straight line: joint jump at waypoint {k}/{n} (singularity)", cfg.time_step)
            self.planner.robot.set_qpos(sol, True)
            if self.planner.planning_world.is_state_colliding():
                return Trajectory.failure(STATUS_PLANNING_FAILED, f"straight line: collision at waypoint {k}/{n}",
                                          cfg.time_step)
            path.append(sol[self._arm_idx].copy())
            current = sol
        return self._time_parameterise(np.asarray(path), q)

    def plan_screw(self, T_world_tcp: np.ndarray, qpos: np.ndarray) -> Trajectory:
        """MPlib's own straight-line planner (``Planner.plan_screw``), for comparison."""
        self._seed()
        q = self._full_qpos(qpos)
        goal = pose_to_mplib(self.to_base(_check_pose(T_world_tcp, "T_world_tcp")))
        result = self.planner.plan_screw(goal, q.copy(), qpos_step=self.config.screw_qpos_step,
                                         time_step=self.config.time_step, wrt_world=False)
        return self._trajectory(result, q, None)

    def _time_parameterise(self, path: np.ndarray, q_start: np.ndarray) -> Trajectory:
        """TOPP-RA through joint waypoints (K, 7), resampled every ``time_step``."""
        dt = self.config.time_step
        if len(path) < 2 or np.abs(path[-1] - path[0]).max() < 1e-9:
            return Trajectory(np.stack([path[0], path[-1]]), np.zeros((2, 7)), dt, STATUS_SUCCESS, "Success")
        # TOPP-RA's spline needs distinct waypoints
        keep = np.concatenate([[True], np.abs(np.diff(path, axis=0)).max(axis=1) > 1e-9])
        path = path[keep]
        if len(path) == 2:
            path = np.stack([path[0], (path[0] + path[1]) / 2, path[1]])
        try:
            times, pos, vel, _, _ = self.planner.TOPP(path, dt)
        except RuntimeError as e:
            return Trajectory.failure(STATUS_PLANNING_FAILED, f"time parameterisation: {e}", dt)
        traj = self._trajectory({"status": "Success", "time": times, "position": pos, "velocity": vel},
                                q_start, None, goal_arm=path[-1])
        if not self._path_free(traj.positions, q_start):
            # the interpolating spline left the collision-free polyline
            return Trajectory.failure(STATUS_PLANNING_FAILED, "time-parameterised trajectory collides", dt)
        return traj

    # ------------------------------------------------------------------ dense collision checks

    def _collisions(self, q_full: np.ndarray) -> str:
        """'' when ``q_full`` is free, else the colliding pairs as text."""
        self.planner.robot.set_qpos(q_full, True)
        hits = self.planner.planning_world.check_collision()
        return ", ".join(f"{h.link_name1} ({h.object_name1}) - {h.link_name2} ({h.object_name2})" for h in hits)

    def _state_free(self, arm_q: np.ndarray, q_full: np.ndarray) -> bool:
        q = q_full.copy()
        q[self._arm_idx] = arm_q
        self.planner.robot.set_qpos(q, True)
        return not self.planner.planning_world.is_state_colliding()

    def _segment_free(self, a: np.ndarray, b: np.ndarray, q_full: np.ndarray) -> bool:
        """Is the joint-space segment a -> b (arm, (7,)) free, checked every ``check_step`` rad?"""
        n = int(np.ceil(np.abs(b - a).max() / self.config.check_step))
        return all(self._state_free(a + t * (b - a), q_full) for t in np.arange(1, n + 1) / max(n, 1))

    def _path_free(self, path: np.ndarray, q_full: np.ndarray) -> bool:
        return all(self._segment_free(path[k], path[k + 1], q_full) for k in range(len(path) - 1))

    def _shortcut(self, path: np.ndarray, q_full: np.ndarray) -> np.ndarray:
        """Greedy shortcutting of a free path (K, 7): from each kept waypoint jump to the
        farthest later waypoint reachable in a densely free straight segment."""
        out = [path[0]]
        i = 0
        while i < len(path) - 1:
            j = len(path) - 1
            while j > i + 1 and not self._segment_free(path[i], path[j], q_full):
                j = i + 1 + (j - i - 1) // 2  # halve the jump; i + 1 is free (path edge)
            out.append(path[j])
            i = j
        return np.asarray(out)

    # ------------------------------------------------------------------ grasp phases

    def pregrasp_pose(self, T_world_grasp: np.ndarray) -> np.ndarray:
        """The grasp pose backed off ``pregrasp_distance`` along its approach axis (-z)."""
        T = _check_pose(T_world_grasp, "T_world_grasp").copy()
        T[:3, 3] -= self.config.pregrasp_distance * T[:3, 2]
        return T

    def plan_pregrasp(self, T_world_grasp: np.ndarray, qpos: np.ndarray) -> Trajectory:
        """Collision-free motion to the pre-grasp pose of a grasp."""
        return self.plan_to_pose(self.pregrasp_pose(T_world_grasp), qpos)

    def plan_approach(self, T_world_grasp: np.ndarray, qpos: np.ndarray,
                      ignore_clouds: Sequence[str] = ()) -> Trajectory:
        """Straight line from the pre-grasp (``qpos``) to the grasp pose.

        ``ignore_clouds`` names clouds left out of the check, typically the target's own
        points, which the open fingers come within millimetres of.
        """
        with self.without_clouds(ignore_clouds):
            return self.plan_straight(T_world_grasp, qpos)

    def plan_lift(self, qpos: np.ndarray, height: float | None = None,
                  ignore_clouds: Sequence[str] = ()) -> Trajectory:
        """Straight up by ``height`` (default ``lift_height``) m in the world, keeping the orientation.

        Attach the grasped object first (:meth:`attach_box` / :meth:`attach_mesh`) so that
        it is checked against the scene too.
        """
        h = self.config.lift_height if height is None else float(height)
        T = self.fk(qpos)
        T[2, 3] += h
        with self.without_clouds(ignore_clouds):
            return self.plan_straight(T, qpos)

    # ------------------------------------------------------------------ helpers

    def _trajectory(self, result: dict[str, Any], q_start: np.ndarray, q_goal: np.ndarray | None,
                    goal_arm: np.ndarray | None = None) -> Trajectory:
        dt = self.config.time_step
        message = str(result.get("status", ""))
        status = status_from_mplib(message)
        if status != STATUS_SUCCESS:
            return Trajectory.failure(status, message, dt)
        times = np.asarray(result["time"], dtype=np.float64).reshape(-1)
        pos = np.asarray(result["position"], dtype=np.float64).reshape(len(times), -1)
        vel = np.asarray(result["velocity"], dtype=np.float64).reshape(len(times), -1)
        if len(times) < 2:
            # TOPP-RA returns fewer than two samples for motions shorter than one time step
            start = q_start[self._arm_idx]
            if goal_arm is None and q_goal is not None:
                goal_arm = q_goal[self._arm_idx]
            end = goal_arm if goal_arm is not None else (pos[-1] if len(pos) else start)
            return Trajectory(np.stack([start, end]), np.zeros((2, 7)), dt, status, message)
        return Trajectory(*resample_uniform(times, pos, vel, dt), dt, status, message)


def resample_uniform(times: np.ndarray, positions: np.ndarray, velocities: np.ndarray,
                     time_step: float) -> tuple[np.ndarray, np.ndarray]:
    """Resample (T,) times, (T, D) positions and velocities every ``time_step`` seconds.

    Cubic Hermite interpolation through MPlib's samples (which are ``linspace``-spaced,
    slightly off the step). The trajectory is slowed down uniformly, by less than one
    step in total, so that its duration is a whole number of steps and the last sample
    is exactly the goal; slowing down keeps TOPP-RA's velocity and acceleration limits.
    """
    from scipy.interpolate import CubicHermiteSpline

    keep = np.concatenate([[True], np.diff(times) > 1e-9])
    times, positions, velocities = times[keep], positions[keep], velocities[keep]
    spline = CubicHermiteSpline(times, positions, velocities, axis=0)
    duration = times[-1] - times[0]
    n = max(int(np.ceil(duration / time_step - 1e-6)), 1)
    slow = n * time_step / duration  # >= 1
    t = times[0] + np.arange(n + 1) * (duration / n)
    t[-1] = times[-1]
    return spline(t), spline(t, 1) / slow


def densify(path: np.ndarray, step: float) -> np.ndarray:
    """Insert evenly spaced points so that no joint changes more than ``step`` between waypoints."""
    out = [path[0]]
    for a, b in zip(path[:-1], path[1:], strict=True):
        n = max(int(np.ceil(np.abs(b - a).max() / step)), 1)
        out.extend(a + (b - a) * (np.arange(1, n + 1) / n)[:, None])
    return np.asarray(out)
