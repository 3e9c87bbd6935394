#!/usr/bin/env bash
# One short device check for a session that is lent a GPU (run it on the device machine from the repo
# root, with the venv carried or rebuilt there; writes JSON under ${OUT:-out}/):
#   1. the CUDA-marked tests (kinematics vs pinocchio on CUDA, morph on CUDA),
#   2. morph throughput on CUDA at large batches (goal: a million morphed configs/s),
#   3. feasibility of the morph on CUDA for one scene (same JSON keys as on CPU).
set -uo pipefail
OUT=${OUT:-out}
mkdir -p "$OUT"
PY=${PY:-.venv/bin/python}
export PYTHONUNBUFFERED=1
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv | tee "$OUT/gpu.txt"
$PY -c "import torch; print('torch', torch.__version__, 'cuda', torch.cuda.is_available())" | tee -a "$OUT/gpu.txt"
timeout 180 $PY -m pytest -q -m gpu tests/unit 2>&1 | tail -5 | tee "$OUT/gpu_tests.txt"
timeout 180 $PY benchmarks/bench_morph_throughput.py --robot panda --device cuda \
    --batches 4096,65536,262144 --repeats 5 --json "$OUT/morph_cuda.json" | tail -20
timeout 200 .venv/bin/pdmp bench feasibility --robot panda --scene divider --samples 20000 --device cuda \
    --json "$OUT/feasibility_cuda.json" | tail -12
