# ffb6d_8obb.yaml with DDP across SLURM nodes: 2 nodes x 4 GPUs, batch 3 per GPU (FFB6D's
# 8 x 3), bf16 mixed precision, synchronised BatchNorm. Launch with
#   sbatch scripts/slurm/train.sbatch          (srun starts one task per GPU)
# trainer.num_nodes and trainer.devices must match the job's --nodes and --ntasks-per-node;
# Lightning reads the ranks from SLURM's environment. Resume a preempted job with
# --ckpt_path last (train.sbatch does).
seed_everything: 0
trainer:
  accelerator: gpu
  strategy: ddp
  devices: 4
  num_nodes: 2
  precision: bf16-mixed
  sync_batchnorm: true
  use_distributed_sampler: true
  max_epochs: 25
  check_val_every_n_epoch: 1
  limit_val_batches: 25      # per rank: 25 x 3 x 8 = 600 test views per epoch
  log_every_n_steps: 50
  default_root_dir: outputs/posenet/cluster
  logger:
    class_path: lightning.pytorch.loggers.TensorBoardLogger
    init_args:
      save_dir: outputs/posenet/cluster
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
    bandwidth: 0.03          # centre mean shift; 0.04 (FFB6D) merged touching mugs seen from above
    assign_radius: 0.06
  eval_class_ids: [1, 2, 4, 6]
  eval_iou_modes: [exact, nocs]
  eval_gtseg: true
  lr: 0.001
  base_lr: 0.00001
  lr_schedule: cyclic
  cycle_step_size: null      # a sixth of the (per-rank) optimiser steps
data:
  train_root: cache/datasets/tabletop/train
  val_root: cache/datasets/tabletop/test
  test_root: cache/datasets/tabletop/test
  layout: auto
  depth: noisy
  eval_depth: noisy
  batch_size: 3              # per GPU
  eval_batch_size: 3
  num_workers: 6             # per GPU; ask SLURM for --cpus-per-task >= 7
  seed: 0
checkpoint:
  dirpath: outputs/posenet/cluster/checkpoints
  monitor: val/exact/10deg5cm
  mode: max
  save_last: false          # last.ckpt is written by last_checkpoint (posenet/checkpoints.py)
results:
  output_dir: outputs/posenet/cluster/predictions
