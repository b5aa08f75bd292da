# Small enough for CI and `make demo`: a tenth of the object database, a few scenes and
# views; same pipeline and formats as configs/data/tabletop.yaml.
# Seed 1, not the benchmark's 0: the shipped model (models/) was trained on seed-0 objects and
# scenes, so the demo's objects and scenes are all new to it.
seed: 1
objects:
  counts_scale: 0.1
sampler:
  min_objects: 5
  max_objects: 8
  region: [0.45, 0.45]
sets:
  train: {count: 6, models: train, views: 61}
  test: {count: 2, models: test, views: 11}
  grasp: {count: 2, models: all, views: none}
render:
  width: 640
  height: 480
noise:
  enabled: true
