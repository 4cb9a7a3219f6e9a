# Checkpoints: ${run_dir}/checkpoints/last.ckpt only (save_top_k: 0), written every
# `every_n_train_steps` optimiser steps. With that set, Lightning 2.6 writes nothing else at an epoch
# end (save_on_train_epoch_end only re-saves last.ckpt when the epoch ended on such a step), and at
# the end of fit only if no checkpoint was written yet. zoo.fit then re-saves last.ckpt itself after
# the OOD thresholds are fitted (below): the final weights with the thresholds. An interrupted run
# (Ctrl-C, kill -9) resumes from the latest last.ckpt, losing up to N-1 steps, when rerun with the
# same hydra.run.dir.
model_checkpoint:
  _target_: lightning.pytorch.callbacks.ModelCheckpoint
  dirpath: ${run_dir}/checkpoints
  filename: epoch{epoch:03d}
  auto_insert_metric_name: false
  save_last: true
  save_top_k: 0
  every_n_train_steps: 20
  save_on_train_epoch_end: true
# Training stops at the first non-finite loss or gradient (one line naming the step and the loss
# term), before the optimiser step: no checkpoint ever holds NaN weights (zoo/models/finite_guard.py).
finite_guard:
  _target_: zoo.models.finite_guard.FiniteGuard
  check_gradients: true
lr_monitor:
  _target_: lightning.pytorch.callbacks.LearningRateMonitor
  logging_interval: epoch
# OOD thresholds fitted after training (zoo.models.detection.ThresholdCallback) into the model's
# NaN-initialised buffers; zoo.fit re-saves last.ckpt afterwards so they travel in the checkpoint.
#   score           what is thresholded: ${detection.score} (configs/fit.yaml; zoo/models/detection/scores.py)
#   mode: conformal a false-alarm bound: P(a clean sample has any modality rejected) <= alpha, from
#                   clean validation frames strided across its episodes (split: max | bonferroni)
#   mode: roc       per-modality Youden-J threshold on the validation ROC (clean vs the paper's corruptions)
#   mode: quantile  label-free: the `quantile` of clean validation scores (no corruption kind needed)
# Default roc: the paper's protocol ("the thresholds with the best AUROC performance ... in the
# validation dataset"). Measured 2026-12-14 on a 2-epoch CCM (reports/cpu/experiments/2026-12-14):
# conformal α=0.01 kept clean false rejections at 0.4% but rejected the corrupted image/depth on
# 1-8% of corrupted samples (Comp. ≈ Not Comp. in the loop); roc rejected the right modality on
# ~80% with 37-46% clean false rejections, and its policy reached 90% with the image corrupted.
thresholds:
  _target_: zoo.models.detection.ThresholdCallback
  score: ${detection.score}
  mode: roc
  alpha: 0.01
  split: bonferroni   # alpha/3 per modality. `max` (one threshold on the max of the normalised scores) let one
                      # modality's clean tail set every threshold: under `consistency` the image scores saturate
                      # below it and no corrupted image was rejected (reports/cpu/experiments/2026-12-15-s10)
  calibration_frames: 1024  # clean validation frames (strided across episodes) the thresholds are fitted on
  memory_frames: null  # scores reading the clean memory (novelty, pose, texture): every clean training frame of the
                       # memory episodes (4908 on the default dataset); N: at most N, strided across episodes. The
                       # cap of 4096 (the default until session 20) kept every 2nd frame (2454), and the arm poses of
                       # an unseen test episode fell between them: clean false rejections 2.1-2.7% on the three CCM
                       # fits and make demo's, 0.4-0.6% with every frame, right modality 0.98 / 0.98 / 1.00
                       # (reports/cpu/experiments/2026-12-24-s19, -s20). The checkpoint grows from 75 to 80 MB
  quantile: 0.99
  kinds: null          # all of zoo.corruptions.KINDS (the paper's; logged AUROC, and the roc mode's labels)
  seed: 0
  max_frames: 640      # clean training frames for the statistics; clean (roc, quantile) and corrupted validation
                       # frames. Frames, not batches: as batches (10 until session 20) a fit at experiment=cpu's
                       # batch 32 read half the frames a zoo.refit of it (batch 64) did, and fitted other
                       # thresholds on the same weights (make demo's rgb 0.60 against 0.79; reports/cpu/
                       # experiments/2026-12-24-s20)
# The learned re-fusion correction (zoo/models/correction.py, beyond the paper) fitted after training on the
# clean training split, saved with the thresholds: compensate then hands a policy z′(−m) mapped onto the clean
# z. `callbacks.correction=null`: the paper's re-fusion alone (the reproduction's paper rows).
correction:
  _target_: zoo.models.correction.CorrectionCallback
  lam: 1.0             # ridge λ on standardised features (selected on validation, reports/cpu/experiments/2026-12-15-s12)
  kind: mlp            # mlp: the ridge plus an MLP fitted to its residual (zoo/models/correction.py) | ridge: the
                       # ridge alone (the default before session 18). On 5 plain-SAC policies over 2 CCM fits,
                       # with consistency_texture detection, Force Comp. 92.0% mean against 1.3% for the ridge, Image /
                       # Depth Comp. 89.3 / 96.0 against 93.3 / 94.7 (reports/cpu/experiments/2026-12-23-s18);
                       # the fit takes ~1.5 min more here (3 x 3000 AdamW steps on the training split)
  mlp: null            # mlp settings over zoo.models.correction.MLP_DEFAULTS (hidden, steps, epochs, batch, lr, weight_decay, seed)
