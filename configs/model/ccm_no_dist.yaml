# CCM No Dist: self-supervised + reconstruction, no latent-distance loss.
defaults:
  - ccm
  - _self_
name: ccm_no_dist
weights: {distance: 0.0}
