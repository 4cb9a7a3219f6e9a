# One root for all models: tensorboard --logdir runs/tb overlays every (model, fusion, seed).
tensorboard:
  _target_: lightning.pytorch.loggers.TensorBoardLogger
  save_dir: ${tb_root}
  name: ${run_name}
  default_hp_metric: false
