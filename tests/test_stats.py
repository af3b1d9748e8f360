"""Statistical comparison: every figure against an independent computation, the decision rule and the edge cases."""

from __future__ import annotations

import itertools
import json
import math

import numpy as np
import pandas as pd
import pytest
import scipy.stats
from tests.synthetic import case_row, make_runs

from bench.reporting import stats

# --------------------------------------------------------------------------- effect sizes


def test_a12_equals_the_mann_whitney_u_statistic_over_mn():
    rng = np.random.default_rng(0)
    x, y = rng.integers(0, 5, 12).astype(float), rng.integers(1, 6, 9).astype(float)  # with ties
    u = scipy.stats.mannwhitneyu(y, x).statistic  # counts y > x, ties one half
    assert stats.a12(x, y) == pytest.approx(u / (len(x) * len(y)))
    assert stats.a12(x, y) + stats.a12(y, x) == pytest.approx(1.0)


def test_a12_counts_two_costs_within_the_tie_tolerance_on_two_instances_as_a_tie():
    # a pair of the default bench (ah-sotd:T=1): one instance's cost of a lies 5.3e-7 relative below another's of b
    x, y = np.array([5.0549241, 3.0]), np.array([4.0, 5.0549268])
    assert stats.a12(x, y) == 0.25 + 0.25 + 0.5 * 0.25  # x0 < y1 is a tie, x1 beats both
    assert stats.a12_matrix(x[:, None], y[:, None])[0] == stats.a12(x, y)
    assert stats.a12([1.0], [1.0 + 1.5e-6]) == 1.0 and stats.a12([np.inf], [np.inf]) == 0.5


@pytest.mark.parametrize(("a", "name"), [(0.5, "negligible"), (0.57, "small"), (0.36, "medium"), (0.71, "large"), (0.2, "large")])
def test_a12_magnitudes(a, name):
    assert stats.magnitude(a) == name


def test_bootstrap_resamples_agree_with_explicit_resampling():
    rng = np.random.default_rng(2)
    x, y = rng.integers(0, 4, (7, 3)).astype(float), rng.integers(0, 4, (7, 3)).astype(float)
    idx = stats.resample(7, draws=50, seed=5)
    counts = stats.counts(idx)
    point, boot = stats.a12_bootstrap(x, y, counts)
    d = stats.relative_difference(x, y)
    median, mboot = stats.median_bootstrap(d, counts)
    for p in range(3):
        assert point[p] == pytest.approx(stats.a12(x[:, p], y[:, p]))
        assert median[p] == np.median(d[:, p])
        for b in range(50):
            # A12's two parts on the resample: within a block over its 7 draws, across over its pairs of
            # draws from distinct blocks, weighted 1/7 and 6/7 as in the estimate
            xs, ys, blocks = x[idx[b], p], y[idx[b], p], idx[b]
            within = np.mean((xs < ys) + 0.5 * (xs == ys))
            across = [float(xs[i] < ys[j]) + 0.5 * (xs[i] == ys[j]) for i in range(7) for j in range(7) if blocks[i] != blocks[j]]
            assert boot[p, b] == pytest.approx(within / 7 + 6 / 7 * np.mean(across))
            assert mboot[p, b] == pytest.approx(np.median(d[idx[b], p]))


def test_a12_interval_covers_the_expected_a12_about_95_percent_of_the_time_when_instances_swamp_a_win():
    """b is 3 % worse on every instance, and the instances' costs spread over decades: A12's comparisons within an
    instance all favour a, those across instances mostly the instance. Resampling the blocks, a repeated instance
    must not count as two: the plain resample's interval sat 0.017 above the estimate and covered 84 %."""
    rng = np.random.default_rng(3)

    def draw(size):
        scale = rng.lognormal(0.0, 1.0, size=size)
        return scale * rng.lognormal(0.0, 0.02, size=size), 1.03 * scale * rng.lognormal(0.0, 0.02, size=size)

    x, y = draw(10**6)  # E[A12] of 20 instances: 1/20 of the within-instance part, 19/20 of the across part
    within, across = np.mean(x < y), np.mean(x < np.roll(y, 1))
    expected = within / 20 + 19 / 20 * across
    x, y = draw((20, 400))  # 400 independent studies of 20 instances
    point, boot = stats.a12_bootstrap(x, y, stats.counts(stats.resample(20)))
    ci = stats.percentile_interval(boot)
    assert 0.92 <= np.mean((ci[:, 0] <= expected) & (expected <= ci[:, 1])) <= 0.98
    assert np.all((ci[:, 0] <= point) & (point <= ci[:, 1]))
    assert abs(np.mean(boot.mean(axis=1) - point)) < 0.002


def test_bootstrap_interval_of_the_median_covers_the_true_median_about_95_percent_of_the_time():
    rng = np.random.default_rng(11)
    true_median = scipy.stats.lognorm(0.5).median() - 1.0
    samples = rng.lognormal(0.0, 0.5, size=(20, 400)) - 1.0  # 400 independent studies of 20 blocks
    _, boot = stats.median_bootstrap(samples, stats.counts(stats.resample(20)))
    ci = stats.percentile_interval(boot)
    coverage = np.mean((ci[:, 0] <= true_median) & (true_median <= ci[:, 1]))
    assert 0.88 <= coverage <= 0.99  # the percentile interval of a median of 20 is slightly liberal, never wild


def test_the_bootstrap_is_deterministic():
    runs, _ = make_runs(tuners=("a", "b", "c"), plants=("p", "q"), seeds=range(6))
    one, two = stats.compare(runs, "itse", "servo", "p"), stats.compare(runs, "itse", "servo", "p")
    assert json.dumps(one.entry) == json.dumps(two.entry)


# --------------------------------------------------------------------------- tests and corrections


def exact_wilcoxon_p(d: np.ndarray) -> float:
    """Two-sided p of the signed-rank statistic by enumerating all sign patterns of the nonzero differences, their
    midranks held (zeros ranked, a constant half to each side, as zsplit counts them)."""
    r = scipy.stats.rankdata(np.abs(d))[d != 0]
    observed = r[d[d != 0] > 0].sum()
    totals = np.array([sum(r[i] for i in range(len(r)) if signs >> i & 1) for signs in range(2 ** len(r))])
    mean = r.sum() / 2
    return float(np.mean(np.abs(totals - mean) >= abs(observed - mean) - 1e-12))


def test_wilcoxon_p_equals_the_enumerated_exact_distribution():
    d = np.array([0.31, -0.05, 0.12, 0.44, 0.27, -0.19, 0.08, 0.36, 0.22])
    _, p = stats.paired_wilcoxon(d[:, None])
    assert p[0] == pytest.approx(exact_wilcoxon_p(d), rel=1e-12)


@pytest.mark.parametrize("d", [
    [0.1, 0.1, -0.2, 0.0, 0.3, 0.3, 0.3, -0.05, 1.0, 0.2],  # ties and a zero
    [-1.0, -1.0, -1.0],  # three one-sided failures: the normal approximation gives 0.083, below the least possible 0.25
    [-1.0, -1.0, -1.0, -0.4, 0.0],
])  # fmt: skip
def test_wilcoxon_with_ties_and_zeros_on_few_blocks_is_the_exact_conditional_distribution(d):
    d = np.array(d)
    _, p = stats.paired_wilcoxon(d[:, None])
    assert p[0] == pytest.approx(exact_wilcoxon_p(d), rel=1e-12)
    assert p[0] >= 2.0 ** (1 - np.count_nonzero(d))  # never below what the signed blocks allow


def test_wilcoxon_with_ties_on_many_blocks_is_scipys_zsplit_normal_approximation():
    d = np.repeat([0.1, -0.2, 0.0, 0.3, 1.0, 0.2], 10)  # 60 blocks
    _, p = stats.paired_wilcoxon(d[:, None])
    assert p[0] == pytest.approx(scipy.stats.wilcoxon(d, zero_method="zsplit", method="approx").pvalue)


@pytest.mark.parametrize("seeds, shown", [(4, False), (5, True)])
def test_the_verdict_text_shows_bootstrap_intervals_from_five_blocks(seeds, shown):
    runs, _ = make_runs(tuners=("a", "b"), plants=("p",), seeds=range(seeds), scale={"a": 1.0, "b": 1.2})
    e = stats.compare(runs, "itse", "servo", "p").entry
    text, pair = stats.verdict(e), e["pairs"][0]
    lo, hi = pair["a12_ci"]
    assert (f"A12={stats.a12_text(pair['a12'])} [{lo:.2f}, {hi:.2f}]" in text) == shown
    assert np.all(np.isfinite(pair["a12_ci"]))  # the record keeps the interval either way


def test_one_block_decides_nothing_not_even_equivalence():
    runs = pd.DataFrame([case_row(t, "p", 0, "itse", "servo", math.inf, 10, status="error") for t in ("a", "b")])
    e = stats.compare(runs, "itse", "servo").entry
    assert e["blocks"] == 1 and [p["decision"] for p in e["pairs"]] == ["undecided"]
    assert "practically equivalent" not in stats.verdict(e) and "a, b tie for first" in stats.verdict(e)
    # a single block's bootstrap has nothing to resample: no interval is shown, only the values
    assert "A12=0.50 (negligible); median relative difference 0 %; P(better)" in stats.verdict(e)


def test_the_verdict_and_its_numbers_read_as_they_are():
    assert stats.percent(-1.0) == "-100 %" and stats.percent(0.5) == "+50 %" and stats.percent(-0.0123) == "-1.2 %"
    assert stats.pformat(0.0498) == "p=0.0498" and stats.pformat(0.05) == "p=0.05" and stats.pformat(0.012) == "p=0.012"


def test_holm_against_its_definition():
    rng = np.random.default_rng(4)
    p = np.r_[rng.random(9) ** 3, 0.02, 0.02]  # with a tie
    m = len(p)
    order = np.argsort(p, kind="stable")
    direct = np.empty(m)
    for i, k in enumerate(order):  # max over j <= i of min(1, (m - j) p_(j))
        direct[k] = max(min(1.0, (m - j) * p[order[j]]) for j in range(i + 1))
    np.testing.assert_allclose(stats.holm(p), direct)


def test_sign_test_of_eight_wins_in_nine_plants():
    assert float(stats.sign_test(8, 1)) == pytest.approx(0.0390625)  # 2 * 10 / 512
    assert float(stats.sign_test(8, 1)) == pytest.approx(scipy.stats.binomtest(8, 9).pvalue)
    assert float(stats.sign_test(0, 0)) == 1.0


def test_friedman_matches_the_textbook_statistic_and_ranks():
    runs, _ = make_runs(
        tuners=("a", "b", "c", "d"), plants=("p",), seeds=range(10), scale={"a": 1, "b": 1.05, "c": 1.1, "d": 1.2}
    )
    c = stats.compare(runs, "itse", "servo", "p")
    n, k = c.values.shape
    R = c.ranks.mean().to_numpy()
    chi2 = 12 * n / (k * (k + 1)) * (np.sum(R**2) - k * (k + 1) ** 2 / 4)  # no ties in continuous data
    assert c.entry["omnibus"]["statistic"] == pytest.approx(chi2)
    assert [r["mean_rank"] for r in c.entry["ranking"]] == sorted(R)


@pytest.mark.parametrize("ranks, statistic, p", [
    ([[1, 2, 3]] * 3, 6.0, 1 / 36),  # three blocks in one order: 1 arrangement of 6 x 6; tables: 0.028
    ([[1, 2, 3]] * 3 + [[2, 1, 3]], 6.5, 0.042),  # Friedman's table for k = 3, n = 4: P(chi2 >= 6.5) = 0.042
    ([[1, 2, 3, 4]] * 2, 6.0, 1 / 24),  # the largest statistic of 2 blocks, whose chi-square p would be 0.11
])  # fmt: skip
def test_friedman_on_few_blocks_is_the_exact_permutation_p_of_the_tables(ranks, statistic, p):
    found, p_value, method = stats.friedman(np.array(ranks, dtype=float))
    assert found == pytest.approx(statistic) and method == "exact"
    assert p_value == pytest.approx(p, abs=5e-4)


def test_friedman_draws_agree_with_the_exact_count_and_many_blocks_keep_the_chi_square(monkeypatch):
    values = np.random.default_rng(3).random((4, 5)) + 0.25 * np.arange(5)  # 120^3 arrangements: drawn
    _, drawn, method = stats.friedman(values)
    assert method == "permutation"
    monkeypatch.setattr(stats, "FRIEDMAN_EXACT", 2_000_000)
    _, exact, method = stats.friedman(values)
    assert method == "exact" and abs(drawn - exact) < 4 * math.sqrt(exact / stats.FRIEDMAN_DRAWS)  # binomial error
    many = np.random.default_rng(4).random((stats.FRIEDMAN_ASYMPTOTIC_BLOCKS, 4))
    assert stats.friedman(many)[1:] == (pytest.approx(scipy.stats.friedmanchisquare(*many.T).pvalue), "chi2")


def test_a_permutation_p_that_no_draw_reached_is_named_as_the_smallest_the_draws_give():
    values = np.tile(np.arange(1.0, 12.0), (9, 1))  # 9 blocks, 11 tuners, the same order in every block
    statistic, p, method = stats.friedman(values)
    assert method == "permutation" and p == 1 / (1 + stats.FRIEDMAN_DRAWS)
    text = stats.friedman_text({"statistic": statistic, "p": p, "p_method": method})
    assert text == ("chi2=90.0, p=5e-05, the permutation p of so few blocks: none of 20,000 draws reached the statistic, "
                    "the smallest p they give")  # fmt: skip
    reached = stats.friedman_text({"statistic": 10.0, "p": 3 / (1 + stats.FRIEDMAN_DRAWS), "p_method": method})
    assert reached.endswith("p=0.00015, the permutation p of so few blocks (20,000 draws)")


# --------------------------------------------------------------------------- Bayesian signed-rank test


@pytest.mark.parametrize(("n", "rope", "seed"), [(5, 0.01, 0), (12, 0.01, 3), (20, 0.05, 7), (9, 0.001, 1)])
def test_posterior_equals_baycomp_signed_rank_test(n, rope, seed):
    baycomp = pytest.importorskip("baycomp")
    rng = np.random.default_rng(seed)
    d = np.round(rng.normal(-0.01, 0.03, (n, 4)), 3)
    d[:, 3] = 0.0
    mine = stats.signed_rank_posterior(d, rope, draws=2000, seed=seed)
    for j in range(4):
        probs = baycomp.SignedRankTest.probs(np.zeros(n), d[:, j], rope, nsamples=2000, random_state=seed)
        np.testing.assert_allclose(mine[j], probs, atol=1e-12)


def test_the_posterior_of_many_pairs_at_once_equals_that_of_a_few_at_a_time():
    # more than FEW_PAIRS columns sum the products of the weights, a few the quadratic forms: the same winners
    rng = np.random.default_rng(5)
    for n in (3, 12, 30):
        d = np.round(rng.normal(-0.005, 0.01, (n, 3 * stats.FEW_PAIRS)), 3)
        d[:, 0], d[:, 1] = 0.0, 0.01  # no difference, and every sum on the ROPE's edge
        few = np.vstack([stats.signed_rank_posterior(d[:, k : k + 4], 0.01) for k in range(0, d.shape[1], 4)])
        assert stats.signed_rank_posterior(d, 0.01).tolist() == few.tolist()


def test_a_p_rope_near_the_threshold_is_drawn_again_so_that_the_draws_do_not_decide():
    # 4,000 draws give P(rope) = 0.9515 here, "equivalent"; 200,000 (seeds 100-149) give 0.9425 +- 0.0005
    d = np.array([0.0007, -0.0136, -0.016, -0.0133, -0.0085, -0.007, -0.0041, 0.0012, -0.0045, -0.0042])
    far = np.round(np.random.default_rng(0).normal(-0.2, 0.05, 10), 3)  # far from the threshold: drawn once
    first = stats.signed_rank_posterior(np.column_stack([d, far]), 0.01)
    assert first[0, 1] == pytest.approx(0.9515)
    posterior, draws = stats.refined_posterior(np.column_stack([d, far]), 0.01)
    assert draws.tolist() == [40000, 4000] and posterior[1].tolist() == first[1].tolist()
    seeds = [stats.signed_rank_posterior(d, 0.01, seed=s)[0] for s in range(10)]  # the 40,000 draws, 4,000 at a time
    np.testing.assert_allclose(posterior[0], np.mean(seeds, axis=0), atol=1e-12)
    assert abs(posterior[0, 1] - 0.9425) < 0.004 and posterior[0, 1] < 0.95
    # the pair's decision follows the refined P(rope): a (costs 1 + d) is not called equivalent to b (costs 1)
    values = pd.DataFrame({"a": np.where(d < 0, 1 + d, 1 / (1 - d)), "b": np.ones(len(d))})
    [pair] = stats.pair_records(values, [values], False, 0.01, 0.05, [False, False])
    assert pair["posterior_draws"] == 40000 and pair["decision"] != "equivalent"
    assert pair["p_rope"] == pytest.approx(posterior[0, 1], abs=1e-3)


# a pair of the default bench (grinding, ITSE, optuna-cmaes against nelder-mead), its P(rope) about 0.951
KNIFE_EDGE = np.array([
    -5.8708e-04, 1.4493e-04, -1.1451e-04, -1.74593e-01, -8.8145e-02, 1.8595e-04, -1.07648e-02, 1.1830e-03, 1.2833e-03,
    -2.81313e-02, 1.0088e-03, -5.224e-05, 8.487e-05, 3.583e-05, -1.0937e-03, 3.7693e-04, 9.064e-05, 3.350e-05,
    -3.7506e-04, 1.0529e-04,
])  # fmt: skip


def test_a_p_rope_within_its_monte_carlo_error_of_the_threshold_is_drawn_until_the_draws_no_longer_decide():
    d = KNIFE_EDGE
    forty = np.mean([stats.signed_rank_posterior(d, 0.01, seed=s)[0] for s in range(10)], axis=0)
    assert forty[1] == pytest.approx(0.949875) and stats.on_the_threshold(forty[1], 40_000)  # undecided by its draws
    posterior, draws = stats.refined_posterior(d[:, None], 0.01)
    seeds = [stats.signed_rank_posterior(d, 0.01, seed=s)[0] for s in range(draws[0] // stats.POSTERIOR_DRAWS)]
    np.testing.assert_allclose(posterior[0], np.mean(seeds, axis=0), atol=1e-12)  # seeds 0, 1, ... 4,000 draws each
    assert draws.tolist() == [320_000] and posterior[0, 1] > 0.95 and not stats.on_the_threshold(posterior[0, 1], 320_000)
    # an independent Monte Carlo: 400,000 draws of another generator, each region's mass summed term by term
    w = np.random.default_rng(11).dirichlet(np.r_[0.5, np.ones(len(d))], 400_000)
    z = np.r_[0.0, d]
    sums = z[:, None] + z[None, :]
    left, right = (np.einsum("di,ij,dj->d", w, (sums < -0.02).astype(float), w),
                   np.einsum("di,ij,dj->d", w, (sums > 0.02).astype(float), w))  # fmt: skip
    independent = np.mean((1 - left - right > left) & (1 - left - right >= right))
    assert abs(independent - posterior[0, 1]) < 3 * math.sqrt(0.95 * 0.05 / 400_000) and independent > 0.95
    values = pd.DataFrame({"a": np.where(d < 0, 1 + d, 1 / (1 - d)), "b": np.ones(len(d))})  # so that d is the pair's
    [pair] = stats.pair_records(values, [values], False, 0.01, 0.05, [False, False])
    assert pair["posterior_draws"] == 320_000 and pair["decision"] == "equivalent"


def test_the_draws_of_a_p_rope_on_the_threshold_stop_at_their_cap(monkeypatch):
    monkeypatch.setattr(stats, "POSTERIOR_MAX_DRAWS", 80_000)
    posterior, draws = stats.refined_posterior(KNIFE_EDGE[:, None], 0.01)
    assert draws.tolist() == [80_000] and stats.on_the_threshold(posterior[0, 1], 80_000)


def test_posterior_agrees_with_a_direct_dirichlet_monte_carlo():
    """The Dirichlet-process posterior of Benavoli et al. (2017), computed term by term from its definition."""
    d = np.array([-0.031, -0.017, 0.004, -0.052])  # no sum on the ROPE boundary (there baycomp counts one half)
    rope, draws = 0.01, 20000
    z = np.r_[0.0, d]  # the prior's pseudo-observation, weight 0.5
    w = np.random.default_rng(99).dirichlet(np.r_[0.5, np.ones(len(d))], draws)
    winners = np.zeros(3)
    for weights in w:
        left = sum(weights[i] * weights[j] for i in range(5) for j in range(5) if z[i] + z[j] < -2 * rope)
        right = sum(weights[i] * weights[j] for i in range(5) for j in range(5) if z[i] + z[j] > 2 * rope)
        winners[np.argmax([left, 1 - left - right, right])] += 1
    np.testing.assert_allclose(stats.signed_rank_posterior(d[:, None], rope, draws=draws)[0], winners / draws, atol=0.02)


# --------------------------------------------------------------------------- ties, differences, decisions, groups


def test_ties_are_merged_transitively_and_never_span_more_than_the_tolerance():
    v = np.array([[1.0, 1.0 + 6e-7, 1.0 + 1.1e-6, 1.0 + 1.5e-6, 2.0, np.inf, np.inf]])
    m = stats.merge_ties(v)[0]
    assert m.tolist() == [1.0, 1.0, 1.0 + 1.1e-6, 1.0 + 1.1e-6, 2.0, np.inf, np.inf]
    assert scipy.stats.rankdata(m).tolist() == [1.5, 1.5, 3.5, 3.5, 5, 6.5, 6.5]
    rng = np.random.default_rng(0)
    x = 1.0 + rng.random((50, 8)) * 5e-6
    groups = stats.merge_ties(x)
    for row, g in zip(x, groups):
        for value in np.unique(g):  # each group is an interval within the tolerance of its lowest member
            members = row[g == value]
            assert members.min() == value and members.max() <= value * (1 + stats.TIE_TOLERANCE)


def test_relative_difference_conventions():
    d = stats.relative_difference([2.0, 1.0, np.inf, 3.0, np.inf, 0.0], [1.0, 2.0, 5.0, np.inf, np.inf, 0.0])
    assert d.tolist() == [0.5, -0.5, 1.0, -1.0, 0.0, 0.0]


def test_decisions_follow_the_rule_and_mirror():
    p = np.array([0.001, 0.001, 0.001, 0.2, 0.001])
    fa = np.array([True, False, True, True, True])
    md = np.array([-0.2, 0.2, -0.005, -0.2, -0.2])
    p_rope = np.array([0.0, 0.0, 0.3, 0.0, 0.97])
    assert stats.decide(p, fa, ~fa, md, p_rope, 0.01).tolist() == ["better", "worse", "undecided", "undecided", "equivalent"]
    runs, _ = make_runs(tuners=("good", "mid", "bad"), plants=("p",), seeds=range(12))
    c = stats.compare(runs, "itse", "servo", "p")
    assert c.pair("good", "bad")["decision"] == "better" and c.pair("bad", "good")["decision"] == "worse"
    assert c.pair("bad", "good")["a12"] == pytest.approx(1 - c.pair("good", "bad")["a12"])


def test_near_identical_tuners_are_practically_equivalent():
    rng = np.random.default_rng(1)
    base = 1 + rng.random(15)
    rows = [case_row(t, "p", s, "itse", "servo", base[s] * f, 5) for s in range(15)
            for t, f in (("a", 1.0), ("b", 1.0 + 0.001 * rng.random()), ("c", 1.3))]  # fmt: skip
    c = stats.compare(pd.DataFrame(rows), "itse", "servo", "p")
    assert c.pair("a", "b")["decision"] == "equivalent" and c.pair("a", "b")["p_rope"] >= 0.95
    assert c.pair("a", "c")["decision"] == "better"
    assert c.entry["groups"] == [["a", "b"], ["c"]]


def brute_force_groups(tuners, separated):
    ok = lambda g: all(frozenset(p) not in separated for p in itertools.combinations(g, 2))  # noqa: E731
    cliques = [set(g) for r in range(1, len(tuners) + 1) for g in itertools.combinations(tuners, r) if ok(g)]
    return sorted(sorted(g, key=tuners.index) for g in cliques if not any(g < h for h in cliques))


@pytest.mark.parametrize("seed", range(6))
def test_groups_are_the_maximal_sets_no_decision_separates(seed):
    rng = np.random.default_rng(seed)
    tuners = list("abcdefg")
    separated = {frozenset(p) for p in itertools.combinations(tuners, 2) if rng.random() < 0.4}
    assert sorted(stats.maximal_groups(tuners, separated)) == brute_force_groups(tuners, separated)


# --------------------------------------------------------------------------- blocks and scopes


def test_across_plants_the_blocks_are_the_plants_with_their_median():
    runs, _ = make_runs(tuners=("a", "b", "c"), plants=("p", "q", "r"), seeds=range(7))
    c = stats.compare(runs, "itse", "servo")
    assert c.entry["blocks"] == 3 and list(c.values.index) == ["p", "q", "r"]
    for plant in ("p", "q", "r"):
        costs = runs[(runs.plant == plant) & (runs.tuner == "b")]["cost"]
        assert c.values.loc[plant, "b"] == pytest.approx(np.median(costs))
    # the all-plants A12 is the mean of the per-plant values
    per_plant = [stats.compare(runs, "itse", "servo", p).pair("a", "b")["a12"] for p in ("p", "q", "r")]
    assert c.pair("a", "b")["a12"] == pytest.approx(np.mean(per_plant))


def test_failures_rank_last_and_the_tests_are_invariant_to_their_value():
    runs, _ = make_runs(tuners=("a", "b", "c"), plants=("p",), seeds=range(8))
    runs.loc[(runs["tuner"] == "a") & (runs["seed"] < 3), ["cost", "stable"]] = [math.inf, False]
    runs.loc[(runs["tuner"] == "b") & (runs["seed"] < 2), ["cost", "stable"]] = [math.inf, False]
    c = stats.compare(runs, "itse", "servo", "p")
    v = c.values.to_numpy()
    assert np.all(c.ranks.to_numpy()[np.isinf(v)] >= 2.5)  # a failure is last, or tied last with another
    big = np.where(np.isinf(v), 1e6, v)  # any value larger than every finite cost gives the same ranks
    assert c.entry["omnibus"]["p"] == pytest.approx(stats.friedman(big)[1])
    row = c.pair("a", "b")  # two failures on one block are a tie (difference 0), not NaN
    assert row["ties"] == 2 and np.isfinite(row["p"])


def test_not_applicable_tuner_is_excluded_overall_and_compared_where_it_applies():
    runs, _ = make_runs(tuners=("a", "b", "rule"), plants=("p", "q"), seeds=range(4))
    na = (runs["tuner"] == "rule") & (runs["plant"] == "q")
    runs.loc[na, ["status", "cost", "stable"]] = ["not-applicable", math.inf, False]
    overall = stats.compare(runs, "itse", "servo")
    assert overall.excluded == {"rule": "not applicable on q"}
    assert set(overall.tuners) == {"a", "b"}
    assert "rule" in stats.compare(runs, "itse", "servo", "p").tuners
    assert "Excluded: rule (not applicable on q)" in stats.verdict(overall)


def test_a_tuner_missing_somewhere_else_too_is_excluded_with_both_reasons():
    runs, _ = make_runs(tuners=("a", "b", "rule"), plants=("p", "q", "r"), seeds=range(3))
    na = (runs["tuner"] == "rule") & (runs["plant"] == "q")
    runs.loc[na, ["status", "cost", "stable"]] = ["not-applicable", math.inf, False]
    runs = runs.drop(runs.index[(runs["tuner"] == "rule") & (runs["plant"] == "r") & (runs["seed"] == 0)])
    overall = stats.compare(runs, "itse", "servo")
    assert overall.excluded == {"rule": "not applicable on q; no result on 1 of 9 instances"}


def test_a_block_where_every_tuner_failed_is_nobodys_first():
    runs, _ = make_runs(tuners=("a", "b"), plants=("p1", "p2", "p3"), seeds=range(1))
    runs.loc[runs["plant"] == "p3", ["cost", "ITSE", "stable"]] = [math.inf, math.inf, False]
    first = {r["tuner"]: (r["n_first"], r["n_failed"]) for r in stats.compare(runs, "itse", "servo").entry["ranking"]}
    assert first == {"a": (2, 1), "b": (0, 1)}


def test_errors_count_as_failures():
    runs, _ = make_runs(tuners=("a", "b", "c"), plants=("p",), seeds=range(6))
    runs.loc[runs["tuner"] == "a", "status"] = "error"  # best costs on paper, but every case raised
    c = stats.compare(runs, "itse", "servo", "p")
    assert c.tuners[-1] == "a" and np.all(np.isinf(c.values["a"]))


def test_an_infeasible_controller_counts_as_a_failure_whatever_its_cost():
    # under constraints the cheapest controller on paper breaks them on every block: it has not solved the
    # problem, so it ranks last (Deb's rule), and the order of the feasible ones is unchanged
    runs, _ = make_runs(tuners=("good", "mid", "bad"), plants=("p",), seeds=range(6))
    runs.loc[runs["tuner"] == "bad", "cost"] = 1e-3  # the lowest cost of all ...
    runs.loc[runs["tuner"] == "bad", "feasible"] = False  # ... by an infeasible controller
    c = stats.compare(runs, "itse", "servo", "p")
    assert c.tuners == ["good", "mid", "bad"] and np.all(np.isinf(c.values["bad"]))
    runs.loc[runs["tuner"] == "bad", "feasible"] = True  # the same costs, feasible: then it wins
    assert stats.compare(runs, "itse", "servo", "p").tuners[0] == "bad"


def test_only_a_constrained_studys_records_and_verdicts_count_feasible_runs():
    runs, _ = make_runs(tuners=("good", "bad"), plants=("p", "q"), seeds=range(3))
    free = stats.compare(runs, "itse", "servo").entry
    assert all("n_feasible" not in r for r in free["ranking"]) and "easible" not in stats.verdict(free)
    runs["constraints"] = "Ms<=1.4"
    held = stats.compare(runs, "itse", "servo").entry
    assert [(r["n_feasible"], r["n_runs"]) for r in held["ranking"]] == [(6, 6), (6, 6)]
    assert "Every run of every tuner ended feasible." in stats.verdict(held)
    runs.loc[(runs["tuner"] == "bad") & (runs["plant"] == "q") & (runs["seed"] > 0), "feasible"] = False
    held = stats.compare(runs, "itse", "servo", "q").entry
    assert {r["tuner"]: (r["n_feasible"], r["n_infeasible"], r["n_runs"]) for r in held["ranking"]} == {
        "good": (3, 0, 3), "bad": (1, 2, 3)}  # fmt: skip
    assert ("Feasible runs: bad 1 of 3 (2 break a constraint); every run of the others. Failed and unstable runs count as "
            "inf, and a controller that breaks a constraint counts as cost inf too.") in stats.verdict(held)  # fmt: skip
    runs_one = runs.copy()
    runs_one.loc[(runs_one["tuner"] == "bad") & (runs_one["plant"] == "q") & (runs_one["seed"] == 2), "feasible"] = True
    assert "Feasible runs: bad 2 of 3 (1 breaks a constraint); " in stats.verdict(
        stats.compare(runs_one, "itse", "servo", "q").entry
    )
    # a run that raised is no broken constraint: it counts as inf on every metric, the ISE too
    runs.loc[(runs["tuner"] == "bad") & (runs["plant"] == "q") & (runs["seed"] == 0), "status"] = "error"
    ise = stats.compare(runs, "itse", "servo", "q", metric="ISE").entry
    assert ("Feasible runs: bad 0 of 3 (2 break a constraint, 1 failed or unstable); every run of the others. Failed and "
            "unstable runs count as inf, and a controller that breaks a constraint is ranked by its own ISE.") in stats.verdict(ise)  # fmt: skip


def test_an_equivalence_carried_by_shared_failures_says_so():
    # two tuners that both fail on 18 of 20 blocks are practically equivalent on the ranked cost, and the pair,
    # its sentence and the verdict say that the equivalence is one of failures
    runs, _ = make_runs(tuners=("good", "x", "y"), plants=("p",), seeds=range(20))
    lost = runs["tuner"].isin(["x", "y"]) & (runs["seed"] >= 2)
    runs.loc[lost, ["cost", "ITSE", "stable"]] = [math.inf, math.inf, False]
    runs.loc[runs["tuner"].isin(["x", "y"]) & (runs["seed"] < 2), ["cost", "ITSE"]] = 5.0
    e = stats.compare(runs, "itse", "servo", "p").entry
    pair = stats.record_pair(e, "x", "y")
    assert pair["decision"] == "equivalent" and (pair["ties"], pair["both_failed"]) == (20, 18)
    assert stats.record_pair(e, "y", "x")["both_failed"] == 18 and stats.record_pair(e, "good", "x")["both_failed"] == 0
    assert "wins 0 of 20, 20 ties (both failed on 18); " in stats.pair_sentence(pair)
    text = stats.verdict(e)
    assert "Blocks failed (an unstable loop or an error, counted as inf): x 18 of 20, y 18 of 20; none of the others." in text
    assert "Blocks failed" not in stats.verdict(stats.compare(make_runs(tuners=("a", "b"), plants=("p",), seeds=range(5))[0],
                                                              "itse", "servo", "p").entry)  # fmt: skip
    assert stats.tables([e])["pairs"]["both_failed"].tolist() == [0, 0, 18]


# --------------------------------------------------------------------------- the words and the records


def test_verdict_names_the_winner_its_decisions_and_effect():
    runs, _ = make_runs(tuners=("good", "mid", "bad"), plants=("p",), seeds=range(10))
    text = stats.verdict(stats.compare(runs, "itse", "servo", "p"))
    assert text.startswith("good ranks first on ITSE on p (mean rank 1.00 of 3; 10 blocks: its instances)")
    assert "Decisions for good (Wilcoxon signed-rank, Holm over all 3 pairs, ROPE ±1 %): better than mid, bad." in text
    assert (
        "good against mid: better (Wilcoxon p=0.002, Holm p=0.0059; wins 10 of 10, 0 ties; A12=1.00 [1.00, 1.00] (large, in favour of good)"
        in text
    )
    assert "Groups no decision separates: {good}; {mid}; {bad}." in text


def test_the_verdict_says_when_mean_ranks_and_win_counts_disagree():
    # b beats a on 3 of 5 blocks, but a ranks better on average (ranks a: 2 2 2 1 1, b: 1 1 1 3 3)
    costs = {"a": [2.0, 2.0, 2.0, 1.0, 1.0], "b": [1.0, 1.0, 1.0, 3.0, 3.0], "c": [3.0, 3.0, 3.0, 2.0, 2.0]}
    rows = [case_row(t, "p", s, "itse", "servo", v, 5) for t, vs in costs.items() for s, v in enumerate(vs)]
    e = stats.compare(pd.DataFrame(rows), "itse", "servo", "p").entry
    assert [(r["tuner"], r["mean_rank"]) for r in e["ranking"]] == [("a", 1.6), ("b", 1.8), ("c", 2.6)]
    assert [(p["a"], p["b"], p["wins"], p["losses"]) for p in stats.disagreements(e)] == [("a", "b", 2, 3)]
    assert (
        "Mean rank and win count point different ways: a ranks better, b wins 3 blocks to 2 (sign test p=1; a undecided "
        "against b)." in stats.verdict(e)
    )


def test_too_few_tuners_or_blocks_say_so():
    runs, _ = make_runs(tuners=("solo",), plants=("p",), seeds=range(3))
    c = stats.compare(runs, "itse", "servo", "p")
    assert c.entry["omnibus"]["p"] is None and c.entry["pairs"] == []
    assert "nothing to compare" in stats.verdict(c)
    one_block, _ = make_runs(tuners=("a", "b", "c"), plants=("p",), seeds=range(1))
    c = stats.compare(one_block, "itse", "servo", "p")
    assert c.entry["omnibus"]["p"] is None and "at least 2" in stats.verdict(c)
    few, _ = make_runs(tuners=("a", "b", "c"), plants=("p",), seeds=range(4))
    assert "smallest two-sided Wilcoxon p-value is 0.12" in stats.verdict(stats.compare(few, "itse", "servo", "p"))
    two, _ = make_runs(tuners=("a", "b"), plants=("p",), seeds=range(6))
    c = stats.compare(two, "itse", "servo", "p")
    assert c.entry["omnibus"]["p"] is None and len(c.entry["pairs"]) == 1


def test_all_ties_do_not_crash():
    rows = [case_row(t, "p", s, "itse", "servo", 1.0 + s, 5) for t in ("a", "b", "c") for s in range(4)]
    c = stats.compare(pd.DataFrame(rows), "itse", "servo", "p")
    assert c.entry["omnibus"]["p"] is None and "tie" in " ".join(c.notes)
    assert all(p["p"] == 1.0 and p["decision"] == "equivalent" for p in c.entry["pairs"])
    assert c.entry["groups"] == [["a", "b", "c"]]


def test_copies_of_one_block_decide_nothing():
    # perturbed = false: every seed tunes one instance, and two deterministic rules repeat their cost on each
    rng = np.random.default_rng(0)
    rows = [case_row(t, "p", s, "itse", "servo", c, 5) for s in range(10)
            for t, c in (("rule1", 1.0), ("rule2", 2.0), ("pso", 1.5 + 0.1 * rng.random()))]  # fmt: skip
    e = stats.compare(pd.DataFrame(rows), "itse", "servo", "p").entry
    decision = {(p["a"], p["b"]): p["decision"] for p in e["pairs"]}
    assert decision == {("rule1", "pso"): "better", ("rule1", "rule2"): "undecided", ("pso", "rule2"): "better"}
    assert e["omnibus"]["p"] is not None  # pso's runs do vary: the blocks are its replications
    assert "The tuners rule1, rule2 each have one cost on all 10 blocks" in stats.verdict(e)
    only_rules = stats.compare(pd.DataFrame([r for r in rows if r["tuner"] != "pso"]), "itse", "servo", "p").entry
    assert only_rules["omnibus"]["p"] is None and [p["decision"] for p in only_rules["pairs"]] == ["undecided"]
    assert "the blocks are copies of one, so no test is made" in stats.verdict(only_rules)
    # two tuners failing on every block of several are undecided too, not "equivalent"
    failed = [case_row(t, "p", s, "itse", "servo", math.inf, 5, status="error") for t in ("a", "b") for s in range(6)]
    assert [p["decision"] for p in stats.compare(pd.DataFrame(failed), "itse", "servo", "p").entry["pairs"]] == ["undecided"]


def test_records_have_the_documented_fields_and_are_json():
    runs, _ = make_runs(tuners=("a", "b", "c"), plants=("p", "q"), seeds=range(5))
    runs.loc[(runs["tuner"] == "c") & (runs["seed"] == 0), "stable"] = False
    records = stats.verdicts(stats.compare_all(runs, metrics=()))
    assert [r["scope"] for r in records] == ["all", "p", "q"]
    text = json.dumps(records, allow_nan=False)
    for r in json.loads(text):
        assert {"scope", "metric", "blocks", "omnibus", "ranking", "pairs", "groups"} <= set(r)
        assert set(r["omnibus"]) == {"test", "statistic", "p", "p_method"}
        assert all(set(x) >= {"tuner", "mean_rank", "median_cost"} for x in r["ranking"])
        for p in r["pairs"]:
            assert set(p) >= {"a", "b", "p", "p_adj", "a12", "a12_ci", "p_better", "p_rope", "p_worse", "decision"}
            assert p["decision"] in stats.DECISIONS and p["p_better"] + p["p_rope"] + p["p_worse"] == pytest.approx(1)
            assert p["a12_ci"][0] <= p["a12"] <= p["a12_ci"][1]


def test_tables_are_long_and_complete():
    runs, _ = make_runs(tuners=("a", "b", "c"), plants=("p", "q"), seeds=range(5))
    t = stats.tables(stats.compare_all(runs, metrics=()))
    assert list(t["friedman"]["scope"]) == ["all", "p", "q"]
    assert list(t["friedman"]["p_method"]) == ["exact"] * 3  # 2 and 5 blocks: too few for the chi-square p
    assert len(t["pairs"]) == 3 * 3 and len(t["mean_ranks"]) == 9 and len(t["verdicts"]) == 3
    assert {"p_adj", "a12_lo", "a12_hi", "median_rel_diff_lo", "p_rope", "decision"} <= set(t["pairs"].columns)


def test_secondary_metrics_compare_the_same_controllers_on_another_integral():
    runs, _ = make_runs(tuners=("a", "b", "c"), plants=("p",), seeds=range(6))
    runs["IAE"] = -runs["cost"]  # reverses the order
    runs.loc[(runs["tuner"] == "c") & (runs["seed"] == 0), "stable"] = False  # unstable: inf on every metric
    comparisons = stats.compare_all(runs)
    assert [c.metric for c in comparisons] == ["ITSE"] * 2 + ["ISE"] * 2 + ["IAE"] * 2 + ["ITAE"] * 2
    iae = next(c for c in comparisons if c.metric == "IAE" and c.scope == "p")
    assert iae.tuners[0] == "c" and np.isinf(iae.values.loc[0, "c"])
    assert stats.verdict(iae).startswith("c ranks first on IAE")
