"""The benchmark runner: deterministic cases, identical results on 1 and 2 workers, failures as rows."""

import json

import numpy as np
import pandas as pd
import pytest

from bench.experiment import seeding
from bench.experiment.config import parse_experiment
from bench.model.errors import UsageError
from bench.model.registry import make_tuner
from tests.conftest import assert_one_line_usage_error
from bench.reporting.report import build_report
from bench.experiment.runner import TIMING_COLUMNS, cases, on_boundary, run_experiment, zero_terms

FAILING_PLUGIN = '''
from bench.model.contracts import Tuner

class Exploding(Tuner):
    """A tuner that always raises (for tests)."""
    name = "exploding"
    def __init__(self, *, fuse: int = 1):
        self.fuse = fuse
    def tune(self, problem, rng):
        problem.evaluate([[1.0, 1.0]])
        light(self.fuse)

def light(fuse):
    raise RuntimeError("boom")
'''


def small_experiment(**overrides):
    data = {"name": "t", "tuners": ["hand-pi", "random-search"], "plants": ["stepper", "stepper:R=9"],
            "seeds": 3, "budget": 12, "n_jobs": 1} | overrides  # fmt: skip
    return parse_experiment(data).resolved()


def without_timing(runs: pd.DataFrame) -> pd.DataFrame:
    return runs.drop(columns=list(TIMING_COLUMNS))


def test_one_and_two_workers_give_identical_tables(tmp_path):
    one = run_experiment(small_experiment(n_jobs=1), tmp_path / "one", quiet=True)
    two = run_experiment(small_experiment(n_jobs=2), tmp_path / "two", quiet=True)
    a, b = pd.read_parquet(one / "runs.parquet"), pd.read_parquet(two / "runs.parquet")
    assert len(a) == 2 * 2 * 3
    pd.testing.assert_frame_equal(without_timing(a), without_timing(b).drop(columns=[]), check_exact=True)
    pd.testing.assert_frame_equal(pd.read_parquet(one / "history.parquet"), pd.read_parquet(two / "history.parquet"))


def test_rows_hold_key_params_metrics_and_a_monotone_history(tmp_path):
    out = run_experiment(small_experiment(), tmp_path / "run", quiet=True)
    runs = pd.read_parquet(out / "runs.parquet")
    for column in ("tuner", "plant", "seed", "objective", "tuner_params", "kp", "ki", "cost", "ISE", "ITSE",
                   "overshoot_pct", "stable", "n_evals", "wall_time_s", "status", "message", "on_boundary"):  # fmt: skip
        assert column in runs
    assert (runs["status"] == "ok").all()
    np.testing.assert_array_equal(runs["cost"], runs["ITSE"])
    hand = runs[(runs.tuner == "hand-pi") & (runs.plant == "stepper")]
    assert (hand["kp"] == 20).all() and (hand["ki"] == 40).all() and (hand["n_evals"] == 1).all()
    history = pd.read_parquet(out / "history.parquet")
    for _, h in history.groupby(["tuner", "plant", "seed"]):
        assert np.all(np.diff(h["best"].to_numpy()) <= 0)
    # the recorded best-so-far ends at the tuned controller's cost
    rs = runs[runs.tuner == "random-search"].set_index(["plant", "seed"])["cost"]
    last = history[history.tuner == "random-search"].groupby(["plant", "seed"])["best"].last()
    np.testing.assert_allclose(last.sort_index(), rs.sort_index(), rtol=1e-12)


def test_a_case_depends_only_on_its_key():
    a = seeding.tuner_rng(0, 3, "stepper", "itse", "pso").random(4)
    b = seeding.tuner_rng(0, 3, "stepper", "itse", "pso").random(4)
    c = seeding.tuner_rng(0, 4, "stepper", "itse", "pso").random(4)
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c)


PROBE_PLUGIN = '''
import numpy as np
from bench import Tuner, propose

class Probe(Tuner):
    """Evaluates one fixed PI, the nominal hand gains, as hand-pi does (for tests)."""
    name = "probe"
    stochastic = False
    def tune(self, problem, rng):
        return propose(problem, np.array([20.0, 40.0]))
'''


def test_every_tuner_of_a_block_tunes_the_same_perturbed_instance(tmp_path, install_plugin):
    """Common random numbers: two tuners evaluating the same PI get the same cost on a block, that block's instance."""
    from bench.model.contracts import Controller
    from bench.loop.metrics import evaluate_controller

    install_plugin("tunebench_probe", PROBE_PLUGIN, {"tunebench.tuners": {"probe": "tunebench_probe:Probe"}})
    exp = small_experiment(tuners=["hand-pi", "probe"], n_jobs=1)
    runs = pd.read_parquet(run_experiment(exp, tmp_path / "run", quiet=True) / "runs.parquet")
    by_tuner = runs.pivot_table(index=["plant", "seed"], columns="tuner", values="cost")
    np.testing.assert_array_equal(by_tuner["hand-pi"], by_tuner["probe"])
    for (plant, seed), cost in by_tuner["probe"].items():
        inst = exp.instance(plant, seeding.plant_rng(exp.root_seed, seed, plant))
        assert cost == evaluate_controller(inst, Controller("pi", (20.0, 40.0)))["ITSE"]
    assert by_tuner["probe"].groupby("plant").nunique().eq(exp.seeds).all()  # each seed its own instance


def test_a_failing_plugin_becomes_error_rows_and_the_rest_completes(tmp_path, install_plugin):
    install_plugin("tunebench_exploding", FAILING_PLUGIN, {"tunebench.tuners": {"exploding": "tunebench_exploding:Exploding"}})
    exp = small_experiment(tuners=["hand-pi", "exploding"], n_jobs=1)  # in-process: reused loky workers predate the plugin
    runs = pd.read_parquet(run_experiment(exp, tmp_path / "run", quiet=True) / "runs.parquet")
    bad = runs[runs.tuner == "exploding"]
    assert len(bad) == 6 and (bad["status"] == "error").all()
    assert bad["message"].str.contains("RuntimeError: boom").all()
    # the traceback's innermost frames: where in the plugin it raised, and what
    for text in bad["traceback"]:
        assert text.startswith("Traceback (most recent call last):") and text.endswith("RuntimeError: boom")
        assert "in light" in text and 'raise RuntimeError("boom")' in text and "in tune" in text
    assert (runs[runs.tuner == "hand-pi"]["traceback"] == "").all()
    assert (bad["n_evals"] == 1).all()
    assert (runs[runs.tuner == "hand-pi"]["status"] == "ok").all()
    # the work done before the failure is kept: the one candidate it evaluated, with its metrics; it still ranks as failed
    from bench.loop.metrics import evaluate_controller
    from bench.model.contracts import Controller
    from bench.reporting.summary import ranked_cost

    assert (bad["kp"] == 1.0).all() and (bad["ki"] == 1.0).all() and (bad["cost"] == bad["ITSE"]).all()
    for row in bad.itertuples():
        inst = exp.instance(row.plant, seeding.plant_rng(exp.root_seed, row.seed, row.plant))
        assert row.cost == evaluate_controller(inst, Controller("pi", (1.0, 1.0)))["ITSE"] < np.inf
    assert np.isinf(ranked_cost(bad)).all()


FLAKY_PLUGIN = '''
import os

from bench.model.contracts import Tuner

class Flaky(Tuner):
    """A tuner that raises while FLAKY_TUNER_BROKEN is set (for tests)."""
    name = "flaky"
    def tune(self, problem, rng):
        problem.evaluate([[1.0, 1.0]])
        if os.environ.get("FLAKY_TUNER_BROKEN"):
            raise RuntimeError("still broken")
        problem.evaluate([[2.0, 1.0]])
        return problem.result()
'''


def test_retry_errors_runs_the_error_cases_again_and_keeps_their_files(tmp_path, install_plugin, monkeypatch, capsys):
    from bench.cli import main

    install_plugin("tunebench_flaky", FLAKY_PLUGIN, {"tunebench.tuners": {"flaky": "tunebench_flaky:Flaky"}})
    monkeypatch.setenv("FLAKY_TUNER_BROKEN", "1")
    exp = small_experiment(tuners=["hand-pi", "flaky"], plants=["stepper"], seeds=2)
    out = run_experiment(exp, tmp_path / "run", quiet=True)
    first = pd.read_parquet(out / "runs.parquet")
    assert first.set_index("tuner")["status"].groupby(level=0).unique().map(list).to_dict() == {
        "flaky": ["error"],
        "hand-pi": ["ok"],
    }
    run_experiment(exp, out, quiet=True, resume=True)  # a plain resume keeps error rows as they are
    assert pd.read_parquet(out / "runs.parquet").equals(first)
    monkeypatch.delenv("FLAKY_TUNER_BROKEN")  # the plugin is mended
    capsys.readouterr()
    run_experiment(exp, out, quiet=True, resume=True, retry_errors=True)
    assert "2 error case(s) run again" in capsys.readouterr().err
    again = pd.read_parquet(out / "runs.parquet")
    assert (again["status"] == "ok").all() and (again[again.tuner == "flaky"]["n_evals"] == 2).all()
    ok = ["plant", "seed", "kp", "ki", "cost"]
    pd.testing.assert_frame_equal(again[again.tuner == "hand-pi"][ok], first[first.tuner == "hand-pi"][ok])
    kept = sorted((out / "quarantine").iterdir())  # each error case's .json and .npy, and the tables that held them
    rows = [json.loads(p.read_text()) for p in kept if p.suffix == ".json"]
    assert len(kept) == 6 and len(rows) == 2 and {"runs.parquet", "history.parquet"} <= {p.name for p in kept}
    assert pd.read_parquet(out / "quarantine" / "runs.parquet").equals(first)
    assert all(r["row"]["tuner"] == "flaky" and r["row"]["status"] == "error" for r in rows), rows[0].keys()
    assert main(["run", str(out / "config.toml"), "--retry-errors"]) == 2
    assert "--retry-errors runs a run's error cases again: give it with --resume DIR" in capsys.readouterr().err


def test_a_retry_cut_short_leaves_no_table_with_the_old_rows(tmp_path, install_plugin, monkeypatch, capsys):
    from bench.cli import main
    from bench.experiment.runner import missing_cases

    install_plugin("tunebench_flaky", FLAKY_PLUGIN, {"tunebench.tuners": {"flaky": "tunebench_flaky:Flaky"}})
    monkeypatch.setenv("FLAKY_TUNER_BROKEN", "1")
    exp = small_experiment(tuners=["hand-pi", "flaky"], plants=["stepper"], seeds=2)
    out = run_experiment(exp, tmp_path / "run", quiet=True)
    assert len(missing_cases(exp, out / "cases", retry_errors=True)) == 2  # the retry's first step, then it stops
    capsys.readouterr()
    assert main(["report", str(out)]) == 2  # not a report of the error rows the retry set aside
    assert "runs.parquet" in capsys.readouterr().err


BROKEN_PLANT = """
from dataclasses import dataclass

from plants.astrom import AhLag


@dataclass(frozen=True)
class Broken(AhLag):
    \"\"\"ah-lag whose instance raises (for tests).\"\"\"

    name = "broken-lag"

    def instance(self, rng=None):
        raise RuntimeError("no instance today")


@dataclass(frozen=True)
class Nothing(AhLag):
    \"\"\"ah-lag whose instance is None (for tests).\"\"\"

    name = "none-lag"

    def instance(self, rng=None):
        return None
"""
NONE_MESSAGE = (
    "TypeError: plant 'none-lag': instance() returned NoneType, not a PlantInstance (an LTIInstance or a NonlinearInstance)"
)


@pytest.mark.parametrize("plant, constraint, message", [("broken-lag", None, "RuntimeError: no instance today"),
                                                        ("broken-lag", "Ms", "RuntimeError: no instance today"),
                                                        ("none-lag", None, NONE_MESSAGE)])  # fmt: skip
def test_a_plant_that_raises_gives_error_rows_and_the_run_finishes(tmp_path, install_plugin, plant, constraint, message):
    # the experiment's checks, the kernels' warm-up and the references all ask the plant for an instance
    install_plugin("tunebench_broken", BROKEN_PLANT, {"tunebench.plants": {"broken-lag": "tunebench_broken:Broken",
                                                                           "none-lag": "tunebench_broken:Nothing"}})  # fmt: skip
    exp = small_experiment(plants=[plant, "ah-lag:n=2"], seeds=2, constraints={"Ms": 1.6} if constraint else {})
    out = run_experiment(exp, tmp_path / "run", quiet=True)
    runs = pd.read_parquet(out / "runs.parquet")
    broken, fine = runs[runs["plant"] == f"{plant}:n=4"], runs[runs["plant"] == "ah-lag:n=2"]
    assert len(broken) == 4 and (broken["status"] == "error").all()
    assert broken["message"].str.contains(message, regex=False).all()
    assert len(fine) == 4 and (fine["status"] == "ok").all()
    refs = pd.read_parquet(out / "references.parquet").set_index("plant")
    assert refs.loc[f"{plant}:n=4", "message"].eq(message).all()
    assert np.isnan(refs.loc[f"{plant}:n=4", "cost"]).all() and np.isfinite(refs.loc["ah-lag:n=2", "cost"]).all()
    md = build_report(out).with_suffix(".md").read_text()
    assert f"could not be computed on 2 block(s), which have no target: {plant}:n=4: {message}" in md
    assert "robust ITSE" not in md  # failed cases do not make a run robust


def test_an_existing_folder_is_not_overwritten(tmp_path):
    out = run_experiment(small_experiment(seeds=1), tmp_path / "run", quiet=True)
    with pytest.raises(UsageError, match="exists and is not empty"):
        run_experiment(small_experiment(seeds=1), out, quiet=True)
    run_experiment(small_experiment(seeds=1), out, quiet=True, force=True)


def test_resume_runs_only_the_missing_cases(tmp_path):
    exp = small_experiment()
    out = run_experiment(exp, tmp_path / "run", quiet=True)
    full = pd.read_parquet(out / "runs.parquet")
    stored = sorted((out / "cases").glob("*.json"))
    for path in stored[::2]:
        path.unlink()
    run_experiment(exp, out, quiet=True, resume=True)
    pd.testing.assert_frame_equal(without_timing(full), without_timing(pd.read_parquet(out / "runs.parquet")))
    with pytest.raises(UsageError, match="differs"):
        run_experiment(small_experiment(budget=13), out, quiet=True, resume=True)


def test_cases_enumerate_the_whole_experiment():
    exp = small_experiment(objectives=["itse", "iae"])
    keys = [(c.tuner, c.plant, c.objective, c.seed) for c in cases(exp)]
    assert len(keys) == len(set(keys)) == 2 * 2 * 2 * 3


@pytest.mark.parametrize("data, words", [
    ({"budget": 0}, ["budget", "greater than 0"]),
    ({"seeds": -1}, ["seeds"]),
    ({"n_jobs": 0}, ["n_jobs"]),
    ({"colour": "red"}, ["colour", "Extra inputs"]),
    ({"budget": "many"}, ["budget"]),
    ({"objectives": ["mse"]}, ["objectives.0"]),
    ({"rope": 0}, ["rope", "greater than 0"]),
    ({"rope": 1.5}, ["rope", "less than 1"]),
    ({"tuners": [{"name": "pso", "parms": {}}]}, ["tuners.0.parms"]),
])  # fmt: skip
def test_config_errors_name_the_field(data, words):
    assert_one_line_usage_error(parse_experiment, data, words=words)


def test_unknown_names_in_a_config_are_caught_before_any_work():
    with pytest.raises(UsageError, match="unknown tuner 'psoo'; did you mean 'pso'"):
        parse_experiment({"tuners": ["psoo"], "plants": ["stepper"]}).resolved()
    with pytest.raises(UsageError, match="unknown plant"):
        parse_experiment({"tuners": ["pso"], "plants": ["stepperr"]}).resolved()


def test_the_resolved_config_round_trips(tmp_path):
    from bench.experiment.config import read_toml

    exp = small_experiment(tuners=[{"name": "random-search"}, "hand-pi"])
    (tmp_path / "c.toml").write_text(exp.to_toml())
    assert parse_experiment(read_toml(tmp_path / "c.toml")) == exp


def test_tune_reproduces_the_case_of_a_run(tmp_path, capsys):
    import json

    from bench.cli import main

    exp = small_experiment(
        tuners=["random-search"], plants=["stepper:R=9"], seeds=2, perturbed=False
    )  # tune runs the nominal plant
    out = run_experiment(exp, tmp_path / "r", quiet=True)
    row = pd.read_parquet(out / "runs.parquet").query("seed == 1").iloc[0]
    assert main(["tune", "--tuner", "random-search", "--plant", "stepper:R=9", "--seed", "1", "--budget", "12", "--json"]) == 0
    record = json.loads(capsys.readouterr().out)
    assert (record["kp"], record["ki"], record["cost"]) == (row["kp"], row["ki"], row["cost"])


def test_tune_param_reproduces_the_case_of_a_run_with_those_tuner_parameters(tmp_path, capsys):
    import json

    from bench.cli import main

    params = {"n_particles": 6, "boundary": "reflective", "velocity_clamp": 0.25}
    exp = small_experiment(tuners=[{"name": "pso", "params": params}], plants=["ah-fotd:T=1"], seeds=1, budget=30,
                           perturbed=False)  # fmt: skip
    row = pd.read_parquet(run_experiment(exp, tmp_path / "r", quiet=True) / "runs.parquet").iloc[0]
    argv = ["tune", "--tuner", "pso", "--plant", "ah-fotd:T=1", "--budget", "30", "--json"]
    assert main([*argv, "--param", "n_particles=6", "--param", "boundary=reflective", "--param", "velocity_clamp=0.25"]) == 0
    record = json.loads(capsys.readouterr().out)
    assert {k: record["params"][k] for k in params} == params and record["extra"] == {"n_particles": 6, "iterations": 5}
    assert (record["kp"], record["ki"], record["cost"]) == (row["kp"], row["ki"], row["cost"])
    assert main(argv) == 0 and json.loads(capsys.readouterr().out)["cost"] != record["cost"]  # the defaults: another case


def test_runs_carry_margins_for_fixed_pi_on_lti_plants(tmp_path):
    from bench.loop.margins import loop_response, margins
    from bench.model.registry import make_plant

    out = run_experiment(small_experiment(tuners=["hand-pi"], plants=["ah-lag:n=4"], seeds=1), tmp_path / "r", quiet=True)
    row = pd.read_parquet(out / "runs.parquet").iloc[0]
    instance = make_plant("ah-lag:n=4").instance(seeding.plant_rng(0, 0, "ah-lag:n=4"))  # seed 0's plant instance
    expected = margins(instance, row["kp"], row["ki"])
    assert row["phase_margin_deg"] == pytest.approx(expected["phase_margin_deg"])
    assert row["Ms"] == pytest.approx(expected["Ms"])
    # Mt = max |L/(1+L)| and Mks = max |C/(1+L)| on a dense grid of the exact loop (an independent evaluation)
    w = np.logspace(-3, 3, 200001)
    L = loop_response(instance, row["kp"], row["ki"], w)
    assert row["Mt"] == pytest.approx(np.abs(L / (1 + L)).max(), rel=1e-4)
    assert row["Mks"] == pytest.approx(np.abs((row["kp"] + row["ki"] / (1j * w)) / (1 + L)).max(), rel=1e-4)


def test_a_run_in_which_nothing_was_evaluated_still_reports(tmp_path):
    exp = small_experiment(tuners=["simc"], plants=["stepper"], seeds=2)  # not applicable: no dead time
    out = run_experiment(exp, tmp_path / "run", quiet=True)
    runs = pd.read_parquet(out / "runs.parquet")
    assert (runs["status"] == "not-applicable").all() and (runs["n_evals"] == 0).all()
    assert len(pd.read_parquet(out / "history.parquet")) == 0
    assert "not applicable" in build_report(out).with_suffix(".md").read_text().lower()


def test_tuner_parameters_are_type_checked_before_any_work():
    with pytest.raises(UsageError, match="parameter n_particles must be int, got 'x'"):
        small_experiment(tuners=[{"name": "pso", "params": {"n_particles": "x"}}])
    with pytest.raises(UsageError, match="has no parameter 'particles'; valid: n_particles"):
        small_experiment(tuners=[{"name": "pso", "params": {"particles": 3}}])
    assert small_experiment(tuners=[{"name": "pso", "params": {"w": 1}}]).tuners[0].params == {"w": 1}
    # None where the declared range admits it (an unclamped swarm), and only there
    assert make_tuner("pso", velocity_clamp=None).velocity_clamp is None
    with pytest.raises(UsageError, match="parameter n_particles must be int, got None"):
        make_tuner("pso", n_particles=None)


def test_a_run_in_which_every_case_failed_still_reports(tmp_path, install_plugin):
    install_plugin("tunebench_exploding", FAILING_PLUGIN, {"tunebench.tuners": {"exploding": "tunebench_exploding:Exploding"}})
    out = run_experiment(small_experiment(tuners=["exploding"], plants=["stepper"], seeds=2), tmp_path / "run", quiet=True)
    report = build_report(out).with_suffix(".md").read_text()
    assert "RuntimeError: boom" in report
    failures = report[report.index("## Failures") :]
    assert 'raise RuntimeError("boom")' in failures and "in light" in failures


def test_a_case_that_cannot_be_set_up_keeps_its_traceback():
    from bench.experiment.runner import Case, run_case

    row, history = run_case(Case("hand-pi", "no-such-plant", "itse", 0), small_experiment())
    assert row["status"] == "error" and row["message"].startswith("UsageError: unknown plant 'no-such-plant'")
    assert "in make_plant" in row["traceback"] and row["traceback"].endswith(row["message"]) and len(history) == 0


def test_an_error_row_keeps_only_the_last_frames():
    from bench.tuning.run_tuner import traceback_tail

    def deep(n):
        if n == 0:
            raise ValueError("at the bottom")
        deep(n - 1)

    try:
        deep(10)
    except ValueError as exc:
        text = traceback_tail(exc, frames=3)
    assert text.count("\n  File ") == 3 and text.count("in deep") == 3 and "test_an_error_row" not in text
    assert text.endswith('raise ValueError("at the bottom")\nValueError: at the bottom')


def fails():
    raise KeyError("lost")


def test_an_exception_in_a_child_comes_back_with_its_traceback():
    from bench.experiment.isolation import CaseServer, ChildFailure, call_in_child

    server = CaseServer()
    try:
        answers = [call_in_child(fails, timeout=30), server.call(fails, timeout=30)]
    finally:
        server.close()
    for out in answers:
        assert isinstance(out, ChildFailure) and out.message == "KeyError: 'lost'"
        assert "in fails" in out.traceback and out.traceback.endswith("KeyError: 'lost'")


def test_robustness_columns_re_evaluate_on_perturbed_plants(tmp_path):
    exp = small_experiment(tuners=["hand-pi"], plants=["ah-fotd:T=1"], seeds=2, robustness_samples=4)
    runs = pd.read_parquet(run_experiment(exp, tmp_path / "r", quiet=True) / "runs.parquet")
    assert (runs["cost_worst_perturbed"] >= runs["cost_mean_perturbed"]).all()
    # hand gains are fixed; different seeds draw different perturbed plants
    assert runs["cost_mean_perturbed"].nunique() == 2
    assert not np.allclose(runs["cost_mean_perturbed"], runs["cost"], rtol=1e-3)


def test_tune_of_a_failing_tuner_reports_its_traceback(install_plugin, capsys):
    import json

    from bench.cli import main

    install_plugin("tunebench_exploding", FAILING_PLUGIN, {"tunebench.tuners": {"exploding": "tunebench_exploding:Exploding"}})
    assert main(["tune", "--tuner", "exploding", "--plant", "stepper", "--budget", "5", "--json"]) == 1
    record = json.loads(capsys.readouterr().out)
    assert record["message"] == "RuntimeError: boom" and "in light" in record["traceback"]
    assert main(["tune", "--tuner", "exploding", "--plant", "stepper", "--budget", "5"]) == 1
    assert 'raise RuntimeError("boom")' in capsys.readouterr().out


def test_synthetic_rows_have_exactly_the_columns_of_the_runners_rows():
    from bench.experiment.runner import Case, run_case
    from tests.synthetic import case_row

    real, _ = run_case(Case("hand-pi", "stepper", "itse", 0), small_experiment())
    failed, _ = run_case(Case("hand-pi", "no-such-plant", "itse", 0), small_experiment())
    synthetic = case_row("hand-pi", "stepper", 0, "itse", "servo", 1.0, 12)
    assert set(synthetic) == set(real) == set(failed)
    assert {k: type(v) for k, v in synthetic.items() if v is not None} == {k: type(v) for k, v in real.items() if v is not None}


def test_a_gain_at_a_lower_bound_of_zero_is_a_term_switched_off_not_a_box_edge():
    box = (np.array([0.0, 0.0, 0.0, 0.01]), np.array([10.0, 5.0, 4.0, 1.0]))  # kp, ki, kd, tf
    names = ("kp", "ki", "kd", "tf")
    interior = np.array([3.0, 1.0, 0.5, 0.1])
    assert not on_boundary(interior, box) and zero_terms(interior, box, names) == ""
    pure_i = np.array([0.004, 1.0, 0.0, 0.1])  # kp within the tolerance (1e-3 of the width) of 0, no derivative
    assert not on_boundary(pure_i, box) and zero_terms(pure_i, box, names) == "kp,kd"
    assert zero_terms(np.array([0.02, 1.0, 0.5, 0.1]), box, names) == ""  # kp beyond the tolerance
    assert on_boundary(np.array([3.0, 5.0, 0.5, 0.1]), box)  # ki at its upper face
    filter_floor = np.array([3.0, 1.0, 0.5, 0.01])  # tf at a lower bound that is not 0: an edge of the box
    assert on_boundary(filter_floor, box) and zero_terms(filter_floor, box, names) == ""
    assert on_boundary(np.array([0.0, 5.0, 0.0, 0.1]), box) and zero_terms(np.array([0.0, 5.0, 0.0, 0.1]), box, names) == "kp,kd"


def test_an_error_row_says_what_its_case_was_asked_to_meet():
    from bench.experiment.runner import case_row, error_record

    exp = small_experiment(plants=["ah-fotd:T=1"], plant_constraints=True, constraints={"peak_u": 10})
    row = case_row(cases(exp)[0], exp) | error_record("TimeoutError: the case ran out of time")
    assert row["constraints"] == "Ms<=1.4, peak_u<=10" and row["feasible"] is False and row["status"] == "error"
