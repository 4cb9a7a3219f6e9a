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
eval_every: 25000
eval_episodes: 10
keep_best: false             # the paper reports its final policies
checkpoint_every: 25000
eval_trials: 50
seeds: [0, 1, 2]
