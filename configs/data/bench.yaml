# The thesis's scene sets and full object database (same seed and sampler as
# configs/data/tabletop.yaml, hence the same scenes), with fewer views per scene so that
# it generates in minutes on a laptop: what benchmarks/ measures on.
#   80 train scenes x 31 interleaved views, 30 test scenes x 11 views (view 0 = top-down),
#   50 grasp scenes (specs only).
seed: 0
objects:
  counts_scale: 1.0
sampler:
  min_objects: 5
  max_objects: 10
  region: [0.45, 0.45]
sets:
  train: {count: 80, models: train, views: 31}
  test: {count: 30, models: test, views: 11}
  grasp: {count: 50, models: all, views: none}
render:
  width: 640
  height: 480
noise:
  enabled: true
