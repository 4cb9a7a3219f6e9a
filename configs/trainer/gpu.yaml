defaults:
  - cpu
  - _self_
accelerator: gpu
devices: 1
precision: bf16-mixed   # autocast in the training step only (zoo/precision.py); 32-true to turn off
