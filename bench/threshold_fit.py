"""What zoo.fit spends after training: the detection thresholds and the re-fusion correction.

    OMP_NUM_THREADS=1 MUJOCO_GL=egl .venv/bin/python bench/threshold_fit.py --run runs/demo/ccm
        [--setting 320:4096 640:null] [--batch-size 32] [--correction] [--before] [--s20-search]

In one process, 1 torch thread, on the run's weights and the default dataset batched as the fit
batches it (``experiment=cpu``: 32): for each ``FRAMES:MEMORY`` setting
(``callbacks.thresholds.max_frames`` : ``memory_frames``, ``null`` = every frame), the wall time
of the clean memory pass alone and of the whole :meth:`ThresholdCallback.fit_thresholds` (memory,
clean statistics, clean and corrupted validation passes, ROC), under the run's own
``detection.score``, and the thresholds it fitted (into the loaded model: printed beside the run's own); with ``--correction``, the correction's fit (``callbacks.correction``'s
default kind) once. ``320:4096`` is what a fit at batch 32 did before session 20 (10 batches, the
4096-frame memory cap), ``640:null`` the defaults since; ``--before`` also times each setting as a
corrupted pass ran before session 20 (every modality's features measured, the corrupted one's
kept: the same thresholds); ``--s20-search`` also times each setting with session 20's searches
(:func:`session20_searches`: the same thresholds up to the float32 product's error on force
novelty). Ratios are within this run only.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import time

import torch

from zoo.cli import compose
from zoo.evaluation.metrics import load_run, model_datamodule
from zoo.models.correction import CorrectionCallback
from zoo.models.detection import ThresholdCallback
from zoo.models.detection.callback import memory_split
from zoo.models.detection.thresholds import ThresholdFitter
from zoo.provenance import cpu_name


def _setting(text: str) -> tuple[str, int, int | None]:
    """``FRAMES:MEMORY`` (MEMORY ``null``: every frame) as (text, frames, memory); argparse's one-line error else."""
    try:
        frames, memory = text.split(":")
        return text, int(frames), None if memory == "null" else int(memory)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not FRAMES:MEMORY (e.g. 640:null)") from None


@contextlib.contextmanager
def session20_searches():
    """Session 20's code paths, for a before/after in one run: force novelty as a float32
    |q|² − 2q·k + |k|² product over every stored reading (chunks of 4M distances), a row-wise
    ``torch.unique`` per image cell, and the h5py group and dataset looked up by name per sample."""
    from zoo.datamodules.hdf5 import open_dataset
    from zoo.datamodules.samples import PegInsertionSplit
    from zoo.models.detection import memory as memory_module
    from zoo.models.detection.memory import CleanMemory

    def reading_novelty(self, m, x):
        keys = self.memory[m].to(x.device)
        q = x.float().reshape(-1, x.shape[-1])
        step = max(1, 4 * 1024 * 1024 // len(keys))
        nearest = torch.cat([torch.cdist(q[i:i + step], keys, compute_mode="use_mm_for_euclid_dist").amin(dim=1)
                             for i in range(0, len(q), step)])
        return nearest.reshape(x.shape[:-1])

    def distinct_per_cell(stored):
        n, c, h, w = stored.shape
        distinct = [torch.unique(v, dim=0) for v in stored.permute(2, 3, 0, 1).reshape(h * w, n, c)]
        k = max(len(d) for d in distinct)
        out = torch.stack([torch.cat([d, d[:1].expand(k - len(d), c)]) for d in distinct])
        return out.reshape(h, w, k, c).permute(2, 3, 0, 1).contiguous()

    def group(self, i):
        ref = self.table.episodes[self.table.episode[i]]
        f = self._files.get(ref.path)
        if f is None:
            f = self._files[ref.path] = open_dataset(ref.path)
        return f["episodes"][ref.group]

    saved = (CleanMemory.reading_novelty, memory_module._distinct_per_cell, PegInsertionSplit._group)
    CleanMemory.reading_novelty, memory_module._distinct_per_cell, PegInsertionSplit._group = (
        reading_novelty, distinct_per_cell, group)
    try:
        yield
    finally:
        CleanMemory.reading_novelty, memory_module._distinct_per_cell, PegInsertionSplit._group = saved


def _thresholds(model) -> str:
    t = model.thresholds
    return " / ".join(f"{m} {float(getattr(t, f'threshold_{m}').flatten()[0]):.6f}" for m in t.modalities)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--run", required=True, help="a zoo.fit run directory")
    parser.add_argument("--data-dir", default="data/default")
    parser.add_argument("--batch-size", type=int, default=32)
    parser.add_argument("--setting", nargs="+", type=_setting, default=["320:4096", "640:null"], help="FRAMES:MEMORY")
    parser.add_argument("--correction", action="store_true", help="also time the correction's fit")
    parser.add_argument("--s20-search", action="store_true",
                        help="also time each setting with session 20's searches (force novelty as a float32 "
                             "product over every stored reading, a unique per image cell, h5py lookups per sample)")
    parser.add_argument("--before", action="store_true",
                        help="also time each setting as before session 20: a corrupted pass measured every "
                             "modality's features (and kept the corrupted one's)")
    args = parser.parse_args()
    torch.set_num_threads(1)
    cfg = compose("fit", [f"data.dir={args.data_dir}", f"data.batch_size={args.batch_size}", "run_dir=/tmp/unused"])
    model = load_run(args.run)
    score = model.thresholds.score_name
    dm = model_datamodule(cfg.data, model)
    spec = {k: v for k, v in cfg.callbacks.thresholds.items() if k != "_target_"}
    print(f"{cpu_name()}, torch {torch.__version__}, 1 thread, OMP_NUM_THREADS={os.environ.get('OMP_NUM_THREADS')}, "
          f"load {os.getloadavg()[0]:.1f}; run {args.run}, score {score}, batch {args.batch_size}")
    print("the run's own thresholds:", _thresholds(model))
    print("| max_frames : memory_frames | memory frames kept | memory pass s | whole threshold fit s | thresholds |")
    print("|---|---:|---:|---:|---|")
    settings = [_setting(t) if isinstance(t, str) else t for t in args.setting]  # argparse types given values only
    runs = [(t, b, old) for t in settings for b in ([True, False] if args.before else [False])
            for old in ([True, False] if args.s20_search else [False])]
    for (text, frames, memory), before, old in runs:
        callback = ThresholdCallback(**{**spec, "score": score, "max_frames": frames, "memory_frames": memory})
        searches = session20_searches() if old else contextlib.nullcontext()
        if old:
            text = f"{text} (session 20's searches)"
        if before:
            measure = callback._measure
            callback._measure = lambda pl_module, batch, fitter, only=None, measure=measure: measure(
                pl_module, batch, fitter)
            text = f"{text} (before: every modality's features)"
        fitter = ThresholdFitter(modalities=model.thresholds.modalities, score=score)
        with searches:
            memory_loader, _ = memory_split(dm.train_dataloader(), memory, frames)
            start = time.perf_counter()
            with torch.no_grad():
                callback.fit_memory([memory_loader], fitter)
            memory_s = time.perf_counter() - start
            start = time.perf_counter()
            callback.fit_thresholds(model, dm.val_dataloader(), dm.train_dataloader(), model.robot_mask)
            whole_s = time.perf_counter() - start
        print(f"| {text} | {len(memory_loader.dataset)} | {memory_s:.1f} | {whole_s:.1f} | {_thresholds(model)} |",
              flush=True)
    if args.correction:
        corr = {k: v for k, v in cfg.callbacks.correction.items() if k != "_target_"}
        start = time.perf_counter()
        CorrectionCallback(**corr).fit_correction(model, dm)
        print(f"correction ({corr['kind']}): {time.perf_counter() - start:.1f} s")


if __name__ == "__main__":
    main()
