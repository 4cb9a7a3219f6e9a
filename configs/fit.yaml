# python -m zoo.fit model=<ccm|recon_ccm|ss_ccm|ccm_no_dist|ccm_no_force|mfm> fusion=<poe|concat>
#   experiment=paper   the paper's hyperparameters (Adam 1e-4, betas (0.9, 0.999), 75 epochs, batch 64)
#   (default)          experiment=cpu: a few minutes on 2 CPU cores (see configs/experiment/cpu.yaml)
#   trainer=gpu|ddp    one GPU | Lightning DDP (all GPUs, trainer.num_nodes=N for several nodes)
#   hydra.run.dir=DIR  run directory; checkpoint DIR/checkpoints/last.ckpt; rerunning with the
#                      same DIR resumes from it (resume=false starts over)
#   data.dir=DIR       dataset directory
defaults:
  - hydra: default
  - data: default
  - model: ccm
  - fusion: poe
  - trainer: cpu
  - callbacks: default
  - logger: tensorboard
  - _self_
  - experiment: cpu
  - debug: null

seed: 0
# detection.score: what the OOD detector thresholds (zoo/models/detection/scores.py: SCORES);
# `fused` is the paper's reconstruction error from the fused z, and the default: in the loop
# (reports/cpu/experiments/2026-12-14, one CCM policy, 30 trials, ROC thresholds) it gave image /
# depth / force Comp. 90 / 36.7 / 86.7% against 86.7 / 26.7 / 23.3% with `crossmodal`, whose
# leave-one-out predictions are spoilt by a corrupted expert that is still fused in (it blames
# a clean modality). `crossmodal` scores higher AUROC on force and on held-out faults offline.
# `local_novelty` (a per-location memory of clean cells plus `local`'s terms) scores AUROC
# 0.993-1.000 on the test split with 2.5-3.3% clean false rejections at conformal alpha=0.01, but in
# the loop it let mild force noise through on 2 of 3 fits (Force Comp. 53.3 / 90 vs 96.7 / 96.7;
# reports/cpu/experiments/2026-12-15-s9).
detection:
  score: fused
# TensorBoard: one root for every model, one run per (model, fusion, seed)
run_name: ${model.name}-${fusion.name}-seed${seed}
tb_root: runs/tb
run_dir: ${hydra:runtime.output_dir}
output_root: runs/fit/${run_name}   # without hydra.run.dir=…: the run directory is <output_root>/<date>_<time> (configs/hydra)
resume: true
print_parameters: true

optimizer:
  _target_: torch.optim.Adam
  _partial_: true
  lr: 1.0e-4
  betas: [0.9, 0.999]
  weight_decay: 0.0
