#!/bin/bash
# Train FFB6D-8OBB with DDP across nodes (configs/posenet/cluster.yaml: 2 nodes x 4 GPUs,
# batch 3 per GPU, bf16 mixed precision, synchronised BatchNorm). srun starts one task per
# GPU; Lightning takes ranks and the master address from SLURM's environment. Keep --nodes
# and --ntasks-per-node equal to trainer.num_nodes and trainer.devices of the config (or
# override both, e.g. --trainer.num_nodes 4 with --nodes=4).
#
#   sbatch scripts/slurm/train.sbatch                       # starts, or resumes from last.ckpt
#   sbatch scripts/slurm/train.sbatch --trainer.max_epochs 50
#
# Requeue-friendly: every launch passes --ckpt_path last, which resumes from
# outputs/posenet/cluster/checkpoints/last.ckpt when it exists and starts fresh otherwise.
#
#SBATCH --job-name=ffb6d-8obb
#SBATCH --nodes=2
#SBATCH --ntasks-per-node=4
#SBATCH --gpus-per-node=4
#SBATCH --cpus-per-task=8
#SBATCH --mem=0
#SBATCH --time=48:00:00
#SBATCH --signal=SIGUSR1@90
#SBATCH --requeue
#SBATCH --output=logs/%x-%j.out
set -euo pipefail
cd "${SLURM_SUBMIT_DIR:-.}"
mkdir -p logs
export OMP_NUM_THREADS=${SLURM_CPUS_PER_TASK:-8}
export OMP_WAIT_POLICY=PASSIVE
srun .venv/bin/python -m posenet fit --config configs/posenet/cluster.yaml --ckpt_path last "$@"
