# The paper's protocol: pure SAC (no demos), 750k steps, horizon 200, 3 seeds, 50 trials per
# condition. ~10 h per seed on this 2-core CPU (≈ 26 frames/s, bench/README.md); run the seeds with
#   python -m zoo.rl.train -m rl=paper run=RUN seed=0,1,2
defaults:
  - cpu
  - _self_
name: paper
total_frames: 750000
frames_per_batch: 1000
init_random_frames: 10000
demos: false
bc_weight: 0.0
buffer_size: 1000000
critic_layer_norm: false
state_norm: none             # none: the networks read z as it is (the paper) | whiten: PCA-whitened with
                             # statistics of the clean demo latents (beyond the paper; zoo/rl/sac.py StateWhitening)
state_norm_floor: 1.0e-6     # whiten: eigenvalues below floor x the largest are raised to it
state_clip: 10.0             # whiten: the whitened state is clamped to +-state_clip
eval_every: 25000
eval_episodes: 10
keep_best: false             # the paper reports its final policies
checkpoint_every: 25000
eval_trials: 50
seeds: [0, 1, 2]
