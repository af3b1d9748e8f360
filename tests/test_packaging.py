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
