"""``python -m zoo.demo [fit overrides…]`` (``make demo``): the main job on the embedded default.

1. data — the embedded default dataset is collected into ``data/default`` on first use;
2. fit — CCM (PoE) with the CPU default (``configs/experiment/cpu.yaml``) into ``runs/demo/ccm``
   (rerun: resumes, or reuses the finished run), OOD thresholds and the learned re-fusion correction
   fitted after training;
3. evaluate — detection AUROC per modality and corruption kind, detection accuracy, false
   rejections and latent distances on the test split, written to ``runs/demo/evaluation``.

Extra arguments are Hydra overrides of the fit, e.g. ``python -m zoo.demo model=mfm``.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

from zoo.cli import compose
from zoo.collect import format_summary, summarise
from zoo.errors import exit_on_user_error
from zoo.evaluate import evaluate
from zoo.fit import check_override_names, fit

RUN_ROOT = Path("runs/demo")


@exit_on_user_error
def main(argv: list[str] | None = None) -> None:
    overrides = list(sys.argv[1:] if argv is None else argv)
    check_override_names(overrides)
    start = time.perf_counter()
    fit_cfg = compose("fit", [*overrides])
    run_dir = RUN_ROOT / fit_cfg.model.name
    fit_cfg = compose("fit", [f"run_dir={run_dir}", *overrides])
    print(f"[demo] 1/3 data: {fit_cfg.data.dir} (collected on first use)")
    print(f"[demo] 2/3 fit {fit_cfg.model.name} ({fit_cfg.fusion.name}) into {run_dir}")
    metrics, objects = fit(fit_cfg)
    fitted = time.perf_counter()
    print(f"[demo] data and fit took {fitted - start:.0f} s")
    print(f"[demo] dataset: {format_summary(summarise(fit_cfg.data.dir))}")
    val = {k.removeprefix("val/"): round(v, 4) for k, v in sorted(metrics.items()) if k.startswith("val/")}
    print(f"[demo] final validation: {val}")
    out = RUN_ROOT / "evaluation"
    print(f"[demo] 3/3 evaluate on the test split into {out}")
    # every 4th test frame (~490 samples, all 16 test episodes): the default score decodes 4x per
    # sample and corruption kind, and the demo stays within minutes on 2 CPU cores
    eval_cfg = compose("evaluate", [f"runs=[{run_dir}]", f"data.dir={fit_cfg.data.dir}", f"out_dir={out}", "stride=4"])
    _, paths = evaluate(eval_cfg)
    print(Path(paths["markdown"]).read_text())
    print(f"[demo] evaluation took {time.perf_counter() - fitted:.0f} s")
    print(f"[demo] done in {time.perf_counter() - start:.0f} s; tensorboard --logdir {fit_cfg.tb_root}")


if __name__ == "__main__":
    main()
