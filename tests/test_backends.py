"""Identical results on every way of running an experiment, and no lost work after a kill."""

import os
import signal
import subprocess
import sys
import time

import pandas as pd
import pytest

from bench.experiment.config import parse_experiment
from bench.experiment.runner import TIMING_COLUMNS, run_experiment
from tests.conftest import run_cli

pytestmark = pytest.mark.slow  # whole experiments, subprocesses and a Dask cluster

EXPERIMENT = {"name": "ways", "tuners": ["hand-pi", "random-search", "pso", "fuzzy-pi"],
              "plants": ["stepper", "ah-fotd:T=1"], "seeds": 2, "budget": 40}  # fmt: skip


def runs_of(folder):
    return pd.read_parquet(folder / "runs.parquet").drop(columns=list(TIMING_COLUMNS))


def test_four_ways_of_running_give_identical_results(tmp_path):
    pytest.importorskip("distributed")
    ways = {
        "n_jobs=1": dict(n_jobs=1, backend="loky"),
        "n_jobs=2": dict(n_jobs=2, backend="loky"),
        "loky, 2 workers, resumed half-way": dict(n_jobs=2, backend="loky", half=True),
        "dask LocalCluster": dict(n_jobs=2, backend="dask"),
    }
    tables = {}
    for label, way in ways.items():
        exp = parse_experiment(EXPERIMENT | {"n_jobs": way["n_jobs"]}).resolved()
        out = tmp_path / label.replace(" ", "_").replace(",", "")
        if way.get("half"):
            run_experiment(exp, out, quiet=True)
            for path in sorted((out / "cases").glob("*.json"))[1::2]:
                path.unlink()
            run_experiment(exp, out, quiet=True, resume=True, backend=way["backend"])
        else:
            run_experiment(exp, out, quiet=True, backend=way["backend"])
        tables[label] = runs_of(out)
    reference = tables.pop("n_jobs=1")
    assert len(reference) == 4 * 2 * 2
    for label, table in tables.items():
        pd.testing.assert_frame_equal(reference, table, check_exact=True, obj=label)


def test_a_killed_run_resumes_to_the_uninterrupted_result(tmp_path):
    # the run computes each seed's reference (seconds on stepper) ahead of its cases, then a case takes a fifth of a second
    argv = ["--tuners", "random-search,pso", "--plants", "stepper", "--seeds", "5", "--budget", "400", "--n-jobs", "1"]
    killed = tmp_path / "killed"
    proc = subprocess.Popen([sys.executable, "-m", "bench.cli", "run", *argv, "--out", str(killed), "--quiet"],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)  # fmt: skip
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline:
        done = len(list((killed / "cases").glob("*.json"))) if (killed / "cases").exists() else 0
        if done >= 3 or proc.poll() is not None:
            break
        time.sleep(0.02)
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    done = len(list((killed / "cases").glob("*.json")))
    assert 3 <= done < 10, f"the kill should land part way ({done} of 10 cases stored)"
    assert not (killed / "runs.parquet").exists()
    # a half-written temporary may remain: --resume removes it and only trusts complete, parsable cases

    resumed = run_cli("run", *argv, "--resume", killed, "--quiet", report=False)
    assert resumed.returncode == 0, resumed.stderr
    from bench.cli import experiment_from_args, build_parser

    exp = experiment_from_args(build_parser().parse_args(["run", *argv]))
    straight = run_experiment(exp, tmp_path / "straight", quiet=True)
    pd.testing.assert_frame_equal(runs_of(straight), runs_of(killed), check_exact=True)


def test_ctrl_c_stops_keeps_the_finished_cases_and_says_how_to_resume(tmp_path):
    out = tmp_path / "run"
    # the interrupt lands after 2 of 6 cases: the other 4 take most of a second
    proc = subprocess.Popen([sys.executable, "-m", "bench.cli", "run", "--tuners", "random-search", "--plants", "stepper",
                             "--seeds", "6", "--budget", "400", "--n-jobs", "1", "--out", str(out), "--quiet"],
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)  # fmt: skip
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and proc.poll() is None:
        if (out / "cases").exists() and len(list((out / "cases").glob("*.json"))) >= 2:
            break
        time.sleep(0.02)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err
    assert f"--resume {out}" in err
    assert len(list((out / "cases").glob("*.json"))) >= 2
