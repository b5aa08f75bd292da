"""Pictures of grasp attempts: a recorded joint trajectory replayed in a rendered world.

:func:`outcome_picture` loads the scene with the renderer, replays the attempt's commands
(:class:`~grasp.joint_commands.JointTrajectory`, exactly as the benchmark sent them) and takes the
robot's shoulder camera picture (thesis Figure 2.1) before the attempt, at the moment the
gripper closes, and at the end of the hold. Physics is the same with and without the
renderer, so the pictures show the run that the benchmark judged.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from data.scene_spec import SceneSpec
from grasp.config import WorldConfig
from grasp.joint_commands import JointTrajectory, replay
from grasp.world import GraspWorld

PHASES = ("start", "close", "end")


def outcome_frames(spec: SceneSpec, db, commands: JointTrajectory, world_config: WorldConfig | None = None,
                   camera: str = "shoulder") -> dict[str, np.ndarray]:
    """``{"start" | "close" | "end": (H, W, 3) uint8 RGB}`` of ``commands`` replayed in ``spec``."""
    world = GraspWorld(spec, db, world_config, render=True)
    cam = world.robot.cameras.get(camera)
    if cam is None:
        raise ValueError(f"no camera {camera!r} on the robot (have {sorted(world.robot.cameras)})")
    names = [n for n, _ in commands.phases]
    close = commands.phase_slice("close").start if "close" in names else len(commands)
    shots = {"start": cam.capture().rgb}
    replay(world, commands, 0, close)
    shots["close"] = cam.capture().rgb
    replay(world, commands, close, None)
    shots["end"] = cam.capture().rgb
    return shots


def outcome_picture(spec: SceneSpec, db, commands: JointTrajectory, dest: str | os.PathLike[str],
                    caption: str = "", world_config: WorldConfig | None = None, scale: float = 0.5) -> Path:
    """Write the three :func:`outcome_frames` side by side (PNG, each resized by ``scale``) with
    ``caption`` on top; returns ``dest``."""
    import cv2

    from data.atomic import write_bytes_atomic

    shots = outcome_frames(spec, db, commands, world_config)
    strip = np.concatenate([shots[p] for p in PHASES], axis=1)
    if scale != 1.0:
        strip = cv2.resize(strip, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA)
    if caption:
        bar = np.full((28, strip.shape[1], 3), 255, np.uint8)
        cv2.putText(bar, caption, (8, 20), cv2.FONT_HERSHEY_SIMPLEX, 0.6, (0, 0, 0), 1, cv2.LINE_AA)
        strip = np.concatenate([bar, strip], axis=0)
    ok, png = cv2.imencode(".png", strip[..., ::-1])
    if not ok:
        raise RuntimeError(f"could not encode the picture for {dest}")
    return write_bytes_atomic(Path(dest), png.tobytes())
