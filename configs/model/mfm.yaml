# MFM (Tsai et al., ICLR 2019): factorized Wasserstein autoencoder. Discriminative code = fused
# mean of the encoders' experts (by the configured fusion) -> self-supervised heads, policy state;
# generative code per modality; decoders from [disc, gen_m]; MMD to N(0, I); one inference
# network per missing modality regressing the full-modality codes.
name: mfm
family: mfm                 # zoo.models.mfm.lightning_module.MFMLightningModule
latent_dim: 128
gen_dim: 64
inference_hidden: 384
weights:
  rgb: 1.0
  rgb_masked: 1.0
  depth: 1.0
  depth_masked: 1.0
  force: 1.0
  flow: 10.0
  flow_mask: 1.0
  contact: 1.0
  paired: 0.5
  unpaired: 0.5
  ee: 1.0
  mmd: 1.0                  # sum over codes of MMD(code, N(0, I)), kernel exp(-||x-y||^2/dim)
  inference: 1.0            # MSE of each missing-modality network to the (detached) full codes
