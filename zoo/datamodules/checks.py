"""Bad-data checks where data enters: non-finite values and out-of-range sensors, per episode.

Every reader of a dataset (the DataModule, hence ``zoo.fit`` and ``zoo.evaluate``, and the RL demos
of :func:`zoo.rl.sac.load_demos`) runs :func:`check_episode` on each episode it reads. What is
checked, per frame (one frame = one step of an episode):

==============  ==============================================================================
array           refused when
==============  ==============================================================================
depth           non-finite, or outside the file's ``env_config.depth_range`` (±1 mm); without
                one, outside [0, 100] m
force           non-finite, or \\|value\\| > 10⁴ (N, N·m)
proprio         non-finite, or \\|value\\| > 100 (m, m/s, rad/s, quaternion)
ee_next         non-finite, or \\|value\\| > 100 m
peg_to_hole*    non-finite, or \\|value\\| > 100 m
action          non-finite, or outside [−1, 1]
flow            non-finite, or \\|value\\| > 10³ px
reward          non-finite
==============  ==============================================================================

(``rgb`` is uint8 and cannot be out of range.) ``bad_data="refuse"`` (the default,
``data.bad_data``) raises a one-line :class:`~zoo.errors.DatasetError` naming the file, the
episode, the array and how many values are bad; ``bad_data="drop"`` drops the bad frames (the
DataModule) or the bad episodes (the RL demos, whose transitions chain frames) and a
:class:`BadDataReport` says how many.
"""

from __future__ import annotations

import json
import sys
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

from zoo.datamodules.hdf5 import open_dataset
from zoo.errors import ConfigError, DatasetError

BAD_DATA_MODES = ("refuse", "drop")

#: (lo, hi) per array; ``None``: only finiteness is checked. depth comes from the file's env config.
LIMITS: dict[str, tuple[float, float] | None] = {
    "depth": (0.0, 100.0),
    "force": (-1e4, 1e4),
    "proprio": (-100.0, 100.0),
    "ee_next": (-100.0, 100.0),
    "peg_to_hole": (-100.0, 100.0),
    "peg_to_hole_next": (-100.0, 100.0),
    "action": (-1.0 - 1e-6, 1.0 + 1e-6),
    "flow": (-1e3, 1e3),
    "reward": None,
}
DEPTH_TOLERANCE = 1e-3  # m


def check_mode(mode) -> str:
    """``mode`` as one of :data:`BAD_DATA_MODES`, or a one-line :class:`ConfigError`."""
    mode = "refuse" if mode is None else str(mode)
    if mode not in BAD_DATA_MODES:
        raise ConfigError(f"data.bad_data must be one of {', '.join(BAD_DATA_MODES)}, got {mode!r}")
    return mode


def limits_for(env_config: Mapping | None) -> dict[str, tuple[float, float] | None]:
    """:data:`LIMITS` with depth narrowed to the file's ``env_config.depth_range`` when it has one."""
    out = dict(LIMITS)
    rng = (env_config or {}).get("depth_range")
    if isinstance(rng, Sequence) and len(rng) == 2:
        out["depth"] = (float(rng[0]) - DEPTH_TOLERANCE, float(rng[1]) + DEPTH_TOLERANCE)
    return out


@dataclass(frozen=True)
class Finding:
    """One array's bad values in one episode."""

    key: str
    non_finite: int  # values
    out_of_range: int  # finite values outside the limits
    frames: np.ndarray  # (T,) bool: frames holding a bad value

    def describe(self, limits: tuple[float, float] | None) -> str:
        parts = []
        if self.non_finite:
            parts.append(f"{self.non_finite} non-finite value(s)")
        if self.out_of_range:
            span = f" [{limits[0]:g}, {limits[1]:g}]" if limits else " its range"
            parts.append(f"{self.out_of_range} value(s) outside{span}")
        return f"{self.key} has {' and '.join(parts)} in {int(self.frames.sum())} frame(s)"


def scan(arrays: Mapping[str, np.ndarray], limits: Mapping[str, tuple[float, float] | None]) -> list[Finding]:
    """The bad values of each checked array of one episode (arrays of shape (T, …))."""
    findings = []
    for key, arr in arrays.items():
        if key not in limits or not np.issubdtype(np.asarray(arr).dtype, np.floating):
            continue
        x = np.asarray(arr).reshape(len(arr), -1)
        finite = np.isfinite(x)
        bad = ~finite
        n_nonfinite = int(bad.sum())
        n_range = 0
        lim = limits[key]
        if lim is not None:
            with np.errstate(invalid="ignore"):
                outside = finite & ((x < lim[0]) | (x > lim[1]))
            n_range = int(outside.sum())
            bad |= outside
        if n_nonfinite or n_range:
            findings.append(Finding(key, n_nonfinite, n_range, bad.any(axis=1)))
    return findings


def check_episode(arrays: Mapping[str, np.ndarray], where: str, mode: str = "refuse",
                  limits: Mapping[str, tuple[float, float] | None] | None = None,
                  report: BadDataReport | None = None) -> np.ndarray:
    """(T,) bool mask of the good frames of one episode.

    ``where`` names it (``"<file>: episode <group>"``). ``mode="refuse"``: a bad value raises a
    one-line :class:`DatasetError`; ``"drop"``: the bad frames are ``False`` and counted in ``report``.
    """
    limits = LIMITS if limits is None else limits
    findings = scan(arrays, limits)
    n = len(next(iter(arrays.values()))) if arrays else 0
    keep = np.ones(n, bool)
    if not findings:
        return keep
    if mode == "refuse":
        first = findings[0]
        more = f" (and {', '.join(f.key for f in findings[1:])})" if len(findings) > 1 else ""
        raise DatasetError(f"{where}: {first.describe(limits.get(first.key))}{more}; fix or remove it, "
                           f"or set data.bad_data=drop to skip bad frames")
    for f in findings:
        keep &= ~f.frames
    if report is not None:
        report.add(where, findings, int((~keep).sum()), n)
    return keep


@dataclass
class BadDataReport:
    """What ``bad_data="drop"`` dropped: frames and episodes, per array."""

    frames: int = 0
    episodes: int = 0  # episodes with every frame (or, for demos, the whole episode) dropped
    touched: int = 0  # episodes with at least one frame dropped
    keys: dict[str, int] = field(default_factory=dict)  # array -> frames with a bad value

    def add(self, where: str, findings: Sequence[Finding], frames: int, length: int, whole: bool = False) -> None:
        self.touched += 1
        self.frames += length if whole else frames
        self.episodes += int(whole or frames == length)
        for f in findings:
            self.keys[f.key] = self.keys.get(f.key, 0) + int(f.frames.sum())

    def __bool__(self) -> bool:
        return self.touched > 0

    def summary(self, what: str = "frame") -> str:
        keys = ", ".join(f"{k} {v}" for k, v in sorted(self.keys.items()))
        return (f"data.bad_data=drop: dropped {self.frames} {what}(s) with bad values in {self.touched} episode(s) "
                f"({self.episodes} dropped whole; frames per array: {keys})")

    def warn(self, prefix: str, what: str = "frame") -> None:
        if self:
            print(f"warning: {prefix}: {self.summary(what)}", file=sys.stderr)


def read_checked_episodes(refs, keys: Sequence[str], bad_data: str = "refuse", label: str = "episodes"):
    """Yield ``{key: np.ndarray}`` per episode of ``refs`` (:class:`~zoo.datamodules.peg_insertion.EpisodeRef`),
    each checked like the DataModule checks its data: a non-finite or out-of-range value is a
    one-line :class:`~zoo.errors.DatasetError` naming file, episode, array and count, or with
    ``bad_data="drop"`` the whole episode is skipped (consumers chain its frames) and one warning,
    prefixed ``label``, counts what was dropped."""
    mode = check_mode(bad_data)
    dropped = BadDataReport()
    for ref in refs:
        with open_dataset(ref.path) as f:
            g = f["episodes"][ref.group]
            ep = {k: g[k][()] for k in keys}
            limits = limits_for(json.loads(f.attrs.get("env_config", "{}") or "{}"))
        where = f"{ref.path}: episode {ref.group}"
        keep = check_episode(ep, where, mode, limits)
        if keep.all():
            yield ep
        else:
            dropped.add(where, scan(ep, limits), len(keep), len(keep), whole=True)
    dropped.warn(label, what="frame")
