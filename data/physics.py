"""PhysX settings shared by every stage.

Kept apart from :mod:`data.sim`, which imports SAPIEN, so that configuration modules
(:mod:`grasp.config`) hold them without loading the simulator; ``data.sim`` uses and
exports the same class.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class PhysicsConfig:
    """PhysX settings shared by every stage (SI units).

    ``object_friction`` / ``table_friction`` are (static, dynamic) Coulomb coefficients.
    """

    timestep: float = 1.0 / 240.0
    solver_position_iterations: int = 20
    solver_velocity_iterations: int = 2
    object_friction: tuple[float, float] = (0.6, 0.5)
    table_friction: tuple[float, float] = (0.6, 0.5)
    restitution: float = 0.0
    gravity: tuple[float, float, float] = (0.0, 0.0, -9.81)
    contact_offset: float = 0.002
    rest_offset: float = 0.0

    def __post_init__(self) -> None:
        if not 0 < self.timestep <= 0.05:
            raise ValueError(f"PhysicsConfig.timestep must be in (0, 0.05] s, got {self.timestep}")
