# python -m zoo.rl.train run=<representation run dir> seed=0 rl.total_frames=15000 hydra.run.dir=OUT
#   rl=cpu (default)   demo-seeded SAC sized for a 2-core CPU (see configs/rl/cpu.yaml)
#   rl=paper           pure SAC, 750k steps (the paper); seeds: -m seed=0,1,2
#   rl.num_envs=N      N environments in ParallelEnv worker processes
#   rl.demos=false     pure SAC
# OUT/checkpoints/last.pt is written every rl.checkpoint_every frames; rerunning with the same OUT
# resumes from it (resume=false starts over). TensorBoard: ${tb_root}/${run_name}.
defaults:
  - hydra: default
  - rl: cpu
  - _self_

run: ???
seed: 0
run_name: rl-${rl.name}-seed${seed}
tb_root: runs/tb
out_dir: ${hydra:runtime.output_dir}
output_root: runs/rl/${run_name}   # without hydra.run.dir=…: the run directory is <output_root>/<date>_<time> (configs/hydra)
resume: true
progress: true
threads: 1                   # torch threads (null: torch default). 1 measured fastest on the shared 2-core CPU:
                             # 2 threads oversubscribed by other jobs ran the encoder up to ~10x slower
