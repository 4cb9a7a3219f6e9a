rl:
  name: cpu
  total_frames: 20000
  frames_per_batch: 100
  init_random_frames: 0
  num_envs: 1
  demos: true
  demo_only_expert: true
  demo_splits:
  - train
  demo_ratio: 0.5
  bc_weight: 10.0
  data_dir: null
  demo_bad_data: refuse
  modality_dropout: 0.0
  dropout_modalities: null
  batch_size: 256
  utd: 1.0
  buffer_size: 100000
  lr: 0.0003
  fused_adam: null
  qvalue_vmap: null
  compile_update: false
  precision: 32-true
  gamma: 0.99
  tau: 0.005
  alpha_init: 0.2
  hidden: 256
  layers: 2
  critic_layer_norm: true
  state_norm: none
  state_norm_floor: 1.0e-06
  state_clip: 10.0
  mode: normal
  corrupt: null
  eval_every: 2500
  eval_episodes: 10
  val_seed: 200000
  keep_best: true
  checkpoint_every: 2500
  eval_trials: 30
  eval_seed: 100000
  eval_stochastic: true
  eval_batch: 10
  eval_workers: 1
  env:
    horizon: 200
    render_quality: fast
    hole_range: 0.0
policies:
- runs/reproduce/cpu_s27/rl/ccm_noprior_all10.seed4-seed0/checkpoints/last.pt
representation: null
conditions:
- normal
out_dir: ${hydra:runtime.output_dir}
output_root: runs/rl_eval
progress: false
threads: 1
