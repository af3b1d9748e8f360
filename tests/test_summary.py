"""Summary tables, fixed-budget and fixed-target views on hand-made runs."""

from __future__ import annotations

import math
import re
import shutil
import subprocess

import numpy as np
import pandas as pd
import pytest
from tests.synthetic import case_row, make_runs

from bench.reporting.summary import (
    best_so_far,
    describe,
    ecdf_auc,
    ecdf_curves,
    first_hits,
    fixed_budget_table,
    latex_table,
    performance_profile,
    quantile,
    reference_gaps,
    summary_table,
    TARGET_PRECISIONS,
)


def history_rows(tuner, plant, seed, values, objective="itse", scenario="servo"):
    return [{"tuner": tuner, "plant": plant, "seed": seed, "objective": objective, "scenario": scenario,
             "eval": e + 1, "best": float(v)} for e, v in enumerate(values)]  # fmt: skip


def test_quantile_treats_inf_as_the_largest_value():
    assert quantile([1.0, 3.0], 0.5) == 2.0
    assert quantile([1.0, math.inf], 0.5) == math.inf
    assert quantile([1.0, math.inf, math.inf], 0.75) == math.inf  # numpy alone gives NaN here
    np.testing.assert_array_equal(quantile([[1.0, math.inf], [3.0, math.inf]], 0.5, axis=0), [2.0, math.inf])
    assert quantile([1.0, 3.0, math.inf], 0.5) == 3.0  # the infinite neighbour has no weight here


def test_quantile_equals_numpy_on_finite_data():
    rng = np.random.default_rng(3)
    for n in (1, 2, 5, 20):
        x, q = rng.random((n, 3)), rng.random(5)
        np.testing.assert_allclose(quantile(x, q, axis=0), np.quantile(x, q, axis=0))
        np.testing.assert_allclose(quantile(x[:, 0], q), np.quantile(x[:, 0], q))


def test_describe_counts_inf_in_order_statistics_and_not_in_the_mean():
    d = describe(np.array([1.0, 2.0, 3.0, math.inf]))
    assert d["median"] == 2.5 and d["q25"] == 1.75 and d["q75"] == math.inf
    assert d["mean"] == 2.0 and d["std"] == 1.0 and d["min"] == 1.0 and d["max"] == math.inf
    assert d["n_finite"] == 3
    assert describe(np.array([math.inf]))["mean"] == math.inf


def test_summary_statistics_match_an_independent_computation():
    runs, _ = make_runs(tuners=("a", "b"), plants=("p",), seeds=range(7))
    s = summary_table(runs).set_index("tuner")
    for tuner in ("a", "b"):
        v = runs.loc[runs["tuner"] == tuner, "ITSE"].to_numpy()
        assert s.loc[tuner, "ITSE.mean"] == pytest.approx(v.mean())
        assert s.loc[tuner, "ITSE.std"] == pytest.approx(np.std(v, ddof=1))
        assert s.loc[tuner, "ITSE.median"] == pytest.approx(np.median(v))
        assert s.loc[tuner, "ITSE.q25"] == pytest.approx(pd.Series(v).quantile(0.25))
        assert s.loc[tuner, "ITSE.max"] == v.max()
    assert list(s["success_rate"]) == [1.0, 1.0]
    assert list(s["status"]) == ["ok", "ok"]


def test_summary_separates_failures_from_not_applicable():
    rows = [case_row("rule", "p", 0, "itse", "servo", math.inf, 1, status="not-applicable", message="no delay"),
            case_row("rule", "p", 1, "itse", "servo", math.inf, 1, status="not-applicable", message="no delay"),
            case_row("opt", "p", 0, "itse", "servo", 1.0, 10),
            case_row("opt", "p", 1, "itse", "servo", math.inf, 10),  # unstable
            case_row("opt", "p", 2, "itse", "servo", math.inf, 10, status="error", message="boom"),
            case_row("opt", "p", 3, "itse", "servo", 3.0, 10)]  # fmt: skip
    runs = pd.DataFrame(rows)
    runs.loc[3, "on_boundary"] = True
    s = summary_table(runs).set_index("tuner")
    assert s.loc["rule", "status"] == "not-applicable" and np.isnan(s.loc["rule", "success_rate"])
    assert s.loc["opt", "success_rate"] == 0.5  # 2 of the 4 applicable cases are ok and stable
    assert s.loc["opt", "n_error"] == 1 and s.loc["rule", "n_not_applicable"] == 2
    assert s.loc["opt", "n_never_stable"] == 1 and s.loc["rule", "n_never_stable"] == 0  # the unstable run, not the error
    assert s.loc["opt", "ITSE.median"] == math.inf  # over the 4 applicable runs: 1, 3, inf (unstable), inf (error)
    assert s.loc["opt", "ITSE.min"] == 1.0 and s.loc["opt", "ITSE.mean"] == 2.0  # mean over the finite values
    assert s.loc["opt", "ITSE.mean"] == 2.0 and s.loc["opt", "ITSE.n_finite"] == 2
    assert s.loc["opt", "boundary_rate"] == pytest.approx(1 / 3)
    tex = latex_table(summary_table(runs))
    assert "not applicable" in tex and r"\toprule" in tex


def test_the_reports_summary_shows_no_mean_of_no_finite_value():
    from bench.reporting.report import summary_display

    rows = [case_row("opt", "p", 0, "itse", "servo", 1.0, 10), case_row("opt", "p", 1, "itse", "servo", 3.0, 10),
            *(case_row("lost", "p", s, "itse", "servo", math.inf, 10) for s in (0, 1))]  # fmt: skip
    shown = summary_display(summary_table(pd.DataFrame(rows)), "itse", "servo").set_index("tuner")["ITSE mean ± std"]
    assert shown["opt"] == "2 ± 1.414" and shown["lost"] == "--"  # the std over the finite values, ddof 1


UNESCAPE = {r"\textbackslash ": "\\", r"\textasciitilde ": "~", r"\textasciicircum ": "^", r"\&": "&", r"\%": "%",
            r"\$": "$", r"\#": "#", r"\_": "_", r"\{": "{", r"\}": "}"}  # fmt: skip


def unescape(cell: str) -> str:
    """LaTeX text back to the plain string it typesets (the escapes of a table cell only)."""
    pattern = "|".join(re.escape(k) for k in UNESCAPE)
    return re.sub(pattern, lambda m: UNESCAPE[m[0]], cell.strip())


def body_rows(tex: str) -> list[list[str]]:
    lines = tex.split(r"\midrule")[1].split(r"\bottomrule")[0].strip().splitlines()
    return [re.split(r"(?<!\\)&", line.removesuffix(r"\\").strip()) for line in lines]


def test_latex_table_escapes_every_special_and_bolds_the_best_per_plant():
    nasty_tuner, nasty_plant = r"pso{w=0.3}~c1^2 $x$ #1 50% a_b & \cmd", "p:k=1_{x}"
    runs = pd.DataFrame([case_row(nasty_tuner, nasty_plant, 0, "itse", "servo", 1.0, 10),
                         case_row("b", nasty_plant, 0, "itse", "servo", 2.0, 10),
                         case_row("b", "q", 0, "itse", "servo", 3.0, 10)])  # fmt: skip
    tex = latex_table(summary_table(runs))
    rows = body_rows(tex)
    assert [unescape(r[1]) for r in rows] == [nasty_tuner, "b", "b"]
    assert [unescape(r[0]) for r in rows] == [nasty_plant, nasty_plant, "q"]
    assert [r[2].strip() for r in rows] == [r"\textbf{1}", "2", r"\textbf{3}"]  # the best median of each plant
    body = "".join(c for r in rows for c in r)
    assert re.fullmatch(r"([^{}~^$#%&_\\]|\\[{}$#%&_]|\\text\w+( |\{[^{}]*\}))*", body)  # no raw special left


def test_optional_metrics_are_summarised_when_present():
    runs, _ = make_runs(tuners=("a",), plants=("p",), seeds=range(3))
    assert "Ms.median" not in summary_table(runs.drop(columns=["gain_margin", "phase_margin_deg", "Ms"]))
    runs["Ms"] = [1.2, 1.4, 1.6]
    assert summary_table(runs)["Ms.median"].iloc[0] == pytest.approx(1.4)


def tiny_run():
    """Two tuners on one block, budget 4: a converges to 1.0 at eval 3, b stops at 1.1 after 2 evals."""
    runs = pd.DataFrame([case_row("a", "p", 0, "itse", "servo", 1.0, 4),
                         case_row("b", "p", 0, "itse", "servo", 1.1, 4),
                         case_row("rule", "p", 0, "itse", "servo", 2.0, 4)])  # fmt: skip
    runs.loc[1, "n_evals"] = 2
    runs.loc[2, "n_evals"] = 0
    history = pd.DataFrame(history_rows("a", "p", 0, [math.inf, 3.0, 1.0, 1.0]) + history_rows("b", "p", 0, [5.0, 1.1]))
    return runs, history


def test_best_so_far_pads_early_stops_and_fills_rules_without_history():
    runs, history = tiny_run()
    _, curves = best_so_far(history, runs)
    np.testing.assert_array_equal(curves[0], [math.inf, 3.0, 1.0, 1.0])
    np.testing.assert_array_equal(curves[1], [5.0, 1.1, 1.1, 1.1])  # stopped after 2: keeps its best
    np.testing.assert_array_equal(curves[2], [2.0] * 4)  # no evaluations: its cost from the start
    runs.loc[0, "status"] = "error"
    assert np.all(np.isinf(best_so_far(history, runs)[1][0]))  # an error proposes nothing
    runs.loc[2, "feasible"] = False  # a rule that breaks a constraint: inf from the start, as the statistics rank it
    assert np.all(np.isinf(best_so_far(history, runs)[1][2]))
    runs.loc[1, "feasible"] = False  # a history (a multi-objective case's: an empty front's 1) does not outrank it
    assert np.all(np.isinf(best_so_far(history, runs)[1][1]))


def test_fixed_budget_medians_at_budget_fractions():
    runs, history = tiny_run()
    cases, curves = best_so_far(history, runs)
    t = fixed_budget_table(cases, curves).set_index("tuner")
    # 10 % and 25 % of 4 evaluations -> after 1; 50 % -> 2; 100 % -> 4
    assert t.loc["a", "median@10%"] == math.inf and t.loc["a", "median@50%"] == 3.0 and t.loc["a", "median@100%"] == 1.0
    assert t.loc["b", "median@25%"] == 5.0 and t.loc["b", "median@100%"] == 1.1
    assert t.loc["b", "rel@100%"] == pytest.approx(0.1) and t.loc["a", "rel@100%"] == 0.0
    pooled = fixed_budget_table(cases, curves, by=["objective", "scenario", "tuner"])
    assert "plant" not in pooled and len(pooled) == 3


def test_first_hits_and_ecdf():
    runs, history = tiny_run()
    cases, curves = best_so_far(history, runs)
    hits = first_hits(cases, curves).set_index(["tuner", "precision"])["hit_eval"]
    assert hits[("a", 0.01)] == 3 and hits[("a", 0.20)] == 3
    assert hits[("b", 0.05)] == math.inf and hits[("b", 0.20)] == 2  # 1.1 is within 20 % of 1.0, not 5 %
    assert hits[("rule", 0.20)] == math.inf
    ecdf = ecdf_curves(first_hits(cases, curves), 4)
    b = ecdf[(ecdf["tuner"] == "b") & (ecdf["precision"] == "all")].set_index("evals")["fraction"]
    assert b[1] == 0.0 and b[2] == pytest.approx(1 / 3) and b[4] == pytest.approx(1 / 3)
    for _, g in ecdf.groupby(["tuner", "precision"]):
        assert np.all(np.diff(g["fraction"]) >= 0)


def test_blocks_where_every_tuner_failed_have_no_target():
    runs = pd.DataFrame([case_row("a", "p", 0, "itse", "servo", math.inf, 2), case_row("a", "p", 1, "itse", "servo", 1.0, 2)])
    history = pd.DataFrame(history_rows("a", "p", 0, [math.inf] * 2) + history_rows("a", "p", 1, [2.0, 1.0]))
    hits = first_hits(*best_so_far(history, runs))
    assert set(hits["seed"]) == {1}


@pytest.mark.skipif(shutil.which("pdflatex") is None, reason="no TeX engine installed")
def test_latex_table_compiles(tmp_path):
    runs = pd.DataFrame([case_row(r"pso{w}~^ $#% a_b & \x", "p_1", 0, "itse", "servo", 1.0, 10)])
    doc = (
        "\\documentclass{article}\\usepackage{booktabs}\\begin{document}\n"
        + latex_table(summary_table(runs))
        + "\\end{document}\n"
    )
    (tmp_path / "t.tex").write_text(doc)
    done = subprocess.run(
        ["pdflatex", "-interaction=nonstopmode", "-halt-on-error", "t.tex"], cwd=tmp_path, capture_output=True, text=True
    )
    assert done.returncode == 0, done.stdout[-2000:]


def references_for(runs, factor=0.9):
    """A references table for a synthetic run: ``factor`` times the cheapest tuner's cost on every block."""
    blocks = runs.groupby(["objective", "scenario", "plant", "seed"], sort=False)["cost"].min().reset_index()
    return blocks.assign(cost=factor * blocks["cost"])


def fixed_target_tables(runs, history, references):
    cases, curves = best_so_far(history, runs)
    hits = first_hits(cases, curves, references=references)
    return {"hits": hits, "ecdf": ecdf_curves(hits, curves.shape[1]),
            "budget": fixed_budget_table(cases, curves, references=references),
            "overall": fixed_budget_table(cases, curves, by=["objective", "scenario", "tuner"], references=references)}  # fmt: skip


@pytest.mark.parametrize("fixed", [True, False])
def test_adding_a_tuner_changes_no_other_tuner_s_targets_when_they_are_fixed(fixed):
    runs, history = make_runs(tuners=("good", "mid", "bad"), seeds=range(5), budget=16)
    references = references_for(runs) if fixed else None
    full = fixed_target_tables(runs, history, references)
    keep = runs["tuner"] != "good"  # the best tuner: without fixed references it sets every target
    part = fixed_target_tables(
        runs[keep].reset_index(drop=True), history[history["tuner"] != "good"].reset_index(drop=True), references
    )
    same = []
    for name, table in part.items():
        other = full[name][full[name]["tuner"] != "good"].reset_index(drop=True)
        same.append(table.reset_index(drop=True).equals(other))
    assert all(same) if fixed else not any(same)  # the moving targets of the fallback do change


def test_targets_and_excess_are_relative_to_the_reference():
    runs, history = tiny_run()
    cases, curves = best_so_far(history, runs)
    refs = pd.DataFrame({"objective": ["itse"], "scenario": ["servo"], "plant": ["p"], "seed": [0], "cost": [0.5]})
    hits = first_hits(cases, curves, references=refs).set_index(["tuner", "precision"])
    assert hits.loc[("a", 0.20), "target"] == pytest.approx(0.6) and hits.loc[("a", 0.20), "hit_eval"] == math.inf
    t = fixed_budget_table(cases, curves, references=refs).set_index("tuner")
    assert t.loc["a", "rel@100%"] == pytest.approx(1.0) and t.loc["b", "rel@100%"] == pytest.approx(1.2)
    assert t.loc["rule", "rel@100%"] == pytest.approx(3.0)
    no_block = refs.assign(seed=7)  # a reference for another block: this one has no target
    assert first_hits(cases, curves, references=no_block).empty
    assert np.isnan(fixed_budget_table(cases, curves, references=no_block)["rel@100%"]).all()
    assert first_hits(cases, curves, references=refs.assign(cost=0.0)).empty  # every target would be 0


def test_a_study_has_no_target_of_one_or_more():
    # a study's cost is at most 1, what an empty front has: a target of 1 or more (a reference of 1, a grid front
    # without volume; or 0.88 at 20 %) every case meets at its first evaluation, feasible or not
    runs, history = tiny_run()
    runs["objective"], history["objective"] = "itse,Ms", "itse,Ms"
    cases, curves = best_so_far(history, runs)
    refs = pd.DataFrame({"objective": ["itse,Ms"], "scenario": ["servo"], "plant": ["p"], "seed": [0], "cost": [1.0]})
    assert first_hits(cases, curves, references=refs).empty
    near = first_hits(cases, curves, references=refs.assign(cost=0.88))
    assert sorted(set(near["precision"])) == [p for p in TARGET_PRECISIONS if 0.88 * (1 + p) < 1.0]
    assert set(first_hits(cases, curves, references=refs.assign(cost=0.5))["precision"]) == set(TARGET_PRECISIONS)
    from bench.reporting.summary import has_target

    reference = [np.nan, np.inf, 0.0, 0.5, 0.95, 0.995, 1.0, 1.2]
    assert has_target(reference, True, 0.01).tolist() == [False, False, False, True, True, False, False, False]
    assert has_target(reference, True, 0.20).tolist() == [False, False, False, True, False, False, False, False]
    assert has_target(reference, False, 0.20).tolist() == [False, False, False, True, True, True, True, True]


def test_reference_gaps_flag_the_cases_below_the_reference():
    runs = pd.DataFrame([case_row("a", "p", 0, "itse", "servo", 1.0, 4), case_row("a", "p", 1, "itse", "servo", 2.0, 4),
                         case_row("a", "p", 2, "itse", "servo", math.inf, 4), case_row("b", "p", 0, "itse", "servo", 0.999999, 4),
                         case_row("b", "p", 1, "itse", "servo", 0.98, 4), case_row("b", "p", 2, "itse", "servo", 3.0, 4)])  # fmt: skip
    refs = pd.DataFrame({"objective": "itse", "scenario": "servo", "plant": "p", "seed": [0, 1, 2], "cost": [1.0, 1.0, 2.0]})
    g = reference_gaps(runs, refs, tolerance=1e-5).set_index("tuner")
    assert g.loc["a", "gap_pct.median"] == pytest.approx(100.0) and g.loc["a", "n_beat_reference"] == 0  # gaps 0, 100, inf
    assert g.loc["b", "n_beat_reference"] == 1  # 0.98 < 1 - 1e-5; 0.999999 is within the tolerance
    assert g.loc["b", "best_gap_pct"] == pytest.approx(-2.0) and g.loc["b", "gap_pct.median"] == pytest.approx(-1e-4)
    assert g.loc["a", "reference.median"] == 1.0 and np.isnan(g.loc["a", "best_gap_pct"])


def test_a_studys_reference_of_1_is_a_reference_like_any_other():
    # 1: the grid's feasible front has no volume. A front with some beats it, and its gap (-100 HV/1.21, in %) says by
    # how much; only the fixed targets drop such a block, since an empty front meets a target of 1 or more at once
    runs, history = tiny_run()
    runs["objective"], history["objective"] = "itse,Ms", "itse,Ms"
    runs["cost"] = [0.4, 1.0, 0.8]
    refs = pd.DataFrame({"objective": ["itse,Ms"], "scenario": ["servo"], "plant": ["p"], "seed": [0], "cost": [1.0]})
    g = reference_gaps(runs, refs, tolerance=1e-5).set_index("tuner")
    assert g["gap_pct.median"].tolist() == pytest.approx([-60.0, 0.0, -20.0])
    assert g["n_beat_reference"].tolist() == [1, 0, 1]  # an empty front (cost 1) ties with it


def test_an_infeasible_case_neither_beats_the_reference_nor_has_a_finite_gap():
    # a rule that breaks the constraint may be cheaper than the best feasible fixed PI; it has not solved the problem
    runs = pd.DataFrame([case_row("rule", "p", 0, "itse", "servo", 0.5, 1), case_row("rule", "p", 1, "itse", "servo", 1.5, 1)])
    runs["feasible"] = [False, True]
    refs = pd.DataFrame({"objective": "itse", "scenario": "servo", "plant": "p", "seed": [0, 1], "cost": [1.0, 1.0]})
    g = reference_gaps(runs, refs, tolerance=1e-5).iloc[0]
    assert g["n_beat_reference"] == 0 and g["gap_pct.min"] == pytest.approx(50.0) and g["gap_pct.median"] == math.inf
    assert reference_gaps(runs.drop(columns="feasible"), refs, tolerance=1e-5).iloc[0]["n_beat_reference"] == 1


def test_ecdf_auc_of_a_step_and_of_the_tiny_run():
    # every target first reached at evaluation 3 of 10: F = 0, 0, 1, ..., 1 -> area 8 / 10
    hits = pd.DataFrame({"objective": "itse", "scenario": "servo", "plant": "p", "tuner": "a", "seed": [0, 1],
                         "precision": 0.05, "target": 1.0, "hit_eval": [3.0, 3.0]})  # fmt: skip
    auc = ecdf_auc(hits, 10).set_index(["plant", "precision"])["auc"]
    assert auc[("p", "0.05")] == pytest.approx(0.8) and auc[("all", "all")] == pytest.approx(0.8)
    hits.loc[1, "hit_eval"] = math.inf  # half the pairs never reached: the ECDF steps to 1/2 only
    assert ecdf_auc(hits, 10).set_index(["plant", "precision"]).loc[("p", "0.05"), "auc"] == pytest.approx(0.4)
    runs, history = tiny_run()
    cases, curves = best_so_far(history, runs)
    auc = ecdf_auc(first_hits(cases, curves), 4).set_index(["tuner", "plant", "precision"])["auc"]
    # a reaches every target at eval 3 -> 2/4; b reaches only the 20 % target, at eval 2 -> (3/4) / 3; rule none
    assert auc[("a", "p", "all")] == pytest.approx(0.5) and auc[("b", "p", "0.2")] == pytest.approx(0.75)
    assert auc[("b", "all", "all")] == pytest.approx(0.25) and auc[("rule", "all", "all")] == 0.0
    # the AUC is the mean of the ECDF over every evaluation 1..width
    ecdf = ecdf_curves(first_hits(cases, curves), 4, n_points=4)
    for tuner in ("a", "b", "rule"):
        f = ecdf[(ecdf["tuner"] == tuner) & (ecdf["precision"] == "all")]
        assert list(f["evals"]) == [1, 2, 3, 4] and f["fraction"].mean() == pytest.approx(auc[(tuner, "all", "all")])


def test_performance_profile_on_three_plants_by_hand():
    medians = {"p1": {"a": 1.0, "b": 2.0, "c": 4.0}, "p2": {"a": 3.0, "b": 1.5, "c": math.inf},
               "p3": {"a": 2.0, "b": 2.0, "c": 1.0}}  # fmt: skip
    rows = [case_row(t, p, seed, "itse", "servo", m, 10) for p, by in medians.items() for t, m in by.items() for seed in (0,)]
    runs = pd.DataFrame(rows + [case_row("c", "p3", 1, "itse", "servo", 1.0, 10, status="not-applicable")])
    ratios, profile = performance_profile(runs)
    r = ratios.set_index(["plant", "tuner"])["ratio"]
    assert r[("p1", "c")] == 4.0 and r[("p2", "a")] == 2.0 and r[("p2", "c")] == math.inf and r[("p3", "a")] == 2.0
    rho = {t: dict(zip(g["tau"], g["rho"])) for t, g in profile.groupby("tuner")}
    assert list(profile.loc[profile["tuner"] == "a", "tau"]) == [1.0, 2.0, 4.0]  # the steps: every finite ratio
    # a: ratios 1, 2, 2; b: 2, 1, 2; c: 4, inf, 1
    assert rho["a"] == {1.0: pytest.approx(1 / 3), 2.0: 1.0, 4.0: 1.0}
    assert rho["b"] == {1.0: pytest.approx(1 / 3), 2.0: 1.0, 4.0: 1.0}
    assert rho["c"] == {1.0: pytest.approx(1 / 3), 2.0: pytest.approx(1 / 3), 4.0: pytest.approx(2 / 3)}  # never 1: failed p2


def test_performance_profile_counts_errors_and_inapplicable_tuners_as_failures():
    runs = pd.DataFrame([case_row("a", "p", 0, "itse", "servo", 2.0, 10), case_row("a", "p", 1, "itse", "servo", 2.0, 10),
                         case_row("b", "p", 0, "itse", "servo", 1.0, 10), case_row("b", "p", 1, "itse", "servo", 1.0, 10, status="error"),
                         case_row("rule", "p", 0, "itse", "servo", 1.0, 10, status="not-applicable"),
                         case_row("a", "q", 0, "itse", "servo", math.inf, 10), case_row("b", "q", 0, "itse", "servo", math.inf, 10),
                         case_row("rule", "q", 0, "itse", "servo", math.inf, 10)])  # fmt: skip
    r = performance_profile(runs)[0].set_index(["plant", "tuner"])["ratio"]
    # on p: b's median over (1, inf) is inf, so a is the best; rule is not applicable; on q every tuner failed
    assert r[("p", "a")] == 1.0 and r[("p", "b")] == math.inf and r[("p", "rule")] == math.inf
    assert np.isinf(r.xs("q")).all()


def test_performance_profile_ranks_a_controller_that_breaks_a_constraint_as_failed_and_ties_as_the_best():
    rows = [case_row("a", "p", 0, "itse", "servo", 2.0, 10), case_row("rule", "p", 0, "itse", "servo", 1.0, 10),
            case_row("a", "q", 0, "itse", "servo", 1.0, 10), case_row("rule", "q", 0, "itse", "servo", 1.0 + 5e-7, 10)]  # fmt: skip
    runs = pd.DataFrame(rows).assign(constraints="Ms<=1.4")
    runs.loc[0:1, "feasible"] = [True, False]  # on p the rule's lower cost breaks the constraint
    ratios, profile = performance_profile(runs)
    r = ratios.set_index(["plant", "tuner"])["ratio"]
    assert r[("p", "a")] == 1.0 and r[("p", "rule")] == math.inf
    assert r[("q", "a")] == r[("q", "rule")] == 1.0  # within the statistics' tie tolerance of the best
    rho1 = profile[profile["tau"] == 1.0].set_index("tuner")["rho"]
    assert rho1["a"] == 1.0 and rho1["rule"] == 0.5


def test_a_robust_runs_tuner_that_failed_everywhere_has_an_infinite_robust_cost_and_a_plain_run_none():
    rows = [case_row("a", "p", s, "itse", "servo", 2.0, 10) | {"robust_cost": 3.0} for s in (0, 1)]
    rows += [case_row("b", "p", s, "itse", "servo", math.inf, 10, status="error") for s in (0, 1)]
    robust = summary_table(pd.DataFrame(rows)).set_index("tuner")["robust_cost.median"]
    assert robust["a"] == 3.0 and robust["b"] == math.inf
    plain = summary_table(pd.DataFrame(rows).assign(robust_cost=None))["robust_cost.median"]
    assert plain.isna().all()  # a failed case does not make a run robust


def test_a_robust_case_is_stable_where_it_was_judged_on_its_k_instances():
    from bench.reporting.stats import value_table

    rows = [case_row("a", "p", 0, "itse", "servo", 2.0, 10), case_row("a", "p", 1, "itse", "servo", 3.0, 10),
            case_row("b", "p", 0, "itse", "servo", 4.0, 10), case_row("b", "p", 1, "itse", "servo", 5.0, 10)]  # fmt: skip
    runs = pd.DataFrame(rows)
    runs["robust_cost"] = [2.5, np.inf, 4.5, 5.5]
    runs["cost"] = runs["robust_cost"]
    # a: stable on the block's instance at seed 1, unstable on one of its K; b: the other way round at seed 0
    runs.loc[0, "stable"] = True
    runs.loc[2, "stable"] = False
    runs.loc[2, "ITSE"] = np.inf
    values, _ = value_table(runs, "itse", "servo")
    assert values["a"].tolist() == [2.5, np.inf] and values["b"].tolist() == [4.5, 5.5]  # the robust verdicts
    s = summary_table(runs).set_index("tuner")
    assert s.loc["a", "success_rate"] == 0.5 and s.loc["b", "success_rate"] == 1.0 and s.loc["a", "n_never_stable"] == 1
    # the block-instance metrics keep the instance's own verdict
    iae, _ = value_table(runs, "itse", "servo", metric="IAE")
    assert np.isinf(iae["b"].iloc[0]) and np.isfinite(iae["a"].iloc[1])


def test_a_failed_case_has_no_margin_in_the_statistics():
    rows = [case_row("a", "p", s, "itse", "servo", 1.0 + s, 10) for s in range(3)]
    rows.append(case_row("a", "p", 3, "itse", "servo", math.inf, 10, status="error", message="boom"))
    s = summary_table(pd.DataFrame(rows)).set_index("tuner")
    assert s.loc["a", "gain_margin.max"] == 4.0 and s.loc["a", "phase_margin_deg.min"] == 58.0  # not inf, the best
    assert s.loc["a", "ITSE.max"] == math.inf  # a cost still counts a failure as the worst
