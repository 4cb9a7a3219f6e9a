"""Training precision for ``zoo.fit``: ``trainer.precision=auto|32-true|bf16-mixed|16-mixed``.

``auto`` (the CPU default, configs/trainer/cpu.yaml) becomes ``bf16-mixed`` when

* the run is on CUDA (``trainer=gpu``, or ``accelerator: auto`` with a GPU visible) and the GPU
  supports bf16 (else ``16-mixed``), or
* the CPU has bf16 matrix units (``amx_bf16`` or ``avx512_bf16`` in ``/proc/cpuinfo``) **and** a
  probe — a few training steps of (a copy of) the model at the run's batch size, fp32 vs
  ``torch.autocast("cpu", torch.bfloat16)`` — measured bf16 at least ``MIN_SPEEDUP`` faster.
  The probe result is cached per (CPU, torch, threads, model, fusion, batch) in
  ``$XDG_CACHE_HOME/zoo/precision.json`` (``~/.cache``), so a machine keeps one choice; a
  multi-process run (DDP) never probes and goes by the CPU flags and the cache alone,

and ``32-true`` otherwise. Mixed precision is autocast in the **training step only**
(:class:`TrainingOnlyMixedPrecision`): validation, the threshold fit after training, and
everything that loads a checkpoint (``zoo.evaluate``, ``zoo.rl``) run in float32 — the
reconstruction errors that detect corruption and the latent are never computed in bf16. Weights,
optimiser state and checkpoints stay float32 in every mode.
"""

from __future__ import annotations

import contextlib
import copy
import json
import os
import time
from pathlib import Path

import torch
from lightning.pytorch.plugins.precision import MixedPrecision

from zoo.datamodules.contract import random_batch
from zoo.errors import ConfigError
from zoo.provenance import cpu_bf16_flags, cpu_name  # re-exported; home: zoo/provenance.py

PRECISIONS = ("auto", "32-true", "32", "bf16-mixed", "16-mixed")
MIN_SPEEDUP = 1.1  # bf16 must be ≥ 10 % faster than fp32 for ``auto`` to pick it on CPU


def _cache_path() -> Path:
    root = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(root) / "zoo" / "precision.json"


def _read_cache() -> dict:
    try:
        return json.loads(_cache_path().read_text())
    except (OSError, ValueError):
        return {}


def _write_cache(key: str, value: dict) -> None:
    path = _cache_path()
    try:
        cache = _read_cache()
        cache[key] = value
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_suffix(f".{os.getpid()}.tmp")
        tmp.write_text(json.dumps(cache, indent=1, sort_keys=True))
        tmp.replace(path)
    except OSError:  # a read-only home: no cache, the probe reruns next time
        pass


def probe_key(model, batch_size: int) -> str:
    hp = getattr(model, "hparams", {}) or {}
    name = (hp.get("model") or {}).get("name", type(model).__name__)
    fusion = (hp.get("fusion") or {}).get("name", "")
    return "|".join([cpu_name(), ",".join(cpu_bf16_flags()), torch.__version__, f"threads={torch.get_num_threads()}",
                     str(name), str(fusion), f"batch={batch_size}"])


def time_training_steps(model, batch_size: int, bf16: bool, steps: int = 2, warmup: int = 1) -> float:
    """Seconds per training step (loss forward + backward; no optimiser step) of ``model.net``
    on a synthetic contract batch; ``bf16``: under CPU bf16 autocast. ``model`` is modified (grads)."""
    batch = random_batch(batch_size, torch.Generator().manual_seed(0))
    generator = torch.Generator().manual_seed(0)
    net, mask = model.net, model.robot_mask

    def step():
        with torch.autocast("cpu", dtype=torch.bfloat16, enabled=bf16, cache_enabled=False):
            terms, _ = net.losses(batch, mask, generator=generator)
        terms["loss"].backward()
        net.zero_grad(set_to_none=True)

    for _ in range(warmup):
        step()
    start = time.perf_counter()
    for _ in range(steps):
        step()
    return (time.perf_counter() - start) / steps


def probe_bf16(model, batch_size: int, use_cache: bool = True) -> dict:
    """fp32 vs bf16-autocast seconds per training step of a copy of ``model`` (global RNG state
    untouched), ``{"fp32_s", "bf16_s", "speedup"}``; cached (see the module docstring)."""
    batch_size = max(1, min(int(batch_size), 32))
    key = probe_key(model, batch_size)
    if use_cache:
        hit = _read_cache().get(key)
        if hit is not None:
            return hit
    with torch.random.fork_rng(devices=[]):
        probe = copy.deepcopy(model).cpu().train()
        fp32 = time_training_steps(probe, batch_size, bf16=False)
        bf16 = time_training_steps(probe, batch_size, bf16=True)
        fp32 = min(fp32, time_training_steps(probe, batch_size, bf16=False, warmup=0))  # the quieter of two
        bf16 = min(bf16, time_training_steps(probe, batch_size, bf16=True, warmup=0))
    result = {"fp32_s": round(fp32, 4), "bf16_s": round(bf16, 4), "speedup": round(fp32 / bf16, 3)}
    if use_cache:
        _write_cache(key, result)
    return result


def _on_cuda(trainer_cfg) -> bool:
    accelerator = str(trainer_cfg.get("accelerator", "cpu")).lower()
    if accelerator in ("gpu", "cuda"):
        return True
    return accelerator == "auto" and torch.cuda.is_available()


def _multi_process(trainer_cfg) -> bool:
    strategy = str(trainer_cfg.get("strategy", "") or "")
    devices = trainer_cfg.get("devices", 1)
    return "ddp" in strategy or str(devices) not in ("1", "[0]")


def resolve_precision(trainer_cfg, model=None, batch_size: int = 32, log=print) -> str:
    """The Lightning precision string ``trainer_cfg.precision`` stands for (see module docstring)."""
    precision = str(trainer_cfg.get("precision", "32-true") or "32-true")
    if precision not in PRECISIONS:
        raise ConfigError(f"trainer.precision must be one of {', '.join(PRECISIONS)}; got {precision!r}")
    if precision == "32":
        return "32-true"
    if precision != "auto":
        return precision
    if _on_cuda(trainer_cfg):
        return "bf16-mixed" if (not torch.cuda.is_available() or torch.cuda.is_bf16_supported()) else "16-mixed"
    flags = cpu_bf16_flags()
    if not flags:
        return "32-true"
    if model is None:
        return "32-true"
    batch_size = max(1, min(int(batch_size), 32))
    if _multi_process(trainer_cfg):
        hit = _read_cache().get(probe_key(model, batch_size))
        return "bf16-mixed" if hit and hit["speedup"] >= MIN_SPEEDUP else "32-true"
    result = probe_bf16(model, batch_size)
    choice = "bf16-mixed" if result["speedup"] >= MIN_SPEEDUP else "32-true"
    if log is not None:
        log(f"[zoo.fit] precision auto → {choice} (CPU {'/'.join(flags)}; training step at batch {batch_size}: "
            f"fp32 {result['fp32_s']:.3f} s, bf16 {result['bf16_s']:.3f} s, ×{result['speedup']:.2f})")
    return choice


def precision_plugin(precision: str, trainer_cfg):
    """A Lightning precision plugin for a mixed precision (autocast in the training step only), or
    ``None`` for the others (then pass ``precision=`` to the Trainer)."""
    if precision not in ("bf16-mixed", "16-mixed"):
        return None
    return TrainingOnlyMixedPrecision(precision, "cuda" if _on_cuda(trainer_cfg) else "cpu")


class TrainingOnlyMixedPrecision(MixedPrecision):
    """Lightning's ``MixedPrecision`` with autocast in ``training_step`` only: validation, test and
    predict steps run in float32 (their losses, latent distances and reconstruction errors are the
    ones detection and the reports use)."""

    @contextlib.contextmanager
    def val_step_context(self):
        yield

    @contextlib.contextmanager
    def test_step_context(self):
        yield

    @contextlib.contextmanager
    def predict_step_context(self):
        yield
