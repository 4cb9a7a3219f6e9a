# CCM (Lee et al., ICRA 2021): reconstruction + self-supervised + KL (ELBO) + latent distance.
# Loss weights: predecessor code for the self-supervised terms and KL, 1 for the others.
name: ccm
family: ccm                 # LightningModule: zoo.models.ccm.lightning_module.CCMLightningModule
latent_dim: 128
reconstruction: true        # RGB/depth (full + robot-mask heads) and force (Fx, Fy, Fz) decoders
self_supervised: true       # flow (+mask), contact-next, ee-next, pairing heads
zero_force: false           # ccm_no_force: force input zeroed everywhere (training and encode)
drop_choices: [rgb, depth, force]   # z' drops one of these at random each step
detector_checkpoint: null   # ss_ccm: Recon CCM checkpoint used for corruption detection
weights:
  rgb: 1.0                  # MSE, whole image
  rgb_masked: 1.0           # MSE inside the dataset-wide robot mask (second head)
  depth: 1.0
  depth_masked: 1.0
  force: 1.0                # MSE on Fx, Fy, Fz
  flow: 10.0                # end-point error of the action-conditional flow
  flow_mask: 1.0            # BCE
  contact: 1.0              # BCE, contact at t+1
  paired: 0.5               # BCE, paired sample -> 1
  unpaired: 0.5             # BCE, force/proprio from another episode (>= 6 cm away) -> 0
  ee: 1.0                   # MSE, next end-effector position
  kl: 0.05                  # KL[q(z|o) || N(0, I)]; with experiment=cpu (2 epochs) it leaves z ~2.5 nats (val/kl);
                            # 0.0005 (profile=cpu's extra model ccm_kl0005 †): ~135 nats, half the image
                            # errors, image AUROC 0.91 -> 0.98 (reports/cpu/experiments/2026-12-15-s7)
  distance: 1.0             # ||E z - E z'||^2 (computed as set in `distance` below)
  crossmodal: 0.0           # reconstruction of every modality from z' (0: off, as in the paper)
distance:                   # how the latent distance is computed (zoo/models/ccm/torch_model.py)
  drops: random             # random: one modality of drop_choices per step (paper) | all: mean over every drop
  target: joint             # joint: gradients through z and z' (paper) | detached: z is a stop-gradient target
  scale: none               # none: ||z - z'||^2 (paper) | latent: divided by the batch spread of z
