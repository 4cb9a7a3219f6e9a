# Recon CCM: reconstruction + latent distance (no self-supervised heads).
defaults:
  - ccm
  - _self_
name: recon_ccm
self_supervised: false
weights: {flow: 0.0, flow_mask: 0.0, contact: 0.0, paired: 0.0, unpaired: 0.0, ee: 0.0}
