# python -m zoo.evaluate runs=[DIR,...] data.dir=DIR hydra.run.dir=OUT
#   runs=[...]      run directories of `python -m zoo.fit` (each holds checkpoints/last.ckpt)
#   split=test      DataModule split to evaluate on (test | val | train)
#   max_batches=N   stop after N batches of the split (null: the whole split)
#   stride=K        every K-th sample of the split (every episode still represented)
#   kinds=null      corruption kinds (null: all of zoo.corruptions.KINDS; or e.g. {rgb: [lighting]})
#   tb=true         also write the figures and scalars to TensorBoard at OUT/tb
#   detection.score=NAME   refuse checkpoints whose thresholds were fitted under another score
#   bootstrap=N     episode-bootstrap replicates behind each AUROC's 95% interval
#   fidelity=true   the compensation-fidelity table (zoo/fidelity.py) into OUT/fidelity.md
#   policies=[...]  zoo.rl.train run dirs: their action change under each condition (matched to
#                   the representation each was trained on)
# Writes OUT/evaluation.md, OUT/evaluation.csv, OUT/roc_<modality>.png, OUT/latent_distance.png.
defaults:
  - hydra: default
  - data: default
  - _self_

runs: ???
split: test
seed: 0
max_batches: null
stride: 1            # every stride-th sample of the split (every episode kept; >1 for a faster look)
kinds: null
tb: true
detection:
  score: null          # the detection.score the checkpoints must have been fitted under (null: their own)
bootstrap: 1000        # episode-bootstrap replicates for each AUROC's 95% interval (0: none)
fidelity: true
policies: []
# evaluate with each checkpoint's own (training-split) sensor normalisation statistics
use_checkpoint_normalizer: true
out_dir: ${hydra:runtime.output_dir}
output_root: runs/evaluate   # without hydra.run.dir=…: the run directory is <output_root>/<date>_<time> (configs/hydra)
