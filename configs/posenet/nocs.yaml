# FFB6D-8OBB on the NOCS dataset (thesis 3.3.4): trained on CAMERA train + REAL train as
# NOCS does, tested on REAL test, all six categories (bottle, bowl, camera, can, laptop, mug).
#
# For users who have the dataset (https://github.com/hughw19/NOCS_CVPR2019): the paths
# below are placeholders for its usual layout; link the download there, e.g.
#   ln -s /data/NOCS cache/datasets/nocs       (holds camera/train, camera/val, real/train, real/test)
# or override them: --data.train_root '[/a/camera/train, /a/real/train]' --data.test_root /a/real/test
# The loader detects the CAMERA / REAL layouts (layout: auto). Without NOCS's pickled ground
# truth (gts/*.pkl, read only with data.trust_pickle: true) a mug's handle visibility is
# unknown and the mug counts as asymmetric.
seed_everything: 0
trainer:
  accelerator: auto
  devices: 1
  precision: 32-true
  max_epochs: 25
  check_val_every_n_epoch: 1
  limit_val_batches: 200     # 600 CAMERA val images per epoch
  log_every_n_steps: 50
  default_root_dir: outputs/posenet/nocs
  logger:
    class_path: lightning.pytorch.loggers.TensorBoardLogger
    init_args:
      save_dir: outputs/posenet/nocs
      name: tb
model:
  network:                   # = FFB6DConfig.full()
    num_classes: 7
    image_height: 480
    image_width: 640
    n_points: 12800
    resnet_width: 64
    resnet_blocks: [3, 4, 6, 3]
    psp_channels: 1024
    psp_bins: [1, 2, 3, 6]
    rgb_decoder_channels: [256, 64, 64]
    randla_stem_channels: 8
    randla_d_out: [32, 64, 128, 256]
    k_neighbors: 16
    sub_sampling_ratio: 4
    head_width: 128
    head_layers: 3
    num_keypoints: 8
    psp_dropout: 0.3
    decoder_dropout: 0.15
  seg_weight: 2.0
  kp_weight: 1.0
  ctr_weight: 1.0
  focal_gamma: 2.0
  class_weights: null
  voting:
    bandwidth: 0.04
  eval_class_ids: [1, 2, 3, 4, 5, 6]
  eval_iou_modes: [exact, nocs]
  eval_gtseg: true
  lr: 0.001
  base_lr: 0.00001
  lr_schedule: cyclic
  cycle_step_size: null
data:
  train_root:
    - cache/datasets/nocs/camera/train
    - cache/datasets/nocs/real/train
  val_root: cache/datasets/nocs/camera/val
  test_root: cache/datasets/nocs/real/test
  layout: auto
  # NOCS frames have no stored SimKinect depth: the depth as recorded (REAL) or composited
  # (CAMERA). `simkinect` would add fresh Kinect noise to every training frame, REAL included.
  depth: clean
  eval_depth: clean
  batch_size: 3
  eval_batch_size: 3
  num_workers: 6
  seed: 0
  trust_pickle: false
checkpoint:
  dirpath: outputs/posenet/nocs/checkpoints
  monitor: val/exact/10deg5cm
  mode: max
  save_last: false          # last.ckpt is written by last_checkpoint (posenet/checkpoints.py)
results:
  output_dir: outputs/posenet/nocs/predictions
