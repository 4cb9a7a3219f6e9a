"""The one way zoo's command lines run: Hydra apps on ``configs/`` whose user errors exit 2."""

from __future__ import annotations

import sys
from collections.abc import Callable
from pathlib import Path

import hydra
import torch
from hydra import compose as hydra_compose
from hydra import initialize_config_dir
from hydra.core.global_hydra import GlobalHydra

from zoo.errors import exit_on_user_error

CONFIG_DIR = Path(__file__).resolve().parent.parent / "configs"


def run_hydra(config_name: str, task: Callable) -> None:
    """Run ``task(cfg)`` on ``configs/<config_name>.yaml`` with the process's overrides.

    A :class:`~zoo.errors.ZooError` prints ``error: <message>`` and exits 2; so does a bad
    override that Hydra itself rejects (Hydra exits 1 there, with its own one-line message).
    """
    @hydra.main(config_path=str(CONFIG_DIR), config_name=config_name, version_base="1.3")
    @exit_on_user_error
    def _app(cfg) -> None:
        task(cfg)

    try:
        _app()
    except SystemExit as err:
        raise SystemExit(2 if err.code == 1 else err.code) from None


def compose(config_name: str, overrides: list[str]):
    """``configs/<config_name>.yaml`` composed with ``overrides`` outside a Hydra app (no
    ``hydra:`` runtime: give output directories explicitly, e.g. ``run_dir=…`` / ``out_dir=…``)."""
    if GlobalHydra.instance().is_initialized():  # inside a zoo Hydra app: same config directory
        return hydra_compose(config_name=config_name, overrides=list(overrides))
    with initialize_config_dir(config_dir=str(CONFIG_DIR), version_base="1.3"):
        return hydra_compose(config_name=config_name, overrides=list(overrides))


def load_for_resume(path: Path, weights_only: bool = True):
    """The checkpoint at ``path`` for resuming, or ``None`` when it is unreadable (an interrupted
    save, e.g. ``kill -9``, can truncate it): then it is moved aside to ``<name>.unreadable``, never
    deleted, and the caller starts over."""
    try:
        return torch.load(path, map_location="cpu", weights_only=weights_only)
    except Exception as err:  # noqa: BLE001
        bad = path.with_name(path.name + ".unreadable")
        path.rename(bad)
        print(f"warning: {path} is unreadable ({type(err).__name__}); moved to {bad.name}, starting over",
              file=sys.stderr)
        return None
