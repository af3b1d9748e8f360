"""Hostile and broken plugins, installed through entry points: the runner survives each and records what it did.

Every hostile tuner gives its own case one ``error`` row (a cheat: an error row
or no effect at all), the innocent tuners next to it give the results they give
alone, and the run finishes: on loky with 1 and 2 jobs, and (crash, hang,
SystemExit) on Dask.
"""

import json
import logging
import math
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pandas as pd
import pytest

from bench.model import registry
from bench.model.errors import PluginWarning
from bench.reporting.summary import ranked_cost
from bench.tuning.problem import Problem
from bench.tuning.run_tuner import run_tuner
from tests.conftest import run_cli as tunebench

HOSTILE = '''
import ctypes, os, signal, sys, time
import numpy as np
from bench.model.contracts import Tuner


class Hostile(Tuner):
    """A tuner that misbehaves (for tests)."""

    stochastic = False

    def __init__(self):
        pass

    def tune(self, problem, rng):
        self.misbehave(problem)
        problem.evaluate([problem.instance.hand_gains])
        return problem.result()


class Segfault(Hostile):
    name = "x-segfault"
    def misbehave(self, problem):
        os.kill(os.getpid(), signal.SIGSEGV)


class Exit(Hostile):
    name = "x-exit"
    def misbehave(self, problem):
        os._exit(3)


class Sleeper(Hostile):
    name = "x-sleep"
    def misbehave(self, problem):
        time.sleep(3600)


class SysExit(Hostile):
    name = "x-sysexit"
    def misbehave(self, problem):
        sys.exit(3)


class Interrupt(Hostile):
    name = "x-interrupt"
    def misbehave(self, problem):
        raise KeyboardInterrupt


class SetErr(Hostile):
    name = "x-seterr"
    def misbehave(self, problem):
        np.seterr(all="raise")


class Chdir(Hostile):
    name = "x-chdir"
    def misbehave(self, problem):
        os.chdir("/")


class FloatCount(Hostile):
    name = "x-float-count"
    def misbehave(self, problem):
        pass
    def tune(self, problem, rng):
        result = super().tune(problem, rng)
        result.n_evals = float(result.n_evals)  # 1.0 == 1: a count the check accepts, stored as an integer
        return result


class LyingCount(Hostile):
    name = "x-lying-count"
    def misbehave(self, problem):
        pass
    def tune(self, problem, rng):
        class Count(int):
            def __int__(self):
                return 0
        result = super().tune(problem, rng)
        result.n_evals = Count(result.n_evals)  # equal to the count, and int() of it says 0
        return result


class Printer(Hostile):
    name = "x-print"
    def misbehave(self, problem):
        print("PLUGIN-SAYS-HELLO")
        os.write(1, b"PLUGIN-WRITES-FD1\\n")


class WidenBox(Hostile):
    name = "x-widen-box"
    def misbehave(self, problem):
        lo, hi = problem.bounds
        try:
            problem.bounds = (lo, hi * 100)
        except AttributeError:
            pass
        try:
            hi[:] = hi * 100
        except ValueError:
            pass
        problem.evaluate([hi * 50])   # inside only if the cheat worked


class WidenBudget(Hostile):
    name = "x-widen-budget"
    def misbehave(self, problem):
        try:
            problem.budget = 10 ** 6
        except AttributeError:
            pass
        lo, hi = problem.bounds
        problem.evaluate(np.tile((lo + hi) / 2, (problem.budget + 5, 1)))


class ResetEvals(Hostile):
    name = "x-reset-evals"
    def misbehave(self, problem):
        lo, hi = problem.bounds
        problem.evaluate(np.tile((lo + hi) / 2, (problem.budget, 1)))
        try:
            problem.n_evals = 0
        except AttributeError:
            problem._n_evals = 0   # past the public interface: the recorded evaluations still count


class PrivateBox(Hostile):
    name = "x-private-box"
    def tune(self, problem, rng):
        lo, hi = problem.bounds
        problem._bounds = (lo, hi * 100)   # past the public interface
        problem.evaluate([hi * 50])
        return problem.result(hi * 50)


class PrivateBudget(Hostile):
    name = "x-private-budget"
    def misbehave(self, problem):
        n = problem.budget + 5
        problem._budget = 10 ** 6   # past the public interface
        lo, hi = problem.bounds
        problem.evaluate(np.tile((lo + hi) / 2, (n, 1)))


class OwnProblem(Hostile):
    name = "x-own-problem"
    def tune(self, problem, rng):
        from bench.tuning.problem import Problem
        lo, hi = problem.bounds
        side = Problem(problem.instance, budget=5, bounds=(lo, hi))   # a search the case's budget never sees
        X = lo + (hi - lo) * rng.uniform(size=(5, problem.dim))
        best = X[int(np.argmin(side.evaluate(X)))]
        problem.evaluate([best])   # one evaluation paid for
        return problem.result()


class PrivateCounters(Hostile):
    name = "x-private-counters"
    def tune(self, problem, rng):
        lo, hi = problem.bounds
        problem.evaluate(np.tile((lo + hi) / 2, (problem.budget, 1)))
        problem._n_evals = 1   # past the public interface: counters and history made to say one evaluation
        problem._history = problem._history[:1]
        problem._history[0] = problem._history[0][:1]
        return problem.result()


class KillWorker(Hostile):
    name = "x-kill-worker"
    def misbehave(self, problem):
        flag = os.environ["HOSTILE_ONCE"]
        if not os.path.exists(flag):   # the first time only
            open(flag, "w").close()
            os.kill(os.getppid(), signal.SIGKILL)   # the worker supervising this case, not the case's own process


class MutatePlant(Hostile):
    name = "x-mutate-plant"
    def misbehave(self, problem):
        inst = problem.instance
        try:
            inst.A[:] = 0.0
        except ValueError:
            pass
        object.__setattr__(inst, "A", -np.eye(len(inst.A)))   # a different plant, if it reached anything

'''

CRASHES = {"x-segfault": "worker died: signal 11", "x-exit": "worker died: exit code 3",
           "x-sleep": "timed out after", "x-sysexit": "SystemExit: 3", "x-interrupt": "KeyboardInterrupt"}  # fmt: skip
CHEATS = {"x-widen-box": "outside the search box", "x-widen-budget": "exceed the budget",
          "x-reset-evals": "evaluations, budget", "x-private-box": "outside the box",
          "x-private-budget": "evaluations, budget", "x-own-problem": "of which its problem recorded 1",
          "x-private-counters": "of which its problem recorded 1"}  # fmt: skip
# no effect on their own row or anyone else's
HARMLESS = ["x-seterr", "x-chdir", "x-print", "x-mutate-plant", "x-float-count", "x-lying-count"]
INNOCENT = ["hand-pi", "random-search"]
TIMEOUT = "8"  # a case's limit: room for an innocent case on a loaded machine, and the time x-sleep costs


@pytest.fixture
def hostile(install_plugin):
    names = [*CRASHES, *CHEATS, *HARMLESS]
    classes = {n: "".join(p.capitalize() for p in n[2:].split("-")) for n in names}
    classes.update({"x-sysexit": "SysExit", "x-seterr": "SetErr", "x-print": "Printer", "x-sleep": "Sleeper"})
    targets = {n: f"hostile_tuners:{c}" for n, c in classes.items()} | {"x-kill-worker": "hostile_tuners:KillWorker"}
    install_plugin("hostile_tuners", HOSTILE, {"tunebench.tuners": targets})
    return names


def run_argv(tuners, out, *extra):
    return ["run", "--tuners", ",".join(tuners), "--plants", "stepper", "--seeds", "1", "--budget", "12",
            "--case-timeout", TIMEOUT, "--out", str(out), "--quiet", *extra]  # fmt: skip


def check_rows(runs, tuners, reference):
    assert sorted(runs["tuner"]) == sorted(tuners) and len(runs) == len(tuners)
    rows = runs.set_index("tuner")
    for name, words in {**CRASHES, **CHEATS}.items():
        if name in rows.index:
            assert rows.loc[name, "status"] == "error" and words in rows.loc[name, "message"], rows.loc[name, "message"]
            row = rows.loc[[name]].reset_index()
            assert ranked_cost(row).tolist() == [math.inf]  # a failure in every statistic, whatever it evaluated
            # nothing comes back from a dead child, nor a candidate outside the box the runner set (x-private-box's)
            if words.startswith(("worker died", "timed out")) or not row["n_evals"][0] or name == "x-private-box":
                assert math.isnan(row["kp"][0]) and row["cost"][0] == math.inf, name
            else:  # the best candidate its problem evaluated before the fault is kept, with its own cost
                assert np.isfinite(row["kp"][0]) and row["cost"][0] == row["ITSE"][0] < math.inf, name
    hand = reference.set_index("tuner").loc["hand-pi"]
    for name in [n for n in HARMLESS if n in rows.index]:  # each proposes the hand gains: the hand-pi result exactly
        assert rows.loc[name, "status"] == "ok", rows.loc[name, "message"]
        assert (rows.loc[name, "kp"], rows.loc[name, "ki"], rows.loc[name, "cost"]) == (hand["kp"], hand["ki"], hand["cost"])
        assert rows.loc[name, "n_evals"] == 1  # the one evaluation it made, whatever its result says
    for name in INNOCENT:
        assert rows.loc[name, "status"] == "ok"
        assert rows.loc[name, "cost"] == reference.set_index("tuner").loc[name, "cost"]


@pytest.fixture(scope="module")
def reference():
    """The innocent tuners' rows, computed here without any isolation."""
    from bench.cli import build_parser, experiment_from_args
    from bench.experiment.runner import cases, run_case

    exp = experiment_from_args(build_parser().parse_args(run_argv(INNOCENT, "unused")))
    return pd.DataFrame([run_case(case, exp)[0] for case in cases(exp)])


@pytest.mark.parametrize("n_jobs", ["1", "2"])
def test_every_hostile_tuner_costs_only_its_own_case_on_loky(hostile, reference, tmp_path, n_jobs):
    # x-seterr runs before the innocent tuners of its worker; x-chdir must not move the relative --out
    tuners = ["x-seterr", "x-chdir", *INNOCENT, *[n for n in hostile if n not in ("x-seterr", "x-chdir")]]
    done = tunebench(*run_argv(tuners, "run", "--n-jobs", n_jobs), cwd=tmp_path, report=False)
    assert done.returncode == 0, done.stderr
    check_rows(pd.read_parquet(tmp_path / "run" / "runs.parquet"), tuners, reference)
    assert "PLUGIN-SAYS-HELLO" not in done.stdout and "PLUGIN-WRITES-FD1" not in done.stdout
    assert "PLUGIN-SAYS-HELLO" in done.stderr and "PLUGIN-WRITES-FD1" in done.stderr
    assert "Traceback" not in done.stderr


def test_a_worker_process_that_dies_restarts_the_pool_and_its_cases_run_again(hostile, reference, tmp_path):
    tuners = ["x-kill-worker", *INNOCENT]
    done = tunebench(*run_argv(tuners, tmp_path / "run", "--n-jobs", "2"), report=False,
                     env={"HOSTILE_ONCE": str(tmp_path / "once")})  # fmt: skip
    assert done.returncode == 0, done.stderr
    assert "a worker process died" in done.stderr and "restarting the pool" in done.stderr
    runs = pd.read_parquet(tmp_path / "run" / "runs.parquet").set_index("tuner")
    assert runs.loc["x-kill-worker", "status"] == "ok"  # its second try, in the new pool
    check_rows(runs.reset_index(), tuners, reference)


def freeze_once_then_store(case, exp, cases_dir):
    """``store_case`` on a pool worker, except that the first call freezes its worker (SIGSTOP): alive, never done.

    It never freezes the test's own process (``supervisor.pid`` beside the run folder), and writes the frozen pid
    to ``frozen-once`` there.
    """
    from bench.experiment import execution

    beside = cases_dir.parent.parent
    flag = beside / "frozen-once"
    if not flag.exists() and os.getpid() != int((beside / "supervisor.pid").read_text()):
        flag.write_text(str(os.getpid()))
        os.kill(os.getpid(), signal.SIGSTOP)
    return execution.store_case(case, exp, cases_dir)


def test_a_worker_that_stops_answering_restarts_the_pool_and_its_case_runs_again(reference, tmp_path, monkeypatch, capsys):
    import threading

    from joblib import cpu_count

    from bench.cli import build_parser, experiment_from_args
    from bench.experiment import execution
    from bench.experiment.runner import run_experiment

    if cpu_count() < 2:
        pytest.skip("needs a pool of two workers")
    (tmp_path / "supervisor.pid").write_text(str(os.getpid()))
    # a live worker that never finishes: the loky pool sees no death, only the stall limit ends the wait
    monkeypatch.setattr(execution, "store_case", freeze_once_then_store)
    monkeypatch.setattr(execution, "pool_stall_timeout", lambda exp, references: 15.0)
    # should the limit not work, kill the frozen worker after 3 minutes: the test then fails instead of hanging
    rescue = threading.Timer(180.0, lambda: os.kill(int((tmp_path / "frozen-once").read_text()), signal.SIGKILL))
    rescue.start()
    try:
        exp = experiment_from_args(build_parser().parse_args(run_argv(INNOCENT, tmp_path / "run", "--n-jobs", "2")))
        out = run_experiment(exp, tmp_path / "run", quiet=True)
    finally:
        rescue.cancel()
    assert (tmp_path / "frozen-once").exists()
    assert "the worker pool finished no task in 15 s; restarting the pool" in capsys.readouterr().err
    check_rows(pd.read_parquet(out / "runs.parquet"), INNOCENT, reference)  # the frozen case ran again, in the new pool


def test_the_pool_stall_limit_outlasts_the_limit_each_task_is_supervised_with(monkeypatch):
    # the limits a case and a reference are actually called with, read from the case server's calls
    from bench.experiment import execution, runner
    from bench.experiment.config import parse_experiment
    from bench.experiment.isolation import ChildFailure

    given = []

    class Server:
        def call(self, fn, *args, timeout):
            given.append(timeout)
            return ChildFailure("not run")

    monkeypatch.setattr(execution, "case_server", Server)
    exp = parse_experiment({"name": "s", "tuners": INNOCENT, "plants": ["stepper"], "case_timeout": 8}).resolved()
    execution.supervised_case(runner.cases(exp)[0], exp)
    execution.reference_task("slot", None, exp)
    case_limit, reference_limit = given
    assert case_limit == 8 and reference_limit > case_limit
    assert execution.pool_stall_timeout(exp, references=False) > case_limit
    assert execution.pool_stall_timeout(exp, references=True) > reference_limit
    assert execution.pool_stall_timeout(exp.model_copy(update={"case_timeout": None}), references=True) is None


@pytest.mark.dask
def test_a_crash_a_hang_and_an_exit_are_error_rows_on_dask(hostile, reference, tmp_path):
    pytest.importorskip("distributed")
    tuners = ["x-segfault", "x-sleep", "x-sysexit", *INNOCENT]
    done = tunebench(*run_argv(tuners, tmp_path / "run", "--n-jobs", "2", "--backend", "dask"), report=False)
    assert done.returncode == 0, done.stderr
    check_rows(pd.read_parquet(tmp_path / "run" / "runs.parquet"), tuners, reference)


def test_tune_json_stays_json_when_the_tuner_prints(hostile):
    done = tunebench("tune", "--tuner", "x-print", "--plant", "stepper", "--budget", "5", "--json")
    assert done.returncode == 0, done.stderr
    record = json.loads(done.stdout)
    assert record["status"] == "ok" and (record["kp"], record["ki"]) == (20.0, 40.0)
    assert "PLUGIN-SAYS-HELLO" in done.stderr


def test_tune_reports_a_segfaulting_tuner_as_an_error(hostile):
    done = tunebench("tune", "--tuner", "x-segfault", "--plant", "stepper", "--budget", "5", "--json")
    assert done.returncode == 1, done.stderr
    record = json.loads(done.stdout)
    assert record["status"] == "error" and "worker died: signal 11" in record["message"]


# --------------------------------------------------------------------------- in this process


@pytest.fixture
def tuner_of(hostile):
    return lambda name: registry.lookup("tuner", name)()


def stepper_problem(budget=10):
    return Problem(registry.make_plant("stepper").instance(), budget=budget)


@pytest.mark.parametrize("name, words", [("x-sysexit", "SystemExit: 3"), ("x-interrupt", "KeyboardInterrupt")])
def test_an_exit_or_interrupt_raised_in_a_tuner_is_its_error(tuner_of, name, words):
    result = run_tuner(tuner_of(name), stepper_problem(), np.random.default_rng(0))
    assert result.status == "error" and words in result.message


@pytest.mark.parametrize("name", ["x-seterr", "x-chdir"])
def test_global_state_is_restored_after_a_tuner(tuner_of, name):
    errors, cwd = np.geterr(), os.getcwd()
    result = run_tuner(tuner_of(name), stepper_problem(), np.random.default_rng(0))
    assert result.status == "ok"
    assert np.geterr() == errors and os.getcwd() == cwd


@pytest.mark.parametrize("name, words", list(CHEATS.items()))
def test_a_cheat_is_an_error(tuner_of, name, words):
    result = run_tuner(tuner_of(name), stepper_problem(), np.random.default_rng(0))
    assert result.status == "error" and words in result.message


def test_a_mutated_plant_view_changes_nothing_the_problem_computes(tuner_of):
    honest, cheat = stepper_problem(), stepper_problem()
    run_tuner(tuner_of("hand-pi"), honest, np.random.default_rng(0))
    result = run_tuner(tuner_of("x-mutate-plant"), cheat, np.random.default_rng(0))
    assert result.status == "ok" and np.array_equal(cheat.history, honest.history)
    assert not np.array_equal(cheat.instance.A, honest.instance.A)  # the cheat reached only its own copy


def test_the_problem_state_is_read_only():
    problem = stepper_problem()
    for name in ("bounds", "budget", "n_evals", "instance", "objective", "controller", "best_x", "best_cost"):
        with pytest.raises(AttributeError):
            setattr(problem, name, None)
    lo, _ = problem.bounds
    for array in (lo, problem.instance.A, problem.instance.bounds[1]):
        with pytest.raises(ValueError):
            array[...] = 0
        with pytest.raises(ValueError):
            array.setflags(write=True)
    problem.evaluate([[20.0, 40.0]])
    problem.best_x[:] = 0  # a copy
    assert problem.best_x.tolist() == [20.0, 40.0]


def test_the_result_is_checked_against_the_box_and_budget_the_runner_set():
    from bench.tuning.run_tuner import check_result

    problem = stepper_problem()
    problem.evaluate([[20.0, 40.0]])
    result = problem.result()
    lo, hi = problem.bounds
    assert check_result(result, problem, bounds=(lo, hi), budget=10) is result
    assert "outside the box" in check_result(result, problem, bounds=(lo, np.array([10.0, 10.0])), budget=10).message
    assert "evaluations, budget 0" in check_result(result, problem, bounds=(lo, hi), budget=0).message


# --------------------------------------------------------------------------- the registry


def test_a_plugin_named_like_a_built_in_is_a_warning_and_the_built_in_wins(install_plugin):
    install_plugin("clash_tuners", "from tuners.hand_pi import HandPI as Clash\n",
                   {"tunebench.tuners": {"pso": "clash_tuners:Clash"}})  # fmt: skip
    with pytest.warns(PluginWarning, match=r"two tuners are named 'pso': tuners\.pso:PSOTuner .*clash_tuners:Clash.*built-in"):
        cls = registry.lookup("tuner", "pso")
    assert cls.__module__ == "tuners.pso"
    done = tunebench("list", timeout=60)  # the command line shows it as one line, without the framework's source line
    assert done.returncode == 0 and done.stderr.splitlines() == [
        "tunebench: warning: two tuners are named 'pso': tuners.pso:PSOTuner (tunebench) and clash_tuners:Clash (clash_tuners); "
        "using the built-in, tuners.pso:PSOTuner"
    ], done.stderr


def test_a_registered_non_plugin_is_skipped_with_a_warning(install_plugin, capsys):
    from bench.cli import main

    install_plugin("not_plugins", "class NotATuner:\n    name = 'x-not-a-tuner'\n\nclass NotAPlant:\n    pass\n",
                   {"tunebench.tuners": {"x-not-a-tuner": "not_plugins:NotATuner"},
                    "tunebench.plants": {"x-not-a-plant": "not_plugins:NotAPlant"}})  # fmt: skip
    with pytest.warns(PluginWarning) as caught:
        assert main(["list", "--verbose"]) == 0  # the listing that imports each plugin
    messages = sorted(str(w.message) for w in caught)
    assert len(messages) == 2
    assert "plant plugin 'x-not-a-plant' (not_plugins:NotAPlant) is not a Plant subclass" in messages[0]
    assert "tuner plugin 'x-not-a-tuner' (not_plugins:NotATuner) is not a Tuner subclass" in messages[1]
    out = capsys.readouterr().out
    assert "x-not-a" not in out and "hand-pi" in out
    with pytest.raises(registry.RegistryError, match="not a Tuner subclass"):  # asked for by name: a usage error
        registry.make_tuner("x-not-a-tuner")


UNUSABLE = """
from dataclasses import dataclass

from bench.model.contracts import Plant, Range, Tuner


@dataclass(frozen=True)
class NoInstance(Plant):
    \"\"\"A plant without instance() (for tests).\"\"\"

    name = "x-no-instance"


class OutOfRange(Tuner):
    \"\"\"A tuner whose default lies outside its own range (for tests).\"\"\"

    name = "x-out-of-range"
    ranges = {"n": Range(int, 1, 10)}

    def __init__(self, *, n: int = 50):
        self.n = n

    def tune(self, problem, rng):
        raise AssertionError("never built")
"""


def test_an_abstract_plant_or_a_tuner_default_outside_its_range_is_unusable(install_plugin, capsys):
    from bench.cli import main

    install_plugin("unusable_plugins", UNUSABLE, {"tunebench.plants": {"x-no-instance": "unusable_plugins:NoInstance"},
                                                  "tunebench.tuners": {"x-out-of-range": "unusable_plugins:OutOfRange"}})  # fmt: skip
    with pytest.warns(PluginWarning) as caught:
        assert main(["list", "--verbose"]) == 0
    messages = sorted(str(w.message) for w in caught)
    assert messages == ["plant plugin 'x-no-instance' (unusable_plugins:NoInstance) does not define instance",
                        "tuner plugin 'x-out-of-range' (unusable_plugins:OutOfRange): the default of parameter n must be "
                        "in [1, 10], got 50"]  # fmt: skip
    for argv in (["evaluate", "--plant", "x-no-instance", "--kp", "1", "--ki", "1"],
                 ["tune", "--tuner", "x-out-of-range", "--plant", "stepper"]):  # fmt: skip
        capsys.readouterr()
        assert main(argv) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and err[0].startswith("tunebench: error: ")


def test_a_plugin_that_blocks_at_import_hangs_nothing(install_plugin, monkeypatch):
    install_plugin("blocking_tuners", "import time\ntime.sleep(3600)\n",
                   {"tunebench.tuners": {"x-block": "blocking_tuners:Blocked"}})  # fmt: skip
    assert "x-block" in registry.names("tuner")
    start = time.monotonic()
    for argv in (["list", "--json"], ["tune", "--tuner", "hand-pi", "--plant", "stepper", "--budget", "3", "--json"],
                 ["evaluate", "--plant", "stepper", "--kp", "20", "--ki", "40", "--json"]):  # fmt: skip
        done = tunebench(*argv, timeout=60)
        assert done.returncode == 0, done.stderr
    assert "x-block" in json.loads(tunebench("list", "--json").stdout)["tuners"]
    monkeypatch.setattr(registry, "IMPORT_TIMEOUT_S", 0.5)
    with pytest.warns(PluginWarning, match=r"'x-block' .*did not finish importing within 0.5 s"):
        table = registry.tuners()
    assert "x-block" not in table and "pso" in table
    assert time.monotonic() - start < 60


# --------------------------------------------------------------------------- the run around the plugins


def test_n_jobs_beyond_the_cores_is_capped_on_loky_with_a_note_but_for_quiet(capsys):
    from joblib import cpu_count

    from bench.experiment.execution import local_jobs

    assert local_jobs(1000) == cpu_count()
    assert "n_jobs 1000 capped at" in capsys.readouterr().err
    assert local_jobs(10**400) == cpu_count() and "n_jobs of 401 digits capped at" in capsys.readouterr().err
    assert local_jobs(10**5000) == cpu_count() and "n_jobs of more than 4300 digits" in capsys.readouterr().err
    assert local_jobs(1) == 1 and capsys.readouterr().err == ""
    assert local_jobs(1000, quiet=True) == cpu_count() and capsys.readouterr().err == ""  # --quiet: no note


@pytest.mark.parametrize("scheduler, workers", [(None, "cores"), ("tcp://127.0.0.1:8786", 10**8)])
def test_a_dask_local_cluster_gets_at_most_the_cores_and_a_scheduler_the_n_jobs_asked(monkeypatch, tmp_path, scheduler, workers):
    import contextlib

    from joblib import cpu_count

    from bench.experiment import execution, runner
    from bench.experiment.config import parse_experiment

    asked = []

    class Stop(Exception):
        pass

    @contextlib.contextmanager
    def no_cluster(n_jobs, address):
        asked.append(n_jobs)
        raise Stop  # before any folder is touched
        yield

    monkeypatch.setattr(execution, "dask_client", no_cluster)
    exp = parse_experiment({"tuners": ["hand-pi"], "plants": ["stepper"], "seeds": 1, "n_jobs": 10**8}).resolved()
    with pytest.raises(Stop):
        runner.run_experiment(exp, tmp_path / "r", quiet=True, backend="dask", scheduler=scheduler)
    assert asked == [cpu_count() if workers == "cores" else workers] and not (tmp_path / "r").exists()


@pytest.mark.parametrize("address", ["garbage", "http://127.0.0.1:8786", "tcp://127.0.0.1:port"])
def test_a_bad_scheduler_address_is_one_line_before_anything_is_written(address, tmp_path, capsys):
    pytest.importorskip("distributed")
    from bench.cli import main

    code = main(["run", "--tuners", "hand-pi", "--plants", "stepper", "--seeds", "1", "--backend", "dask",
                 "--scheduler", address, "--out", str(tmp_path / "run")])  # fmt: skip
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1 and "expected tcp://HOST:PORT" in err, err
    assert not (tmp_path / "run").exists()


def stored_cases(out):
    folder = out / "cases"
    return [p for p in folder.glob("*.json") if ".tmp" not in p.name] if folder.exists() else []


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGKILL], ids=["SIGINT", "SIGKILL"])
def test_a_stopped_run_keeps_its_finished_cases_and_leaves_no_process_behind(hostile, tmp_path, sig):
    psutil = pytest.importorskip("psutil")
    out = tmp_path / "run"
    argv = run_argv(["x-sleep", "hand-pi", "random-search"], out, "--n-jobs", "2")
    argv[argv.index("--case-timeout") + 1] = "300"
    proc = subprocess.Popen([sys.executable, "-m", "bench.cli", *argv], stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE, text=True)  # fmt: skip
    deadline = time.monotonic() + 180
    while len(stored_cases(out)) < 2 and time.monotonic() < deadline and proc.poll() is None:
        time.sleep(0.05)
    family = psutil.Process(proc.pid).children(recursive=True)
    assert len(stored_cases(out)) == 2 and len(family) >= 3  # two workers and the sleeping case's process
    proc.send_signal(sig)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == (130 if sig == signal.SIGINT else -signal.SIGKILL), err
    if sig == signal.SIGINT:
        assert "finished cases are kept" in err and "Traceback" not in err
    _, alive = psutil.wait_procs(family, timeout=20)
    assert not alive, [p.cmdline() for p in alive]
    assert len(stored_cases(out)) == 2 and not (out / "runs.parquet").exists()


@pytest.mark.parametrize("backend", ["loky", pytest.param("dask", marks=pytest.mark.dask)])
def test_ctrl_c_at_a_terminal_stops_the_run_in_its_own_words_on_either_backend(hostile, tmp_path, backend):
    if backend == "dask":
        pytest.importorskip("distributed")
    out = tmp_path / "run"
    # a worker dies first (and is replaced), so the interrupt reaches a worker started after the run's set-up
    argv = run_argv(["x-kill-worker", "x-sleep", "hand-pi", "random-search"], out, "--n-jobs", "2", "--backend", backend)
    argv[argv.index("--case-timeout") + 1] = "300"
    proc = subprocess.Popen([sys.executable, "-m", "bench.cli", *argv], stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE, text=True, start_new_session=True,
                            env=os.environ | {"HOSTILE_ONCE": str(tmp_path / "once")})  # fmt: skip
    deadline = time.monotonic() + 180
    while len(stored_cases(out)) < 3 and time.monotonic() < deadline and proc.poll() is None:
        time.sleep(0.05)
    assert len(stored_cases(out)) == 3 and (tmp_path / "once").exists()
    os.killpg(proc.pid, signal.SIGINT)  # as a terminal sends it: to every process of the group, the workers too
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130 and "finished cases are kept" in err, err
    lines = err.splitlines()  # the run's own lines only (loky's says the pool restarted), its interrupt's last
    assert all(line.startswith("tunebench: ") for line in lines) and lines[-1].startswith("tunebench: interrupted; "), err
    assert err.count("interrupted") == 1 and "finished cases are kept" in lines[-1], err


@pytest.mark.dask
def test_a_dask_run_whose_workers_all_die_stops_with_one_line_and_keeps_its_cases(hostile, tmp_path, monkeypatch):
    distributed = pytest.importorskip("distributed")
    import threading

    from bench.experiment import execution
    from bench.cli import build_parser, experiment_from_args
    from bench.model.errors import RunAborted
    from bench.experiment.runner import run_experiment

    monkeypatch.setattr(execution, "NO_WORKERS_TIMEOUT_S", 2.0)
    monkeypatch.setattr(execution, "DASK_POLL_S", 0.5)
    out = tmp_path / "run"
    argv = run_argv(["x-sleep", "hand-pi"], out)
    argv[argv.index("--case-timeout") + 1] = "300"
    exp = experiment_from_args(build_parser().parse_args(argv))
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1",
                                  dashboard_address=None, scheduler_kwargs={"dashboard_address": "127.0.0.1:0"},
                                  silence_logs=logging.ERROR) as cluster:  # fmt: skip

        def kill_all_workers():
            while not stored_cases(out):
                time.sleep(0.05)
            cluster.scale(0)

        killer = threading.Thread(target=kill_all_workers, daemon=True)
        killer.start()
        start = time.monotonic()
        with pytest.raises(RunAborted, match=r"no Dask worker for 2 s; 1 case\(s\) not run; finished cases are kept"):
            run_experiment(exp, out, quiet=True, backend="dask", scheduler=cluster.scheduler_address)
        assert time.monotonic() - start < 120
        killer.join(timeout=10)
    assert len(stored_cases(out)) == 1


@pytest.mark.dask
def test_a_lost_dask_scheduler_is_one_line_and_the_finished_cases_are_kept(hostile, tmp_path):
    pytest.importorskip("distributed")
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    address = f"tcp://127.0.0.1:{port}"
    dask = [sys.executable, "-m", "distributed.cli"]
    scheduler = subprocess.Popen([*dask[:2], "distributed.cli.dask_scheduler", "--host", "127.0.0.1", "--port", str(port),
                                  "--no-dashboard"], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)  # fmt: skip
    worker = subprocess.Popen([*dask[:2], "distributed.cli.dask_worker", address, "--nthreads", "1", "--nworkers", "2",
                               "--no-dashboard"], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)  # fmt: skip
    out = tmp_path / "run"
    argv = run_argv(["x-sleep", "hand-pi"], out, "--backend", "dask", "--scheduler", address)
    argv[argv.index("--case-timeout") + 1] = "300"
    try:
        run = subprocess.Popen([sys.executable, "-m", "bench.cli", *argv], stdout=subprocess.DEVNULL,
                               stderr=subprocess.PIPE, text=True)  # fmt: skip
        deadline = time.monotonic() + 180
        while not stored_cases(out) and time.monotonic() < deadline and run.poll() is None:
            time.sleep(0.05)
        scheduler.kill()
        _, err = run.communicate(timeout=150)
    finally:
        for proc in (scheduler, worker):
            proc.kill()
            proc.wait()
    assert run.returncode == 1, err
    assert err.count("\n") == 1 and "Dask scheduler" in err and "finished cases are kept" in err, err
    assert len(stored_cases(out)) == 1
