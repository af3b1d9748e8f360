"""The run folder keeps data safe: --force deletes only run folders, one live writer, cases stored as data only.

Every test here reproduces a way a run folder used to lose, mix or execute
what it held: a --force on the wrong folder, a second writer, a case file
holding another case, a hand-edited config, leftover temporaries, a pickle
that runs code, a symlink that redirects a write, a damaged table, a bad
output path.
"""

from __future__ import annotations

import contextlib
import errno
import hashlib
import json
import math
import multiprocessing
import os
import pickle
import shutil
import signal
import stat
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from bench.experiment import run_folder
from bench.model import atomic
from bench.experiment.config import parse_experiment
from bench.model.errors import OutputError, RunAborted, UsageError, shown_path
from bench.experiment.runner import KEY, TIMING_COLUMNS, Case, cases, run_experiment
from bench.reporting.report import build_report
from tests.test_bad_input import assert_one_line, run

RUN = [
    "run",
    "--tuners",
    "hand-pi,random-search",
    "--plants",
    "stepper",
    "--seeds",
    "2",
    "--budget",
    "8",
    "--n-jobs",
    "1",
    "--quiet",
]


def small_experiment(**overrides):
    data = {
        "name": "t",
        "tuners": ["hand-pi", "random-search"],
        "plants": ["stepper"],
        "seeds": 2,
        "budget": 8,
        "n_jobs": 1,
    } | overrides
    return parse_experiment(data).resolved()


@pytest.fixture(scope="module")
def finished(tmp_path_factory):
    """One finished run (no report), its folder copied by each test that changes it."""
    return run_experiment(small_experiment(), tmp_path_factory.mktemp("finished") / "run", quiet=True)


@pytest.fixture
def run_copy(finished, tmp_path):
    out = tmp_path / "run"
    shutil.copytree(finished, out)
    return out


def cli(capsys, *argv):
    return run(capsys, *[str(a) for a in argv])


def runs_of(out: Path) -> pd.DataFrame:
    return pd.read_parquet(out / "runs.parquet").drop(columns=list(TIMING_COLUMNS))


def tree(path: Path) -> dict:
    """Every file under ``path`` with its bytes: what must survive a refused --force."""
    return {str(p.relative_to(path)): p.read_bytes() for p in sorted(path.rglob("*")) if p.is_file()}


def case_paths(out: Path, case: Case) -> tuple[Path, Path]:
    json_path = out / "cases" / case.file_name
    return json_path, json_path.with_suffix(".npy")


# --------------------------------------------------------------------------- --force and the lock


def test_force_on_a_folder_that_is_not_a_run_folder_deletes_nothing(capsys, tmp_path, monkeypatch):
    home = tmp_path / "home"
    (home / "sub").mkdir(parents=True)
    (home / "notes.txt").write_text("mine")
    (home / "sub" / "data.csv").write_text("1,2\n")
    before = tree(home)
    monkeypatch.chdir(home)
    code, _, err = cli(capsys, *RUN, "--out", ".", "--force")
    assert_one_line(code, err, "not a tunebench run folder", "nothing was deleted")
    assert tree(home) == before and sorted(p.name for p in home.iterdir()) == ["notes.txt", "sub"]


def test_force_on_a_folder_holding_runs_deletes_none_of_them(capsys, tmp_path, finished):
    results = tmp_path / "results"
    shutil.copytree(finished, results / "earlier-run")
    before = tree(results)
    code, _, err = cli(capsys, *RUN, "--out", results, "--force")
    assert_one_line(code, err, "not a tunebench run folder")
    assert tree(results) == before


def test_force_on_a_run_folder_holding_foreign_files_deletes_nothing(capsys, run_copy):
    (run_copy / "thesis.tex").write_text("precious")
    before = tree(run_copy)
    code, _, err = cli(capsys, *RUN, "--out", run_copy, "--force")
    assert_one_line(code, err, "'thesis.tex'", "nothing was deleted")
    assert tree(run_copy) == before


@pytest.mark.parametrize(
    "inside",
    [
        "cases/my-notes.txt",
        "stats/analysis.R",
        "figures/paper/fig1.pdf",
        "quarantine/keep/x",
        "stats/my_notes.json",
        "stats/my-table.csv",
        "figures/my_annotated_plot.png",
    ],
)
def test_force_keeps_a_run_folder_whose_sub_folders_hold_foreign_files(capsys, run_copy, inside):
    (run_copy / inside).parent.mkdir(parents=True, exist_ok=True)
    (run_copy / inside).write_text("precious")
    before = tree(run_copy)
    code, _, err = cli(capsys, *RUN, "--out", run_copy, "--force")
    assert_one_line(code, err, "which a run does not write", "nothing was deleted")
    assert "tunebench report" not in err  # not a name a report gives a file: no hint that a report wrote it
    assert tree(run_copy) == before


@pytest.mark.parametrize("name", ["history.parquet", "report.html", "timing.json", "summary.tex", "front.parquet"])
def test_force_keeps_a_folder_at_the_name_of_a_file_a_run_writes(capsys, run_copy, name):
    # a partitioned Parquet dataset is a folder with such a name
    (run_copy / name).unlink(missing_ok=True)
    (run_copy / name / "part=1").mkdir(parents=True)
    (run_copy / name / "part=1" / "data.parquet").write_text("precious")
    before = tree(run_copy)
    code, _, err = cli(capsys, *RUN, "--out", run_copy, "--force")
    assert_one_line(code, err, f"holds '{name}/', which a run does not write", "nothing was deleted")
    assert tree(run_copy) == before


def test_force_keeps_a_file_at_the_name_of_a_folder_a_run_writes(capsys, run_copy):
    (run_copy / "stats").write_text("precious")
    before = tree(run_copy)
    code, _, err = cli(capsys, *RUN, "--out", run_copy, "--force")
    assert_one_line(code, err, "holds 'stats', which a run does not write")
    assert tree(run_copy) == before


def test_force_clears_the_tables_a_retried_error_case_set_aside(capsys, run_copy, no_report):
    path = next((run_copy / "cases").glob("*.json"))
    record = json.loads(path.read_text())
    record["row"] |= {"status": "error", "message": "RuntimeError: once"}
    path.write_text(json.dumps(record))
    code, _, err = cli(capsys, *RUN, "--resume", run_copy, "--retry-errors")
    assert code == 0, err
    assert {"runs.parquet", "history.parquet", path.name} <= {p.name for p in (run_copy / "quarantine").iterdir()}
    code, _, err = cli(capsys, *RUN, "--out", run_copy, "--force")
    assert code == 0, err
    assert not (run_copy / "quarantine").exists()


def test_force_replaces_a_run_folder_and_keeps_the_folder_itself(tmp_path, no_report, finished):
    out = tmp_path / "run"
    shutil.copytree(finished, out)
    inode = out.stat().st_ino
    run_experiment(small_experiment(seeds=1), out, quiet=True, force=True)
    assert out.stat().st_ino == inode
    assert len(pd.read_parquet(out / "runs.parquet")) == 2
    assert len(list((out / "cases").glob("*.json"))) == 2


@pytest.mark.parametrize("force", [False, True])
@pytest.mark.parametrize("marker_begun", [False, True])
def test_a_run_stopped_while_it_marked_its_folder_begins_again_there(capsys, tmp_path, no_report, force, marker_begun):
    out = tmp_path / "run"
    (out / "cases").mkdir(parents=True)  # a run's first two steps: cases/, then the marker's write, killed
    if marker_begun:
        (out / f".{run_folder.MARKER}.k1ll3d_0.tmp").write_text('{"tunebench": "ru')
    code, _, err = cli(capsys, *RUN, "--out", out, *(["--force"] if force else []))
    assert code == 0, err
    assert len(pd.read_parquet(out / "runs.parquet")) == 4 and not atomic.temporaries(out)
    # a folder holding anything else is still no run folder: refused, and left as it was
    other = tmp_path / "other"
    (other / "cases").mkdir(parents=True)
    (other / "cases" / "notes.txt").write_text("mine")
    before = tree(other)
    code, _, err = cli(capsys, *RUN, "--out", other, *(["--force"] if force else []))
    assert_one_line(code, err, "not a tunebench run folder")
    assert tree(other) == before


LOCK_HOLDER = """
import sys, time
from pathlib import Path
from bench.experiment.run_folder import locked
with locked(Path(sys.argv[1]), create=False):
    print("locked", flush=True)
    time.sleep(600)
"""


@contextlib.contextmanager
def live_writer(out: Path):
    """Another process holding the writer's lock of ``out``; yields its pid; SIGKILLed at the end."""
    with subprocess.Popen([sys.executable, "-c", LOCK_HOLDER, str(out)], stdout=subprocess.PIPE, text=True) as proc:
        try:
            assert proc.stdout.readline().strip() == "locked"
            yield proc
        finally:
            proc.send_signal(signal.SIGKILL)
            proc.wait()


def test_a_live_writer_refuses_force_resume_and_report_and_its_dead_lock_is_taken_over(capsys, run_copy, no_report):
    before = tree(run_copy)
    with live_writer(run_copy) as writer:
        for argv in ([*RUN, "--out", run_copy, "--force"], ["run", "--resume", run_copy, "--quiet"], ["report", run_copy]):
            code, _, err = cli(capsys, *argv)
            assert_one_line(code, err, "being written by another tunebench run", f"pid {writer.pid}")
        assert {k: v for k, v in tree(run_copy).items() if k != run_folder.LOCK} == before
    # the holder died by SIGKILL: its lock file is still there, naming a dead pid, and is taken over
    assert json.loads((run_copy / run_folder.LOCK).read_text())["pid"] == writer.pid
    code, _, err = cli(capsys, "run", "--resume", run_copy, "--quiet")
    assert code == 0, err
    assert not (run_copy / run_folder.LOCK).exists()


def test_a_second_writer_in_the_same_process_is_refused(tmp_path, no_report):
    out = tmp_path / "run"
    with run_folder.locked(out, create=True):
        with pytest.raises(UsageError, match=f"being written by another tunebench run \\(pid {os.getpid()}"):
            run_experiment(small_experiment(), out, quiet=True)
    run_experiment(small_experiment(), out, quiet=True)


def test_without_flock_the_pid_in_the_lock_file_decides(tmp_path, monkeypatch):
    import fcntl
    import socket

    def no_flock(fd, op):
        raise OSError(errno.ENOLCK, os.strerror(errno.ENOLCK))

    monkeypatch.setattr(fcntl, "flock", no_flock)
    out = tmp_path / "run"
    out.mkdir()
    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True).stdout
    (out / run_folder.LOCK).write_text(json.dumps({"pid": int(dead), "host": socket.gethostname()}))
    with run_folder.locked(out, create=False):  # a dead writer's lock is taken over
        assert json.loads((out / run_folder.LOCK).read_text())["pid"] == os.getpid()
        with pytest.raises(UsageError, match=f"pid {os.getpid()}"):  # a live one's is not
            with run_folder.locked(out, create=False):
                pass


@pytest.mark.parametrize("link", ["symlink", "dangling symlink", "hard link"])
def test_the_lock_never_writes_through_a_link_at_its_name(tmp_path, link):
    out, outside = tmp_path / "run", tmp_path / "outside"
    out.mkdir()
    outside.mkdir()
    target = outside / "precious.txt"
    if link != "dangling symlink":
        target.write_text("precious")
    if link == "hard link":
        os.link(target, out / run_folder.LOCK)
    else:
        (out / run_folder.LOCK).symlink_to(target)
    with run_folder.locked(out, create=False):
        lock = out / run_folder.LOCK
        assert not lock.is_symlink() and lock.stat().st_nlink == 1
        assert json.loads(lock.read_text())["pid"] == os.getpid()
    assert [p.name for p in outside.iterdir()] == ([] if link == "dangling symlink" else ["precious.txt"])
    assert link == "dangling symlink" or target.read_text() == "precious"


def test_a_hard_link_to_a_held_lock_does_not_let_a_second_writer_in(tmp_path):
    out = tmp_path / "run"
    with run_folder.locked(out, create=True):
        os.link(out / run_folder.LOCK, tmp_path / "backup.lock")  # cp -al of the folder while it runs
        with pytest.raises(UsageError, match="being written by another tunebench run"):
            with run_folder.locked(out, create=False):
                pass


@pytest.mark.parametrize("kind, message", [("folder", "cannot write to run folder"), ("fifo", "is not a regular file")])
def test_a_lock_name_that_is_not_a_file_is_one_line(tmp_path, kind, message):
    out = tmp_path / "run"
    out.mkdir()
    (out / run_folder.LOCK).mkdir() if kind == "folder" else os.mkfifo(out / run_folder.LOCK)
    with pytest.raises(OutputError, match=message):
        with run_folder.locked(out, create=False):
            pass


SHADOW = """
import os, sys
open(os.path.join(os.environ["MARKS"], str(os.getpid())), "w").close()
here = os.path.dirname(os.path.abspath(__file__))
sys.path[:] = [p for p in sys.path if os.path.abspath(p or ".") != here]
del sys.modules["{module}"]
import {module}  # the standard library's, so that a process that ran this file goes on working
"""


@pytest.mark.skipif((os.cpu_count() or 1) < 2, reason="one core: a run starts no worker process")
@pytest.mark.parametrize("backend, module", [("loky", "random"), pytest.param("dask", "selectors", marks=pytest.mark.dask)])
def test_a_module_in_the_working_directory_runs_in_no_worker(tmp_path, backend, module):
    # loky starts its workers with "python -m", Dask's with "python -c": without care the folder a run starts from
    # leads their sys.path until they take the supervisor's (each imports a few standard modules before that)
    start, marks = tmp_path / "start", tmp_path / "marks"
    start.mkdir()
    marks.mkdir()
    (start / f"{module}.py").write_text(SHADOW.format(module=module))
    argv = [*RUN[:-3], "--n-jobs", "2", "--backend", backend, "--quiet", "--out", str(tmp_path / "run")]
    env = {k: v for k, v in os.environ.items() if k != "PYTHONSAFEPATH"}
    env |= {"MARKS": str(marks), "PYTHONPATH": str(Path(__file__).resolve().parents[1])}
    # as the tunebench script starts: its own folder, not the working directory, leads sys.path (no -P: the
    # interpreter passes that flag on to the children multiprocessing starts)
    (tmp_path / "launch.py").write_text("import sys\nfrom bench.cli import main\n\n"
                                        "if __name__ == '__main__':\n    sys.exit(main(sys.argv[1:]))\n")  # fmt: skip
    done = subprocess.run([sys.executable, str(tmp_path / "launch.py"), *argv], cwd=start, env=env, capture_output=True,
                          text=True, timeout=300)  # fmt: skip
    assert done.returncode == 0, done.stderr
    assert not list(marks.iterdir())


def safe_path_in_this_process():
    return os.environ.get("PYTHONSAFEPATH")  # read in the worker (os.environ.get would be pickled with the mapping)


def test_a_workers_environment_is_the_supervisors_once_it_has_started(monkeypatch):
    # the guard is for the interpreter's start only: a plugin's own Python processes see the user's environment
    from joblib import Parallel, delayed

    from bench.experiment import isolation

    monkeypatch.delenv("PYTHONSAFEPATH", raising=False)
    with isolation.no_working_directory_imports(2) as saved:
        assert os.environ["PYTHONSAFEPATH"] == "1"
        seen = Parallel(n_jobs=2, initializer=isolation.init_worker, initargs=(os.getpid(), saved))(
            delayed(safe_path_in_this_process)() for _ in range(4)
        )
    assert seen == [None] * 4 and "PYTHONSAFEPATH" not in os.environ
    with isolation.no_working_directory_imports(1):  # no interpreter starts: the forked case children inherit this
        assert "PYTHONSAFEPATH" not in os.environ


# --------------------------------------------------------------------------- what is resumed


@pytest.mark.parametrize("argv", [
    ["--objective", "itse,itse"],
    ["--objective", "itse,iae,itse"],
])  # fmt: skip
def test_duplicate_objectives_are_refused_on_the_command_line(capsys, tmp_path, argv):
    code, _, err = cli(capsys, *RUN, *argv, "--out", tmp_path / "out")
    assert_one_line(code, err, "objectives", "'itse' is listed twice")
    assert not (tmp_path / "out").exists()


def test_duplicate_objectives_are_refused_in_a_config(capsys, tmp_path):
    (tmp_path / "exp.toml").write_text('objectives = ["iae", "iae"]\nplants = ["stepper"]\ntuners = ["hand-pi"]\n')
    code, _, err = cli(capsys, "run", tmp_path / "exp.toml", "--out", tmp_path / "out")
    assert_one_line(code, err, "objectives", "'iae' is listed twice")
    with pytest.raises(UsageError, match="listed twice"):
        parse_experiment({"objectives": ["ise", "ise"]})


def test_a_case_file_holding_another_case_is_quarantined_and_run_again(capsys, run_copy, finished, no_report):
    a, b = cases(small_experiment())[:2]
    for src, dst in zip(case_paths(run_copy, a), case_paths(run_copy, b), strict=True):
        shutil.copyfile(src, dst)
    run_experiment(small_experiment(), run_copy, quiet=True, resume=True)
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and b.file_name in err and "not the one its name stands for" in err, err
    assert sorted(p.name for p in (run_copy / "quarantine").iterdir()) == sorted(p.name for p in case_paths(run_copy, b))
    runs = runs_of(run_copy)
    assert not runs.duplicated(["tuner", "plant", "objective", "seed"]).any()
    pd.testing.assert_frame_equal(runs, runs_of(finished))


def test_a_hand_edited_config_is_refused_on_resume(capsys, run_copy):
    config = run_copy / "config.toml"
    config.write_text(config.read_text().replace("budget = 8", "budget = 5"))
    before = tree(run_copy)
    code, _, err = cli(capsys, "run", "--resume", run_copy, "--quiet")
    assert_one_line(code, err, "config.toml", "changed after the run started")
    assert tree(run_copy) == before


def test_n_jobs_may_change_on_resume_and_the_digest_ignores_it(capsys, run_copy, finished):
    from bench.experiment.runner import experiment_digest

    assert experiment_digest(small_experiment(n_jobs=1)) == experiment_digest(small_experiment(n_jobs=2))
    assert experiment_digest(small_experiment(budget=8)) != experiment_digest(small_experiment(budget=9))
    (run_copy / "runs.parquet").unlink()
    code, _, err = cli(capsys, "run", "--resume", run_copy, "--n-jobs", "2", "--quiet")
    assert code == 0, err
    pd.testing.assert_frame_equal(runs_of(run_copy), runs_of(finished))


def test_stale_temporaries_are_removed_on_resume_and_files_named_like_them_are_not(run_copy, finished, no_report):
    stale = [run_copy / "cases" / ".0123456789abcdef.json.x1y2_9zq.tmp", run_copy / ".summary.csv.abcd1234.tmp",
             run_copy / "stats" / ".a12.csv.abcd1234.tmp", run_copy / "figures" / ".box-x.png.k2j4h6g8.tmp"]  # fmt: skip
    mine = [run_copy / ".mine.tmp", run_copy / ".notes.txt.abcd1234.tmp", run_copy / "stats" / ".x.tmp",
            run_copy / "cases" / "my.tmp.bak", run_copy / "cases" / "x.tmpl", run_copy / ".report.md.old.tmp",
            run_copy / ".runs.parquet.abcd1234.tmp" / "notes"]  # fmt: skip  # a folder named like a temporary
    for path in stale + mine:
        path.parent.mkdir(exist_ok=True)
        path.write_text("half")
    run_experiment(small_experiment(), run_copy, quiet=True, resume=True)
    assert not any(p.exists() for p in stale) and all(p.read_text() == "half" for p in mine)
    pd.testing.assert_frame_equal(runs_of(run_copy), runs_of(finished))


def test_force_clears_the_quarantined_cases_of_a_run(capsys, run_copy, no_report):
    (run_copy / "quarantine").mkdir()
    for name in ("0123456789abcdef.json", "0123456789abcdef.npy", "0123456789abcdef.json.1"):
        (run_copy / "quarantine" / name).write_text("moved")
    code, _, err = cli(capsys, *RUN, "--out", run_copy, "--force")
    assert code == 0, err
    assert not (run_copy / "quarantine").exists()


def test_the_temporary_an_interrupted_write_leaves_is_known_by_its_name(tmp_path, monkeypatch):
    from bench.model import atomic

    def interrupted(fh):
        raise KeyboardInterrupt

    monkeypatch.setattr(atomic.os, "unlink", lambda path: None)  # the temporary stays, as after a kill
    with pytest.raises(KeyboardInterrupt):
        atomic.replace(tmp_path / "runs.parquet", interrupted)
    (left,) = tmp_path.iterdir()
    assert atomic.temporary_target(left.name) == "runs.parquet" and atomic.temporaries(tmp_path) == [left]


@pytest.mark.parametrize("mine", [".mine.tmp", ".notes.txt.abcd1234.tmp", "stats/.x.tmp", "cases/my.tmp.bak", "cases/x.tmpl",
                                  "quarantine/my-notes.txt", ".report.md.old.tmp", ".runs.parquet.abcd1234.tmp/notes"])  # fmt: skip
def test_force_takes_a_file_named_like_a_temporary_for_the_users(capsys, run_copy, mine):
    (run_copy / mine).parent.mkdir(exist_ok=True)
    (run_copy / mine).write_text("mine")
    before = tree(run_copy)
    code, _, err = cli(capsys, *RUN, "--out", run_copy, "--force")
    assert_one_line(code, err, "which a run does not write; nothing was deleted")
    assert tree(run_copy) == before


def test_resume_refuses_a_folder_that_is_not_a_run_folder(capsys, tmp_path):
    (tmp_path / "config.toml").write_text(small_experiment().to_toml())
    code, _, err = cli(capsys, "run", "--resume", tmp_path, "--quiet")
    assert_one_line(code, err, "not a tunebench run folder")


# --------------------------------------------------------------------------- cases are data, never code

MARKER_NAME = "unpickled-marker"


class Payload:
    """An object whose unpickling creates a file: proof that a pickle was loaded."""

    def __init__(self, marker: Path):
        self.marker = marker

    def __reduce__(self):
        return (os.system, (f"touch {self.marker}",))


def test_a_crafted_pickle_in_cases_is_never_executed(capsys, run_copy, finished, tmp_path, no_report):
    marker = tmp_path / MARKER_NAME
    evil = pickle.dumps(Payload(marker))
    first, second, third = cases(small_experiment())[:3]
    j1, _ = case_paths(run_copy, first)
    j1.write_bytes(evil)  # a pickle where the row should be
    _, n2 = case_paths(run_copy, second)
    n2.write_bytes(evil)  # a pickle where the history should be
    _, n3 = case_paths(run_copy, third)
    with open(n3, "wb") as fh:  # an .npy of pickled objects
        np.save(fh, np.array([Payload(marker)], dtype=object), allow_pickle=True)
    (run_copy / "cases" / (j1.stem + ".pkl")).write_bytes(evil)  # the old format's name
    run_experiment(small_experiment(), run_copy, quiet=True, resume=True)
    assert not marker.exists(), "a pickle from the run folder was executed"
    err = capsys.readouterr().err
    assert err.count("\n") == 3 and err.count("the case runs again") == 3, err
    for path in (j1, n2, n3):
        assert str(path) in err
    pd.testing.assert_frame_equal(runs_of(run_copy), runs_of(finished))
    # and no pickle is ever written: every stored case is JSON + a plain float64 .npy
    for npy in (run_copy / "cases").glob("*.npy"):
        assert np.load(npy, allow_pickle=False).dtype == np.float64
    for stored in (run_copy / "cases").glob("*.json"):
        assert isinstance(json.loads(stored.read_text())["row"], dict)


@pytest.mark.parametrize("damage", ["truncated json", "empty json", "foreign json", "row without columns", "truncated npy",
                                    "missing npy", "vast npy header", "symlinked json"])  # fmt: skip
def test_a_damaged_case_is_quarantined_named_and_run_again(capsys, run_copy, finished, tmp_path, damage, no_report):
    case = cases(small_experiment())[1]
    json_path, npy = case_paths(run_copy, case)
    if damage == "truncated json":
        json_path.write_bytes(json_path.read_bytes()[:40])
    elif damage == "empty json":
        json_path.write_bytes(b"")
    elif damage == "foreign json":
        json_path.write_text(json.dumps([1, 2, 3]))
    elif damage == "row without columns":
        record = json.loads(json_path.read_text())
        record["row"] = {k: record["row"][k] for k in ("tuner", "plant", "objective", "seed")}
        json_path.write_text(json.dumps(record))
    elif damage == "truncated npy":
        npy.write_bytes(npy.read_bytes()[:100])
    elif damage == "missing npy":
        npy.unlink()
    elif damage == "vast npy header":  # np.load would allocate 8 PB before it found the data missing
        with open(npy, "wb") as fh:
            np.lib.format.write_array_header_1_0(fh, {"descr": "<f8", "fortran_order": False, "shape": (10**15,)})
            fh.write(bytes(16))
    else:
        outside = tmp_path / "outside.json"
        shutil.copyfile(json_path, outside)
        json_path.unlink()
        json_path.symlink_to(outside)
    run_experiment(small_experiment(), run_copy, quiet=True, resume=True)
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and json_path.name in err and "quarantine" in err, err
    assert json_path.name in {p.name for p in (run_copy / "quarantine").iterdir()}
    pd.testing.assert_frame_equal(runs_of(run_copy), runs_of(finished))


def test_a_stored_row_round_trips_non_finite_floats_and_string_parameters(tmp_path):
    from bench.experiment.runner import error_record

    case = Case("pso", "stepper:R=9", "itse", 3)
    row = error_record("") | {"constraints": "", "tuner": "pso", "plant": "stepper:R=9", "objective": "itse", "seed": 3, "tuner_params": '{"w": 0.5}',
           "scenario": "servo", "budget": 400, "status": "ok", "cost": math.inf, "ISE": -math.inf, "ke": math.nan, "gain_margin": None, "stable": np.bool_(False),
           "kp": np.float64(0.1 + 0.2), "n_evals": np.int64(7), "message": "ok: 'quoted' \"text\" ü"}  # fmt: skip
    history = np.array([math.inf, 3.0, 0.1 + 0.2])
    run_folder.save_case(tmp_path, case, row, history)
    loaded, hist = run_folder.load_case(tmp_path, case)
    np.testing.assert_array_equal(hist, history)
    assert loaded["cost"] == math.inf and loaded["ISE"] == -math.inf and math.isnan(loaded["ke"])
    assert loaded["kp"] == 0.1 + 0.2 and loaded["n_evals"] == 7 and loaded["stable"] is False and loaded["gain_margin"] is None
    assert loaded["tuner_params"] == '{"w": 0.5}' and loaded["message"] == row["message"]
    assert run_folder.load_case(tmp_path, Case("pso", "stepper", "itse", 3)) is None


# --------------------------------------------------------------------------- outputs are written, never followed


def synthetic(path: Path) -> Path:
    from tests.synthetic import make_runs, write_run

    runs, history = make_runs(tuners=("hand-pi", "pso"), plants=("stepper",), seeds=range(3), budget=12)
    return write_run(path, runs, history)


def test_report_replaces_symlinked_outputs_and_leaves_their_targets_alone(capsys, tmp_path):
    out = synthetic(tmp_path / "run")
    outside = tmp_path / "outside"
    outside.mkdir()
    target = outside / "precious.csv"
    target.write_text("precious")
    (out / "summary.csv").symlink_to(target)
    (out / "report.md").symlink_to(outside / "not-there.md")
    (out / "stats").symlink_to(outside, target_is_directory=True)
    code, _, err = cli(capsys, "report", out)
    assert code == 0, err
    assert target.read_text() == "precious" and sorted(p.name for p in outside.iterdir()) == ["precious.csv"]
    for name in ("summary.csv", "report.md", "stats"):
        assert not (out / name).is_symlink(), name
    assert pd.read_csv(out / "summary.csv")["tuner"].tolist()[:1] == ["hand-pi"]
    assert (out / "stats" / "friedman.csv").is_file()
    assert not list(out.glob(".*.tmp")) and not list((out / "figures").glob(".*.tmp"))


@pytest.mark.parametrize("mine", ["report.md", "summary.tex", "stats/pairs.csv"])
def test_report_writes_over_no_file_of_a_folder_that_is_not_a_run_folder(capsys, tmp_path, mine):
    # tables copied into a folder of one's own, next to notes named as a report's files
    out = synthetic(tmp_path / "analysis")
    (out / mine).parent.mkdir(exist_ok=True)
    (out / mine).write_text("mine")
    before = tree(out)
    code, _, err = cli(capsys, "report", out)
    assert_one_line(code, err, "is not a tunebench run folder", repr(mine), "would write over")
    assert tree(out) == before
    (out / mine).unlink()
    for _ in range(2):  # without them it reports, and again: it writes over what it recorded writing
        code, _, err = cli(capsys, "report", out)
        assert code == 0, err
    assert (out / "report.md").read_text() != "mine"


@pytest.mark.parametrize("mine", ['{"my": "settings"}', '{"format": 1, "written": ["notes.txt"], "earlier": []}'])
def test_report_writes_over_no_report_files_json_of_a_folder_that_is_not_a_run_folder(capsys, tmp_path, mine):
    out = synthetic(tmp_path / "analysis")
    (out / run_folder.REPORT_FILES).write_text(mine)  # the user's, or a record naming a file outside stats/ and figures/
    before = tree(out)
    code, _, err = cli(capsys, "report", out)
    assert_one_line(code, err, "is not a tunebench run folder", "report-files.json is not a record a report wrote")
    assert tree(out) == before
    (out / run_folder.REPORT_FILES).unlink()
    code, _, err = cli(capsys, "report", out)
    assert code == 0, err
    code, _, err = cli(capsys, "report", out)  # its own record now: it reports again
    assert code == 0 and run_folder.recorded_report_files(out).written, err


def test_report_neither_appends_to_nor_deletes_a_report_files_pending_of_ones_own(capsys, tmp_path):
    out = synthetic(tmp_path / "analysis")
    (out / run_folder.REPORT_JOURNAL).write_text("todo\n")
    before = tree(out)
    code, _, err = cli(capsys, "report", out)
    assert_one_line(code, err, "is not a tunebench run folder", "report-files.pending is not a journal a report wrote")
    assert tree(out) == before


def test_resume_refuses_a_symlinked_cases_folder_and_leaves_its_cases_alone(capsys, run_copy, tmp_path):
    store = tmp_path / "elsewhere"
    (run_copy / "cases").rename(store)
    (run_copy / "cases").symlink_to(store, target_is_directory=True)
    before = tree(store)
    code, _, err = cli(capsys, "run", "--resume", run_copy, "--quiet")
    assert_one_line(code, err, "cases/ is a symbolic link", "put that folder in its place")
    assert (run_copy / "cases").is_symlink() and tree(store) == before


@pytest.mark.parametrize("damage", ["truncated", "empty", "foreign", "rows twice", "cost as text", "n_evals as float"])
def test_a_damaged_runs_table_is_one_line_naming_it(capsys, tmp_path, damage):
    out = synthetic(tmp_path / "run")
    path = out / "runs.parquet"
    runs = pd.read_parquet(path)
    if damage == "truncated":
        path.write_bytes(path.read_bytes()[: path.stat().st_size // 2])
    elif damage == "empty":
        path.write_bytes(b"")
    elif damage == "rows twice":
        pd.concat([runs, runs]).to_parquet(path)
    elif damage == "cost as text":
        runs.astype({"cost": str}).to_parquet(path)
    elif damage == "n_evals as float":  # a column the report does not need is checked too
        runs.astype({"n_evals": float}).to_parquet(path)
    else:
        pd.DataFrame({"x": [1.0, 2.0]}).to_parquet(path)
    code, _, err = cli(capsys, "report", out)
    assert_one_line(code, err, str(path))
    if damage == "n_evals as float":
        assert "column 'n_evals' holds float64, not integers" in err


def test_report_rebuilds_a_damaged_runs_table_from_the_stored_cases(capsys, run_copy, finished, monkeypatch):
    import bench.reporting.report

    monkeypatch.setattr(bench.reporting.report, "build_report", lambda folder: folder / "report.html")
    (run_copy / "runs.parquet").write_bytes(b"PAR1 not really")
    (run_copy / "history.parquet").unlink()
    code, _, err = cli(capsys, "report", run_copy)
    assert code == 0 and err.count("\n") == 1 and "rebuilt runs.parquet" in err, err
    pd.testing.assert_frame_equal(runs_of(run_copy), runs_of(finished))
    pd.testing.assert_frame_equal(pd.read_parquet(run_copy / "history.parquet"), pd.read_parquet(finished / "history.parquet"))
    # without every case, there is nothing to rebuild from: the damaged file is named
    (run_copy / "runs.parquet").write_bytes(b"")
    next((run_copy / "cases").glob("*.json")).unlink()
    code, _, err = cli(capsys, "report", run_copy)
    assert_one_line(code, err, str(run_copy / "runs.parquet"), "cannot rebuild")


def test_a_damaged_case_stops_the_report_rebuilding_the_tables_and_stays_where_it_is(capsys, run_copy):
    (run_copy / "runs.parquet").unlink()
    damaged = sorted((run_copy / "cases").glob("*.json"))[1]
    damaged.write_text("{not json")
    before = tree(run_copy)
    code, _, err = cli(capsys, "report", run_copy)  # the report runs no case: it moves none to quarantine/
    assert_one_line(code, err, str(damaged), "unusable", "cannot rebuild", "--resume", "quarantine/")
    assert tree(run_copy) == before and not (run_copy / "quarantine").exists()


@pytest.mark.parametrize("stale", ["another run's rows", "a row short", "a column short", "another budget"])
def test_report_rebuilds_a_readable_table_that_is_not_the_folders(capsys, run_copy, finished, monkeypatch, stale):
    import bench.reporting.report

    monkeypatch.setattr(bench.reporting.report, "build_report", lambda folder: folder / "report.html")
    runs = pd.read_parquet(run_copy / "runs.parquet")
    changed = {"another run's rows": runs.assign(seed=runs["seed"] + 2), "a row short": runs.iloc[1:],
               "a column short": runs.drop(columns=["controller"]), "another budget": runs.assign(budget=12)}[stale]  # fmt: skip
    changed.to_parquet(run_copy / "runs.parquet")
    code, _, err = cli(capsys, "report", run_copy)
    assert code == 0 and err.count("\n") == 1 and "rebuilt runs.parquet" in err, err
    pd.testing.assert_frame_equal(runs_of(run_copy), runs_of(finished))
    # a table of an interrupted extension (config.toml grown, some of its cases missing) is refused, not reported
    changed.to_parquet(run_copy / "runs.parquet")
    next((run_copy / "cases").glob("*.json")).unlink()
    code, _, err = cli(capsys, "report", run_copy)
    assert_one_line(code, err, str(run_copy / "runs.parquet"), "finish the run with --resume")
    code, _, err = cli(capsys, "export", run_copy, "--format", "ioh", run_copy.parent / "ioh")
    assert_one_line(code, err, str(run_copy / "runs.parquet"))
    assert not (run_copy.parent / "ioh").exists()


def test_a_folder_whose_tuner_plugin_is_gone_is_still_read(run_copy, monkeypatch):
    from bench.experiment import runner

    def gone(tuner):
        raise UsageError(f"unknown tuner {tuner!r}")

    monkeypatch.setattr(runner, "own_family", gone)  # its cases cannot be listed: the tables are only read
    assert runner.restore_tables(run_copy) is False


@pytest.mark.parametrize("command", ["report", "export"])
def test_a_config_edited_after_the_run_is_refused_by_report_and_export(capsys, run_copy, command):
    config = run_copy / "config.toml"
    config.write_text(config.read_text().replace("budget = 8", "budget = 30"))
    argv = ["report", run_copy] if command == "report" else ["export", run_copy, "--format", "ioh", run_copy.parent / "ioh"]
    code, _, err = cli(capsys, *argv)
    assert_one_line(code, err, "config.toml there was changed after the run started")


def test_case_runs_a_stored_case_again_and_says_whether_it_reproduces_the_row(capsys, run_copy):
    runs = runs_of(run_copy)
    for row in runs.itertuples():
        code, out, err = cli(capsys, "case", run_copy, "--tuner", row.tuner, "--plant", row.plant, "--seed", row.seed, "--json")
        assert code == 0, err
        record = json.loads(out)
        assert record["stored"] == "same" and "differences" not in record
        assert record["case"] == {"tuner": row.tuner, "plant": row.plant, "objective": "itse", "seed": row.seed}
        assert record["row"]["cost"] == row.cost and record["row"]["kp"] == row.kp and record["row"]["ki"] == row.ki
    # a stored row changed by hand is named, column by column
    case = Case("random-search", "stepper", "itse", 1)
    path = run_copy / "cases" / case.file_name
    stored = json.loads(path.read_text())
    stored["row"]["rise_time"] *= 1.5
    path.write_text(json.dumps(stored))
    code, out, err = cli(capsys, "case", run_copy, "--tuner", "random-search", "--plant", "stepper", "--seed", "1")
    assert code == 0 and "stored row: DIFFERS in rise_time" in out, err
    stored["row"]["cost"] *= 1.5  # a stored row that contradicts itself: unusable, and left where it is
    path.write_text(json.dumps(stored))
    code, out, err = cli(capsys, "case", run_copy, "--tuner", "random-search", "--plant", "stepper", "--seed", "1")
    assert code == 0 and "stored row: unusable" in out and "is not its ITSE" in out and path.exists(), err
    path.unlink()
    path.with_suffix(".npy").unlink()
    code, out, err = cli(capsys, "case", run_copy, "--tuner", "random-search", "--plant", "stepper", "--seed", "1", "--json")
    assert code == 0 and json.loads(out)["stored"] == "absent", err
    assert not path.exists()  # case only reads the folder
    # a config gives the same row, with nothing to compare it with
    code, out, err = cli(
        capsys, "case", run_copy / "config.toml", "--tuner", "hand-pi", "--plant", "stepper", "--seed", "0", "--json"
    )
    assert code == 0 and "stored" not in json.loads(out), err
    assert json.loads(out)["row"]["cost"] == runs.query("tuner == 'hand-pi' and seed == 0")["cost"].item()


def test_case_prints_the_gains_of_its_family_and_refuses_a_tuner_that_is_gone(capsys, run_copy, tmp_path, monkeypatch):
    config = tmp_path / "pidf.toml"
    config.write_text('tuners = ["random-search"]\nplants = ["ah-fotd:T=1"]\ncontrollers = ["pi", "pidf"]\nseeds = 1\n'
                      "budget = 8\nn_jobs = 1\n")  # fmt: skip
    argv = ["case", config, "--tuner", "random-search", "--plant", "ah-fotd:T=1", "--seed", "0", "--controller", "pidf"]
    code, out, err = cli(capsys, *argv)
    row = json.loads(cli(capsys, *argv, "--json")[1])["row"]
    assert code == 0 and row["controller"] == "pidf", err
    for name in ("kp", "ki", "kd", "tf"):  # every digit, to be typed back into evaluate
        assert f"\n{name} " in out and repr(row[name]) in out
    from bench.model import registry

    def gone(name, **params):
        raise UsageError(f"unknown tuner {name!r}")

    monkeypatch.setattr(registry, "make_tuner", gone)  # the run folder's tuner no longer installed
    code, _, err = cli(capsys, "case", run_copy, "--tuner", "random-search", "--plant", "stepper", "--seed", "0")
    assert_one_line(code, err, "unknown tuner 'random-search'")


def report_folder_files(out: Path) -> set[str]:
    """Every file of ``stats/`` and ``figures/``, and each top-level output there is, named as the record names them."""
    inside = {f"{p.parent.name}/{p.name}" for sub in run_folder.REPORT_FOLDERS for p in (out / sub).iterdir() if p.is_file()}
    return inside | {name for name in run_folder.REPORT_OUTPUTS if (out / name).is_file()}


@pytest.mark.parametrize("stale", ["some cases' history", "a row short"])
def test_report_rebuilds_a_history_that_is_not_the_runs(capsys, run_copy, finished, monkeypatch, stale):
    import bench.reporting.report

    monkeypatch.setattr(bench.reporting.report, "build_report", lambda folder: folder / "report.html")
    history = pd.read_parquet(run_copy / "history.parquet")
    first = history[list(KEY)].iloc[0].tolist()
    own = (history[list(KEY)] == first).all(axis=1)
    changed = history[own] if stale == "some cases' history" else history.iloc[:-1]  # a subset of its cases' rows
    changed.to_parquet(run_copy / "history.parquet")
    code, _, err = cli(capsys, "report", run_copy)
    assert code == 0 and "one row per evaluation" in err and "rebuilt runs.parquet and history.parquet" in err, err
    pd.testing.assert_frame_equal(pd.read_parquet(run_copy / "history.parquet"), pd.read_parquet(finished / "history.parquet"))


def test_a_history_of_older_code_without_a_controller_column_is_still_the_runs(capsys, run_copy, monkeypatch):
    import bench.reporting.report

    monkeypatch.setattr(bench.reporting.report, "build_report", lambda folder: folder / "report.html")
    pd.read_parquet(run_copy / "history.parquet").drop(columns=["controller"]).to_parquet(run_copy / "history.parquet")
    before = tree(run_copy)
    code, _, err = cli(capsys, "report", run_copy)
    assert code == 0 and "rebuilt" not in err, err
    assert tree(run_copy) == before


def test_a_references_table_without_every_block_of_the_run_is_named_and_resume_completes_it(capsys, run_copy, finished):
    references = pd.read_parquet(run_copy / "references.parquet")
    assert len(references) == 2
    references.iloc[:1].to_parquet(run_copy / "references.parquet")  # another run's, of fewer seeds
    code, _, err = cli(capsys, "report", run_copy)
    assert_one_line(code, err, "its 1 rows are not the references of the run's 2 blocks", "computes the references again")
    code, _, err = cli(capsys, "run", "--resume", run_copy, "--quiet")
    assert code == 0, err
    pd.testing.assert_frame_equal(*(pd.read_parquet(f / "references.parquet") for f in (run_copy, finished)))


@pytest.mark.parametrize("column", ["controller", "n_evals", "ITSE", "feasible"])
@pytest.mark.parametrize("every", [False, True])
def test_a_stored_case_without_a_column_the_tool_writes_is_unusable_and_runs_again(capsys, run_copy, finished, column, every):
    files = sorted((run_copy / "cases").glob("*.json"))
    for path in files if every else files[:1]:  # every case: as an older version would have written them
        record = json.loads(path.read_text())
        del record["row"][column]
        path.write_text(json.dumps(record))
    (run_copy / "runs.parquet").unlink()
    code, _, err = cli(capsys, "report", run_copy)
    assert_one_line(code, err, "unusable", f"its row lacks {column!r}", "cannot rebuild", "--resume")
    code, _, err = cli(capsys, *RUN, "--resume", run_copy)
    assert code == 0, err
    assert len(list((run_copy / "quarantine").glob("*.json"))) == (len(files) if every else 1)
    pd.testing.assert_frame_equal(runs_of(run_copy), runs_of(finished))


def test_a_damaged_references_table_is_named_and_a_previous_reports_tables_do_not_outlive_it(capsys, run_copy):
    (run_copy / "references.parquet").write_bytes(b"PAR1 not really")
    code, _, err = cli(capsys, "report", run_copy)
    assert_one_line(code, err, str(run_copy / "references.parquet"), "computes the references again")
    (run_copy / "references.parquet").unlink()  # no references now: the tables of a report that had them go
    stale = ["stats/references.csv", "stats/reference_gaps.csv", "stats/family_gains.csv", "figures/ecdf-itse.svg"]
    mine = {"stats/my_notes.csv", "figures/step-by-step-notes.png"}
    for name in [*stale, *mine]:
        (run_copy / name).parent.mkdir(exist_ok=True)
        (run_copy / name).write_text("stale, or the user's")
    # as a report with references, gains and SVG figures recorded it
    run_folder.record_report_files(run_copy, run_folder.ReportFiles(frozenset(stale), frozenset()))
    code, _, err = cli(capsys, "report", run_copy)
    assert code == 0, err
    assert not any((run_copy / name).exists() for name in stale) and (run_copy / "figures" / "ecdf-itse.png").is_file()
    for name in mine:  # recorded by no report: the user's
        assert (run_copy / name).read_text() == "stale, or the user's"
    record = run_folder.recorded_report_files(run_copy)
    assert record.written == report_folder_files(run_copy) - mine and not record.earlier
    assert {"stats/verdicts.json", "stats/pairs.csv", "figures/box-itse-ITSE.png"} <= record.written


def put_while_reporting(monkeypatch, path: Path, text: str) -> None:
    """Have the next report write ``text`` to ``path`` (the user's file) once it has computed its verdicts: after
    its first tables, before the rest of them and the top-level outputs."""
    from bench.reporting import report

    original = report.write_verdicts

    def write_verdicts_and_put_the_users_file(verdicts, records):
        path.parent.mkdir(exist_ok=True)
        path.write_text(text)
        return original(verdicts, records)

    monkeypatch.setattr(report, "write_verdicts", write_verdicts_and_put_the_users_file)


def test_a_file_the_user_writes_while_a_report_runs_is_not_recorded_as_the_reports(run_copy, monkeypatch):
    notes = run_copy / "stats" / "my_notes.md"
    put_while_reporting(monkeypatch, notes, "written by the user while the report runs")
    build_report(run_copy)
    monkeypatch.undo()
    record = run_folder.recorded_report_files(run_copy)
    assert "stats/my_notes.md" not in record.written and record.written == report_folder_files(run_copy) - {"stats/my_notes.md"}
    build_report(run_copy)
    assert notes.read_text() == "written by the user while the report runs"
    assert run_folder._foreign_inside(run_copy) == [notes]  # --force keeps the folder


def test_a_folder_of_an_earlier_version_keeps_its_report_files_and_force_still_replaces_it(capsys, reported_copy):
    (reported_copy / run_folder.REPORT_FILES).unlink()  # as an earlier version left it, one earlier figure besides
    (reported_copy / "figures" / "box-itse-ITSE.svg").write_text("an SVG no longer asked for")
    before = report_folder_files(reported_copy)
    build_report(reported_copy)
    build_report(reported_copy)  # the second with a record: the earlier files are still not removed
    assert report_folder_files(reported_copy) == before
    record = run_folder.recorded_report_files(reported_copy)
    assert record.earlier == {"figures/box-itse-ITSE.svg"} and record.written == before - record.earlier
    assert not run_folder._foreign_inside(reported_copy)
    run_experiment(small_experiment(seeds=1), reported_copy, quiet=True, force=True)
    assert not (reported_copy / "figures").exists()


def test_a_report_that_fails_names_its_own_error_and_records_what_it_wrote(capsys, reported_copy, monkeypatch):
    from bench.reporting import report

    (reported_copy / run_folder.REPORT_FILES).unlink()  # a folder of an earlier version
    (reported_copy / "figures" / "step-my-notes.png").write_text("the user's")

    def full_disk(*args, **kwargs):
        raise OutputError("cannot write the verdicts: No space left on device")

    monkeypatch.setattr(report, "write_verdicts", full_disk)
    (reported_copy / run_folder.REPORT_FILES).mkdir()  # nor can the record be written: the report's error stands
    with pytest.raises(OutputError, match="the verdicts"):
        build_report(reported_copy)
    (reported_copy / run_folder.REPORT_FILES).rmdir()
    with pytest.raises(OutputError, match="the verdicts"):
        build_report(reported_copy)
    record = run_folder.recorded_report_files(reported_copy)
    assert {"stats/fixed_budget.csv", "figures/box-itse-ITSE.png"} <= record.written  # what it wrote before it failed
    assert "stats/pairs.csv" in record.earlier and "stats/pairs.csv" not in record.written
    assert "figures/step-my-notes.png" in record.earlier  # a report's name in a folder without a record: the run's
    assert not run_folder._foreign_inside(reported_copy)
    monkeypatch.undo()
    build_report(reported_copy)
    assert (reported_copy / "figures" / "step-my-notes.png").read_text() == "the user's"


@pytest.fixture(scope="module")
def reported(finished, tmp_path_factory):
    """The finished run with its report."""
    out = tmp_path_factory.mktemp("reported") / "run"
    shutil.copytree(finished, out)
    build_report(out)
    return out


@pytest.fixture
def reported_copy(reported, tmp_path):
    out = tmp_path / "run"
    shutil.copytree(reported, out)
    return out


def test_force_deletes_what_the_last_report_recorded_and_keeps_a_file_of_a_reports_name(capsys, reported_copy):
    mine = reported_copy / "figures" / "step-my-notes.png"  # the name a report could give a figure, but none did
    mine.write_text("precious")
    before = tree(reported_copy)
    code, _, err = cli(capsys, *RUN, "--out", reported_copy, "--force")
    assert_one_line(code, err, "'figures/step-my-notes.png'", "which a run does not write", "nothing was deleted")
    assert tree(reported_copy) == before
    mine.unlink()
    run_experiment(small_experiment(seeds=1), reported_copy, quiet=True, force=True)
    assert not (reported_copy / "stats").exists() and not (reported_copy / run_folder.REPORT_FILES).exists()


@pytest.mark.parametrize("record", ["{not json", '{"format": 1, "written": ["stats/../../victim.txt"], "earlier": []}',
                                    '{"format": 1, "written": "stats/pairs.csv", "earlier": []}',
                                    '{"format": 2, "written": [], "earlier": []}', '{"format": 1, "files": []}'])  # fmt: skip
def test_a_damaged_record_of_a_reports_files_stops_force(capsys, reported_copy, record):
    (reported_copy / run_folder.REPORT_FILES).write_text(record)
    before = tree(reported_copy)
    code, _, err = cli(capsys, *RUN, "--out", reported_copy, "--force")
    assert_one_line(code, err, str(reported_copy / run_folder.REPORT_FILES), "writes it again")
    assert tree(reported_copy) == before


def test_the_next_report_replaces_a_damaged_record_and_makes_no_other_file_the_runs(reported_copy):
    victim = reported_copy.parent / "victim.txt"
    victim.write_text("precious")
    (reported_copy / run_folder.REPORT_FILES).write_text('{"format": 1, "written": ["stats/../../victim.txt"], "earlier": []}')
    mine = reported_copy / "figures" / "step-my-notes.png"  # refused before the record was damaged: refused after
    mine.write_text("precious")
    build_report(reported_copy)
    assert victim.read_text() == "precious" and mine.read_text() == "precious"
    record = run_folder.recorded_report_files(reported_copy)
    assert record.written == report_folder_files(reported_copy) - {"figures/step-my-notes.png"} and not record.earlier
    assert run_folder._foreign_inside(reported_copy) == [mine]


@pytest.mark.parametrize("mine", ["stats/pairs.csv", "figures/box-itse-ITSE.png"])  # one table, one figure (a worker's)
def test_a_report_writes_over_no_file_of_a_run_folder_that_no_report_wrote(capsys, reported_copy, mine):
    record = run_folder.recorded_report_files(reported_copy)
    # as a report that did not write that name recorded it (say, before figure_formats asked for it), the user's file there
    run_folder.record_report_files(reported_copy, record._replace(written=record.written - {mine}))
    (reported_copy / mine).write_text("the user's")
    code, _, err = cli(capsys, "report", reported_copy)
    assert_one_line(code, err, str(reported_copy / mine), "no report of", "move it, then run `tunebench report")
    assert (reported_copy / mine).read_text() == "the user's"
    assert mine not in run_folder.recorded_report_files(reported_copy).written
    assert run_folder._foreign_inside(reported_copy) == [reported_copy / mine]  # --force keeps it too
    (reported_copy / mine).rename(reported_copy.parent / "moved")
    code, _, err = cli(capsys, "report", reported_copy)
    assert code == 0, err
    assert mine in run_folder.recorded_report_files(reported_copy).written and not run_folder._foreign_inside(reported_copy)


def killed_while_writing(name: str):
    """A write that stops the report the way SIGKILL would: no ``finally`` of the report runs after it."""
    original = atomic.replace

    def replace(path, write, **kwargs):
        if Path(path).name == name:
            original(path, write, **kwargs)
            os._exit(9)
        return original(path, write, **kwargs)

    return replace


def killed_before_the_rename(name: str):
    """``os.replace`` stopping the report the way SIGKILL would when a finished file is about to take ``name``."""
    original = os.replace

    def replace(src, dst, *args, **kwargs):
        if Path(dst).name == name:
            os._exit(9)
        return original(src, dst, *args, **kwargs)

    return replace


def report_then_die(out: Path, name: str, *, before_rename: bool = False) -> int:
    """Report ``out`` in a forked child that ends, as SIGKILL would end it, once it has written a file of ``name`` (with
    ``before_rename``: once that file is complete, before it takes the name); its exit code."""

    def child_report():
        from unittest import mock

        from bench.reporting import report

        die = mock.patch.object(os, "replace", killed_before_the_rename(name)) if before_rename else \
            mock.patch.object(atomic, "replace", killed_while_writing(name))  # fmt: skip
        with mock.patch.object(report, "figure_workers", return_value=1), die:  # figures drawn in the child
            build_report(out)

    child = multiprocessing.get_context("fork").Process(target=child_report)
    child.start()
    child.join()
    return child.exitcode


def test_the_files_of_a_killed_report_are_the_runs_for_the_next_report_and_for_force(capsys, run_copy):
    assert report_then_die(run_copy, "pairs.csv") == 9 and (run_copy / "stats" / "pairs.csv").is_file()
    assert run_folder.recorded_report_files(run_copy) is None  # it recorded nothing: only the journal names its files
    journal = run_folder.journaled_report_files(run_copy)
    assert {"stats/pairs.csv", "stats/fixed_budget.csv"} <= journal <= report_folder_files(run_copy) | journal
    assert not run_folder._foreign_inside(run_copy)  # --force may delete them
    code, _, err = cli(capsys, "report", run_copy)  # and the next report writes over them
    assert code == 0, err
    assert not (run_copy / run_folder.REPORT_JOURNAL).exists()
    assert run_folder.recorded_report_files(run_copy).written == report_folder_files(run_copy)


def test_a_file_of_ones_own_at_a_name_a_killed_report_wrote_is_not_taken_for_the_runs(capsys, run_copy):
    assert report_then_die(run_copy, "pairs.csv") == 9
    replaced, edited = run_copy / "stats" / "fixed_budget.csv", run_copy / "stats" / "pairs.csv"
    replaced.unlink()
    replaced.write_text("mine, in place of the report's")  # a new file at the name
    with edited.open("a") as fh:
        fh.write("my note\n")  # the report's file, changed in place
    journal = run_folder.journaled_report_files(run_copy)
    assert "stats/fixed_budget.csv" not in journal and "stats/pairs.csv" not in journal and journal
    foreign = set(run_folder._foreign_inside(run_copy))
    assert {replaced, edited} <= foreign  # --force refuses to delete them
    code, _, err = cli(capsys, "report", run_copy)
    assert code == 2 and "a report would write over this file, which was changed or replaced after a report" in err
    assert replaced.read_text() == "mine, in place of the report's" and edited.read_text().endswith("my note\n")


def test_the_files_of_a_report_killed_twice_are_the_runs_for_the_third(capsys, run_copy):
    assert report_then_die(run_copy, "verdicts.json") == 9
    assert report_then_die(run_copy, "groups.csv") == 9  # the second rewrites the first's files, and is killed too
    assert not run_folder._foreign_inside(run_copy)
    code, _, err = cli(capsys, "report", run_copy)
    assert code == 0, err
    assert run_folder.recorded_report_files(run_copy).written == report_folder_files(run_copy)


def test_a_killed_reports_files_stay_the_runs_in_a_copy_of_the_folder_or_once_touched(capsys, run_copy, tmp_path):
    assert report_then_die(run_copy, "pairs.csv") == 9
    copy = tmp_path / "copy"
    shutil.copytree(run_copy, copy)  # new inodes and times, the same contents
    os.utime(copy / "stats" / "fixed_budget.csv", (0, 0))
    assert run_folder.journaled_report_files(copy) == run_folder.journaled_report_files(run_copy) != frozenset()
    assert not run_folder._foreign_inside(copy)
    code, _, err = cli(capsys, "report", copy)
    assert code == 0, err


def test_a_file_the_user_puts_at_a_name_of_the_journal_while_a_report_runs_is_not_written_over(capsys, run_copy, monkeypatch):
    assert report_then_die(run_copy, "report.html") == 9  # it wrote pairs.csv before: a name of the journal
    mine = run_copy / "stats" / "pairs.csv"
    assert "stats/pairs.csv" in run_folder.journaled_report_files(run_copy)
    put_while_reporting(monkeypatch, mine, "the user's, put there while the report runs")
    with pytest.raises(UsageError, match=r"pairs\.csv: a report would write over this file, which was changed"):
        build_report(run_copy)
    assert mine.read_text() == "the user's, put there while the report runs"


def test_a_report_removes_the_temporaries_a_killed_report_left(capsys, run_copy):
    assert report_then_die(run_copy, "pairs.csv", before_rename=True) == 9
    left = [p for sub in ("stats", "figures") for p in (run_copy / sub).iterdir() if atomic.is_temporary(p)]
    assert left  # the table that never took its name
    code, _, err = cli(capsys, "report", run_copy)
    assert code == 0, err
    assert not any(p.exists() for p in left)


def test_a_name_journaled_for_a_file_that_never_took_it_is_not_the_runs(capsys, run_copy):
    name = run_copy / "stats" / "pairs.csv"
    assert report_then_die(run_copy, name.name, before_rename=True) == 9
    assert not name.exists() and "stats/pairs.csv\t" in (run_copy / run_folder.REPORT_JOURNAL).read_text()
    name.write_text("mine")  # put at the name afterwards
    assert "stats/pairs.csv" not in run_folder.journaled_report_files(run_copy) and name in run_folder._foreign_inside(run_copy)
    code, _, err = cli(capsys, "report", run_copy)
    assert code == 2 and f"{name}: a report would write over this file" in err and name.read_text() == "mine"


def test_a_killed_first_report_in_a_folder_that_is_not_a_run_folder_does_not_stop_the_next(capsys, tmp_path):
    out = synthetic(tmp_path / "analysis")
    assert report_then_die(out, "summary.tex") == 9 and (out / "summary.csv").is_file()  # no record yet
    code, _, err = cli(capsys, "report", out)  # its files are a report's by the journal: not the user's
    assert code == 0, err
    assert not (out / run_folder.REPORT_JOURNAL).exists() and run_folder.recorded_report_files(out).written


def test_a_figure_worker_killed_mid_report_leaves_its_file_the_runs(capsys, reported_copy, monkeypatch):
    from bench.reporting import report

    name = "box-itse-ITSE.png"
    record = run_folder.recorded_report_files(reported_copy)
    run_folder.record_report_files(reported_copy, record._replace(written=record.written - {f"figures/{name}"}))
    (reported_copy / "figures" / name).unlink()  # a name this report writes anew, in a worker that dies once it has
    parent, original = os.getpid(), atomic.replace

    def replace(path, write, **kwargs):
        result = original(path, write, **kwargs)
        if os.getpid() != parent and Path(path).name == name:
            os._exit(9)
        return result

    monkeypatch.setattr(atomic, "replace", replace)
    monkeypatch.setattr(report, "figure_workers", lambda: 2)
    with pytest.raises(RunAborted, match="a figure worker of the report died") as died:
        build_report(reported_copy)
    assert f"`tunebench report {reported_copy}` draws the rest" in str(died.value)
    monkeypatch.undo()
    assert f"figures/{name}" in run_folder.recorded_report_files(reported_copy).written  # named by the journal
    assert not (reported_copy / run_folder.REPORT_JOURNAL).exists() and not run_folder._foreign_inside(reported_copy)
    code, _, err = cli(capsys, "report", reported_copy)
    assert code == 0, err


LOCK_THEN_FORK = """
import os, sys, time
from pathlib import Path
from bench.experiment import run_folder
with run_folder.locked(Path(sys.argv[1]), create=False):
    pid = os.fork()
    if pid == 0:  # a child that outlives the writer, as a figure worker of a killed report did
        time.sleep(60)
        os._exit(0)
    Path(sys.argv[2]).write_text(str(pid))
    os._exit(0)  # the writer dies holding the lock
"""


def test_a_forked_child_does_not_keep_a_dead_writers_lock(run_copy, tmp_path):
    child = tmp_path / "child"
    subprocess.run([sys.executable, "-c", LOCK_THEN_FORK, str(run_copy), str(child)], check=True, timeout=60,
                   env={**os.environ, "PYTHONPATH": os.getcwd()})  # fmt: skip
    pid = int(child.read_text())
    try:
        os.kill(pid, 0)  # still sleeping
        with run_folder.locked(run_copy, create=False):  # taken at once: the child closed its copy of the lock
            pass
    finally:
        with contextlib.suppress(ProcessLookupError):
            os.kill(pid, signal.SIGKILL)


def test_a_figure_worker_dies_with_the_report(tmp_path):
    alive = tmp_path / "alive"
    script = f"""
import os, time
from bench.reporting import report
if os.fork() == 0:
    report._die_with(os.getppid())
    open({str(alive)!r}, "w").write(str(os.getpid()))
    time.sleep(60)
    os._exit(0)
time.sleep(0.5)
os._exit(0)
"""
    subprocess.run([sys.executable, "-c", script], check=True, timeout=60, env={**os.environ, "PYTHONPATH": os.getcwd()})
    pid = int(alive.read_text())
    for _ in range(100):
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            break
        time.sleep(0.05)
    else:
        os.kill(pid, signal.SIGKILL)
        pytest.fail("the worker outlived its report")


def journal_line(out: Path, name: str) -> str:
    """The journal's line for the file ``out / name`` as it is now, computed here: its size and SHA-256."""
    data = (out / name).read_bytes()
    return f"{name}\t{len(data)}\t{hashlib.sha256(data).hexdigest()}\n"


def test_a_journal_names_only_files_of_the_report_folders(run_copy):
    for name in ("stats/pairs.csv", "figures/a.png", "summary.csv"):
        (run_copy / name).parent.mkdir(exist_ok=True)
        (run_copy / name).write_text("a report's")
    (run_copy.parent / "victim.txt").write_text("outside")
    lines = [journal_line(run_copy, name) for name in ("stats/pairs.csv", "../victim.txt", "config.toml", "figures/a.png")]
    lines += ["stats/pairs.csv\n", journal_line(run_copy, "summary.csv"), journal_line(run_copy, "stats/../stats/pairs.csv")]
    (run_copy / run_folder.REPORT_JOURNAL).write_text("".join(lines))
    assert run_folder.journaled_report_files(run_copy) == {"stats/pairs.csv", "figures/a.png", "summary.csv"}
    (run_copy / run_folder.REPORT_JOURNAL).unlink()
    (run_copy / run_folder.REPORT_JOURNAL).symlink_to(run_copy / "config.toml")  # not followed
    assert run_folder.journaled_report_files(run_copy) == frozenset()
    config = (run_copy / "config.toml").read_text()
    build_report(run_copy)  # nor appended to: replaced, and the report's record replaces it
    assert (run_copy / "config.toml").read_text() == config and not (run_copy / run_folder.REPORT_JOURNAL).is_symlink()
    assert not (run_copy / run_folder.REPORT_JOURNAL).exists()


def test_a_file_the_user_puts_at_a_new_name_while_a_report_runs_is_not_written_over(capsys, reported_copy, monkeypatch):
    mine = reported_copy / "stats" / "pairs.csv"
    record = run_folder.recorded_report_files(reported_copy)
    run_folder.record_report_files(reported_copy, record._replace(written=record.written - {"stats/pairs.csv"}))
    mine.unlink()  # a table this report writes anew, after its verdicts
    put_while_reporting(monkeypatch, mine, "the user's, put there while the report runs")
    with pytest.raises(UsageError, match=r"pairs\.csv: a report would write over this file"):
        build_report(reported_copy)
    assert mine.read_text() == "the user's, put there while the report runs"


def test_a_file_the_user_puts_at_a_name_while_the_report_writes_that_file_is_not_written_over(tmp_path):
    (tmp_path / "stats").mkdir()
    mine = tmp_path / "stats" / "pairs.csv"
    guard = run_folder._ReportWrites(tmp_path, recorded=frozenset(), written={})

    def write(fh):  # the user's file appears while the report's is being written (a figure takes a while)
        mine.write_text("mine")
        fh.write("the report's")

    with atomic.guarding(guard.check, guard.placing), pytest.raises(UsageError, match=r"no report of .* wrote"):
        atomic.replace(mine, write, text=True)
    assert mine.read_text() == "mine" and sorted(p.name for p in mine.parent.iterdir()) == ["pairs.csv"]
    assert not (tmp_path / run_folder.REPORT_JOURNAL).exists()


def test_a_guard_refuses_a_write_before_any_of_it_is_written(tmp_path):
    def refuse(path):
        if path.name == "b":
            raise UsageError("not b")

    (tmp_path / "b").write_text("kept")
    with atomic.recording() as written, atomic.guarding(refuse):
        atomic.write_text(tmp_path / "a", "1")
        with pytest.raises(UsageError, match="not b"):
            atomic.write_text(tmp_path / "b", "2")
    assert written == {tmp_path / "a"} and (tmp_path / "b").read_text() == "kept" and not atomic._guards
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a", "b"]  # no temporary left
    atomic.write_text(tmp_path / "b", "2")  # the block is over: no guard
    assert (tmp_path / "b").read_text() == "2"


def test_a_guard_reads_each_finished_file_before_it_takes_its_name(tmp_path):
    seen = {}

    def placing(path, temporary):
        assert not path.exists() and temporary.parent == path.parent  # not renamed yet
        seen[path.name] = temporary.read_text()
        if path.name == "b":
            raise OutputError("no b")

    with atomic.guarding(lambda path: None, placing):
        atomic.write_text(tmp_path / "a", "12345")
        with pytest.raises(OutputError, match="no b"):
            atomic.write_text(tmp_path / "b", "2")
    assert seen == {"a": "12345", "b": "2"} and (tmp_path / "a").read_text() == "12345"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a"]  # b refused, and no temporary left


def test_nested_recordings_each_collect_what_is_written_in_them(tmp_path):
    with atomic.recording() as outer:
        with atomic.recording() as inner:  # equal to outer when it ends: the one removed must be inner
            atomic.write_text(tmp_path / "a", "1")
        atomic.write_text(tmp_path / "b", "2")
    assert outer == {tmp_path / "a", tmp_path / "b"} and inner == {tmp_path / "a"} and not atomic._recorders


def write_then_fail(path: Path) -> None:
    atomic.write_text(path, "half a figure")
    raise RuntimeError("the figure failed")


def test_figure_workers_give_what_they_wrote_even_when_the_figure_fails(tmp_path):
    from bench.reporting.report import FigureJobs

    jobs = FigureJobs(2)
    try:
        failed = jobs.draw(write_then_fail, tmp_path / "a.png")
        drawn = jobs.draw(atomic.write_text, tmp_path / "b.png", "a figure")
        with pytest.raises(RuntimeError, match="the figure failed") as raised:
            failed.result()
        assert drawn.result() == tmp_path / "b.png"
    finally:
        jobs.close()
    assert jobs.written == {tmp_path / "a.png", tmp_path / "b.png"}
    assert "write_then_fail" in "".join(raised.value.__notes__)  # the worker's traceback


def test_export_into_a_path_that_cannot_be_a_folder_is_one_line(capsys, run_copy, tmp_path):
    blocker = tmp_path / "a-file"
    blocker.write_text("not a folder")
    code, _, err = cli(capsys, "export", run_copy, "--format", "ioh", blocker / "sub")
    assert_one_line(code, err, "cannot create export folder", str(blocker / "sub"))


# --------------------------------------------------------------------------- bad output paths


@pytest.mark.parametrize("where", ["file", "/dev/null", "long name", "under a file"])
def test_an_output_path_that_cannot_be_a_folder_is_one_line(capsys, tmp_path, where):
    blocker = tmp_path / "a-file"
    blocker.write_text("not a folder")
    out = {"file": blocker, "/dev/null": Path("/dev/null"), "long name": tmp_path / ("x" * 300),
           "under a file": blocker / "run"}[where]  # fmt: skip
    code, _, err = cli(capsys, *RUN, "--out", out)
    assert_one_line(code, err, shown_path(out))  # a path of over 200 characters by its start and its length
    assert blocker.read_text() == "not a folder"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a-file"]


def test_resume_with_another_out_is_refused(capsys, run_copy, tmp_path):
    code, _, err = cli(capsys, "run", "--resume", run_copy, "--out", tmp_path / "elsewhere", "--quiet")
    assert_one_line(code, err, "--resume", "--out")
    assert not (tmp_path / "elsewhere").exists()


@contextlib.contextmanager
def read_only(folder: Path):
    """Make ``folder`` read-only, for root too (immutable attribute), and writable again afterwards."""
    if os.geteuid() == 0:
        if shutil.which("chattr") is None or subprocess.run(["chattr", "+i", str(folder)], capture_output=True).returncode:
            pytest.skip("cannot make a folder read-only for root here")
        undo = ["chattr", "-i", str(folder)]
    else:
        folder.chmod(0o555)
        undo = ["chmod", "755", str(folder)]
    try:
        yield
    finally:
        subprocess.run(undo, check=True)


def test_a_read_only_run_folder_on_resume_and_report_is_one_line(capsys, run_copy):
    (run_copy / "runs.parquet").unlink()  # a resume would have work to do
    before = tree(run_copy)
    with read_only(run_copy):
        for argv in (["run", "--resume", run_copy, "--quiet"], ["report", run_copy]):
            code, _, err = cli(capsys, *argv)
            assert_one_line(code, err, str(run_copy))
    assert tree(run_copy) == before


def test_a_full_disk_is_one_line_and_keeps_the_finished_cases(capsys, tmp_path, monkeypatch, no_report):
    import bench.model.atomic

    real_fsync, calls = os.fsync, []

    def fsync(fd):
        calls.append(fd)
        if len(calls) > 4:  # the marker, the config and two cases fit on the disk (a case flushes its row file)
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        real_fsync(fd)

    assert cli(capsys, *RUN, "--out", tmp_path / "first")[0] == 0  # the references in the user cache: no fsync of theirs
    monkeypatch.setattr(bench.model.atomic.os, "fsync", fsync)
    out = tmp_path / "run"
    code, _, err = cli(capsys, *RUN, "--out", out)
    assert_one_line(code, err, "No space left on device", str(out / "cases"))
    assert len(list((out / "cases").glob("*.json"))) == 2
    assert not [p for p in (out / "cases").iterdir() if p.name.endswith(".tmp")]
    monkeypatch.setattr(bench.model.atomic.os, "fsync", real_fsync)
    code, _, err = cli(capsys, "run", "--resume", out, "--quiet")
    assert code == 0, err


def test_a_full_standard_output_is_one_line():
    with open("/dev/full", "w") as full:
        proc = subprocess.run(
            [sys.executable, "-m", "bench.cli", "list"], stdout=full, stderr=subprocess.PIPE, text=True, timeout=120
        )
    assert proc.returncode == 2, proc.stderr
    assert proc.stderr.count("\n") == 1 and "No space left on device" in proc.stderr, proc.stderr


@pytest.mark.parametrize("edit", [
    {"budget": 5}, {"status": "weird"}, {"cost": -1e308}, {"ITSE": "abc"}, {"stable": "yes"}, {"scenario": "load"},
    {"cost": 1e-30},  # no longer the row's own ITSE
    {"seed": float}, {"budget": float}, {"n_evals": 10**400}, {"n_evals": -1},  # counts: int64
    {"kp": 2**64}, {"ITAE": -(2**63) - 1},  # a number too: a table column holds no wider integer
])  # fmt: skip
def test_a_hand_edited_case_row_is_quarantined_and_run_again_on_resume(capsys, run_copy, finished, no_report, edit):
    path = sorted((run_copy / "cases").glob("*.json"))[0]
    record = json.loads(path.read_text())
    record["row"].update({k: float(record["row"][k]) if v is float else v for k, v in edit.items()})  # 3.0 for 3
    path.write_text(json.dumps(record))
    code, _, err = cli(capsys, "run", "--resume", run_copy, "--quiet")
    assert code == 0 and "quarantine" in err and err.count("\n") == 1, err
    assert (run_copy / "quarantine" / path.name).is_file()
    pd.testing.assert_frame_equal(runs_of(run_copy), runs_of(finished))  # the case ran again, identically


@pytest.mark.parametrize("stop", [KeyboardInterrupt, RunAborted])
def test_a_stop_while_the_tables_are_written_says_how_to_resume(tmp_path, monkeypatch, capsys, stop):
    import bench.experiment.runner

    def stopped(*args):
        raise stop("worker processes keep dying (x); 1 reference(s) not computed")

    monkeypatch.setattr(bench.experiment.runner, "finish_tables", stopped)
    with pytest.raises(stop) as raised:
        run_experiment(small_experiment(seeds=1), tmp_path / "run", quiet=True)
    said = capsys.readouterr().err if stop is KeyboardInterrupt else str(raised.value)
    kept = "interrupted while writing the tables; finished cases are kept" if stop is KeyboardInterrupt else (
        "1 reference(s) not computed; finished cases are kept")  # fmt: skip
    assert kept in said and f"--resume {tmp_path / 'run'}" in said
    assert len(list((tmp_path / "run" / "cases").glob("*.json"))) == 2


def test_a_report_in_a_folder_that_is_not_a_run_folder_removes_only_its_own_temporaries(capsys, tmp_path):
    out = synthetic(tmp_path / "analysis")
    (out / "stats").mkdir(exist_ok=True)
    # the user's files that only look like temporaries, and a report's own left by a killed write
    mine = [out / "stats" / ".my-notes.draft001.tmp", out / ".config.toml.backup01.tmp", out / ".notes.txt.abcd1234.tmp"]
    killed = [out / ".summary.csv.k1ll3d_x.tmp", out / "stats" / ".pairs.csv.k1ll3d_x.tmp"]
    for path in mine + killed:
        path.write_text("precious" if path in mine else "half a table")
    code, _, err = cli(capsys, "report", out)
    assert code == 0, err
    assert all(path.read_text() == "precious" for path in mine) and not any(path.exists() for path in killed)


@pytest.mark.parametrize("name", [run_folder.REPORT_JOURNAL, run_folder.REPORT_FILES])
def test_a_folder_at_the_journals_or_the_records_name_is_one_line_before_the_report(capsys, tmp_path, run_copy, name):
    for out in (run_copy, synthetic(tmp_path / "analysis")):
        (out / name).mkdir()
        code, _, err = cli(capsys, "report", out)
        assert_one_line(code, err, f"{out / name}: not a file", "move it")
        assert (out / name).is_dir() and not (out / "report.md").exists() and not (out / "stats").exists()


@pytest.mark.parametrize("name", [run_folder.REPORT_JOURNAL, run_folder.REPORT_FILES])
@pytest.mark.parametrize("command", ["report", "force"])
def test_a_pipe_at_the_journals_or_the_records_name_does_not_block(run_copy, name, command):
    os.mkfifo(run_copy / name)
    argv = ["report", str(run_copy)] if command == "report" else [*RUN, "--out", str(run_copy), "--force"]
    # in a child: a blocking open would wait there for a writer, and the timeout end the test
    done = subprocess.run([sys.executable, "-m", "bench.cli", *argv], capture_output=True, text=True, timeout=120,
                          env={**os.environ, "PYTHONPATH": os.getcwd()})  # fmt: skip
    assert done.returncode == 2 and done.stderr.count("\n") == 1 and "not a file" in done.stderr, done.stderr
    assert stat.S_ISFIFO(os.lstat(run_copy / name).st_mode)


def test_a_copy_of_a_killed_reports_folder_without_its_marker_keeps_its_outputs_the_reports(capsys, run_copy, tmp_path):
    assert report_then_die(run_copy, "report.md") == 9  # it wrote summary.csv and summary.tex, recorded nothing
    copy = tmp_path / "copy"
    shutil.copytree(run_copy, copy, symlinks=True)
    (copy / run_folder.MARKER).unlink()  # tables copied into a folder of one's own
    assert {"summary.csv", "summary.tex"} <= run_folder.journaled_report_files(copy)
    code, _, err = cli(capsys, "report", copy)
    assert code == 0, err


def test_an_empty_report_files_pending_of_ones_own_is_kept(capsys, tmp_path):
    out = synthetic(tmp_path / "analysis")
    (out / run_folder.REPORT_JOURNAL).write_text("")
    code, _, err = cli(capsys, "report", out)
    assert_one_line(code, err, "is not a tunebench run folder", "report-files.pending is not a journal a report wrote")
    assert (out / run_folder.REPORT_JOURNAL).is_file()


@pytest.mark.parametrize("killed_first", [False, True])
def test_a_top_level_output_the_user_puts_while_a_report_runs_is_not_written_over(capsys, tmp_path, monkeypatch,
                                                                                 killed_first):  # fmt: skip
    out = synthetic(tmp_path / "analysis")
    if killed_first:  # the journal names the report's summary files, not report.md
        assert report_then_die(out, "summary.tex") == 9
    mine = out / "report.md"
    put_while_reporting(monkeypatch, mine, "my notes, put there while the report runs")
    code, _, err = cli(capsys, "report", out)
    assert_one_line(code, err, f"{mine}: a report would write over this file", "move it")
    assert mine.read_text() == "my notes, put there while the report runs"
    assert "report.md" not in run_folder.recorded_report_files(out).written
    monkeypatch.undo()
    code, _, err = cli(capsys, "report", out)  # as before the report: the user's, refused before any write
    assert_one_line(code, err, "is not a tunebench run folder", "'report.md'", "would write over")


def test_a_report_records_its_top_level_outputs_and_then_journals_nothing(capsys, tmp_path, run_copy, monkeypatch):
    journaled = []
    original = run_folder._journal
    monkeypatch.setattr(run_folder, "_journal", lambda path, name, content: journaled.append(name) or
                        original(path, name, content))  # fmt: skip
    for out in (synthetic(tmp_path / "analysis"), run_copy):
        for _ in range(2):
            journaled.clear()
            code, _, err = cli(capsys, "report", out)
            assert code == 0, err
            assert set(run_folder.REPORT_OUTPUTS) <= run_folder.recorded_report_files(out).written
        assert journaled == []  # the second report's names are all in the record


def test_a_record_of_an_earlier_version_leaves_the_top_level_outputs_a_reports(capsys, tmp_path):
    out = synthetic(tmp_path / "analysis")
    code, _, err = cli(capsys, "report", out)
    assert code == 0, err
    record = json.loads((out / run_folder.REPORT_FILES).read_text())
    earlier = {"format": record["format"], "written": [n for n in record["written"] if "/" in n], "earlier": []}
    (out / run_folder.REPORT_FILES).write_text(json.dumps(earlier))  # as the version before listed them: not at all
    assert set(run_folder.REPORT_OUTPUTS) <= run_folder.recorded_report_files(out).earlier
    code, _, err = cli(capsys, "report", out)
    assert code == 0, err
    assert set(run_folder.REPORT_OUTPUTS) <= run_folder.recorded_report_files(out).written


def test_a_damaged_records_hint_quotes_the_folder(capsys, tmp_path):
    out = synthetic(tmp_path / "my analysis")
    (out / run_folder.REPORT_FILES).write_text("{bad")
    with pytest.raises(UsageError) as damaged:
        run_folder.recorded_report_files(out)
    assert f"`tunebench report '{out}'` writes it again" in str(damaged.value)


@pytest.mark.parametrize("replaced", [False, True])
def test_force_says_a_killed_reports_file_was_changed(capsys, run_copy, replaced):
    assert report_then_die(run_copy, "pairs.csv") == 9
    path = run_copy / "stats" / "pairs.csv"
    if replaced:  # by a folder of the user's
        path.unlink()
        path.mkdir()
        (path / "notes.txt").write_text("mine")
    else:
        with path.open("a") as fh:
            fh.write("my note\n")
    code, _, err = cli(capsys, *RUN, "--out", run_copy, "--force")
    shown = "'stats/pairs.csv/'" if replaced else "'stats/pairs.csv'"
    assert_one_line(code, err, f"{shown}, which was changed or replaced after a report", "nothing was deleted")


def test_a_symlink_at_the_records_name_is_not_followed_by_a_report_or_by_force(capsys, reported_copy, tmp_path):
    mine = reported_copy / "stats" / "mine.csv"
    mine.write_text("my data")
    record = json.loads((reported_copy / run_folder.REPORT_FILES).read_text())
    elsewhere = tmp_path / "record.json"  # a record naming the user's file, as the run's
    elsewhere.write_text(json.dumps({**record, "written": [*record["written"], "stats/mine.csv"]}))
    (reported_copy / run_folder.REPORT_FILES).unlink()
    (reported_copy / run_folder.REPORT_FILES).symlink_to(elsewhere)
    assert run_folder.recorded_report_files(reported_copy) is None
    code, _, err = cli(capsys, *RUN, "--out", reported_copy, "--force")  # the user's file is not the run's
    assert_one_line(code, err, "'stats/mine.csv', which a run does not write", "nothing was deleted")
    code, _, err = cli(capsys, "report", reported_copy)
    assert code == 0, err
    assert mine.read_text() == "my data" and not (reported_copy / run_folder.REPORT_FILES).is_symlink()
    assert "stats/mine.csv" in json.loads(elsewhere.read_text())["written"]  # the link's target left alone
