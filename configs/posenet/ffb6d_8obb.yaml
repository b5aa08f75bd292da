# FFB6D-8OBB at FFB6D's sizes (FFB6DConfig.full(): ResNet-34 + PSP, RandLA-Net 32/64/128/256,
# 640x480 images, 12800 points) on the generated SAPIEN dataset of the thesis (3.3.5):
#   python -m data generate --config configs/data/tabletop.yaml --out cache/datasets/tabletop
#   python -m posenet fit --config configs/posenet/ffb6d_8obb.yaml
# Optimiser as FFB6D: Adam, CyclicLR triangular 1e-5..1e-3 stepped per iteration (three
# cycles over the run), batch 3 per GPU, 2 x focal + L1 keypoints + L1 centres, noisy depth.
# One GPU; configs/posenet/cluster.yaml is the same run with DDP across SLURM nodes.
seed_everything: 0
trainer:
  accelerator: auto
  devices: 1
  precision: 32-true
  max_epochs: 25             # FFB6D's schedule on YCB
  check_val_every_n_epoch: 1
  limit_val_batches: 200     # 600 of the 3630 test views per epoch; `test` evaluates all
  log_every_n_steps: 50
  default_root_dir: outputs/posenet/ffb6d_8obb
  logger:
    class_path: lightning.pytorch.loggers.TensorBoardLogger
    init_args:
      save_dir: outputs/posenet/ffb6d_8obb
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
  class_weights: null        # or inverse_frequency (the thesis's proposal, 4.1)
  voting:
    bandwidth: 0.03          # centre mean shift; 0.04 (FFB6D) merged touching mugs seen from above
    assign_radius: 0.06
  eval_class_ids: [1, 2, 4, 6]
  eval_iou_modes: [exact, nocs]
  eval_gtseg: true
  lr: 0.001
  base_lr: 0.00001
  lr_schedule: cyclic
  cycle_step_size: null
data:
  train_root: cache/datasets/tabletop/train
  val_root: cache/datasets/tabletop/test
  test_root: cache/datasets/tabletop/test
  layout: auto
  depth: noisy
  eval_depth: noisy
  batch_size: 3
  eval_batch_size: 3
  num_workers: 6
  seed: 0
checkpoint:
  dirpath: outputs/posenet/ffb6d_8obb/checkpoints
  monitor: val/exact/10deg5cm
  mode: max
  save_last: false          # last.ckpt is written by last_checkpoint (posenet/checkpoints.py)
results:
  output_dir: outputs/posenet/ffb6d_8obb/predictions
