# python -m zoo.reproduce profile=cpu|paper [out_dir=DIR]
#   profile=cpu     this 2-core CPU, under two hours (fewer epochs, RL frames, seeds and RL models;
#                   demo-seeded SAC: see configs/profile/cpu.yaml)
#   profile=paper   the paper's settings, for a GPU machine (75 epochs; pure SAC, 750k steps, 3 seeds)
#   profile=tiny    a smoke test of the whole pipeline in a few minutes (numbers mean nothing)
# Every stage writes OUT/stages/<stage>.json when it finishes; rerunning with the same out_dir skips
# the finished stages and resumes the interrupted one (fits and SAC runs resume from their checkpoints).
# OUT/REPORT.md is rewritten at the end of every run.
defaults:
  - profile: cpu
  - _self_

out_dir: runs/reproduce/${profile.name}
data_dir: ${profile.data_dir}
tb_root: runs/tb              # TensorBoard root of every fit and SAC run (beside the other runs)
progress: true
