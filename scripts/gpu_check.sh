#!/usr/bin/env bash
# GPU readiness figures on one CUDA GPU: training samples/s (full-size FFB6D-8OBB, bf16 and
# fp32), Predictor.predict fps at 640x480 / 12800 points, voting ms, SAPIEN render fps and
# SimKinect torch ms/frame, written as JSON + Markdown to benchmarks/results/gpu/ (under 8
# minutes on an H100). The logic is benchmarks/gpu_check.py; arguments go to it:
#   scripts/gpu_check.sh                      # the GPU run
#   scripts/gpu_check.sh --dry-run [--out D]  # CPU, tiny sizes: tests the script (temp folder by default)
# Sets nothing up beyond scripts/setup.sh, and only when the venv is missing.
set -euo pipefail
cd "$(dirname "$0")/.."
VENV=${VENV:-$(pwd)/.venv}
if [ ! -x "$VENV/bin/python" ]; then
  echo "[gpu_check] no venv at $VENV: running scripts/setup.sh" >&2
  VENV="$VENV" scripts/setup.sh
fi
exec "$VENV/bin/python" -m benchmarks.gpu_check "$@"
