"""The layer contract of pyproject.toml ([tool.importlinter]) holds, and it bites: the same check on a
copy of the tree with one import that runs up the layers fails and names it."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("fgloc", "vision", "factors", "evaluation")
LINT = Path(sys.executable).with_name("lint-imports")


def _lint(tree: Path) -> subprocess.CompletedProcess:
    env = dict(os.environ, PYTHONPATH=str(tree))
    return subprocess.run([str(LINT), "--no-cache", str(tree / "pyproject.toml")],
                          cwd=tree, env=env, capture_output=True, text=True, timeout=300)


def _copy_tree(dest: Path) -> Path:
    for name in PACKAGES:
        shutil.copytree(ROOT / name, dest / name, ignore=shutil.ignore_patterns("__pycache__", "*.onnx", "*.pt"))
    shutil.copy(ROOT / "pyproject.toml", dest / "pyproject.toml")
    return dest


def test_layer_contract_holds():
    result = _lint(ROOT)
    assert result.returncode == 0, result.stdout + result.stderr
    assert "broken" not in result.stdout.lower().replace("0 broken", "")


def test_upward_import_breaks_the_contract(tmp_path):
    tree = _copy_tree(tmp_path)
    errors = tree / "fgloc" / "base" / "errors.py"
    errors.write_text(errors.read_text() + "\nfrom fgloc.app import cli  # deliberately wrong\n")
    result = _lint(tree)
    assert result.returncode != 0
    assert "fgloc.base.errors -> fgloc.app.cli" in result.stdout


def test_sibling_cycle_breaks_the_contract(tmp_path):
    tree = _copy_tree(tmp_path)
    geometry = tree / "fgloc" / "base" / "geometry"
    for module, other in (("so3", "camera"), ("camera", "so3")):  # deliberately a cycle
        path = geometry / f"{module}.py"
        path.write_text(path.read_text() + f"\nfrom fgloc.base.geometry import {other}\n")
    result = _lint(tree)
    assert result.returncode != 0
    assert "No cycles are allowed in fgloc.base.geometry" in result.stdout
