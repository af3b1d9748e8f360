"""The report of a run folder: files, content, determinism, and the facts it computes from the model."""

from __future__ import annotations

import json
import math
import shutil
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from tests.synthetic import case_row, make_runs, write_run

from bench.experiment import run_folder
from bench.reporting import figures
from bench.model.errors import UsageError
from bench.reporting.paper import (
    box_optimum_facts,
    box_optimum_sentence,
    constrained_box_sentence,
    constraints_of,
    paper_pi_facts,
)
from bench.reporting.report import build_report, last_invocation, load_run

TUNERS = ("hand-pi", "fuzzy-pi", "pso", "ziegler-nichols")
PLANTS = ("stepper", "ah-lag:n=2")
INPUTS = ("runs.parquet", "history.parquet", "config.toml", "references.parquet")


def reference_table(runs, factor):
    """Rows of a ``references.parquet`` as the runner writes it: ``factor`` times the lowest finite cost of each block."""
    from bench.experiment.reference import COLUMNS, N_EVALS, PROCEDURE_VERSION

    finite = runs.assign(cost=runs["cost"].where(np.isfinite(runs["cost"])))
    blocks = finite.groupby(["objective", "scenario", "plant", "seed"], sort=False)["cost"].min().reset_index()
    table = blocks.assign(cost=factor * blocks["cost"], key=[f"{k:032x}" for k in range(len(blocks))], kp=1.0, ki=1.0,
                          on_boundary=blocks["plant"] == "stepper", n_evals=N_EVALS, procedure=PROCEDURE_VERSION, message="")  # fmt: skip
    return table[list(COLUMNS)]


def synthetic_run(path):
    """Four tuners on two plants: a rule not applicable on stepper, one failing case."""
    runs, history = make_runs(tuners=TUNERS, plants=PLANTS, seeds=range(4), budget=12)
    fuzzy = runs["tuner"] == "fuzzy-pi"
    runs.loc[fuzzy, ["controller", "ke", "kec"]] = ["fuzzy-pi", 1.0, 1.0]
    na = (runs["tuner"] == "ziegler-nichols") & (runs["plant"] == "stepper")
    runs.loc[na, ["status", "message", "cost", "stable", "n_evals"]] = [
        "not-applicable",
        "no delay, no ultimate gain",
        math.inf,
        False,
        0,
    ]
    history = history[~history.set_index(["tuner", "plant"]).index.isin([("ziegler-nichols", "stepper")])]
    boom = (runs["tuner"] == "pso") & (runs["plant"] == "ah-lag:n=2") & (runs["seed"] == 1)
    runs.loc[boom, ["status", "message", "cost", "stable"]] = ["error", "RuntimeError: swarm exploded", math.inf, False]
    runs.loc[(runs["tuner"] == "pso") & (runs["plant"] == "stepper"), "on_boundary"] = True
    runs.loc[(runs["tuner"] == "hand-pi") & (runs["plant"] == "ah-lag:n=2") & (runs["seed"] < 2), "zero_terms"] = "kp"
    write_run(path, runs, history)
    refs = reference_table(runs, factor=0.9)  # no tuner beats these ...
    refs.loc[(refs["plant"] == "stepper") & (refs["seed"] == 0), "cost"] *= 1.2 / 0.9  # hand-pi beats this one by 1/6
    refs.to_parquet(path / "references.parquet", index=False)
    return path


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    run_dir = synthetic_run(tmp_path_factory.mktemp("run"))
    return run_dir, build_report(run_dir)


def test_build_report_writes_every_file(built):
    run_dir, html_path = built
    assert html_path == run_dir / "report.html"
    for name in ("summary.csv", "summary.tex", "report.md", "report.html"):
        assert (run_dir / name).stat().st_size > 0
    for name in ("friedman", "mean_ranks", "pairs", "groups", "verdicts", "fixed_budget", "fixed_target", "ecdf",
                 "references", "reference_gaps", "ecdf_auc", "performance_ratios", "performance_profile"):  # fmt: skip
        assert not pd.read_csv(run_dir / "stats" / f"{name}.csv").empty, name
    assert (run_dir / "stats" / "verdicts.json").stat().st_size > 0
    pngs = {p.name for p in (run_dir / "figures").glob("*.png")}
    assert {"cd-itse.png", "convergence-itse.png", "ecdf-itse.png", "box-itse-ITSE.png"} <= pngs
    assert {"step-itse-stepper.png", "step-itse-ah-lag_n=2.png", "profile-itse.png", "fuzzy-surfaces.png"} <= pngs
    assert not list((run_dir / "figures").glob("*.pdf")) and not list(
        (run_dir / "figures").glob("*.svg")
    )  # the default: PNG only


def test_html_is_self_contained_and_says_what_the_markdown_says(built):
    run_dir, html_path = built
    page = html_path.read_text()
    md = (run_dir / "report.md").read_text()
    assert page.count("data:image/png;base64,") == md.count("](figures/") > 5
    assert "src='figures" not in page
    for text in ("RuntimeError: swarm exploded", "not applicable on stepper", "ziegler-nichols on stepper: no delay, no ultimate gain",
                 "Paper reproduction", "0.016", "-4693", "on the box boundary (ki = 1000)", "set by the box", "n_jobs = 2",
                 "runs with a gain at 0"):  # fmt: skip
        assert text in md, text
    assert "pso ranks" in md or "hand-pi ranks" in md


def test_summary_table_marks_not_applicable_and_failures(built):
    run_dir, _ = built
    s = pd.read_csv(run_dir / "summary.csv").set_index(["plant", "tuner"])
    assert s.loc[("stepper", "ziegler-nichols"), "status"] == "not-applicable"
    assert s.loc[("ah-lag:n=2", "pso"), "success_rate"] == 0.75
    assert s.loc[("stepper", "pso"), "boundary_rate"] == 1.0 and s.loc[("stepper", "pso"), "zero_term_rate"] == 0.0
    assert s.loc[("ah-lag:n=2", "hand-pi"), "zero_term_rate"] == 0.5 and s.loc[("ah-lag:n=2", "hand-pi"), "boundary_rate"] == 0.0
    assert s.loc[("ah-lag:n=2", "pso"), "n_never_stable"] == 0 and s.loc[("ah-lag:n=2", "pso"), "n_error"] == 1


def test_rebuilding_a_copy_gives_identical_tables(built, tmp_path):
    run_dir, _ = built
    copy = tmp_path / "copy"
    copy.mkdir()
    for name in INPUTS:
        shutil.copy(run_dir / name, copy / name)
    build_report(copy)
    tables = sorted(p.relative_to(run_dir) for p in [*run_dir.glob("*.csv"), *run_dir.glob("*.tex"), *run_dir.glob("stats/*.csv"),
                                                     *run_dir.glob("stats/*.json")])  # fmt: skip
    assert len(tables) >= 12
    for rel in tables:
        assert (copy / rel).read_bytes() == (run_dir / rel).read_bytes(), rel
    assert (copy / "report.md").read_text() == (run_dir / "report.md").read_text()


@pytest.mark.parametrize("timing", [b"", b"[1, 2]", b'{"cases_run": 3, "wall_time_s": "x"}', b"\xff\xfe", b"[" * 5000,
                                    b'{"cases_run": Infinity, "wall_time_s": 1}', b'{"cases_run": 3, "wall_time_s": NaN}',
                                    b'{"cases_run": "12", "wall_time_s": 1}', b'{"cases_run": -5, "wall_time_s": 1e400}',
                                    b'{"cases_run": true, "wall_time_s": 1}', b'{"cases_run": 3}'])  # fmt: skip
def test_a_timing_file_the_runner_did_not_write_says_nothing(tmp_path, timing):
    (tmp_path / "timing.json").write_bytes(timing)  # a common name: a folder of one's own may hold one
    assert last_invocation(tmp_path / "timing.json") == ""


def test_the_runners_timing_file_is_said_and_a_missing_one_is_not(tmp_path):
    (tmp_path / "timing.json").write_text(json.dumps({"cases_run": 12, "wall_time_s": 3.25}))
    assert last_invocation(tmp_path / "timing.json") == "; its last invocation ran 12 cases in 3.2 s"
    assert last_invocation(tmp_path / "absent.json") == ""


def test_a_timing_file_the_runner_did_not_write_is_left_out_of_the_report(built, tmp_path):
    run_dir, _ = built
    copy = tmp_path / "copy"
    copy.mkdir()
    for name in INPUTS:
        shutil.copy(run_dir / name, copy / name)
    (copy / "timing.json").write_bytes(b"[" * 5000)
    build_report(copy)
    assert "the run used n_jobs = 2." in (copy / "report.md").read_text()
    (copy / "timing.json").write_text(json.dumps({"cases_run": 12, "wall_time_s": 3.25}))
    build_report(copy)
    assert "the run used n_jobs = 2; its last invocation ran 12 cases in 3.2 s." in (copy / "report.md").read_text()


def test_a_folder_without_results_is_a_usage_error(tmp_path):
    with pytest.raises(UsageError, match="not a run folder"):
        load_run(tmp_path)


def test_paper_pi_facts_agree_with_an_independent_computation():
    f = paper_pi_facts()
    # s * (0.33 s^2 + 83 s + 7500) + (20 s + 40)(75 s + 7500): unity feedback, PI(20, 40)
    char = np.polyadd(np.polymul([1, 0], [0.33, 83, 7500]), np.polymul([20, 40], [75, 7500]))
    np.testing.assert_allclose(np.sort(np.roots(char).real), f["poles"], rtol=1e-9)
    np.testing.assert_allclose(f["poles"], [-4693, -101.7, -1.905], rtol=1e-3)
    assert f["zero"] == -2.0 and f["overshoot_pct"] == 0.0
    assert f["rise_time"] == pytest.approx(0.000543, rel=1e-2)
    # the slow mode alone accounts for the error left at the end of the window
    assert f["slow_amplitude"] * math.exp(f["slow_pole"] * f["horizon"]) == pytest.approx(f["steady_state_error"], rel=1e-6)


def test_stepper_itse_optimum_is_set_by_the_box():
    facts = box_optimum_facts("stepper", "itse")
    assert facts["faces"] == ["ki = 1000"] and facts["stable_grid"]
    assert facts["enlarged"][10] < facts["enlarged"][2] < facts["best"]
    hand = simulate_itse("stepper", [20.0, 40.0])
    assert facts["best"] < hand / 100  # far below the paper's hand gains


def test_a_constrained_run_says_its_box_optimum_is_the_unconstrained_problems_and_where_its_solutions_lie():
    facts = box_optimum_facts("stepper", "itse")
    assert box_optimum_sentence(facts, "itse").startswith("On stepper")
    assert box_optimum_sentence(facts, "itse").endswith("claim on this plant is therefore a claim about the chosen box.")
    constrained = box_optimum_sentence(facts, "itse", constrained=True)
    assert constrained.startswith("Without constraints, on stepper") and "on the unconstrained plant" in constrained
    runs = pd.DataFrame({
        "plant": ["stepper"] * 6 + ["ah-lag:n=4"],
        "status": ["ok"] * 5 + ["not-applicable", "ok"],
        "constraints": ["peak_u<=2"] * 6 + ["Ms<=1.4"],
        "feasible": [True, True, True, True, False, False, True],
        "on_boundary": [True, False, False, False, True, False, True],
        "active_constraints": ["peak_u", "peak_u", "", "", "", "", "Ms"],
    })  # fmt: skip
    assert constrained_box_sentence(runs) == (
        "This run constrains stepper (peak_u<=2): of its 4 feasible solutions there, 25% lie on the search-box "
        "boundary and 50% on an active constraint (the constraints section).")  # fmt: skip
    assert constrained_box_sentence(runs.assign(feasible=False)).endswith("no tuned controller there meets it.")
    assert constrained_box_sentence(runs.assign(constraints="")) is None
    assert constrained_box_sentence(runs.drop(columns="constraints")) is None
    assert constraints_of(runs) == "peak_u<=2" and constraints_of(runs.assign(constraints=None)) == ""


def test_the_paper_table_of_a_constrained_run_says_how_many_runs_of_each_tuner_ended_feasible(tmp_path):
    from bench.experiment.config import parse_experiment
    from bench.experiment.runner import run_experiment
    from bench.reporting.paper import reproduction

    exp = parse_experiment({"name": "p", "tuners": ["hand-pi"], "plants": ["stepper"], "seeds": 2, "budget": 20,
                            "n_jobs": 1, "plant_constraints": True}).resolved()  # fmt: skip
    runs = pd.read_parquet(run_experiment(exp, tmp_path / "run", quiet=True) / "runs.parquet")
    intro, table, _ = reproduction(runs)
    feasible = dict(zip(table["tuner"], table["feasible runs"]))
    assert feasible == {"hand-pi": "0 of 2", "fuzzy-pi": "--", "pso": "--"}  # PI(20, 40): peak u 20, the bound 2
    failed = runs.assign(status=["error", "ok"], feasible=[False, True])  # a run that raised counts as a run, as everywhere
    assert dict(zip(reproduction(failed)[1]["tuner"], reproduction(failed)[1]["feasible runs"]))["hand-pi"] == "1 of 2"
    assert "feasible or not: a tuner with fewer feasible runs than runs may show a controller that breaks peak_u<=2" in intro
    _, free, _ = reproduction(runs.assign(constraints=""))
    assert "feasible runs" not in free


def test_the_boundary_section_says_a_rules_boundary_gains_are_clipped_not_found():
    from bench.reporting.report import Doc, section_boundary

    keys = {"objective": "itse", "scenario": "servo", "plant": "ah-int:n=1"}
    summary = pd.DataFrame([keys | {"tuner": "imc", "boundary_rate": 0.55, "zero_term_rate": 0.0},
                            keys | {"tuner": "pso", "boundary_rate": 0.1, "zero_term_rate": 0.9},
                            keys | {"tuner": "simc", "boundary_rate": 0.0, "zero_term_rate": 0.5}])  # fmt: skip
    clipped = "rule gains kp=0.9, ki=0.7 clipped into the search box [0.0, 0.0]..[3.0, 0.5]"  # as tuners/rules.py writes it
    runs = pd.DataFrame({"tuner": ["imc", "pso", "simc"], "status": ["ok"] * 3, "n_evals": [1, 400, 1],
                         "message": [clipped, "", ""]})  # fmt: skip

    def words(summary, runs):
        doc = Doc()
        section_boundary(doc, summary, runs, "itse", "servo")
        return " ".join(payload for kind, payload in doc.blocks if kind == "p")

    assert "The boundary gains of imc are a rule's own gains clipped into the box" in words(summary, runs)
    assert "clipped" not in words(summary[summary["tuner"] != "imc"], runs)
    assert "clipped" not in words(summary, runs.assign(message=""))  # gains on a face of the box, not moved there


def simulate_itse(plant, x):
    from bench.simulation.engine import simulate
    from bench.model.registry import make_plant

    return float(simulate(make_plant(plant).instance(), [x]).integrals[0, 3])


def test_median_case_is_an_actual_run_with_the_lower_median_cost():
    rows = [case_row("a", "p", s, "itse", "servo", c, 5) for s, c in enumerate([4.0, 1.0, 3.0, 2.0])]
    assert figures.median_case(pd.DataFrame(rows))["seed"] == 3  # costs 1, 2, 3, 4 -> 2
    rows[3] = case_row("a", "p", 3, "itse", "servo", math.inf, 5)
    rows[2] = case_row("a", "p", 2, "itse", "servo", math.inf, 5)
    assert figures.median_case(pd.DataFrame(rows)) is not None  # 1, 4, inf, inf -> 4
    rows[0] = case_row("a", "p", 0, "itse", "servo", math.inf, 5)
    assert figures.median_case(pd.DataFrame(rows)) is None  # the median run is unstable: nothing to draw


def test_a_run_with_one_tuner_and_one_seed_still_reports(tmp_path):
    runs, history = make_runs(tuners=("hand-pi",), plants=("ah-lag:n=2",), seeds=range(1), budget=3)
    md = build_report(write_run(tmp_path, runs, history.iloc[:0])).with_suffix(".md").read_text()
    assert "nothing to compare" in md and "Paper reproduction" in md
    assert "Fuzzy PI gain surfaces" not in md and not (tmp_path / "figures" / "fuzzy-surfaces.png").exists()  # no fuzzy PI ran
    assert "no `references.parquet`" in md and "Reference costs" not in md  # the fallback says that its targets move


def test_the_fuzzy_section_needs_a_fuzzy_pi_that_was_tuned():
    from bench.reporting.report import has_fuzzy

    rows = pd.DataFrame({"controller": ["pi", "fuzzy-pi"], "status": ["ok", "not-applicable"]})
    assert not has_fuzzy(rows) and not has_fuzzy(rows.drop(columns="controller"))
    assert has_fuzzy(rows.assign(status="ok"))


@pytest.fixture(scope="module")
def real_run(tmp_path_factory):
    """A real small run: 3 tuners (two deterministic), 2 plants, 4 seeds, each seed a perturbed plant instance."""
    from bench.experiment.config import parse_experiment
    from bench.experiment.runner import run_experiment

    exp = parse_experiment({"name": "agree", "tuners": ["hand-pi", "simc", "random-search"], "plants": ["ah-lag:n=2", "ah-fotd:T=1"],
                            "seeds": 4, "budget": 30, "n_jobs": 1}).resolved()  # fmt: skip
    assert exp.perturbed  # the default: a seed is a plant instance
    out = run_experiment(exp, tmp_path_factory.mktemp("real") / "run", quiet=True)
    build_report(out)
    return out


def test_deterministic_tuners_vary_across_seeds(real_run):
    runs = pd.read_parquet(real_run / "runs.parquet")
    for (tuner, plant), g in runs.groupby(["tuner", "plant"]):
        assert g["cost"].nunique() == 4, (tuner, plant)  # four instances, four costs
    simc = runs[runs.tuner == "simc"].groupby("plant")["kp"].nunique()
    assert (simc == 4).all()  # a rule sees its instance, so its gains change too
    hand = runs[runs.tuner == "hand-pi"].groupby("plant")["kp"].nunique()
    assert (hand == 1).all()  # hand gains are the nominal design
    # every tuner of a (plant, seed) block was scored on that block's instance
    from bench.experiment import seeding
    from bench.model.contracts import Controller
    from bench.loop.metrics import evaluate_controller
    from bench.model.registry import make_plant

    for row in runs.itertuples():
        instance = make_plant(row.plant).instance(seeding.plant_rng(0, row.seed, row.plant))
        cost = evaluate_controller(instance, Controller("pi", (row.kp, row.ki)))["ITSE"]
        assert cost == pytest.approx(row.cost, rel=1e-9), (row.tuner, row.plant, row.seed)


def test_text_tables_and_diagram_agree_with_verdicts_json(real_run):
    import scikit_posthocs as sp
    from matplotlib.figure import Figure

    from bench.reporting import stats

    records = json.loads((real_run / "stats" / "verdicts.json").read_text())
    assert [(r["scope"], r["metric"]) for r in records[:3]] == [("all", "ITSE"), ("ah-lag:n=2", "ITSE"), ("ah-fotd:T=1", "ITSE")]
    assert {r["metric"] for r in records} == {"ITSE", "ISE", "IAE", "ITAE"}
    overall = records[0]
    assert overall["blocks"] == 2 and all(r["blocks"] == 4 for r in records if r["scope"] != "all")
    md = (real_run / "report.md").read_text()
    csv = {name: pd.read_csv(real_run / "stats" / f"{name}.csv") for name in ("pairs", "mean_ranks", "groups", "verdicts")}
    for r in records:
        key = (csv["pairs"]["scope"] == r["scope"]) & (csv["pairs"]["metric"] == r["metric"])
        table = csv["pairs"][key].reset_index(drop=True)
        assert list(zip(table["a"], table["b"], table["decision"])) == [(p["a"], p["b"], p["decision"]) for p in r["pairs"]]
        np.testing.assert_allclose(table["p_adj"], [p["p_adj"] for p in r["pairs"]])
        np.testing.assert_allclose(table["p_rope"], [p["p_rope"] for p in r["pairs"]])
        ranks = csv["mean_ranks"][(csv["mean_ranks"]["scope"] == r["scope"]) & (csv["mean_ranks"]["metric"] == r["metric"])]
        assert list(ranks["tuner"]) == [x["tuner"] for x in r["ranking"]]
        groups = csv["groups"][(csv["groups"]["scope"] == r["scope"]) & (csv["groups"]["metric"] == r["metric"])]
        assert [g.split() for g in groups["tuners"]] == r["groups"]
        text = csv["verdicts"][(csv["verdicts"]["scope"] == r["scope"]) & (csv["verdicts"]["metric"] == r["metric"])][
            "verdict"
        ].item()
        assert text == stats.verdict(r)
        if r["metric"] == "ITSE":
            assert text in md  # the report shows the study's own objective
            best = r["ranking"][0]["tuner"]
            first = [x["tuner"] for x in r["ranking"] if x["mean_rank"] == r["ranking"][0]["mean_rank"]]
            assert text.startswith(f"{best} ranks first" if len(first) == 1 else f"{', '.join(first)} tie for first")
            for p in r["pairs"]:
                if best in (p["a"], p["b"]):
                    other = p["b"] if p["a"] == best else p["a"]
                    decision = stats.record_pair(r, best, other)["decision"]
                    lead = {"better": "better than", "worse": "worse than", "equivalent": "practically equivalent to",
                            "undecided": "undecided against"}[decision]  # fmt: skip
                    assert f"{lead} " in text and other in text.split(lead, 1)[1].split(";")[0].split(".")[0]
            assert "Groups no decision separates: " + "; ".join("{" + ", ".join(g) + "}" for g in r["groups"]) in text
    # the diagram: drawn from the record, its bars are the record's groups of two or more tuners
    ranks, significance = figures.cd_inputs(overall)
    drawn = sp.critical_difference_diagram(ranks, significance, ax=Figure().subplots(), alpha=overall["settings"]["alpha"])
    bars = sorted(sorted(line.get_xdata()) for (line,) in drawn["crossbars"])
    rank_of = {x["tuner"]: x["mean_rank"] for x in overall["ranking"]}
    assert bars == sorted(sorted(rank_of[t] for t in g) for g in overall["groups"] if len(g) > 1)
    assert (real_run / "figures" / "cd-itse.png").stat().st_size > 0


@pytest.mark.parametrize("constrained", [False, True])
def test_blocks_without_a_reference_are_named(tmp_path, constrained):
    runs, history = make_runs(tuners=("hand-pi", "pso"), plants=("ah-lag:n=2", "stepper"), seeds=range(2), budget=500)
    if constrained:  # an infinite reference is then a block where no stable PI met the constraints
        runs["constraints"], runs["feasible"] = "Ms<=1.4", True
        runs.loc[runs["plant"] == "stepper", "constraints"] = ""  # a plant without any: its words are not changed
    refs = reference_table(runs, 0.9)
    refs.loc[refs["plant"] == "stepper", ["cost", "message"]] = [math.nan, "ValueError: no simulation"]
    refs.loc[(refs["plant"] == "ah-lag:n=2") & (refs["seed"] == 1), "cost"] = math.inf
    write_run(tmp_path, runs, history)
    refs.to_parquet(tmp_path / "references.parquet", index=False)
    md = build_report(tmp_path).with_suffix(".md").read_text()
    assert "could not be computed on 2 block(s), which have no target: stepper: ValueError: no simulation." in md
    meets = " and meets its constraints" if constrained else ""
    assert f"The reference search found no fixed PI in the box that is stable{meets} on 1 block(s) (ah-lag:n=2)" in md
    assert "The tuners' budget here (500) is more than a twentieth of the reference's 8704 evaluations" in md
    hits = pd.read_csv(tmp_path / "stats" / "fixed_target.csv")
    assert set(zip(hits["plant"], hits["seed"])) == {("ah-lag:n=2", 0)}


def test_the_report_shows_the_gap_to_the_reference_and_flags_who_beats_it(built):
    run_dir, _ = built
    md = (run_dir / "report.md").read_text()
    assert "## Reference costs (ITSE, servo)" in md and "runs beating the reference" in md
    assert "Beating the reference" in md and "hand-pi (a fixed PI) in 1 run(s) (on stepper; by up to 16.67 %)" in md
    assert "relative to the block's reference cost" in md and "no `references.parquet`" not in md
    assert "The reference gains lie on the boundary of the PI box on stepper (4 of 4 blocks)" in md
    assert "more than a twentieth" not in md  # budget 12: far below the reference's evaluations
    gaps = pd.read_csv(run_dir / "stats" / "reference_gaps.csv").set_index(["plant", "tuner"])
    assert gaps.loc[("stepper", "hand-pi"), "n_beat_reference"] == 1 and gaps["n_beat_reference"].sum() == 1
    hits = pd.read_csv(run_dir / "stats" / "fixed_target.csv")
    refs = pd.read_parquet(run_dir / "references.parquet").set_index(["plant", "seed"])["cost"]
    expected = refs.loc[list(zip(hits["plant"], hits["seed"]))].to_numpy() * (1 + hits["precision"].to_numpy())
    np.testing.assert_allclose(hits["target"], expected, rtol=1e-12)


def test_figure_formats_write_every_figure_as_pdf_and_svg_and_the_report_embeds_the_pngs(tmp_path):
    from PIL import Image

    runs, history = make_runs(tuners=("hand-pi", "pso"), plants=("ah-lag:n=2",), seeds=range(2), budget=6)
    write_run(tmp_path, runs, history)
    text = (tmp_path / "config.toml").read_text()  # a top-level key goes before the tables
    (tmp_path / "config.toml").write_text('figure_formats = ["png", "pdf", "svg"]\n' + text)
    build_report(tmp_path)
    folder = tmp_path / "figures"
    pngs = sorted(p.stem for p in folder.glob("*.png"))
    assert len(pngs) > 5 and "profile-itse" in pngs
    assert sorted(p.stem for p in folder.glob("*.pdf")) == pngs == sorted(p.stem for p in folder.glob("*.svg"))
    assert not run_folder._foreign_inside(tmp_path)  # the report recorded every table and figure: --force may delete them
    assert (folder / "ecdf-itse.pdf").read_bytes().startswith(b"%PDF") and b"<svg" in (folder / "ecdf-itse.svg").read_bytes()
    with Image.open(folder / "ecdf-itse.png") as im:
        assert round(im.info["dpi"][0]) >= 150
    page = (tmp_path / "report.html").read_text()
    assert page.count("data:image/png;base64,") == len(pngs) and "image/svg" not in page


@pytest.mark.parametrize("value, words", [(["png", "jpg"], "unknown figure format 'jpg'"), (["pdf", "pdf"], "'pdf' is listed twice"),
                                          ([], "non-empty list"), ("png", "non-empty list")])  # fmt: skip
def test_a_bad_figure_formats_in_a_run_folder_is_one_line(tmp_path, value, words):
    runs, history = make_runs(tuners=("hand-pi",), plants=("ah-lag:n=2",), seeds=range(1), budget=3)
    write_run(tmp_path, runs, history)
    text = (tmp_path / "config.toml").read_text()
    (tmp_path / "config.toml").write_text(f"figure_formats = {json.dumps(value)}\n" + text)
    with pytest.raises(UsageError, match=words):
        build_report(tmp_path)


def test_the_report_shows_the_ecdf_area_and_the_performance_profile(built):
    run_dir, _ = built
    md = (run_dir / "report.md").read_text()
    assert "IOHanalyzer's AUC" in md and "Dolan–Moré performance profile" in md and "](figures/profile-itse.png)" in md
    auc = pd.read_csv(run_dir / "stats" / "ecdf_auc.csv", keep_default_na=False)
    pooled = auc[(auc["plant"] == "all") & (auc["precision"] == "all")].set_index("tuner")["auc"]
    assert f"| pso | {pooled['pso']:.3f} |" in md
    assert ((auc["auc"] >= 0) & (auc["auc"] <= 1)).all()
    profile = pd.read_csv(run_dir / "stats" / "performance_profile.csv")
    ratios = pd.read_csv(run_dir / "stats" / "performance_ratios.csv")
    # rho at tau = 1 is the share of plants where the tuner's median is the best
    for tuner, g in ratios.groupby("tuner"):
        first = profile[(profile["tuner"] == tuner) & (profile["tau"] == 1.0)]["rho"].iloc[0]
        assert first == pytest.approx((g["ratio"] == 1.0).mean())
    assert ratios.loc[(ratios["tuner"] == "ziegler-nichols") & (ratios["plant"] == "stepper"), "ratio"].iloc[0] == math.inf


def test_a_multi_objective_study_whose_every_case_failed_still_reports(tmp_path):
    # its error rows carry a cost (inf) and no hypervolume: the summary and its LaTeX table still have the cost
    _, history = make_runs(tuners=("random-search",), plants=("ah-lag:n=2",), seeds=range(1), budget=3)
    rows = [case_row("random-search", "ah-lag:n=2", s, "itse,iae", "servo", math.inf, 3, status="error",
                     message="RuntimeError: boom") for s in range(2)]  # fmt: skip
    write_run(tmp_path, pd.DataFrame(rows), history.iloc[:0])
    config = tmp_path / "config.toml"
    config.write_text(config.read_text().replace('objectives = ["itse,iae"]', 'objectives = [["itse", "iae"]]'))
    md = build_report(tmp_path).with_suffix(".md").read_text()
    assert "RuntimeError: boom" in md
    assert "& cost median & cost IQR &" in (tmp_path / "summary.tex").read_text()
    assert "ah-lag:n=2 & random-search & inf & [inf, inf] &" in (tmp_path / "summary.tex").read_text()


def test_a_tuner_whose_runs_all_failed_is_not_taken_for_a_rule():
    from bench.reporting.report import rule_tuners

    runs = pd.DataFrame({"tuner": ["hand-pi", "dies", "dies", "pso", "ziegler-nichols"],
                         "status": ["ok", "error", "error", "ok", "not-applicable"], "n_evals": [1, 0, 1, 400, 0]})  # fmt: skip
    assert rule_tuners(runs) == {"hand-pi"}  # "dies" failed at its first evaluation: no evidence it is a rule


def test_a_failures_vast_message_is_written_out_once_shortened_and_kept_whole_in_the_runs():
    from bench.reporting.report import MESSAGE_SHOWN_LENGTH, Doc, render_markdown, section_failures

    vast = "RuntimeError: " + "x" * 200_000
    runs = pd.DataFrame([case_row("t", "p", s, "itse", "servo", math.inf, 4, status="error", message=vast,
                                  traceback=f'  File "t.py", line 1, in ask\n    raise RuntimeError(x)\n{vast}')
                         for s in range(2)]
                        + [case_row("r", "p", 0, "itse", "servo", math.inf, 4, status="not-applicable", message=vast)])  # fmt: skip
    doc = Doc()
    section_failures(doc, runs)
    text = render_markdown(doc, Path("."))
    assert len(text) < 6 * MESSAGE_SHOWN_LENGTH + 2_000 and text.count(f"({len(vast)} characters)") == 4
    assert "raise RuntimeError(x)" in text and "2 case(s) ended in an error" in text
    assert runs["message"].str.len().min() == len(vast)  # the report shortens what it shows, not the data


def test_a_long_plant_specs_file_names_stay_within_a_file_systems_limit():
    # grinding with every parameter set spelt out is 337 characters: its step figure's name was too long to write
    spec = "grinding:" + ",".join(f"p{i}={20 + i}.000000000000004" for i in range(16))
    name = f"step-itse-load-{figures.slug(spec)}.png"
    assert len(spec) > 300 and len(name.encode()) < 255 and figures.slug(spec).startswith("grinding_p0=20.000000000000004")
    assert figures.slug(spec) != figures.slug(spec[:-1] + "5")  # the hash tells apart specs that differ at their end
    assert figures.slug("ah-lag:n=2") == "ah-lag_n=2"  # a short one as before
