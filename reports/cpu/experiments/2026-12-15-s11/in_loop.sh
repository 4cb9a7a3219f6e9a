#!/bin/bash
# usage: in_loop.sh <label> <tag>
R=runs/reproduce/cpu_ccm_s5
OUT=reports/cpu/experiments/2026-12-15-s11/in_loop
# run from the repository root (the reproduction folder under runs/)
for f in ccm ccm.seed1 ccm.seed2; do
  OMP_NUM_THREADS=1 MUJOCO_GL=egl .venv/bin/python -m zoo.rl.evaluate "policies=[$R/rl/$f+whiten+distill-seed0]" \
    representation=$R/detection/$1/models/$f "conditions=[rgb_comp,depth_comp,force_comp]" rl.eval_trials=30 \
    out_dir=$OUT/$2_${f}_whiten_distill progress=false
done
