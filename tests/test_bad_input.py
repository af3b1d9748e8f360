"""The catalogue of bad input: one line on stderr naming the problem, exit 2, nothing damaged."""

import json
import math
import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from bench.cli import main
from bench.model.contracts import Controller, Tuner
from bench.tuning.problem import Problem
from bench.model.errors import NotApplicable
from bench.model.registry import make_plant, make_tuner
from bench.tuning.run_tuner import run_tuner


def run(capsys, *argv):
    code = main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


def assert_one_line(code, err, *words):
    assert code == 2, err
    assert err.count("\n") == 1 and "Traceback" not in err, err
    for word in words:
        assert word in err, err


@pytest.mark.parametrize("argv, words", [
    (["run", "--tuners", "psoo", "--plants", "stepper"], ["unknown tuner 'psoo'", "did you mean 'pso'"]),
    (["run", "--plants", "steper", "--tuners", "pso"], ["unknown plant 'steper'", "did you mean 'stepper'"]),
    (["run", "--plants", "stepper:Rr=1"], ["unknown parameter 'Rr'", "valid:"]),
    (["run", "--plants", "ah-fotd:T"], ["malformed"]),
    (["run", "--budget", "0"], ["budget", "greater than 0"]),
    (["run", "--budget", "-5"], ["budget"]),
    (["run", "--seeds", "0"], ["seeds", "greater than 0"]),
    (["run", "--n-jobs", "0"], ["n_jobs", "greater than 0"]),
    (["run", "--n-jobs", "-1"], ["n_jobs"]),
    (["run", "--n-jobs", "9" * 5000], ["--n-jobs", "an integer of 5000 digits, beyond the 4300"]),
    (["run", "--objective", "mse"], ["objectives.0", "unknown objective 'mse'; valid: ise, iae, itae, itse, or a list of criteria"]),
    (["run", "--seeds", "many"], ["--seeds", "not an integer: 'many'"]),
    (["run", "--backend", "spark"], ["--backend", "invalid choice"]),
    (["run", "--scheduler", "tcp://127.0.0.1:1"], ["--scheduler goes with --backend dask"]),
    (["tune", "--tuner", "psoo", "--plant", "stepper"], ["unknown tuner 'psoo'"]),
    (["tune", "--tuner", "pso", "--plant", "stepper", "--box", "1,1,1,2"], ["--box", "lo < hi"]),
    (["tune", "--tuner", "pso", "--plant", "stepper", "--box", "0,0,nan,2"], ["--box", "finite"]),
    (["tune", "--tuner", "pso", "--plant", "stepper", "--budget", "0"], ["budget"]),
    (["tune", "--tuner", "pso", "--plant", "stepper", "--box=-2,-2,-1,-1"], ["--box", "must be >= 0"]),  # as evaluate's gains
    (["tune", "--tuner", "pso", "--plant", "stepper", "--box", "-2,-2,-1,-1"], ["expected one argument", "written --box=VALUE"]),
    (["tune", "--tuner", "pso", "--plant", "stepper", "--controller", "pi,pidf"], ["--controller", "one family"]),
    (["tune", "--tuner", "pso", "--plant", "stepper", "--param", "n_particle=20"], ["no parameter 'n_particle'", "n_particles"]),
    (["tune", "--tuner", "pso", "--plant", "stepper", "--param", "w=9"], ["parameter w must be in [0, 2], got 9"]),
    (["tune", "--tuner", "pso", "--plant", "stepper", "--param", f"n_particles={10**400}"], ["n_particles", "finite (as a double)"]),
    (["tune", "--tuner", "pso", "--plant", "stepper", "--param", "n_particles=" + "1" * 5000], ["n_particles", "5000 digits", "4300"]),
    (["tune", "--tuner", "pso", "--plant", "stepper", "--param", "w=-" + "1" * 5000], ["w", "5000 digits", "4300"]),
    (["tune", "--tuner", "pso", "--plant", "stepper", "--param", "w"], ["--param", "expected NAME=VALUE"]),
    (["run", "--controller", "pi,pidf", "--controller", "pidf"], ["--controller: pidf is given twice"]),
    (["tune", "--tuner", "pso", "--plant", "stepper", "--param", "w=none"], ["parameter w must be float, got None"]),
    (["tune", "--tuner", "pso", "--plant", "stepper", "--param", "w=0.3", "--param", "w=0.4"], ["--param: w is given twice"]),
    (["tune", "--tuner", "pso", "--plant", "stepper", "--objectives", "itse,iae", "--objective", "mse"], ["unknown objective 'mse'"]),
    (["tune", "--tuner", "pso", "--plant", "stepper", "--objectives", "itse,iae", "--objective", "iae"], ["--objective and --objectives: give one"]),
    (["tune", "--tuner", "pso", "--plant", "stepper", "--objectives="], ["--objectives", "must not be empty"]),
    (["run", "--objectives", "itse,iae", "--objectives", "iae,itse"], ["study 'iae,itse' is listed twice (as 'itse,iae')"]),
    (["export", "", "--format", "ioh", "out"], ["DIR", "must not be empty"]),
    (["evaluate", "--plant", "stepper", "--kp", "-1", "--ki", "1"], ["--kp", ">= 0"]),
    (["evaluate", "--plant", "stepper", "--kp", "inf", "--ki", "1"], ["--kp", "finite"]),
    (["evaluate", "--plant", "stepper", "--kp", "1", "--ki", "1", "--seed", "3"], ["--seed picks a block of an experiment", "--experiment CONFIG|NAME|DIR"]),
    (["evaluate", "--plant", "stepper", "--kp", "1", "--ki", "1", "--instance", "0"], ["--instance picks a block of an experiment"]),
    (["evaluate", "--plant", "stepper", "--kp", "1", "--ki", "1", "--experiment", "default"], ["--experiment", "give the block's --seed N"]),
    (["evaluate", "--plant", "stepper", "--kp", "1", "--ki", "1", "--experiment", "default", "--seed", "0", "--constraint", "Ms<=1.4"], ["as its runs do", "leave out --constraint"]),
    (["evaluate", "--plant", "stepper", "--kp", "1", "--ki", "1", "--experiment", "default", "--seed", "0", "--scenario", "load"], ["leave out --scenario"]),
    (["evaluate", "--plant", "stepper", "--kp", "1", "--ki", "1", "--experiment", "default", "--seed", "0", "--horizon", "9"], ["leave out --horizon"]),
    (["evaluate", "--plant", "stepper", "--kp", "1", "--ki", "1", "--experiment", "default", "--seed", "20"], ["--seed 20 is not among the seeds of experiment 'default': 0-19"]),
    (["evaluate", "--plant", "stepper", "--kp", "1", "--ki", "1", "--experiment", "default", "--seed", "0", "--instance", "0"], ["experiment 'default' has no robust cost"]),
    (["evaluate", "--plant", "stepper", "--kp", "1", "--ki", "1", "--experiment", "nope.toml", "--seed", "0"], ["config file not found: nope.toml"]),
    (["evaluate", "--plant", "ah-lag:n=3", "--kp", "1", "--ki", "1", "--experiment", "default", "--seed", "0"],
     ["--plant ah-lag:n=3 is not among the plants of experiment 'default'"]),
    (["evaluate", "--plant", "stepper", "--kp", "1", "--ki", "1", "--experiment", "/", "--seed", "0"], ["--experiment /", "is not a tunebench run folder"]),
    (["report", "/nonexistent/folder"], ["no runs.parquet"]),
    (["case", "default", "--tuner", "psoo", "--plant", "stepper", "--seed", "0"], ["--tuner psoo is not among the tuners of experiment 'default'"]),
    (["case", "default", "--tuner", "pso", "--plant", "ah-lag:n=3", "--seed", "0"], ["--plant ah-lag:n=3 is not among the plants"]),
    (["case", "default", "--tuner", "pso", "--plant", "stepper", "--seed", "20"], ["--seed 20 is not among the seeds", "0-19"]),
    (["case", "default", "--tuner", "pso", "--plant", "stepper", "--seed", "0", "--objective", "iae"], ["objectives", "itse"]),
    (["case", "default", "--tuner", "pso", "--plant", "stepper", "--seed", "0", "--controller", "pidf"], ["controller families"]),
    (["case", "pid", "--tuner", "pso", "--plant", "stepper", "--seed", "0"], ["3 such cases", "give --controller (pi, pid2, pidf)"]),
    (["case", "nope.toml", "--tuner", "pso", "--plant", "stepper", "--seed", "0"], ["config file not found"]),
    (["case", "/", "--tuner", "pso", "--plant", "stepper", "--seed", "0"], ["case /", "is not a tunebench run folder"]),
    (["case", "", "--tuner", "pso", "--plant", "stepper", "--seed", "0"], ["case: an empty name", "a run folder, a config file"]),
    (["evaluate", "--plant", "stepper", "--kp", "1", "--ki", "1", "--experiment", " ", "--seed", "0"], ["--experiment: an empty name"]),
])  # fmt: skip
def test_bad_flags(capsys, argv, words, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # a check that came too late would write its results/ here, not into the tree
    assert_one_line(*run(capsys, *argv)[::2], *words)
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("argv, words", [
    (["run", "--seeds", "9" * 4000], ["config field 'seeds'", "(got an integer of 4000 digits)"]),
    (["run", "--first-seed", "-" + "9" * 4000], ["config field 'first_seed'", "(got an integer of 4000 digits)"]),
    (["tune", "--tuner", "pso", "--plant", "stepper", "--budget", "9" * 4000], ["--budget", "got an integer of 4000 digits"]),
    (["run", "--plants", "ah-fotd:T=" + "1" * 4000], ["parameter T of plant 'ah-fotd'", "(4002 characters)"]),
    (["run", "--plants", "x" * 4000], ["unknown plant 'xxx", "(4002 characters)"]),
    (["run", "--tuners", "x" * 4000], ["unknown tuner 'xxx", "(4002 characters)"]),
    (["run", "--plants", "ah-fotd:" + "T" * 4000], ["malformed item 'TTT", "(4002 characters)"]),
    (["run", "--plants", "ah-fotd:" + "T" * 4000 + "=1"], ["unknown parameter 'TTT", "(4002 characters)"]),
    (["run", "--seeds", "9" * 4000 + "x"], ["--seeds", "not an integer: '999", "(4003 characters)"]),
    (["evaluate", "--plant", "stepper", "--kp", "1" * 4000 + "x", "--ki", "1"], ["--kp", "not a number: '111"]),
    (["evaluate", "--plant", "stepper", "--gains", "kp=1,ki=1," + "k" * 4000], ["malformed item 'kkk", "(4002 characters)"]),
    (["evaluate", "--plant", "stepper", "--gains", "kp=1,ki=1," + "k" * 4000 + "=1"], ["unknown gain 'kkk"]),
    (["tune", "--tuner", "pso", "--plant", "stepper", "--constraint", "M" * 4000], ["malformed constraint 'MMM"]),
    (["tune", "--tuner", "pso", "--plant", "stepper", "--constraint", "Ms<=" + "1" * 4000 + "x"], ["the bound '111"]),
    (["tune", "--tuner", "pso", "--plant", "stepper", "--objectives", "itse," + "q" * 4000], ["unknown criterion metric 'qqq"]),
    (["tune", "--tuner", "pso", "--plant", "stepper", "--objectives", "itse@" + "q" * 4000], ["unknown scenario 'qqq"]),
    (["run", "--objective", "q" * 4000], ["unknown objective 'qqq"]),
    (["evaluate", "--plant", "stepper", "--controller", "q" * 4000, "--kp", "1", "--ki", "1"], ["unknown controller 'qqq"]),
    (["run", "--plants", "a=" + "q" * 4000], ["--plants: parameter 'a=qqq"]),
    (["evaluate", "--plant", "stepper", "--scenario", "q" * 4000, "--kp", "1", "--ki", "1"],
     ["--scenario: invalid choice: 'qqq", "(4002 characters) (choose from 'servo', 'load')"]),
    (["run", "--backend", "q" * 4000], ["--backend: invalid choice: 'qqq", "(choose from 'loky', 'dask')"]),
    (["export", "results", "--format", "q" * 4000], ["--format: invalid choice: 'qqq", "(choose from 'ioh')"]),
    (["q" * 4000], ["argument command: invalid choice: 'qqq", "(4002 characters) (choose from 'list', 'evaluate'"]),
    (["run", "--out", "q" * 4000 + "/x"], ["cannot write to output folder qqq", "(4002 characters): File name too long"]),
    (["run", "--resume", "q" * 4000], ["cannot read config file qqq", "(4012 characters): File name too long"]),
    (["run", "q" * 4000 + ".toml"], ["File name too long: qqq", "(4005 characters)"]),
    (["report", "q" * 300], ["File name too long: qqq", "characters)"]),
    (["case", "q" * 300, "--tuner", "hand-pi", "--plant", "stepper", "--seed", "0"], ["File name too long: qqq"]),
    (["evaluate", "--plant", "stepper", "--kp", "1", "--ki", "1", "--experiment", "q" * 300, "--seed", "0"],
     ["File name too long: qqq"]),
    (["export", "q" * 300, "--format", "ioh", "out"], ["File name too long: qqq"]),
    (["merge", "q" * 300, "r" * 300, "--out", "m"], ["File name too long: qqq"]),
    (["case", "default", "--tuner", "q" * 4000, "--plant", "stepper", "--seed", "0"],
     ["--tuner qqq", "(4000 characters) is not among the tuners of experiment 'default'"]),
    (["case", "default", "--tuner", "pso", "--plant", "stepper", "--seed", "9" * 70],
     ["--seed (an integer of 70 digits) is not among the seeds of experiment 'default': 0-19"]),
])  # fmt: skip
def test_a_long_number_or_name_is_not_spelt_out_again(capsys, argv, words, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    code, _, err = run(capsys, *argv)
    assert_one_line(code, err, *words)
    assert len(err) < 400 and list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("argv, words", [
    (["--scheduler", "tcp://127.0.0.1:1"], ["--scheduler goes with --backend dask"]),
    (["--backend", "loky", "--scheduler", "tcp://127.0.0.1:1"], ["--scheduler goes with --backend dask"]),
    (["--backend", "dask", "--scheduler", "no-port"], ["--scheduler 'no-port'", "tcp://HOST:PORT"]),
    (["--backend", "dask", "--scheduler", ""], ["--scheduler ''", "tcp://HOST:PORT"]),
    (["--resume", "r", "--force"], ["--resume r", "--force"]),
    (["--resume", "r", "--out", "elsewhere"], ["--resume r", "--out elsewhere"]),
])  # fmt: skip
def test_a_bad_flag_combination_is_refused_before_the_experiment_is_read(capsys, tmp_path, monkeypatch, argv, words):
    """No config is read, no plugin imported, no kernel compiled and no folder created: here a bad plant name would come second."""
    import bench.cli

    def too_late(args):
        raise AssertionError("the experiment was read before the flags were checked")

    monkeypatch.setattr(bench.cli, "experiment_from_args", too_late)
    monkeypatch.chdir(tmp_path)
    assert_one_line(*run(capsys, "run", "--plants", "steper", *argv)[::2], *words)
    assert list(tmp_path.iterdir()) == []


def test_evaluate_checks_dt_against_horizon_before_it_builds_the_plant(capsys, monkeypatch):
    import bench.model.registry

    monkeypatch.setattr(bench.model.registry, "make_plant", lambda spec: pytest.fail("the plant was built first"))
    assert_one_line(*run(capsys, "evaluate", "--plant", "stepper", "--kp", "1", "--ki", "1", "--dt", "2", "--horizon", "1")[::2],
                    "--dt (2) must be smaller than --horizon (1)")  # fmt: skip


def test_a_file_left_in_the_working_tree_is_seen():
    from tests.conftest import ROOT, tree_entries

    stray = ROOT / "results" / "stray-run"
    stray.mkdir()
    try:
        assert "results/stray-run" in tree_entries()
    finally:
        stray.rmdir()
    assert "results/stray-run" not in tree_entries()


@pytest.mark.parametrize("text, words", [
    ("budget = \n", ["malformed TOML", "line 1, column"]),
    ('name = "x"\n[[tuners]\n', ["malformed TOML", "line 2"]),
    ("seeds = " + "1" * 5000 + "\n", ["malformed TOML", "4300 digits"]),  # Python's limit on int(str)
    # a hexadecimal integer is not under that limit: read, then refused by its range, and not written out
    ("root_seed = 0x" + "F" * 5000 + "\n", ["config field 'root_seed'", "less than", "(got an integer of more than 4300 digits)"]),
    ("rope = [0x" + "F" * 5000 + "]\n", ["config field 'rope", "(got a list holding an integer of more than 4300 digits)"]),
    ("colour = " + "[" * 1000 + "]" * 1000 + "\n", ["malformed TOML", "nested too deeply"]),
    ("colour = 'red'\n", ["config field 'colour'", "Extra inputs are not permitted"]),
    ("seeds = 'twenty'\n", ["config field 'seeds'", "integer"]),
    ("seeds = 0\n", ["config field 'seeds': Input should be greater than 0 (got 0)"]),  # "0" is in the text, not quoted
    ("tuners = [{ name = 'pso', parms = {} }]\n", ["config field 'tuners.0.parms'"]),
    ("tuners = [{ name = 'pso', params = { n_particles = 'x' } }]\nplants = ['stepper']\n", ["pso"]),
    ("plants = ['stepper']\n[boxes]\nstepper = [[0, 0], [0, 10]]\n", ["boxes.stepper", "lo < hi"]),
    ("plants = ['stepper']\n[boxes]\nstepper = [[0, 0], [inf, 10]]\n", ["boxes.stepper", "finite"]),
    ("plants = ['stepper']\n[boxes]\n'ah-lag:n=4' = [[0, 0], [1, 1]]\n", ["not in the experiment"]),
    ("plants = ['stepper']\n[boxes]\nstepper = [[-1, 0], [1, 10]]\n", ["boxes.stepper", "gains >= 0"]),
    ("plants = ['ah-fotd']\n[boxes]\nah-fotd = [[0, 0], [1, 1]]\n'ah-fotd:T=1' = [[0, 0], [2, 2]]\n", ["boxes.ah-fotd:T=1", "a box already"]),
])  # fmt: skip
def test_bad_config_files(capsys, tmp_path, text, words):
    path = tmp_path / "exp.toml"
    path.write_text(text)
    code, _, err = run(capsys, "run", str(path), "--out", str(tmp_path / "out"))
    assert_one_line(code, err, *words)
    assert not (tmp_path / "out").exists(), "nothing is written before the config is valid"


@pytest.mark.parametrize("text, words", [
    ("robust = { samples = 4, aggregate = '" + "q" * 4000 + "' }\n", ["unknown robust aggregate 'qqq", "(4002 characters); valid"]),
    ("robust = { samples = 4, aggregate = 'cvar:" + "9" * 4000 + "' }\n", ["robust aggregate 'cvar:999", "ALPHA must be"]),
    ("objectives = ['" + "q" * 4000 + "']\n", ["unknown objective 'qqq", "(4002 characters); valid"]),
    ("seeds = '" + "q" * 4000 + "'\n", ["config field 'seeds'", "(got 'qqq", "(4002 characters))"]),
    ("q" * 4000 + " = 1\n", ["config field 'qqq", "(4002 characters): Extra inputs are not permitted"]),
    ("robust = { samples = 2, " + "q" * 4000 + " = 1 }\n", ["config field 'robust.qqq", "Extra inputs"]),
    ("tuners = [{ name = 'hand-pi', " + "q" * 4000 + " = 1 }]\n", ["config field 'tuners.0.qqq", "Extra inputs"]),
    ("figure_formats = ['" + "q" * 4000 + "']\n", ["unknown figure format 'qqq", "(4002 characters); choose among"]),
    ("name = '" + "q" * 4000 + "'\nplants = ['stepper']\ntuners = ['hand-pi']\n", ["cannot write to output folder", "File name too long"]),
])  # fmt: skip
def test_a_config_quotes_a_long_value_once_and_shortened(capsys, tmp_path, text, words, monkeypatch):
    monkeypatch.chdir(tmp_path)  # a run without --out writes under results/ here
    path = tmp_path / "exp.toml"
    path.write_text(text)
    code, _, err = run(capsys, "run", str(path), *(() if text.startswith("name") else ("--out", str(tmp_path / "out"))))
    assert_one_line(code, err, *words)
    assert len(err) < 300 and len(re.findall("q{20,}|9{20,}", err)) == 1  # once, not again in a "(got ...)"


def test_missing_config_file(capsys, tmp_path):
    assert_one_line(*run(capsys, "run", str(tmp_path / "nope.toml"))[::2], "config file not found")


def test_unwritable_output_folder(capsys, tmp_path):
    blocker = tmp_path / "a-file"
    blocker.write_text("not a folder")
    code, _, err = run(capsys, "run", "--tuners", "hand-pi", "--plants", "stepper", "--seeds", "1",
                       "--out", str(blocker / "run"), "--quiet")  # fmt: skip
    assert_one_line(code, err, "cannot write to output folder")
    assert blocker.read_text() == "not a folder"


def test_an_existing_run_is_neither_overwritten_nor_damaged(capsys, tmp_path):
    out = tmp_path / "run"
    out.mkdir()
    (out / "runs.parquet").write_text("precious")
    argv = ["run", "--tuners", "hand-pi", "--plants", "stepper", "--seeds", "1", "--out", str(out)]
    code, _, err = run(capsys, *argv)  # not a run folder: neither --resume nor --force would take it
    assert_one_line(code, err, "exists and is not empty", "not a tunebench run folder", "choose another --out")
    assert "--resume" not in err and "--force" not in err
    (out / "tunebench-run.json").write_text("{}")
    code, _, err = run(capsys, *argv)
    assert_one_line(code, err, "exists and is not empty", "--resume", "--force")
    assert (out / "runs.parquet").read_text() == "precious"


def test_a_plugin_that_fails_to_import_is_a_warning_and_the_others_still_run(install_plugin, capsys):
    from bench.model import registry
    from bench.model.errors import PluginWarning

    install_plugin("tunebench_broken", "import not_a_module_anywhere\n",
                   {"tunebench.tuners": {"broken": "tunebench_broken:Broken"}})  # fmt: skip
    with pytest.warns(PluginWarning, match="tuner plugin 'broken' .*tunebench_broken:Broken.* failed to import"):
        names = registry.tuners()
    assert "broken" not in names and "pso" in names


class Rogue(Tuner):
    """A tuner that proposes what it is told to (for tests)."""

    name = "rogue"
    stochastic = False

    def __init__(self, *, proposal=(1.0, 1.0), claimed_evals=None):
        self.proposal = proposal
        self.claimed_evals = claimed_evals

    def tune(self, problem, rng):
        problem.evaluate([[1.0, 1.0]])
        result = problem.result(np.asarray(self.proposal, dtype=float))
        if self.claimed_evals is not None:
            result.n_evals = self.claimed_evals
        return result


class Greedy(Tuner):
    """A tuner that asks for more evaluations than its budget (for tests)."""

    name = "greedy"

    def tune(self, problem, rng):
        problem.evaluate(rng.uniform(size=(problem.budget + 1, 2)))
        return problem.result()


class Wanderer(Tuner):
    """A tuner that evaluates outside its search box (for tests)."""

    name = "wanderer"

    def tune(self, problem, rng):
        problem.evaluate([[1.0, 1.0], [1e4, 1.0]])
        return problem.result()


class EvaluatesNaN(Tuner):
    """A tuner that evaluates a NaN candidate (for tests)."""

    name = "evaluates-nan"

    def tune(self, problem, rng):
        problem.evaluate([[math.nan, 1.0]])
        return problem.result()


class LetsBudgetSpentOut(Tuner):
    """A tuner whose budgeted objective's BudgetSpent is not caught (for tests)."""

    name = "lets-budget-spent-out"

    def tune(self, problem, rng):
        from bench.tuning.candidates import budgeted

        budgeted(problem)(rng.uniform(size=(problem.remaining + 1, 2)))
        return problem.result()


class LateNotApplicable(Tuner):
    """A tuner that says not-applicable after it has evaluated (for tests)."""

    name = "late-not-applicable"

    def tune(self, problem, rng):
        problem.evaluate([[1.0, 1.0], [2.0, 1.0]])
        raise NotApplicable("lost, so not applicable")


class BreaksItsBest(Tuner):
    """A tuner that leaves its problem's best candidate unreadable, then raises (for tests)."""

    name = "breaks-its-best"

    def tune(self, problem, rng):
        problem.evaluate([[1.0, 1.0]])
        problem._best_x = problem._best_x[:1]
        raise RuntimeError("and then it fell over")


def test_not_applicable_after_an_evaluation_is_an_error_that_keeps_the_work():
    problem = Problem(make_plant("stepper").instance(), budget=10)
    result = run_tuner(LateNotApplicable(), problem, np.random.default_rng(0))
    assert result.status == "error" and result.message.startswith("NotApplicable after 2 evaluation(s): lost, so not")
    assert result.controller is not None and result.cost == problem.result().cost
    fresh = Problem(make_plant("stepper").instance(), budget=10)  # before any evaluation it is a plain not-applicable
    assert run_tuner(make_tuner("ziegler-nichols"), fresh, np.random.default_rng(0)).status == "not-applicable"  # no delay


def test_a_tuner_that_breaks_its_problems_state_is_an_error_row_without_a_controller():
    problem = Problem(make_plant("stepper").instance(), budget=10)
    result = run_tuner(BreaksItsBest(), problem, np.random.default_rng(0))  # it raised here before
    assert result.status == "error" and result.controller is None and "fell over" in result.message
    assert len(result.history) == 1


@pytest.mark.parametrize("tuner, words", [
    (Wanderer(), ["ValueError", "outside the search box"]),
    (Rogue(proposal=(500.0, 1.0)), ["outside the box"]),
    (Rogue(proposal=(-1.0, 1.0)), ["outside the box"]),
    (Rogue(proposal=(math.nan, 1.0)), ["non-finite"]),
    (Rogue(claimed_evals=999), ["evaluations, budget 10"]),
    (Greedy(), ["BudgetExceeded", "exceed the budget of 10", "problem.remaining"]),
    (EvaluatesNaN(), ["ValueError", "candidate [nan, 1.0] is not finite"]),
    (LetsBudgetSpentOut(), ["BudgetSpent", "a batch of 11 does not fit the 10 evaluations left", "problem.result()"]),
])  # fmt: skip
def test_a_tuner_breaking_the_contract_is_an_error_case_not_a_result(tuner, words):
    problem = Problem(make_plant("stepper").instance(), budget=10)
    result = run_tuner(tuner, problem, np.random.default_rng(0))
    assert result.status == "error"
    if problem.n_evals:  # the work done is kept: the best candidate the problem evaluated, not the tuner's proposal
        best = problem.result()
        assert result.controller.values == best.controller.values and result.cost == best.cost < math.inf
        assert result.n_evals == problem.n_evals and len(result.history) == problem.n_evals
    else:
        assert result.controller is None and result.cost == math.inf
    for word in words:
        assert word in result.message


def test_a_box_override_reaches_the_tuner(tmp_path):
    from bench.experiment.config import parse_experiment
    from bench.experiment.runner import cases, run_case

    exp = parse_experiment({"tuners": ["grid-search"], "plants": ["stepper"], "seeds": 1, "budget": 4,
                            "boxes": {"stepper": [[0, 0], [2, 4]]}}).resolved()  # fmt: skip
    row, _ = run_case(cases(exp)[0], exp)
    assert row["status"] == "ok" and row["kp"] <= 2 and row["ki"] <= 4


def test_spec_strings_keep_every_digit():
    plant = make_plant("stepper:R=8.1234567,L=0.33000000000000002")
    assert plant.spec == "stepper:R=8.1234567" and make_plant(plant.spec) == plant
    assert make_plant("stepper:R=9").spec == "stepper:R=9"


def test_a_registry_name_collision_is_a_warning_and_the_built_in_wins(install_plugin, capsys):
    from bench.model.errors import PluginWarning

    install_plugin("tunebench_clash", "from tuners.pso import PSOTuner as Clash\n",
                   {"tunebench.tuners": {"pso": "tunebench_clash:Clash"}})  # fmt: skip
    with pytest.warns(PluginWarning, match="two tuners are named 'pso': tuners.pso:PSOTuner .*tunebench_clash:Clash"):
        code, out, _ = run(capsys, "list")
    assert code == 0 and "pso" in out


# --------------------------------------------------------------------------- extremes, sizes, empty values, strict types
# These commands run in one child process (one interpreter start for all of them), each in a fresh
# empty folder with an alarm: a hang fails its test instead of stalling the suite, the batch has a
# timeout as well, and a traceback from any layer is recorded as the case's stderr.

ROOT = Path(__file__).resolve().parents[1]
CASE_TIMEOUT = 60  # seconds per command; each answers in well under one
COMMANDS: dict[str, dict] = {}  # case id -> {"argv": [...], "files": {name: text}}

DRIVER = """
import contextlib, io, json, os, signal, sys, tempfile, traceback
from bench.cli import main

def alarm(signum, frame):
    raise TimeoutError("hang: no answer within the alarm")

signal.signal(signal.SIGALRM, alarm)
cases, timeout, out = json.loads(sys.stdin.read()), int(sys.argv[1]), {}
for key, case in cases.items():
    with tempfile.TemporaryDirectory() as folder:
        for name, text in case["files"].items():
            with open(os.path.join(folder, name), "w") as f:
                f.write(text)
        os.chdir(folder)
        err = io.StringIO()
        signal.alarm(timeout)
        try:
            with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
                code = main(case["argv"])
        except BaseException:
            code, err = -1, io.StringIO(traceback.format_exc())
        signal.alarm(0)
        left = sorted(set(os.listdir(folder)) - set(case["files"]))
        os.chdir("/")
    out[key] = {"code": code, "err": err.getvalue(), "left": left}
print(json.dumps(out))
"""


def command(argv, files=None) -> str:
    """Register ``tunebench ARGV`` (run in a folder holding ``files``) for the batch; returns its id."""
    key = json.dumps([argv, files or {}])
    COMMANDS[key] = {"argv": argv, "files": files or {}}
    return key


def child_env() -> dict:
    return {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT), *filter(None, [os.environ.get("PYTHONPATH")])])}


@pytest.fixture(scope="module")
def outcomes():
    """Every registered command's exit status, stderr and the files it left, from one child process."""
    done = subprocess.run([sys.executable, "-c", DRIVER, str(CASE_TIMEOUT)], input=json.dumps(COMMANDS), capture_output=True,
                          text=True, env=child_env(), timeout=CASE_TIMEOUT * 4 + 3 * len(COMMANDS))  # fmt: skip
    assert done.returncode == 0, done.stderr
    return json.loads(done.stdout)


def assert_refused(outcomes, key, words):
    """Exit status 2, one line on stderr with ``words``, no traceback, no hang, nothing written."""
    case = outcomes[key]
    assert_one_line(case["code"], case["err"], *words)
    assert case["left"] == [], f"bad input left {case['left']} behind"


def cli(*argv):
    """``tunebench ARGV`` in its own child process: (exit status, stdout, stderr)."""
    done = subprocess.run([sys.executable, "-m", "bench.cli", *argv], capture_output=True, text=True, env=child_env(),
                          timeout=CASE_TIMEOUT)  # fmt: skip
    return done.returncode, done.stdout, done.stderr


BAD_PLANTS = [
    ("stepper:R=1e308", ["parameter R of plant 'stepper'", "[0.001, 10000]", "1e+308"]),
    ("stepper:R=0", ["parameter R"]),
    ("stepper:L=-1", ["parameter L"]),
    ("stepper:TH=1e-300", ["parameter TH", "0 or in [1e-09, 1]"]),
    ("stepper:TH=-0.001", ["parameter TH"]),
    ("stepper:TH=1e300", ["parameter TH"]),
    ("stepper:K_Ii=1e300", ["parameter K_Ii"]),
    ("stepper:KH=1e-320", ["parameter KH"]),
    ("ah-fotd:T=1e-300", ["parameter T of plant 'ah-fotd'"]),
    ("ah-sotd:T=1000", ["parameter T of plant 'ah-sotd'"]),
    ("ah-osc:w0=1e300", ["parameter w0 of plant 'ah-osc'"]),
    ("ah-osc:w0=1e-300", ["parameter w0"]),
    ("ah-alpha:a=1e-9", ["parameter a of plant 'ah-alpha'"]),
    ("ah-nmp:a=1e9", ["parameter a of plant 'ah-nmp'"]),
    ("ah-lag:n=200", ["parameter n of plant 'ah-lag'", "[1, 12]"]),
    ("ah-lag:n=1e20", ["parameter n of plant 'ah-lag'", "integer"]),
    ("ah-lag:n=100000000000000000000", ["parameter n of plant 'ah-lag'"]),
    (f"ah-lag:n={10**400}", ["parameter n of plant 'ah-lag'", "finite (as a double)"]),  # an int no double holds
    ("ah-lag:n=0", ["parameter n"]),
    ("ah-int:n=13", ["parameter n of plant 'ah-int'"]),
    ("grinding:k_c=1e308", ["parameter k_c of plant 'grinding'"]),
    ("grinding:sigma=1e308", ["parameter sigma of plant 'grinding'"]),
    ("grinding:m_tool=1e-30", ["parameter m_tool"]),
    ("grinding:f_sensor=1e12", ["parameter f_sensor"]),
    ("grinding:wave_amp=-1", ["parameter wave_amp"]),
]  # fmt: skip
PLANT_COMMANDS = {spec: command(["evaluate", "--plant", spec, "--kp", "1", "--ki", "1"]) for spec, _ in BAD_PLANTS}


@pytest.mark.parametrize("spec, words", BAD_PLANTS)
def test_plant_parameters_outside_their_range_are_refused_when_the_spec_is_parsed(outcomes, spec, words):
    assert_refused(outcomes, PLANT_COMMANDS[spec], words)


@pytest.mark.parametrize("key", [
    command(["run", "--tuners", "hand-pi", "--seeds", "1", "--plants", "stepper:TH=1e-300"]),
    command(["run", "exp.toml"], {"exp.toml": "plants = ['ah-lag:n=200']\n"}),
    command(["tune", "--tuner", "hand-pi", "--plant", "stepper:TH=1e-300"]),
])  # fmt: skip
def test_a_plant_out_of_range_is_refused_by_every_command(outcomes, key):
    assert_refused(outcomes, key, ["parameter"])


@pytest.mark.parametrize("key, words", [(command(["evaluate", "--plant", "stepper", "--kp", "20", "--ki", "40", *argv]), words) for argv, words in [
    (["--dt", "1e-12"], ["simulation grid", "2e+11 samples", "TiB", "memory limit"]),
    (["--horizon", "1e308"], ["simulation grid", "more than 1e308 samples"]),
    (["--horizon", "1e9"], ["simulation grid", "2e+14 samples"]),
    (["--horizon", "1e5", "--dt", "1e-6"], ["simulation grid", "1e+11 samples"]),
]] + [
    (command(["evaluate", "--plant", "grinding", "--kp", "0.2", "--ki", "13", "--dt", "1e-12"]), ["simulation grid"]),
    (command(["evaluate", "--plant", "ah-fotd:T=1", "--kp", "0.2", "--ki", "0.3", "--dt", "1e-9"]), ["simulation grid"]),
])  # fmt: skip
def test_a_simulation_grid_beyond_the_memory_limit_is_refused_before_allocation(outcomes, key, words):
    assert_refused(outcomes, key, words)


@pytest.mark.parametrize("key, words", [(command([*argv, *(["--out", "out"] if argv[0] == "run" else [])]), words) for argv, words in [
    (["run", "--budget", str(2**63 - 1)], ["config field 'budget'", "less than or equal to 1000000"]),
    (["run", "--budget", "1000001"], ["config field 'budget'"]),
    (["run", "--seeds", "10000001"], ["config field 'seeds'", "less than or equal to 10000"]),
    (["tune", "--tuner", "grid-search", "--plant", "stepper", "--budget", str(10**18)], ["--budget", "<= 1000000"]),
    (["tune", "--tuner", "random-search", "--plant", "stepper", "--budget", str(2**63 - 1)], ["--budget"]),
    (["run", "--tuners", "random-search", "--plants", "stepper", "--seeds", "10000", "--budget", "1000000"],
     ["history table", "rows", "memory limit"]),
]])  # fmt: skip
def test_unbounded_sizes_are_refused_before_any_work(outcomes, key, words):
    assert_refused(outcomes, key, words)


@pytest.mark.parametrize("key, words", [(command(["run", "exp.toml", "--out", "out"], {"exp.toml": text}), words) for text, words in [
    # each candidate of a batch is simulated on K instances: 1e6 x 100 would need 48 GiB
    ('tuners = ["random-search"]\nplants = ["stepper"]\nseeds = 1\nbudget = 1000000\nrobust = { samples = 100 }\n',
     ["1000000 evaluations on 100 instances each in one batch", "1e+08 simulations", "GiB", "fewer robust samples"]),
]])  # fmt: skip
def test_a_batch_on_robust_instances_is_sized_with_them(outcomes, key, words):
    assert_refused(outcomes, key, words)


@pytest.mark.parametrize("key, words", [(command(argv), words) for argv, words in [
    (["run", "--tuners", ""], ["--tuners is empty"]),
    (["run", "--tuners", "  "], ["--tuners is empty"]),
    (["run", "--tuners", "pso,"], ["--tuners", "empty item"]),
    (["run", "--plants", ""], ["--plants is empty"]),
    (["run", "--plants", "stepper,,ah-fotd:T=1"], ["--plants", "empty item"]),
    (["run", "--objective", ""], ["--objective is empty"]),
    (["run", "--out", ""], ["--out", "must not be empty"]),
    (["run", "--resume", ""], ["--resume", "must not be empty"]),
    (["report", ""], ["must not be empty"]),
    (["evaluate", "--plant", "", "--kp", "1", "--ki", "1"], ["empty plant name"]),
    (["tune", "--tuner", "", "--plant", "stepper"], ["unknown tuner ''"]),
]])  # fmt: skip
def test_empty_values_are_refused_not_taken_for_the_default(outcomes, key, words):
    assert_refused(outcomes, key, words)  # and started no default run


@pytest.mark.parametrize("key, words", [(command(["run", "exp.toml", "--out", "out"], {"exp.toml": text}), words) for text, words in [
    ('seeds = "10"\n', ["config field 'seeds'", "valid integer", "'10'"]),
    ('budget = "400"\n', ["config field 'budget'", "'400'"]),
    ("seeds = true\n", ["config field 'seeds'", "True"]),
    ("budget = 400.0\n", ["config field 'budget'"]),
    ("seeds = 1e7\n", ["config field 'seeds'"]),
    ("seeds = 10000000\n", ["config field 'seeds'", "less than or equal to 10000"]),
    ("robustness_samples = 100000000\n", ["config field 'robustness_samples'", "less than or equal to 10000"]),
    ('perturbed = "yes"\n', ["config field 'perturbed'", "valid boolean"]),
    ("perturbed = 1\n", ["config field 'perturbed'"]),
    ('n_jobs = "2"\n', ["config field 'n_jobs'"]),
    ('root_seed = "0"\n', ["config field 'root_seed'"]),
    ("name = 3\n", ["config field 'name'"]),
    ("plants = [1]\n", ["config field 'plants.0'"]),
    ("plants = ['stepper']\n[boxes]\nstepper = [[0, 0], ['1', 10]]\n", ["config field 'boxes.stepper.1.0'"]),
    ("plants = ['stepper']\n[boxes]\nstepper = [[0, false], [1, 10]]\n", ["config field 'boxes.stepper.0.1'"]),
    ("tuners = [{ name = 'third-party', params = { x = nan } }]\n", ["tuners.0.params", "parameter x must be finite"]),
]])  # fmt: skip
def test_config_types_are_strict(outcomes, key, words):
    assert_refused(outcomes, key, words)


def test_numbers_in_box_lists_may_be_ints_or_floats():
    from bench.experiment.config import parse_experiment

    exp = parse_experiment({"plants": ["stepper"], "tuners": ["hand-pi"],
                            "boxes": {"stepper": [[0, 0.5], [200, 2000.0]]}}).resolved()  # fmt: skip
    assert exp.boxes["stepper"] == ((0.0, 0.5), (200.0, 2000.0))


@pytest.mark.parametrize("key, words", [(command(["run", "exp.toml", "--out", "out"], {"exp.toml": f"plants = ['stepper']\nseeds = 1\n[[tuners]]\nname = '{tuner}'\nparams = {{ {params} }}\n"}), [f"tuner {tuner!r}", *words]) for tuner, params, words in [
    ("pso", "n_particles = 0", ["parameter n_particles", "in [1, 1e+06]", "got 0"]),
    ("pso", "n_particles = -3", ["parameter n_particles"]),
    ("pso", f"n_particles = {10**400}", ["parameter n_particles", "finite (as a double)"]),  # beyond any double
    ("pso", f"w = {10**400}", ["parameter w", "finite (as a double)"]),
    ("pso", "w = -0.5", ["parameter w", "in [0, 2]"]),
    ("pso", "c1 = 1e308", ["parameter c1"]),
    ("pso", "velocity_clamp = 0", ["parameter velocity_clamp", "(0, 1]"]),
    ("pso", "boundary = 'bounce'", ["parameter boundary", "one of 'nearest'"]),
    ("pso-standard", "n_particles = 0", ["tuner 'pso-standard'", "n_particles"]),
    ("fuzzy-pso", "c2 = -1", ["tuner 'fuzzy-pso'", "c2"]),
    ("imc", "lambda_ratio = -1", ["tuner 'imc'", "parameter lambda_ratio", "(0, 1000]"]),
    ("imc", "lambda_ratio = 0", ["parameter lambda_ratio"]),
    ("simc", "tau_c_ratio = 0.0", ["parameter tau_c_ratio"]),
    ("random-search", "batch_size = 0", ["parameter batch_size", "[1, 1e+06]"]),
    ("fuzzy-pi", "kp0 = 'x'", ["parameter kp0", "a number"]),
    ("fuzzy-pi", "ke = -0.5", ["parameter ke"]),
    ("fuzzy-pi", "ki0 = true", ["parameter ki0"]),
    ("optuna-cmaes", "popsize = -4", ["parameter popsize", "[2, 10000]"]),
    ("optuna-cmaes", "popsize = 1", ["parameter popsize"]),
    ("optuna-cmaes", "sigma0 = 0", ["parameter sigma0"]),
    ("optuna-cmaes", "sigma0 = 'big'", ["parameter sigma0"]),
    ("optuna-tpe", "n_startup_trials = -1", ["parameter n_startup_trials"]),
    ("differential-evolution", "popsize = 0", ["parameter popsize"]),
    ("differential-evolution", "mutation = [1.5, 0.5]", ["parameter mutation", "lo <= hi"]),
    ("differential-evolution", "mutation = 2.0", ["parameter mutation"]),
    ("differential-evolution", "recombination = 1.5", ["parameter recombination"]),
    ("differential-evolution", "strategy = 'best3bin'", ["parameter strategy"]),
    ("differential-evolution", "tol = -1e-3", ["parameter tol"]),
]])  # fmt: skip
def test_tuner_parameters_are_checked_by_value_before_any_work(outcomes, key, words):
    assert_refused(outcomes, key, words)


def test_every_tuner_and_plant_declares_a_range_for_every_parameter_and_its_defaults_lie_in_it():
    from bench.model import registry

    for table in (registry.tuners(), registry.plants()):
        for name, cls in table.items():
            assert set(cls.ranges) == set(cls.parameters()), name
            for key, default in cls.parameters().items():
                assert cls.ranges[key].problem(default) is None, (name, key)


def test_tuner_ranges_are_checked_by_make_tuner_itself():
    from bench.model.errors import UsageError
    from bench.model.registry import make_tuner

    with pytest.raises(UsageError, match="parameter w must be finite"):
        make_tuner("pso", w=math.nan)
    with pytest.raises(UsageError, match="parameter kp0 must be a number"):
        make_tuner("fuzzy-pi", kp0="1")
    assert make_tuner("pso", n_particles=1).n_particles == 1
    assert make_tuner("differential-evolution", mutation=[0.2, 0.2]).mutation == [0.2, 0.2]
    assert make_tuner("optuna-cmaes", popsize=None, sigma0=0.5).sigma0 == 0.5


@pytest.mark.parametrize("text, specs", [
    ("stepper:TH=0.001,R=9", ["stepper:TH=0.001,R=9"]),
    ("stepper:TH=0.001,R=9,ah-fotd:T=1", ["stepper:TH=0.001,R=9", "ah-fotd:T=1"]),
    ("stepper,ah-fotd:T=1,ah-lag:n=3", ["stepper", "ah-fotd:T=1", "ah-lag:n=3"]),
    ("ah-fotd:T=2, stepper:R=9 ,L=0.3", ["ah-fotd:T=2", "stepper:R=9,L=0.3"]),
])  # fmt: skip
def test_plant_specs_are_split_between_specs_not_inside_them(text, specs):
    from bench.cli import build_parser, experiment_from_args, split_specs

    assert split_specs(text) == specs
    exp = experiment_from_args(build_parser().parse_args(["run", "--tuners", "hand-pi", "--plants", text]))
    assert exp.plants == list(dict.fromkeys(make_plant(s).spec for s in specs))


@pytest.mark.parametrize("text, words", [
    ("R=9,stepper", ["--plants", "'R=9' before any plant name"]),
    ("stepper,R=9", ["--plants", "'R=9' after 'stepper', which has no ':'"]),
    ("stepper:TH=0.001,R,ah-fotd:T=1", ["unknown plant 'R'"]),
])  # fmt: skip
def test_a_parameter_without_its_plant_is_refused(capsys, text, words):
    assert_one_line(*run(capsys, "run", "--plants", text)[::2], *words)


def test_a_closed_pipe_on_stdout_ends_quietly():
    proc = subprocess.Popen([sys.executable, "-m", "bench.cli", "list"], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            env=child_env())  # fmt: skip
    proc.stdout.close()  # the reader is gone before the first line is written (`tunebench list | head -0`)
    err = proc.communicate(timeout=CASE_TIMEOUT)[1].decode()
    assert err == "" and proc.returncode == 141


def test_list_shows_the_valid_ranges():
    code, out, _ = cli("list", "--verbose")
    assert code == 0
    assert "TH=0.0 (0 or in [1e-09, 1])" in out and "n_particles=40 (in [1, 1e+06])" in out and "n=4 (in [1, 12])" in out


# --------------------------------------------------------------------------- loops the arithmetic cannot represent


@pytest.mark.parametrize("key", [command(["evaluate", "--plant", plant, *argv]) for plant, argv in [
    ("stepper", ["--kp", "1e308", "--ki", "1e308"]),
    ("stepper", ["--kp", "1e200", "--ki", "0"]),
    ("stepper:TH=1e-6", ["--kp", "0", "--ki", "1e250"]),
    ("ah-lag:n=3", ["--kp", "1e300", "--ki", "1"]),
    # a filter 3e10 times faster than the sample (a stable continuous loop, poles to -0.056) and kd/tf beyond a double
    ("ah-lag:n=4", ["--controller", "pidf", "--gains", "kp=1,ki=1,kd=1,tf=1e-12"]),
    ("ah-lag:n=4", ["--controller", "pid2", "--gains", "kp=1,ki=1,kd=1,tf=1e-12,b=1,c=1"]),
    ("ah-lag:n=4", ["--controller", "pidf", "--gains", "kp=1,ki=1,kd=1e300,tf=1e-300"]),
]])  # fmt: skip
def test_gains_beyond_double_precision_are_not_representable_never_unstable(outcomes, key):
    assert_refused(outcomes, key, ["not representable", "neither stable nor unstable"])


def test_margins_of_an_overflowing_loop_are_not_representable_not_infinite(stepper):
    from bench.model.errors import NotRepresentable
    from bench.loop.margins import margins

    with pytest.raises(NotRepresentable, match="not representable"):
        margins(stepper, 1e308, 1e308)


def test_a_subnormal_gain_is_a_gain_like_any_other(stepper):
    from bench.loop.metrics import evaluate_controller

    tiny = evaluate_controller(stepper, Controller("pi", (1e-320, 1.0)))
    zero = evaluate_controller(stepper, Controller("pi", (0.0, 1.0)))
    assert tiny["stable"] and tiny["ISE"] == pytest.approx(zero["ISE"], rel=1e-12)
    code, out, err = cli("evaluate", "--plant", "stepper", "--kp", "1e-320", "--ki", "1", "--json")
    assert code == 0 and err == "" and '"stable": true' in out


def test_unrepresentable_candidates_cost_infinity_in_a_search():
    problem = Problem(make_plant("stepper").instance().with_bounds([0, 0], [1e300, 1e300]), budget=3)
    cost = problem.evaluate([[20.0, 40.0], [1e300, 1e300], [1e200, 0.0]])
    assert math.isfinite(cost[0]) and math.isinf(cost[1]) and math.isinf(cost[2])


def test_a_tuned_loop_beyond_double_precision_is_an_error_row_saying_so_not_an_unstable_result(monkeypatch):
    from bench.simulation import engine
    from bench.experiment.config import parse_experiment
    from bench.experiment.runner import cases, run_case

    exp = parse_experiment({"tuners": ["hand-pi"], "plants": ["stepper"], "seeds": 1, "budget": 4}).resolved()
    monkeypatch.setattr(engine, "NUMERIC_RANGE", 1e-12)  # nothing is representable any more
    row, _ = run_case(cases(exp)[0], exp)
    assert row["status"] == "error" and row["message"].startswith("not representable") and row["cost"] == math.inf
    assert (row["kp"], row["ki"]) == (20.0, 40.0)  # the tuner's answer is kept


def test_tune_in_a_box_beyond_double_precision_keeps_the_tuners_work_and_says_why_it_has_no_metrics(capsys):
    from bench.cli import main

    argv = ["tune", "--tuner", "random-search", "--plant", "stepper", "--budget", "10", "--box", "1e12,1e15,2e12,2e15"]
    assert main([*argv, "--json"]) == 1
    out, err = capsys.readouterr()
    record = json.loads(out)
    assert err == "" and record["status"] == "error" and record["message"].startswith("not representable")
    assert record["n_evals"] == 10 and record["wall_time_s"] > 0 and record["controller"]["kp"] >= 1e12
    assert record["family"] == "pi" and record["metrics"] is None
    assert main(argv) == 1
    out, err = capsys.readouterr()
    assert "Traceback" not in out + err and "controller   pi" in out
    assert main([*argv, "--objectives", "itse,peak_u", "--json"]) == 1  # a study keeps its front too
    record = json.loads(capsys.readouterr().out)
    assert record["message"].startswith("not representable") and {"front", "hypervolume", "knee"} <= set(record)


def test_a_response_with_nan_is_never_reported_as_a_stable_result(monkeypatch, stepper):
    """The guard behind ``grinding:sigma=1e308`` (now out of range), which gave stable=True with peak_u=NaN."""
    from bench.loop import metrics
    from bench.model.errors import NotRepresentable

    real = metrics.simulate

    def broken(*args, **kwargs):
        sim = real(*args, **kwargs)
        sim.u[0, -1] = math.nan
        return sim

    monkeypatch.setattr(metrics, "simulate", broken)
    with pytest.raises(NotRepresentable, match=r"NaN values \(peak_u, total_variation_u\)"):
        metrics.evaluate_controller(stepper, Controller("pi", (20.0, 40.0)))


@pytest.mark.parametrize("argv, words", [
    (["--case-timeout", "1e308"], ["--case-timeout", "at most 1e+06 s"]),
    (["--plants", "ah-fotd:T=1,ah-fotd:T=1"], ["plant 'ah-fotd:T=1' is listed twice"]),
    (["--plants", "ah-fotd,ah-fotd:T=1"], ["plant 'ah-fotd:T=1' is listed twice"]),
])  # fmt: skip
def test_run_flags_beyond_limits_or_listing_a_plant_twice_are_refused(capsys, tmp_path, argv, words):
    assert_one_line(*run(capsys, "run", "--tuners", "hand-pi", "--seeds", "1", *argv, "--out", str(tmp_path / "o"))[::2], *words)
    assert not (tmp_path / "o").exists()


@pytest.mark.parametrize("text, words", [
    ("tuners = []\n", ["config field 'tuners'", "empty list"]),
    ("plants = []\n", ["config field 'plants'", "empty list"]),
    ("case_timeout = 1e300\n", ["config field 'case_timeout'"]),
    ("plants = ['stepper', 'stepper:R=8']\n", ["plant 'stepper' is listed twice"]),
])  # fmt: skip
def test_a_config_with_an_empty_list_a_huge_timeout_or_a_plant_twice_is_refused(capsys, tmp_path, text, words):
    (tmp_path / "exp.toml").write_text(text)
    assert_one_line(*run(capsys, "run", str(tmp_path / "exp.toml"), "--out", str(tmp_path / "o"))[::2], *words)


def test_tune_refuses_a_huge_case_timeout_and_a_tuner_without_parameters_says_so(capsys):
    assert_one_line(*run(capsys, "tune", "--tuner", "random-search", "--plant", "ah-fotd:T=1", "--case-timeout", "1e300")[::2],
                    "--case-timeout")  # fmt: skip
    from bench.model.errors import UsageError
    from bench.model.registry import make_tuner

    with pytest.raises(UsageError, match=r"tuner 'hand-pi' has no parameter 'bogus'; valid: \(none\)"):
        make_tuner("hand-pi", bogus=1)


@pytest.mark.parametrize("spec", ["ah-fotd:T=1", "ah-sotd:T=1"])
@pytest.mark.parametrize("kp", [0.5, 1.0, 2.0, 4.0])
@pytest.mark.parametrize("ki", [1e-20, 1e-300, 5e-324])
def test_a_vanishing_integral_gain_is_judged_like_no_integral_action_on_the_delay_path(spec, kp, ki):
    """The integrator's root then sits within rounding of z = 1: the verdict is the P loop's, never a false 'unstable'."""
    from bench.loop.metrics import evaluate_controller

    inst = make_plant(spec).instance()
    tiny = evaluate_controller(inst, Controller("pi", (kp, ki)))
    none = evaluate_controller(inst, Controller("pi", (kp, 0.0)))
    assert tiny["stable"] == none["stable"]
    if none["stable"]:
        assert tiny["ISE"] == pytest.approx(none["ISE"], rel=1e-9)


@pytest.mark.parametrize("tuners", ["[1]", "5", "[{ name = ['x'] }]", "[['pso']]"])
def test_a_malformed_tuners_key_is_the_configs_error_when_tuners_are_given_too(capsys, tmp_path, tuners):
    path = tmp_path / "exp.toml"
    path.write_text(f"plants = ['stepper']\nseeds = 1\ntuners = {tuners}\n")
    code, _, err = run(capsys, "run", str(path), "--tuners", "hand-pi", "--out", str(tmp_path / "out"))
    assert_one_line(code, err, "config field 'tuners")
    assert not (tmp_path / "out").exists()


def test_a_message_quotes_a_value_whole_up_to_its_limit():
    from bench.model.errors import SHOWN_LENGTH, shown

    edge = "x" * (SHOWN_LENGTH - 2)  # its repr, quotes included, is the limit
    assert shown(edge) == repr(edge) and shown(edge + "x") == f"{repr(edge + 'x')[:SHOWN_LENGTH]}... (61 characters)"
    assert shown(10**SHOWN_LENGTH - 1) == "9" * SHOWN_LENGTH and shown(-(10**SHOWN_LENGTH)) == "an integer of 61 digits"
    assert shown(10**5000) == "an integer of more than 4300 digits" and shown(True) == "True" and shown(None) == "None"
    assert shown(-(10 ** (SHOWN_LENGTH - 1))) == "an integer of 60 digits"  # its repr, the sign included, is 61 long
    assert shown([1, 10**5000]) == "a list holding an integer of more than 4300 digits"
