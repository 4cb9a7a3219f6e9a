# python -m zoo.collect data.dir=… episodes=… seed=… noise=…
# Defaults are the embedded default dataset of the data config.
defaults:
  - hydra: default
  - data: default
  - _self_

episodes: ${data.default_collection.episodes}
seed: ${data.default_collection.seed}
noise: ${data.default_collection.noise}
explore:      # leaf by leaf, so that e.g. explore.burst_prob=0.1 overrides one value
  random_episode_fraction: ${data.default_collection.explore.random_episode_fraction}
  burst_prob: ${data.default_collection.explore.burst_prob}
  burst_len: ${data.default_collection.explore.burst_len}
  rim_probe_fraction: ${data.default_collection.explore.rim_probe_fraction}
  rim_probe_offset: ${data.default_collection.explore.rim_probe_offset}
  rim_probe_steps: ${data.default_collection.explore.rim_probe_steps}
env:          # PegInsertionEnv arguments; add others with +env.<name>=…
  render_quality: ${data.default_collection.env.render_quality}
  horizon: ${data.default_collection.env.horizon}
progress: true
workers: ${data.collect_workers}   # processes running episodes (auto: one per CPU core); the file does not depend on it
output_root: ${data.dir}/.collect_logs   # without hydra.run.dir=…: the run directory is <output_root>/<date>_<time> (configs/hydra)
