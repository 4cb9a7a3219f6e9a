# A smoke test of the whole pipeline (tests/test_reproduce.py): 2 training batches per model,
# 200 SAC frames, 1 trial per condition, horizon 40. Exercises a representation seed (ccm.seed1), the
# extra models inherited from cpu (ccm_all10 with a policy; ccm_kl0005, ccm_e10, ccm_noprior and
# ccm_noprior_all10 fitted only) and a modality-dropout
# policy; the other paper models and the concat comparison are left to the cpu plan's test (and their own
# tests). The numbers it reports mean nothing.
defaults:
  - cpu
  - _self_
name: tiny
models: [ccm]
fusion_comparison: false
representation_seeds: {ccm: [1], ccm_noprior: [], ccm_noprior_all10: []}   # merged over cpu's: no second fit of those
fit_overrides: [experiment=cpu, detection.score=fused, callbacks.correction=null, debug=fast, data.batch_size=4, logger=none,
                callbacks.thresholds.max_frames=8]
evaluate:
  split: test
  max_batches: 1
  overrides: [data.batch_size=8]   # zoo.evaluate: 8 test samples per model (detection scoring dominates)
  extra_scores:                  # cpu's others off (conformal thresholds need 99 clean validation frames; the
                                 # tiny data has 40)
    {local: [ccm], local_novelty: [], local_novelty-conformal: [], consistency: [], consistency-conformal: [],
     consistency_texture: [], consistency_texture-conformal: []}
fidelity:
  max_batches: 1
rl:
  models: [ccm, ccm.seed1, ccm_all10]
  seeds: [0]
  overrides: [rl=cpu, rl.total_frames=200, rl.frames_per_batch=50, rl.batch_size=16, rl.hidden=32, rl.eval_every=0,
              rl.checkpoint_every=100, rl.env.horizon=40]
  eval_trials: 1
  evaluate_overrides: []         # one process: spawning workers would cost more than 1 trial a condition
  dropout: {models: [ccm], overrides: [rl.modality_dropout=1.0]}
  refits:                        # one of cpu's (the others would need the texture memory of 99+ frames)
    corrected: {models: [ccm]}
    corrected_mlp: null
    texture: null
    texture_corrected: null
    texture_mlp: null
  correct: {models: [ccm+corrected], overrides: [correct.trials=1, correct.batch=1, "correct.conditions=[force_comp]"]}
  whiten: {models: []}           # beyond the paper (configs/profile/cpu.yaml)
  whiten_dropout: {models: []}
  ema: {models: [], overrides: [rl.actor_ema=0.9]}
  sampled: {models: [], overrides: [rl.eval_stochastic=true]}
  pure: {models: [ccm], overrides: [rl.demos=false, rl.bc_weight=0, rl.init_random_frames=50]}
  distill: {models: [ccm], overrides: [distill.steps=20, distill.batch=16, distill.stride=4]}
  closed_loop: {models: [ccm], overrides: [distill.rounds=1, distill.round_trials=1, distill.round_steps=5,
                                           distill.batch=16, "distill.round_conditions=[normal,force_comp]"]}
budget_s: 600
expected_s: {data: 10, fit: 10, evaluate: 20, generalisation: 10, probe: 5, rl_train: 30, rl_evaluate: 30, fidelity: 10, distill: 20, evaluate_score: 30, refit: 10, correct: 20}
