# The CPU profile, sized for the 2-core machine here. Differences from the paper (REPORT.md's setup
# section lists them from the composed configs, and the expected cost per stage kind):
#   representation: experiment=cpu (2 epochs, batch 32, lr 3e-4) instead of 75 epochs at batch 64;
#       CCM fitted 3 times (seeds 0, 1, 2), every other model once;
#   RL: demo-seeded SAC with a behaviour-cloning term on the demos (configs/rl/cpu.yaml), NOT the
#       paper's pure SAC; 20k frames instead of 750k; 1 SAC seed per representation instead of 3;
#       30 trials per condition instead of 50.
# Beyond the paper (marked † in the report, never replacing a paper row): CCM with concat fusion,
# the extra_models below, SAC with modality-dropout replay (rl.dropout) or reading the whitened latent
# (rl.whiten), the distilled policies (rl.distill, rl.closed_loop), the refit detection / correction
# (rl.refits) and the correction refit on a policy's closed-loop frames (rl.correct).
name: cpu
seed: 0
data_dir: data/default
models: [ccm, mfm, recon_ccm, ss_ccm, ccm_no_dist, ccm_no_force]
fusion_comparison: true          # also fit CCM with fusion=concat ("ccm-concat")
representation_seeds: {ccm: [1, 2], ccm_noprior: [1], ccm_noprior_all10: [1, 2]}   # more fits of a label with these
                                 # seeds: labels ccm.seed1, ccm.seed2, ccm_noprior.seed1, …
extra_models:                    # beyond the paper: {label: {model, overrides (zoo.fit, after fit_overrides), name}}
  ccm_all10:
    model: ccm
    overrides: [model.distance.drops=all, model.weights.distance=10]
    name: "CCM (all-drop distance ×10)"
  ccm_kl0005:                    # the KL weight 100× lower than the predecessor's 0.05: at 2 epochs the
    model: ccm                   # 0.05 posterior carries ~2.5 nats (reports/cpu/experiments/2026-12-15-s7)
    overrides: [model.weights.kl=0.0005]
    name: "CCM (KL weight 0.0005)"
  ccm_e10:                       # the paper's loss trained 10 epochs instead of 2 (issue 10's longer-training
    model: ccm                   # check, reports/cpu/experiments/2026-12-15-s11: ~20 min a fit here)
    overrides: [trainer.max_epochs=10]
    name: "CCM (10 epochs)"
  ccm_noprior:                   # the paper's loss with the PoE's N(0, I) prior expert left out of the product
    model: ccm                   # (zoo/models/components/fusion.py): dropping an expert that agrees with the others
    overrides: [fusion.prior_precision=0]   # then leaves z where it was, so the distance loss need not silence it
    name: "CCM (PoE without the prior expert)"
  ccm_noprior_all10:             # no prior expert, and the distance over every single-modality drop ×10: the
    model: ccm                   # experts can meet it by agreeing (reports/cpu/experiments/2026-12-24-s24)
    overrides: [fusion.prior_precision=0, model.distance.drops=all, model.weights.distance=10]
    name: "CCM (PoE without the prior expert, all-drop distance ×10)"
fit_overrides: [experiment=cpu, detection.score=fused, callbacks.correction=null]   # the paper rows: the paper's detection
                                 # score, and its re-fusion without the learned correction
evaluate:
  split: test
  max_batches: null
  stride: 4                      # every 4th test frame (~490 of 1945, all 16 episodes): the default score decodes
                                 # 4× per sample and kind (~11 s per 32 samples under load; whole split ~11 min a model)
  extra_scores:                  # beyond the paper: Table II rows "<model>, `<score>` score †", each fit's thresholds
    local: [ccm]                 # refit under that score (zoo.refit) and evaluated: labels without seeds (ccm: its 3 fits); null: every label
                                 # but SS CCM. ~5 min a label here (refit 3, evaluate 2)
    local_novelty: null          # + the per-location cell memory (novelty); ~7.5 min a label here (refit 5.5, evaluate 2)
    local_novelty-conformal: [ccm]   # "<score>-<mode>": refit under that threshold mode too (alpha of configs/callbacks)
    consistency: [ccm]           # the input against clean training memories (per location, per end-effector pose,
    consistency-conformal: [ccm] # F/T readings), no image decoding; 24 / 16 min for the 3 labels at load 3-4
    consistency_texture: [ccm, mfm, recon_ccm, ccm_no_dist, ccm_no_force]   # + the images' fine detail against the
                                 # frames of the same pose (zoo.fit's default); every paper model but SS CCM (which
                                 # detects with its Recon CCM); ~2 min a label at load 2
    consistency_texture-conformal: [ccm]
fidelity:
  max_batches: null              # test batches of the fidelity_policies stage (null: the whole split)
generalisation:                  # thresholds refit on some corruption kinds, evaluated on the others
  model: ccm
  held_in: {rgb: [occlusion, lighting], depth: [occlusion], force: [blackout, noise_0.5]}
  quantile: 0.99                 # label-free mode: this quantile of clean validation errors
rl:
  # one Table I policy per representation and seed; any fitted label (seeds: ccm.seed1, extras: ccm_all10)
  models: [ccm, ccm.seed1, ccm.seed2, mfm, recon_ccm, ss_ccm, ccm_no_dist, ccm_no_force, ccm_all10, ccm_kl0005, ccm_e10,
           ccm_noprior, ccm_noprior.seed1, ccm_noprior_all10, ccm_noprior_all10.seed1, ccm_noprior_all10.seed2]
  seeds: [0]
  overrides: [rl=cpu]             # 20k frames of demo-seeded, BC-regularised SAC (configs/rl/cpu.yaml)
  eval_trials: 30
  evaluate_overrides: [rl.eval_workers=2]   # zoo.rl.evaluate: trial chunks on both cores, the same rows
                                 # (bench/eval_workers.py: ×1.86 wall time here, 2026-12-15)
  dropout:                       # beyond the paper: SAC with modality-dropout replay, Table I rows "+ dropout"
    models: [ccm]                # ccm.seed1, ccm.seed2 would add ~27 min each; "<label>+<refit>" (e.g.
                                 # ccm+texture_corrected: SAC 33 min + Table I 13-20 min at 2-4 stages at once on a
                                 # Zen 4, 2026-12-19): trained on that rl.refits checkpoint (the replay then holds
                                 # corrected z′), evaluated there on every condition; not listed: on two fits it beat
                                 # plain SAC on the same checkpoint only in the Not Comp. columns
                                 # (reports/cpu/ccm_s14_2026-12-19)
    overrides: [rl.modality_dropout=1.0]
  whiten:                        # beyond the paper: SAC reading z PCA-whitened (configs/rl/cpu.yaml state_norm),
    models: [ccm, ccm.seed1, ccm.seed2]   # rows "+ whitened-input SAC"; ~25 min each here (SAC 15, Table I 10)
    overrides: [rl.state_norm=whiten]
  whiten_dropout:                # beyond the paper: both, rows "+ whitened-input modality-dropout SAC"
    models: [ccm]
    overrides: [rl.state_norm=whiten, rl.modality_dropout=1.0]
  ema:                           # beyond the paper: SAC whose actor's weights are also averaged (rl.actor_ema), rows
    models: []                   # "+ weight-averaged actor"; the run trains as plain SAC does (same seed: the same
                                 # episodes and updates), only evaluation and keep_best see the average; ~25 min each
    overrides: [rl.actor_ema=0.999]   # here
  sampled:                       # beyond the paper (silent on it): SAC whose training-time evaluations, keep_best and
    models: []                   # Table I sample the actions instead of taking the policy's mode; rows "+ sampled
    overrides: [rl.eval_stochastic=true]   # actions". The same training as plain SAC. Session 27 ran it on
                                 # ccm_noprior_all10.seed3/.seed4 (reports/cpu/ccm_noprior_all10_s27_2026-12-25)
  distill:                       # beyond the paper: each Table I policy of these models distilled (zoo.rl.distill,
                                 # ~25 min each here: encoding 5.7k frames ×7 inputs, 20k Adam steps), rows
                                 # "+ distilled policy"; "<label>+<variant>": that SAC variant's policy instead
    models: [ccm, ccm.seed1, ccm.seed2, ccm+whiten, ccm.seed1+whiten, ccm.seed2+whiten,
             mfm, recon_ccm, ss_ccm, ccm_no_dist]   # the ablations: is it the representation or the distillation?
    overrides: []                # configs/rl_distill.yaml's defaults
  closed_loop:                   # beyond the paper: the same policies, then closed-loop rounds (zoo.rl.distill
    models: [ccm, ccm.seed1, ccm.seed2, ccm+whiten, ccm.seed1+whiten, ccm.seed2+whiten]   # distill.rounds) from
                                 # their offline distillation above; rows
    overrides: [distill.rounds=3]         # "+ closed-loop distilled policy"; ~15 min each here
  refits:                        # beyond the paper: each Table I policy of `models` itself, evaluated on its representation
                                 # refit by zoo.refit `overrides` (weights unchanged: other detection thresholds and / or the
                                 # learned re-fusion correction, zoo/models/correction.py), under the compensated conditions;
                                 # rows "+ <name>". ~1.5 min a refit (texture: ~3), ~4 min an evaluation here
    corrected:
      models: [ccm, ccm.seed1, ccm.seed2]
      # the paper's detection, then z′(−m) corrected by the ridge
      overrides: [refit_thresholds=false, correction.fit=true, callbacks.correction.kind=ridge]
      name: learned re-fusion correction
    corrected_mlp:               # the same with the correction's residual MLP: the paper's detector, zoo.fit's
      models: [ccm, ccm.seed1, ccm.seed2]   # correction. Force Comp. 0 / 0 / 10 -> 100 / 100 / 100 on session 17's
                                            # three policies (CLI, reports/cpu/experiments/2026-12-23-s18)
      overrides: [refit_thresholds=false, correction.fit=true, callbacks.correction.kind=mlp]
      name: learned re-fusion correction with its residual MLP
    texture:
      models: [ccm, ccm.seed1, ccm.seed2]
      overrides: [detection.score=consistency_texture]            # zoo.fit's detection, the paper's re-fusion
      name: "`consistency_texture` detection"
    texture_corrected:
      models: [ccm, ccm.seed1, ccm.seed2]
      overrides: [detection.score=consistency_texture, correction.fit=true, callbacks.correction.kind=ridge]
      name: "`consistency_texture` detection + learned re-fusion correction"   # zoo.fit's defaults before session 18
    texture_mlp:                 # the same with the correction's residual MLP (callbacks.correction.kind=mlp): zoo.fit's
      models: [ccm, ccm.seed1, ccm.seed2, ccm_noprior_all10, ccm_noprior_all10.seed1, ccm_noprior_all10.seed2]   # defaults. Force Comp. 90 / 100 / 100 on session 17's three policies
                                            # (ridge: 0 / 0 / 6.7), reports/cpu/experiments/2026-12-23-s18
      overrides: [detection.score=consistency_texture, correction.fit=true, callbacks.correction.kind=mlp]
      name: "`consistency_texture` detection + learned re-fusion correction with its residual MLP"
  correct:                       # beyond the paper: the Table I policy on a refit above with its correction refit on the
                                 # training split plus the uncorrupted frames of its own roll-outs (zoo.rl.correct: 10
                                 # per compensated condition, task seeds 400000+), rows "+ correction refit on its
                                 # closed-loop frames"; force Comp. 0 -> 66.7 on ccm.seed1, 100 -> 100 on the others
                                 # (reports/cpu/experiments/2026-12-19-s15), but 0 -> 0 for ccm.seed1's second SAC
                                 # seed (experiments/2026-12-20-s16). 4-7 min a policy (roll-outs + refit) here
    models: [ccm+texture_corrected, ccm.seed1+texture_corrected, ccm.seed2+texture_corrected]
    overrides: []                # configs/rl_correct.yaml's defaults
  pure:                          # the same budget without demos or BC (the paper's algorithm), for the curves
    models: [ccm]
    overrides: [rl.demos=false, rl.bc_weight=0, rl.init_random_frames=2000]
budget_s: 9000                   # the 2.5 h this machine allows; the report says what a longer plan costs
# expected seconds per stage of each kind on the 2-core CPU here (time-left estimate and the report's
# cost table). Measured in reports/cpu (2026-12): fits 40-115 s (before bf16, x1.7, and the extra
# model's all-drop distance), SAC 20k frames 930-1040 s, evaluation 575 s per policy at 20 trials one
# trial at a time; batched trials 0.68x (bench/README.md) at 30 trials: ~590 s.
# evaluate / generalisation / fidelity NOT yet measured at this size: the detection package's scores
# (SSIM, per-kind decoding) took ~15 s per model per 32 test samples on the loaded CPU, and evaluate
# adds the fidelity probe (the whole training split encoded per model) — estimates.
expected_s: {data: 60, fit: 120, evaluate: 900, generalisation: 300, probe: 15, rl_train: 1000, rl_evaluate: 600,
             fidelity: 400, distill: 1500, evaluate_score: 900, refit: 150,
             correct: 540}
