# @package _global_
# The CPU default: a few minutes on 2 CPU cores. 2 epochs over the whole training split
# (embedded default data: ~3800 training samples, 120 batches of 32, ~70 s an epoch for CCM on
# 2 cores, measured) and the whole validation split each epoch; lr 3e-4 so such a short run
# visibly moves the losses. Same model as the paper; experiment=paper for its schedule.
optimizer:
  lr: 3.0e-4
trainer:
  max_epochs: 2
  num_sanity_val_steps: 0
data:
  batch_size: 32
