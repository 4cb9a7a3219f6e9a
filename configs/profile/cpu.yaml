# The CPU profile, sized for the 2-core machine here (~90 min measured: reports/cpu/). Differences from the paper:
#   representation: experiment=cpu (2 epochs, batch 32, lr 3e-4) instead of 75 epochs at batch 64;
#   RL: demo-seeded SAC with a behaviour-cloning term on the demos (configs/rl/cpu.yaml), NOT the
#       paper's pure SAC; 20k frames instead of 750k; 1 seed instead of 3;
#       policies for CCM, CCM No Dist and CCM (concat) only; 20 trials per condition instead of 50.
name: cpu
seed: 0
data_dir: data/default
models: [ccm, mfm, recon_ccm, ss_ccm, ccm_no_dist, ccm_no_force]
fusion_comparison: true          # also fit CCM with fusion=concat ("ccm-concat")
fit_overrides: [experiment=cpu]
evaluate:
  split: test
  max_batches: null
generalisation:                  # thresholds refit on some corruption kinds, evaluated on the others
  model: ccm
  held_in: {rgb: [occlusion, lighting], depth: [occlusion], force: [blackout, noise_0.5]}
  quantile: 0.99                 # label-free mode: this quantile of clean validation errors
rl:
  models: [ccm, ccm_no_dist, ccm-concat]
  seeds: [0]
  overrides: [rl=cpu]             # 20k frames of demo-seeded, BC-regularised SAC (configs/rl/cpu.yaml)
  eval_trials: 20
  pure:                          # the same budget without demos or BC (the paper's algorithm), for the curves
    models: [ccm]
    overrides: [rl.demos=false, rl.bc_weight=0, rl.init_random_frames=2000]
# expected seconds per stage kind on the 2-core CPU here (for the time-left estimate only)
expected_s: {data: 60, fit: 150, evaluate: 420, generalisation: 150, probe: 15, rl_train: 700, rl_evaluate: 400}
