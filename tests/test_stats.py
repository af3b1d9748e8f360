"""Statistical comparison: tests against independent computations and the edge cases."""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
import pytest
import scipy.stats
from tests.synthetic import case_row, make_runs

from bench import stats


def test_a12_equals_the_mann_whitney_u_statistic_over_mn():
    rng = np.random.default_rng(0)
    x, y = rng.integers(0, 5, 12).astype(float), rng.integers(1, 6, 9).astype(float)  # with ties
    u = scipy.stats.mannwhitneyu(y, x).statistic  # counts y > x, ties one half
    assert stats.a12(x, y) == pytest.approx(u / (len(x) * len(y)))
    assert stats.a12(x, y) + stats.a12(y, x) == pytest.approx(1.0)


@pytest.mark.parametrize(("a", "name"), [(0.5, "negligible"), (0.57, "small"), (0.36, "medium"), (0.71, "large"), (0.2, "large")])
def test_a12_magnitudes(a, name):
    assert stats.magnitude(a) == name


def test_critical_difference_matches_demsar():
    # Demšar (2006), section 3.2.4: k = 4 classifiers, N = 14 data sets, CD = 1.25 at alpha = 0.05
    assert stats.critical_difference(4, 14) == pytest.approx(1.25, abs=0.005)


def test_friedman_matches_the_textbook_statistic_and_ranks():
    runs, _ = make_runs(tuners=("a", "b", "c", "d"), plants=("p", "q"), seeds=range(5), scale={"a": 1, "b": 1.05, "c": 1.1, "d": 1.2})
    c = stats.compare(runs, "itse", "servo")
    n, k = c.values.shape
    R = c.ranks.mean().to_numpy()
    chi2 = 12 * n / (k * (k + 1)) * (np.sum(R**2) - k * (k + 1) ** 2 / 4)  # no ties in continuous data
    assert c.friedman[0] == pytest.approx(chi2)
    assert c.mean_ranks.is_monotonic_increasing


def test_wilcoxon_holm_against_scipy_and_a_hand_holm():
    rng = np.random.default_rng(1)
    values = pd.DataFrame(rng.random((15, 3)) + [0.0, 0.1, 0.5], columns=["a", "b", "c"])
    table = stats.wilcoxon_holm(values)
    raw = [scipy.stats.wilcoxon(values[a] - values[b], zero_method="zsplit").pvalue for a, b in [("a", "b"), ("a", "c"), ("b", "c")]]
    np.testing.assert_allclose(table["p_value"], raw)
    order = np.argsort(raw)
    holm = np.empty(3)
    holm[order] = np.minimum(1, np.maximum.accumulate(np.array(raw)[order] * [3, 2, 1]))
    np.testing.assert_allclose(table["p_holm"], holm)
    assert (table["a_better"] + table["ties"] + table["a_worse"] == 15).all()


def test_failures_rank_last_and_the_tests_are_invariant_to_their_value():
    runs, _ = make_runs(tuners=("a", "b", "c"), plants=("p",), seeds=range(8))
    runs.loc[(runs["tuner"] == "a") & (runs["seed"] < 3), ["cost", "stable"]] = [math.inf, False]
    runs.loc[(runs["tuner"] == "b") & (runs["seed"] < 2), ["cost", "stable"]] = [math.inf, False]
    c = stats.compare(runs, "itse", "servo")
    v = c.values.to_numpy()
    assert np.all(c.ranks.to_numpy()[np.isinf(v)] >= 2.5)  # a failure is last, or tied last with another
    big = np.where(np.isinf(v), 1e6, v)  # any value larger than every finite cost gives the same ranks
    assert c.friedman[1] == pytest.approx(scipy.stats.friedmanchisquare(*big.T).pvalue)
    # two failures on one block are a tie (difference 0), not NaN
    row = c.pair("a", "b")
    assert row["ties"] == 2 and np.isfinite(row["p_value"])


def test_not_applicable_tuner_is_excluded_overall_and_compared_where_it_applies():
    runs, _ = make_runs(tuners=("a", "b", "rule"), plants=("p", "q"), seeds=range(4))
    na = (runs["tuner"] == "rule") & (runs["plant"] == "q")
    runs.loc[na, ["status", "cost", "stable"]] = ["not-applicable", math.inf, False]
    overall = stats.compare(runs, "itse", "servo")
    assert overall.excluded == {"rule": "not applicable on q"}
    assert set(overall.tuners) == {"a", "b"}
    assert "rule" in stats.compare(runs, "itse", "servo", "p").tuners
    assert "Excluded: rule (not applicable on q)" in stats.verdict(overall)


def test_errors_count_as_failures():
    runs, _ = make_runs(tuners=("a", "b", "c"), plants=("p",), seeds=range(6))
    runs.loc[runs["tuner"] == "a", "status"] = "error"  # best costs on paper, but every case raised
    c = stats.compare(runs, "itse", "servo")
    assert c.tuners[-1] == "a" and np.all(np.isinf(c.values["a"]))


def test_verdict_names_the_winner_its_significance_and_effect():
    runs, _ = make_runs(tuners=("good", "mid", "bad"), plants=("p", "q"), seeds=range(10))
    c = stats.compare(runs, "itse", "servo")
    text = stats.verdict(c)
    assert text.startswith("good ranks first on ITSE over all plants (mean rank 1.00 of 3, 20 blocks)")
    assert "Its difference from mid (second, mean rank 2.00) is significant at p=" in text
    assert "A12=1.00 (large, in favour of good)" in text
    assert "good is significantly better than each of the other 2 tuners" in text


def test_too_few_tuners_or_blocks_say_so():
    runs, _ = make_runs(tuners=("solo",), plants=("p",), seeds=range(3))
    c = stats.compare(runs, "itse", "servo")
    assert c.friedman is None and c.nemenyi is None and c.wilcoxon.empty
    assert "nothing to compare" in stats.verdict(c)
    one_block, _ = make_runs(tuners=("a", "b", "c"), plants=("p",), seeds=range(1))
    c = stats.compare(one_block, "itse", "servo")
    assert c.friedman is None and "at least 2" in stats.verdict(c)
    few, _ = make_runs(tuners=("a", "b", "c"), plants=("p",), seeds=range(4))
    assert "smallest two-sided Wilcoxon p-value is 0.12" in stats.verdict(stats.compare(few, "itse", "servo"))
    two, _ = make_runs(tuners=("a", "b"), plants=("p",), seeds=range(6))
    c = stats.compare(two, "itse", "servo")
    assert c.friedman is None and c.nemenyi is not None and len(c.wilcoxon) == 1


def test_all_ties_do_not_crash():
    rows = [case_row(t, "p", s, "itse", "servo", 1.0, 5) for t in ("a", "b", "c") for s in range(4)]
    c = stats.compare(pd.DataFrame(rows), "itse", "servo")
    assert c.friedman is None and "tie" in " ".join(c.notes)
    assert (c.wilcoxon["p_value"] == 1.0).all()


def test_tables_are_long_and_complete():
    runs, _ = make_runs(tuners=("a", "b", "c"), plants=("p", "q"), seeds=range(5))
    t = stats.tables(stats.compare_all(runs, metrics=()))
    assert list(t["friedman"]["scope"]) == ["all", "p", "q"]
    assert len(t["wilcoxon_holm"]) == 3 * 3 and len(t["a12"]) == 3 * 6 and len(t["nemenyi"]) == 3 * 6
    assert len(t["mean_ranks"]) == 9 and len(t["verdicts"]) == 3
    # overall A12 is the mean of the per-plant values
    a12 = t["a12"].set_index(["scope", "tuner_a", "tuner_b"])["a12"]
    assert a12[("all", "a", "b")] == pytest.approx((a12[("p", "a", "b")] + a12[("q", "a", "b")]) / 2)


def test_secondary_metrics_compare_the_same_controllers_on_another_integral():
    runs, _ = make_runs(tuners=("a", "b", "c"), plants=("p",), seeds=range(6))
    runs["IAE"] = -runs["cost"]  # reverses the order
    runs.loc[(runs["tuner"] == "c") & (runs["seed"] == 0), "stable"] = False  # unstable: inf on every metric
    comparisons = stats.compare_all(runs)
    assert [c.metric for c in comparisons] == ["ITSE"] * 2 + ["ISE"] * 2 + ["IAE"] * 2 + ["ITAE"] * 2
    iae = next(c for c in comparisons if c.metric == "IAE" and c.scope == "all")
    assert iae.tuners[0] == "c" and np.isinf(iae.values.loc[("p", 0), "c"])
    assert stats.verdict(iae).startswith("c ranks first on IAE")


def test_the_verdict_says_which_way_the_effect_points():
    assert stats.favour(0.10, "nelder-mead", "fuzzy-pso") == ", in favour of fuzzy-pso"
    assert stats.favour(0.80, "nelder-mead", "fuzzy-pso") == ", in favour of nelder-mead"
    assert stats.favour(0.52, "nelder-mead", "fuzzy-pso") == ""
