#!/usr/bin/env bash
# For a session lent a GPU (the device tool): full-size bf16 sampling of PriorVLA vs pi0.5 on the same
# warm machine, timings (median of 20, interleaved) and per-pass FLOPs. Run from the repo root:
#
#   run(command="bash scripts/perf/gpu/model_full.sh", timeout_s=540)
#
# The device image has jax, flax, optax and orbax-checkpoint; this script needs nothing else (it calls
# scripts/perf/model.py's main directly, without tyro). Results land in $OUT/perf_model_gpu_b{1,8}.json.
set -euo pipefail
export PYTHONUNBUFFERED=1 PYTHONPATH="$PWD/src:$PWD${PYTHONPATH:+:$PYTHONPATH}"
OUT="${OUT:-/tmp}"
nvidia-smi --query-gpu=name,memory.total --format=csv || true
python3 - <<PY
from scripts.perf import model as b
for batch in (1, 8):
    b.main(base="pi05", dtype="bfloat16", batch=batch, num_steps=10, repeats=20,
           json_out="$OUT/perf_model_gpu_b%d.json" % batch)
PY
