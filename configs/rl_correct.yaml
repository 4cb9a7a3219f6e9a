# python -m zoo.rl.correct policy=<zoo.rl.train run dir> [representation=<zoo.refit run>] hydra.run.dir=OUT
# Beyond the paper: the learned re-fusion correction refit on the training split plus the uncorrupted
# frames the policy meets in closed loop (zoo/rl/correct.py). OUT/checkpoints/last.ckpt is the same
# weights and thresholds with that correction: zoo.rl.evaluate policies=[RUN] representation=OUT.
defaults:
  - hydra: default
  - _self_

policy: ???
# null: the policy's own representation. A run dir / .ckpt: the same weights (checked: refused otherwise)
# refit by zoo.refit, e.g. with zoo.fit's defaults (consistency_texture detection + a first correction)
representation: null
data_dir: null               # null: the representation's own dataset (its training config)
out_dir: ${hydra:runtime.output_dir}
output_root: runs/rl_correct   # without hydra.run.dir=…: the run directory is <output_root>/<date>_<time> (configs/hydra)
threads: 1
correct:
  conditions: [rgb_comp, depth_comp, force_comp]   # zoo.rl.evaluate conditions the policy is rolled out in
  trials: 10                 # per condition
  seed: 400000               # task seeds seed + 1000·c + i: none of Table I's, validation's or distillation's
  batch: 10                  # trials in lockstep
  lam: null                  # null: the checkpoint's own ridge λ (1.0 when it has none)
  kind: null                 # null: the checkpoint's own correction kind (ridge when it has none) | ridge | mlp
  mlp: null                  # kind=mlp: settings over zoo.models.correction.MLP_DEFAULTS
  frames_from: []            # earlier zoo.rl.correct run dirs: their frames.pt too (DAgger's aggregation)
