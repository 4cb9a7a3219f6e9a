"""The sections of a reproduction's ``REPORT.md`` (:func:`zoo.report.write_report` puts them together).

* :mod:`zoo.reporting.setup` — profile, machine, versions, the profile's cuts and expected cost;
* :mod:`zoo.reporting.rl` — Table I and the SAC learning curves;
* :mod:`zoo.reporting.detection` — Table II, Fig. 3(b), PoE vs concat, held-out corruption kinds;
* :mod:`zoo.reporting.offline` — compensation fidelity, linear probe, offline predictors vs Table I;
* :mod:`zoo.reporting.common` — margins, modality names, formatting, Spearman's ρ, figures.

Each section is ``<name>_section(rep, recs, …) -> list[str]`` (markdown lines) of a
:class:`zoo.reproduce.Reproduction` ``rep`` and its stage records ``recs``.
"""
