"""Success test (thesis 2.2.3): thresholds on both sides, failure classification, pose
velocities, the outcome record, and a world with a fallen neighbour."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from data.conventions import UPRIGHT, rot_x, rot_z
from data.scene_spec import PlacedObject, SceneSpec
from grasp.config import SuccessConfig
from grasp.success import (
    COLLISION_ON_APPROACH,
    CRASHED,
    NEIGHBOUR_KNOCKED_OVER,
    SLIPPED,
    GraspMeasurement,
    GraspOutcome,
    judge,
    knocked_over,
    measure,
    measure_approach,
    pose_velocity,
)

CFG = SuccessConfig()


def held(**kw) -> GraspMeasurement:
    """A clean success: lifted 0.2 m, still, neighbours upright."""
    values = dict(target_rise_m=0.2, target_linear_speed=0.0, target_angular_speed=0.0,
                  neighbour_tilts_deg={2: 0.5, 3: 1.0})
    values.update(kw)
    return GraspMeasurement(**values)


def test_a_clean_lift_succeeds():
    assert judge(held(), CFG) == (True, None)


@pytest.mark.parametrize("rise, ok", [(0.09, False), (0.11, True), (0.1, False)])
def test_rise_threshold(rise, ok):
    assert judge(held(target_rise_m=rise), CFG) == ((True, None) if ok else (False, SLIPPED))


@pytest.mark.parametrize("speed, ok", [(0.09, True), (0.11, False)])
def test_linear_speed_threshold(speed, ok):
    assert judge(held(target_linear_speed=speed), CFG)[0] is ok


@pytest.mark.parametrize("speed, ok", [(0.19, True), (0.21, False)])
def test_angular_speed_threshold(speed, ok):
    success, reason = judge(held(target_angular_speed=speed), CFG)
    assert success is ok and reason == (None if ok else SLIPPED)


@pytest.mark.parametrize("tilt, ok", [(17.0, True), (19.0, False), (18.0, False)])
def test_neighbour_tilt_threshold(tilt, ok):
    success, reason = judge(held(neighbour_tilts_deg={2: tilt, 3: 0.0}), CFG)
    assert success is ok
    assert reason == (None if ok else NEIGHBOUR_KNOCKED_OVER)
    assert knocked_over({2: tilt, 3: 0.0}, CFG) == ([] if ok else [2])


def test_the_target_itself_may_tilt():
    # only *other* objects must stay upright: a mug held by its rim hangs tilted
    assert judge(held(neighbour_tilts_deg={}), CFG) == (True, None)


def test_failures_disturbed_before_closing_are_blamed_on_the_approach():
    pushed = held(target_rise_m=0.0, approach_target_push_m=0.03)
    assert judge(pushed, CFG) == (False, COLLISION_ON_APPROACH)
    toppled = held(target_rise_m=0.0, approach_target_tilt_deg=40.0)
    assert judge(toppled, CFG) == (False, COLLISION_ON_APPROACH)
    neighbour = held(neighbour_tilts_deg={2: 80.0}, approach_neighbour_tilts_deg={2: 80.0})
    assert judge(neighbour, CFG) == (False, COLLISION_ON_APPROACH)
    # knocked over only after closing (while lifting): not the approach's fault
    later = held(neighbour_tilts_deg={2: 80.0}, approach_neighbour_tilts_deg={2: 0.0})
    assert judge(later, CFG) == (False, NEIGHBOUR_KNOCKED_OVER)
    # a push that did not spoil a successful grasp does not matter (slight collisions allowed)
    assert judge(held(approach_neighbour_push_m=0.05), CFG) == (True, None)
    # a small push, then a slip: the slip is the reason
    assert judge(held(target_rise_m=0.01, approach_target_push_m=0.005), CFG) == (False, SLIPPED)


def test_measurement_and_config_validation():
    with pytest.raises(ValueError, match="target_rise_m"):
        held(target_rise_m=float("nan"))
    with pytest.raises(ValueError, match="tilt_limit_deg"):
        SuccessConfig(tilt_limit_deg=0.0)
    with pytest.raises(ValueError, match="velocity_window_s"):
        SuccessConfig(velocity_window_s=-1.0)


def test_pose_velocity_known_answers():
    T0 = np.eye(4)
    T1 = np.eye(4)
    T1[:3, :3] = Rotation.from_rotvec([0.3, -0.2, 0.1]).as_matrix()
    T1[:3, 3] = (0.003, 0.004, 0.0)
    lin, ang = pose_velocity(T0, T1, 0.05)
    assert lin == pytest.approx(0.005 / 0.05)
    assert ang == pytest.approx(math.sqrt(0.09 + 0.04 + 0.01) / 0.05)
    # the same relative motion from a rotated start gives the same speeds
    A = np.eye(4)
    A[:3, :3] = rot_z(1.0) @ rot_x(0.4)
    lin2, ang2 = pose_velocity(A, T1 @ A, 0.05)
    assert ang2 == pytest.approx(ang)
    with pytest.raises(ValueError, match="dt"):
        pose_velocity(T0, T1, 0.0)


def test_outcome_record_round_trip_and_reasons():
    o = GraspOutcome("s", 3, "mug", "oracle")
    o.judge(held(target_rise_m=0.05), CFG)
    assert not o.success and o.reason == SLIPPED and "rise 0.050" in o.message
    d = o.to_dict()
    assert GraspOutcome.from_dict(d) == o
    with pytest.raises(ValueError, match="reason"):
        GraspOutcome("s", 1, "can", "oracle", reason="bad_luck")
    with pytest.raises(ValueError, match="unknown fields"):
        GraspOutcome.from_dict({**d, "colour": "red"})
    assert o.fail(CRASHED, "boom").reason == CRASHED


def test_a_world_with_a_fallen_neighbour_fails(small_db):
    """measure() on a real world: a bottle lying on its side next to the target."""
    from grasp.world import GraspWorld

    can = small_db.get("can", "can-0001")
    bottle = small_db.get("bottle", "bottle-0003")
    T_can = np.eye(4)
    T_can[:3, :3] = UPRIGHT
    T_can[:3, 3] = (0.0, 0.0, can.extents[1] / 2)
    T_bottle = np.eye(4)
    T_bottle[:3, :3] = rot_z(0.3) @ rot_x(math.pi)  # canonical y along world -y: lying
    T_bottle[:3, 3] = (0.0, 0.2, bottle.extents[0] / 2)
    spec = SceneSpec("fallen", objects=[
        PlacedObject.from_pose("can", can.model_id, T_can, instance_id=1),
        PlacedObject.from_pose("bottle", bottle.model_id, T_bottle, instance_id=2)])
    world = GraspWorld(spec, small_db)
    approach = measure_approach(world, 1)
    assert approach.neighbour_tilts_deg[2] > 80.0 and approach.target_push_m < 1e-3
    before = world.object_pose(1)
    world.step(12)
    m = measure(world, 1, approach, before, 12 * world.timestep)
    assert m.target_rise_m == pytest.approx(0.0, abs=2e-3)
    assert m.target_linear_speed < 0.01 and m.neighbour_tilts_deg[2] > 80.0
    success, reason = judge(m, CFG)
    assert not success and reason == COLLISION_ON_APPROACH  # it was down before closing
