"""Recorded joint commands: PD tracking of planned trajectories at the physics rate, every
command sent recorded in a :class:`JointTrajectory`, and :func:`replay` sending them again,
step for step, to another world (the twin's plan executed in the original scene)."""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from data.atomic import write_text_atomic
from data.jsonio import read_json
from grasp.planner import Trajectory
from grasp.robot import FINGER_MAX

if TYPE_CHECKING:
    from grasp.world import GraspWorld


# ============================================================================ recorded commands


@dataclass
class JointTrajectory:
    """The complete command sequence sent to the robot, one row per physics step.

    ``timestep`` (s) of the physics steps; ``arm_targets`` (N, 7) rad and
    ``arm_velocities`` (N, 7) rad/s: the PD targets of the seven arm joints;
    ``finger_targets`` (N,) m: the target of each finger joint; ``phases``: (name, first
    row) in order. Row k is applied before physics step k of the attempt.
    """

    timestep: float
    arm_targets: np.ndarray
    arm_velocities: np.ndarray
    finger_targets: np.ndarray
    phases: list[tuple[str, int]] = field(default_factory=list)

    def __post_init__(self) -> None:
        self.arm_targets = np.asarray(self.arm_targets, dtype=np.float64).reshape(-1, 7)
        self.arm_velocities = np.asarray(self.arm_velocities, dtype=np.float64).reshape(-1, 7)
        self.finger_targets = np.asarray(self.finger_targets, dtype=np.float64).reshape(-1)
        n = len(self.arm_targets)
        if len(self.arm_velocities) != n or len(self.finger_targets) != n:
            raise ValueError(f"JointTrajectory: arm_targets ({n}), arm_velocities ({len(self.arm_velocities)}) "
                             f"and finger_targets ({len(self.finger_targets)}) must have the same length")
        if not (np.all(np.isfinite(self.arm_targets)) and np.all(np.isfinite(self.arm_velocities))
                and np.all(np.isfinite(self.finger_targets))):
            raise ValueError("JointTrajectory: commands contain NaN or inf")
        if not self.timestep > 0:
            raise ValueError(f"JointTrajectory.timestep must be positive, got {self.timestep}")
        self.phases = [(str(name), int(start)) for name, start in self.phases]

    def __len__(self) -> int:
        return len(self.finger_targets)

    @property
    def duration(self) -> float:
        return len(self) * self.timestep

    def phase_slice(self, name: str) -> slice:
        """Rows of phase ``name``; ``KeyError`` if absent."""
        for k, (n, start) in enumerate(self.phases):
            if n == name:
                stop = self.phases[k + 1][1] if k + 1 < len(self.phases) else len(self)
                return slice(start, stop)
        raise KeyError(f"no phase {name!r}; phases: {[n for n, _ in self.phases]}")

    def to_dict(self) -> dict[str, Any]:
        # Python floats print as their shortest round-trip repr: JSON keeps them exactly.
        return {"timestep": self.timestep, "arm_targets": self.arm_targets.tolist(),
                "arm_velocities": self.arm_velocities.tolist(), "finger_targets": self.finger_targets.tolist(),
                "phases": [list(p) for p in self.phases]}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> JointTrajectory:
        missing = {"timestep", "arm_targets", "arm_velocities", "finger_targets"} - set(d)
        if missing:
            raise ValueError(f"JointTrajectory: missing fields {sorted(missing)}")
        return cls(float(d["timestep"]), np.asarray(d["arm_targets"], dtype=np.float64),
                   np.asarray(d["arm_velocities"], dtype=np.float64),
                   np.asarray(d["finger_targets"], dtype=np.float64),
                   [tuple(p) for p in d.get("phases", [])])

    def save(self, path: str | os.PathLike[str]) -> Path:
        """Write JSON atomically."""
        return write_text_atomic(path, json.dumps(self.to_dict()))

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> JointTrajectory:
        raw = read_json(path, "joint trajectory")
        try:
            return cls.from_dict(raw)
        except (KeyError, ValueError, TypeError) as e:
            raise ValueError(f"{path}: not a joint trajectory ({e})") from None


class Executor:
    """Sends commands to ``world``'s robot one physics step at a time and records them."""

    def __init__(self, world: GraspWorld):
        self.world = world
        q = world.robot.get_qpos()
        self._arm = q[:7].copy()
        self._finger = float(q[7])
        self._rows_q: list[np.ndarray] = []
        self._rows_v: list[np.ndarray] = []
        self._rows_f: list[float] = []
        self._phases: list[tuple[str, int]] = []

    @property
    def steps(self) -> int:
        return len(self._rows_f)

    def phase(self, name: str) -> None:
        """Start a named phase at the next command."""
        self._phases.append((name, self.steps))

    def command(self, arm: np.ndarray, arm_vel: np.ndarray, finger: float) -> None:
        """Apply one set of targets, step the physics once, record them."""
        apply_command(self.world, arm, arm_vel, finger)
        self._arm = np.asarray(arm, dtype=np.float64).copy()
        self._finger = float(finger)
        self._rows_q.append(self._arm)
        self._rows_v.append(np.asarray(arm_vel, dtype=np.float64).copy())
        self._rows_f.append(self._finger)

    def follow(self, traj: Trajectory, finger: float | None = None) -> None:
        """Track a planned arm trajectory (interpolated to the physics rate), fingers fixed."""
        f = self._finger if finger is None else float(finger)
        for q, v in zip(*interpolate_to_steps(traj, self.world.timestep), strict=True):
            self.command(q, v, f)

    def hold(self, seconds: float, finger: float | None = None) -> None:
        """Keep the last arm target (zero velocity) for ``seconds``; optionally move the fingers."""
        f = self._finger if finger is None else float(finger)
        zero = np.zeros(7)
        for _ in range(int(round(seconds / self.world.timestep))):
            self.command(self._arm, zero, f)

    def close_gripper(self, speed: float, duration: float, squeeze_target: float) -> None:
        """Ramp the finger target from its current value towards ``max(squeeze_target, 0)``
        at ``speed`` (m/s), then hold ``squeeze_target``; ``duration`` seconds in all, arm held."""
        dt = self.world.timestep
        n_total = int(round(duration / dt))
        floor = max(squeeze_target, 0.0)
        ramp = self._finger - speed * dt * np.arange(1, n_total + 1)
        ramp = np.where(ramp <= floor, squeeze_target, ramp)
        zero = np.zeros(7)
        for f in ramp:
            self.command(self._arm, zero, float(f))

    def trajectory(self) -> JointTrajectory:
        """Everything commanded so far."""
        n = self.steps
        return JointTrajectory(self.world.timestep, np.asarray(self._rows_q).reshape(n, 7),
                               np.asarray(self._rows_v).reshape(n, 7), np.asarray(self._rows_f), list(self._phases))


def interpolate_to_steps(traj: Trajectory, timestep: float) -> tuple[np.ndarray, np.ndarray]:
    """Targets for each physics step while tracking ``traj``: ((S, 7) positions, (S, 7) velocities).

    Step k (k = 0..S-1) gets the trajectory at time ``(k + 1) * timestep``, the end of that
    step, linearly interpolated between samples and clamped at the goal; S = ceil(duration /
    timestep). When the time steps agree these are exactly the samples after the first.
    """
    if not traj.ok or len(traj.positions) < 2:
        raise ValueError(f"cannot execute a trajectory with status {traj.status!r} ({traj.message})")
    n = max(int(np.ceil(traj.duration / timestep - 1e-9)), 1)
    t = np.minimum(np.arange(1, n + 1) * timestep, traj.duration) / traj.time_step
    if abs(traj.time_step - timestep) < 1e-12:
        idx = np.minimum(np.arange(1, n + 1), len(traj.positions) - 1)
        return traj.positions[idx], traj.velocities[idx]
    i0 = np.minimum(np.floor(t).astype(int), len(traj.positions) - 2)
    w = (t - i0)[:, None]
    q = traj.positions[i0] * (1 - w) + traj.positions[i0 + 1] * w
    v = traj.velocities[i0] * (1 - w) + traj.velocities[i0 + 1] * w
    return q, v


def apply_command(world: GraspWorld, arm: np.ndarray, arm_vel: np.ndarray, finger: float) -> None:
    """Set the arm's PD targets (rad, rad/s) and both finger targets (m), then step once.

    The finger target is set on the joint drives directly: unlike
    :meth:`PandaRobot.set_finger_target` it may lie below the closed position, so that a
    closing drive pushes with its force limit (the joint limit holds the finger).
    """
    robot = world.robot
    robot.set_arm_target(arm, arm_vel)
    f = float(min(finger, FINGER_MAX))
    for j in robot.finger_joints:
        j.set_drive_target(f)
    world.step(1)


def replay(world: GraspWorld, commands: JointTrajectory, start: int = 0, stop: int | None = None) -> None:
    """Send rows ``start:stop`` of ``commands`` to ``world`` step by step, exactly as they were first sent."""
    if abs(commands.timestep - world.timestep) > 1e-12:
        raise ValueError(f"joint trajectory recorded at {commands.timestep} s per step cannot be replayed in a "
                         f"world stepping {world.timestep} s")
    rows = slice(start, len(commands) if stop is None else stop)
    for q, v, f in zip(commands.arm_targets[rows], commands.arm_velocities[rows], commands.finger_targets[rows],
                       strict=True):
        apply_command(world, q, v, float(f))
