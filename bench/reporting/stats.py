"""Statistical comparison of tuners, and the verdict it supports, as one machine-readable record per scope.

Design (Demšar 2006; Benavoli, Corani & Mangili 2016; Benavoli et al. 2017; Vargha & Delaney 2000):

* Blocks. A seed is a plant instance. *Within a plant* the blocks are its
  instances and the tests are paired over them. *Across plants* (scope
  ``"all"``) the blocks are the plants: each (plant, tuner) contributes one
  value, the median over the plant's instances. Plant x seed blocks are never
  pooled into one test. A block's value is the tuned controller's cost on the
  study's objective (or another integral metric of the same controller).
* Failures. An unstable loop, a tuner that raised and, under constraints, a
  controller that breaks one (``feasible`` False: it has not solved the
  problem, whatever its cost) all count as ``+inf`` in the cost, the worst
  possible value: ties among failures share their average rank.
* Ties. In every block, costs within ``TIE_TOLERANCE`` (1e-6) relative of each
  other are ties. The rule is transitive by construction: a block's costs are
  sorted and each one joins the group of the lowest cost that starts its group
  when within the tolerance of it (else it starts a new group); every member
  takes the group's lowest value. A group therefore never spans more than the
  tolerance, and "tied" is an equivalence relation.
* Relative difference. A pair (a, b) is compared on ``d = (c_a - c_b) /
  max(|c_a|, |c_b|)`` per block: negative favours a, in [-1, 1] for
  non-negative costs, scale-free (so comparable across plants). Conventions:
  ``d = 0`` when both costs are equal (both infinite, both zero, or tied),
  ``d = +1`` when only a failed and ``-1`` when only b failed -- the limits of
  the formula, and the largest differences possible.
* One post-hoc family. Friedman is the omnibus test (on fewer than
  ``FRIEDMAN_ASYMPTOTIC_BLOCKS`` blocks with its permutation p, not the
  chi-square approximation's), and gates nothing; every pairwise decision
  comes from the Wilcoxon signed-rank test of ``d`` (``zero_method="zsplit"``;
  up to 50 blocks exact: the null distribution, or with zeros or tied
  magnitudes the exact conditional one of the midranks; beyond, the normal
  approximation with tie correction), with
  Holm's correction over all k(k-1)/2 pairs of the scope: the verdict, the
  groups and the critical-difference diagram decide every pair, so the family
  is every pair, in each scope and metric separately. No mean-rank post-hoc
  test is used.
* Practical equivalence. A region of practical equivalence (ROPE) of
  ``rope`` (default 0.01) on ``d``. The Bayesian signed-rank test (Benavoli et
  al. 2017, as ``baycomp.SignedRankTest``: Dirichlet process, prior weight 0.5
  at a pseudo-observation d = 0, ``POSTERIOR_DRAWS`` posterior draws seeded
  with ``POSTERIOR_SEED``) gives P(better), P(rope), P(worse) from a's side;
  a pair whose P(rope) lies within ``POSTERIOR_BAND`` of the equivalence
  threshold gets ``POSTERIOR_REFINE`` times the draws, then twice as many
  again while it lies within ``POSTERIOR_SIGMAS`` Monte Carlo standard errors
  of it, up to ``POSTERIOR_MAX_DRAWS`` (``posterior_draws``).
* Decision of a pair, from a's side (b's is the mirror image):
  ``equivalent`` when P(rope) >= 0.95; otherwise ``better`` when the
  Holm-adjusted p < alpha, the signed ranks favour a (the sum of the ranks of
  |d| where a is lower exceeds the sum where b is lower), and the median of
  ``d`` favours a by more than the ROPE (median d < -rope); ``worse`` in the
  mirror case; else ``undecided``; on a single block every pair is
  ``undecided``, and so is a pair of tuners that each have one value on
  every block (copies of one block: with ``perturbed = false`` every seed
  is the same instance, which a deterministic tuner tunes alike; or both
  fail throughout). ``groups`` are the maximal sets of tuners no decision
  separates (only ``better``/``worse`` separate).
* Effect sizes. ``A12`` is the probability that a run of a gets a lower cost
  than a run of b (ties one half, two costs within the tie tolerance of each
  other tied on two instances too, after each block's ties are merged, so
  that a third tuner's cost on a block can move a cost to its group's lowest;
  above 0.5 favours a): within a plant the
  Vargha-Delaney statistic over instances, across plants the mean of the
  per-plant values (raw costs of different plants are not commensurable).
  Magnitudes by ``|A12 - 0.5|``: 0.06 small, 0.14 medium, 0.21 large. The
  median relative difference is the median of ``d`` over the blocks. Both get
  a percentile bootstrap 95 % interval (``BOOTSTRAP_DRAWS`` resamples seeded
  with ``BOOTSTRAP_SEED``): blocks are resampled (instances jointly for both
  tuners within a plant, plants across plants); A12's comparisons within an
  instance and across instances keep their weights in a resample
  (:func:`a12_bootstrap`).
* Incomplete blocks: a tuner that is not applicable (or missing) on some block
  is left out of that scope and listed in ``excluded`` with the reason.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass, field

import numpy as np
import pandas as pd
import scipy.stats

from bench.experiment.tradeoff import is_study
from bench.simulation.engine import INTEGRALS
from bench.reporting.summary import STUDY, TIE_TOLERANCE, feasible_runs, quantile, ranked_cost

ALPHA = 0.05
ROPE = 0.01
# below this many blocks Friedman's chi-square p is poor (Demsar 2006 asks for n > 10), so p is the permutation p of
# the within-block ranks: exact up to FRIEDMAN_EXACT arrangements, else FRIEDMAN_DRAWS seeded random ones
FRIEDMAN_ASYMPTOTIC_BLOCKS = 10
FRIEDMAN_EXACT = 200_000
FRIEDMAN_DRAWS = 20_000
FRIEDMAN_SEED = 20061201
MIN_INTERVAL_BLOCKS = 5  # the verdict text shows bootstrap intervals from this many blocks
ALL_PLANTS = "all"
A12_THRESHOLDS = ((0.71, "large"), (0.64, "medium"), (0.56, "small"))
# costs within this relative tolerance of their group's lowest cost are ties in every statistic
EQUIVALENCE_PROBABILITY = 0.95
EXACT_WILCOXON_MAX_N = 50
POSTERIOR_DRAWS = 4000
# a pair whose P(rope) lies within this of EQUIVALENCE_PROBABILITY is drawn again, POSTERIOR_REFINE times the draws
# in all (seeds POSTERIOR_SEED, +1, ...): at 4,000 draws the Monte Carlo error of P(rope) is about 0.0035, enough to
# put a pair on the wrong side of the threshold (0.9515 drawn for a P(rope) of 0.9425)
POSTERIOR_BAND = 0.02
POSTERIOR_REFINE = 10
# then, while P(rope) lies within this many Monte Carlo standard errors of the threshold, its draws are doubled
# (seeds continuing) up to POSTERIOR_MAX_DRAWS: at 40,000 draws a P(rope) of 0.951 can still be drawn as 0.9499
POSTERIOR_SIGMAS = 3.0
POSTERIOR_MAX_DRAWS = 160 * POSTERIOR_DRAWS
FEW_PAIRS = 8  # up to this many pairs the posterior sums its terms as quadratic forms, cheaper for a few pairs
POSTERIOR_SEED = 0
POSTERIOR_PRIOR = 0.5  # baycomp's default prior weight of the pseudo-observation d = 0
BOOTSTRAP_DRAWS = 1000
BOOTSTRAP_SEED = 0
DECISIONS = ("better", "worse", "equivalent", "undecided")
MIRROR = {"better": "worse", "worse": "better", "equivalent": "equivalent", "undecided": "undecided"}


@dataclass
class Comparison:
    """All statistics of one study (objective, scenario) on one scope (all plants or one) and one metric.

    Attributes
    ----------
    values : DataFrame
        Blocks x compared tuners, ties merged (``inf`` = failed). Index ``seed``
        within a plant, ``plant`` across plants.
    ranks : DataFrame
        Within-block ranks of ``values`` (1 = lowest cost; ties share the mean rank).
    entry : dict
        The scope's record of ``stats/verdicts.json`` (JSON-ready): everything the
        text, the tables and the diagram are rendered from.
    """

    objective: str
    scenario: str
    scope: str
    metric: str
    values: pd.DataFrame
    ranks: pd.DataFrame
    entry: dict
    excluded: dict[str, str] = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)

    @property
    def tuners(self) -> list[str]:
        """The compared tuners, best mean rank first."""
        return [r["tuner"] for r in self.entry["ranking"]]

    def pair(self, a: str, b: str) -> dict:
        """The pair record of (a, b), seen from a's side whichever order it is stored in."""
        return record_pair(self.entry, a, b)


def mirror(p: dict) -> dict:
    """A pair record seen from b's side."""
    lo, hi = p["a12_ci"]
    dlo, dhi = p["median_rel_diff_ci"]
    return p | {"a": p["b"], "b": p["a"], "wins": p["losses"], "losses": p["wins"], "a12": 1.0 - p["a12"],
                "a12_ci": [1.0 - hi, 1.0 - lo], "median_rel_diff": -p["median_rel_diff"],
                "median_rel_diff_ci": [-dhi, -dlo], "p_better": p["p_worse"], "p_worse": p["p_better"],
                "decision": MIRROR[p["decision"]]}  # fmt: skip


# --------------------------------------------------------------------------- building blocks


def merge_ties(values, tol: float = TIE_TOLERANCE) -> np.ndarray:
    """Each row's values with ties merged: within ``tol`` relative of their group's lowest value (module doc).

    Examples
    --------
    >>> merge_ties([[1.0, 1.0 + 5e-7, 1.0 + 1.2e-6, np.inf, np.inf]]).tolist()
    [[1.0, 1.0, 1.0000012, inf, inf]]
    """
    v = np.atleast_2d(np.asarray(values, dtype=float))
    order = np.argsort(v, axis=1, kind="stable")
    s = np.take_along_axis(v, order, axis=1)
    out = s.copy()
    if s.shape[1]:
        anchor = s[:, 0].copy()
        for j in range(1, s.shape[1]):
            x = s[:, j]
            with np.errstate(invalid="ignore"):
                close = np.abs(x - anchor) <= tol * np.maximum(np.abs(anchor), np.abs(x))
                tied = (x == anchor) | (np.isfinite(x) & np.isfinite(anchor) & close)
            anchor = np.where(tied, anchor, x)
            out[:, j] = anchor
    merged = np.empty_like(v)
    np.put_along_axis(merged, order, out, axis=1)
    return merged


def relative_difference(x, y) -> np.ndarray:
    """``(x - y) / max(|x|, |y|)`` with the conventions of the module doc (0 for equal values, +-1 for one failure).

    Examples
    --------
    >>> relative_difference([2.0, np.inf, 1.0, np.inf, 0.0], [1.0, 1.0, np.inf, np.inf, 0.0]).tolist()
    [0.5, 1.0, -1.0, 0.0, 0.0]
    """
    x, y = np.asarray(x, dtype=float), np.asarray(y, dtype=float)
    scale = np.maximum(np.abs(x), np.abs(y))
    with np.errstate(invalid="ignore", divide="ignore"):
        d = (x - y) / scale
    d = np.where(np.isinf(x) & np.isfinite(y), 1.0, d)
    d = np.where(np.isinf(y) & np.isfinite(x), -1.0, d)
    return np.where(x == y, 0.0, d)


def holm(p) -> np.ndarray:
    """Holm's step-down adjusted p-values (Holm 1979).

    Examples
    --------
    >>> holm([0.01, 0.04, 0.03]).tolist()
    [0.03, 0.06, 0.06]
    """
    p = np.asarray(p, dtype=float)
    m = len(p)
    order = np.argsort(p, kind="stable")
    adjusted = np.minimum(1.0, np.maximum.accumulate((m - np.arange(m)) * p[order]))
    out = np.empty(m)
    out[order] = adjusted
    return out


def untied(d: np.ndarray) -> bool:
    """True when the differences have no zero and no two equal magnitudes (the exact test applies)."""
    a = np.abs(d)
    return bool(np.all(a > 0) and len(np.unique(a)) == len(a))


def paired_wilcoxon(d: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Wilcoxon signed-rank statistics and two-sided p-values of the columns of ``d`` (blocks x pairs).

    A column of zeros gets p = 1. With at most ``EXACT_WILCOXON_MAX_N`` blocks
    the p-value is exact: scipy's exact null distribution where there is no
    zero or tied magnitude, else the exact conditional one of the midranks
    (:func:`conditional_signed_rank_p`). Beyond, the normal approximation with
    tie correction (scipy's default would run a permutation test). The normal
    approximation is not used on few blocks: where one-sided failures give
    ``d = ±1`` again and again it can fall below the smallest p-value the
    blocks allow.
    """
    d = np.atleast_2d(np.asarray(d, dtype=float).T).T
    stat, p = np.full(d.shape[1], np.nan), np.ones(d.shape[1])
    informative = ~np.all(d == 0, axis=0)
    small = len(d) <= EXACT_WILCOXON_MAX_N
    exact = informative & small & np.array([untied(col) for col in d.T], dtype=bool)
    for method, columns in (("exact", exact), ("approx", informative & ~exact)):
        if columns.any():
            res = scipy.stats.wilcoxon(d[:, columns], zero_method="zsplit", method=method, axis=0)
            stat[columns], p[columns] = res.statistic, res.pvalue
    if small:
        for q in np.flatnonzero(informative & ~exact):
            p[q] = conditional_signed_rank_p(d[:, q])
    return stat, p


def conditional_signed_rank_p(d: np.ndarray) -> float:
    """Two-sided p-value of the signed-rank statistic (``zsplit``) given the blocks' midranks: exact, over the
    ``2^m`` equally likely signs of the ``m`` nonzero differences.

    The midranks of ``|d|`` (zeros included, as ``zsplit`` ranks them) are fixed
    and only the signs are random; a zero's rank counts half to each side, a
    constant. The null distribution of the positive rank sum is counted exactly
    over the doubled (integer) midranks; p is the probability of a sum at least
    as far from its mean as the observed one.

    Examples
    --------
    >>> conditional_signed_rank_p(np.array([-1.0, -1.0, -1.0]))  # three one-sided failures: 2 / 2^3
    0.25
    """
    d = np.asarray(d, dtype=float)
    doubled = np.rint(2.0 * scipy.stats.rankdata(np.abs(d))).astype(np.int64)[d != 0]
    counts = np.zeros(int(doubled.sum()) + 1)
    counts[0] = 1.0
    for r in doubled:  # the sign of each difference doubles the ways: sums without it, and with it
        counts[r:] = counts[r:] + counts[: len(counts) - r]
    observed = int(doubled[d[d != 0] > 0].sum())
    centre2 = int(doubled.sum())  # twice the mean of the positive rank sum, in doubled units
    far = np.abs(2 * np.arange(len(counts)) - centre2) >= abs(2 * observed - centre2)
    return float(min(1.0, counts[far].sum() / counts.sum()))


def signed_rank_sums(d: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per column of ``d``: the rank sums of ``|d|`` where d < 0 (a lower) and where d > 0, zeros split evenly."""
    r = scipy.stats.rankdata(np.abs(d), axis=0)
    zero = 0.5 * np.sum(r * (d == 0), axis=0)
    return np.sum(r * (d < 0), axis=0) + zero, np.sum(r * (d > 0), axis=0) + zero


def sign_test(wins, losses) -> np.ndarray:
    """Two-sided exact sign test p-values (ties left out).

    Examples
    --------
    >>> round(float(sign_test(8, 1)), 4)  # 8 wins of 9
    0.0391
    """
    wins, losses = np.asarray(wins), np.asarray(losses)
    n = wins + losses
    p = np.minimum(1.0, 2.0 * scipy.stats.binom.cdf(np.minimum(wins, losses), n, 0.5))
    return np.where(n > 0, p, 1.0)


def signed_rank_posterior(d: np.ndarray, rope: float, draws: int = POSTERIOR_DRAWS, seed: int = POSTERIOR_SEED) -> np.ndarray:
    """P(better), P(rope), P(worse) of the Bayesian signed-rank test for each column of ``d`` (blocks x pairs).

    The computation of ``baycomp.SignedRankTest(zeros, d, rope, random_state=seed)``
    (Benavoli et al. 2017), vectorised: the same Dirichlet draws (they depend
    on the number of blocks only, so every pair shares them), the same
    pseudo-observation, the same winner-takes-the-draw probabilities.

    Returns
    -------
    ndarray, shape (n_pairs, 3)
    """
    d = np.atleast_2d(np.asarray(d, dtype=float).T).T
    n, m = d.shape
    w = np.random.RandomState(seed).dirichlet(np.r_[POSTERIOR_PRIOR, np.ones(n)], draws)  # (draws, n + 1)
    z = np.vstack([np.zeros(m), d]).T  # (pairs, n + 1): the pseudo-observation first
    if m <= FEW_PAIRS:  # each region's mass w^T A w per pair, without the (draws, terms) products
        sums = z[:, :, None] + z[:, None, :]  # (pairs, n + 1, n + 1)

        def mass(region):
            return np.einsum("dqi,di->dq", (w @ region.transpose(1, 0, 2).reshape(n + 1, -1)).reshape(draws, m, n + 1), w)

    else:
        i, j = np.triu_indices(n + 1)  # the (i, j) and (j, i) terms are equal: each pair once, off-diagonal twice
        ww = w[:, i] * w[:, j] * np.where(i == j, 1.0, 2.0)  # (draws, terms), shared by every pair
        sums = z[:, i] + z[:, j]  # (pairs, terms)

        def mass(region):
            return ww @ region.reshape(m, -1).T

    left = mass((sums < -2 * rope) + 0.5 * (sums == -2 * rope))  # (draws, pairs)
    right = mass((sums > 2 * rope) + 0.5 * (sums == 2 * rope))
    inside = 1.0 - left - right
    # the region with the largest mass takes the draw; ties go to the first of (left, rope, right), as in np.argmax
    wins_left = (left >= inside) & (left >= right)
    wins_rope = ~wins_left & (inside >= right)
    wins_right = ~wins_left & ~wins_rope
    return np.stack([wins_left.mean(axis=0), wins_rope.mean(axis=0), wins_right.mean(axis=0)], axis=1)


def refined_posterior(d: np.ndarray, rope: float) -> tuple[np.ndarray, np.ndarray]:
    """:func:`signed_rank_posterior` of each column of ``d``, and the draws behind it, so that no decision hangs on
    the draws short of :data:`POSTERIOR_MAX_DRAWS`.

    :data:`POSTERIOR_DRAWS` draws; :data:`POSTERIOR_REFINE` times as many (seeds ``POSTERIOR_SEED + c``, 4,000
    draws each) where P(rope) lies within :data:`POSTERIOR_BAND` of :data:`EQUIVALENCE_PROBABILITY`; then twice as
    many again, seeds continuing, while it lies within :data:`POSTERIOR_SIGMAS` Monte Carlo standard errors of the
    threshold, up to :data:`POSTERIOR_MAX_DRAWS` (there its estimate decides).
    """
    d = np.atleast_2d(np.asarray(d, dtype=float).T).T
    posterior = signed_rank_posterior(d, rope)
    draws = np.full(len(posterior), POSTERIOR_DRAWS)
    near = np.abs(posterior[:, 1] - EQUIVALENCE_PROBABILITY) < POSTERIOR_BAND
    if near.any():
        more = [signed_rank_posterior(d[:, near], rope, seed=POSTERIOR_SEED + c) for c in range(1, POSTERIOR_REFINE)]
        posterior[near] = np.mean([posterior[near], *more], axis=0)
        draws[near] *= POSTERIOR_REFINE
    for q in np.flatnonzero(near):
        while draws[q] < POSTERIOR_MAX_DRAWS and on_the_threshold(posterior[q, 1], draws[q]):
            chunks = draws[q] // POSTERIOR_DRAWS
            more = [signed_rank_posterior(d[:, q], rope, seed=POSTERIOR_SEED + c)[0] for c in range(chunks, 2 * chunks)]
            posterior[q] = (posterior[q] + np.mean(more, axis=0)) / 2
            draws[q] *= 2
    return posterior, draws


def on_the_threshold(p_rope: float, draws: int) -> bool:
    """Whether ``p_rope``, estimated from ``draws`` draws, lies within :data:`POSTERIOR_SIGMAS` of its Monte Carlo
    standard errors of :data:`EQUIVALENCE_PROBABILITY`.

    Examples
    --------
    >>> on_the_threshold(0.9499, 40_000), on_the_threshold(0.9425, 40_000)
    (True, False)
    """
    return abs(p_rope - EQUIVALENCE_PROBABILITY) < POSTERIOR_SIGMAS * math.sqrt(p_rope * (1.0 - p_rope) / draws)


def a12(x, y) -> float:
    """Probability that a draw from ``x`` is lower than one from ``y`` (ties count one half).

    Examples
    --------
    >>> a12([1, 2], [3, 4]), a12([1, 2], [2, 1]), a12([np.inf], [np.inf])
    (1.0, 0.5, 0.5)
    """
    return float(np.mean(lower_or_tied(np.asarray(x, float)[:, None], np.asarray(y, float)[None, :])))


def a12_matrix(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """A12 of each column of ``x`` against the same column of ``y`` (blocks x pairs), unpaired over the blocks."""
    return lower_matrix(x, y).mean(axis=(1, 2))


def lower_matrix(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """:func:`lower_or_tied` of run s of x against run r of y, for every pair: shape (pairs, blocks, blocks)."""
    return lower_or_tied(x.T[:, :, None], y.T[:, None, :])


def lower_or_tied(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """1 where ``x`` is the lower cost, 1/2 where the two are tied, else 0 (broadcast).

    Two costs within ``TIE_TOLERANCE`` relative of each other are tied, on two instances as in one block (where the
    merged costs of different groups lie further apart than that).

    Examples
    --------
    >>> lower_or_tied(np.array([1.0, 1.0, 1.0, np.inf]), np.array([2.0, 1.0 + 5e-7, 1.0 + 2e-6, np.inf])).tolist()
    [1.0, 0.5, 1.0, 0.5]
    """
    with np.errstate(invalid="ignore"):
        close = np.isfinite(x) & np.isfinite(y) & (np.abs(x - y) <= TIE_TOLERANCE * np.maximum(np.abs(x), np.abs(y)))
    tied = close | (x == y)
    return ((x < y) & ~tied) + 0.5 * tied


def a12_bootstrap(x: np.ndarray, y: np.ndarray, counts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """A12 of the columns of ``x`` against those of ``y`` (blocks x pairs), and its value on each resample.

    ``counts`` (draws x blocks) says how often each block occurs in a
    resample; the blocks are resampled jointly for both tuners. Of the ``n^2``
    comparisons of A12, the ``n`` within a block (a's run against b's on the
    same instance) weigh ``1/n`` and those across blocks ``1 - 1/n``; a
    resample keeps these weights, the within part the mean over its ``n``
    draws and the across part the mean over its pairs of distinct blocks. (A
    resample's plain A12 would also count a repeated block against itself as a
    comparison across blocks: its within part would weigh about ``2/n``, and
    the interval would sit off the estimate wherever the two parts differ, as
    they do when the instances' spread swamps a consistent win.) Returns
    shapes (pairs,) and (pairs, draws).
    """
    n, m = x.shape
    lower = lower_matrix(x, y)  # (pairs, n, n)
    weighted = (counts @ lower.transpose(1, 0, 2).reshape(n, m * n)).reshape(len(counts), m, n)  # one matrix product
    every = np.einsum("bpr,br->pb", weighted, counts)  # sum of c_k c_l L_kl over all (k, l)
    within = np.diagonal(lower, axis1=1, axis2=2)  # (pairs, n)
    within_boot = within @ counts.T / n  # (pairs, draws)
    repeated = within @ (counts**2).T  # the (k, k) terms of ``every``
    distinct = n * n - np.sum(counts**2, axis=1)  # pairs of draws from distinct blocks
    across = (lower.sum(axis=(1, 2)) - within.sum(axis=1)) / max(n * n - n, 1)  # the estimate's across part
    # a resample of a single block has no comparison across blocks: there the estimate's part stands
    across_boot = np.where(distinct > 0, (every - repeated) / np.maximum(distinct, 1), across[:, None])
    boot = within_boot / n + (1.0 - 1.0 / n) * across_boot
    return lower.mean(axis=(1, 2)), boot


def resample(n: int, draws: int = BOOTSTRAP_DRAWS, seed: int = BOOTSTRAP_SEED) -> np.ndarray:
    """Bootstrap resamples of ``n`` blocks as block indices (draws x n); the same for every scope of ``n`` blocks."""
    return np.random.default_rng(seed).integers(0, n, size=(draws, n))


def counts(idx: np.ndarray) -> np.ndarray:
    """How often each block occurs in each resample (draws x n)."""
    draws, n = idx.shape
    out = np.zeros((draws, n))
    np.add.at(out, (np.repeat(np.arange(draws), n), idx.ravel()), 1.0)
    return out


def percentile_interval(boot: np.ndarray, level: float = 0.95) -> np.ndarray:
    """Percentile bootstrap interval of each row of ``boot`` (pairs x draws): shape (pairs, 2)."""
    q = (1.0 - level) / 2.0
    return np.quantile(boot, [q, 1.0 - q], axis=1).T


def median_bootstrap(d: np.ndarray, counts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Median of each column of ``d`` (blocks x pairs) and its value on each resample: (pairs,), (pairs, draws).

    ``counts`` (draws x blocks) as in :func:`a12_bootstrap`. Without sorting
    each resample: a resample's k-th order statistic is the sorted column's
    first value whose cumulative count exceeds k.
    """
    n, m = d.shape
    order = np.argsort(d, axis=0, kind="stable")
    ordered = np.take_along_axis(d, order, axis=0)
    cum = np.cumsum(counts.astype(np.int32)[:, order.T], axis=-1)  # (draws, pairs, n)
    columns = np.arange(m)
    low, high = np.sum(cum <= (n - 1) // 2, axis=-1), np.sum(cum <= n // 2, axis=-1)  # (draws, pairs)
    return np.median(d, axis=0), (0.5 * (ordered[low, columns] + ordered[high, columns])).T


def magnitude(a: float) -> str:
    """Vargha-Delaney magnitude of an A12 value (symmetric about 0.5)."""
    s = max(a, 1.0 - a)
    for threshold, name in A12_THRESHOLDS:
        if s >= threshold:
            return name
    return "negligible"


def decide(p_adj, favours_a, favours_b, median_d, p_rope, rope: float, alpha: float = ALPHA) -> np.ndarray:
    """The decision of each pair from a's side (the rule of the module doc)."""
    p_adj, median_d, p_rope = (np.asarray(v, dtype=float) for v in (p_adj, median_d, p_rope))
    significant = p_adj < alpha
    out = np.full(p_adj.shape, "undecided", dtype=object)
    out[significant & np.asarray(favours_a) & (median_d < -rope)] = "better"
    out[significant & np.asarray(favours_b) & (median_d > rope)] = "worse"
    out[p_rope >= EQUIVALENCE_PROBABILITY] = "equivalent"
    return out


def maximal_groups(tuners: list[str], separated: set[frozenset]) -> list[list[str]]:
    """The maximal sets of ``tuners`` no pair of which is ``separated`` (Bron-Kerbosch), in rank order."""
    neighbours = {t: {u for u in tuners if u != t and frozenset((t, u)) not in separated} for t in tuners}
    found = []

    def expand(r, p, x):
        if not p and not x:
            found.append(r)
            return
        pivot = max(p | x, key=lambda u: len(neighbours[u] & p))
        for v in sorted(p - neighbours[pivot], key=tuners.index):
            expand(r | {v}, p & neighbours[v], x & neighbours[v])
            p = p - {v}
            x = x | {v}

    expand(set(), set(tuners), set())
    groups = [sorted(g, key=tuners.index) for g in found]
    return sorted(groups, key=lambda g: [tuners.index(t) for t in g])


# --------------------------------------------------------------------------- one scope


def value_table(
    runs: pd.DataFrame, objective: str, scenario: str, metric: str | None = None
) -> tuple[pd.DataFrame, pd.DataFrame]:
    """One metric (default: the cost) of one study as (plant, seed) x tuners, every tuner, in the run's order.

    Returns the values (``inf`` = failed, NaN = no result) and a same-shaped
    table that is True where the case was not applicable.
    """
    sub = runs[(runs["objective"] == objective) & (runs["scenario"] == scenario)]
    column = "cost" if metric is None or metric == objective.upper() else metric
    cost = ranked_cost(sub, column)
    tuners = list(dict.fromkeys(sub["tuner"]))
    plants = list(dict.fromkeys(sub["plant"]))
    keyed = sub.assign(value=cost, na=sub["status"] == "not-applicable").set_index(["plant", "seed", "tuner"])
    table = keyed["value"].unstack("tuner")
    order = sorted(range(len(table)), key=lambda i: (plants.index(table.index[i][0]), table.index[i][1]))
    table = table.iloc[order].reindex(columns=tuners)
    na = keyed["na"].unstack("tuner").reindex(index=table.index, columns=tuners).fillna(False).astype(bool)
    table.columns.name = na.columns.name = None
    return table, na


def complete_tuners(table: pd.DataFrame, na: pd.DataFrame) -> tuple[pd.DataFrame, dict[str, str]]:
    """The tuners with a result on every (plant, seed) instance of ``table``, and why each other one is left out."""
    excluded = {}
    for t in table.columns:
        missing = table[t].isna().to_numpy()
        if missing.any():
            inapplicable = na[t].to_numpy()
            where = list(dict.fromkeys(na.index[inapplicable].get_level_values("plant")))
            absent = int((missing & ~inapplicable).sum())
            reasons = (["not applicable on " + ", ".join(where)] if where else []) + (
                [f"no result on {absent} of {len(table)} instances"] if absent else []
            )
            excluded[t] = "; ".join(reasons)
    return table.drop(columns=list(excluded)), excluded


def block_values(
    runs: pd.DataFrame, objective: str, scenario: str, plant: str | None = None, metric: str | None = None, tables=None
):
    """One metric of one study as (plant, seed) x the tuners complete on every block, and the tuners left out (reasons).

    ``plant=None``: every plant; ``tables`` may pass :func:`value_table`'s result to save recomputing it.
    """
    table, na = tables if tables is not None else value_table(runs, objective, scenario, metric)
    if plant is not None:
        keep = table.index.get_level_values("plant") == plant
        table, na = table[keep], na[keep]
    return complete_tuners(table, na)


def merged(table: pd.DataFrame) -> pd.DataFrame:
    """``table`` with the ties of each block (row) merged (:func:`merge_ties`)."""
    return pd.DataFrame(
        merge_ties(table.to_numpy()) if table.size else table.to_numpy(), index=table.index, columns=table.columns
    )


def friedman(values: np.ndarray) -> tuple[float, float, str]:
    """Friedman's statistic (tie-corrected, scipy's) of the ``(n blocks, k tuners)`` costs, its p and how p was found.

    With :data:`FRIEDMAN_ASYMPTOTIC_BLOCKS` blocks or more, p is the chi-square approximation's (``"chi2"``). With
    fewer it is the permutation p: each block's ranks (midranks for ties) permuted among the tuners, under the null
    every arrangement equally likely, p the share of arrangements whose statistic reaches the observed one. The tie
    correction is the same for every arrangement, so the statistic orders them as the sum of the squared rank sums
    does. The first block is held fixed (relabelling the tuners changes no statistic): ``"exact"`` over every
    arrangement of the others when there are at most :data:`FRIEDMAN_EXACT`, else ``"permutation"`` over
    :data:`FRIEDMAN_DRAWS` seeded draws, ``(1 + hits) / (1 + draws)``.
    """
    res = scipy.stats.friedmanchisquare(*values.T)
    n, k = values.shape
    if n >= FRIEDMAN_ASYMPTOTIC_BLOCKS:
        return float(res.statistic), float(res.pvalue), "chi2"
    ranks = scipy.stats.rankdata(values, axis=1)
    observed = np.sum(ranks.sum(axis=0) ** 2) * (1 - 1e-12)  # rounding: an arrangement equal to the observed one counts
    if float(math.factorial(k)) ** (n - 1) <= FRIEDMAN_EXACT:
        orders = np.array(list(itertools.permutations(range(k))))
        sums = ranks[:1]
        for block in ranks[1:]:
            sums = (sums[:, None, :] + block[orders][None, :, :]).reshape(-1, k)
        return float(res.statistic), float(np.mean(np.sum(sums**2, axis=1) >= observed)), "exact"
    rng = np.random.default_rng(FRIEDMAN_SEED)
    hits = 0
    for start in range(0, FRIEDMAN_DRAWS, 2_000):
        draws = min(2_000, FRIEDMAN_DRAWS - start)
        order = np.argsort(rng.random((draws, n - 1, k)), axis=2)
        sums = ranks[0] + np.take_along_axis(np.broadcast_to(ranks[1:], order.shape), order, axis=2).sum(axis=1)
        hits += int(np.sum(np.sum(sums**2, axis=1) >= observed))
    return float(res.statistic), (1 + hits) / (1 + FRIEDMAN_DRAWS), "permutation"


def plant_medians(values: pd.DataFrame) -> pd.DataFrame:
    """One value per (plant, tuner): the median over the plant's instances (``inf`` counts as a value)."""
    plants = list(dict.fromkeys(values.index.get_level_values("plant")))
    rows = [np.atleast_1d(quantile(g.to_numpy(dtype=float), 0.5, axis=0)) for _, g in values.groupby(level="plant", sort=False)]
    return pd.DataFrame(
        np.array(rows).reshape(len(plants), values.shape[1]), index=pd.Index(plants, name="plant"), columns=values.columns
    )


def compare(runs: pd.DataFrame, objective: str, scenario: str, plant: str | None = None, metric: str | None = None,
            rope: float = ROPE, alpha: float = ALPHA, tables=None) -> Comparison:  # fmt: skip
    """Every statistic of one study over all plants (``plant=None``, plants as blocks) or over one plant's instances.

    ``metric`` defaults to the study's objective (the tuned cost); ``tables``
    may pass :func:`value_table`'s result to save recomputing it.
    """
    raw, excluded = block_values(runs, objective, scenario, plant, metric, tables)
    metric = metric or objective.upper()
    if plant is None:
        table = plant_medians(raw)
        unit = "plant (median over its instances)"
    else:
        table = raw.droplevel("plant")
        unit = "instance (seed)"
    values = merged(table)
    per_plant = [merged(g.droplevel("plant")) for _, g in raw.groupby(level="plant", sort=False)] if plant is None else [values]
    n, k = values.shape
    ranks = pd.DataFrame(scipy.stats.rankdata(values.to_numpy(), axis=1) if k and n else np.empty((n, k)),
                         index=values.index, columns=values.columns)  # fmt: skip
    mean_ranks = ranks.mean().sort_index().sort_values(kind="stable") if n else pd.Series(0.0, index=values.columns)
    tuners = [str(t) for t in mean_ranks.index]
    notes = []
    omnibus: dict[str, str | float | None] = {"test": "friedman", "statistic": None, "p": None, "p_method": None}
    fully_tied = bool(n) and bool(np.all(ranks.to_numpy() == (k + 1) / 2))
    same = repeats_itself(values[tuners].to_numpy(dtype=float))  # per tuner, in rank order
    repeated = [t for t, one in zip(tuners, same) if one]
    copies = "one instance tuned deterministically on every seed, or failures throughout"
    if k < 2 or n < 2:
        notes.append(f"{k} tuner(s) over {n} block(s): at least 2 of each are needed to compare")
    elif fully_tied:
        notes.append("every block is a tie: no test can separate the tuners")
    elif len(repeated) == k:
        notes.append(f"every tuner has one cost on all {n} blocks ({copies}): the blocks are copies of one, so no test is made")
    elif k >= 3:
        statistic, p_value, method = friedman(values.to_numpy(dtype=float))
        omnibus |= {"statistic": statistic, "p": p_value, "p_method": method}
    else:
        notes.append("the Friedman test needs 3 tuners; with 2 the Wilcoxon test is the comparison")
    pairs = pair_records(values[tuners], [g[tuners] for g in per_plant], plant is None, rope, alpha, same) if k >= 2 and n else []
    if n >= 2 and 2 <= len(repeated) < k and not fully_tied:
        notes.append(f"the tuners {', '.join(repeated)} each have one cost on all {n} blocks ({copies}): "
                     "any two of them compare on copies of one block, and are undecided")  # fmt: skip
    if pairs and 2.0 ** (1 - n) * len(pairs) >= alpha:
        notes.append(f"with {n} blocks the smallest two-sided Wilcoxon p-value is {2.0 ** (1 - n):.2g}, {min(1.0, 2.0 ** (1 - n) * len(pairs)):.2g} "
                     f"after Holm over {len(pairs)} pair(s): no pair can be significant at {alpha}")  # fmt: skip
    separated = {frozenset((p["a"], p["b"])) for p in pairs if p["decision"] in ("better", "worse")}
    feasible = feasible_runs(runs, objective, scenario, plant, tuners)
    # a block's lowest cost is a first when it is finite: a block where every tuner failed has no first
    solved = np.isfinite(values.to_numpy(dtype=float)).any(axis=1) if n else np.zeros(0, bool)
    wins = ranks[solved].eq(ranks[solved].min(axis=1), axis=0).sum() if n else pd.Series(0, index=values.columns)
    entry = {
        "objective": objective, "scenario": scenario, "scope": plant or ALL_PLANTS, "metric": metric,
        "blocks": int(n), "block": unit, "omnibus": omnibus,
        "ranking": [{"tuner": t, "mean_rank": float(mean_ranks[t]), "median_cost": finite_or_none(quantile(values[t].to_numpy(), 0.5)),
                     "n_first": int(wins[t]), "n_failed": int(np.isinf(values[t]).sum())} | feasible.get(t, {}) for t in tuners],
        "pairs": pairs,
        "groups": maximal_groups(tuners, separated) if tuners else [],
        "excluded": excluded, "notes": notes,
        "settings": {"alpha": alpha, "rope": rope, "tie_tolerance": TIE_TOLERANCE, "family": f"Wilcoxon signed-rank, Holm over all {len(pairs)} pairs",
                     "equivalence_probability": EQUIVALENCE_PROBABILITY, "posterior_draws": POSTERIOR_DRAWS, "bootstrap_draws": BOOTSTRAP_DRAWS},
    }  # fmt: skip
    return Comparison(objective=objective, scenario=scenario, scope=plant or ALL_PLANTS, metric=metric, values=values,
                      ranks=ranks, entry=entry, excluded=excluded, notes=notes)  # fmt: skip


def repeats_itself(v: np.ndarray) -> np.ndarray:
    """Which columns of ``v`` (blocks x tuners) hold one value on every block.

    Two such tuners compare on copies of one block: the same instance tuned
    deterministically on every seed (``perturbed = false``), or failures throughout.
    """
    return (v == v[:1]).all(axis=0) if len(v) else np.zeros(v.shape[1], bool)


def finite_or_none(value: float) -> float | None:
    """JSON has no infinity: non-finite values are stored as null."""
    return float(value) if np.isfinite(value) else None


def pair_records(
    values: pd.DataFrame, per_plant: list[pd.DataFrame], across_plants: bool, rope: float, alpha: float, repeated
) -> list[dict]:
    """The pair records of one scope: every pair (a, b) with a ranked before b; ``repeated``: per column of
    ``values``, whether it holds one value on every block (:func:`repeats_itself`)."""
    tuners = list(values.columns)
    index = list(itertools.combinations(range(len(tuners)), 2))
    v = values.to_numpy(dtype=float)
    ia, ib = [i for i, _ in index], [j for _, j in index]
    d = relative_difference(v[:, ia], v[:, ib])
    stat, p = paired_wilcoxon(d)
    p_adj = holm(p)
    rank_a, rank_b = signed_rank_sums(d)
    wins, losses = (d < 0).sum(axis=0), (d > 0).sum(axis=0)
    both_failed = (np.isinf(v[:, ia]) & np.isinf(v[:, ib])).sum(axis=0)  # ties at inf: no evidence of equal quality
    p_sign = sign_test(wins, losses)
    posterior, draws = refined_posterior(d, rope)
    resampled = counts(resample(len(d)))
    median_d, boot_d = median_bootstrap(d, resampled)
    d_ci = percentile_interval(boot_d)
    if across_plants:  # the mean of the per-plant A12, resampling the plants
        per = np.array([a12_matrix(g.to_numpy(float)[:, ia], g.to_numpy(float)[:, ib]) for g in per_plant])  # (plants, pairs)
        a12_point, a12_boot = per.mean(axis=0), (resampled @ per / len(per)).T
    else:
        g = per_plant[0].to_numpy(float)
        a12_point, a12_boot = a12_bootstrap(g[:, ia], g[:, ib], resampled)
    a12_ci = percentile_interval(a12_boot)
    decision = decide(p_adj, rank_a > rank_b, rank_b > rank_a, median_d, posterior[:, 1], rope, alpha)
    if len(d) < 2:  # one block decides nothing, not even equivalence (the posterior then is mostly its prior)
        decision[:] = "undecided"
    repeated = np.asarray(repeated, dtype=bool)  # nor do copies of one block
    decision[repeated[ia] & repeated[ib]] = "undecided"
    return [{
        "a": tuners[i], "b": tuners[j], "n": int(len(d)), "wins": int(wins[q]), "ties": int(len(d) - wins[q] - losses[q]),
        "both_failed": int(both_failed[q]), "losses": int(losses[q]), "statistic": finite_or_none(stat[q]), "p": float(p[q]), "p_adj": float(p_adj[q]),
        "p_sign": float(p_sign[q]), "a12": float(a12_point[q]), "a12_ci": [float(c) for c in a12_ci[q]],
        "median_rel_diff": float(median_d[q]), "median_rel_diff_ci": [float(c) for c in d_ci[q]],
        "p_better": float(posterior[q, 0]), "p_rope": float(posterior[q, 1]), "p_worse": float(posterior[q, 2]),
        "posterior_draws": int(draws[q]),
        "decision": str(decision[q]),
    } for q, (i, j) in enumerate(index)]  # fmt: skip


def compare_all(runs: pd.DataFrame, metrics=INTEGRALS, rope: float = ROPE) -> list[Comparison]:
    """Over all plants and per plant, for every study of the run: its objective first, then the other ``metrics``."""
    out = []
    for objective, scenario in runs[STUDY].drop_duplicates().itertuples(index=False):
        study = runs[(runs["objective"] == objective) & (runs["scenario"] == scenario)]
        plants = list(dict.fromkeys(study["plant"]))
        for metric in dict.fromkeys([objective.upper(), *metrics]):
            tables = value_table(study, objective, scenario, metric)
            out += [compare(study, objective, scenario, plant, metric, rope=rope, tables=tables) for plant in [None, *plants]]
    return out


def verdicts(comparisons: list[Comparison]) -> list[dict]:
    """The records of ``stats/verdicts.json``, one per comparison."""
    return [c.entry for c in comparisons]


# --------------------------------------------------------------------------- words (rendered from the records)


def friedman_text(omnibus: dict, alpha: float = ALPHA) -> str:
    """``chi2=..., p=...`` of a Friedman record, naming a p that is not the chi-square approximation's."""
    how = {"exact": ", the exact permutation p of so few blocks",
           "permutation": f", the permutation p of so few blocks ({FRIEDMAN_DRAWS:,} draws)"}.get(omnibus.get("p_method") or "", "")  # fmt: skip
    if omnibus.get("p_method") == "permutation" and omnibus["p"] == 1 / (1 + FRIEDMAN_DRAWS):
        how = f", the permutation p of so few blocks: none of {FRIEDMAN_DRAWS:,} draws reached the statistic, the smallest p they give"
    return f"chi2={omnibus['statistic']:.1f}, {pformat(omnibus['p'], alpha)}{how}"


def pformat(p: float | None, alpha: float = ALPHA) -> str:
    """``p=...`` in two significant digits, more where that would show ``alpha`` for a p that is not (``p<1e-16``
    below double precision's resolution).

    Examples
    --------
    >>> pformat(0.012), pformat(0.0498), pformat(0.04996), pformat(0.05)
    ('p=0.012', 'p=0.0498', 'p=0.04996', 'p=0.05')
    """
    if p is None or np.isnan(p):
        return "p=n/a"
    if p < 1e-16:
        return "p<1e-16"
    digits = 2
    while float(f"{p:.{digits}g}") == alpha != p and digits < 17:
        digits += 1
    return f"p={p:.{digits}g}"


def percent(x: float) -> str:
    """A relative difference in per cent, signed (two significant digits, whole per cents from 100 %).

    Examples
    --------
    >>> percent(-1.0), percent(0.0123), percent(0)
    ('-100 %', '+1.2 %', '0 %')
    """
    if x == 0:
        return "0 %"
    return f"{100 * x:+.0f} %" if abs(x) >= 0.995 else f"{100 * x:+.2g} %"


def a12_text(a: float) -> str:
    """A12 to two decimals, more where fewer would put it across a magnitude threshold (0.556 is negligible, 0.56 not).

    >>> a12_text(0.5564), a12_text(0.5596), a12_text(0.5612), a12_text(1.0)
    ('0.556', '0.5596', '0.56', '1.00')
    """
    digits = 2
    while magnitude(float(f"{a:.{digits}f}")) != magnitude(a) and digits < 17:
        digits += 1
    return f"{a:.{digits}f}"


def ties_text(p: dict) -> str:
    """A pair's ties, naming those where both tuners failed (an equivalence they carry is one of failures).

    Examples
    --------
    >>> ties_text({"ties": 3, "both_failed": 0}), ties_text({"ties": 18, "both_failed": 17})
    ('3 ties', '18 ties (both failed on 17)')
    """
    both = f" (both failed on {p['both_failed']})" if p.get("both_failed") else ""
    return f"{p['ties']} ties{both}"


def pair_sentence(p: dict) -> str:
    """Every statistic of one pair in a clause, from a's side."""
    lo, hi = p["a12_ci"]
    dlo, dhi = p["median_rel_diff_ci"]
    favour = "" if magnitude(p["a12"]) == "negligible" else f", in favour of {p['a'] if p['a12'] > 0.5 else p['b']}"
    # n blocks have C(2n - 1, n) distinct resamples: 1 for one block, 3 for two, 35 for four; too few for an interval
    # to mean anything, so the text shows none (the tables keep them)
    shown = p["n"] >= MIN_INTERVAL_BLOCKS
    a12_ci, d_ci = (f" [{lo:.2f}, {hi:.2f}]", f" [{percent(dlo)}, {percent(dhi)}]") if shown else ("", "")
    return (f"{p['a']} against {p['b']}: {p['decision']} (Wilcoxon {pformat(p['p'])}, Holm {pformat(p['p_adj'])}; "
            f"wins {p['wins']} of {p['n']}, {ties_text(p)}; A12={a12_text(p['a12'])}{a12_ci} "
            f"({magnitude(p['a12'])}{favour}); median relative difference {percent(p['median_rel_diff'])}{d_ci}; "
            f"P(better)={p['p_better']:.2f}, P(rope)={p['p_rope']:.2f}, P(worse)={p['p_worse']:.2f})")  # fmt: skip


def record_pair(e: dict, a: str, b: str) -> dict:
    """The pair (a, b) of a record, from a's side."""
    for p in e["pairs"]:
        if (p["a"], p["b"]) == (a, b):
            return p
        if (p["a"], p["b"]) == (b, a):
            return mirror(p)
    raise KeyError((a, b))


# a pair's decision from a's side, as the verdict words it before b
DECISION_WORDS = {"better": "better than", "equivalent": "practically equivalent to", "undecided": "undecided against",
                  "worse": "worse than"}  # fmt: skip


def disagreements(e: dict) -> list[dict]:
    """Pairs whose mean ranks and win counts point different ways: a ranks better, b wins more blocks."""
    rank = {r["tuner"]: r["mean_rank"] for r in e["ranking"]}
    return [p for p in e["pairs"] if rank[p["a"]] < rank[p["b"]] and p["losses"] > p["wins"]]


def metric_words(e: dict) -> str:
    """How a record's verdict names its metric: ``ITSE``, or a trade-off study's cost by its criteria (the record's
    ``metric``, the study's name in capitals, is its key)."""
    if e["metric"] == e["objective"].upper() and is_study(e["objective"]):
        return f"the trade-off cost (1 - HV/prod(r)) of {' / '.join(e['objective'].split(','))}"
    return e["metric"]


def constraint_rule(e: dict) -> str:
    """How a record of a constrained study ranks a stable controller that breaks a constraint (a clause); empty for
    a study without constraints."""
    if not any("n_feasible" in r for r in e["ranking"]):
        return ""
    if e["metric"] == e["objective"].upper():
        return "a controller that breaks a constraint counts as cost inf too"
    return f"a controller that breaks a constraint is ranked by its own {e['metric']}"


def feasibility_words(e: dict) -> str:
    """How many runs of each tuner of a constrained study's record ended feasible, why the others did not, and how
    the ranking counts them; empty for a study without constraints."""
    ranking = [r for r in e["ranking"] if "n_feasible" in r]
    if not ranking:
        return ""
    short = []
    for r in ranking:
        if r["n_feasible"] < r["n_runs"]:
            failed, broken = r["n_runs"] - r["n_feasible"] - r["n_infeasible"], r["n_infeasible"]
            why = [f"{broken} {'breaks' if broken == 1 else 'break'} a constraint"] * bool(broken)
            why += [f"{failed} failed or unstable"] * bool(failed)
            short.append(f"{r['tuner']} {r['n_feasible']} of {r['n_runs']} ({', '.join(why)})")
    if not short:
        return "Every run of every tuner ended feasible."
    rest = "; every run of the others" if len(short) < len(ranking) else ""
    return f"Feasible runs: {', '.join(short)}{rest}. Failed and unstable runs count as inf, and {constraint_rule(e)}."


def failure_words(e: dict) -> str:
    """How many blocks of each tuner of an unconstrained study's record failed (cost inf); empty when none did."""
    failed = [f"{r['tuner']} {r['n_failed']} of {e['blocks']}" for r in e["ranking"] if r["n_failed"]]
    if not failed:
        return ""
    rest = "; none of the others" if len(failed) < len(e["ranking"]) else ""
    return f"Blocks failed (an unstable loop or an error, counted as inf): {', '.join(failed)}{rest}."


def verdict(e: dict | Comparison) -> str:
    """The record in a few sentences: who ranks first, what each decision says, the groups and the disagreements."""
    e = e.entry if isinstance(e, Comparison) else e
    s = e["settings"]
    where = "over all plants" if e["scope"] == ALL_PLANTS else f"on {e['scope']}"
    what = metric_words(e)
    n, tuners = e["blocks"], [r["tuner"] for r in e["ranking"]]
    k = len(tuners)
    tail = f" Excluded: {'; '.join(f'{t} ({why})' for t, why in e['excluded'].items())}." if e["excluded"] else ""
    if k < 2 or n < 1:
        only = f" ({tuners[0]})" if k == 1 else ""
        return f"{what[0].upper()}{what[1:]} {where}: {k} tuner{only} with a result on every block, nothing to compare.{tail}"
    kind = "plants, each the median over its instances" if e["scope"] == ALL_PLANTS else "its instances"
    best = tuners[0]
    first = [r["tuner"] for r in e["ranking"] if r["mean_rank"] == e["ranking"][0]["mean_rank"]]
    opening = f"{best} ranks first" if len(first) == 1 else f"{', '.join(first)} tie for first"
    words = [f"{opening} on {what} {where} (mean rank {e['ranking'][0]['mean_rank']:.2f} of {k}; {n} blocks: {kind})."]
    feasibility = feasibility_words(e) or failure_words(e)
    if feasibility:
        words.append(feasibility)
    o = e["omnibus"]
    if o["p"] is not None:
        real = "a significant" if o["p"] < s["alpha"] else "no significant"
        words.append(f"The Friedman test finds {real} difference among the {k} tuners ({friedman_text(o, s['alpha'])}).")
    words += [f"{note[0].upper()}{note[1:]}." for note in e["notes"]]
    by: dict[str, list[str]] = {d: [] for d in DECISIONS}
    for t in tuners[1:]:
        by[record_pair(e, best, t)["decision"]].append(t)
    said = [f"{DECISION_WORDS[d]} {', '.join(by[d])}" for d in ("better", "equivalent", "undecided", "worse") if by[d]]
    words.append(
        f"Decisions for {best}{' (tied first)' if len(first) > 1 else ''} ({s['family']}, ROPE ±{100 * s['rope']:g} %): {'; '.join(said)}."
    )
    words.append(pair_sentence(record_pair(e, best, tuners[1])) + ".")
    words.append("Groups no decision separates: " + "; ".join("{" + ", ".join(g) + "}" for g in e["groups"]) + ".")
    split = disagreements(e)
    if split:
        words.append("Mean rank and win count point different ways: " + "; ".join(
            f"{p['a']} ranks better, {p['b']} wins {p['losses']} blocks to {p['wins']} (sign test {pformat(p['p_sign'])}; "
            f"{p['a']} {DECISION_WORDS[p['decision']]} {p['b']})" for p in split) + ".")  # fmt: skip
    return " ".join(words) + tail


# --------------------------------------------------------------------------- tables (rendered from the records)


def _keys(e: dict) -> dict[str, str]:
    return {"objective": e["objective"], "scenario": e["scenario"], "metric": e["metric"], "scope": e["scope"]}


def tables(records: list[dict] | list[Comparison]) -> dict[str, pd.DataFrame]:
    """The records as flat long tables, one per file of ``stats/`` (name -> table)."""
    records = [r.entry if isinstance(r, Comparison) else r for r in records]
    omnibus, ranks, pairs, groups, words = [], [], [], [], []
    for e in records:
        o = e["omnibus"]
        omnibus.append(_keys(e) | {"k": len(e["ranking"]), "n_blocks": e["blocks"], "block": e["block"], "test": o["test"],
                                   "statistic": np.nan if o["statistic"] is None else o["statistic"],
                                   "p_value": np.nan if o["p"] is None else o["p"], "p_method": o.get("p_method") or "",
                                   "tuners": " ".join(r["tuner"] for r in e["ranking"]),
                                   "excluded": "; ".join(f"{t} ({why})" for t, why in e["excluded"].items()), "note": "; ".join(e["notes"])})  # fmt: skip
        ranks += [_keys(e) | r | {"median_cost": np.inf if r["median_cost"] is None else r["median_cost"]} for r in e["ranking"]]
        for p in e["pairs"]:
            flat = {k: v for k, v in p.items() if not k.endswith("_ci")}
            flat |= {"a12_lo": p["a12_ci"][0], "a12_hi": p["a12_ci"][1],
                     "median_rel_diff_lo": p["median_rel_diff_ci"][0], "median_rel_diff_hi": p["median_rel_diff_ci"][1]}  # fmt: skip
            pairs.append(_keys(e) | flat)
        groups += [_keys(e) | {"group": i + 1, "tuners": " ".join(g)} for i, g in enumerate(e["groups"])]
        words.append(_keys(e) | {"verdict": verdict(e)})
    return {"friedman": pd.DataFrame(omnibus), "mean_ranks": pd.DataFrame(ranks), "pairs": pd.DataFrame(pairs),
            "groups": pd.DataFrame(groups), "verdicts": pd.DataFrame(words)}  # fmt: skip


def decision_matrix(e: dict, column: str = "decision") -> pd.DataFrame:
    """One field of every pair as a square matrix in rank order, each cell from the row tuner's side."""
    tuners = [r["tuner"] for r in e["ranking"]]
    m = pd.DataFrame("--", index=tuners, columns=tuners, dtype=object)
    for a, b in itertools.permutations(tuners, 2):
        m.loc[a, b] = record_pair(e, a, b)[column]
    return m


def separation_matrix(e: dict) -> pd.DataFrame:
    """The diagram's significance matrix: the Holm p where a decision separates the pair, 1 elsewhere.

    Drawn with this matrix, the critical-difference diagram's bars are exactly ``e["groups"]``.
    """
    tuners = [r["tuner"] for r in e["ranking"]]
    m = pd.DataFrame(1.0, index=tuners, columns=tuners)
    for p in e["pairs"]:
        if p["decision"] in ("better", "worse"):
            m.loc[p["a"], p["b"]] = m.loc[p["b"], p["a"]] = min(p["p_adj"], 0.5 * e["settings"]["alpha"])
    return m
