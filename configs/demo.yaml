# `make demo`: the whole chain at small scale (scripts/demo.py). Each stage's own config
# is named here; the demo overrides only paths and the training budget.
out: outputs/demo
data_config: configs/data/demo.yaml        # ~54 procedural models, 6 train + 2 test scenes
posenet_config: configs/posenet/tiny.yaml  # FFB6D-8OBB tiny
recon_config: configs/recon/default.yaml
grasp_config: configs/grasp/default.yaml
train_minutes: 10                          # wall-clock training budget on a 2-core CPU
train_epochs: 30
grasp_scenes: 1                            # test scenes whose every object is grasped via its twin
baseline: true                             # the same grasps via the plane-based twin on GT segmentation
shipped_model: ffb6d_8obb_tabletop         # models/<name>.pt on the same test views (null: skip)
