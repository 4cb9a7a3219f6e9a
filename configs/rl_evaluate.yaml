# python -m zoo.rl.evaluate policies=[OUT1,OUT2,...] rl.eval_trials=N hydra.run.dir=E
# Writes E/success.md, E/success.csv, E/success.png: Table I of the paper (Normal; corrupted
# image / depth / force, each Compensated and Not Compensated), mean ± std over the policies that
# share a representation (seeds), the paper's CCM numbers beside.
defaults:
  - hydra: default
  - rl: cpu
  - _self_

policies: ???
# null: each policy's own representation checkpoint. A run dir / .ckpt: evaluate every policy on it
# instead — the same weights (checked: refused otherwise) with, e.g., detection thresholds refit
representation: null
conditions: [normal, rgb_comp, rgb_uncomp, depth_comp, depth_uncomp, force_comp, force_uncomp]
out_dir: ${hydra:runtime.output_dir}
output_root: runs/rl_eval   # without hydra.run.dir=…: the run directory is <output_root>/<date>_<time> (configs/hydra)
progress: true
threads: 1                   # torch threads (see rl_train.yaml)
