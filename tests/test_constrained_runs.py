"""Constraints and robust costs through the command line, the config, the runner, the tables and the report."""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest

from bench.experiment import seeding
from bench.cli import main
from bench.experiment.config import parse_experiment
from bench.tuning.constraints import constraint_set
from bench.tuning.problem import Problem
from bench.reporting.report import build_report
from bench.model.registry import make_plant
from bench.tuning.robust import Robust, draw_instances
from bench.experiment.runner import experiment_digest, run_experiment
from bench.experiment.suite import DEFAULT_SUITE


def run(capsys, *argv):
    code = main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


# --------------------------------------------------------------------------- command line


def test_evaluate_reports_each_constraint_value_and_whether_it_holds(capsys):
    code, out, err = run(capsys, "evaluate", "--plant", "ah-fotd:T=1", "--kp", "0.5", "--ki", "0.3",
                         "--constraint", "Ms<=1.4", "--constraint", "peak_u<=0.5", "--json")  # fmt: skip
    assert code == 0 and err == ""
    record = json.loads(out)
    ms, peak = record["constraints"]
    assert ms["constraint"] == "Ms<=1.4" and ms["value"] == pytest.approx(record["Ms"], rel=1e-3) and ms["holds"]
    assert ms["active"] is (1.4 * 0.99 <= ms["value"] <= 1.4) is True  # Ms 1.3955: within 1 % of its bound
    assert peak["constraint"] == "peak_u<=0.5" and peak["value"] == pytest.approx(record["peak_u"]) and not peak["holds"]
    assert peak["active"] is False  # broken, so not active
    assert record["feasible"] is False
    code, out, _ = run(capsys, "evaluate", "--plant", "ah-fotd:T=1", "--kp", "0.5", "--ki", "0.3", "--constraint", "Ms<=1.4",
                       "--constraint", "peak_u<=0.5", "--constraint", "Mks<=2")  # fmt: skip
    assert code == 0 and [line.split() for line in out.splitlines()[-3:]] == [
        ["Ms<=1.4", "1.39547", "holds", "(active)"],
        ["peak_u<=0.5", "0.999609", "VIOLATED"],
        ["Mks<=2", "1", "holds"],
    ]


def test_the_gains_that_tune_and_reference_print_reproduce_their_result_when_typed_back(capsys):
    # the reference under peak_u <= 0.5 has the constraint active; gains cut to 6 digits gave peak_u 0.5 "VIOLATED"
    for argv in (
        ["reference", "--plant", "ah-fotd:T=1", "--constraint", "peak_u<=0.5"],
        ["tune", "--tuner", "pso", "--plant", "ah-fotd:T=1", "--constraint", "Ms<=1.4", "--budget", "400"],
    ):
        code, out, _ = run(capsys, *argv, "--json")
        record = json.loads(out)
        gains = record["controller"] if argv[0] == "tune" else {"kp": record["kp"], "ki": record["ki"]}
        code, out, _ = run(capsys, *argv)
        printed = {k: float(v) for k, v, *_ in (line.split() + [""] for line in out.splitlines()) if k in gains}
        assert code == 0 and printed == gains  # every digit, not a rounding
        code, out, _ = run(capsys, "evaluate", "--plant", "ah-fotd:T=1", "--kp", str(printed["kp"]), "--ki",
                           str(printed["ki"]), "--constraint", argv[-3] if argv[0] == "tune" else argv[-1], "--json")  # fmt: skip
        (item,) = json.loads(out)["constraints"]
        if argv[0] == "tune":  # the swarm's own end point, whatever it is: the same value, to the last bit
            assert item == record["metrics"]["constraints"][0]
        else:  # the reference lies on its active constraint
            assert item["holds"] and item["active"]


def test_evaluate_says_when_its_constraints_are_judged_on_another_window_than_its_metrics(capsys):
    # PI(0.5, 0.5) on e^-s/(s+1) overshoots 4 % after t = 3 s: the 3 s metrics see none, the plant's 24 s window does
    gains = ["--plant", "ah-fotd:T=1", "--kp", "0.5", "--ki", "0.5", "--constraint", "overshoot_pct<=2"]
    code, out, _ = run(capsys, "evaluate", *gains, "--horizon", "3", "--json")
    record = json.loads(out)
    assert code == 0 and record["horizon"] == 3 and record["overshoot_pct"] == 0
    assert record["constraints_window"]["horizon"] == 24 and record["constraints"][0]["value"] == pytest.approx(4.05, abs=0.01)
    code, out, _ = run(capsys, "evaluate", *gains, "--horizon", "3")
    assert code == 0 and "judged on the plant's own window, horizon 24 s" in out.splitlines()[-1]
    code, out, _ = run(capsys, "evaluate", *gains)
    assert code == 0 and "own window" not in out


def test_an_unstable_loop_has_no_margins_and_its_margin_constraint_no_value(capsys):
    # PI(5, 3) on e^-s/(s+1): the loop's crossings give a "gain margin" of 1.59 that it does not have
    code, out, err = run(capsys, "evaluate", "--plant", "ah-fotd:T=1", "--kp", "5", "--ki", "3", "--constraint",
                         "gain_margin>=2", "--json")  # fmt: skip
    record = json.loads(out, parse_constant=lambda c: float(c) if c != "NaN" else pytest.fail("NaN is not JSON"))
    assert code == 0 and err == "" and record["stable"] is False and record["Ms"] == float("inf")
    assert record["gain_margin"] is None and record["phase_margin_deg"] is None
    assert record["feasible"] is False and record["constraints"][0] == {"constraint": "gain_margin>=2", "value": None,
                                                                        "holds": False, "active": False}  # fmt: skip
    code, out, _ = run(capsys, "evaluate", "--plant", "ah-fotd:T=1", "--kp", "5", "--ki", "3", "--constraint", "gain_margin>=2")
    assert code == 0 and [line.split() for line in out.splitlines()][-1] == ["gain_margin>=2", "n/a", "VIOLATED"]
    # a stable loop keeps its margins: PI(0.5, 0.3) crosses -180 deg where atan2(-0.3/w, 0.5) - w - atan(w) = -pi
    import scipy.optimize

    def loop(w):
        return (0.5 - 0.3j / w) * np.exp(-1j * w) / (1 + 1j * w)

    w180 = scipy.optimize.brentq(lambda w: np.arctan2(-0.3 / w, 0.5) - w - np.arctan(w) + np.pi, 0.5, 3.0, xtol=1e-14)
    code, out, _ = run(capsys, "evaluate", "--plant", "ah-fotd:T=1", "--kp", "0.5", "--ki", "0.3", "--json")
    assert json.loads(out)["gain_margin"] == pytest.approx(1 / abs(loop(w180)), rel=1e-6)


# beyond the PI box (and unstable); a pidf with tf below the box's floor
OUTSIDE_THE_BOX = [["--kp", "3.5", "--ki", "1"], ["--controller", "pidf", "--gains", "kp=0.4,ki=0.3,kd=0.1,tf=0.005"]]


@pytest.mark.parametrize("gains", OUTSIDE_THE_BOX)
def test_evaluate_judges_a_controller_outside_the_search_box_under_constraints(capsys, gains):
    code, out, err = run(capsys, "evaluate", "--plant", "ah-fotd:T=1", *gains, "--constraint", "Ms<=2", "--json")
    assert code == 0 and err == ""
    record = json.loads(out)
    (ms,) = record["constraints"]
    assert ms["value"] == pytest.approx(record["Ms"], rel=1e-3) and record["feasible"] is ms["holds"] is (record["Ms"] <= 2)


def test_evaluate_without_constraints_keeps_its_record():
    from bench.cli import build_parser, constraints_from_args

    args = build_parser().parse_args(["evaluate", "--plant", "stepper", "--kp", "1", "--ki", "1"])
    assert constraints_from_args(args, make_plant("stepper")) == ()


def test_tune_with_plant_constraints_uses_the_plants_default_set(capsys):
    code, out, _ = run(capsys, "tune", "--tuner", "hand-pi", "--plant", "stepper", "--plant-constraints", "--json")
    record = json.loads(out)
    assert code == 0 and record["feasible"] is False  # PI(20, 40) asks for 20 A of a 2 A drive
    assert record["metrics"]["constraints"] == [{"constraint": "peak_u<=2", "value": 20.0, "holds": False, "active": False}]


@pytest.mark.parametrize("command", [
    ["evaluate", "--plant", "ah-fotd:T=1", "--kp", "1", "--ki", "1"],
    ["tune", "--tuner", "hand-pi", "--plant", "ah-fotd:T=1"],
    ["run", "--tuners", "hand-pi", "--plants", "ah-fotd:T=1", "--seeds", "1", "--budget", "2"],
])  # fmt: skip
@pytest.mark.parametrize("constraint, fragment", [
    ("Mss<=1.4", "unknown constraint metric 'Mss'"),
    ("Mks<=-2", "must be in (0"),
    ("Ms<=inf", "finite"),
    ("Ms<=0.5", "Ms >= 1"),
    ("gain_margin<=2", "lower bound"),
])  # fmt: skip
def test_bad_constraints_are_one_line_and_exit_2_on_every_command(capsys, tmp_path, command, constraint, fragment):
    extra = ["--out", str(tmp_path / "r")] if command[0] == "run" else []
    code, _, err = run(capsys, *command, *extra, "--constraint", constraint)
    assert code == 2 and fragment in err and err.count("\n") == 1 and not (tmp_path / "r").exists()


def test_a_frequency_constraint_on_a_plant_with_neither_lti_model_nor_linearisation_is_refused(capsys, monkeypatch, tmp_path):
    from plants.grinding import GrindingModel

    monkeypatch.delattr(GrindingModel, "linearised")
    for argv in (["evaluate", "--plant", "grinding", "--kp", "0.1", "--ki", "10"], ["tune", "--tuner", "hand-pi", "--plant", "grinding"],
                 ["run", "--tuners", "hand-pi", "--plants", "grinding", "--seeds", "1", "--out", str(tmp_path / "r")]):  # fmt: skip
        code, _, err = run(capsys, *argv, "--constraint", "Ms<=1.4")
        assert code == 2 and "no LTI model and no linearisation" in err and err.count("\n") == 1, err
    # a study with Ms among its criteria needs the model too: refused before any case, as by tune
    for argv in (["tune", "--tuner", "random-search", "--plant", "grinding", "--budget", "10"],
                 ["run", "--tuners", "random-search", "--plants", "grinding", "--seeds", "1", "--out", str(tmp_path / "r")]):  # fmt: skip
        code, _, err = run(capsys, *argv, "--objectives", "itse,Ms")
        assert code == 2 and "no LTI model and no linearisation" in err and err.count("\n") == 1, err
        assert argv[0] == "tune" or "config field 'objectives' (or --objectives) itse,Ms on plant grinding" in err
    assert not (tmp_path / "r").exists()


def test_a_plant_that_raises_in_evaluate_is_its_traceback_and_one_line_exit_1(capsys, monkeypatch):
    from plants.grinding import GrindingModel

    def broken(self):
        raise RuntimeError("no linearisation today")

    monkeypatch.setattr(GrindingModel, "linearised", broken)
    code, out, err = run(capsys, "evaluate", "--plant", "grinding", "--kp", "0.1", "--ki", "10", "--constraint", "Ms<=1.4")
    assert code == 1 and out == "" and err.startswith("Traceback (most recent call last):")
    assert err.splitlines()[-1] == "tunebench: error: the constraints on plant grinding raised RuntimeError: no linearisation today"  # fmt: skip
    from plants.astrom import AhLag

    def no_instance(self, rng=None):
        raise ValueError("no instance today")  # a plugin's ValueError is its fault, not the user's

    monkeypatch.setattr(AhLag, "instance", no_instance)
    code, out, err = run(capsys, "evaluate", "--plant", "ah-lag:n=2", "--kp", "1", "--ki", "1")
    assert code == 1 and out == "" and "Traceback (most recent call last):" in err
    assert err.splitlines()[-1] == "tunebench: error: plant ah-lag:n=2's instance raised ValueError: no instance today"
    code, _, err = run(capsys, "evaluate", "--plant", "ah-lag:n=2", "--kp", "1", "--ki", "1", "--constraint", "Ms<=x")
    assert code == 2 and err.startswith("tunebench: error: constraint 'Ms<=x'")  # the user's typo first, not the plugin
    code, out, err = run(capsys, "reference", "--plant", "ah-lag:n=2")  # the reference too: a plugin error, not a crash
    assert code == 1 and out == "" and "Traceback (most recent call last):" in err
    assert err.splitlines()[-1] == "tunebench: error: the reference on plant ah-lag:n=2 raised ValueError: no instance today"


def test_a_default_set_that_cannot_be_applied_names_plant_constraints(capsys, monkeypatch, tmp_path):
    from plants.grinding import GrindingModel

    monkeypatch.delattr(GrindingModel, "linearised")  # grinding's default Ms <= 1.4 has no model to be evaluated on
    argv = ["run", "--tuners", "hand-pi", "--plants", "grinding", "--seeds", "1", "--out", str(tmp_path / "r")]
    origin = (
        "tunebench: error: config field 'plant_constraints' (or --plant-constraints: the plant's default set) on plant grinding:"
    )
    code, _, err = run(capsys, *argv, "--plant-constraints")
    assert code == 2 and err.startswith(origin), err
    code, _, err = run(capsys, *argv, "--plant-constraints", "--constraint", "peak_u<=5")  # Ms, the default set's, fails
    assert code == 2 and err.startswith(origin), err


def test_a_linearisation_that_raises_is_the_plugins_fault_not_a_usage_error(monkeypatch):
    from plants.grinding import GrindingModel

    def broken(self):
        raise RuntimeError("no model today")

    monkeypatch.setattr(GrindingModel, "linearised", broken)  # its cases record the fault as error rows
    exp = parse_experiment({"plants": ["grinding"], "tuners": ["hand-pi"], "seeds": 1, "plant_constraints": True}).resolved()
    assert exp.constraints_for("grinding")


def zero_division(self):
    return {"Ms": 1.4 / 0.0}


def nan_linearisation(self):
    return np.full((2, 2), np.nan), np.ones((2, 1)), np.ones((1, 2))


@pytest.mark.parametrize("fault", ["default_constraints", "malformed default set", "linearised"])
def test_a_plant_plugin_whose_constraints_or_linearisation_break_is_at_fault_not_the_user(capsys, monkeypatch, tmp_path, fault):
    # a default set that raises (a property dividing by a parameter) or does not parse, or a linearisation with NaN
    # entries: evaluate
    # prints the traceback and one line and exits 1; a run records the plant's cases as error rows and runs the others
    from plants.grinding import Grinding, GrindingModel

    if fault == "default_constraints":
        monkeypatch.setattr(Grinding, "default_constraints", property(zero_division))
        flags, raised = ["--plant-constraints"], "ZeroDivisionError: float division by zero"
    elif fault == "malformed default set":
        monkeypatch.setattr(Grinding, "default_constraints", {"ms": 1.4})
        flags, raised = ["--plant-constraints"], "PluginError: plant 'grinding': its default_constraints {'ms': 1.4}: unknown"
    else:
        monkeypatch.setattr(GrindingModel, "linearised", nan_linearisation)
        flags, raised = ["--constraint", "Ms<=1.4"], "PluginError: plant grinding: its model's linearised() is not a valid"
    code, out, err = run(capsys, "evaluate", "--plant", "grinding", "--kp", "0.1", "--ki", "10", *flags)
    assert code == 1 and out == "" and err.startswith("Traceback (most recent call last):")
    last = err.splitlines()[-1]
    assert last.startswith("tunebench: error: ") and raised.split(": ", 1)[1] in last, last
    code, _, err = run(capsys, "run", "--tuners", "hand-pi", "--plants", "grinding,ah-fotd:T=1", "--seeds", "1", "--budget", "5",
                       "--n-jobs", "1", "--out", str(tmp_path / "r"), "--quiet", *flags)  # fmt: skip
    assert code == 0, err
    rows = pd.read_parquet(tmp_path / "r" / "runs.parquet").set_index("plant")
    assert rows.loc["grinding", "status"] == "error" and raised in rows.loc["grinding", "message"]
    assert rows.loc["ah-fotd:T=1", "status"] == "ok"
    refs = pd.read_parquet(tmp_path / "r" / "references.parquet").set_index("plant")
    assert np.isnan(refs.loc["grinding", "cost"]) and np.isfinite(refs.loc["ah-fotd:T=1", "cost"])


def test_a_default_set_that_cannot_be_applied_on_evaluate_or_tune_names_plant_constraints(capsys, monkeypatch):
    from plants.astrom import AhFotd

    monkeypatch.setattr(AhFotd, "default_constraints", {"overshoot_pct": 5.0})
    for command in (["evaluate", "--kp", "0.5", "--ki", "0.3"], ["tune", "--tuner", "hand-pi"]):
        code, _, err = run(capsys, *command, "--plant", "ah-fotd:T=1", "--scenario", "load", "--plant-constraints")
        assert code == 2 and err == ("tunebench: error: --plant-constraints (the plant's default set) on plant ah-fotd:T=1: "
                                     "constraint overshoot_pct is defined on the servo step; the load scenario has none\n"), err  # fmt: skip
        code, _, err = run(capsys, *command, "--plant", "ah-fotd:T=1", "--scenario", "load", "--constraint", "undershoot_pct<=5")
        assert code == 2 and err.startswith("tunebench: error: --constraint on plant ah-fotd:T=1: constraint undershoot_pct"), err


def test_a_constraint_flag_that_cannot_be_applied_is_named_as_the_users_not_the_default_sets(capsys, tmp_path):
    argv = ["run", "--tuners", "hand-pi", "--plants", "ah-fotd:T=1", "--seeds", "1", "--scenario", "load",
            "--constraint", "overshoot_pct<=5", "--out", str(tmp_path / "r")]  # fmt: skip
    code, _, err = run(capsys, *argv)  # the default experiment also sets plant_constraints (Ms <= 1.4 applies)
    assert code == 2 and err == ("tunebench: error: config field 'constraints' (or --constraint) on plant ah-fotd:T=1: "
                                 "constraint overshoot_pct is defined on the servo step; the load scenario has none\n")  # fmt: skip


# --------------------------------------------------------------------------- config


def test_config_constraints_table_defaults_and_flags():
    exp = parse_experiment({"plants": ["stepper", "ah-lag:n=4"], "plant_constraints": True, "constraints": {"Mks": 3}}).resolved()
    assert exp.constraints_for("stepper") == constraint_set(["peak_u<=2", "Mks<=3"])
    assert exp.constraints_for("ah-lag:n=4") == constraint_set(["Ms<=1.4", "Mks<=3"])
    override = parse_experiment({"plants": ["ah-lag:n=4"], "plant_constraints": True, "constraints": {"Ms": 1.6}}).resolved()
    assert override.constraints_for("ah-lag:n=4") == constraint_set(["Ms<=1.6"])
    assert parse_experiment({"plants": ["ah-lag:n=4"]}).resolved().constraints_for("ah-lag:n=4") == ()


@pytest.mark.parametrize("data, fragment", [
    ({"constraints": {"Ms": "1.4"}}, "constraints.Ms"),
    ({"constraints": {"Ms": True}}, "constraints.Ms"),
    ({"constraints": {"Ms": 0.2}}, "Ms >= 1"),
    ({"constraints": {"bogus": 1.0}}, "unknown constraint metric 'bogus'"),
    ({"constraints": {"Ms": float("nan")}}, "finite"),
    ({"robust": {"samples": 0}}, "robust.samples"),
    ({"robust": 8}, "config field 'robust': Input should be a table (got 8)"),
    ({"tuners": [8]}, "config field 'tuners.0': Input should be a tuner name or a table (got 8)"),
    ({"robust": {"samples": 4, "aggregate": "median"}}, "unknown robust aggregate"),
    ({"robust": {"samples": 4, "aggregate": "cvar:1.5"}}, "ALPHA must be a number in (0, 1]"),
    ({"robust": {"samples": 4, "aggregate": "cvar: 0.5"}}, "ALPHA must be a number in (0, 1]"),  # stored as written
    ({"robust": {"samples": 4, "aggregate": "cvar:0.5 "}}, "ALPHA must be a number"),
    ({"robust": {"samples": 4, "aggregate": "cvar:\uff10.\uff15"}}, "ALPHA must be a number"),
    ({"robust": {"samples": 4, "aggregate": "cvar:0_5"}}, "ALPHA must be a number"),
    ({"plants": ["ah-fotd:T=1"], "scenario": "load", "constraints": {"overshoot_pct": 10.0}}, "servo step"),
])  # fmt: skip
def test_bad_constraint_config_is_one_line(data, fragment):
    from bench.model.errors import UsageError

    with pytest.raises(UsageError) as info:
        parse_experiment(data).resolved()
    assert fragment in str(info.value) and "\n" not in str(info.value)


@pytest.mark.parametrize("flags", [[], ["--constraint", "peak_u<=2"]])
def test_a_malformed_constraints_table_is_refused_with_or_without_constraint_flags(capsys, tmp_path, flags):
    config = tmp_path / "c.toml"
    config.write_text('plants = ["ah-fotd:T=1"]\ntuners = ["hand-pi"]\nseeds = 1\nconstraints = "Ms<=1.4"\n')
    code, _, err = run(capsys, "run", str(config), "--out", str(tmp_path / "r"), *flags)
    assert code == 2 and "constraints" in err and err.count("\n") == 1 and not (tmp_path / "r").exists()


def test_digest_of_an_unconstrained_experiment_is_unchanged_and_constraints_change_it():
    import hashlib

    from bench.experiment.runner import EXECUTION_FIELDS

    exp = parse_experiment({"plants": ["stepper"]}).resolved()
    old = {k: v for k, v in exp.model_dump(mode="json", exclude=EXECUTION_FIELDS).items()
           if k not in ("constraints", "plant_constraints", "robust", "first_seed", "controllers")}  # fmt: skip
    assert experiment_digest(exp) == hashlib.sha256(json.dumps(old, sort_keys=True).encode()).hexdigest()
    constrained = parse_experiment({"plants": ["stepper"], "constraints": {"peak_u": 2.0}}).resolved()
    robust = parse_experiment({"plants": ["stepper"], "robust": {"samples": 2}}).resolved()
    assert len({experiment_digest(exp), experiment_digest(constrained), experiment_digest(robust)}) == 3
    again = parse_experiment(json.loads(json.dumps(constrained.model_dump(mode="json")))).resolved()
    assert experiment_digest(again) == experiment_digest(constrained)


def test_a_derived_case_timeout_is_capped_so_the_run_folder_config_resumes():
    from bench.experiment.config import MAX_CASE_TIMEOUT

    exp = parse_experiment({"plants": ["ah-fotd:T=1"], "tuners": ["hand-pi"], "budget": 2000,
                            "robust": {"samples": 2000}}).resolved()  # fmt: skip
    assert exp.case_timeout == MAX_CASE_TIMEOUT  # 60 s + 0.25 s x 4e6 evaluations would be 1,000,060 s
    assert parse_experiment(json.loads(json.dumps(exp.model_dump(mode="json")))).resolved().case_timeout == MAX_CASE_TIMEOUT


def test_every_suite_plant_has_a_valid_applicable_default_set_and_the_default_experiment_uses_them():
    from bench.experiment.config import default_experiment_data
    from bench.tuning.constraints import check_applicable

    for spec in DEFAULT_SUITE:
        plant = make_plant(spec)
        constraints = constraint_set(plant.default_constraints)
        assert constraints, spec
        check_applicable(constraints, plant.instance(), "servo")
    assert default_experiment_data()["plant_constraints"] is True


def test_the_unconstrained_config_is_the_default_experiment_without_constraints():
    import tomllib
    from importlib import resources

    from bench.experiment.config import default_experiment_data

    free = tomllib.loads(resources.files("bench.experiment").joinpath("unconstrained_experiment.toml").read_text())
    default = default_experiment_data()
    assert free.pop("plant_constraints") is False and default.pop("plant_constraints") is True
    assert {k: v for k, v in free.items() if k != "name"} == {k: v for k, v in default.items() if k != "name"}


# --------------------------------------------------------------------------- runner, tables, report


@pytest.fixture(scope="module")
def constrained_run(tmp_path_factory):
    exp = parse_experiment({"name": "c", "tuners": ["random-search", "simc", "hand-pi", "nelder-mead"], "plants": ["ah-fotd:T=1"],
                            "seeds": 2, "budget": 30, "n_jobs": 1, "plant_constraints": True}).resolved()  # fmt: skip
    out = run_experiment(exp, tmp_path_factory.mktemp("constrained") / "run", quiet=True)
    return exp, out


def test_rows_carry_feasibility_judged_independently(constrained_run):
    exp, out = constrained_run
    runs = pd.read_parquet(out / "runs.parquet")
    assert set(runs["constraints"]) == {"Ms<=1.4"}
    for _, row in runs.iterrows():
        inst = exp.instance(row["plant"], seeding.plant_rng(exp.root_seed, int(row["seed"]), row["plant"]))
        judged = Problem(inst, budget=1, constraints=["Ms<=1.4"]).evaluate_full([[row["kp"], row["ki"]]])
        assert bool(row["feasible"]) == bool(judged.feasible[0])
        assert json.loads(row["constraint_values"]) == {"Ms<=1.4": float(judged.values[0, 0])}
        assert row["feasible"] == (row["Ms"] <= 1.4)  # the margins column, computed on its own grid, agrees
        assert (row["active_constraints"] == "Ms") == (abs(row["Ms"] - 1.4) <= 0.014)
    assert not runs.loc[runs["tuner"] == "hand-pi", "feasible"].any()  # PI(0.5, 0.5): Ms 1.64 (nominal) is evaluated as it is


def test_feasibility_table_and_report_section(constrained_run):
    from bench.reporting.summary import feasibility_table

    _, out = constrained_run
    runs = pd.read_parquet(out / "runs.parquet")
    table = feasibility_table(runs)
    rates = dict(zip(table["tuner"], table["feasible_rate"]))
    expected = runs.groupby("tuner")["feasible"].mean()
    assert rates == pytest.approx(expected.to_dict())
    report = build_report(out).with_suffix(".md").read_text()
    assert "## Constraints (ITSE, servo)" in report and "| ah-fotd:T=1 | hand-pi | Ms<=1.4 | 0% |" in report
    rules = report[report.index("Rules (tuners that propose") :].split("\n")[0]
    assert "simc on ah-fotd:T=1 (100% of runs infeasible)" in rules and "random-search" not in rules  # SIMC: Ms 1.59
    assert "fixed PI inside the plant's PI box that meets the block's constraints" in report  # the references' section
    summary = pd.read_csv(out / "summary.csv")
    assert "feasible_rate" in summary
    # the report's summary shows the feasible share beside the success rate: SIMC's loops are stable, not feasible
    head = next(line for line in report.splitlines() if line.startswith("| plant | tuner | ITSE median [IQR]"))
    assert "| success | feasible |" in head
    simc = next(line for line in report.splitlines() if line.startswith("| ah-fotd:T=1 | simc | "))
    assert simc.split(" | ")[head.split(" | ").index("success")] == "100%"
    assert simc.split(" | ")[head.split(" | ").index("feasible")] == "0%"
    assert "drawn with its own values, where the tables count its cost as inf" in report  # the figures' captions
    assert "The median is over the runs' own costs, feasible or not" in report  # the step responses' caption


def test_a_controller_that_breaks_a_constraint_counts_as_inf_in_every_summary(constrained_run, capsys):
    from bench.cli import print_run_summary

    _, out = constrained_run
    runs = pd.read_parquet(out / "runs.parquet").set_index(["tuner", "seed"])
    # SIMC's ITSE is below Nelder-Mead's, but SIMC breaks Ms <= 1.4 (Ms 1.59) where Nelder-Mead meets it
    assert not runs.loc["simc", "feasible"].any() and runs.loc["nelder-mead", "feasible"].all()
    assert runs.loc["simc", "ITSE"].max() < runs.loc["nelder-mead", "ITSE"].min()
    build_report(out)
    summary = pd.read_csv(out / "summary.csv").set_index("tuner")
    assert np.isinf(summary.loc[["simc", "hand-pi"], "ITSE.median"]).all()
    assert summary.loc["nelder-mead", "ITSE.median"] == pytest.approx(runs.loc["nelder-mead", "ITSE"].median(), rel=1e-12)
    assert summary.loc["simc", "IAE.median"] == pytest.approx(runs.loc["simc", "IAE"].median(), rel=1e-12)  # its own metric
    bold = [line.split(" & ")[1] for line in (out / "summary.tex").read_text().splitlines() if "textbf" in line]
    assert bold == ["nelder-mead"] and "robust" not in (out / "summary.tex").read_text()
    print_run_summary(out)
    printed = capsys.readouterr().out
    assert "a controller that breaks a constraint counts as inf" in printed
    medians = dict(line.split() for line in printed.splitlines()[3:7])
    assert medians["simc"] == medians["hand-pi"] == "inf" and float(medians["nelder-mead"]) == pytest.approx(
        runs.loc["nelder-mead", "ITSE"].median(), rel=1e-3)  # fmt: skip


def test_every_verdict_and_ranking_under_constraints_says_how_many_runs_ended_feasible(constrained_run):
    from bench.reporting import stats

    _, out = constrained_run
    build_report(out)
    runs = pd.read_parquet(out / "runs.parquet")
    counted = {t: (int(g["feasible"].sum()), len(g)) for t, g in runs.groupby("tuner")}  # every run here ended ok
    assert counted["simc"] == (0, 2) and counted["nelder-mead"] == (2, 2)
    records = json.loads((out / "stats" / "verdicts.json").read_text())
    assert len(records) == 8  # ITSE, ISE, IAE and ITAE, over all plants and on the one plant
    for e in records:
        assert {r["tuner"]: (r["n_feasible"], r["n_runs"]) for r in e["ranking"]} == counted
        assert all(r["n_infeasible"] == r["n_runs"] - r["n_feasible"] for r in e["ranking"])  # stable loops, every one
        words = stats.verdict(e)
        assert "hand-pi 0 of 2 (2 break a constraint)" in words and "simc 0 of 2 (2 break a constraint)" in words
        assert "nelder-mead" not in words.split("Feasible runs: ")[1].split(".")[0]  # feasible in every run
        rule = "counts as cost inf too" if e["metric"] == "ITSE" else f"is ranked by its own {e['metric']}"
        assert f"Failed and unstable runs count as inf, and a controller that breaks a constraint {rule}." in words
    # the ISE verdict ranks first a controller that breaks the constraint in every run, and says so
    ise = next(e for e in records if e["metric"] == "ISE" and e["scope"] == "ah-fotd:T=1")
    first = ise["ranking"][0]["tuner"]
    assert counted[first][0] == 0 and stats.verdict(ise).startswith(first) and f"{first} 0 of 2" in stats.verdict(ise)
    ranks = pd.read_csv(out / "stats" / "mean_ranks.csv")
    assert (ranks["n_feasible"] == ranks["tuner"].map(lambda t: counted[t][0])).all()
    report = (out / "report.md").read_text()
    assert "| plants with median inf | feasible runs |" in report and "| simc | " in report
    tex = (out / "summary.tex").read_text()
    assert " & success & feasible \\\\" in tex and " & simc & " in tex
    simc = next(line for line in tex.splitlines() if " & simc & " in line)
    assert simc.rstrip(" \\").endswith("100\\% & 0\\%")  # stable in every run, feasible in none


def test_unconstrained_tables_say_feasible_means_stable(tmp_path):
    from bench.reporting.summary import feasibility_table

    exp = parse_experiment(
        {"name": "u", "tuners": ["hand-pi"], "plants": ["stepper"], "seeds": 1, "budget": 2, "n_jobs": 1}
    ).resolved()
    runs = pd.read_parquet(run_experiment(exp, tmp_path / "u", quiet=True) / "runs.parquet")
    assert runs["constraints"].tolist() == [""] and runs["feasible"].tolist() == runs["stable"].tolist()
    assert feasibility_table(runs).empty


# --------------------------------------------------------------------------- robust cost


def test_robust_aggregates():
    v = np.array([[1.0, 5.0], [4.0, 2.0], [3.0, np.inf], [2.0, 1.0]])
    np.testing.assert_allclose(Robust(4, "mean").reduce(v), [2.5, np.inf])
    np.testing.assert_allclose(Robust(4, "max").reduce(v), [4.0, np.inf])
    np.testing.assert_allclose(Robust(4, "cvar:0.5").reduce(v), [3.5, np.inf])
    np.testing.assert_allclose(Robust(4, "cvar:0.25").reduce(v), Robust(4, "max").reduce(v))
    np.testing.assert_allclose(Robust(4, "cvar:1").reduce(v), Robust(4, "mean").reduce(v))
    np.testing.assert_allclose(Robust(4, "max").reduce(v, larger_is_worse=False), [1.0, 1.0])  # a margin's worst is its least
    assert np.isnan(Robust(2, "cvar:0.5").reduce(np.array([[np.nan], [1.0]])))[0]
    # a fractional tail: ALPHA K = 1.2 weighs the worst by 1 and the second worst by 0.2
    np.testing.assert_allclose(Robust(4, "cvar:0.3").reduce(v), [(4 + 0.2 * 3) / 1.2, np.inf])
    np.testing.assert_allclose(Robust(4, "cvar:0.1").reduce(v), Robust(4, "max").reduce(v))  # ALPHA K < 1: the worst
    for tiny in ("1e-12", "5e-324"):  # the worst exactly, however small ALPHA K
        np.testing.assert_array_equal(Robust(4, f"cvar:{tiny}").reduce(v + 0.7), Robust(4, "max").reduce(v + 0.7))


@pytest.mark.parametrize("alpha", [0.05, 0.1, 0.25, 0.3, 0.5, 0.7, 0.99, 1.0])
def test_cvar_is_rockafellar_uryasevs_minimum(alpha):
    # CVaR_ALPHA = min over t of t + mean((v - t)+) / ALPHA, the minimum at one of the values (Rockafellar-Uryasev)
    v = np.random.default_rng(1).lognormal(size=(10, 6))
    expected = [min(t + np.maximum(col - t, 0).mean() / alpha for t in col) for col in v.T]
    np.testing.assert_allclose(Robust(10, f"cvar:{alpha}").reduce(v), expected, rtol=1e-12)


def test_a_margins_mean_is_harmonic_so_an_infinite_margin_counts_without_making_it_infinite():
    # a margin (larger is better) infinite on an instance without a crossover: its reciprocal is 0
    m = np.array(
        [[np.inf, np.inf, 2.0, -5.0], [0.5, np.inf, np.inf, 3.0], [3.0, np.inf, np.inf, 3.0], [3.0, np.inf, np.inf, 3.0]]
    )
    np.testing.assert_allclose(Robust(4, "mean").reduce(m, larger_is_worse=False), [4 / (2 + 2 / 3), np.inf, 8.0, -5.0])
    np.testing.assert_allclose(Robust(4, "cvar:0.5").reduce(m, larger_is_worse=False), [2 / (2 + 1 / 3), np.inf, 4.0, -5.0])
    np.testing.assert_array_equal(Robust(4, "max").reduce(m, larger_is_worse=False), [0.5, np.inf, 2.0, -5.0])
    assert np.isnan(Robust(2, "mean").reduce(np.array([[np.inf], [np.nan]]), larger_is_worse=False))[0]


@pytest.mark.parametrize("aggregate", ["mean", "cvar:0.25", "cvar:0.3", "cvar:0.5", "max"])
def test_a_robust_margin_never_falls_when_one_instances_margin_grows(aggregate):
    # with infinite margins (no crossover) and margins at or below 0 among the values
    rng = np.random.default_rng(0)
    robust = Robust(8, aggregate)
    v = rng.choice([np.inf, -1.0, 0.0, 0.5, 1.0, 2.0, 3.0, 10.0], size=(8, 2000))
    grown = v.copy()
    k = rng.integers(8, size=2000)
    grown[k, np.arange(2000)] += rng.choice([0.5, 3.0, np.inf], size=2000)
    assert np.all(robust.reduce(grown, larger_is_worse=False) >= robust.reduce(v, larger_is_worse=False))


def test_a_robust_mean_gain_margin_is_the_harmonic_mean_of_the_instances_margins():
    # a PI on a second-order lag: on some instances the phase never reaches -180 degrees (gain margin inf)
    plant, constraints = make_plant("ah-lag:n=2"), ["gain_margin>=3"]
    robust = Robust(8, "mean")
    instances = draw_instances(plant, robust, np.random.default_rng(0))
    x = np.array([[2.9676, 6.3074]])
    each = np.array([Problem(inst, budget=1, constraints=constraints).evaluate_full(x).values[0, 0] for inst in instances])
    assert np.isinf(each).any() and (each < 3).any() and np.isfinite(each).sum() >= 2
    ev = Problem(plant.instance(), budget=1, constraints=constraints, robust=robust, instances=instances).evaluate_full(x)
    assert ev.values[0, 0] == pytest.approx(len(each) / np.sum(1 / each), rel=1e-12)  # 1/inf = 0


def test_robust_max_equals_the_worst_of_k_separate_evaluations_and_counts_candidates_once():
    plant = make_plant("ah-fotd:T=1")
    robust = Robust(5, "max")
    instances = draw_instances(plant, robust, seeding.robust_rng(0, 3, plant.spec))
    again = draw_instances(plant, robust, seeding.robust_rng(0, 3, plant.spec))
    assert all(np.array_equal(a.A, b.A) and a.delay == b.delay for a, b in zip(instances, again))  # common random numbers
    X = np.array([[0.3, 0.3], [0.5, 0.4], [0.6, 0.2]])
    p = Problem(plant.instance(), budget=3, constraints=["Ms<=1.6", "phase_margin_deg>=45"], robust=robust, instances=instances)
    ev = p.evaluate_full(X)
    assert p.n_evals == 3
    separate = [Problem(inst, budget=3, constraints=["Ms<=1.6", "phase_margin_deg>=45"]).evaluate_full(X) for inst in instances]
    np.testing.assert_array_equal(ev.cost, np.max([s.cost for s in separate], axis=0))
    np.testing.assert_array_equal(ev.values[:, 0], np.max([s.values[:, 0] for s in separate], axis=0))
    np.testing.assert_array_equal(ev.values[:, 1], np.min([s.values[:, 1] for s in separate], axis=0))


def test_robust_run_rows_hold_the_worst_case_of_each_tuned_controller(tmp_path):
    exp = parse_experiment({"name": "r", "tuners": ["random-search", "simc"], "plants": ["ah-fotd:T=1"], "seeds": 2, "budget": 10,
                            "n_jobs": 1, "robust": {"samples": 3, "aggregate": "max"}}).resolved()  # fmt: skip
    runs = pd.read_parquet(run_experiment(exp, tmp_path / "r", quiet=True) / "runs.parquet")
    plant = make_plant("ah-fotd:T=1")
    for _, row in runs.iterrows():
        instances = draw_instances(plant, exp.robust_cost(), seeding.robust_rng(exp.root_seed, int(row["seed"]), row["plant"]))
        worst = max(Problem(inst, budget=1).evaluate([[row["kp"], row["ki"]]])[0] for inst in instances)
        assert row["robust_cost"] == worst and row["cost"] == worst  # the cost the statistics rank is the robust one


def test_evaluate_on_a_runs_block_gives_its_rows_robust_cost_and_constraints_and_each_instance_alone(capsys, tmp_path):
    exp = parse_experiment({"name": "r", "tuners": ["random-search", "simc"], "plants": ["ah-fotd:T=1"], "seeds": 2,
                            "budget": 10, "n_jobs": 1, "constraints": {"Ms": 1.6},
                            "robust": {"samples": 3, "aggregate": "max"}}).resolved()  # fmt: skip
    out = run_experiment(exp, tmp_path / "r", quiet=True)
    runs = pd.read_parquet(out / "runs.parquet")
    assert set(runs["feasible"]) == {True, False}  # the rows judged both ways
    plant = make_plant("ah-fotd:T=1")
    for row in runs.itertuples():
        block = ["evaluate", "--plant", row.plant, "--kp", repr(row.kp), "--ki", repr(row.ki), "--experiment", str(out),
                 "--seed", str(row.seed), "--json"]  # fmt: skip
        code, text, err = run(capsys, *block)
        assert code == 0, err
        record = json.loads(text)
        # what the run stored for the case: its robust cost, its aggregated constraint values, its feasibility
        assert record["robust"] == {"samples": 3, "aggregate": "max", "cost": {"itse": row.cost}}
        assert {c["constraint"]: c["value"] for c in record["constraints"]} == json.loads(row.constraint_values)
        assert record["feasible"] == row.feasible and record["ITSE"] == row.ITSE  # ITSE: the block's own instance
        assert record["block"] == {"experiment": "r", "seed": row.seed, "instance": None, "perturbed": True}
        # each of the K instances alone, as a plain evaluate of that instance: the robust values are their worst
        alone = []
        for k in range(3):
            code, text, err = run(capsys, *block, "--instance", str(k))
            assert code == 0, err
            alone.append(json.loads(text))
        instances = draw_instances(plant, exp.robust_cost(), seeding.robust_rng(exp.root_seed, row.seed, row.plant))
        for k, one in enumerate(alone):
            mine = Problem(instances[k], budget=1).evaluate([[row.kp, row.ki]])[0]
            assert one["ITSE"] == pytest.approx(mine, rel=1e-12) and "robust" not in one
        assert max(one["ITSE"] for one in alone) == row.cost
        assert max(one["constraints"][0]["value"] for one in alone) == json.loads(row.constraint_values)["Ms<=1.6"]
        # and the case run again reproduces its whole row, robust cost and constraint values included
        code, text, err = run(
            capsys, "case", str(out), "--tuner", row.tuner, "--plant", row.plant, "--seed", str(row.seed), "--json"
        )
        assert code == 0 and json.loads(text)["stored"] == "same", err
    # a config file gives the same block as the run folder it made
    config = tmp_path / "r.toml"
    config.write_text((out / "config.toml").read_text())
    row = runs.iloc[0]
    argv = ["evaluate", "--plant", row["plant"], "--kp", repr(float(row["kp"])), "--ki", repr(float(row["ki"])), "--seed",
            str(row["seed"]), "--json", "--experiment"]  # fmt: skip
    assert json.loads(run(capsys, *argv, str(config))[1]) == json.loads(run(capsys, *argv, str(out))[1])
    code, text, _ = run(capsys, *argv[:-2], "--experiment", str(out))  # the text form names the aggregate and the block
    assert code == 0 and "robust ITSE (max over 3 instances)" in text and "(block seed" in text
    assert "(the constraints below: each value the max over 3 instances)" in text


def test_evaluate_on_a_block_of_a_config_takes_the_smallest_margin_of_its_instances(capsys, tmp_path):
    config = tmp_path / "m.toml"
    config.write_text('plants = ["ah-sotd:T=1"]\nseeds = 3\nfirst_seed = 4\nconstraints = { phase_margin_deg = 45.0 }\n'
                      'robust = { samples = 4, aggregate = "max" }\n')  # fmt: skip
    argv = [
        "evaluate",
        "--plant",
        "ah-sotd:T=1",
        "--kp",
        "0.6",
        "--ki",
        "0.4",
        "--experiment",
        str(config),
        "--seed",
        "5",
        "--json",
    ]
    block = json.loads(run(capsys, *argv)[1])
    alone = [json.loads(run(capsys, *argv, "--instance", str(k))[1]) for k in range(4)]
    margins = [one["phase_margin_deg"] for one in alone]
    assert len(set(margins)) == 4 and block["constraints"][0]["value"] == min(margins)  # a margin's worst is its smallest
    assert block["robust"]["cost"]["itse"] == max(one["ITSE"] for one in alone)
    assert block["phase_margin_deg"] not in margins  # the block's own instance is not one of the K
    code, _, err = run(capsys, *argv, "--instance", "4")
    assert code == 2 and "--instance 4: the robust cost of experiment 'default' has instances 0-3" in err


def test_evaluate_on_a_block_of_an_unconstrained_experiment_says_feasible_as_its_rows_do(capsys):
    argv = ["evaluate", "--plant", "stepper", "--kp", "20", "--ki", "40", "--json"]
    plain = json.loads(run(capsys, *argv)[1])
    block = json.loads(run(capsys, *argv, "--experiment", "unconstrained", "--seed", "0")[1])
    assert "feasible" not in plain and block["feasible"] is block["stable"] is True and block["constraints"] == []
    assert "robust" not in block and block["ITSE"] != plain["ITSE"]  # the perturbed instance of seed 0


def worst_over(instances, X, constraints):
    """(cost, feasible) of candidates ``X`` as the worst case over ``instances``, each judged by its own Problem."""
    separate = [Problem(inst, budget=len(X), constraints=constraints).evaluate_full(X) for inst in instances]
    return np.max([e.cost for e in separate], axis=0), np.all([e.feasible for e in separate], axis=0)


@pytest.mark.slow
def test_a_robust_blocks_reference_is_the_best_fixed_pi_of_the_robust_problem(tmp_path):
    from bench.experiment import reference

    exp = parse_experiment({"name": "r", "tuners": ["nelder-mead", "simc"], "plants": ["ah-fotd:T=1"], "seeds": 2,
                            "budget": 100, "n_jobs": 1, "plant_constraints": True,
                            "robust": {"samples": 3, "aggregate": "max"}}).resolved()  # fmt: skip
    out = run_experiment(exp, tmp_path / "r", quiet=True)
    runs, refs = pd.read_parquet(out / "runs.parquet"), pd.read_parquet(out / "references.parquet")
    plant, constraints = make_plant("ah-fotd:T=1"), ["Ms<=1.4"]
    lo, hi = plant.instance().bounds
    kp, ki = (g.ravel() for g in np.meshgrid(np.linspace(lo[0], hi[0], 41), np.linspace(lo[1], hi[1], 41)))
    for ref in refs.itertuples():
        instances = draw_instances(plant, exp.robust_cost(), seeding.robust_rng(exp.root_seed, ref.seed, ref.plant))
        # its gains' worst case over the K instances, each simulated on its own, is its cost, and it is feasible on each
        cost, feasible = worst_over(instances, np.array([[ref.kp, ref.ki]]), constraints)
        assert feasible[0] and cost[0] == pytest.approx(ref.cost, rel=1e-12)
        # no feasible point of an independent grid has a lower worst case
        grid_cost, grid_feasible = worst_over(instances, np.c_[kp, ki], constraints)
        assert grid_feasible.any() and ref.cost <= grid_cost[grid_feasible].min()
        # the robust target is not the block instance's own: the worst case costs more than the nominal optimum
        nominal = reference.compute(exp.block_instance(ref.plant, ref.seed), "itse", constraints=constraints)
        assert ref.cost > nominal.cost * 1.01
        # no case's robust cost lies below its block's reference
        block = runs[(runs["seed"] == ref.seed) & runs["feasible"]]
        assert (block["cost"] >= ref.cost * (1 - reference.BEAT_TOLERANCE)).all()
    assert (runs["cost"] == runs["robust_cost"].astype(float).fillna(np.inf)).all()
    # the report and the tables say the cost is robust
    build_report(out)
    text = (out / "report.md").read_text()
    assert "The cost is robust" in text and "the worst over the block's 3 perturbed instances" in text
    verdict = text[text.index("## Verdict") : text.index("## Summary")]  # said where the ranking is first given
    assert "here and in every ranking below, ITSE means the controller's ITSE as the worst over" in verdict
    constraints_section = text[text.index("## Constraints") :]
    assert "each holds on the aggregate of its metric over the block's perturbed instances" in constraints_section
    assert "robust ITSE median" in (out / "summary.tex").read_text()


def test_the_reference_key_holds_the_robust_cost():
    from bench.experiment.reference import instance_key

    plant = make_plant("ah-fotd:T=1")
    inst = plant.instance()
    draws = {a: draw_instances(plant, Robust(3, a), seeding.robust_rng(0, 0, plant.spec)) for a in ("mean", "max")}
    other = draw_instances(plant, Robust(3), seeding.robust_rng(0, 1, plant.spec))
    keys = {instance_key(inst, "itse", "servo"), instance_key(inst, "itse", "servo", (), Robust(3, "mean"), draws["mean"]),
            instance_key(inst, "itse", "servo", (), Robust(3, "max"), draws["max"]),
            instance_key(inst, "itse", "servo", (), Robust(3, "mean"), other)}  # fmt: skip
    assert len(keys) == 4 and None not in keys
    # the constraints, and the K instances' own box, are part of it too
    boxed = [i.with_bounds([0.0, 0.0], [2.0, 2.0]) for i in draws["mean"]]
    assert len({*keys, instance_key(inst, "itse", "servo", ["Ms<=1.4"], Robust(3, "mean"), draws["mean"]),
                instance_key(inst, "itse", "servo", (), Robust(3, "mean"), boxed)}) == 6  # fmt: skip
    assert instance_key(inst, "itse", "servo", (), Robust(3), draws["mean"]) == instance_key(
        plant.instance(), "itse", "servo", (), Robust(3), draw_instances(plant, Robust(3), seeding.robust_rng(0, 0, plant.spec))
    )


@pytest.mark.slow
def test_a_robust_studys_reference_is_the_front_of_the_robust_problem(tmp_path):
    from bench.experiment import reference

    exp = parse_experiment({"name": "rs", "tuners": ["random-search"], "plants": ["ah-fotd:T=1"], "objectives": [["itse", "Ms"]],
                            "seeds": 1, "budget": 20, "n_jobs": 1, "robust": {"samples": 3, "aggregate": "max"}}).resolved()  # fmt: skip
    refs = pd.read_parquet(run_experiment(exp, tmp_path / "rs", quiet=True) / "references.parquet")
    (ref,) = refs.itertuples()
    inst, drawn = exp.block_instance(ref.plant, ref.seed), exp.robust_instances(ref.plant, ref.seed)
    again = draw_instances(make_plant(ref.plant), Robust(3, "max"), seeding.robust_rng(exp.root_seed, ref.seed, ref.plant))
    assert all(np.array_equal(a.A, b.A) and a.delay == b.delay for a, b in zip(drawn, again))
    robust = reference.compute_front(inst, ref.objective, robust=Robust(3, "max"), instances=again)
    assert ref.cost == robust.cost != reference.compute_front(inst, ref.objective).cost


def test_a_stored_row_of_a_robust_run_holds_its_robust_cost():
    from bench.experiment.run_folder import row_problem

    base = {"tuner": "pso", "plant": "ah-fotd:T=1", "objective": "itse", "seed": 0, "status": "ok", "ITSE": 2.0}
    robust, nominal = {"robust": True}, {"robust": False}
    assert row_problem(base | {"cost": 2.1, "robust_cost": 2.1}, robust) is None
    assert row_problem(base | {"cost": 2.0, "robust_cost": None}, nominal) is None
    assert row_problem(base | {"cost": float("inf"), "ITSE": float("inf"), "robust_cost": None}, robust) is None  # none
    assert "not its robust cost" in row_problem(base | {"cost": 2.0, "robust_cost": 2.1}, robust)  # the old rows' cost
    assert "not a robust cost" in row_problem(base | {"cost": 2.0, "robust_cost": None}, robust)
    assert "the experiment has none" in row_problem(base | {"cost": 2.1, "robust_cost": 2.1}, nominal)


@pytest.mark.slow
def test_a_resumed_robust_run_runs_again_a_case_stored_with_the_nominal_cost(tmp_path, capsys):
    exp = parse_experiment({"name": "r", "tuners": ["simc"], "plants": ["ah-fotd:T=1"], "seeds": 2, "n_jobs": 1,
                            "robust": {"samples": 2, "aggregate": "mean"}}).resolved()  # fmt: skip
    out = run_experiment(exp, tmp_path / "r", quiet=True)
    before = pd.read_parquet(out / "runs.parquet")
    stored = sorted((out / "cases").glob("*.json"))[0]
    record = json.loads(stored.read_text())
    record["row"]["cost"] = record["row"]["ITSE"]  # what a robust run stored before its cost was the robust one
    stored.write_text(json.dumps(record))
    run_experiment(exp, out, quiet=True, resume=True)
    assert "not its robust cost" in capsys.readouterr().err and stored.name in {p.name for p in (out / "quarantine").iterdir()}
    after = pd.read_parquet(out / "runs.parquet")
    assert (after["cost"] == after["robust_cost"]).all() and after["cost"].tolist() == before["cost"].tolist()
