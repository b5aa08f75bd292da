# The 50 grasp scenes of bench.yaml (the scenes of the Table 2.2 grasp baselines) rendered
# from the test scenes' 11 views (view 0 = top-down), so that twin methods run on exactly the
# scenes the other grasp methods run on. Layered on bench.yaml (same seed and sampler, hence
# the same scene specs as cache/datasets/bench/grasp):
#   python -m data generate --config configs/data/bench.yaml --config configs/data/bench_grasp_views.yaml \
#       --sets grasp --out cache/datasets/bench_grasp_views
sets:
  grasp: {count: 50, models: all, views: 11}
