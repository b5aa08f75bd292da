# FFB6D-8OBB, the shipped model (models/ffb6d_8obb_tabletop.pt): the tiny network
# (FFB6DConfig.tiny()) and every setting of configs/posenet/tiny.yaml, with the 2-hour budget
# instead of 30 minutes and 10 epochs instead of 2 (6200 optimiser steps, ten CyclicLR cycles,
# each ending at the low rate; the schedule does not depend on max_epochs). On the 2-core AMD
# EPYC of the published run the 10 epochs took 115 minutes beside other jobs (1.0 steps/s;
# alone it runs 1.3-1.44 steps/s); a machine below about 0.9 steps/s stops at max_time inside
# a cycle, so check the step count in the result (models/ffb6d_8obb_tabletop.md). Its first
# 1240 steps are the tiny preset's whole run (same seed, data order, schedule): the step
# checkpoint at step 1240 is the tiny end state.
#   python -m data generate --config configs/data/bench.yaml --out cache/datasets/bench --workers 2
#   python -m benchmarks.train_tiny --config configs/posenet/shipped.yaml --name shipped \
#       --export models/ffb6d_8obb_tabletop.pt
#   (add --resume to continue after an interruption; the time budget spans the runs)
#
# Validation runs on the test scenes to watch progress only; the shipped weights are the
# last state of training (last.ckpt), never a checkpoint picked by the validation score.
seed_everything: 0
trainer:
  accelerator: cpu
  devices: 1
  precision: 32-true
  max_time: "00:02:00:00"   # DD:HH:MM:SS; a final validation and last.ckpt follow the stop
  max_epochs: 10             # 10 x 620 steps; every epoch ends a cycle, at the low rate
  check_val_every_n_epoch: 1
  limit_val_batches: 40      # 40 x 4 = 160 of the 330 test frames per epoch (all of them in `test`/`predict`)
  num_sanity_val_steps: 0
  log_every_n_steps: 20
  gradient_clip_val: 10.0
  default_root_dir: outputs/posenet/shipped
  callbacks:
    - class_path: lightning.pytorch.callbacks.ModelCheckpoint   # the tiny preset's end state
      init_args:
        dirpath: outputs/posenet/shipped/checkpoints/steps
        filename: "step{step:07d}"
        auto_insert_metric_name: false
        every_n_train_steps: 1240
        save_top_k: -1
        monitor: null
  logger:
    class_path: lightning.pytorch.loggers.TensorBoardLogger
    init_args:
      save_dir: outputs/posenet/shipped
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
  cycle_step_size: 310       # half a cycle, as tiny.yaml: one triangular cycle per epoch, ending low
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
  dirpath: outputs/posenet/shipped/checkpoints
  monitor: val/exact/10deg5cm
  mode: max
  save_last: false          # last.ckpt is written by last_checkpoint (posenet/checkpoints.py)
results:
  output_dir: outputs/posenet/shipped/predictions
