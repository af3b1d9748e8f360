"""Shared fixtures: small reference plants built directly from matrices, and the README's plugin examples."""

from __future__ import annotations

import os
import re
from pathlib import Path

import numpy as np
import pytest

from bench.model.contracts import LTIInstance
from bench.model.errors import UsageError
from bench.model.lti import controllable_form


def lti_instance(num, den, *, horizon=10.0, dt=1e-3, delay=0.0, u_limit=np.inf, spec="test") -> LTIInstance:
    """An LTIInstance from a transfer function, for tests."""
    A, B, C = controllable_form(np.asarray(num, float), np.asarray(den, float))
    return LTIInstance(spec=spec, A=A, B=B, C=C, horizon=horizon, dt=dt,
                       bounds=(np.zeros(2), np.array([10.0, 10.0])), hand_gains=(1.0, 1.0),
                       time_scale=1.0, delay=delay, u_limit=u_limit)  # fmt: skip


def assert_one_line_usage_error(call, *args, words=()) -> None:
    """``call(*args)`` raises a UsageError whose message is one line holding every one of ``words``."""
    with pytest.raises(UsageError) as info:
        call(*args)
    message = str(info.value)
    assert "\n" not in message, message
    for word in words:
        assert word in message, message


@pytest.fixture(scope="session", autouse=True)
def reference_cache(tmp_path_factory):
    """Every test (and every subprocess it starts) keeps reference costs in one temporary user cache.

    Under pytest-xdist the workers of a session share it (its writes are atomic), so a reference that tests in both
    workers need is computed once.
    """
    import os

    base = tmp_path_factory.getbasetemp()
    shared = base.parent if os.environ.get("PYTEST_XDIST_WORKER") else base  # the session's folder above the workers'
    with pytest.MonkeyPatch.context() as mp:
        path = shared / "tunebench-cache"
        path.mkdir(exist_ok=True)
        mp.setenv("TUNEBENCH_CACHE", str(path))
        yield path


@pytest.fixture(scope="session", autouse=True)
def compiled_kernels():
    """Under pytest-xdist the first two workers each compile one half of the engine's kernels before their first
    test, so that neither compiles the other's (:mod:`tests.kernel_halves`: minutes saved from an empty cache)."""
    from tests.kernel_halves import HALVES, compile_half

    worker = os.environ.get("PYTEST_XDIST_WORKER", "")
    if worker in {f"gw{i}" for i in range(len(HALVES))}:
        compile_half(int(worker[2:]))


ROOT = Path(__file__).resolve().parents[1]
# folders whose entries a test may not add to: the tree, the run folders' default home and the packages
WATCHED = ("", "results", "bench", "tuners", "plants", "tests")
# what Python, pytest, hypothesis and the install write there by design (all in .gitignore)
BY_DESIGN = {"__pycache__", ".pytest_cache", ".hypothesis", ".venv", "build", "tunebench.egg-info"}


def readme_plugin_example(section: str, group: str) -> tuple[str, str, str]:
    """``(module source, entry-point name, target)`` of the README section ``section`` (e.g. "Add a tuner").

    The section's python block is the plugin's module, its toml block the
    entry-point line of ``group`` (e.g. "tunebench.tuners").
    """
    text = (ROOT / "README.md").read_text().split(f"## {section}", 1)[1].split("\n## ", 1)[0]
    source = re.search(r"```python\n(.*?)```", text, re.S).group(1)
    toml = re.search(r"```toml\n(.*?)```", text, re.S).group(1)
    assert f'[project.entry-points."{group}"]' in toml
    name, target = re.search(r'^([\w-]+) = "([\w.:]+)"$', toml, re.M).groups()
    return source, name, target


def tree_entries() -> set[str]:
    """The entries of the watched folders, but the caches and build products."""
    return {f"{folder}/{name}" for folder in WATCHED if (ROOT / folder).is_dir()
            for name in os.listdir(ROOT / folder) if name not in BY_DESIGN}  # fmt: skip


@pytest.fixture(autouse=True)
def leaves_the_tree_alone():
    """A test writes into temporary folders only: a file it leaves in the working tree fails it."""
    before = tree_entries()
    yield
    left = sorted(tree_entries() - before)
    if left:
        pytest.fail(f"the test left {left} in the working tree; write into tmp_path instead", pytrace=False)


def run_cli(*argv, cwd=None, timeout=240, report=True, env=None):
    """The command line in a fresh process (``report=False``: ``run`` skips building the report, to save time)."""
    import subprocess
    import sys

    code = "import sys, bench.cli" + (
        "" if report else "; import bench.reporting.report; bench.reporting.report.build_report = lambda f: f"
    )
    return subprocess.run([sys.executable, "-c", f"{code}; sys.exit(bench.cli.main(sys.argv[1:]))", *map(str, argv)],
                          capture_output=True, text=True, cwd=cwd, timeout=timeout,
                          env=None if env is None else os.environ | env)  # fmt: skip


def cli_json(*argv):
    """The JSON a command prints, in a fresh process; the command must succeed."""
    import json

    done = run_cli(*argv)
    assert done.returncode == 0, done.stderr
    return json.loads(done.stdout)


@pytest.fixture
def no_report(monkeypatch):
    """Skip the report build: for tests of the command line about stored files, not the report."""
    import bench.reporting.report

    monkeypatch.setattr(bench.reporting.report, "build_report", lambda folder: folder / "report.html")


@pytest.fixture
def stepper():
    from bench.model.registry import make_plant

    return make_plant("stepper").instance()


@pytest.fixture
def install_plugin(tmp_path, monkeypatch):
    """Install a plugin module only through entry points: ``install(module, source, {group: {name: target}})``.

    The module and a ``*.dist-info`` with its ``entry_points.txt`` go into a
    temporary folder put on ``sys.path`` and on ``PYTHONPATH`` (so subprocesses
    and joblib workers see it too); the registry cache is refreshed before and after.
    ``install(..., folder=F)`` puts them in ``F`` instead, writing a file only
    when its text changes: a plant plugin's module then keeps its path and its
    timestamp, so numba's cache of the engine's loop compiled for it (half a
    minute) serves every test and every run of the suite.
    """
    import os
    import sys
    import textwrap

    from bench.model import registry

    installed: list[str] = []

    def write(path, text: str) -> None:
        if not (path.is_file() and path.read_text() == text):  # atomically: another worker may be importing it
            part = path.with_name(f"{path.name}.{os.getpid()}.part")
            part.write_text(text)
            os.replace(part, path)

    def install(module: str, source: str, entry_points: dict[str, dict[str, str]], folder=None) -> None:
        installed.append(module)
        folder = tmp_path if folder is None else folder
        write(folder / f"{module}.py", textwrap.dedent(source))
        info = folder / f"{module}-0.1.dist-info"
        info.mkdir(exist_ok=True)
        write(info / "METADATA", f"Metadata-Version: 2.1\nName: {module}\nVersion: 0.1\n")
        lines = [f"[{group}]\n" + "".join(f"{n} = {t}\n" for n, t in names.items()) for group, names in entry_points.items()]
        write(info / "entry_points.txt", "\n".join(lines))
        monkeypatch.syspath_prepend(str(folder))
        monkeypatch.setenv("PYTHONPATH", os.pathsep.join([str(folder), *filter(None, [os.environ.get("PYTHONPATH")])]))
        registry.refresh()

    yield install
    for module in installed:
        sys.modules.pop(module, None)
    registry.refresh()
