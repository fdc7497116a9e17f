#!/usr/bin/env bash
# For a session lent a GPU (the device tool): full-size train steps of PriorVLA vs pi0.5 full fine-tuning
# (random weights stored as the configs store them, a synthetic batch), timed alternately in one process
# (the reported device peak covers both), plus the ahead-of-time memory analysis on the GPU compiler, one
# program per model. Run from the repo root:
#
#   run(command="bash scripts/perf/gpu/training_full.sh", timeout_s=570)
#
# Needs only jax/flax/optax/orbax (in the device image); calls scripts/perf/training.py's main() without tyro.
# A 3.8B-parameter full fine-tune state is ~50 GiB: batch 8 fits an H100; batch 32 needs an H200.
set -euo pipefail
export PYTHONUNBUFFERED=1 PYTHONPATH="$PWD/src:$PWD${PYTHONPATH:+:$PYTHONPATH}"
OUT="${OUT:-/tmp}"
BATCH="${BATCH:-8}"
nvidia-smi --query-gpu=name,memory.total --format=csv || true
python3 -c "from scripts.perf import training as b; b.main(base_config='robotwin_standard', batch=$BATCH, repeats=10, json_out='$OUT/train_step_gpu.json')"
python3 -c "from scripts.perf import training as b; b.main(base_config='robotwin_standard', batch=$BATCH, memory_only=True, json_out='$OUT/train_memory_gpu.json')"
