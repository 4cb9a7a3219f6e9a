# The hydra: block of every zoo CLI config (lightning-hydra-template style), picked by `- hydra: default`
# in its defaults list. A run without hydra.run.dir=… writes into <output_root>/<date>_<time>, where
# each top-level config sets its own output_root (e.g. fit.yaml: runs/fit/${run_name}). The process
# keeps its working directory, so relative paths in overrides mean what they say where typed.
run:
  dir: ${output_root}/${now:%Y-%m-%d_%H-%M-%S}
job:
  chdir: false
