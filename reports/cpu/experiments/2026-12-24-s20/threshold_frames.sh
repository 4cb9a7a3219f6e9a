#!/bin/bash
# Session 20: why zoo.fit's in-fit ROC thresholds differed from zoo.refit's on the same weights. make demo's
# CCM (session 19's rerun with memory_frames=null, fitted at experiment=cpu's batch 32) refit by zoo.refit
# under the same score, mode and memory at the refit's default batch 64 and at the fit's batch 32, then both
# evaluated as the reproduction's Table II stages are (test split, every 4th frame).
# Run with the code before session 20's change (callbacks.thresholds.max_batches=10, a count of batches).
# usage: threshold_frames.sh DEMO_RUN_DIR OUT_DIR
set -euo pipefail
run=$1; out=$2
export OMP_NUM_THREADS=1 MUJOCO_GL=egl
cd "$(dirname "$0")/../../../.."
for bs in 64 32; do
  d=$out/demo-roc-memnull-b$bs
  [ -f $d/checkpoints/last.ckpt ] || .venv/bin/python -m zoo.refit run=$run detection.score=consistency_texture \
    callbacks.thresholds.mode=roc callbacks.thresholds.memory_frames=null data.dir=data/default data.batch_size=$bs \
    hydra.run.dir=$d
done
.venv/bin/python - "$run" "$out" <<'PY'
import sys
from zoo.evaluation.metrics import load_run
run, out = sys.argv[1:]
for r in (run, f"{out}/demo-roc-memnull-b64", f"{out}/demo-roc-memnull-b32"):
    t = load_run(r).thresholds
    print(r, "thresholds rgb / depth / force:", *(round(float(getattr(t, f"threshold_{m}")[0]), 4)
                                                   for m in ("rgb", "depth", "force")))
PY
.venv/bin/python -m zoo.evaluate "runs=[$out/demo-roc-memnull-b64,$out/demo-roc-memnull-b32]" data.dir=data/default \
  split=test seed=0 fidelity=false stride=4 hydra.run.dir=$out/eval-demo
