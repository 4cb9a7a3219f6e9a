# The paper's settings (Lee et al. 2021, "Implementation Details"), for a GPU machine:
# representation 75 epochs at batch 64 (experiment=paper, trainer=gpu), one fit per model; pure SAC
# (no demos), 750k steps, 3 seeds per representation, policies for every model, 50 trials per
# condition. Nothing beyond the paper but the concat fusion comparison. Days of compute on the 2-core CPU here.
defaults:
  - cpu
  - _self_
name: paper
representation_seeds: null
extra_models: null
fit_overrides: [experiment=paper, trainer=gpu, detection.score=fused, callbacks.correction=null]   # the paper's detection score
rl:
  models: [ccm, mfm, recon_ccm, ss_ccm, ccm_no_dist, ccm_no_force, ccm-concat]
  seeds: [0, 1, 2]
  overrides: [rl=paper]
  eval_trials: 50
  dropout: {models: []}
  whiten: {models: []}           # beyond the paper (configs/profile/cpu.yaml)
  whiten_dropout: {models: []}
  ema: {models: []}              # beyond the paper (configs/profile/cpu.yaml)
  sampled: {models: []}
  pure: {models: []}             # every policy already is pure SAC
  distill: {models: []}          # beyond the paper (configs/profile/cpu.yaml)
  closed_loop: {models: []}
  refits: null                   # beyond the paper (configs/profile/cpu.yaml)
  correct: {models: []}
budget_s: null
expected_s: {data: 60, fit: 1800, evaluate: 300, generalisation: 100, probe: 10, rl_train: 20000, rl_evaluate: 1000,
             fidelity: 300, distill: 600, evaluate_score: 600, refit: 300,
             correct: 900}
