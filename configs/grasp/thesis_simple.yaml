# The grasp pipeline as plainly as thesis 2.3.2 describes it, for comparison with
# default.yaml: one sampler round, candidates taken in cost order with none of this
# project's extra filters (mean normal alignment, other objects between the fingers, the
# gripper's sweep along the approach). Everything else as in default.yaml.
execution:
  sample_rounds: 1
  min_alignment: 0.0
  reject_foreign_between: false
  check_approach_sweep: false
