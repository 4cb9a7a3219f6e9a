"""Table I rows of the CCM policies of sessions 12 and 13 (two machines), per policy and pooled.

    .venv/bin/python pooled_rows.py reports/cpu/ccm_s12_2026-12-15 reports/cpu/ccm_s13_2026-12-18

Reads each folder's ``stages/rl_evaluate__*.json`` records; for each plain Table I policy and its
``+texture_corrected`` refit (zoo.fit's defaults): success (%) per condition. The refit records
carry the Table I policy's own Normal / Not Comp. rows (marked ``from``).
"""
import json
import sys
from pathlib import Path

import numpy as np

CONDS = ("normal", "rgb_comp", "rgb_uncomp", "depth_comp", "depth_uncomp", "force_comp", "force_uncomp")
rows = {}
for folder in sys.argv[1:]:
    for rec in sorted(Path(folder, "stages").glob("rl_evaluate__*.json")):
        r = json.loads(rec.read_text())["result"]
        name = rec.stem.removeprefix("rl_evaluate__")
        if "+" in name and "+texture_corrected-" not in name:
            continue
        row = "texture_corrected" if "+texture_corrected-" in name else "paper"
        rows.setdefault(row, []).append((Path(folder).name, name, {x["condition"]: 100 * x["success_rate"]
                                                                  for x in r["rows"]}))
for row, pols in rows.items():
    print(f"## {row}")
    print("| run | policy | " + " | ".join(CONDS) + " |")
    for run, name, rates in pols:
        print(f"| {run} | {name} | " + " | ".join(f"{rates[c]:.1f}" if c in rates else "–" for c in CONDS) + " |")
    for label, sel in (("pooled", pols), *((run, [p for p in pols if p[0] == run]) for run in dict.fromkeys(p[0] for p in pols))):
        cells = []
        for c in CONDS:
            v = [p[2][c] for p in sel if c in p[2]]
            cells.append(f"{np.mean(v):.1f} ± {np.std(v):.1f} (n={len(v)})" if v else "–")
        print(f"| {label} | mean ± std | " + " | ".join(cells) + " |")
    print()
