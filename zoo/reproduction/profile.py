"""What a reproduction profile asks for: its fitted representations (:class:`Label`: paper
models, the fusion comparison, ``extra_models``, ``representation_seeds``) and its SAC runs
(:class:`Policy`), each checked when parsed (one :class:`~zoo.errors.ConfigError` line).

Labels: ``<model>[-<fusion>][.seed<N>]`` or ``<extra label>[.seed<N>]`` (:func:`parse_label`);
:func:`model_labels` lists a profile's fits in the order they run, :func:`extra_models` its
models beyond the paper.
"""

from __future__ import annotations

import re
from collections.abc import Mapping
from dataclasses import dataclass, field

from omegaconf import OmegaConf

from zoo.errors import ConfigError
from zoo.paper import PAPER_MODELS

__all__ = ["FUSIONS", "SAC_VARIANTS", "Label", "Policy", "extra_models", "model_labels", "parse_label", "plain"]

#: ``profile.rl.<variant>``: SAC policies trained with that section's extra ``overrides`` on its
#: ``models`` (Table I rows beyond the paper): modality-dropout replay, the whitened latent as input,
#: both together, the actor's weights averaged (``rl.actor_ema``, :func:`zoo.rl.train.make_actor_ema`),
#: and selected and evaluated with sampled actions (``rl.eval_stochastic``)
SAC_VARIANTS = ("dropout", "whiten", "whiten_dropout", "ema", "sampled")

# model names a profile may list: PAPER_MODELS (the paper's six, zoo/paper.py); ``ccm-concat`` is
# added by ``fusion_comparison``
FUSIONS = ("poe", "concat")
_EXTRA_LABEL = re.compile(r"^[a-z][a-z0-9_]*$")


@dataclass(frozen=True)
class Label:
    """A fitted representation: ``label`` = ``base`` [+ ``.seed<N>``]; ``base`` = ``name`` [+ ``-<fusion>``]."""

    label: str
    base: str                      # the label without its seed suffix: the Table I row it belongs to
    name: str                      # paper model name or extra-model label
    model: str                     # zoo model (``model=`` of zoo.fit)
    fusion: str                    # poe | concat
    seed: int | None               # None: the profile's seed
    extra: bool                    # beyond the paper (profile.extra_models)


@dataclass(frozen=True)
class Policy:
    """A policy run: ``OUT/rl/<name>``; ``variant`` "" (Table I), one of :data:`SAC_VARIANTS`
    (Table I, beyond the paper), "distill" (Table I, beyond the paper: policy ``base`` distilled
    with ``zoo.rl.distill``, no SAC), "closed_loop" (the same with closed-loop rounds, starting from
    policy ``init``'s offline distillation when given), ``<SAC variant>+distill`` /
    ``<SAC variant>+closed_loop`` (the same from that variant's policy), an entry of ``rl.refits``
    with ``refit`` (Table I, beyond the paper: policy ``base`` itself, evaluated on its
    representation refit by ``zoo.refit``, no training), ``<refit entry>+<SAC variant>`` with ``on``
    (that SAC variant trained and evaluated on the label's checkpoint refit as ``rl.refits.<on>``
    says, e.g. modality-dropout replay of corrected z′), ``<refit entry>+distill`` /
    ``<refit entry>+closed_loop`` with ``on`` (the label's Table I policy distilled on that refit
    checkpoint, where it then acts), ``<refit entry>+correct`` with ``correct`` and ``on`` (policy
    ``base`` itself on that refit checkpoint with its correction refit by ``zoo.rl.correct`` on the
    frames ``base`` meets in closed loop: a representation of its own, ``OUT/correct/<name>``) or
    "pure" (the pure-SAC comparison)."""

    name: str
    label: str
    seed: int
    variant: str = ""
    overrides: tuple[str, ...] = field(default_factory=tuple)
    base: str | None = None        # the Table I policy it is distilled from ("distill", "closed_loop") or evaluates (refit)
    init: str | None = None        # "closed_loop": the distilled policy whose actor and states it starts from
    refit: bool = False            # policy ``base`` on the representation refit as rl.refits.<variant> says
    on: str | None = None          # a SAC variant trained (or a policy distilled) on the refit rl.refits.<on> says
    correct: bool = False          # policy ``base`` on refit ``on`` with the correction refit on its own roll-outs

    @property
    def evaluates_base(self) -> bool:
        """Policy ``base`` itself on another representation (refit, or corrected in closed loop): evaluated under
        the conditions that call the detector, its other Table I rows taken from ``base``'s record."""
        return self.refit or self.correct

    @property
    def distilled(self) -> bool:
        """Made by ``zoo.rl.distill`` from ``base`` (no SAC stage)."""
        return self.variant.rpartition("+")[2] in ("distill", "closed_loop")

    @property
    def refit_entry(self) -> str | None:
        """The ``rl.refits`` entry whose checkpoint of the label it is evaluated on (``variant`` itself for
        a refit policy, ``on`` for a SAC variant trained there); None: the label's own fit."""
        return self.variant if self.refit else self.on

    @property
    def refit_representation(self) -> str | None:
        """``<label>+<refit entry>``: the ``refit/…`` stage's checkpoint it needs (None: the label's own fit)."""
        return f"{self.label}+{self.refit_entry}" if self.refit_entry else None

    @property
    def representation(self) -> str:
        """What it is evaluated on: its label, ``<label>+<refit entry>`` (the label refit, ``rl.refits``), or
        ``<label>+<refit entry>+correct-seed<S>`` (that refit with the correction refit on this policy's
        closed-loop frames: one representation per policy)."""
        if self.correct:
            return f"{self.refit_representation}+correct-seed{self.seed}"
        return self.refit_representation or self.label


def plain(node):
    """An OmegaConf node as plain containers (resolved); anything else as it is."""
    return OmegaConf.to_container(node, resolve=True) if OmegaConf.is_config(node) else node


def extra_models(profile) -> dict[str, dict]:
    """The profile's ``extra_models``, checked: {label: {model, fusion, overrides, name (None: from the
    model and label)}}."""
    extras = plain(profile.get("extra_models")) or {}
    if not isinstance(extras, Mapping):
        raise ConfigError("profile.extra_models: a mapping {label: {model: <name>, overrides: [...], name: ...}}")
    out = {}
    for lab, spec in extras.items():
        where = f"profile.extra_models.{lab}"
        if not _EXTRA_LABEL.match(str(lab)) or lab in PAPER_MODELS or lab == "ccm-concat":
            raise ConfigError(f"{where}: a label of lower-case letters, digits and _ that is not a paper model "
                              f"({', '.join(PAPER_MODELS)})")
        if not isinstance(spec, Mapping) or spec.get("model") not in PAPER_MODELS:
            raise ConfigError(f"{where}.model: one of {list(PAPER_MODELS)}")
        fusion = spec.get("fusion") or "poe"
        if fusion not in FUSIONS:
            raise ConfigError(f"{where}.fusion: one of {list(FUSIONS)}")
        ov = spec.get("overrides") or []
        if isinstance(ov, str) or not all(isinstance(o, str) for o in ov):
            raise ConfigError(f"{where}.overrides: a list of zoo.fit overrides, e.g. [model.weights.distance=10]")
        out[str(lab)] = {"model": spec["model"], "fusion": fusion, "overrides": list(ov),
                         "name": str(spec["name"]) if spec.get("name") else None}
    return out


def parse_label(label: str, extras: Mapping | None = None) -> Label:
    """``ccm``, ``ccm-concat``, ``ccm.seed1``, ``<extra>``, ``<extra>.seed2`` → :class:`Label`."""
    extras = extras or {}
    base, sep, seed = str(label).partition(".seed")
    if sep and not seed.isdigit():
        raise ConfigError(f"label {label!r}: the seed suffix is .seed<N>, N a non-negative integer")
    name, _, fusion = base.partition("-")
    if name in extras:
        model, extra = extras[name]["model"], True
        if fusion:
            raise ConfigError(f"label {label!r}: an extra model sets its fusion in profile.extra_models.{name}.fusion")
        fusion = extras[name]["fusion"]
    elif name in PAPER_MODELS:
        model, extra, fusion = name, False, fusion or "poe"
        if fusion not in FUSIONS:
            raise ConfigError(f"label {label!r}: fusion {fusion!r} is not one of {list(FUSIONS)}")
    else:
        raise ConfigError(f"label {label!r}: {name!r} is neither a paper model ({', '.join(PAPER_MODELS)}) nor "
                          f"in profile.extra_models ({', '.join(extras) or 'none'})")
    return Label(str(label), base, name, model, fusion, int(seed) if sep else None, extra)


def model_labels(profile) -> list[str]:
    """Fitted labels: the profile's models (Recon CCM moved before SS CCM), ``ccm-concat``, the extra
    models, each followed by its representation seeds (``<label>.seed<N>``)."""
    models = list(profile.models)
    bad = [m for m in models if m not in PAPER_MODELS]
    if bad:
        raise ConfigError(f"profile.models: unknown models {bad}; valid: {list(PAPER_MODELS)}")
    if "ss_ccm" in models and "recon_ccm" not in models:
        raise ConfigError("profile.models: ss_ccm detects with a Recon CCM: list recon_ccm too")
    if "ss_ccm" in models and models.index("ss_ccm") < models.index("recon_ccm"):
        models.remove("ss_ccm")
        models.insert(models.index("recon_ccm") + 1, "ss_ccm")
    if profile.get("fusion_comparison", False):
        models.append("ccm-concat")
    extras = extra_models(profile)
    if any(e["model"] == "ss_ccm" for e in extras.values()) and "recon_ccm" not in models:
        raise ConfigError("profile.extra_models: an ss_ccm model detects with a Recon CCM: list recon_ccm in "
                          "profile.models")
    bases = models + list(extras)
    seeds = plain(profile.get("representation_seeds")) or {}
    if not isinstance(seeds, Mapping):
        raise ConfigError("profile.representation_seeds: a mapping {label: [seeds]}, e.g. {ccm: [1, 2]}")
    default = int(profile.seed)
    for lab, ss in seeds.items():
        if lab not in bases:
            raise ConfigError(f"profile.representation_seeds: {lab!r} is not fitted by this profile; fitted: {bases}")
        if isinstance(ss, (str, int)) or not all(isinstance(s, int) and not isinstance(s, bool) and s >= 0 for s in ss):
            raise ConfigError(f"profile.representation_seeds.{lab}: a list of non-negative integer seeds, e.g. [1, 2]")
        if default in ss or len(set(ss)) != len(ss):
            raise ConfigError(f"profile.representation_seeds.{lab}: {list(ss)} repeats a seed (the profile's own "
                              f"seed {default} is already the fit {lab!r})")
    labels = []
    for b in bases:
        labels += [b, *(f"{b}.seed{s}" for s in seeds.get(b, []))]
    return labels
