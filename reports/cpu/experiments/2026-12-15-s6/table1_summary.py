"""Table I rows (mean ± std over policies) from zoo.rl.evaluate ``success.csv`` files.

    python reports/cpu/experiments/2026-12-15-s6/table1_summary.py NAME=CSV[,CSV…] …

Each argument is one row: its name, then the success.csv of each policy in it (one policy per file,
or several policies in one file). Prints the paper's Table I columns as a Markdown table.
"""

from __future__ import annotations

import csv
import sys

import numpy as np

CONDITIONS = ["normal", "rgb_comp", "rgb_uncomp", "depth_comp", "depth_uncomp", "force_comp", "force_uncomp"]


def main() -> None:
    print("| row | policies | " + " | ".join(CONDITIONS) + " |")
    print("|---|---:|" + "---:|" * len(CONDITIONS))
    for arg in sys.argv[1:]:
        name, _, files = arg.partition("=")
        per: dict[str, dict[str, float]] = {}
        for path in files.split(","):
            with open(path) as f:
                for r in csv.DictReader(f):
                    per.setdefault(r["policy"], {})[r["condition"]] = 100 * float(r["success_rate"])
        cells = []
        for c in CONDITIONS:
            v = [p[c] for p in per.values() if c in p]
            cells.append("–" if not v else f"{np.mean(v):.1f} ± {np.std(v):.1f}" if len(v) > 1 else f"{v[0]:.1f}")
        print(f"| {name} | {len(per)} | " + " | ".join(cells) + " |")


if __name__ == "__main__":
    main()
