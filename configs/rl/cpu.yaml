# CPU default: demo-seeded SAC with a behaviour-cloning term (NOT the paper's pure SAC), sized for
# a 2-core CPU. The replay buffer is seeded with the dataset's expert transitions (encoded by the
# same frozen model, rewards recomputed); every update batch is half demos, half online data, and
# the actor loss adds bc_weight x the squared error to the expert's action on the demo half.
# Expected wall time on the 2-core CPU here: ~11 min for 20k frames (~30 frames/s incl. updates, 1 thread).
name: cpu
total_frames: 20000
frames_per_batch: 100
init_random_frames: 0        # demos replace the random warm-up
num_envs: 1                  # >1: ParallelEnv worker processes (little gain on 2 cores)
demos: true
demo_only_expert: true       # keep steps whose action is the scripted expert's
demo_splits: [train]
demo_ratio: 0.5              # share of each batch drawn from the demos
bc_weight: 10.0              # + bc_weight * ||pi_det(s_demo) - a_demo||^2 on the demo half of each batch
                             # (demo-regularised actor, Nair et al. 2018; 0: plain SAC actor loss)
data_dir: null               # null: the representation's data.dir
demo_bad_data: refuse        # a demo episode with non-finite/out-of-range values: refuse (one line) | drop (reported)
modality_dropout: 0.0        # beyond the paper: share of transitions (online and demo) also stored with
                             # z' for one dropped modality (same one at t and t+1); 0: off (the paper)
dropout_modalities: null     # modalities to drop (null: every modality the model detects)
batch_size: 256
utd: 1.0                     # gradient updates per collected frame
buffer_size: 100000
lr: 3.0e-4
fused_adam: null             # torch's fused Adam for actor/critics/alpha (null: zoo.rl.sac.FUSED_ADAM = on,
                             # 1.00-1.11x the for-loop Adam here, bench/README.md)
qvalue_vmap: null            # the twin critics as one vmap call (true) or one after the other (false; null:
                             # zoo.rl.sac.QVALUE_VMAP = false, x1.08-1.14 updates/s here, bench/README.md)
compile_update: false        # torch.compile the SAC loss forward (slower on this CPU, bench/README.md)
precision: 32-true           # the SAC loss forward in float32 | bf16-mixed (bf16 autocast: x1.60 updates/s with
                             # avx512_bf16, x0.10 without bf16 units, bench/README.md; off: not measured in closed loop)
device: cpu                  # the SAC networks, their updates and the replay buffer: cpu | cuda | cuda:<index>
                             # (the envs and the frozen representation stay on the CPU; states and actions are
                             # moved by the collector; checkpoints load on a CPU-only machine either way)
gamma: 0.99
tau: 0.005
alpha_init: 0.2
hidden: 256
layers: 2
critic_layer_norm: true
state_norm: none             # none: the networks read z as it is (the paper) | whiten: PCA-whitened with
                             # statistics of the clean demo latents (beyond the paper; zoo/rl/sac.py StateWhitening)
state_norm_floor: 1.0e-6     # whiten: eigenvalues below floor x the largest are raised to it
state_clip: 10.0             # whiten: the whitened state is clamped to +-state_clip
mode: normal                 # training inputs: normal | compensated | uncompensated
corrupt: null
eval_every: 2500             # frames between deterministic evaluations (0: off)
eval_episodes: 10            # validation episodes per evaluation (task seeds val_seed + i)
val_seed: 200000             # training-time evaluations: disjoint from the test episodes (eval_seed + i)
keep_best: true              # beyond the paper (silent on it): also keep the actor of the best evaluation
                             # (success, then return) as checkpoints/best.pt; zoo.rl.evaluate / distill act
                             # from it. Why: at 20k frames the last iterate swings 0-100% between evaluations
actor_ema: 0.0               # beyond the paper: > 0 also keeps an exponential moving average of the actor's weights
                             # (this decay per gradient step; 0.999: ~1k steps), evaluated beside the online actor at
                             # each evaluation, and keep_best picks from both (zoo.rl.train.make_actor_ema); the run
                             # collects and trains exactly as without it. 0: off (the paper)
checkpoint_every: 2500
eval_trials: 10              # python -m zoo.rl.evaluate: trials per condition
eval_seed: 100000            # evaluation episodes use task seeds eval_seed + i
eval_stochastic: null        # sample actions instead of the policy's mode (the paper is silent). zoo.rl.train: true makes
                             # its validation evaluations sample too (seeded, outside the training's RNG stream), so
                             # keep_best selects under the mode Table I will use; null/false: the mode. zoo.rl.evaluate:
                             # true / false for every policy; null: each policy's own value (false: its mode)
eval_batch: 10               # python -m zoo.rl.evaluate: trials run in lockstep, one batched model call
                             # per step (null: all trials of a condition at once). Results depend on it
                             # only through float rounding (tests/rl/test_eval_batch.py), which a contact
                             # episode can amplify (25 vs 28 of 30 measured); memory does: each env holds a renderer,
                             # 30 at once took 7.6 GB RSS here, and three such evaluations ran a 24 GiB
                             # machine out of memory (2026-12-15)
eval_workers: 1              # python -m zoo.rl.evaluate: processes the chunks of eval_batch trials are spread over
                             # (spawned; each steps its own environments, ~0.25 GB per env). Changes no result:
                             # a trial depends on its chunk, not on the process (tests/rl/test_eval_batch.py)
env:                         # PegInsertionEnv arguments of the training/evaluation env
  horizon: 200
  render_quality: fast
  hole_range: 0.0            # fixed hole, as in the embedded default dataset
