"""The paper's numbers, in one place: Lee, Tan, Zhu, Bohg, *Detect, Reject, Correct: Crossmodal
Compensation of Corrupted Sensors*, ICRA 2021.

Everything that sets ours beside the paper reads from here: ``zoo.evaluate`` (Table II beside our
AUROCs), ``zoo.rl.evaluate`` (Table I beside our success rates), ``zoo.report`` (both tables, the
profile's cuts against the paper's settings) and ``zoo.reproduce`` (the paper's models, display
names). The old homes (``zoo.evaluate.PAPER_TABLE_II``, ``zoo.rl.evaluate.PAPER_TABLE_I``, …)
re-export these objects. Nothing here imports anything: any module may import it.
"""

from __future__ import annotations

#: The paper's six models, as zoo model names (``configs/model/<name>.yaml``).
PAPER_MODELS = ("ccm", "mfm", "recon_ccm", "ss_ccm", "ccm_no_dist", "ccm_no_force")

#: zoo model name → the paper's name for it.
PAPER_NAMES = {"ccm": "CCM", "mfm": "MFM", "recon_ccm": "Recon CCM", "ccm_no_dist": "CCM No Dist",
               "ccm_no_force": "CCM No Force", "ss_ccm": "SS CCM"}

#: The paper's settings ("Implementation Details"), for the report's list of what a profile cuts.
PAPER_SETTINGS = {"epochs": 75, "batch_size": 64, "rl_frames": 750_000, "rl_seeds": 3, "trials": 50,
                  "representation_fits": 1, "rl_algorithm": "pure SAC", "rl_policy_kept": "the final one"}

#: Table I's columns, as ``zoo.rl.evaluate.CONDITIONS`` names them (same order).
TABLE_I_CONDITIONS = ("normal", "rgb_comp", "rgb_uncomp", "depth_comp", "depth_uncomp", "force_comp",
                      "force_uncomp")

#: Table I (success %, 50 trials × 3 seeds per model; None: n/a): model → condition → value.
PAPER_TABLE_I: dict[str, dict[str, float | None]] = {
    name: dict(zip(TABLE_I_CONDITIONS, row, strict=True)) for name, row in {
        "ccm": (96.7, 80.7, 29.3, 82.0, 0.7, 78.0, 81.3),
        "mfm": (100.0, 8.7, 50.0, 0.7, 0.7, 57.3, 18.7),
        "recon_ccm": (81.3, 71.3, 69.3, 67.3, 2.0, 69.3, 72.0),
        "ss_ccm": (43.3, 40.7, 6.0, 4.7, 2.0, 38.7, 30.0),
        "ccm_no_dist": (99.3, 0.7, 28.0, 3.3, 0.0, 30.0, 22.0),
        "ccm_no_force": (96.7, 78.7, 5.3, 44.7, 14.0, None, None),
    }.items()}
#: CCM's row of Table I (the reference bars of the success-rate chart).
PAPER_CCM = PAPER_TABLE_I["ccm"]

#: Table II (detection AUROC for depth, image, force; None: not applicable). The paper has no
#: SS CCM row (it detects with its Recon CCM).
PAPER_TABLE_II: dict[str, dict[str, float | None]] = {
    "ccm": {"depth": 1.00, "rgb": 0.98, "force": 0.97},
    "mfm": {"depth": 1.00, "rgb": 0.97, "force": 0.89},
    "recon_ccm": {"depth": 1.00, "rgb": 0.98, "force": 0.98},
    "ccm_no_dist": {"depth": 1.00, "rgb": 0.95, "force": 0.92},
    "ccm_no_force": {"depth": 1.00, "rgb": 0.97, "force": None},
}

__all__ = ["PAPER_CCM", "PAPER_MODELS", "PAPER_NAMES", "PAPER_SETTINGS", "PAPER_TABLE_I", "PAPER_TABLE_II",
           "TABLE_I_CONDITIONS"]
