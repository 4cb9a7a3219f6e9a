#!/bin/bash
# Session 19: zoo.fit's defaults after the memory change (consistency_texture detection with every memory frame,
# the ridge + MLP correction) on CCM fit 0, refit by zoo.refit (weights unchanged), and fit 0's three Table I
# policies evaluated there under the compensated conditions, 30 trials on Table I's task seeds (100000 + i):
# the texture_mlp rows of the reproduction with only callbacks.thresholds.memory_frames changed (4096 -> null).
# usage: memory_loop.sh RUN_DIR OUT_DIR
set -euo pipefail
run=$1; out=$2
export OMP_NUM_THREADS=1 MUJOCO_GL=egl
cd "$(dirname "$0")/../../../.."
[ -f $out/refit/checkpoints/last.ckpt ] || .venv/bin/python -m zoo.refit run=$run/models/ccm \
  detection.score=consistency_texture correction.fit=true callbacks.correction.kind=mlp \
  callbacks.thresholds.memory_frames=null data.dir=data/default hydra.run.dir=$out/refit
.venv/bin/python -m zoo.rl.evaluate "policies=[$run/rl/ccm-seed0,$run/rl/ccm-seed1,$run/rl/ccm-seed2]" \
  representation=$out/refit 'conditions=[rgb_comp,depth_comp,force_comp]' rl.eval_trials=30 progress=false \
  hydra.run.dir=$out/eval
