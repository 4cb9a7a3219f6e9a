# A smoke test of the whole pipeline (tests/test_reproduce.py): 2 training batches per model,
# 200 SAC frames, 1 trial per condition, horizon 40. The numbers it reports mean nothing.
defaults:
  - cpu
  - _self_
name: tiny
fit_overrides: [experiment=cpu, debug=fast, data.batch_size=4, logger=none, callbacks.thresholds.max_batches=2]
evaluate:
  split: test
  max_batches: 1
rl:
  models: [ccm]
  seeds: [0]
  overrides: [rl=cpu, rl.total_frames=200, rl.frames_per_batch=50, rl.batch_size=16, rl.hidden=32, rl.eval_every=0,
              rl.checkpoint_every=100, rl.env.horizon=40]
  eval_trials: 1
  pure: {models: [ccm], overrides: [rl.demos=false, rl.bc_weight=0, rl.init_random_frames=50]}
expected_s: {data: 10, fit: 10, evaluate: 20, generalisation: 10, probe: 5, rl_train: 30, rl_evaluate: 30}
