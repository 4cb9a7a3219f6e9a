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
# detection.score: what the OOD detector thresholds (zoo/models/detection/scores.py: SCORES).
# Default `consistency_texture` (beyond the paper): each image against memories of clean training
# frames, per location (novelty), with the end effector where proprioception puts it (pose: a stale
# frame) and in its fine detail against those same frames (texture: noise, dead pixels, speckle,
# compression, blur), no image decoding; force readings against the clean readings, its fused-z
# error, max - min and step-to-step roughness. Selected on the validation split (reports/cpu/
# experiments/2026-12-15-s11); on the reproduction's three CCM fits, ROC thresholds: test AUROC
# depth / rgb / force 1.000 / 0.999 / 1.000 (the paper's `fused` on the same fits: 0.906-0.931 /
# 0.914-0.926 / 0.834-0.862), the right modality rejected 0.989 / 0.993 / 1.000, clean false
# rejections 2.5-2.7% under the old 4096-frame memory cap, 0.4-0.6% with every frame (the default since session 20,
# reports/cpu/experiments/2026-12-24-s20; `consistency`, the default before: 3.1-3.3%; its in-loop Image / Depth / Force
# Comp. 100 / 100 / 100 with the whitened + distilled policies, against 98.9 / 100 / 97.8 for
# `fused`). `fused` is the paper's reconstruction error from the fused z: the reproduction's paper
# rows fit under it (configs/profile/*: fit_overrides). With conformal thresholds (max split)
# `consistency` rejected no corrupted image: a few clean frames of unseen episodes are as far from the
# memory as a box is (bonferroni, the split's default now, does). `crossmodal` scored higher AUROC than
# `fused` offline but worse in the loop (reports/cpu/experiments/2026-12-14: Comp. 86.7 / 26.7 / 23.3
# vs 90 / 36.7 / 86.7): a corrupted expert still fused into z'(-m) spoils the others' leave-one-out
# predictions, and a clean modality gets the blame.
# With the learned re-fusion correction (configs/callbacks: correction, fitted after training too), the
# reproduction's plain-SAC CCM policies, unchanged, insert 96.7 / 97.8 / 52.2% with the image / depth /
# force compensated (3 fits); `consistency_texture` with the paper's re-fusion alone: 41.1 / 0 / 0; `fused`
# with the correction: 74.4 / 72.2 / 55.6 (reports/cpu/experiments/2026-12-15-s12).
detection:
  score: consistency_texture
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
