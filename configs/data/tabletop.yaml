# The full thesis dataset (Figure 3.9): 530 procedural models, 80 train scenes x 1201 views,
# 30 test scenes x 121 interleaved views, 50 grasp scenes over all models, 640x480 RGB-D
# with SimKinect noise. About 100k frames: shard it (scripts/slurm/generate.sbatch).
seed: 0
objects:
  counts_scale: 1.0
sampler:
  min_objects: 5
  max_objects: 10
  region: [0.45, 0.45]
sets:
  train: {count: 80, models: train, views: all}
  test: {count: 30, models: test, views: 121}
  grasp: {count: 50, models: all, views: none}
viewpoints:
  n_rings: 20
  n_azimuths: 60
render:
  width: 640
  height: 480
  fovy_deg: 45.0
noise:
  enabled: true
  baseline_m: 0.075
