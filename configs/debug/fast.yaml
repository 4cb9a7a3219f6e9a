# @package _global_
# debug=fast: 2 training and 1 validation batch, no logger writes beyond the run dir.
trainer:
  max_epochs: 1
  limit_train_batches: 2
  limit_val_batches: 1
  num_sanity_val_steps: 0
  log_every_n_steps: 1
# one validation batch is too few frames for conformal thresholds at alpha = 0.01 (99 needed)
callbacks:
  thresholds:
    mode: quantile
