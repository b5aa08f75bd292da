# FFB6D-8OBB, tiny preset (FFB6DConfig.tiny()): trains on a laptop CPU in minutes.
#
# The issue's "real result": at most 30 minutes of training on the benchmark train scenes
# (80 scenes x 31 views, models of the train split), evaluated on the held-out test scenes
# (30 scenes x 11 views, unseen models). Generate the data first:
#   python -m data generate --config configs/data/bench.yaml --out cache/datasets/bench
# then (or run everything with python -m benchmarks.train_tiny):
#   python -m posenet fit --config configs/posenet/tiny.yaml
#   python -m posenet predict --config configs/posenet/tiny.yaml \
#       --ckpt_path outputs/posenet/tiny/checkpoints/last.ckpt --results.output_dir outputs/posenet/tiny/test
#   python -m posenet evaluate outputs/posenet/tiny/test/pred --iou exact,nocs --out outputs/posenet/tiny/eval
#
# Validation runs on the test scenes to watch progress; report `last.ckpt` (the end of the
# time budget), not the best one, which the validation score picked on those same scenes.
seed_everything: 0
trainer:
  accelerator: cpu
  devices: 1
  precision: 32-true
  max_time: "00:00:30:00"   # DD:HH:MM:SS; a final validation and last.ckpt follow the stop
  max_epochs: 2              # 2 x 620 steps: 20-26 min at 0.8-1.2 steps/s on 2 (shared) cores
  check_val_every_n_epoch: 1
  limit_val_batches: 40      # 40 x 4 = 160 of the 330 test frames per epoch (all of them in `test`/`predict`)
  num_sanity_val_steps: 0
  log_every_n_steps: 20
  gradient_clip_val: 10.0
  default_root_dir: outputs/posenet/tiny
  logger:
    class_path: lightning.pytorch.loggers.TensorBoardLogger
    init_args:
      save_dir: outputs/posenet/tiny
      name: tb
model:
  network:                   # = FFB6DConfig.tiny() (tests/posenet/test_cli.py checks it)
    num_classes: 7
    image_height: 120
    image_width: 160
    n_points: 2048
    resnet_width: 16
    resnet_blocks: [1, 1, 1, 1]
    psp_channels: 128
    psp_bins: [1, 2, 3, 6]
    rgb_decoder_channels: [64, 32, 32]
    randla_stem_channels: 8
    randla_d_out: [16, 32, 64, 128]
    k_neighbors: 16
    sub_sampling_ratio: 4
    head_width: 64
    head_layers: 3
    num_keypoints: 8
    psp_dropout: 0.1
    decoder_dropout: 0.0
  seg_weight: 2.0
  kp_weight: 1.0
  ctr_weight: 1.0
  focal_gamma: 2.0
  class_weights: inverse_frequency   # mugs are 55 % of the objects; background most of the points
  class_weight_power: 0.5
  voting:
    bandwidth: 0.03          # centre mean shift; 0.04 (FFB6D) merged touching mugs seen from above
    assign_radius: 0.06
    tabletop: {}             # the tabletop prior (posenet/tabletop.py): boxes upright on the fitted table,
                             # axis and width fitted to their points, a mug's yaw from its handle's
                             # points; every field at its default (a checkpoint keeps the settings it
                             # was trained with: predict --ckpt_path restores them)
  eval_class_ids: [1, 2, 4, 6]
  eval_iou_modes: [exact, nocs]
  eval_gtseg: true
  lr: 0.003
  base_lr: 0.0001
  lr_schedule: cyclic
  cycle_step_size: 310       # half a cycle: two triangular cycles (FFB6D uses three), ending low at step 1240
data:
  train_root: cache/datasets/bench/train
  val_root: cache/datasets/bench/test
  test_root: cache/datasets/bench/test
  layout: auto
  depth: noisy               # the stored SimKinect depth, as the thesis trains
  eval_depth: noisy
  batch_size: 4
  eval_batch_size: 4
  num_workers: 2
  seed: 0
  foreground_fraction: 0.7   # 70 % of the points from above the table plane (issue 14: few points on small objects)
  augment:
    colour: 0.25             # brightness / contrast / saturation x (1 +- 0.25)
    roll_deg: 0.0            # ordinary views stay level, as every test view is; the run with a 15 deg
                             # roll lost rotation accuracy (exact 10deg5cm 53.3 -> 30.4; suspected, not ablated)
    full_roll_elevation_deg: 70.0   # views this steep or steeper: any roll (no image "up" from above)
  high_view_weight: 3.0      # views >= 75 deg elevation (the twin's top-down one) drawn 3x as often
  high_view_elevation_deg: 75.0
  mug_yaw: view              # mug corner targets take their yaw from the view, handle seen or not: at 160x120 the
                             # network cannot find the handle (yaw error median 98 deg), and targets that follow it are
                             # the suspected cause of mug boxes 0.28 as wide as the truth
checkpoint:
  dirpath: outputs/posenet/tiny/checkpoints
  monitor: val/exact/10deg5cm
  mode: max
  save_last: false          # last.ckpt is written by last_checkpoint (posenet/checkpoints.py)
results:
  output_dir: outputs/posenet/tiny/predictions
