"""The pieces of ``python -m zoo.reproduce`` (:mod:`zoo.reproduce`: the plan and the CLI, which
re-exports every name below).

* :mod:`zoo.reproduction.profile` — the profile's representations and policies: :class:`Label`,
  :class:`Policy`, :func:`parse_label`, :func:`model_labels`, :func:`extra_models`;
* :mod:`zoo.reproduction.stages` — what each stage runs (:class:`StageRunner`) and the threshold
  refit of the generalisation stage (:func:`refit_thresholds`).
"""
