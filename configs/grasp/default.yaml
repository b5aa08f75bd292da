# Grasp stage (thesis 2.2.3, 2.3, 3.2.2, appendix A) -> grasp.benchmark.GraspConfig.
# Every key is optional (the dataclass defaults are these values); unknown keys are errors.
# Units: metres, seconds, radians unless a key says deg.

world:
  physics:                        # data.sim.PhysicsConfig: shared with the data engine
    timestep: 0.004166666666666667  # 1/240 s
    solver_position_iterations: 20
    solver_velocity_iterations: 2
    object_friction: [0.6, 0.5]   # (static, dynamic)
    table_friction: [0.6, 0.5]
    restitution: 0.0
    gravity: [0.0, 0.0, -9.81]
    contact_offset: 0.002
    rest_offset: 0.0
  robot:                          # grasp.robot.RobotConfig (ManiSkill3 Panda conventions)
    base_xyz: [-0.5, 0.0, 0.0]       # 0.5 m behind the table centre
    base_yaw: 0.0
    # home pose of every attempt: hand 0.5 m above the table edge, out of the clutter
    rest_qpos: [0.0, -0.75, 0.0, -2.3, 0.0, 1.55, 0.785, 0.04, 0.04]
    arm_stiffness: 1000.0
    arm_damping: 100.0
    arm_force_limit: 100.0
    gripper_stiffness: 1000.0
    gripper_damping: 100.0
    gripper_force_limit: 40.0     # N per finger: the squeeze on a held object (100 N jitters it)
    joint_friction: 0.0           # PhysX joint friction must stay 0 (creep otherwise)
    finger_friction: 2.0
    finger_restitution: 0.0
    finger_patch_radius: 0.1
    finger_min_patch_radius: 0.1
    link_friction: 0.3
    tcp_offset: 0.1034
    shoulder_camera: {width: 640, height: 480, fovy: 0.7877372214727228, near: 0.05, far: 10.0}
    shoulder_eye: [0.1, 0.45, 0.7]          # base frame
    shoulder_target: [0.5, 0.0, 0.0]        # base frame: the table centre
    gripper_camera: {width: 640, height: 480, fovy: 0.7877372214727228, near: 0.01, far: 10.0}
    gripper_camera_pose:                    # T_hand_from_cv
      - [0.0, -1.0, 0.0, 0.055]
      - [1.0, 0.0, 0.0, 0.0]
      - [0.0, 0.0, 1.0, 0.02]
      - [0.0, 0.0, 0.0, 1.0]
  settle_s: 0.25                  # objects settle before the attempt starts
  ambient_light: [0.5, 0.5, 0.5]  # rendered worlds (antipodal baseline) only
  sun_direction: [0.3, 0.2, -1.0]
  sun_color: [1.0, 1.0, 1.0]

planner:                          # grasp.planner.PlannerConfig (MPlib 0.2.1)
  move_group: panda_tcp
  time_step: 0.004166666666666667 # = the physics step: trajectories are tracked sample by sample
  planning_time: 1.0
  rrt_range: 0.1
  ik_restarts: 20
  ik_tolerance: 0.001
  screw_qpos_step: 0.02
  straight_step: 0.005
  straight_ik_eps: 1.0e-06
  straight_ik_iters: 200
  max_joint_step: 0.2
  check_step: 0.01
  waypoint_step: 0.05
  plan_attempts: 3
  cloud_resolution: 0.005         # octree voxels of the obstacle clouds (thesis: 5 mm)
  joint_vel_limits: [1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0]
  joint_acc_limits: [1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0]
  pregrasp_distance: 0.2          # thesis 2.3.2
  lift_height: 0.2
  seed: 1

antipodal:                        # grasp.antipodal.AntipodalConfig
  voxel_size: 0.005
  normal_radius: 0.015
  normal_max_nn: 30
  num_seeds: 64
  num_rolls: 8
  cost: contact_patch             # or between_fingers (thesis Eq. 2.1)
  contact_depth: 0.006
  min_points_between: 5
  min_contact_points: 2
  max_width: 0.08
  collision_margin: 0.002
  table_clearance: 0.005
  table_point_tolerance: 0.004
  seed: 0

success:                          # grasp.success.SuccessConfig (thesis 2.2.3)
  min_rise_m: 0.1
  max_linear_speed: 0.1
  max_angular_speed: 0.2
  tilt_limit_deg: 18.0
  velocity_window_s: 0.05         # speeds from the pose change over the end of the hold
  approach_push_m: 0.02           # failure classification only
  approach_tilt_deg: 10.0

execution:                        # grasp.executor.ExecutionConfig
  max_candidates: 20
  sample_rounds: 8                # rerun the sampler (next seed) until min_valid_candidates
  min_valid_candidates: 20
  min_alignment: 0.5              # mean (n . y)^2 of the counted normals; 0 = off
  reject_foreign_between: true    # no other object's points between the fingers
  check_approach_sweep: true
  sweep_margin: 0.002
  check_lift_before: true
  lift_cloud_resolution: 0.002     # octree of the neighbours while lifting
  settle_before_close_s: 0.2
  close_speed: 0.1                # m/s per finger
  close_s: 0.8
  close_target: -0.05             # below closed: the finger drives squeeze at their force limit
  hold_s: 1.0

twin:                             # grasp.transfer.TwinCloudConfig (thesis 3.2.2)
  surface_points: 8192
  table_spacing: 0.005
  table_margin: 0.1
  match_distance: 0.05

explore:                          # grasp.baselines.antipodal_explore.ExploreConfig (thesis 2.3.2)
  noisy_depth: false
  kinect_baseline_m: 0.075
  noise_seed: 0
  use_shoulder: true
  n_views: 3
  view_distance: 0.4
  view_elevation_deg: 55.0
  view_azimuth_spread_deg: 90.0
  view_rolls_deg: [0.0, 180.0, 90.0, -90.0]
  survey_eye: [0.0, 0.0, 0.75]
  max_depth: 2.0
  thin_voxel: 0.002               # one point per 2 mm cube of each capture before fusion

cgn:                              # grasp.config.CGNConfig: Contact-GraspNet, pretrained (thesis 2.5)
  thin_voxel: 0.001               # the shoulder view, one point per 1 mm cube (depth noise: explore.noisy_depth)
  local_region: true              # the cube around the target's segmented points, not the whole view
  region_scale: 2.0               # cube side: 2 x the target's largest extent ...
  region_min_m: 0.3               # ... clipped to [0.3, 0.6] m (NVlabs' local regions)
  region_max_m: 0.6
  outlier_l1_m: 0.4               # target points this far (L1) from their median are ignored for the cube
  num_points: 20000               # the region cut (or padded) to this many points at random
  input_frame: world              # world (z up, minus the mean: how the checkpoint was trained) or camera
  pyg_self_loops: true            # the training code's extra grouping edge (grasp.baselines.cgn.network)
  seed: 0
  max_width_m: 0.08               # widths clamped to the Panda's opening
  gripper_depth_m: 0.1034         # CGN's grasp frame to its contacts = the TCP offset
  min_confidence: 0.2
  try_flipped: true               # each grasp also with the fingers swapped
