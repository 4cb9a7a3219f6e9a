"""Latency of ``encode`` and ``compensate`` at batch 1 on CPU (CCM, PoE by default).

    .venv/bin/python bench/compensate_latency.py [--checkpoint PATH [PATH ...]] [--calls 200] [--warmup 20]
                                                 [--threads N] [--model ccm] [--fusion poe] [--json]

Without ``--checkpoint`` a freshly built model (``zoo.models.build_model``) is used, its
thresholds fitted (label-free quantile 0.99) and its z-score statistics set from reconstruction
errors on random contract batches — detection outcomes are meaningless, the timing is not.
Each operation is called ``--warmup`` times, then timed ``--calls`` times one by one
(``time.perf_counter``); p50/p99 in milliseconds. All under ``torch.no_grad()``, ``eval()``.
Several checkpoints (e.g. one fit's thresholds refit under different ``detection.score``\ s with
``zoo.refit``) are timed one after the other in the same process, each row naming the score, and a
last table sets each one's ``compensate (clean)`` beside its ``encode``.

Rows:
* ``encode``: one full encoder pass + fusion (z from all modalities).
* ``compensate (clean)``: encoder pass + detection (decoders on the fused z) + fusion, nothing rejected.
* ``compensate (rgb NaN → rejected)``: the same with the rgb tensor NaN, so rgb is rejected and
  z' is re-fused from the remaining experts.
* ``encode_experts``: the encoder pass alone; ``detect(experts=…)``: reconstruction + thresholds
  from a given encoder pass; ``fuse(experts, drop=(m,))``: re-fusion alone — the whole price of
  rejecting a modality once the experts exist (no second encoder pass).
"""

from __future__ import annotations

import argparse
import json
import platform
import time

import torch

from zoo.datamodules.contract import DROPPABLE, random_batch
from zoo.models import build_model

TARGET_MS = 25.0


def fit_random_thresholds(model, batches: int = 4, batch_size: int = 8) -> None:
    g = torch.Generator().manual_seed(0)
    errors: dict[str, list] = {}
    with torch.no_grad():
        for _ in range(batches):
            for m, e in model.reconstruction_errors(random_batch(batch_size, g)).items():
                errors.setdefault(m, []).append(e)
    cat = {m: torch.cat(v) for m, v in errors.items()}
    model.thresholds.fit_quantile(cat, 0.99)
    model.thresholds.fit_train_stats(cat)


def time_calls(fn, calls: int, warmup: int) -> list[float]:
    for _ in range(warmup):
        fn()
    out = []
    for _ in range(calls):
        t = time.perf_counter()
        fn()
        out.append((time.perf_counter() - t) * 1e3)
    return out


def pct(xs: list[float], q: float) -> float:
    return float(torch.quantile(torch.tensor(xs, dtype=torch.float64), q))


def time_model(model, calls: int, warmup: int) -> list[dict]:
    """The rows above for one model (thresholds fitted)."""
    batch = random_batch(1, torch.Generator().manual_seed(1))
    nan_rgb = dict(batch, rgb=torch.full_like(batch["rgb"], float("nan")))
    drop = next(m for m in DROPPABLE if m in model.net.modalities)
    with torch.no_grad():
        experts = model.encode_experts(batch)
        _, det = model.compensate(nan_rgb)
        assert det.rejected_names() == ["rgb"], det.rejected_names()
        ops = {
            "encode": lambda: model.encode(batch),
            "compensate (clean)": lambda: model.compensate(batch),
            "compensate (rgb NaN → rejected)": lambda: model.compensate(nan_rgb),
            "encode_experts (encoder pass)": lambda: model.encode_experts(batch),
            "detect(experts=…) (decoders + thresholds)": lambda: model.detect(batch, experts=experts),
            f"fuse(experts, drop=({drop!r},)) (re-fusion)": lambda: model.fuse(experts, drop=(drop,)),
        }
        rows = []
        for name, fn in ops.items():
            ms = time_calls(fn, calls, warmup)
            rows.append({"op": name, "p50_ms": pct(ms, 0.5), "p99_ms": pct(ms, 0.99), "calls": calls,
                         "score": model.detector.thresholds.score_name})
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--checkpoint", nargs="+", default=None, help="zoo checkpoints (default: a fresh model)")
    parser.add_argument("--model", default="ccm")
    parser.add_argument("--fusion", default="poe")
    parser.add_argument("--calls", type=int, default=200)
    parser.add_argument("--warmup", type=int, default=20)
    parser.add_argument("--threads", type=int, default=None, help="torch threads (default: torch's, all cores)")
    parser.add_argument("--json", action="store_true", help="print JSON rows only")
    args = parser.parse_args()
    if args.calls < 1 or args.warmup < 0:
        parser.error("--calls must be ≥ 1 and --warmup ≥ 0")
    if args.threads:
        torch.set_num_threads(args.threads)

    models = []
    if args.checkpoint:
        from zoo.models.registry import load_model

        models = [(path, load_model(path)) for path in args.checkpoint]
    else:
        model = build_model(args.model, args.fusion).eval()
        fit_random_thresholds(model)
        models = [(f"fresh {args.model} ({args.fusion}), thresholds fitted on random errors", model)]
    for source, model in models:
        if not model.detector.thresholds.fitted:
            raise SystemExit(f"error: {source}: detection thresholds are not fitted")
    timed = [(source, time_model(model, args.calls, args.warmup)) for source, model in models]

    if args.json:
        print(json.dumps([dict(r, checkpoint=source) for source, rows in timed for r in rows]))
        return
    for source, rows in timed:
        print(f"{source} (detection.score={rows[0]['score']}); batch 1, CPU, torch {torch.__version__}, "
              f"{torch.get_num_threads()} threads, {platform.processor() or platform.machine()}; "
              f"{args.warmup} warm-up + {args.calls} timed calls")
        print()
        print("| op | p50 ms | p99 ms |")
        print("|---|---:|---:|")
        for r in rows:
            print(f"| {r['op']} | {r['p50_ms']:.2f} | {r['p99_ms']:.2f} |")
        enc = rows[3]["p50_ms"]
        fuse = rows[5]["p50_ms"]
        comp = rows[1]["p50_ms"]
        print()
        print(f"re-fusion / encoder pass: {fuse / enc:.4f} ({fuse:.3f} ms vs {enc:.2f} ms); "
              f"compensate p50 {comp:.2f} ms, target ≤ {TARGET_MS:.0f} ms: {'met' if comp <= TARGET_MS else 'NOT met'}")
        print()
    if len(timed) > 1:
        print("| detection.score | encode p50 ms | compensate (clean) p50 ms | compensate / encode |")
        print("|---|---:|---:|---:|")
        for _, rows in timed:
            enc, comp = rows[0]["p50_ms"], rows[1]["p50_ms"]
            print(f"| `{rows[0]['score']}` | {enc:.2f} | {comp:.2f} | {comp / enc:.2f} |")


if __name__ == "__main__":
    main()
