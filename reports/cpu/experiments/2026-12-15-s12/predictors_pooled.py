"""Spearman ρ of each offline predictor with Comp. success over every (policy, representation,
modality) point of a REPORT.md's "Offline predictors vs Table I" table: the refit rows included
(the report's own "across models" leaves every variant row out).

usage: python predictors_pooled.py ../../ccm_s12_2026-12-15/REPORT.md
"""
import sys

from scipy.stats import spearmanr

section = open(sys.argv[1]).read().split("## Offline predictors vs Table I")[1].split("Spearman")[0]
points = []
for line in section.splitlines():
    cells = [c.strip() for c in line.split("|")[1:-1]]
    if len(cells) == 7 and cells[0] not in ("policy", "---"):
        points.append((cells[1], *map(float, cells[2:6])))
print(f"{len(points)} points")
for name, i in (("fixed-probe error", 1), ("shift (mm-equiv.)", 2), ("action change Δa", 3)):
    per = [spearmanr([p[i] for p in points if p[0] == m], [p[4] for p in points if p[0] == m]).correlation
           for m in ("image", "depth", "force")]
    pooled = spearmanr([p[i] for p in points], [p[4] for p in points]).correlation
    print(f"{name}: pooled {pooled:+.2f}; image / depth / force {per[0]:+.2f} / {per[1]:+.2f} / {per[2]:+.2f}")
