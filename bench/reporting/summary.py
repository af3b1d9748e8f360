"""Summary tables of a benchmark run: per-case statistics, fixed-budget and fixed-target views.

Conventions (they hold for every table here):

* A *study* is one (objective, scenario) pair; every table is keyed by it, then
  by plant and tuner.
* An unstable or failed controller has an infinite cost and infinite metrics.
  Under constraints, a controller that breaks one has an infinite cost (the
  study's objective metric and ``robust_cost``), as in the verdict; its other
  metrics are its own. Medians, quartiles, minimum and maximum count ``+inf``
  as such (so a median is infinite when half the runs failed); mean and
  standard deviation are taken over the finite values only, and ``n_finite``
  says how many there were.
* ``not-applicable`` cases (a rule whose premise does not hold on a plant) are
  not failures: they are counted in ``n_not_applicable`` and left out of every
  statistic and of the success rate. A plant x tuner group with only such cases
  has ``status = "not-applicable"``.
* ``success_rate`` is the share of applicable cases with ``status == "ok"`` and
  a stable loop; ``n_never_stable`` counts the ok cases whose tuner never found
  a stable controller (its best controller, the one it proposes, is unstable).
  With a robust cost, stable means stable on each of the block's K instances
  (:func:`judged_stable`).
* The gain and phase margins are statistics of the stable loops: an unstable
  loop has none, nor has a failed case, and both are left out of them (the
  success rate counts them).
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from bench.experiment.tradeoff import is_study
from bench.loop.metrics import METRICS
from bench.tuning.constraints import MARGIN_METRICS

# costs within this relative difference are ties, in the statistics and in every table that names a best
TIE_TOLERANCE = 1e-6
STUDY = ["objective", "scenario"]
GROUP = [*STUDY, "plant", "tuner"]
CASE = [*GROUP, "seed"]
# a block: every tuner of it sees the same plant instance; its reference cost is the fixed-target target
BLOCK = [*STUDY, "plant", "seed"]
# metrics a run may add; shown when present, never required
OPTIONAL_METRICS = ("gain_margin", "phase_margin_deg", "Ms", "Mt", "Mks", "cost_mean_perturbed", "cost_worst_perturbed", "robust_cost",
                    "violation")  # fmt: skip
# the columns of a multi-objective study's cost (:mod:`bench.experiment.tradeoff`): present only in a run with one
STUDY_METRICS = ("cost", "hypervolume")
STATS = ("mean", "std", "median", "q25", "q75", "min", "max")
BUDGET_FRACTIONS = (0.10, 0.25, 0.50, 1.00)
TARGET_PRECISIONS = (0.01, 0.05, 0.20)


def quantile(values, q, axis=None):
    """Linear-interpolation quantile (numpy's default) that treats ``+inf`` as a value.

    numpy evaluates ``a + (b - a) * g`` and so returns NaN whenever ``b`` is
    infinite, even for ``g = 0``; here an infinite neighbour gives ``inf`` only
    when it carries weight.

    Examples
    --------
    >>> float(quantile([1.0, 3.0, np.inf], 0.5)), float(quantile([1.0, 3.0, np.inf], 0.75))
    (3.0, inf)
    """
    a = np.sort(np.asarray(values, dtype=float), axis=axis)
    if axis is None:
        a = a.ravel()
        axis = 0
    a = np.moveaxis(a, axis, 0)
    n = a.shape[0]
    pos = np.asarray(q, dtype=float) * (n - 1)
    lo = np.floor(pos).astype(int)
    hi = np.minimum(lo + 1, n - 1)
    g = (pos - lo).reshape(pos.shape + (1,) * (a.ndim - 1))
    below, above = a[lo], a[hi]
    with np.errstate(invalid="ignore"):
        out = np.where(
            g == 0, below, np.where(np.isinf(above) | np.isinf(below), np.maximum(below, above), below + (above - below) * g)
        )
    return float(out) if out.ndim == 0 else out


def metric_columns(runs: pd.DataFrame) -> list[str]:
    """The metric columns of ``runs``: the standard ones, the optional ones present, then a study's cost and hypervolume.

    A multi-objective study's cost is there whenever the run has one, even when every case of it failed (its error
    rows have a cost, ``inf``, and no hypervolume)."""
    studies = "hypervolume" in runs or ("objective" in runs and bool(runs["objective"].map(is_study).any()))
    return (
        [m for m in METRICS if m in runs]
        + [m for m in OPTIONAL_METRICS if m in runs]
        + [m for m in STUDY_METRICS if studies and m in runs]
    )


def objective_label(objective: str) -> str:
    """How text names a study's objective: its metric (``ITSE``), or ``trade-off itse / Ms`` for a multi-objective one."""
    return f"trade-off {' / '.join(objective.split(','))}" if is_study(objective) else objective.upper()


def objective_metric(objective: str) -> str:
    """The column of a study's cost: its objective's metric (``ITSE``), or ``cost`` for a multi-objective study."""
    return "cost" if is_study(objective) else objective.upper()


def describe(values: np.ndarray) -> dict[str, float]:
    """The seven statistics of one sample (see the module docstring for infinite values)."""
    values = np.asarray(values, dtype=float)
    values = values[~np.isnan(values)]
    if len(values) == 0:
        return dict.fromkeys(STATS, np.nan) | {"n_finite": 0}
    finite = values[np.isfinite(values)]
    q25, median, q75 = quantile(values, [0.25, 0.5, 0.75])
    return {
        "mean": float(finite.mean()) if len(finite) else np.inf,
        "std": float(finite.std(ddof=1)) if len(finite) > 1 else np.nan,
        "median": float(median),
        "q25": float(q25),
        "q75": float(q75),
        "min": float(values.min()),
        "max": float(values.max()),
        "n_finite": len(finite),
    }


def summary_table(runs: pd.DataFrame) -> pd.DataFrame:
    """One row per objective x scenario x plant x tuner; columns ``METRIC.STAT`` and counts.

    Parameters
    ----------
    runs : DataFrame
        The rows of ``runs.parquet``.

    Returns
    -------
    DataFrame
        Keys, ``status`` (``ok`` or ``not-applicable``), ``n_runs``,
        ``n_not_applicable``, ``n_error``, ``n_never_stable``, ``success_rate``, ``boundary_rate``
        (share of ok runs whose gains lie on the search-box boundary, a gain at
        a lower bound of 0 aside), ``zero_term_rate`` (share of ok runs with a
        term switched off: a gain at a lower bound of 0),
        ``mean_evals``, ``mean_wall_time_s``, then ``METRIC.mean`` ...
        ``METRIC.max`` and ``METRIC.n_finite`` for every metric.
    """
    metrics = metric_columns(runs)
    robust_run = "robust_cost" in runs and bool(runs["robust_cost"].notna().any())
    rows = []
    for key, g in runs.groupby(GROUP, sort=False):
        applicable = g[g["status"] != "not-applicable"]
        ok = applicable[applicable["status"] == "ok"]
        row = dict(zip(GROUP, key))
        row.update(
            status="ok" if len(applicable) else "not-applicable",
            n_runs=len(g),
            n_not_applicable=len(g) - len(applicable),
            n_error=int((applicable["status"] == "error").sum()),
            n_never_stable=int((~judged_stable(ok)).sum()),
            success_rate=float(judged_stable(ok).sum() / len(applicable)) if len(applicable) else np.nan,
            boundary_rate=float(ok["on_boundary"].astype(bool).mean()) if len(ok) and "on_boundary" in ok else np.nan,
            zero_term_rate=float((ok["zero_terms"].fillna("") != "").mean()) if len(ok) and "zero_terms" in ok else np.nan,
            mean_evals=float(applicable["n_evals"].mean()) if len(applicable) else np.nan,
            mean_wall_time_s=float(applicable["wall_time_s"].mean()) if len(applicable) else np.nan,
        )
        if "feasible" in g:
            row["feasible_rate"] = float(feasible_mask(applicable).mean()) if len(applicable) else np.nan
        failed = (applicable["status"] == "error").to_numpy()
        infeasible = infeasible_mask(applicable).to_numpy()
        costs = (objective_metric(row["objective"]), "robust_cost")
        for m in metrics:
            values = applicable[m].to_numpy(dtype=float)
            if m != "robust_cost" or robust_run:  # a run without a robust cost has none, whatever failed
                # an error counts as inf, the worst cost; a margin (larger is better) it has not, as an unstable loop
                values = np.where(failed, np.nan if m in MARGIN_METRICS else np.inf, values)
                if m in costs:  # the cost the tuners are ranked by: an infeasible controller has not solved the problem
                    values = np.where(infeasible, np.inf, values)
            for stat, value in describe(values).items():
                row[f"{m}.{stat}"] = value
        rows.append(row)
    return pd.DataFrame(rows)


def judged_stable(runs: pd.DataFrame) -> pd.Series:
    """Runs whose controller was stable where it was judged: on the block's instance (``stable``) or, with a robust
    cost, on each of the block's K instances (a finite ``robust_cost``; the block's own instance is not one of them)."""
    stable = runs["stable"].astype(bool)
    if "robust_cost" not in runs:
        return stable
    robust = pd.to_numeric(runs["robust_cost"], errors="coerce")
    return stable.where(robust.isna(), np.isfinite(robust))


def feasible_mask(runs: pd.DataFrame) -> pd.Series:
    """Runs that ended ``ok`` with a feasible controller (stable, every constraint holding)."""
    return (runs["status"] == "ok") & runs["feasible"].fillna(False).astype(bool)


def infeasible_mask(runs: pd.DataFrame) -> pd.Series:
    """Runs that ended ``ok`` with a controller that is not feasible: ranked as cost ``inf`` (Deb's rule), as an
    unstable one; all False for a table without ``feasible`` (an unstable loop's cost is ``inf`` already)."""
    if "feasible" not in runs:
        return pd.Series(False, index=runs.index)
    return (runs["status"] == "ok") & ~runs["feasible"].fillna(False).astype(bool)


def feasible_runs(runs: pd.DataFrame, objective: str, scenario: str, plant: str | None, tuners) -> dict[str, dict]:
    """Per tuner, how its applicable runs of one study (on ``plant``, or every plant) ended: ``n_runs``,
    ``n_feasible`` and ``n_infeasible`` (a stable controller that breaks a constraint; the rest failed or were
    unstable). Empty for a study without constraints."""
    sub = runs[(runs["objective"] == objective) & (runs["scenario"] == scenario) & (runs["status"] != "not-applicable")]
    if plant is not None:
        sub = sub[sub["plant"] == plant]
    if not is_constrained(sub):
        return {}
    broken = infeasible_mask(sub) & judged_stable(sub)
    ended = pd.DataFrame({"n_runs": 1, "n_feasible": feasible_mask(sub), "n_infeasible": broken})
    counts = ended.astype(int).groupby(sub["tuner"]).sum()
    return {t: {k: int(v) for k, v in counts.loc[t].items()} if t in counts.index else dict.fromkeys(counts.columns, 0)
            for t in tuners}  # fmt: skip


def ranked_cost(runs: pd.DataFrame, column: str = "cost") -> pd.Series:
    """The value each case is ranked by: ``inf`` for an unstable loop and a failed case, NaN for a case that is not
    applicable.

    For the ``cost``, a loop is unstable where it was judged (:func:`judged_stable`: on a robust run's K
    instances), and under constraints a controller that breaks one counts as ``inf`` too (:func:`infeasible_mask`);
    another metric of the same controller is judged on the block's own instance.
    """
    if column == "cost":
        value = runs["cost"].astype(float).where(judged_stable(runs), np.inf).where(~infeasible_mask(runs), np.inf)
    else:
        value = runs[column].astype(float).where(runs["stable"].astype(bool), np.inf)
    return value.where(runs["status"] != "error", np.inf).where(runs["status"] != "not-applicable", np.nan)


def within_tie(values: np.ndarray, best: np.ndarray) -> np.ndarray:
    """Finite ``values`` tied with ``best`` (within :data:`TIE_TOLERANCE` relative, as the statistics merge ties)."""
    with np.errstate(invalid="ignore"):
        return np.isfinite(values) & (values - best <= TIE_TOLERANCE * np.maximum(np.abs(values), np.abs(best)))


def is_constrained(runs: pd.DataFrame) -> bool:
    """True when some run of the table was subject to constraints."""
    return "constraints" in runs and bool((runs["constraints"].fillna("") != "").any())


def feasibility_table(runs: pd.DataFrame) -> pd.DataFrame:
    """Per objective x scenario x plant x tuner of a constrained run: its constraints and how the solutions meet them.

    Columns: the keys, ``constraints``, ``n_runs`` (applicable runs),
    ``feasible_rate`` (ok and feasible), ``active`` (each constraint's share of
    the feasible solutions at which it is active: within
    :data:`bench.tuning.constraints.ACTIVE_TOLERANCE` of its bound) and
    ``boundary_rate`` (share of feasible solutions on the search-box boundary).
    Empty for a run without constraints.
    """
    columns = [*GROUP, "constraints", "n_runs", "feasible_rate", "active", "boundary_rate"]
    if not is_constrained(runs):
        return pd.DataFrame(columns=columns)
    rows = []
    for key, g in runs.groupby(GROUP, sort=False):
        applicable = g[g["status"] != "not-applicable"]
        given = [c for c in applicable["constraints"].fillna("") if c]
        if not given:
            continue
        feasible = applicable[feasible_mask(applicable)]
        counts: dict[str, int] = {}
        for text in feasible["active_constraints"].fillna(""):
            for metric in filter(None, text.split(",")):
                counts[metric] = counts.get(metric, 0) + 1
        active = "; ".join(f"{m} {n / len(feasible):.0%}" for m, n in counts.items()) if counts else "none"
        rows.append(dict(zip(GROUP, key)) | {"constraints": given[0], "n_runs": len(applicable),
                                              "feasible_rate": len(feasible) / len(applicable), "active": active,
                                              "boundary_rate": float(feasible["on_boundary"].astype(bool).mean()) if len(feasible) else np.nan})  # fmt: skip
    return pd.DataFrame(rows, columns=columns)


def latex_table(summary: pd.DataFrame, constrained=()) -> str:
    """A compact LaTeX table (booktabs) of a summary: cost median [IQR], step metrics, success, and for the studies
    ``(objective, scenario)`` in ``constrained`` the share of feasible runs (a median of inf from broken constraints
    does not read as a failure).

    One ``tabular`` per study; the cost column is the study's own objective
    metric (with a robust cost, its robust aggregate), and the best (lowest)
    median cost of each plant is bold, with the medians tied with it. Every cell
    goes through pandas' LaTeX escaping, so plant specs, tuner names and
    parameters may hold any of ``& % $ # _ { } ~ ^ \\``.
    """
    blocks = []
    for (objective, scenario), g in summary.groupby(STUDY, sort=False):
        label = m = objective_metric(objective)
        if "robust_cost.median" in g and g["robust_cost.median"].notna().any():  # the cost the tuners were ranked by
            label, m = f"robust {m}", "robust_cost"
        columns = ["plant", "tuner", f"{label} median", f"{label} IQR", "overshoot %", "rise time s", "e_ss", "success"]
        held = (objective, scenario) in constrained
        columns += ["feasible"] if held else []
        cells, best = [], []
        for _, r in g.iterrows():
            row = [r["plant"], r["tuner"]]
            if r["status"] == "not-applicable":
                row += ["not applicable"] + [""] * (len(columns) - 3)
            else:
                row += [fmt(r[f"{m}.median"]), f"[{fmt(r[f'{m}.q25'])}, {fmt(r[f'{m}.q75'])}]",
                        fmt(r["overshoot_pct.median"]), fmt(r["rise_time.median"]),
                        fmt(r["steady_state_error.median"]), f"{100 * r['success_rate']:.0f}%"]  # fmt: skip
                row += [f"{100 * r['feasible_rate']:.0f}%"] if held else []
            cells.append(row)
            best.append(r[f"{m}.median"] if r["status"] != "not-applicable" else np.inf)
        table = pd.DataFrame(cells, columns=columns)
        best = pd.Series(best, dtype=float)
        is_best = within_tie(best.to_numpy(), best.groupby(table["plant"]).transform("min").to_numpy())
        styler = table.style.hide(axis="index").format(escape="latex").format_index(escape="latex", axis=1)
        styler = styler.apply(lambda col, is_best=is_best: np.where(is_best, "textbf:--rwrap;", ""), subset=[f"{label} median"])
        blocks.append(
            f"% objective {objective}, scenario {scenario}\n"
            + styler.to_latex(column_format="ll" + "r" * (len(columns) - 2), hrules=True)
        )
    return "\n".join(blocks)


def fmt(value: float) -> str:
    """Four significant digits; ``inf`` and ``--`` for infinite and missing values."""
    if value is None or (isinstance(value, float) and np.isnan(value)):
        return "--"
    if np.isinf(value):
        return "inf"
    return f"{value:.4g}"


# --------------------------------------------------------------------------- anytime views


def best_so_far(history: pd.DataFrame, runs: pd.DataFrame) -> tuple[pd.DataFrame, np.ndarray]:
    """The best-so-far curve of every case as one matrix, padded to the largest budget.

    A case that stopped early keeps its last best value; a case with no recorded
    evaluation (a rule that needs none) has its final cost from the first
    evaluation on (the cost it is ranked by, :func:`ranked_cost`: ``inf`` for an
    infeasible controller); a case that ended in an error, or whose controller is ranked ``inf`` (unstable, or
    breaking a constraint), solved nothing and stays at ``inf``.

    Returns
    -------
    cases : DataFrame
        The case keys (``CASE``) of the rows of ``curves``, with ``budget``, ``status``, ``cost``.
    curves : ndarray, shape (n_cases, max_budget)
        ``curves[i, e - 1]`` is case i's best cost after e evaluations.
    """
    cases = runs[[*CASE, "budget", "status", "cost"]].reset_index(drop=True)
    width = int(max(cases["budget"].max(), history["eval"].max() if len(history) else 1))
    curves = np.full((len(cases), width), np.inf)
    index = pd.MultiIndex.from_frame(cases[CASE])
    h = history[history["eval"] <= width]
    rows = index.get_indexer(pd.MultiIndex.from_frame(h[CASE]))
    keep = rows >= 0
    curves[rows[keep], h["eval"].to_numpy()[keep] - 1] = h["best"].to_numpy(dtype=float)[keep]
    curves = np.minimum.accumulate(curves, axis=1)
    recorded = np.zeros(len(cases), bool)
    recorded[rows[keep]] = True
    ranked = ranked_cost(runs).to_numpy(dtype=float)
    no_history = ~recorded & (cases["status"] == "ok").to_numpy()
    curves[no_history] = ranked[no_history, None]
    # a case ranked inf (it failed, or its controller breaks a constraint: a multi-objective case's history is then
    # an empty front's 1) solved nothing at any budget
    curves[(cases["status"] != "ok").to_numpy() | (ranked == np.inf)] = np.inf
    return cases, curves


def fixed_budget_table(
    cases: pd.DataFrame, curves: np.ndarray, fractions=BUDGET_FRACTIONS, by=GROUP, references=None
) -> pd.DataFrame:
    """Median best cost at each fraction of the budget, per study x plant x tuner (or ``by``).

    ``median@F`` is the median best-so-far cost after ``ceil(F * budget)``
    evaluations; ``rel@F`` the median of ``best / reference - 1``, the excess
    over the block's reference cost (see :func:`block_reference`) -- comparable
    across plants, so it is the one to read when ``by`` pools plants. Cases whose
    block has no finite reference are left out of ``rel@F``, as are
    not-applicable cases from both.
    """
    reference = block_reference(cases, curves, references)
    usable = np.isfinite(reference) & (reference > 0)
    applicable = (cases["status"] != "not-applicable").to_numpy()
    rows = []
    for key, idx in cases[applicable].groupby(list(by), sort=False).groups.items():
        idx = np.asarray(idx)
        row = dict(zip(by, key)) | {"n_runs": len(idx)}
        budget = int(cases.loc[idx, "budget"].max())
        for f in fractions:
            e = max(1, int(np.ceil(f * budget)))
            best = curves[idx, e - 1]
            row[f"median@{f:.0%}"] = float(quantile(best, 0.5))
            ref_idx = idx[usable[idx]]
            excess = curves[ref_idx, e - 1] / reference[ref_idx] - 1.0
            row[f"rel@{f:.0%}"] = float(quantile(excess, 0.5)) if len(ref_idx) else np.nan
        rows.append(row)
    columns = [*by, "n_runs", *(f"{kind}@{f:.0%}" for f in fractions for kind in ("median", "rel"))]
    return pd.DataFrame(rows, columns=columns)


def block_reference(cases: pd.DataFrame, curves: np.ndarray, references: pd.DataFrame | None = None) -> np.ndarray:
    """Per case, the reference cost of its (study, plant, seed) block.

    With ``references`` (the rows of ``references.parquet``, see
    :mod:`bench.experiment.reference`) it is the block's fixed reference, which no tuner
    of the run influences; a block missing there gets NaN (no target). Without
    it -- a run folder from before references existed -- it falls back to the
    best cost any tuner of the run found on the block, a target that moves when
    tuners are added or removed.
    """
    if references is not None:
        return lookup_reference(cases, references)
    final = pd.Series(np.min(curves, axis=1), index=cases.index)
    return final.groupby([cases[c] for c in BLOCK]).transform("min").to_numpy()


def lookup_reference(frame: pd.DataFrame, references: pd.DataFrame) -> np.ndarray:
    """The reference cost of each row's block (``BLOCK`` columns) in ``references``; NaN where it has none."""
    table = references.drop_duplicates(BLOCK).set_index(BLOCK)["cost"].astype(float)
    rows = table.index.get_indexer(pd.MultiIndex.from_frame(frame[BLOCK]))
    return np.where(rows >= 0, table.to_numpy()[np.maximum(rows, 0)] if len(table) else np.nan, np.nan)


def has_target(reference, study, precision: float) -> np.ndarray:
    """Whether each block of ``reference`` (a study's where ``study``) has a fixed target at ``precision``.

    A finite reference above 0 (0 makes every target 0), and for a study a
    target ``reference * (1 + precision)`` below 1: a study's cost is at most
    1, what an empty front has, so every case would meet such a target at its
    first evaluation.
    """
    reference = np.asarray(reference, dtype=float)
    with np.errstate(invalid="ignore"):
        return np.isfinite(reference) & (reference > 0) & ~(np.asarray(study, dtype=bool) & (reference * (1 + precision) >= 1))


def first_hits(cases: pd.DataFrame, curves: np.ndarray, precisions=TARGET_PRECISIONS, references=None) -> pd.DataFrame:
    """Evaluations each case needed to come within each precision of its block's reference cost.

    The target for precision p is ``reference * (1 + p)`` (see
    :func:`block_reference`); a block without one (:func:`has_target`) is
    left out at that precision, as are not-applicable cases.

    Returns
    -------
    DataFrame
        ``CASE`` keys, ``precision``, ``target`` and ``hit_eval`` (1-based; ``inf``: never).
    """
    reference = block_reference(cases, curves, references)
    study = cases["objective"].map(is_study).to_numpy(dtype=bool)
    applicable = (cases["status"] != "not-applicable").to_numpy()
    frames = []
    for p in precisions:
        target = reference * (1.0 + p)
        keep = has_target(reference, study, p) & applicable
        reached = curves <= target[:, None]
        hit = np.where(reached.any(axis=1), reached.argmax(axis=1) + 1.0, np.inf)
        frame = cases.loc[keep, CASE].copy()
        frame["precision"] = p
        frame["target"] = target[keep]
        frame["hit_eval"] = hit[keep]
        frames.append(frame)
    return pd.concat(frames, ignore_index=True)


def reference_gaps(runs: pd.DataFrame, references: pd.DataFrame, tolerance: float) -> pd.DataFrame:
    """Gap of every case's final cost to its block's reference, per study x plant x tuner.

    ``gap_pct`` (per case) is ``100 * (cost / reference - 1)``: ``inf`` for a
    failed, unstable or infeasible case (the reference is the best feasible
    fixed PI), NaN where the block has no finite reference. A case
    *beats the reference* when ``cost < reference * (1 - tolerance)``.

    Returns
    -------
    DataFrame
        ``GROUP`` keys, ``reference.median`` (the median reference over the
        group's blocks), ``gap_pct.median``, ``gap_pct.min``, ``n_beat_reference``
        and ``best_gap_pct`` (the most negative gap of a beating case, else NaN).
        Not-applicable cases are left out.
    """
    runs = runs[runs["status"] != "not-applicable"].reset_index(drop=True)
    reference = lookup_reference(runs, references)
    solved = feasible_mask(runs) if "feasible" in runs else runs["status"] == "ok"  # Deb: an infeasible one has not solved it
    cost = np.where(solved, runs["cost"].to_numpy(dtype=float), np.inf)
    usable = np.isfinite(reference) & (reference > 0)
    with np.errstate(invalid="ignore", divide="ignore"):
        gap = np.where(usable, 100.0 * (cost / np.where(usable, reference, 1.0) - 1.0), np.nan)
    beats = usable & (cost < reference * (1.0 - tolerance))
    frame = runs[[*BLOCK, "tuner"]].assign(reference=reference, gap_pct=gap, beats=beats)
    rows = []
    for key, g in frame.groupby(GROUP, sort=False):
        gaps = g["gap_pct"].to_numpy()
        gaps = gaps[~np.isnan(gaps)]
        refs = g["reference"].to_numpy()
        refs = refs[~np.isnan(refs)]
        rows.append(dict(zip(GROUP, key)) | {
            "reference.median": float(quantile(refs, 0.5)) if len(refs) else np.nan,
            "gap_pct.median": float(quantile(gaps, 0.5)) if len(gaps) else np.nan,
            "gap_pct.min": float(gaps.min()) if len(gaps) else np.nan,
            "n_beat_reference": int(g["beats"].sum()),
            "best_gap_pct": float(g.loc[g["beats"], "gap_pct"].min()) if g["beats"].any() else np.nan,
        })  # fmt: skip
    return pd.DataFrame(
        rows, columns=[*GROUP, "reference.median", "gap_pct.median", "gap_pct.min", "n_beat_reference", "best_gap_pct"]
    )


def ecdf_curves(hits: pd.DataFrame, width: int, n_points: int = 60) -> pd.DataFrame:
    """Fraction of (case, target) pairs reached by each number of evaluations, per study x tuner.

    ``precision`` is the target precision or ``"all"`` (the COCO-style pool of all
    targets). Evaluations on a log grid from 1 to ``width``.
    """
    grid = np.unique(np.round(np.geomspace(1, max(width, 1), n_points)).astype(int))
    rows = []
    pools = [(p, hits[hits["precision"] == p]) for p in sorted(hits["precision"].unique())] + [("all", hits)]
    for precision, pool in pools:
        for (objective, scenario, tuner), g in pool.groupby([*STUDY, "tuner"], sort=False):
            h = np.sort(g["hit_eval"].to_numpy())
            fraction = np.searchsorted(h, grid, side="right") / len(h)
            rows += [
                {"objective": objective, "scenario": scenario, "tuner": tuner,
                 "precision": str(precision), "evals": int(e), "fraction": float(f)}
                for e, f in zip(grid, fraction)
            ]  # fmt: skip
    return pd.DataFrame(rows, columns=["objective", "scenario", "tuner", "precision", "evals", "fraction"])


def ecdf_auc(hits: pd.DataFrame, width: int) -> pd.DataFrame:
    """Area under each fixed-target ECDF (IOHanalyzer's AUC), per study x tuner x plant x precision.

    The ECDF ``F(e)`` is the share of (case, target) pairs reached within ``e``
    evaluations; its AUC is its mean over ``e = 1 .. width`` on a linear budget
    axis, in [0, 1]: 1 when every target is reached at the first evaluation, 0
    when none is reached within ``width``. A pair first reached at evaluation
    ``h`` contributes ``(width + 1 - h) / width``. ``plant`` and ``precision``
    are also ``"all"``: the pools of every plant and every target.

    Returns
    -------
    DataFrame
        ``objective, scenario, tuner, plant, precision, n_pairs, auc``.
    """
    share = np.clip((width + 1.0 - hits["hit_eval"].to_numpy(dtype=float)) / width, 0.0, 1.0)
    frame = hits.assign(share=share, precision=hits["precision"].astype(str))
    parts = [frame, frame.assign(plant="all"), frame.assign(precision="all"), frame.assign(plant="all", precision="all")]
    keys = [*STUDY, "tuner", "plant", "precision"]
    table = pd.concat(parts, ignore_index=True).groupby(keys, sort=False)["share"].agg(n_pairs="size", auc="mean")
    return table.reset_index()


def performance_profile(runs: pd.DataFrame) -> tuple[pd.DataFrame, pd.DataFrame]:
    """Dolan-Moré performance profile of the tuners over the plants, per study.

    On each plant a tuner's performance is its median cost over seeds (the
    cost it is ranked by, :func:`ranked_cost`: an error, an unstable loop and a
    controller that breaks a constraint count as ``inf``; not-applicable cases
    are left out); its *ratio* is that median over the best tuner's median on
    the plant, 1 for a median tied with the best (as the statistics tie). A tuner that is not
    applicable to a plant, or whose median is infinite, has an infinite ratio
    there, as every tuner has on a plant where all fail. ``rho(tau)`` is the
    share of the study's plants on which the tuner's ratio is at most ``tau``:
    a right-continuous step function of ``tau >= 1``, whose ``rho(1)`` is the
    share of plants where the tuner is (jointly) the best.

    Returns
    -------
    ratios : DataFrame
        ``objective, scenario, plant, tuner, median, ratio``.
    profile : DataFrame
        ``objective, scenario, tuner, tau, rho``: ``rho`` at ``tau = 1`` and at
        every finite ratio of the study (its steps), in increasing ``tau``.
    """
    applicable = runs[runs["status"] != "not-applicable"]
    medians = applicable.assign(cost=ranked_cost(applicable)).groupby(GROUP, sort=False)["cost"].agg(lambda v: quantile(v, 0.5))
    ratio_rows, profile_rows = [], []
    for (objective, scenario), study in runs.groupby(STUDY, sort=False):
        plants, tuners = list(dict.fromkeys(study["plant"])), list(dict.fromkeys(study["tuner"]))
        table = np.array([[medians.get((objective, scenario, p, t), np.inf) for t in tuners] for p in plants], dtype=float)
        best = table.min(axis=1, keepdims=True)
        with np.errstate(invalid="ignore", divide="ignore"):
            ratio = np.where(np.isfinite(table), table / best, np.inf)
        ratio[within_tie(table, best)] = 1.0  # a tie with the best (also when the best median is 0)
        for i, p in enumerate(plants):
            ratio_rows += [{"objective": objective, "scenario": scenario, "plant": p, "tuner": t,
                            "median": table[i, j], "ratio": ratio[i, j]} for j, t in enumerate(tuners)]  # fmt: skip
        taus = np.unique(np.concatenate([[1.0], ratio[np.isfinite(ratio)]]))
        for j, t in enumerate(tuners):
            rho = (ratio[:, j][None, :] <= taus[:, None]).mean(axis=1)
            profile_rows += [{"objective": objective, "scenario": scenario, "tuner": t, "tau": float(tau), "rho": float(r)}
                             for tau, r in zip(taus, rho)]  # fmt: skip
    return (pd.DataFrame(ratio_rows, columns=["objective", "scenario", "plant", "tuner", "median", "ratio"]),
            pd.DataFrame(profile_rows, columns=["objective", "scenario", "tuner", "tau", "rho"]))  # fmt: skip
