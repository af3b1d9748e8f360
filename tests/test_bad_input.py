"""The catalogue of bad input: one line on stderr naming the problem, exit 2, nothing damaged."""

import math

import numpy as np
import pytest

from bench.cli import main
from bench.contracts import Controller, Tuner, TuneResult
from bench.problems import Problem
from bench.registry import make_plant
from bench.tuning import run_tuner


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
    (["run", "--objective", "mse"], ["objectives.0", "'ise', 'iae', 'itae' or 'itse'"]),
    (["run", "--seeds", "many"], ["--seeds", "invalid int"]),
    (["run", "--backend", "spark"], ["--backend", "invalid choice"]),
    (["run", "--scheduler", "tcp://127.0.0.1:1"], ["--scheduler goes with --backend dask"]),
    (["tune", "--tuner", "psoo", "--plant", "stepper"], ["unknown tuner 'psoo'"]),
    (["tune", "--tuner", "pso", "--plant", "stepper", "--box", "1,1,1,2"], ["--box", "lo < hi"]),
    (["tune", "--tuner", "pso", "--plant", "stepper", "--box", "0,0,nan,2"], ["--box", "finite"]),
    (["tune", "--tuner", "pso", "--plant", "stepper", "--budget", "0"], ["budget"]),
    (["evaluate", "--plant", "stepper", "--kp", "-1", "--ki", "1"], ["--kp", ">= 0"]),
    (["evaluate", "--plant", "stepper", "--kp", "inf", "--ki", "1"], ["--kp", "finite"]),
    (["report", "/nonexistent/folder"], ["no runs.parquet"]),
])  # fmt: skip
def test_bad_flags(capsys, argv, words):
    assert_one_line(*run(capsys, *argv)[::2], *words)


@pytest.mark.parametrize("text, words", [
    ("budget = \n", ["malformed TOML", "line 1, column"]),
    ('name = "x"\n[[tuners]\n', ["malformed TOML", "line 2"]),
    ("colour = 'red'\n", ["config field 'colour'", "Extra inputs are not permitted"]),
    ("seeds = 'twenty'\n", ["config field 'seeds'", "integer"]),
    ("tuners = [{ name = 'pso', parms = {} }]\n", ["config field 'tuners.0.parms'"]),
    ("tuners = [{ name = 'pso', params = { n_particles = 'x' } }]\nplants = ['stepper']\n", ["pso"]),
    ("plants = ['stepper']\n[boxes]\nstepper = [[0, 0], [0, 10]]\n", ["boxes.stepper", "lo < hi"]),
    ("plants = ['stepper']\n[boxes]\nstepper = [[0, 0], [inf, 10]]\n", ["boxes.stepper", "finite"]),
    ("plants = ['stepper']\n[boxes]\n'ah-lag:n=4' = [[0, 0], [1, 1]]\n", ["not in the experiment"]),
])  # fmt: skip
def test_bad_config_files(capsys, tmp_path, text, words):
    path = tmp_path / "exp.toml"
    path.write_text(text)
    code, out, err = run(capsys, "run", str(path), "--out", str(tmp_path / "out"))
    assert_one_line(code, err, *words)
    assert not (tmp_path / "out").exists(), "nothing is written before the config is valid"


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
    code, _, err = run(capsys, "run", "--tuners", "hand-pi", "--plants", "stepper", "--seeds", "1", "--out", str(out))
    assert_one_line(code, err, "exists and is not empty", "--resume", "--force")
    assert (out / "runs.parquet").read_text() == "precious"


def test_a_plugin_that_fails_to_import_is_a_warning_and_the_others_still_run(install_plugin, capsys):
    from bench import registry
    from bench.errors import PluginWarning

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


@pytest.mark.parametrize("tuner, words", [
    (Wanderer(), ["ValueError", "outside the search box"]),
    (Rogue(proposal=(500.0, 1.0)), ["outside the box"]),
    (Rogue(proposal=(-1.0, 1.0)), ["outside the box"]),
    (Rogue(proposal=(math.nan, 1.0)), ["non-finite"]),
    (Rogue(claimed_evals=999), ["evaluations, budget 10"]),
    (Greedy(), ["BudgetExceeded", "exceed the budget of 10"]),
])  # fmt: skip
def test_a_tuner_breaking_the_contract_is_an_error_case_not_a_result(tuner, words):
    problem = Problem(make_plant("stepper").instance(), budget=10)
    result = run_tuner(tuner, problem, np.random.default_rng(0))
    assert result.status == "error" and result.controller is None and result.cost == math.inf
    for word in words:
        assert word in result.message


def test_a_box_override_reaches_the_tuner(tmp_path):
    from bench.config import parse_experiment
    from bench.runner import run_case, cases

    exp = parse_experiment({"tuners": ["grid-search"], "plants": ["stepper"], "seeds": 1, "budget": 4,
                            "boxes": {"stepper": [[0, 0], [2, 4]]}}).resolved()  # fmt: skip
    row, _ = run_case(cases(exp)[0], exp)
    assert row["status"] == "ok" and row["kp"] <= 2 and row["ki"] <= 4


def test_spec_strings_keep_every_digit():
    plant = make_plant("stepper:R=8.1234567,L=0.33000000000000002")
    assert plant.spec == "stepper:R=8.1234567" and make_plant(plant.spec) == plant
    assert make_plant("stepper:R=9").spec == "stepper:R=9"


def test_a_registry_name_collision_is_a_warning_and_the_built_in_wins(install_plugin, capsys):
    from bench.errors import PluginWarning

    install_plugin("tunebench_clash", "from tuners.pso import PSOTuner as Clash\n",
                   {"tunebench.tuners": {"pso": "tunebench_clash:Clash"}})  # fmt: skip
    with pytest.warns(PluginWarning, match="two tuners are named 'pso': tuners.pso:PSOTuner .*tunebench_clash:Clash"):
        code, out, _ = run(capsys, "list")
    assert code == 0 and "pso" in out
