# @package _global_
# debug=overfit: train on the same 2 batches for 20 epochs (losses must go down).
trainer:
  max_epochs: 20
  overfit_batches: 2
  limit_val_batches: 0
  num_sanity_val_steps: 0
  log_every_n_steps: 1
