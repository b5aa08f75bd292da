#!/bin/bash
# Generate the full thesis dataset (configs/data/tabletop.yaml) as a SLURM array:
# every task renders every N-th scene; a failed or preempted task can simply be rerun
# (generation resumes and never leaves partial files).
#
#   sbatch --array=0-31 scripts/slurm/generate.sbatch /scratch/$USER/tabletop
#
#SBATCH --job-name=tabletop-gen
#SBATCH --cpus-per-task=4
#SBATCH --mem=16G
#SBATCH --time=12:00:00
#SBATCH --output=logs/%x-%A_%a.out
set -euo pipefail
OUT=${1:?usage: sbatch --array=0-N generate.sbatch OUT_DIR}
N=$(( ${SLURM_ARRAY_TASK_MAX:-0} + 1 ))
cd "${SLURM_SUBMIT_DIR:-.}"
# The object database is built once (first task to get there; others wait on its lock-free
# atomic index), so build it before submitting large arrays:  .venv/bin/python -m data objects
.venv/bin/python -m data generate --config configs/data/tabletop.yaml --out "$OUT" \
  --shard "${SLURM_ARRAY_TASK_ID:-0}/$N" --no-progress
