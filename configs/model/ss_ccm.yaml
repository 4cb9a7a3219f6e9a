# SS CCM: self-supervised + latent distance (no decoders). It cannot reconstruct, so corruption
# detection uses the Recon CCM checkpoint named here (python -m zoo.fit model=ss_ccm
# model.detector_checkpoint=runs/.../checkpoints/last.ckpt).
defaults:
  - ccm
  - _self_
name: ss_ccm
reconstruction: false
detector_checkpoint: null
weights: {rgb: 0.0, rgb_masked: 0.0, depth: 0.0, depth_masked: 0.0, force: 0.0}
