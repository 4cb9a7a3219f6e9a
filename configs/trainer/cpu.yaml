_target_: lightning.pytorch.Trainer
accelerator: cpu
devices: 1
max_epochs: 75
log_every_n_steps: 10
default_root_dir: ${run_dir}
enable_model_summary: false
