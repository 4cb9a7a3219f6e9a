"""zoo/paper.py holds the paper's numbers once; their old homes re-export the same objects."""

from __future__ import annotations

import subprocess
import sys

import zoo.paper as paper


def test_old_names_are_the_paper_module_objects():
    import zoo.evaluate
    import zoo.reproduce
    import zoo.rl.evaluate

    assert zoo.evaluate.PAPER_TABLE_II is paper.PAPER_TABLE_II
    assert zoo.evaluate.PAPER_NAMES is paper.PAPER_NAMES
    assert zoo.rl.evaluate.PAPER_TABLE_I is paper.PAPER_TABLE_I
    assert zoo.rl.evaluate.PAPER_CCM is paper.PAPER_CCM
    assert zoo.reproduce.PAPER_SETTINGS is paper.PAPER_SETTINGS
    assert zoo.reproduce.PAPER_MODELS is paper.PAPER_MODELS


def test_table_i_columns_are_the_evaluated_conditions():
    from zoo.rl.evaluate import CONDITIONS, DIAGNOSTIC_CONDITIONS

    # Table I's seven first, then the diagnostic conditions beyond the paper (never a paper column)
    assert tuple(CONDITIONS) == paper.TABLE_I_CONDITIONS + DIAGNOSTIC_CONDITIONS
    assert not set(DIAGNOSTIC_CONDITIONS) & set(paper.PAPER_TABLE_I["ccm"])
    assert set(paper.PAPER_TABLE_I) == set(paper.PAPER_MODELS)
    assert paper.PAPER_TABLE_I["ccm"]["normal"] == 96.7 and paper.PAPER_TABLE_I["ccm"]["rgb_comp"] == 80.7
    assert paper.PAPER_TABLE_I["ccm_no_force"]["force_comp"] is None
    assert paper.PAPER_CCM == paper.PAPER_TABLE_I["ccm"]
    assert set(paper.PAPER_TABLE_II) == set(paper.PAPER_MODELS) - {"ss_ccm"}
    assert paper.PAPER_TABLE_II["ccm"] == {"depth": 1.00, "rgb": 0.98, "force": 0.97}
    assert set(paper.PAPER_NAMES) == set(paper.PAPER_MODELS)


def test_paper_module_imports_nothing_of_zoo():
    code = "import sys, zoo.paper; print(sorted(m for m in sys.modules if m.startswith('zoo')))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "['zoo', 'zoo.paper']"
