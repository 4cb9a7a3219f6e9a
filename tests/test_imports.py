"""#14: every zoo module imports on its own (no import cycle, whatever is imported first), and
imports sit at the top of their module unless they load a heavy optional dependency."""

from __future__ import annotations

import ast
import json
import os
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
ZOO = REPO / "zoo"

#: Heavy optional dependencies a function may import where it first needs them, so that its module
#: imports (and is fast) without them: the simulator (robosuite, MuJoCo), plotting (matplotlib),
#: OpenCV, and scipy (force novelty's k-d tree; ``zoo.reporting.common.spearman`` falls back to
#: numpy without it, which tests/test_reproduce.py checks by hiding it).
HEAVY_OPTIONAL = ("robosuite", "mujoco", "matplotlib", "cv2", "scipy")
#: zoo's simulator: these import robosuite and MuJoCo at their top (``zoo.envs`` loads
#: ``PegInsertionEnv`` from ``zoo.envs.peg_insertion`` on first use).
SIMULATOR_MODULES = ("zoo.envs.peg_insertion",)
SIMULATOR_NAMES = {"zoo.envs": {"PegInsertionEnv"}}

#: (file, imported module) -> why that import must stay inside a function. Keep this list short.
EXCEPTIONS = {
    ("zoo/__init__.py", "zoo.models.registry"):
        "the package root imports nothing, so `import zoo.paper` / `import zoo.provenance` load no other "
        "zoo module and no torch (tests/test_paper.py, tests/test_provenance.py); zoo.load_model and "
        "zoo.list_models load the model stack when called",
    ("zoo/provenance.py", "torch"):
        "zoo.provenance imports neither torch nor other zoo modules (tests/test_provenance.py); "
        "machine() loads torch only when asked",
    ("zoo/datamodules/peg_insertion.py", "zoo.collect"):
        "prepare_data runs the collector only for an empty data.dir; zoo.collect writes this package's "
        "format (zoo.datamodules.hdf5), so importing it at the top would close the cycle "
        "zoo.collect -> zoo.datamodules -> zoo.collect",
}

#: Not scanned for function-level imports (none: every zoo module is)
NOT_SCANNED: tuple[str, ...] = ()


def zoo_modules() -> list[str]:
    """Every module of the zoo package, by dotted name (packages by their own name)."""
    names = []
    for path in sorted(ZOO.rglob("*.py")):
        parts = path.relative_to(REPO).with_suffix("").parts
        names.append(".".join(parts[:-1] if parts[-1] == "__init__" else parts))
    return names


def _imported_module(node: ast.Import | ast.ImportFrom, alias: ast.alias, package: str) -> str:
    if isinstance(node, ast.Import):
        return alias.name
    if node.level:  # relative: resolve against the file's package
        base = package.split(".")[: len(package.split(".")) - node.level + 1]
        return ".".join(base + ([node.module] if node.module else []))
    return node.module or ""


def function_level_imports(path: Path, root: Path = REPO) -> list[tuple[int, str, set[str]]]:
    """(line, imported module, names) of every import inside a function or method of ``path``
    (a file of the package tree under ``root``); module-level imports, ``if TYPE_CHECKING:`` ones
    included, are not listed."""
    parts = path.relative_to(root).with_suffix("").parts
    package = ".".join(parts[:-1])
    found = []

    def visit(node, in_function: bool) -> None:
        inside = in_function or isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef | ast.Lambda)
        if in_function and isinstance(node, ast.Import | ast.ImportFrom):
            for alias in node.names:
                found.append((node.lineno, _imported_module(node, alias, package), {alias.name}))
        for child in ast.iter_child_nodes(node):
            visit(child, inside)

    visit(ast.parse(path.read_text(), filename=str(path)), False)
    return found


def _allowed(module: str, names: set[str]) -> bool:
    top = module.split(".")[0]
    if top in HEAVY_OPTIONAL:
        return True
    if any(module == m or module.startswith(m + ".") for m in SIMULATOR_MODULES):
        return True
    return bool(names & SIMULATOR_NAMES.get(module, set()))


def test_function_level_imports_are_heavy_optional_dependencies_or_listed_exceptions():
    bad, used = [], set()
    for path in sorted(ZOO.rglob("*.py")):
        rel = path.relative_to(REPO).as_posix()
        if rel.startswith(NOT_SCANNED):
            continue
        for line, module, names in function_level_imports(path):
            if _allowed(module, names):
                continue
            if (rel, module) in EXCEPTIONS:
                used.add((rel, module))
                continue
            bad.append(f"{rel}:{line}: import of {module} inside a function (move it to the module top; a "
                       "heavy optional dependency goes in HEAVY_OPTIONAL, a real need in EXCEPTIONS)")
    assert not bad, "\n".join(bad)
    assert used == set(EXCEPTIONS), f"stale exceptions (the import is gone): {sorted(set(EXCEPTIONS) - used)}"


def test_the_scan_finds_imports_in_functions_methods_and_nested_functions(tmp_path):
    probe = tmp_path / "zoo" / "probe.py"
    probe.parent.mkdir()
    probe.write_text("import os\nfrom typing import TYPE_CHECKING\n\nif TYPE_CHECKING:\n    import torch\n\n"
                     "def f():\n    import json\n\n    def g():\n        from . import paper\n    return g\n\n"
                     "class C:\n    def m(self):\n        import matplotlib.pyplot as plt\n")
    found = [(module, names) for _, module, names in function_level_imports(probe, tmp_path)]
    assert found == [("json", {"json"}), ("zoo", {"paper"}), ("matplotlib.pyplot", {"matplotlib.pyplot"})]
    assert _allowed("matplotlib.pyplot", set()) and _allowed("zoo.envs", {"PegInsertionEnv", "ScriptedExpert"})
    assert not _allowed("zoo", {"paper"}) and not _allowed("zoo.envs.reward", {"compute_reward"})


#: Run in one interpreter: the third-party stack is imported once, then every zoo module is
#: imported in a forked child of its own, whose sys.modules holds no zoo module — a fresh process
#: for zoo's imports at a fraction of the cost of 70 interpreters each importing torch and
#: Lightning (minutes on a loaded 2-core machine).
_FORK_EACH = r"""
import importlib, json, os, sys, traceback
for heavy in ("numpy", "torch", "lightning", "hydra", "omegaconf", "torchrl", "tensordict", "torchmetrics",
              "h5py", "cv2", "tqdm", "matplotlib"):
    importlib.import_module(heavy)
assert not [m for m in sys.modules if m == "zoo" or m.startswith("zoo.")], "zoo imported by the preload"
failed = {}
for name in json.loads(sys.argv[1]):
    read, write = os.pipe()
    pid = os.fork()
    if pid == 0:
        os.close(read)
        code = 0
        try:
            importlib.import_module(name)
        except BaseException:
            os.write(write, traceback.format_exc()[-2000:].encode())
            code = 1
        os.close(write)
        os._exit(code)
    os.close(write)
    with os.fdopen(read) as f:
        err = f.read()
    _, status = os.waitpid(pid, 0)
    if status != 0:
        failed[name] = err or f"exit status {status}"
print(json.dumps(failed))
"""


def test_every_zoo_module_imports_first_in_a_fresh_process():
    modules = zoo_modules()
    assert {"zoo", "zoo.report", "zoo.reporting.rl", "zoo.reproduction.stages", "zoo.evaluation.metrics"} <= set(modules)
    env = {**os.environ, "MUJOCO_GL": "egl"}
    out = subprocess.run([sys.executable, "-c", _FORK_EACH, json.dumps(modules)], capture_output=True, text=True,
                         cwd=REPO, env=env, timeout=900)
    assert out.returncode == 0, out.stderr[-3000:]
    failed = json.loads(out.stdout.strip().splitlines()[-1])
    assert not failed, "\n\n".join(f"import {name} failed:\n{err}" for name, err in failed.items())


def test_cli_modules_import_together_in_a_fresh_interpreter():
    code = "import zoo.fit, zoo.evaluate, zoo.reproduce, zoo.rl.train, zoo.rl.evaluate, zoo.collect, zoo.demo"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=REPO)
    assert out.returncode == 0, out.stderr[-3000:]


def test_split_modules_keep_their_old_names():
    import zoo.evaluate as ev
    import zoo.report as rp
    import zoo.reproduce as rd
    import zoo.rl.train as rl_train
    import zoo.validation as val
    from zoo.config_values import check_int, check_seed
    from zoo.evaluation import metrics, outputs
    from zoo.models import checkpoints, registry
    from zoo.reporting import common, offline
    from zoo.reproduction import profile, stages
    from zoo.rl.policy import CHECKPOINT

    assert (ev.evaluate_model, ev.load_run, ev.model_label) == (metrics.evaluate_model, metrics.load_run,
                                                                metrics.model_label)
    assert (ev.write_markdown, ev.write_csv, ev.CSV_COLUMNS, ev.TABLE_ORDER) == (
        outputs.write_markdown, outputs.write_csv, outputs.CSV_COLUMNS, outputs.TABLE_ORDER)
    assert (rp.spearman, rp.AUROC_MARGIN, rp.SUCCESS_MARGIN, rp.MOD_NAMES, rp.COMP, rp.MIN_POINTS, rp.PREDICTORS) == (
        common.spearman, common.AUROC_MARGIN, common.SUCCESS_MARGIN, common.MOD_NAMES, common.COMP,
        common.MIN_POINTS, offline.PREDICTORS)
    assert callable(rp.write_report)
    assert (rd.Label, rd.Policy, rd.parse_label, rd.model_labels, rd.extra_models, rd.FUSIONS) == (
        profile.Label, profile.Policy, profile.parse_label, profile.model_labels, profile.extra_models,
        profile.FUSIONS)
    assert rd.refit_thresholds is stages.refit_thresholds and issubclass(rd.Reproduction, stages.StageRunner)
    assert (registry.load_model, registry.CheckpointError, registry.module_class, registry.FAMILIES) == (
        checkpoints.load_model, checkpoints.CheckpointError, checkpoints.module_class, checkpoints.FAMILIES)
    assert list(checkpoints.FAMILIES) == ["ccm", "mfm"]
    assert (val.check_int, val.check_seed) == (check_int, check_seed)
    assert rl_train.CHECKPOINT is CHECKPOINT == Path("checkpoints") / "last.pt"


def test_split_data_and_detection_modules_keep_their_old_names():
    from zoo.datamodules import episodes, peg_insertion, samples
    from zoo.models.detection import result, standardize, thresholds

    for name in ("SPLITS", "EpisodeRef", "SampleTable", "dataset_files", "fit_statistics", "index_episodes",
                 "split_episodes", "_as_path"):
        assert getattr(peg_insertion, name) is getattr(episodes, name), name
    assert peg_insertion.PegInsertionSplit is samples.PegInsertionSplit
    assert peg_insertion.CHECKED_ARRAYS == ("depth", "force", "proprio", "action", "ee_next", "flow")
    assert thresholds.Detection is result.Detection
    for name in ("TAIL_Q", "TAIL_Z", "INF", "_robust_stats", "_tail_stats"):
        assert getattr(thresholds, name) is getattr(standardize, name), name
    assert all(hasattr(thresholds, name) for name in thresholds.__all__)
    assert issubclass(thresholds.ThresholdFitter, standardize.FeatureStandardization)
    assert list(thresholds.ThresholdFitter().state_dict()) == [
        f"{p}_{m}" for m in ("rgb", "depth", "force") for p in ("threshold", "mean", "std")] + [
        "_extra_state", "local._extra_state", "memory._extra_state"]  # local / memory: detection.score=local's
    # statistics and novelty's cell memory (older checkpoints load without them)
