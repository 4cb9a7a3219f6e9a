"""Every Hydra config composes (lightning-hydra-template style): each top-level config, each option of
each config group with every top-level config that uses the group, and every stage config of each
reproduce profile's plan. Compose and resolve only: nothing is instantiated or trained.

It also pins where a run writes when no ``hydra.run.dir=`` is given (the shared ``hydra:`` block,
``configs/hydra/default.yaml``, and each config's ``output_root``)."""

from __future__ import annotations

import re
from pathlib import Path

import pytest
import yaml
from hydra import compose, initialize_config_dir
from hydra.core.hydra_config import HydraConfig
from omegaconf import OmegaConf, open_dict

from zoo.cli import CONFIG_DIR
from zoo.cli import compose as zoo_compose

#: the values a top-level config leaves to the command line (``???``)
REQUIRED = {"evaluate": ["runs=[runs/fit/x]"], "rl_evaluate": ["policies=[runs/rl/x]"],
            "rl_train": ["run=runs/fit/x"], "rl_distill": ["policy=runs/rl/x"], "refit": ["run=runs/fit/x"],
            "rl_correct": ["policy=runs/rl/x"]}
TOP_LEVEL = sorted(p.stem for p in CONFIG_DIR.glob("*.yaml"))
GROUPS = sorted(p.name for p in CONFIG_DIR.iterdir() if p.is_dir())
PROFILES = ("tiny", "cpu", "paper")
STAMP = r"\d{4}-\d\d-\d\d_\d\d-\d\d-\d\d"  # ${now:%Y-%m-%d_%H-%M-%S}


def groups_of(config_name: str) -> set[str]:
    """The config groups named in ``configs/<config_name>.yaml``'s defaults list."""
    defaults = yaml.safe_load((CONFIG_DIR / f"{config_name}.yaml").read_text()).get("defaults") or []
    return {next(iter(d)).removeprefix("override ") for d in defaults if isinstance(d, dict)}


def options_of(group: str) -> list[str]:
    return sorted(p.stem for p in (CONFIG_DIR / group).glob("*.yaml"))


CASES = [(name, group, option) for group in GROUPS for name in TOP_LEVEL if group in groups_of(name)
         for option in options_of(group)]


@pytest.fixture(scope="module")
def hydra_dir():
    with initialize_config_dir(config_dir=str(CONFIG_DIR), version_base="1.3"):
        yield


def composed(name: str, overrides=()):
    """``configs/<name>.yaml`` with its hydra node, as a CLI would start with it."""
    return compose(config_name=name, overrides=[*REQUIRED.get(name, []), *overrides], return_hydra_config=True)


def resolved(cfg) -> dict:
    """The job config of ``cfg`` with every interpolation resolved, ``${hydra:runtime.output_dir}``
    (run_dir / out_dir) to the run directory as in a run; a missing value fails."""
    with open_dict(cfg):
        cfg.hydra.runtime.output_dir = str(cfg.hydra.run.dir)
    HydraConfig.instance().set_config(cfg)
    try:
        job = OmegaConf.masked_copy(cfg, [k for k in cfg if k != "hydra"])
        return OmegaConf.to_container(job, resolve=True, throw_on_missing=True)
    finally:
        HydraConfig.instance().cfg = None


def test_every_group_is_used_by_a_top_level_config():
    used = set().union(*(groups_of(name) for name in TOP_LEVEL))
    assert set(GROUPS) <= used, f"config groups no top-level config uses (untested): {sorted(set(GROUPS) - used)}"
    assert all(options_of(g) for g in GROUPS)


@pytest.mark.parametrize("name", TOP_LEVEL)
def test_top_level_config_composes_and_resolves(hydra_dir, name):
    cfg = resolved(composed(name))
    assert cfg


@pytest.mark.parametrize(("name", "group", "option"), CASES, ids=[f"{n}-{g}={o}" for n, g, o in CASES])
def test_every_group_option_composes_with_every_config_using_it(hydra_dir, name, group, option):
    cfg = composed(name, [f"{group}={option}"])
    job = resolved(cfg)
    if group == "model":
        assert job["model"]["name"] == option
    if group in ("fusion", "profile"):
        assert job[group]["name"] == option


#: where a run writes without hydra.run.dir=… (unchanged since each config had its own hydra: block)
RUN_DIRS = {
    ("collect", ()): "data/default/.collect_logs",
    ("collect", ("data.dir=/d/x",)): "/d/x/.collect_logs",
    ("evaluate", ()): "runs/evaluate",
    ("fit", ()): "runs/fit/ccm-poe-seed0",
    ("fit", ("model=mfm", "fusion=concat", "seed=2")): "runs/fit/mfm-concat-seed2",
    ("fit", ("run_name=mine",)): "runs/fit/mine",
    ("refit", ()): "runs/refit",
    ("rl_distill", ()): "runs/rl_distill",
    ("rl_correct", ()): "runs/rl_correct",
    ("rl_evaluate", ()): "runs/rl_eval",
    ("rl_train", ()): "runs/rl/rl-cpu-seed0",
    ("rl_train", ("rl=paper", "seed=1")): "runs/rl/rl-paper-seed1",
}


@pytest.mark.parametrize(("name", "overrides"), list(RUN_DIRS), ids=[f"{n}{list(o)}" for n, o in RUN_DIRS])
def test_run_directories(hydra_dir, name, overrides):
    cfg = composed(name, overrides)
    run_dir = str(cfg.hydra.run.dir)
    assert re.fullmatch(re.escape(RUN_DIRS[name, overrides]) + "/" + STAMP, run_dir), run_dir
    assert cfg.hydra.job.chdir is False
    assert str(cfg.hydra.sweep.dir).startswith("multirun/")  # Hydra's own multirun default, untouched
    job = resolved(cfg)
    for key in ("run_dir", "out_dir"):  # ${hydra:runtime.output_dir}: the run directory
        if key in job:
            assert job[key] == run_dir
    explicit = composed(name, [*overrides, "hydra.run.dir=/elsewhere/out"])
    assert str(explicit.hydra.run.dir) == "/elsewhere/out"


def test_every_cli_config_but_reproduce_shares_the_hydra_block(hydra_dir):
    cli_configs = {name for name, _ in RUN_DIRS}
    assert cli_configs == set(TOP_LEVEL) - {"reproduce"}
    for name in cli_configs:
        text = (CONFIG_DIR / f"{name}.yaml").read_text()
        assert "hydra" in groups_of(name) and not re.search(r"^hydra:", text, re.M), name
    # zoo.reproduce keeps Hydra's default run directory (its outputs go to out_dir)
    assert re.fullmatch(r"outputs/\d{4}-\d\d-\d\d/\d\d-\d\d-\d\d", str(composed("reproduce").hydra.run.dir))


@pytest.mark.parametrize("profile", PROFILES)
def test_every_stage_config_of_a_profile_plan_composes(tmp_path, profile):
    from zoo.reproduce import Reproduction

    rep = Reproduction(zoo_compose("reproduce", [f"profile={profile}", f"out_dir={tmp_path}"]))
    composed_stages = 0
    for stage in rep.stages:
        kind = stage.name.partition("/")[0]
        if kind not in ("fit", "rl", "rl_evaluate"):
            continue
        cfg = OmegaConf.to_container(rep.config(stage.name), resolve=True, throw_on_missing=True)
        rest = stage.name.partition("/")[2]
        if kind == "fit":
            assert cfg["run_dir"] == str(rep.model_dir(rest))
        elif kind == "rl":
            assert cfg["out_dir"] == str(rep.policy_dir(rest)) and Path(cfg["run"]).parent == tmp_path / "models"
        composed_stages += 1
    evaluate = OmegaConf.to_container(rep.configs["evaluate"], resolve=True, throw_on_missing=True)
    assert evaluate["out_dir"] == str(tmp_path)
    assert composed_stages == sum(s.kind in ("fit", "rl_train", "rl_evaluate") for s in rep.stages) > 0
