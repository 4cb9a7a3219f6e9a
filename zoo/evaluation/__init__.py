"""The pieces of ``python -m zoo.evaluate`` (:mod:`zoo.evaluate`, the CLI, re-exports them all).

* :mod:`zoo.evaluation.metrics` — one model on one split: detection AUROC (with episode-bootstrap
  intervals), accuracy, false rejections and latent distances (:func:`~zoo.evaluation.metrics.evaluate_model`);
  loading a fit run to evaluate (:func:`~zoo.evaluation.metrics.load_run`);
* :mod:`zoo.evaluation.outputs` — ``evaluation.md``, ``evaluation.csv`` and the figures.
"""
