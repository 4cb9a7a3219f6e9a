_target_: lightning.pytorch.Trainer
accelerator: cpu
devices: 1
max_epochs: 75
log_every_n_steps: 10
default_root_dir: ${run_dir}
enable_model_summary: false
# auto: bf16-mixed where the CPU has bf16 matrix units (amx_bf16 / avx512_bf16) and a probe of the
# model's training step measures it ≥ 10 % faster, else 32-true (zoo/precision.py); autocast in
# the training step only. 32-true | bf16-mixed force one.
precision: auto
