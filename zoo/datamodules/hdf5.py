"""The HDF5 dataset format: one file per collection run, one group per episode.

Layout of ``<dir>/peg_insertion_seed<S>.h5``::

    /                     attrs: format="zoo-peg-insertion", format_version, seed, env_config (JSON),
                                 collect_config (JSON), versions (JSON), created
    /robot_mask           (1,128,128) bool  union of robot pixels over every frame of the file
    /episodes/ep_000007   attrs: index, seed, length, success, unstable, complete
        rgb               (T,3,128,128) uint8   frame at t
        depth             (T,1,128,128) float32 metric depth (m), clipped to the env's depth range
        force             (T,32,6) float32      last 32 F/T readings (N, N·m), oldest first
        proprio           (T,13) float32        ee pos, quat xyzw, linear vel, angular vel
        action            (T,3) float32         Δx command applied at t, in [-1, 1]
        expert            (T,) bool             the action is the scripted expert's (not exploration)
        contact           (T,) bool             peg–hole contact at t
        peg_to_hole       (T,3) float32         peg tip − hole entrance centre at t (m)
        reward            (T,) float32          env reward for the transition t → t+1
        terminated        (T,) bool             success reached at t+1
        contact_next      (T,) bool             contact at t+1
        ee_next           (T,3) float32         ee position at t+1 (m)
        peg_to_hole_next  (T,3) float32         peg_to_hole at t+1 (rewards can be recomputed)
        flow              (T,2,128,128) float16 optical flow rgb_t → rgb_{t+1} (px), robot pixels only
        flow_mask         (T,1,128,128) bool    robot pixels at t (where ``flow`` is defined)
        robot_mask        (1,128,128) bool      union of robot pixels over this episode

Every per-step array is chunked one step per chunk and gzip-compressed, so a DataLoader reads
single samples cheaply. An episode group is written whole and only then marked ``complete``;
readers ignore incomplete groups.

Crash safety: collection first writes each finished episode to its own small file in
``<file>.journal/`` (written to a temporary name, then renamed: atomic), then appends it to the
main file. A ``kill -9`` during the append can leave the main file damaged; the next run rebuilds
it from the journal, which is only removed once the run is complete. No finished episode is lost
and none is duplicated (groups are keyed by episode index).

Concurrency: an :class:`EpisodeWriter` holds an exclusive lock on its directory
(``<dir>/.zoo-collect.lock``, ``fcntl.flock``) while it runs, so a second collection into the same
directory stops at once with a one-line :class:`DatasetError` naming the holder. A main file that
another process holds open (a fit reading it, an ``h5py.File(…, "r")``) is healthy, not damaged:
the writer says so (naming the process when it can) and stops; only a file that fails
verification (cannot be opened at all, even without locking) is moved aside, to
``<file>.damaged`` (``.damaged.1``, … when that exists), and the warning names where it went.
"""

from __future__ import annotations

import fcntl
import json
import os
import shutil
import sys
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import h5py
import numpy as np

from zoo.errors import DatasetError

FORMAT = "zoo-peg-insertion"
FORMAT_VERSION = 1
EPISODES = "episodes"

#: Per-step arrays of an episode: name -> (per-step shape, dtype).
STEP_ARRAYS: dict[str, tuple[tuple[int, ...], np.dtype]] = {
    "rgb": ((3, 128, 128), np.dtype(np.uint8)),
    "depth": ((1, 128, 128), np.dtype(np.float32)),
    "force": ((32, 6), np.dtype(np.float32)),
    "proprio": ((13,), np.dtype(np.float32)),
    "action": ((3,), np.dtype(np.float32)),
    "expert": ((), np.dtype(bool)),
    "contact": ((), np.dtype(bool)),
    "peg_to_hole": ((3,), np.dtype(np.float32)),
    "reward": ((), np.dtype(np.float32)),
    "terminated": ((), np.dtype(bool)),
    "contact_next": ((), np.dtype(bool)),
    "ee_next": ((3,), np.dtype(np.float32)),
    "peg_to_hole_next": ((3,), np.dtype(np.float32)),
    "flow": ((2, 128, 128), np.dtype(np.float16)),
    "flow_mask": ((1, 128, 128), np.dtype(bool)),
}


def episode_name(index: int) -> str:
    return f"ep_{index:06d}"


def dataset_path(data_dir: str | os.PathLike, seed: int) -> Path:
    return Path(data_dir) / f"peg_insertion_seed{seed}.h5"


def journal_dir(path: Path) -> Path:
    return path.with_name(path.name + ".journal")


@dataclass
class Episode:
    """One finished episode in memory, ready to be written."""

    index: int
    seed: int
    steps: dict[str, np.ndarray]
    success: bool
    unstable: bool
    #: wall-clock time (s since the epoch) the episode was collected; 0 when unknown
    collected_at: float = 0.0

    @property
    def length(self) -> int:
        return len(self.steps["action"])

    @property
    def robot_mask(self) -> np.ndarray:
        return self.steps["flow_mask"].any(axis=0)


def _check_episode(ep: Episode) -> None:
    for name, (shape, _) in STEP_ARRAYS.items():
        arr = ep.steps.get(name)
        if arr is None:
            raise ValueError(f"episode {ep.index} lacks per-step array {name!r}")
        if arr.shape[1:] != shape or arr.shape[0] != ep.length:
            raise ValueError(f"episode {ep.index}: {name!r} has shape {arr.shape}, expected ({ep.length}, {shape})")


def write_episode_group(parent: h5py.Group, ep: Episode) -> None:
    """Write ``ep`` as a complete group under ``parent`` (replacing a stale one)."""
    _check_episode(ep)
    name = episode_name(ep.index)
    if name in parent:
        del parent[name]
    group = parent.create_group(name)
    group.attrs["complete"] = False
    for key, (shape, dtype) in STEP_ARRAYS.items():
        data = np.ascontiguousarray(ep.steps[key], dtype=dtype)
        chunks = (1, *shape) if data.size else None
        group.create_dataset(
            key, data=data, chunks=chunks, compression="gzip", compression_opts=4,
            shuffle=dtype.itemsize > 1,
        )
    group.create_dataset("robot_mask", data=ep.robot_mask, compression="gzip")
    for key, value in (("index", ep.index), ("seed", ep.seed), ("length", ep.length),
                       ("success", ep.success), ("unstable", ep.unstable), ("collected_at", ep.collected_at)):
        group.attrs[key] = value
    group.attrs["complete"] = True


def read_episode_group(group: h5py.Group) -> Episode:
    steps = {key: group[key][()] for key in STEP_ARRAYS}
    return Episode(
        index=int(group.attrs["index"]), seed=int(group.attrs["seed"]), steps=steps,
        success=bool(group.attrs["success"]), unstable=bool(group.attrs["unstable"]),
        collected_at=float(group.attrs.get("collected_at", 0.0)),
    )


def _write_root_attrs(f: h5py.File, attrs: Mapping[str, object]) -> None:
    f.attrs["format"] = FORMAT
    f.attrs["format_version"] = FORMAT_VERSION
    for key, value in attrs.items():
        f.attrs[key] = json.dumps(value) if isinstance(value, (dict, list)) else value


def complete_episodes(f: h5py.File) -> dict[int, str]:
    """Index -> group name of the complete episode groups of an open dataset file."""
    out = {}
    for name, group in f.get(EPISODES, {}).items():
        if group.attrs.get("complete", False):
            out[int(group.attrs["index"])] = name
    return out


def unstable_episodes(f: h5py.File) -> set[int]:
    """Indices of episodes dropped because the simulation went unstable (root attribute)."""
    return set(json.loads(f.attrs.get("unstable_episodes", "[]")))


def update_robot_mask(f: h5py.File) -> None:
    masks = [f[EPISODES][name]["robot_mask"][()] for name in complete_episodes(f).values()]
    union = np.any(masks, axis=0) if masks else np.zeros((1, 128, 128), bool)
    if "robot_mask" in f:
        del f["robot_mask"]
    f.create_dataset("robot_mask", data=union, compression="gzip")


LOCK_NAME = ".zoo-collect.lock"


def holders(path: str | os.PathLike) -> list[str]:
    """``"pid N (command)"`` of the other processes holding ``path`` open (best effort, Linux /proc)."""
    target = os.path.realpath(path)
    out = []
    for pid in os.listdir("/proc") if os.path.isdir("/proc") else []:
        if not pid.isdigit() or int(pid) == os.getpid():
            continue
        try:
            fds = os.listdir(f"/proc/{pid}/fd")
            if any(os.path.realpath(f"/proc/{pid}/fd/{fd}") == target for fd in fds):
                cmd = open(f"/proc/{pid}/cmdline", "rb").read().replace(b"\0", b" ").decode(errors="replace").strip()
                out.append(f"pid {pid} ({cmd[:80]})")
        except OSError:
            continue
    return out


def _opens_unlocked(path: Path) -> bool:
    """The file opens read-only when HDF5 file locking is bypassed, as a zoo dataset: healthy, so a
    failed locked open means another process holds it."""
    try:
        with h5py.File(path, "r", locking=False) as f:
            return f.attrs.get("format") == FORMAT
    except (OSError, ValueError):
        return False


def _held_error(path: Path, doing: str) -> DatasetError:
    who = holders(path)
    by = f" by {', '.join(who)}" if who else " by another process"
    return DatasetError(f"{path} is held open{by}, so it cannot be {doing}; it is not damaged: close that "
                        f"process (or wait for it) and rerun")


class DirectoryLock:
    """An exclusive ``flock`` on ``<dir>/.zoo-collect.lock`` (holder's pid and command inside)."""

    def __init__(self, directory: str | os.PathLike):
        self.path = Path(directory) / LOCK_NAME
        self._fd: int | None = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(self._fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = os.pread(self._fd, 200, 0).decode(errors="replace").strip() or "another process"
            os.close(self._fd)
            self._fd = None
            raise DatasetError(f"{self.path.parent} is being collected into by {holder}: wait for it to finish "
                               f"or use another data.dir") from None
        os.ftruncate(self._fd, 0)
        os.pwrite(self._fd, f"pid {os.getpid()} ({' '.join(sys.argv)[:80]})".encode(), 0)

    def release(self) -> None:
        if self._fd is not None:
            os.ftruncate(self._fd, 0)
            os.close(self._fd)  # closing the descriptor releases the flock
            self._fd = None

    def __del__(self):
        self.release()


class EpisodeWriter:
    """Appends finished episodes to a run's file, with the journal for crash safety (see module doc).

    ``root_attrs`` must match the file's when it already exists (same seed, env and collection
    config): a rerun resumes a run, it never mixes two.
    """

    def __init__(self, path: str | os.PathLike, root_attrs: Mapping[str, object], match_keys=("seed", "env_config")):
        self.path = Path(path)
        self.journal = journal_dir(self.path)
        self.root_attrs = dict(root_attrs)
        self.match_keys = match_keys
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.lock = DirectoryLock(self.path.parent)  # before anything in the directory is touched
        try:
            self.journal.mkdir(exist_ok=True)
            self._recover()
        except BaseException:
            self.lock.release()
            raise

    # -- recovery ------------------------------------------------------------------------
    def _journal_files(self) -> dict[int, Path]:
        out = {}
        for p in self.journal.glob("ep_*.h5"):
            out[int(p.stem.split("_")[1])] = p
        for tmp in self.journal.glob("*.tmp"):
            tmp.unlink()  # a write that never finished
        return out

    def _open_main_or_none(self):
        if not self.path.exists():
            return None
        try:
            f = h5py.File(self.path, "a")
        except OSError:
            if _opens_unlocked(self.path):  # healthy, only locked by a reader or writer elsewhere
                raise _held_error(self.path, "appended to") from None
            return None  # fails verification: damaged
        if f.attrs.get("format") != FORMAT:
            f.close()
            raise DatasetError(f"{self.path} exists and is not a zoo peg-insertion dataset; refusing to overwrite it")
        for key in self.match_keys:
            want = self.root_attrs.get(key)
            want = json.dumps(want) if isinstance(want, (dict, list)) else want
            have = f.attrs.get(key)
            if want is not None and have is not None and str(have) != str(want):
                f.close()
                raise DatasetError(
                    f"{self.path} was collected with a different {key} ({have} vs {want}); use another data.dir or seed"
                )
        return f

    def _recover(self) -> None:
        journal = self._journal_files()
        f = self._open_main_or_none()
        if f is None:
            if self.path.exists():
                # damaged by an interrupted append: rebuild from the journal, keep the broken copy aside
                bad = self.path.with_name(self.path.name + ".damaged")
                n = 0
                while bad.exists():
                    n += 1
                    bad = self.path.with_name(f"{self.path.name}.damaged.{n}")
                shutil.move(self.path, bad)
                print(f"warning: {self.path} fails verification (not a readable HDF5 file); moved it to {bad} "
                      f"and rebuilding it from the journal ({len(journal)} episode(s))", file=sys.stderr)
            f = h5py.File(self.path, "w")
            _write_root_attrs(f, self.root_attrs)
            f.create_group(EPISODES)
        with f:
            done = complete_episodes(f)
            for index, p in sorted(journal.items()):
                if index not in done:
                    with h5py.File(p, "r") as src:
                        write_episode_group(f[EPISODES], read_episode_group(src[episode_name(index)]))
            done = complete_episodes(f)
            # keep the journal a superset of the main file (e.g. when a finished run is extended),
            # so a damaged main file can always be rebuilt from it alone
            for index in sorted(set(done) - set(journal)):
                self._write_journal(read_episode_group(f[EPISODES][done[index]]))
            update_robot_mask(f)
            self.done = set(done)
            self.unstable = unstable_episodes(f)

    # -- writing ------------------------------------------------------------------------
    def _write_journal(self, ep: Episode) -> None:
        final = self.journal / f"{episode_name(ep.index)}.h5"
        tmp = final.with_suffix(".tmp")
        with h5py.File(tmp, "w") as j:
            write_episode_group(j, ep)
        os.replace(tmp, final)

    def _append(self) -> h5py.File:
        try:
            return h5py.File(self.path, "a")
        except OSError:
            if _opens_unlocked(self.path):
                raise _held_error(self.path, "appended to") from None
            raise

    def write(self, ep: Episode) -> None:
        self._write_journal(ep)  # first: a rerun resumes with it even if the append below fails
        with self._append() as f:
            write_episode_group(f[EPISODES], ep)
            update_robot_mask(f)
            f.flush()
        self.done.add(ep.index)

    def mark_unstable(self, index: int) -> None:
        """Record that episode ``index`` went unstable (not written; skipped when resuming)."""
        self.unstable.add(index)
        with self._append() as f:
            f.attrs["unstable_episodes"] = json.dumps(sorted(self.unstable))

    def finish(self) -> None:
        """All episodes are in the main file: drop the journal (and the directory lock)."""
        shutil.rmtree(self.journal, ignore_errors=True)
        self.close()

    def close(self) -> None:
        """Release the directory lock (the journal stays: the run can be resumed)."""
        self.lock.release()


def open_dataset(path: str | os.PathLike) -> h5py.File:
    """Open a dataset file read-only, with a one-line :class:`DatasetError` for unreadable/foreign files."""
    path = Path(path)
    try:
        f = h5py.File(path, "r")
    except (OSError, ValueError) as err:
        if isinstance(err, OSError) and _opens_unlocked(path):
            who = ", ".join(holders(path)) or "a collection in progress?"
            raise DatasetError(f"{path} is being written by another process ({who}): wait for it to finish") from None
        raise DatasetError(f"{path} is not a readable HDF5 file ({type(err).__name__}: truncated or damaged?)") from None
    if f.attrs.get("format") != FORMAT:
        f.close()
        raise DatasetError(f"{path} is not a zoo peg-insertion dataset (attribute format={FORMAT!r} missing)")
    version = int(f.attrs.get("format_version", -1))
    if version != FORMAT_VERSION:
        f.close()
        raise DatasetError(f"{path} has dataset format version {version}, this zoo reads version {FORMAT_VERSION}")
    return f
