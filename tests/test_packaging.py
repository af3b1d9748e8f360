"""The package's own dependencies are enough to run it: what the code needs is installed without the extras."""

from __future__ import annotations

import importlib.metadata
import tomllib
from pathlib import Path

from packaging.requirements import Requirement
from packaging.utils import canonicalize_name

ROOT = Path(__file__).resolve().parents[1]


def installed_without_extras(requirements: list[str]) -> set[str]:
    """The distributions ``pip install`` brings for ``requirements`` (no extras), followed through their metadata."""
    seen: set[str] = set()
    todo = [Requirement(r) for r in requirements]
    while todo:
        req = todo.pop()
        name = canonicalize_name(req.name)
        if name in seen or (req.marker is not None and not req.marker.evaluate({"extra": ""})):
            continue
        seen.add(name)
        todo.extend(Requirement(r) for r in importlib.metadata.requires(req.name) or ())
    return seen


def test_the_base_dependencies_bring_what_the_report_needs():
    base = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["dependencies"]
    closure = installed_without_extras(base)
    # pandas' optional packages that the code calls: DataFrame.style (summary.tex) needs jinja2, which only the
    # `dist` extra brought before, so a plain install failed at the end of every run
    assert {"jinja2", "pyarrow", "matplotlib"} <= closure
    assert "distributed" not in closure  # the extra's package, so the check above does not lean on it


# imported only on a path that says what to install when it is missing: the Dask backend ("pip install
# 'tunebench[dist]'") and parametrize_with_checks, which runs inside a plugin's own pytest
OPTIONAL_IMPORTS = {"distributed": "dist", "pytest": "test"}


def imported_top_level_names() -> set[str]:
    """The top-level names the package's modules import (absolute imports), the standard library's left out."""
    import ast
    import sys

    names: set[str] = set()
    for package in ("bench", "tuners", "plants"):
        for path in (ROOT / package).rglob("*.py"):
            for node in ast.walk(ast.parse(path.read_text())):
                if isinstance(node, ast.Import):
                    names |= {alias.name.split(".")[0] for alias in node.names}
                elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                    names.add(node.module.split(".")[0])
    return {n for n in names if n not in sys.stdlib_module_names and n not in ("bench", "tuners", "plants")}


def test_every_package_the_code_imports_comes_with_the_base_dependencies():
    base = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["dependencies"]
    closure = installed_without_extras(base)
    providers = importlib.metadata.packages_distributions()
    missing = {name for name in imported_top_level_names() - set(OPTIONAL_IMPORTS)
               if not any(canonicalize_name(d) in closure for d in providers.get(name, [name]))}  # fmt: skip
    assert not missing, f"imported but not brought by the base dependencies: {sorted(missing)}"
    extras = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["optional-dependencies"]
    for name, extra in OPTIONAL_IMPORTS.items():  # each optional import is in the extra its message names
        assert any(canonicalize_name(Requirement(r).name) == name for r in extras[extra]), (name, extra)
