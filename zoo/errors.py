"""Errors users see as one line, and the wrapper that turns them into exit code 2 for CLIs."""

from __future__ import annotations

import functools
import sys


class ZooError(Exception):
    """A user-facing error (bad file, bad config value, bad input). Its message is one line."""


class DatasetError(ZooError):
    """A dataset file or directory is missing, truncated, foreign or too small."""


class ConfigError(ZooError, ValueError):
    """A config value is invalid; the message names the key."""


def exit_on_user_error(main):
    """Wrap a CLI entry point: a :class:`ZooError` prints ``error: <message>`` and exits 2."""

    @functools.wraps(main)
    def wrapper(*args, **kwargs):
        try:
            return main(*args, **kwargs)
        except ZooError as err:
            print(f"error: {err}", file=sys.stderr)
            sys.exit(2)

    return wrapper
