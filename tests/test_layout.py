"""The package layout's contracts: where the import names come from and who imports what."""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import pytest

REPO_ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.parametrize("name", ["a2do_slam", "frontend", "backend"])
def test_packages_import_from_this_tree(name):
    # Other PyPI distributions carry the names `frontend` and `backend`.
    module = __import__(name)
    assert Path(module.__file__).resolve().is_relative_to(REPO_ROOT / name)


def _imported_top_level_names(package: str) -> dict[str, set[str]]:
    found = {}
    for path in (REPO_ROOT / package).rglob("*.py"):
        tree = ast.parse(path.read_text())
        names = set()
        for node in ast.walk(tree):
            if isinstance(node, ast.Import):
                names.update(alias.name.split(".")[0] for alias in node.names)
            elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                names.add(node.module.split(".")[0])
        found[str(path.relative_to(REPO_ROOT))] = names
    return found


@pytest.mark.parametrize(
    "package, forbidden",
    [
        ("backend", {"torch", "frontend"}),
        ("frontend", {"gtsam", "kiss_icp", "backend"}),
    ],
)
def test_heavy_dependencies_stay_in_their_package(package, forbidden):
    offenders = {f: names & forbidden for f, names in _imported_top_level_names(package).items() if names & forbidden}
    assert not offenders, f"{package} must not import {forbidden}: {offenders}"


def test_only_the_composition_layer_imports_both():
    allowed = {"a2do_slam/slam.py", "a2do_slam/pipeline.py", "a2do_slam/cli.py"}
    both = {
        f
        for f, names in _imported_top_level_names("a2do_slam").items()
        if {"frontend", "backend"} <= names or ({"torch"} & names and {"gtsam", "kiss_icp"} & names)
    }
    assert both <= allowed, f"only {allowed} may import both frontend and backend: {both - allowed}"


def test_importing_a2do_slam_loads_nothing_heavy():
    code = "import sys, a2do_slam; print(sorted(m for m in ('torch', 'gtsam', 'kiss_icp', 'cv2') if m in sys.modules))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"
