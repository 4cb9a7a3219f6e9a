"""zoo/provenance.py is the one implementation of versions/machine/CPU name; old names re-export it."""

from __future__ import annotations

import subprocess
import sys

import zoo.provenance as prov


def test_old_names_are_the_provenance_functions():
    import zoo.collect
    import zoo.precision
    import zoo.reproduce

    assert zoo.collect.package_versions is prov.package_versions
    assert zoo.reproduce.versions is prov.versions and zoo.reproduce.machine is prov.machine
    assert zoo.precision.cpu_name is prov.cpu_name


def test_versions_keep_their_package_lists_and_order():
    data = prov.package_versions()  # written into every dataset file: same keys, same order as before
    assert list(data) == ["python", "zoo", "robosuite", "mujoco", "numpy", "torch", "h5py", "opencv-python-headless"]
    run = prov.versions()
    assert list(run) == ["python", "zoo", "torch", "lightning", "torchrl", "tensordict", "robosuite", "mujoco",
                         "numpy", "hydra-core"]
    import torch

    assert run["torch"] == data["torch"] and run["torch"].split("+")[0] == torch.__version__.split("+")[0]
    assert prov.versions(["no-such-package-xyz"]) == {"python": run["python"], "no-such-package-xyz": "not installed"}
    assert "CPU cores" in prov.machine()


def test_the_machine_line_names_the_cpu_model_and_its_bf16_units(monkeypatch):
    """Speeds are quoted with the CPU named (its bf16 matrix units decide what bf16 buys)."""
    monkeypatch.setattr(prov, "cpu_name", lambda *a: "Test CPU @ 1.00GHz")
    monkeypatch.setattr(prov, "cpu_bf16_flags", lambda *a: ("amx_bf16",))
    assert ", Test CPU @ 1.00GHz (amx_bf16), " in prov.machine()
    monkeypatch.setattr(prov, "cpu_bf16_flags", lambda *a: ())
    assert ", Test CPU @ 1.00GHz, " in prov.machine() and "()" not in prov.machine()


def test_cpu_name_reads_cpuinfo(tmp_path):
    info = tmp_path / "cpuinfo"
    info.write_text("processor\t: 0\nmodel name\t: Test CPU @ 1.00GHz\nflags\t: avx\n")
    assert prov.cpu_name(info) == "Test CPU @ 1.00GHz"
    assert prov.cpu_name(tmp_path / "missing")  # falls back to platform


def test_provenance_imports_neither_torch_nor_other_zoo_modules():
    code = "import sys, zoo.provenance; print(sorted(m for m in sys.modules if m.startswith(('zoo', 'torch'))))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "['zoo', 'zoo.provenance']"
