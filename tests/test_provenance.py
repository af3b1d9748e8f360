"""Provenance: the code fingerprint of every row, the environment of every table, and resuming across code changes."""

from __future__ import annotations

import hashlib
import json
import shutil
import subprocess
import sys

import numpy as np
import pandas as pd
import pytest

from bench.experiment import provenance, run_folder
from bench.reporting.report import Doc, render_markdown, section_code
from bench.experiment.runner import run_experiment
from tests.test_bad_input import assert_one_line
from tests.test_run_folder import cli, small_experiment


@pytest.fixture
def fresh_fingerprint():
    """Forget this process's cached fingerprint before and after the test."""
    provenance.code_fingerprint.cache_clear()
    yield
    provenance.code_fingerprint.cache_clear()


def copy_packages(tmp_path):
    root = tmp_path / "site"
    for package in provenance.SOURCE_PACKAGES:
        shutil.copytree(provenance.project_root() / package, root / package, ignore=shutil.ignore_patterns("__pycache__"))
    return root


@pytest.mark.skipif(not (provenance.project_root() / ".git").exists(), reason="the code is not a git checkout")
def test_a_git_checkout_is_fingerprinted_by_git_describe(fresh_fingerprint):
    described = subprocess.run(["git", "describe", "--always", "--dirty"], cwd=provenance.project_root(),
                               capture_output=True, text=True, check=True).stdout.strip()  # fmt: skip
    assert provenance.code_fingerprint() == described
    assert provenance.code_fingerprint() is provenance.code_fingerprint()  # computed once per process


def test_installed_sources_are_fingerprinted_by_their_hash_and_the_plugin_versions(tmp_path, monkeypatch, fresh_fingerprint,
                                                                                   install_plugin):  # fmt: skip
    root = copy_packages(tmp_path)
    monkeypatch.setattr(provenance, "project_root", lambda: root)
    first = provenance.code_fingerprint()
    assert first == f"src-{provenance.source_hash(root)}" and len(first) == len("src-") + 12
    (root / "tuners" / "__pycache__").mkdir(exist_ok=True)
    (root / "tuners" / "__pycache__" / "x.cpython-311.pyc").write_bytes(b"compiled")
    assert provenance.source_hash(root) == first[4:]  # compiled files are not sources
    with open(root / "tuners" / "pso.py", "a") as fh:
        fh.write("\n# changed\n")
    assert provenance.source_hash(root) != first[4:]
    install_plugin("tunebench_extra", "", {"tunebench.tuners": {"extra": "tunebench_extra:Extra"}})
    provenance.code_fingerprint.cache_clear()
    plugin = hashlib.sha256(b"tunebench_extra.py\0\0").hexdigest()[:12]  # the module's name and its (empty) source
    assert provenance.code_fingerprint() == f"src-{provenance.source_hash(root)} (tunebench_extra==0.1 src-{plugin})"


def test_a_plugin_edited_without_a_new_version_changes_the_fingerprint(tmp_path, install_plugin, fresh_fingerprint):
    package = tmp_path / "pkg"
    (package / "tunebench_edited").mkdir(parents=True)
    (package / "tunebench_edited" / "__init__.py").write_text("")
    (package / "tunebench_edited" / "tuner.py").write_text("STEP = 0.2\n")
    install_plugin("tunebench_edited_shim", "", {"tunebench.tuners": {"edited": "tunebench_edited.tuner:Edited"}})
    import sys

    sys.path.insert(0, str(package))
    try:
        first = provenance.code_fingerprint()
        assert "tunebench_edited_shim==0.1 src-" in first
        (package / "tunebench_edited" / "tuner.py").write_text("STEP = 0.5\n")  # the same version, other code
        provenance.code_fingerprint.cache_clear()
        assert provenance.code_fingerprint() != first
        (package / "tunebench_edited" / "tuner.py").write_text("STEP = 0.2\n")
        provenance.code_fingerprint.cache_clear()
        assert provenance.code_fingerprint() == first  # the fingerprint is the sources', not the files' times
    finally:
        sys.path.remove(str(package))


def test_rows_carry_the_version_and_fingerprint_and_tables_the_environment(tmp_path, no_report):
    from bench import __version__

    out = run_experiment(small_experiment(seeds=1), tmp_path / "run", quiet=True)
    runs = pd.read_parquet(out / "runs.parquet")
    assert (runs["tunebench_version"] == __version__).all()
    assert (runs["code_fingerprint"] == provenance.code_fingerprint()).all()
    for name in ("runs.parquet", "history.parquet", "references.parquet"):
        meta = provenance.parquet_provenance(out / name)
        assert meta["code_fingerprint"] == provenance.code_fingerprint()
        assert meta["environment"]["numpy"] == np.__version__
        assert meta["environment"]["python"] == sys.version.split()[0]
        assert meta["environment"]["numba"] == __import__("numba").__version__
    assert run_folder.read_marker(out)["code"] == [provenance.code_fingerprint()]


def test_resuming_or_extending_with_other_code_is_refused_unless_allowed(tmp_path, no_report, capsys, monkeypatch):
    out = run_experiment(small_experiment(seeds=2), tmp_path / "run", quiet=True)
    for path in sorted((out / "cases").glob("*.json"))[::2]:  # two cases for the new code to compute
        path.unlink()
    marker = run_folder.read_marker(out)
    monkeypatch.setattr(provenance, "code_fingerprint", lambda: "v2-new")
    for extra in ([], ["--add-seeds", "1"]):
        code, _, err = cli(capsys, "run", "--resume", out, *extra, "--quiet")
        assert_one_line(code, err, "the code changed", marker["code"][0], "now v2-new", "--allow-code-change")
    assert run_folder.read_marker(out) == marker
    code, _, err = cli(capsys, "run", "--resume", out, "--allow-code-change", "--quiet")
    assert code == 0, err
    assert run_folder.read_marker(out)["code"] == [*marker["code"], "v2-new"]
    runs = pd.read_parquet(out / "runs.parquet")
    assert runs["code_fingerprint"].value_counts().to_dict() == {marker["code"][0]: 2, "v2-new": 2}
    doc = Doc()
    section_code(doc, runs)
    text = render_markdown(doc, out)
    assert "2 versions of the code" in text and marker["code"][0] in text and "v2-new" in text
    code, _, err = cli(capsys, "run", "--resume", out, "--quiet")  # the folder now lists the new code
    assert code == 0, err


def test_a_case_stored_before_rows_carried_provenance_still_loads(tmp_path, no_report, capsys):
    out = run_experiment(small_experiment(seeds=1), tmp_path / "run", quiet=True)
    path = sorted((out / "cases").glob("*.json"))[0]
    record = json.loads(path.read_text())
    for column in provenance.ROW_COLUMNS:
        del record["row"][column]
    path.write_text(json.dumps(record))
    (out / "runs.parquet").unlink()
    code, _, err = cli(capsys, "report", out)
    assert code == 0, err
    runs = pd.read_parquet(out / "runs.parquet")
    assert sorted(runs["code_fingerprint"]) == sorted(["unknown", provenance.code_fingerprint()])  # two cases


def test_a_plugin_with_a_broken_file_is_fingerprinted_and_stops_nothing(tmp_path, install_plugin, fresh_fingerprint):
    import sys

    package = tmp_path / "pkg" / "tunebench_broken_files"
    package.mkdir(parents=True)
    (package / "__init__.py").write_text("")
    (package / "gone.py").symlink_to(tmp_path / "nowhere.py")  # a dangling link
    (package / "folder.py").mkdir()  # a directory with a source's name
    install_plugin("tunebench_broken_shim", "", {"tunebench.tuners": {"b": "tunebench_broken_files:B"}})
    sys.path.insert(0, str(package.parent))
    try:
        assert "tunebench_broken_shim==0.1 src-" in provenance.code_fingerprint()
    finally:
        sys.path.remove(str(package.parent))
