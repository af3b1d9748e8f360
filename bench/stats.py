"""Statistical comparison of tuners over (plant, seed) blocks, and the verdict in words.

Design (Demšar 2006; Vargha & Delaney 2000):

* A *block* is one (plant, seed); its value for a tuner is the tuned
  controller's cost on the study's objective (or, for the secondary
  comparisons, another integral metric of the same controller). An unstable loop and a tuner that
  raised both count as ``+inf`` -- the worst possible result, and a legitimate
  value for rank-based tests: ties among infinite costs share their average rank.
* Paired differences ``inf - inf`` are undefined; two failures on one block are
  a tie (difference 0), a failure against a finite cost is a difference of
  ``+-inf`` (the largest in magnitude). Zero differences are split evenly
  between the signs (``zero_method="zsplit"``, as Demšar recommends).
* Practical ties: costs are compared at ``TIE_DIGITS`` significant digits, so
  two optimisers that reach the same optimum to within one part in 10^6 tie
  in every rank statistic instead of one "winning" by rounding noise.
* Incomplete blocks: a tuner that is not applicable (or missing) on some block
  is left out of that comparison and listed in ``excluded`` with the reason;
  the tests run over the tuners complete on every block. The per-plant
  comparisons still include it wherever it applies.
* Tests: Friedman (scipy), Nemenyi post-hoc p-values (scikit-posthocs), pairwise
  Wilcoxon signed-rank (scipy) with Holm's correction (statsmodels).
* Effect size ``A12[a, b]`` is the probability that a run of ``a`` gets a
  *lower* cost than a run of ``b`` (ties count one half): above 0.5 favours
  ``a``. Per plant it is the unpaired Vargha-Delaney statistic over seeds;
  across plants it is the mean of the per-plant values (pooling the raw costs
  of different plants would compare incommensurable scales). Magnitudes by
  ``|A12 - 0.5|``: 0.06 small, 0.14 medium, 0.21 large (A12 = 0.56/0.64/0.71).
"""

from __future__ import annotations

import contextlib
import gc
import itertools
from dataclasses import dataclass, field

import numpy as np
import pandas as pd
import scikit_posthocs as sp
import scipy.stats
from statsmodels.stats.multitest import multipletests

# costs agreeing to this many significant digits count as ties in the rank statistics
TIE_DIGITS = 6

from bench.engine import INTEGRALS
from bench.summary import STUDY, quantile

ALPHA = 0.05
ALL_PLANTS = "all"
A12_THRESHOLDS = ((0.71, "large"), (0.64, "medium"), (0.56, "small"))


@dataclass
class Comparison:
    """All statistics of one study (objective, scenario) on one scope (all plants or one).

    Attributes
    ----------
    values : DataFrame
        Blocks ``(plant, seed)`` x compared tuners: the values of ``metric`` (``inf`` = failed).
    excluded : dict
        Tuner -> why it is not compared.
    ranks : DataFrame
        Within-block ranks of ``values`` (1 = lowest cost; ties share the mean rank).
    mean_ranks : Series
        Mean rank per tuner, best first.
    friedman : (float, float) or None
        Statistic and p-value; None when not computable (``note`` says why).
    nemenyi : DataFrame or None
        Post-hoc p-value matrix.
    wilcoxon : DataFrame
        One row per pair: n, statistic, raw and Holm-adjusted p-values,
        and how often ``tuner_a`` was better / tied / worse.
    a12 : DataFrame
        Effect-size matrix (see the module docstring).
    """

    objective: str
    scenario: str
    scope: str
    metric: str
    values: pd.DataFrame
    excluded: dict[str, str]
    ranks: pd.DataFrame
    mean_ranks: pd.Series
    friedman: tuple[float, float] | None
    nemenyi: pd.DataFrame | None
    wilcoxon: pd.DataFrame
    a12: pd.DataFrame
    notes: list[str] = field(default_factory=list)

    @property
    def tuners(self) -> list[str]:
        """The compared tuners, best mean rank first."""
        return [str(t) for t in self.mean_ranks.index.to_numpy()]

    def pair(self, a: str, b: str) -> dict:
        """The Wilcoxon row of the pair (a, b) in either order."""
        if not hasattr(self, "_pairs"):
            self._pairs = {frozenset((r["tuner_a"], r["tuner_b"])): r for r in self.wilcoxon.to_dict("records")}
        return self._pairs[frozenset((a, b))]


def critical_difference(k: int, n: int, alpha: float = ALPHA) -> float:
    """Nemenyi critical difference of mean ranks for ``k`` tuners over ``n`` blocks (Demšar 2006, eq. 5).

    Examples
    --------
    >>> round(critical_difference(4, 14), 3)  # Demšar's example: q_0.05 = 2.569
    1.254
    """
    q = scipy.stats.studentized_range.ppf(1.0 - alpha, k, np.inf) / np.sqrt(2.0)
    return float(q * np.sqrt(k * (k + 1) / (6.0 * n)))


def block_values(runs: pd.DataFrame, objective: str, scenario: str, plant: str | None = None, metric: str | None = None):
    """One metric (default: the cost) of one study as blocks x tuners, and the tuners left out.

    Returns
    -------
    values : DataFrame
        Index ``(plant, seed)``, one column per tuner complete on every block.
    excluded : dict
        Tuner -> reason (not applicable on which plants, or missing blocks).
    """
    sub = runs[(runs["objective"] == objective) & (runs["scenario"] == scenario)]
    if plant is not None:
        sub = sub[sub["plant"] == plant]
    column = "cost" if metric is None or metric == objective.upper() else metric
    cost = sub[column].astype(float).where(sub["stable"].astype(bool), np.inf)
    cost = cost.where(sub["status"] != "error", np.inf).where(sub["status"] != "not-applicable", np.nan)
    tuners = list(dict.fromkeys(sub["tuner"]))
    plants = list(dict.fromkeys(sub["plant"]))
    table = sub.assign(value=cost).set_index(["plant", "seed", "tuner"])["value"].unstack("tuner")
    order = sorted(range(len(table)), key=lambda i: (plants.index(table.index[i][0]), table.index[i][1]))
    table = table.iloc[order].reindex(columns=tuners)
    excluded = {}
    for t in tuners:
        missing = table[t].isna()
        if missing.any():
            na = sub[(sub["tuner"] == t) & (sub["status"] == "not-applicable")]
            if len(na):
                excluded[t] = "not applicable on " + ", ".join(dict.fromkeys(na["plant"]))
            else:
                excluded[t] = f"no result on {int(missing.sum())} of {len(table)} blocks"
    values = table.drop(columns=list(excluded)).apply(significant_digits)
    values.columns.name = None
    return values, excluded


def significant_digits(values, digits: int = TIE_DIGITS):
    """``values`` rounded to ``digits`` significant digits (``inf`` and NaN unchanged).

    Examples
    --------
    >>> significant_digits(np.array([1.48809881e-07, 1.488099233e-07, np.inf])).tolist()
    [1.4881e-07, 1.4881e-07, inf]
    """
    v = np.asarray(values, dtype=float)
    finite = np.isfinite(v) & (v != 0)
    scale = np.ones_like(v)
    scale[finite] = 10.0 ** (digits - 1 - np.floor(np.log10(np.abs(v[finite]))))
    out = np.where(finite, np.round(v * scale) / scale, v)
    return pd.Series(out, index=values.index) if isinstance(values, pd.Series) else out


def a12(x, y) -> float:
    """Probability that a draw from ``x`` is lower than one from ``y`` (ties count one half).

    Examples
    --------
    >>> a12([1, 2], [3, 4]), a12([1, 2], [2, 1]), a12([np.inf], [np.inf])
    (1.0, 0.5, 0.5)
    """
    x, y = np.asarray(x, float)[:, None], np.asarray(y, float)[None, :]
    return float(np.mean(x < y) + 0.5 * np.mean(x == y))


def favour(a: float, row: str, column: str) -> str:
    """``", in favour of X"`` for a non-negligible A12, naming the tuner it favours."""
    if magnitude(a) == "negligible":
        return ""
    return f", in favour of {row if a > 0.5 else column}"


def magnitude(a: float) -> str:
    """Vargha-Delaney magnitude of an A12 value (symmetric about 0.5)."""
    s = max(a, 1.0 - a)
    for threshold, name in A12_THRESHOLDS:
        if s >= threshold:
            return name
    return "negligible"


def a12_matrix(values: pd.DataFrame) -> pd.DataFrame:
    """Effect-size matrix of a block table: per plant over seeds, averaged over plants."""
    tuners = list(values.columns)
    per_plant = []
    for _, g in values.groupby(level="plant", sort=False):
        v = g.to_numpy(dtype=float)  # (seeds, tuners)
        # lower[a, b] = mean over seed pairs (s, r) of v[s, a] < v[r, b]
        lower = np.mean(v[:, None, :, None] < v[None, :, None, :], axis=(0, 1))
        equal = np.mean(v[:, None, :, None] == v[None, :, None, :], axis=(0, 1))
        per_plant.append(lower + 0.5 * equal)
    mean = np.mean(per_plant, axis=0) if per_plant else np.full((len(tuners),) * 2, np.nan)
    return pd.DataFrame(mean, index=tuners, columns=tuners)


EXACT_WILCOXON_MAX_N = 50


def paired_wilcoxon(x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Wilcoxon signed-rank statistics and p-values of the columns of ``x - y`` (see module doc).

    ``x`` and ``y`` have shape (n_blocks, n_pairs); a column of ties gets p = 1.
    """
    x, y = np.atleast_2d(np.asarray(x, float).T).T, np.atleast_2d(np.asarray(y, float).T).T
    with np.errstate(invalid="ignore"):
        d = np.where(np.isinf(x) & np.isinf(y), 0.0, x - y)
    stat, p = np.full(d.shape[1], np.nan), np.ones(d.shape[1])
    informative = ~np.all(d == 0, axis=0)
    # the exact null distribution where it exists (no zero and no tied |d|, n <= 50); elsewhere the normal
    # approximation with tie correction (scipy's default would run a permutation test: minutes on a full run)
    exact = informative & (len(d) <= EXACT_WILCOXON_MAX_N) & np.array([untied(col) for col in d.T], dtype=bool)
    for method, columns in (("exact", exact), ("approx", informative & ~exact)):
        if columns.any():
            res = scipy.stats.wilcoxon(d[:, columns], zero_method="zsplit", method=method, axis=0)
            stat[columns], p[columns] = res.statistic, res.pvalue
    return stat, p


def untied(d: np.ndarray) -> bool:
    """True when the differences have no zero and no two equal magnitudes (the exact test applies)."""
    a = np.abs(d)
    return bool(np.all(a > 0) and len(np.unique(a)) == len(a))


def wilcoxon_holm(values: pd.DataFrame) -> pd.DataFrame:
    """Pairwise Wilcoxon signed-rank tests over blocks, Holm-adjusted within the family of pairs."""
    columns = ["tuner_a", "tuner_b", "n", "statistic", "p_value", "p_holm", "a_better", "ties", "a_worse"]
    pairs = list(itertools.combinations(range(values.shape[1]), 2))
    if not pairs or not len(values):
        return pd.DataFrame(columns=columns)
    v = values.to_numpy(dtype=float)
    x, y = v[:, [i for i, _ in pairs]], v[:, [j for _, j in pairs]]
    stat, p = paired_wilcoxon(x, y)
    ties = x == y
    names = list(values.columns)
    return pd.DataFrame({
        "tuner_a": [names[i] for i, _ in pairs], "tuner_b": [names[j] for _, j in pairs], "n": len(v),
        "statistic": stat, "p_value": p, "p_holm": multipletests(p, method="holm")[1],
        "a_better": ((x < y) & ~ties).sum(axis=0), "ties": ties.sum(axis=0), "a_worse": ((x > y) & ~ties).sum(axis=0),
    }, columns=columns)  # fmt: skip


def compare(runs: pd.DataFrame, objective: str, scenario: str, plant: str | None = None, metric: str | None = None) -> Comparison:
    """Every statistic of one study over all plants (``plant=None``) or over one plant's seeds.

    ``metric`` defaults to the study's objective (the tuned cost).
    """
    values, excluded = block_values(runs, objective, scenario, plant, metric)
    k, n = values.shape[1], values.shape[0]
    ranks = pd.DataFrame(scipy.stats.rankdata(values.to_numpy(), axis=1) if k and n else np.empty((n, k)),
                         index=values.index, columns=values.columns)  # fmt: skip
    mean_ranks = ranks.mean().sort_index().sort_values(kind="stable")
    notes = []
    friedman = nemenyi = None
    fully_tied = bool(n) and bool(np.all(ranks.to_numpy() == (k + 1) / 2))
    if k < 2 or n < 2:
        notes.append(f"{k} tuner(s) over {n} block(s): at least 2 of each are needed to compare")
    elif fully_tied:
        notes.append("every block is a tie: no test can separate the tuners")
    else:
        nemenyi = sp.posthoc_nemenyi_friedman(values.reset_index(drop=True))
        if k >= 3:
            res = scipy.stats.friedmanchisquare(*values.to_numpy().T)
            friedman = (float(res.statistic), float(res.pvalue))
        else:
            notes.append("the Friedman test needs 3 tuners; with 2 the Wilcoxon test is the comparison")
    wilcoxon = wilcoxon_holm(values)
    if k >= 2 and 1 <= n and 2.0 ** (1 - n) >= ALPHA:
        notes.append(f"with {n} blocks the smallest two-sided Wilcoxon p-value is {2.0 ** (1 - n):.2g}: no pair can be "
                     f"significant at {ALPHA}")  # fmt: skip
    return Comparison(objective=objective, scenario=scenario, scope=plant or ALL_PLANTS, metric=metric or objective.upper(), values=values,
                      excluded=excluded, ranks=ranks, mean_ranks=mean_ranks, friedman=friedman, nemenyi=nemenyi,
                      wilcoxon=wilcoxon, a12=a12_matrix(values), notes=notes)  # fmt: skip


@contextlib.contextmanager
def cheap_gc():
    """Make ``gc.collect()`` cheap for a while by freezing the objects that exist now.

    statsmodels' ``multipletests`` calls ``gc.collect()`` on every Holm
    adjustment; with a run's tables in memory each call walks the whole heap
    and dominates the statistics' run time. Frozen objects are skipped by the
    collector; they are unfrozen afterwards.
    """
    gc.freeze()
    try:
        yield
    finally:
        gc.unfreeze()


def compare_all(runs: pd.DataFrame, metrics=INTEGRALS) -> list[Comparison]:
    """Over all plants and per plant, for every study of the run: its objective first, then the other ``metrics``."""
    with cheap_gc():
        return _compare_all(runs, metrics)


def _compare_all(runs: pd.DataFrame, metrics) -> list[Comparison]:
    out = []
    for objective, scenario in runs[STUDY].drop_duplicates().itertuples(index=False):
        plants = list(dict.fromkeys(runs.loc[(runs["objective"] == objective) & (runs["scenario"] == scenario), "plant"]))
        for metric in dict.fromkeys([objective.upper(), *metrics]):
            out += [compare(runs, objective, scenario, plant, metric) for plant in [None, *plants]]
    return out


# --------------------------------------------------------------------------- words


def pformat(p: float) -> str:
    """``p=...`` in two significant digits (``p<1e-16`` below double precision's resolution)."""
    if np.isnan(p):
        return "p=n/a"
    return "p<1e-16" if p < 1e-16 else f"p={p:.2g}"


def verdict(c: Comparison, alpha: float = ALPHA) -> str:
    """The comparison in a few sentences: who ranks first, and whether that is statistically real."""
    where = "over all plants" if c.scope == ALL_PLANTS else f"on {c.scope}"
    n, k = c.values.shape[0], c.values.shape[1]
    tail = f" Excluded: {'; '.join(f'{t} ({why})' for t, why in c.excluded.items())}." if c.excluded else ""
    if k < 2 or n < 1:
        only = f" ({c.tuners[0]})" if k == 1 else ""
        return f"{c.metric} {where}: {k} tuner{only} with a result on every block, nothing to compare.{tail}"
    tuners = c.tuners
    best, second = tuners[0], tuners[1]
    r = c.mean_ranks
    words = [f"{best} ranks first on {c.metric} {where} (mean rank {r[best]:.2f} of {k}, {n} blocks)."]
    if c.friedman is not None:
        stat, p = c.friedman
        real = "a significant" if p < alpha else "no significant"
        words.append(f"The Friedman test finds {real} difference among the {k} tuners (chi2={stat:.1f}, {pformat(p)}).")
    words += [f"{note[0].upper()}{note[1:]}." for note in c.notes]
    row = c.pair(best, second)
    effect = c.a12.loc[best, second]
    sig = "significant" if row["p_holm"] < alpha else "not significant"
    words.append(
        f"Its difference from {second} (second, mean rank {r[second]:.2f}) is {sig} at {pformat(row['p_holm'])} "
        f"(Wilcoxon signed-rank, Holm), effect size A12={effect:.2f} ({magnitude(effect)}{favour(effect, best, second)})."
    )
    if k > 2:
        tied = [t for t in tuners[1:] if c.pair(best, t)["p_holm"] >= alpha]
        if not tied:
            words.append(f"{best} is significantly better than each of the other {k - 1} tuners.")
        else:
            words.append(f"Not significantly different from {best}: {', '.join(tied)}.")
    return " ".join(words) + tail


# --------------------------------------------------------------------------- tables


def _keys(c: Comparison) -> dict[str, str]:
    return {"objective": c.objective, "scenario": c.scenario, "metric": c.metric, "scope": c.scope}


def _pairs_long(c: Comparison, matrix: pd.DataFrame | None, name: str) -> list[dict]:
    if matrix is None:
        return []
    tuners = c.tuners
    m = matrix.loc[tuners, tuners].to_numpy()
    return [_keys(c) | {"tuner_a": tuners[i], "tuner_b": tuners[j], name: float(m[i, j])}
            for i, j in itertools.permutations(range(len(tuners)), 2)]  # fmt: skip


def tables(comparisons: list[Comparison]) -> dict[str, pd.DataFrame]:
    """The comparisons as flat long tables, one per file of ``stats/`` (name -> table)."""
    friedman, ranks, nemenyi, wilcoxon, effect, verdicts = [], [], [], [], [], []
    for c in comparisons:
        stat, p = c.friedman if c.friedman else (np.nan, np.nan)
        friedman.append(_keys(c) | {"k": c.values.shape[1], "n_blocks": c.values.shape[0],
                                    "statistic": stat, "p_value": p, "tuners": " ".join(c.tuners),
                                    "excluded": "; ".join(f"{t} ({why})" for t, why in c.excluded.items()),
                                    "note": "; ".join(c.notes)})  # fmt: skip
        for t in c.tuners:
            col = c.values[t].to_numpy()
            ranks.append(_keys(c) | {"tuner": t, "mean_rank": float(c.mean_ranks[t]),
                                     "n_first": int((c.ranks[t] == c.ranks.min(axis=1)).sum()),
                                     "median_cost": float(quantile(col, 0.5)), "n_failed": int(np.isinf(col).sum())})  # fmt: skip
        nemenyi += _pairs_long(c, c.nemenyi, "p_value")
        wilcoxon += [_keys(c) | row for row in c.wilcoxon.to_dict("records")]
        effect += [row | {"magnitude": magnitude(row["a12"])} for row in _pairs_long(c, c.a12, "a12")]
        verdicts.append(_keys(c) | {"verdict": verdict(c)})
    return {
        "friedman": pd.DataFrame(friedman),
        "mean_ranks": pd.DataFrame(ranks),
        "nemenyi": pd.DataFrame(nemenyi, columns=["objective", "scenario", "metric", "scope", "tuner_a", "tuner_b", "p_value"]),
        "wilcoxon_holm": pd.DataFrame(wilcoxon),
        "a12": pd.DataFrame(effect, columns=["objective", "scenario", "metric", "scope", "tuner_a", "tuner_b", "a12", "magnitude"]),
        "verdicts": pd.DataFrame(verdicts),
    }
