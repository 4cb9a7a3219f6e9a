"""Numeric config values checked where they enter: :func:`check_int`, :func:`check_seed`,
:func:`check_number` and :func:`check_workers`.

Each bad value is one :class:`~zoo.errors.ConfigError` line naming the key (``seed=abc``,
``data.num_workers=-1``, ``data.batch_size=-4``, collect ``seed=-1``). This module imports only
:mod:`zoo.errors`, so the data layer (:mod:`zoo.datamodules`, :mod:`zoo.collect`) uses it below
:mod:`zoo.validation` (whose command checks load models and policies); :mod:`zoo.validation`
re-exports both.
"""

from __future__ import annotations

import math
import numbers

from zoo.errors import ConfigError

__all__ = ["check_int", "check_seed", "check_number", "check_workers"]


def check_int(value, key: str, minimum: int | None = None, maximum: int | None = None) -> int:
    """``value`` as an int (an integral float counts), else a one-line :class:`ConfigError`."""
    bound = f" ≥ {minimum}" if minimum is not None else ""
    if maximum is not None:
        bound = f" in [{minimum}, {maximum}]" if minimum is not None else f" ≤ {maximum}"
    ok = isinstance(value, numbers.Integral) and not isinstance(value, bool)
    if isinstance(value, float) and value.is_integer():
        ok, value = True, int(value)
    if not ok:
        raise ConfigError(f"{key} must be an integer{bound}, got {value!r}")
    value = int(value)
    if (minimum is not None and value < minimum) or (maximum is not None and value > maximum):
        raise ConfigError(f"{key} must be an integer{bound}, got {value!r}")
    return value


def check_seed(value, key: str = "seed") -> int:
    """A seed numpy and Lightning accept: an integer in [0, 2³² − 1]."""
    return check_int(value, key, minimum=0, maximum=2**32 - 1)


def check_number(value, key: str, minimum: float | None = None, exclusive: bool = False) -> float:
    """``value`` a finite int or float (not a bool) ≥ ``minimum`` (> it when ``exclusive``), else a one-line
    :class:`ConfigError`; returns it unchanged."""
    bound = "" if minimum is None else f" {'>' if exclusive else '≥'} {minimum:g}"
    ok = isinstance(value, int | float) and not isinstance(value, bool) and math.isfinite(value)
    if ok and minimum is not None:
        ok = value > minimum if exclusive else value >= minimum
    if not ok:
        raise ConfigError(f"{key} must be a number{bound}, got {value!r}")
    return value


def check_workers(value, key: str = "workers") -> int | str:
    """A process count: a positive integer or ``"auto"`` (one per CPU core), returned unchanged."""
    if value == "auto" or (isinstance(value, numbers.Integral) and not isinstance(value, bool) and value >= 1):
        return value
    raise ConfigError(f"{key} must be a positive integer or 'auto', got {value!r}")
