# python -m zoo.refit run=<zoo.fit run dir> detection.score=sensor callbacks.thresholds.mode=roc hydra.run.dir=OUT
# A copy of the run's checkpoint at OUT/checkpoints/last.ckpt with its detection thresholds refit
# (ThresholdCallback: clean statistics on the training split, thresholds on the validation split)
# under another score or threshold mode; the weights are unchanged, so policies trained on the run
# still act on it (zoo.rl.evaluate representation=OUT).
defaults:
  - hydra: default
  - data: default
  - callbacks: default
  - _self_

run: ???
detection:
  score: fused         # zoo/models/detection/scores.py: SCORES
refit_thresholds: true  # false: keep the run's thresholds (e.g. to add only the correction below)
correction:            # the learned re-fusion correction (zoo/models/correction.py; beyond the paper)
  fit: false           # true: fit it on the clean training split (ridge λ: callbacks.correction.lam)
out_dir: ${hydra:runtime.output_dir}
run_dir: ${out_dir}     # what configs/callbacks interpolates (only its thresholds entry is used here)
output_root: runs/refit   # without hydra.run.dir=…: the run directory is <output_root>/<date>_<time> (configs/hydra)
threads: 1
