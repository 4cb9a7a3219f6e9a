"""Print score_selection.py's JSON lines as a table:  python show_selection.py score_selection_val.jsonl"""
import sys, json
from zoo.corruptions import KINDS, HELD_OUT_KINDS
for l in open(sys.argv[1]):
    if not l.startswith('{'): continue
    d = json.loads(l)
    print(f"== {d['score']} n={d['n']} fit {d['fit_s']}s total {d['s']}s  FR roc {d['fr_roc']:.3f} conformal {d['fr_conformal']:.3f}")
    for m in KINDS:
        for group, ks in (("paper", KINDS[m]), ("held-out", HELD_OUT_KINDS.get(m, ()))):
            print(f"  {m:5s} {group:8s}", "  ".join(f"{k}: {d['auroc'][m+'/'+k]:.3f} r{d['acc']['roc:'+m+'/'+k]:.2f} c{d['acc']['conformal:'+m+'/'+k]:.2f}" for k in ks))
