# python -m zoo.reproduce profile=cpu|paper [out_dir=DIR]
#   profile=cpu     this 2-core CPU: every paper model with a policy, CCM fitted 3 times, extra rows
#                   beyond the paper (see configs/profile/cpu.yaml; REPORT.md states its cuts and cost)
#   profile=paper   the paper's settings, for a GPU machine (75 epochs; pure SAC, 750k steps, 3 seeds)
#   profile=tiny    a smoke test of the whole pipeline in a few minutes (numbers mean nothing)
# Every stage's config is composed first (a typo in a profile: one error line, nothing run). Every
# stage writes OUT/stages/<stage>.json when it finishes; rerunning with the same out_dir skips the
# finished stages and resumes the interrupted one (fits and SAC runs resume from their checkpoints).
# Each policy is evaluated right after its training (rl_evaluate/<policy>); OUT/REPORT.md is
# rewritten at the end of every run, also an interrupted one.
defaults:
  - profile: cpu
  - _self_

out_dir: runs/reproduce/${profile.name}
data_dir: ${profile.data_dir}
tb_root: runs/tb              # TensorBoard root of every fit and SAC run (beside the other runs)
progress: true
# only=[stage,…]: run just these stages of the plan (names as in the log, e.g. rl/ccm.seed1-seed0),
# skip the others; several processes can so share one plan and out_dir on a bigger machine, each
# finished stage's record is read by all. only=[]: run nothing, rewrite REPORT.md from the records.
only: null
