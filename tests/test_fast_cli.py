"""The fast command line: `tunebench list` and `--help` import no plugin, no numba, no scipy.optimize."""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap

import pytest

from bench.model import registry
from bench.model.contracts import first_line
from tests.test_bad_input import run

HEAVY = (
    "numba",
    "scipy.optimize",
    "scipy",
    "pandas",
    "matplotlib",
    "optuna",
    "pyswarms",
    "bench.simulation.engine",
    "bench.model.contracts",
)


def modules_after(*argv: str) -> tuple[set[str], str]:
    """The modules a fresh interpreter holds after running ``tunebench ARGV``, and its stdout."""
    code = textwrap.dedent(f"""
        import contextlib, io, json, sys
        from bench.cli import main
        out = io.StringIO()
        with contextlib.redirect_stdout(out):
            try:
                code = main({list(argv)!r})
            except SystemExit as exc:  # --help
                code = exc.code
        print(json.dumps({{"code": code, "modules": sorted(sys.modules), "out": out.getvalue()}}))
    """)  # fmt: skip
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, check=True)
    answer = json.loads(done.stdout)
    assert answer["code"] == 0, done.stderr
    return set(answer["modules"]), answer["out"]


@pytest.mark.parametrize("argv", [["list"], ["list", "--json"], ["--help"], ["run", "--help"]])
def test_list_and_help_import_no_plugin_and_no_numerical_stack(argv):
    modules, out = modules_after(*argv)
    plugin_modules = {ep.module for kind in ("plant", "tuner") for ep in registry._entry_points(kind).values()}
    assert not modules & plugin_modules, modules & plugin_modules
    assert not modules & set(HEAVY), modules & set(HEAVY)
    assert not {"tuners", "plants"} & modules  # their tables are found without importing the packages
    if argv == ["list"]:
        assert "pso  " in out and "Global-best PSO (pyswarms)" in out and "Two-phase hybrid stepping motor" in out


def test_list_verbose_imports_the_plugins_and_shows_their_ranges():
    modules, out = modules_after("list", "--verbose")
    assert "tuners.pso" in modules and "plants.stepper" in modules
    assert "n_particles=40 (in [1, 1e+06])" in out


@pytest.mark.parametrize("kind", ["plant", "tuner"])
def test_every_built_in_description_in_the_metadata_is_its_docstring_line(kind):
    loaded = registry.plants() if kind == "plant" else registry.tuners()
    for name, cls in loaded.items():
        if registry._entry_points(kind)[name].module.partition(".")[0] in ("tuners", "plants"):
            assert registry.description(kind, name) == first_line(cls.__doc__) == cls.describe(), name


def test_a_plugin_package_ships_its_descriptions_and_a_bare_module_has_none(tmp_path, monkeypatch, capsys, install_plugin):
    package = tmp_path / "pkg_tuners"
    package.mkdir()
    (package / "__init__.py").write_text("raise ImportError('list must not import me')\n")
    (package / "plugins.toml").write_text('[tuners]\nx-described = "A tuner described by its package."\n')
    install_plugin("bare_tuners", "", {"tunebench.tuners": {"x-described": "pkg_tuners.impl:Described",
                                                            "x-bare": "bare_tuners:Bare",
                                                            "x-gone": "no_such_tuners.impl:Gone"}})  # fmt: skip
    assert registry.description("tuner", "x-described") == "A tuner described by its package."
    assert registry.description("tuner", "x-bare") is None
    code, out, err = run(capsys, "list")
    assert code == 0, err
    lines = {line.split()[0]: line for line in out.splitlines() if line.startswith("  ")}
    assert "A tuner described by its package." in lines["x-described"]
    assert "no description in its metadata; see list --verbose" in lines["x-bare"]
    # an entry point whose module is not installed says so (found without importing), not "no description"
    assert "(its module no_such_tuners.impl is not installed: it cannot be used)" in lines["x-gone"]
    # the same in a fresh process (install_plugin put tmp_path on its PYTHONPATH): the package is not imported
    modules, out = modules_after("list")
    assert "pkg_tuners" not in modules and "A tuner described by its package." in out
