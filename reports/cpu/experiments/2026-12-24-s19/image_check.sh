#!/bin/bash
# Session 19: is the Image Comp. drop of the MLP correction (s18: 3 of 5 policies lower by 6.7-10 points at
# 30 trials) real? The same policies on the same two refits (ridge: texture_corrected, ridge + MLP:
# texture_mlp), rgb_comp only, 60 further trials on task seeds 500000 + i (disjoint from Table I's 100000 + i).
# usage: image_check.sh RUN_DIR OUT_DIR   (RUN_DIR: the reproduction folder of sessions 17-19)
set -euo pipefail
run=$1; out=$2
export OMP_NUM_THREADS=1 MUJOCO_GL=egl
cd "$(dirname "$0")/../../../.."
for fit in ccm ccm.seed1; do
  case $fit in ccm) pols="[$run/rl/ccm-seed0,$run/rl/ccm-seed1,$run/rl/ccm-seed2]";;
               ccm.seed1) pols="[$run/rl/ccm.seed1-seed0,$run/rl/ccm.seed1-seed1]";; esac
  for refit in texture_corrected texture_mlp; do
    .venv/bin/python -m zoo.rl.evaluate "policies=$pols" representation=$run/refit/$refit/$fit \
      'conditions=[rgb_comp]' rl.eval_trials=60 rl.eval_seed=500000 progress=false \
      hydra.run.dir=$out/$fit-$refit
  done
done
