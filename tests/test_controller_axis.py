"""The controller family as an experiment axis: config, case keys and streams, entrants, tune --controller, growth."""

from __future__ import annotations

import hashlib
import json
import math
import zlib

import numpy as np
import pandas as pd
import pytest

from bench.experiment import run_folder, seeding
from bench.experiment.config import experiment_data, parse_experiment, shipped_experiments
from bench.experiment.runner import Case, cases, experiment_digest, run_experiment
from bench.model.errors import UsageError
from tests.conftest import assert_one_line_usage_error
from bench.reporting.entrants import entrant_table, family_gains, with_entrants
from bench.reporting.report import build_report, load_run
from tests.test_bad_input import assert_one_line
from tests.test_growing import assert_same_tables, cases_bytes
from tests.test_run_folder import cli, runs_of


def experiment(**overrides):
    data = {"name": "t", "tuners": ["pso", "hand-pi"], "plants": ["stepper", "ah-fotd:T=1"], "seeds": 2, "budget": 12,
            "n_jobs": 1} | overrides  # fmt: skip
    return parse_experiment(data).resolved()


# --------------------------------------------------------------------------- config


def test_controllers_parse_and_stay_out_of_the_digest_when_left_out():
    assert experiment(controllers=["pi", "pidf"]).controllers == ["pi", "pidf"]
    plain = experiment()
    assert plain.controllers is None and "controllers" not in plain.to_toml()
    data = {k: v for k, v in plain.model_dump(mode="json", exclude={"n_jobs", "case_timeout"}).items() if k != "controllers"}
    data = {k: v for k, v in data.items() if k not in ("constraints", "plant_constraints", "robust", "first_seed")}
    assert experiment_digest(plain) == hashlib.sha256(json.dumps(data, sort_keys=True).encode()).hexdigest()
    assert experiment_digest(experiment(controllers=["pi"])) != experiment_digest(plain)


@pytest.mark.parametrize("value, words", [
    (["pi", "pdi"], ["controllers", "unknown controller 'pdi'", "pidf"]),
    (["pi", "pi"], ["controllers", "'pi' is listed twice"]),
    ([], ["controllers", "empty list"]),
    ("pi", ["controllers", "valid list"]),
    ([1], ["controllers.0", "string"]),
])  # fmt: skip
def test_bad_controllers_are_one_line_errors_naming_the_field(value, words):
    assert_one_line_usage_error(parse_experiment, {"controllers": value}, words=words)


def test_the_shipped_pid_experiment_runs_every_scalar_tuner_that_tunes_its_families():
    from bench.model import registry

    exp = parse_experiment(experiment_data("pid")).resolved()
    assert exp.controllers == ["pi", "pidf", "pid2"] and exp.seeds == 10 and exp.budget == 400 and exp.plant_constraints
    assert exp.plants == parse_experiment({}).resolved().plants  # the built-in suite
    tuning = [name for name, cls in registry.tuners().items() if cls.scalar and any(cls.tunes(f) for f in exp.controllers)]
    assert [t.name for t in exp.tuners] == tuning
    assert {"default", "pid", "unconstrained"} <= set(shipped_experiments())
    with pytest.raises(UsageError, match="config file not found: nope; or name a shipped experiment: default, pid"):
        experiment_data("nope")


# --------------------------------------------------------------------------- cases and streams


def test_a_case_on_its_tuners_own_family_keeps_its_key_file_name_and_stream():
    exp = experiment(tuners=["pso", "fuzzy-pso"], plants=["stepper"], seeds=1, controllers=["pi", "fuzzy-pi"])
    assert [(c.tuner, c.controller) for c in cases(exp)] == [("pso", None), ("pso", "fuzzy-pi"),
                                                             ("fuzzy-pso", "pi"), ("fuzzy-pso", None)]  # fmt: skip
    own = Case("pso", "stepper", "itse", 3)
    old_name = hashlib.sha1(json.dumps({"tuner": "pso", "plant": "stepper", "objective": "itse", "seed": 3}, sort_keys=True)
                            .encode()).hexdigest()[:16] + ".json"  # fmt: skip
    assert own.key == {"tuner": "pso", "plant": "stepper", "objective": "itse", "seed": 3} and own.file_name == old_name
    assert Case("pso", "stepper", "itse", 3, "pidf").file_name != old_name
    crc = [zlib.crc32(s.encode()) for s in ("stepper", "itse", "pso")]
    old = np.random.default_rng(np.random.SeedSequence(5, spawn_key=(3, seeding.TUNER_STREAM, *crc))).random(4)
    np.testing.assert_array_equal(seeding.tuner_rng(5, 3, "stepper", "itse", "pso").random(4), old)
    assert not np.array_equal(seeding.tuner_rng(5, 3, "stepper", "itse", "pso", "pidf").random(4), old)


@pytest.fixture(scope="module")
def axis_runs(tmp_path_factory):
    """The same cases without the axis and with controllers = ["pi", "pidf"] (hand-pi tunes only pi)."""
    base = tmp_path_factory.mktemp("axis")
    plain = run_experiment(experiment(), base / "plain", quiet=True)
    axis = run_experiment(experiment(controllers=["pi", "pidf"]), base / "axis", quiet=True)
    build_report(axis)
    assert not run_folder._foreign_inside(axis)  # the report recorded every table and figure: --force may delete them
    return plain, axis


def test_the_own_family_cases_of_an_axis_run_are_the_cases_of_a_run_without_it(axis_runs):
    plain, axis = axis_runs
    a, b = runs_of(plain), runs_of(axis)
    own = b[b["controller"] == "pi"].reset_index(drop=True)
    drop = ["code_fingerprint"]
    pd.testing.assert_frame_equal(a.drop(columns=drop), own.drop(columns=drop), check_exact=True)
    assert set(cases_bytes(plain)) < set(cases_bytes(axis))
    assert with_entrants(a) is a  # one family per tuner: the tables are the tuners' own


def test_report_and_export_take_an_axis_runs_tables_as_its_own(axis_runs, capsys, tmp_path):
    _, axis = axis_runs
    before = (axis / "runs.parquet").read_bytes()
    code, out, err = cli(capsys, "report", axis)
    assert code == 0 and err == "", err  # the tables are the run's: nothing rebuilt, no note
    assert (axis / "runs.parquet").read_bytes() == before
    code, out, err = cli(capsys, "export", axis, "--format", "ioh", tmp_path / "ioh")
    assert code == 0 and err == "" and "dataset(s) written" in out, err


def test_an_axis_run_compares_pso_and_pso_pidf_paired_on_the_same_blocks(axis_runs):
    _, axis = axis_runs
    runs = pd.read_parquet(axis / "runs.parquet")
    pidf = runs[runs["controller"] == "pidf"]
    assert set(pidf["tuner"]) == {"pso", "hand-pi"}
    assert pidf.loc[pidf["tuner"] == "pso", "status"].eq("ok").all()
    assert pidf.loc[pidf["tuner"] == "pso", ["kd", "tf"]].notna().all().all()
    na = pidf[pidf["tuner"] == "hand-pi"]
    assert na["status"].eq("not-applicable").all() and na["message"].eq("hand-pi tunes pi, not pidf").all()
    assert na["n_evals"].eq(0).all()
    records = json.loads((axis / "stats" / "verdicts.json").read_text())
    for scope in ("stepper", "ah-fotd:T=1"):
        e = next(r for r in records if r["scope"] == scope and r["metric"] == "ITSE")
        assert {r["tuner"] for r in e["ranking"]} == {"pso", "pso[pidf]", "hand-pi"} and e["blocks"] == 2
        assert e["excluded"] == {"hand-pi[pidf]": f"not applicable on {scope}"}
        pair = next(p for p in e["pairs"] if {p["a"], p["b"]} == {"pso", "pso[pidf]"})
        # paired on the instances: the Wilcoxon input is one relative difference per seed of the plant
        loaded = load_run(axis).runs
        part = loaded[loaded["plant"] == scope].pivot(index="seed", columns="tuner", values="cost")
        d = (part[pair["a"]] - part[pair["b"]]) / np.maximum(part[pair["a"]], part[pair["b"]])
        assert pair["n"] == 2 and pair["median_rel_diff"] == pytest.approx(float(np.median(d)), rel=1e-9)
    gains = pd.read_csv(axis / "stats" / "family_gains.csv")
    assert list(gains["tuner"].unique()) == ["pso"] and list(gains["family"].unique()) == ["pidf"]
    loaded = load_run(axis).runs
    for _, g in gains.iterrows():
        part = loaded if g["plant"] == "all" else loaded[loaded["plant"] == g["plant"]]
        table = part.pivot_table(index=["plant", "seed"], columns="tuner", values="cost")
        assert g["ratio"] == pytest.approx(float(np.median(table["pso[pidf]"] / table["pso"])), rel=1e-12)
        e = next(r for r in records if r["scope"] == g["plant"] and r["metric"] == "ITSE")
        pair = next(p for p in e["pairs"] if {p["a"], p["b"]} == {"pso", "pso[pidf]"})
        assert g["p_adj"] == pytest.approx(pair["p_adj"]) and g["n"] == (4 if g["plant"] == "all" else 2)
    report = (axis / "report.md").read_text()
    assert "## Controller families (ITSE, servo)" in report and "pso[pidf]" in report


# --------------------------------------------------------------------------- entrants and family gains


def test_entrant_labels_follow_the_tuners_own_family():
    runs = pd.DataFrame({"tuner": ["pso", "pso", "pso", "fuzzy-pso", "gone", "gone", "lost", "lost"],
                         "controller": ["pi", "pidf", "", "pi", "", "pidf", "pi", "pidf"]})  # fmt: skip
    table = entrant_table(runs)
    assert list(table["entrant"]) == ["pso", "pso[pidf]", "pso", "fuzzy-pso[pi]", "gone", "gone", "lost[pi]", "lost[pidf]"]
    assert list(with_entrants(runs)["tuner"]) == list(table["entrant"])


def test_family_gains_take_the_paired_ratio_and_the_scopes_own_holm_adjusted_pair():
    from bench.reporting import stats
    from tests.synthetic import case_row

    costs = {"pso": [1.0, 2.0, 4.0, 8.0, 3.0, 5.0], "pso[pidf]": [0.5, 1.0, 4.0, 6.0, 1.5, 5.5], "rs": [2.0] * 6}
    rows = [case_row(t, "p", s, "itse", "servo", c[s], 10, controller="pidf" if "[" in t else "pi") | {"tuner": t.split("[")[0]}
            for t, c in costs.items() for s in range(6)]  # fmt: skip
    rows[6]["cost"] = rows[6]["ITSE"] = math.inf  # pso[pidf] fails on seed 0
    runs = pd.DataFrame(rows)
    named = with_entrants(runs)
    records = stats.verdicts(stats.compare_all(named))
    gains = family_gains(named, entrant_table(runs), records)
    plant = gains[gains["plant"] == "p"].iloc[0]
    assert (plant["tuner"], plant["family"], plant["n"]) == ("pso", "pidf", 6)
    assert plant["ratio"] == pytest.approx(np.median([math.inf, 0.5, 1.0, 0.75, 0.5, 1.1]))  # 0.875
    e = next(r for r in records if r["scope"] == "p" and r["metric"] == "ITSE")
    pair = stats.record_pair(e, "pso[pidf]", "pso")
    assert plant["p_adj"] == pair["p_adj"] and plant["decision"] == pair["decision"] and plant["a12"] == pair["a12"]
    assert len(e["pairs"]) == 3  # the Holm family of the scope: every pair, the family comparison among them


# --------------------------------------------------------------------------- command line


def test_tune_controller_errors_are_one_line(capsys):
    code, _, err = cli(capsys, "tune", "--tuner", "pso", "--plant", "stepper", "--controller", "pdi", "--budget", "4")
    assert_one_line(code, err, "unknown controller 'pdi'; valid: pi, pidf, pid2, fuzzy-pi")
    code, _, err = cli(capsys, "tune", "--tuner", "hand-pi", "--plant", "stepper", "--controller", "pidf")
    assert_one_line(code, err, "--controller pidf: hand-pi tunes pi, not pidf")
    code, _, err = cli(capsys, "run", "--tuners", "pso", "--plants", "stepper", "--controller", "pi,pdi", "--out", "x")
    assert_one_line(code, err, "--controller: unknown controller 'pdi'")


def test_tune_controller_reproduces_the_case_of_a_run_on_that_family(tmp_path, capsys):
    exp = experiment(tuners=["random-search"], plants=["stepper"], seeds=1, perturbed=False, controllers=["pidf"])
    out = run_experiment(exp, tmp_path / "r", quiet=True)
    row = pd.read_parquet(out / "runs.parquet").iloc[0]
    code, text, err = cli(capsys, "tune", "--tuner", "random-search", "--plant", "stepper", "--controller", "pidf",
                          "--budget", "12", "--json")  # fmt: skip
    assert code == 0, err
    record = json.loads(text)
    assert list(record["controller"]) == ["kp", "ki", "kd", "tf"]
    assert [record["controller"][k] for k in ("kp", "ki", "kd", "tf")] == [row[k] for k in ("kp", "ki", "kd", "tf")]
    assert record["cost"] == row["cost"]


def test_adding_a_controller_family_equals_the_run_from_scratch(tmp_path, capsys, no_report):
    small = {"tuners": ["random-search"], "plants": ["stepper"], "seeds": 2, "budget": 8}
    out = run_experiment(experiment(**small), tmp_path / "grown", quiet=True)
    before = cases_bytes(out)
    code, _, err = cli(capsys, "run", "--resume", out, "--add-controllers", "pidf", "--quiet")
    assert code == 0, err
    after = cases_bytes(out)
    assert {k: after[k] for k in before} == before and len(after) == len(before) + 2 * 2
    scratch = run_experiment(experiment(**small, controllers=["pi", "pidf"]), tmp_path / "scratch", quiet=True)
    assert_same_tables(out, scratch)
    code, _, err = cli(capsys, "run", "--resume", out, "--add-controllers", "pi", "--quiet")
    assert_one_line(code, err, "--add-controllers: 'pi' is already in the run")


def test_a_merge_unions_the_families_with_each_runs_own_ones_first():
    from pathlib import Path

    from bench.experiment.growing import merged_experiment

    plain, pidf = experiment(tuners=["pso"]), experiment(tuners=["pso"], controllers=["pidf"])
    assert merged_experiment(plain, plain, Path("a"), Path("b")).controllers is None
    merged = merged_experiment(plain, pidf, Path("a"), Path("b"))
    assert merged.controllers == ["pi", "pidf"]
    assert set(cases(plain)) | set(cases(pidf)) == set(cases(merged))


def test_run_controller_flags_are_repeatable_comma_lists_that_replace_the_configs_axis(tmp_path):
    from bench.cli import build_parser, experiment_from_args

    (tmp_path / "c.toml").write_text('tuners = ["pso"]\nplants = ["stepper"]\ncontrollers = ["fuzzy-pi"]\n')
    args = build_parser().parse_args(["run", str(tmp_path / "c.toml"), "--controller", "pi", "--controller", "pidf,pid2"])
    assert experiment_from_args(args).controllers == ["pi", "pidf", "pid2"]
    args = build_parser().parse_args(["run", str(tmp_path / "c.toml")])
    assert experiment_from_args(args).controllers == ["fuzzy-pi"]
    args = build_parser().parse_args(["run", "pid", "--tuners", "pso", "--plants", "stepper"])
    assert experiment_from_args(args).controllers == ["pi", "pidf", "pid2"]


def test_the_printed_summary_of_a_run_whose_every_case_is_not_applicable(tmp_path, capsys):
    code, out, err = cli(capsys, "run", "--tuners", "hand-pi", "--controller", "pidf", "--plants", "ah-fotd:T=1",
                         "--seeds", "1", "--budget", "10", "--out", tmp_path / "r", "--quiet")  # fmt: skip
    assert code == 0, err
    assert "(1 seed;" in out and "Empty DataFrame" not in out and "feasible share" not in out
    assert "the tuner, or the controller family it was asked to tune, is not applicable" in out
