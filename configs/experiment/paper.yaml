# @package _global_
# The paper's representation-learning hyperparameters: Adam lr 1e-4, betas (0.9, 0.999),
# 75 epochs, batch 64.
optimizer:
  lr: 1.0e-4
  betas: [0.9, 0.999]
trainer:
  max_epochs: 75
data:
  batch_size: 64
