"""The layer diagram of docs/ARCHITECTURE.md, checked: import-linter's contracts in
pyproject.toml (``[tool.importlinter]``) hold for the code as it is.

import-linter (grimp) finds a package's modules by walking its folder, and this repository
maps folders onto the one namespace (setup.py ``ROOTS``: ``geometry/`` ->
``cloudvision_vps.geometry``, ...). So the check runs on a copy of the ``.py`` files laid out as
the import names are (``mirror``), in a subprocess whose ``sys.path`` starts there. Imports
inside functions and under ``TYPE_CHECKING`` count like any other import.
"""
from __future__ import annotations

import ast
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

pytest.importorskip("importlinter")

REPO = Path(__file__).resolve().parents[1]
# the ``lint-imports`` console script, run by this interpreter (no PATH lookup)
LINT_IMPORTS = [sys.executable, "-c", "from importlinter.cli import lint_imports_command as m; m()"]
CONTRACTS = (
    "Layers: each imports only the layers below it",
    "The robot SDK imports geometry and wire types only",
    "The map format sits below the robot SDK",
    "Map store layers: the format at the bottom",
    "Store checks use the store's API: no backend module, no database module",
    "No import cycles between sibling modules",
)


def package_roots() -> dict[str, str]:
    """setup.py's ``ROOTS`` (import name -> folder), read without running setup()."""
    tree = ast.parse((REPO / "setup.py").read_text())
    for node in tree.body:
        if isinstance(node, ast.Assign) and getattr(node.targets[0], "id", None) == "ROOTS":
            return ast.literal_eval(node.value)
    raise AssertionError("setup.py defines no ROOTS")


def mirror(dest: Path) -> Path:
    """Copy every package's ``.py`` files to ``dest`` under its import name; -> dest."""
    roots = package_roots()
    for name, folder in roots.items():
        src = REPO / folder
        assert (src / "__init__.py").is_file(), f"{folder}/ (-> {name}) is not a package"
        nested = {r.rsplit(".", 1)[1] for r in roots if r.startswith(name + ".")}
        for f in src.rglob("*.py"):
            rel = f.relative_to(src)
            if rel.parts[0] in nested:  # a folder inside the root that another root maps
                continue
            out = dest.joinpath(*name.split("."), rel)
            out.parent.mkdir(parents=True, exist_ok=True)
            shutil.copyfile(f, out)
    return dest


def lint_imports(root: Path) -> subprocess.CompletedProcess:
    env = {**os.environ, "PYTHONPATH": str(root)}
    return subprocess.run(
        [*LINT_IMPORTS, "--config", str(REPO / "pyproject.toml"), "--no-cache"],
        cwd=root, env=env, capture_output=True, text=True, timeout=300)


def test_the_code_keeps_the_layer_contracts(tmp_path):
    out = lint_imports(mirror(tmp_path / "src"))
    report = out.stdout + out.stderr
    assert out.returncode == 0, report
    for name in CONTRACTS:
        assert name in report, f"contract {name!r} did not run:\n{report}"
    assert f"Contracts: {len(CONTRACTS)} kept, 0 broken." in report, report


@pytest.mark.parametrize("module, source, contract", [
    ("client/_probe.py", "from cloudvision_vps.mapstore.format import read_map\n",
     "The robot SDK imports geometry and wire types only"),
    ("geometry/_probe.py", "def f():\n    from cloudvision_vps.server import app\n",
     "Layers: each imports only the layers below it"),
    ("mapstore/format/_probe.py", "from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n"
     "    from cloudvision_vps.mapstore.store import MapStore\n",
     "Map store layers: the format at the bottom"),
    ("mapstore/store/_probe.py", "from . import local\n",  # local imports check, check this
     "No import cycles between sibling modules"),
    ("mapstore/store/_probe.py", "from .pg import Database\n",  # cloud_check imports this
     "Store checks use the store's API"),
])
def test_a_broken_contract_fails(tmp_path, module, source, contract):
    """The check sees imports of every kind (top level, in functions, under TYPE_CHECKING)."""
    root = mirror(tmp_path / "src")
    (root / "cloudvision_vps" / module).write_text(source)
    if module.startswith("mapstore/store/"):
        checker = "cloud_check.py" if "pg" in source else "check.py"
        check = root / "cloudvision_vps" / "mapstore" / "store" / checker
        check.write_text(check.read_text() + "\nfrom . import _probe  # noqa\n")
    out = lint_imports(root)
    report = out.stdout + out.stderr
    assert out.returncode != 0, report
    broken = report.split("Broken contracts", 1)[-1]
    assert contract in broken, report
