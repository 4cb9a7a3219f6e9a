"""Table I rows of the CCM policies of reproduction folders (sessions 12–14), per policy and pooled by row.

    .venv/bin/python pooled_rows.py reports/cpu/ccm_s12_2026-12-15 reports/cpu/ccm_s13_2026-12-18 \
        reports/cpu/ccm_s14_2026-12-19

Reads each folder's ``stages/rl_evaluate__*.json`` records. A record's row is what its stage name
adds to the model label: ``rl_evaluate/ccm.seed1-seed0`` is the paper's row (plain SAC, ``fused``
detection), ``…+texture_corrected-seed0`` the same policy on its refit checkpoint, and
``…+texture_corrected+dropout-seed0`` a modality-dropout SAC policy trained and evaluated there.
Prints success (%) per condition, then mean ± std over the policies of each row (all folders, then
per folder).
"""
import json
import sys
from pathlib import Path

import numpy as np

CONDS = ("normal", "rgb_comp", "rgb_uncomp", "depth_comp", "depth_uncomp", "force_comp", "force_uncomp")


def row_of(stage: str) -> str:
    """``ccm.seed1+texture_corrected+dropout-seed0`` → ``texture_corrected+dropout``; no ``+``: paper."""
    label = stage.rsplit("-seed", 1)[0]
    return label.split("+", 1)[1] if "+" in label else "paper"


rows: dict[str, list[tuple[str, str, dict[str, float]]]] = {}
for folder in sys.argv[1:]:
    for rec in sorted(Path(folder, "stages").glob("rl_evaluate__*.json")):
        name = rec.stem.removeprefix("rl_evaluate__")
        rates = {x["condition"]: 100 * x["success_rate"] for x in json.loads(rec.read_text())["result"]["rows"]}
        rows.setdefault(row_of(name), []).append((Path(folder).name, name, rates))

for row, pols in rows.items():
    print(f"## {row}")
    print("| run | policy | " + " | ".join(CONDS) + " |")
    print("|---|---|" + "---:|" * len(CONDS))
    for run, name, rates in pols:
        print(f"| {run} | {name} | " + " | ".join(f"{rates[c]:.1f}" if c in rates else "–" for c in CONDS) + " |")
    runs = list(dict.fromkeys(p[0] for p in pols))
    for label, sel in (("pooled", pols), *((run, [p for p in pols if p[0] == run]) for run in runs)):
        cells = []
        for c in CONDS:
            v = [p[2][c] for p in sel if c in p[2]]
            cells.append(f"{np.mean(v):.1f} ± {np.std(v):.1f} (n={len(v)})" if v else "–")
        print(f"| {label} | mean ± std | " + " | ".join(cells) + " |")
    print()
