# The one DataModule every model trains on (zoo.datamodules.PegInsertionDataModule).
# `data.dir` selects the dataset directory (every *.h5 in it is read). When it holds no dataset,
# the embedded default below is collected there first (about 2 minutes on 2 CPU cores, one
# collection process per core: data.collect_workers).
_target_: zoo.datamodules.PegInsertionDataModule
dir: data/default
batch_size: 64
num_workers: 0
split_fractions: [0.6, 0.2, 0.2]   # train / val / test, by episode (val and test: 16 episodes, ~2k samples each)
split_seed: 0
contact_fraction: 0.5               # share of contact samples in each training epoch (weighted sampling)
unpaired_min_distance: 0.06         # metres between end-effectors of a sample and its unpaired partner
collect_if_empty: true
collect_workers: auto               # processes collecting the embedded default (auto: one per CPU core); same file for any count
bad_data: refuse                    # refuse | drop: an episode with NaN/Inf or out-of-range sensors is refused
                                    # (one line: file, episode, array, count) or its bad frames dropped (and counted)
default_collection:                 # the embedded default dataset
  episodes: 80
  seed: 0
  noise: 0.03
  explore:
    random_episode_fraction: 0.1
    burst_prob: 0.02
    burst_len: [3, 10]
    rim_probe_fraction: 0.4
    rim_probe_offset: [0.002, 0.005]
    rim_probe_steps: [5, 20]
  env:
    render_quality: fast
    horizon: 200
    hole_range: 0.0                 # fixed hole (see docs/environment.md, "Why a fixed hole")
