"""The one way zoo's command lines run: Hydra apps on ``configs/`` whose user errors exit 2."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

from zoo.errors import exit_on_user_error

CONFIG_DIR = Path(__file__).resolve().parent.parent / "configs"


def run_hydra(config_name: str, task: Callable) -> None:
    """Run ``task(cfg)`` on ``configs/<config_name>.yaml`` with the process's overrides.

    A :class:`~zoo.errors.ZooError` prints ``error: <message>`` and exits 2; so does a bad
    override that Hydra itself rejects (Hydra exits 1 there, with its own one-line message).
    """
    import hydra

    @hydra.main(config_path=str(CONFIG_DIR), config_name=config_name, version_base="1.3")
    @exit_on_user_error
    def _app(cfg) -> None:
        task(cfg)

    try:
        _app()
    except SystemExit as err:
        raise SystemExit(2 if err.code == 1 else err.code) from None
