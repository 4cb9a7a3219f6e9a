"""Where a result came from: package versions, the machine, the CPU model — one implementation.

Read by ``zoo.collect`` (the ``versions`` attribute of every dataset file: :data:`DATA_PACKAGES`),
``zoo.reproduce`` / ``zoo.report`` (the report's "Machine" and "Versions" lines:
:data:`RUN_PACKAGES`) and ``zoo.precision`` (the CPU model and bf16 flags that key its probe cache
and decide whether bf16 is tried). The old names (``zoo.collect.package_versions``,
``zoo.reproduce.versions`` / ``machine``, ``zoo.precision.cpu_name`` / ``cpu_bf16_flags``)
re-export these functions. Only the standard library is imported at module level; :func:`machine`
imports torch when called.
"""

from __future__ import annotations

import os
import platform
from collections.abc import Iterable
from importlib import metadata
from pathlib import Path

#: the packages a dataset file records (``zoo.collect``)
DATA_PACKAGES = ("zoo", "robosuite", "mujoco", "numpy", "torch", "h5py", "opencv-python-headless")
#: the packages a reproduction report records (``zoo.reproduce``, ``zoo.report``)
RUN_PACKAGES = ("zoo", "torch", "lightning", "torchrl", "tensordict", "robosuite", "mujoco", "numpy", "hydra-core")


def versions(packages: Iterable[str] = RUN_PACKAGES) -> dict[str, str]:
    """``{"python": "3.11.2", <package>: <version> or "not installed", …}`` in ``packages`` order."""
    out = {"python": platform.python_version()}
    for name in packages:
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            out[name] = "not installed"
    return out


def package_versions() -> dict[str, str]:
    """What a dataset file records: :func:`versions` of :data:`DATA_PACKAGES`."""
    return versions(DATA_PACKAGES)


def machine() -> str:
    """``"x86_64 Linux, AMD EPYC (avx512_bf16), 2 CPU cores, no GPU"``: the CPU model and its bf16 matrix
    units (``amx_bf16`` / ``avx512_bf16``: they decide what bf16 buys), or the GPU's name with CUDA."""
    import torch  # heavy: only when asked (collect records versions without loading torch here)

    gpu = torch.cuda.get_device_name(0) if torch.cuda.is_available() else "no GPU"
    units = cpu_bf16_flags()
    cpu = cpu_name() + (f" ({', '.join(units)})" if units else "")
    return f"{platform.machine()} {platform.system()}, {cpu}, {os.cpu_count()} CPU cores, {gpu}"


#: /proc/cpuinfo flags of bf16 matrix units (what bf16 autocast needs to pay off on a CPU)
BF16_FLAGS = ("amx_bf16", "avx512_bf16")


def cpu_bf16_flags(cpuinfo: str | Path = "/proc/cpuinfo") -> tuple[str, ...]:
    """The bf16 matrix-unit flags the CPU reports (empty when none, or no /proc/cpuinfo)."""
    try:
        text = Path(cpuinfo).read_text()
    except OSError:
        return ()
    flags: set[str] = set()
    for line in text.splitlines():
        if line.startswith("flags"):
            flags.update(line.partition(":")[2].split())
    return tuple(f for f in BF16_FLAGS if f in flags)


def cpu_name(cpuinfo: str | Path = "/proc/cpuinfo") -> str:
    """The CPU model (``model name`` of /proc/cpuinfo; else what :mod:`platform` says)."""
    try:
        for line in Path(cpuinfo).read_text().splitlines():
            if line.startswith("model name"):
                return line.partition(":")[2].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


__all__ = ["BF16_FLAGS", "DATA_PACKAGES", "RUN_PACKAGES", "cpu_bf16_flags", "cpu_name", "machine", "package_versions",
           "versions"]
