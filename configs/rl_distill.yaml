# python -m zoo.rl.distill policy=<zoo.rl.train run dir> hydra.run.dir=OUT
# Beyond the paper: the policy fine-tuned so that its deterministic action on the states it meets
# under a corrupted sensor equals its action on the clean z (zoo/rl/distill.py). OUT holds a policy
# for zoo.rl.evaluate (same representation, same thresholds) and summary.json.
defaults:
  - hydra: default
  - _self_

policy: ???
# null: the policy's own representation. A run dir / .ckpt: the same weights (checked: refused otherwise)
# refit by zoo.refit (other detection thresholds, a learned correction): the distilled policy acts there
representation: null
data_dir: null               # null: the representation's own dataset (its training config)
out_dir: ${hydra:runtime.output_dir}
output_root: runs/rl_distill   # without hydra.run.dir=…: the run directory is <output_root>/<date>_<time> (configs/hydra)
threads: 1
resume: true                 # OUT finished with the same policy and settings: return its summary, redo nothing
distill:
  inputs: [drop, compensated]  # drop: z′(−m) for every m; compensated: detect→reject→correct of a corrupted input
  steps: 20000                 # Adam steps on the actor network (3000 at lr 1e-4, keep 1: underfit, Normal 90 → 70%)
  batch: 256                   # training states per step (each with every input kind)
  lr: 3.0e-4
  keep_weight: 5.0             # weight of keeping the clean-z action unchanged
  stride: 1                    # every stride-th frame of every episode
  encode_batch: 64
  seed: 0                      # corruption draws and minibatches
  bad_data: refuse             # refuse | drop: non-finite or out-of-range dataset values
  states: null                 # a zoo.rl.distill run dir: reuse its encoded states (same representation/inputs/stride/seed)
  init: null                   # a zoo.rl.distill run dir of the same policy: start from its actor (then steps: 0 skips the offline part)
  # closed-loop (DAgger-style) rounds after the offline fine-tuning (zoo/rl/distill.py); 0: offline only
  rounds: 0
  round_conditions: [normal, rgb_comp, depth_comp, force_comp]  # zoo.rl.evaluate conditions the actor is rolled out in
  round_trials: 10             # trials per condition and round
  round_seed: 300000           # task seeds round_seed + 1000·round + i (Table I: 100000 + i, validation 200000 + i)
  round_batch: 10              # trials in lockstep (memory: ~0.25 GB each)
  round_steps: 5000            # Adam steps after each round, on training states + every visited state so far
  visited_weight: 1.0          # weight of the visited states' loss
  keep_best: true              # with rounds: one more roll-out measures the last actor; keep the actor of the
                               # best round (mean success over round_conditions, on the rounds' seeds)
