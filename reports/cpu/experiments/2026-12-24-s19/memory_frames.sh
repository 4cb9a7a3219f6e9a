#!/bin/bash
# Session 19: the clean memory of the `consistency_texture` score from every training frame of the memory
# episodes (callbacks.thresholds.memory_frames=null) against the 4096 cap (a stride of 2 on this dataset:
# 2488 frames kept), roc and conformal thresholds, evaluated as the reproduction's Table II stages do
# (test split, every 4th frame, 16 episodes). usage: memory_frames.sh RUN_DIR OUT_DIR LABEL [LABEL...]
set -euo pipefail
run=$1; out=$2; shift 2
export OMP_NUM_THREADS=1 MUJOCO_GL=egl
cd "$(dirname "$0")/../../../.."
for label in "$@"; do
  runs=()
  for mode in roc conformal; do
    for mem in 4096 null; do
      d=$out/$label-$mode-mem$mem
      [ -f $d/checkpoints/last.ckpt ] || .venv/bin/python -m zoo.refit run=$run/models/$label \
        detection.score=consistency_texture callbacks.thresholds.mode=$mode callbacks.thresholds.memory_frames=$mem \
        data.dir=data/default hydra.run.dir=$d
      runs+=($d)
    done
  done
  .venv/bin/python -m zoo.evaluate "runs=[$(IFS=,; echo "${runs[*]}")]" data.dir=data/default split=test seed=0 \
    fidelity=false stride=4 hydra.run.dir=$out/eval-$label
done
