# Lightning DDP: every visible GPU of every node (trainer.num_nodes=N); gloo on CPU
# (trainer.accelerator=cpu trainer.devices=2). data.batch_size is per process.
defaults:
  - cpu
  - _self_
accelerator: auto
devices: auto
num_nodes: 1
strategy: ddp
sync_batchnorm: false
