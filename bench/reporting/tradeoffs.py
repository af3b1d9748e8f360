"""The tables of a multi-objective study: attainment surfaces, the EAF difference of the two best tuners, the knees.

Each reads ``front.parquet`` (one row per case and point of its front,
:mod:`bench.experiment.tradeoff`) beside ``runs.parquet``. The seeds of a plant
are its perturbed instances; their fronts are compared in the criteria's own
units, as attainment surfaces over seeds (:func:`~bench.experiment.pareto.attainment_surface`).
"""

from __future__ import annotations

from itertools import combinations

import numpy as np
import pandas as pd

from bench.experiment.pareto import attainment_surface, eaf_difference
from bench.model.controllers import CONTROLLER_PARAMS
from bench.reporting.summary import ranked_cost

# the attainment level of the surfaces drawn per tuner: the median front over seeds
MEDIAN_LEVEL = 50.0
# columns of the tables, before the criteria's
SURFACE_KEY = ["objective", "plant", "tuner", "x", "y"]


def criteria(objective: str) -> list[str]:
    """The criteria of a study, as ``front.parquet`` names its columns."""
    return objective.split(",")


def pairs(objective: str) -> list[tuple[str, str]]:
    """The 2-D projections a study's fronts are drawn in: every pair of its criteria."""
    return list(combinations(criteria(objective), 2))


def seed_fronts(runs: pd.DataFrame, by_case: dict, objective: str, plant: str, tuner: str, columns) -> list[np.ndarray]:
    """The front of each ok case of ``tuner`` on ``plant`` (one per seed; an empty array for an empty front).

    ``by_case``: the study's points grouped by case (:func:`points_by_case`).
    """
    seeds = runs.loc[(runs["objective"] == objective) & (runs["plant"] == plant) & (runs["tuner"] == tuner)
                     & (runs["status"] == "ok"), "seed"]  # fmt: skip
    empty = np.empty((0, len(columns)))
    return [by_case[(plant, tuner, s)][list(columns)].to_numpy(dtype=float) if (plant, tuner, s) in by_case else empty
            for s in seeds]  # fmt: skip


def points_by_case(fronts: pd.DataFrame, objective: str) -> dict[tuple, pd.DataFrame]:
    """The points of ``objective``'s fronts per case, keyed ``(plant, tuner, seed)``."""
    study = fronts[fronts["objective"] == objective]
    return dict(iter(study.groupby(["plant", "tuner", "seed"], sort=False)))


def attainment_table(runs: pd.DataFrame, fronts: pd.DataFrame, objective: str, level: float = MEDIAN_LEVEL) -> pd.DataFrame:
    """Each tuner's ``level`` % attainment surface over seeds, per plant and pair of criteria: one row per point."""
    rows = []
    study = runs[runs["objective"] == objective]
    by_case = points_by_case(fronts, objective)
    for plant in dict.fromkeys(study["plant"]):
        for tuner in dict.fromkeys(study.loc[study["plant"] == plant, "tuner"]):
            for x, y in pairs(objective):
                found = seed_fronts(study, by_case, objective, plant, tuner, (x, y))
                if not found or not any(len(f) for f in found):
                    continue
                for point in attainment_surface(found, level):
                    rows.append({"objective": objective, "plant": plant, "tuner": tuner, "x": x, "y": y,
                                 "x_value": float(point[0]), "y_value": float(point[1])})  # fmt: skip
    return pd.DataFrame(rows, columns=[*SURFACE_KEY, "x_value", "y_value"])


def best_tuners(runs: pd.DataFrame, objective: str, n: int = 2) -> list[str]:
    """The ``n`` tuners of the lowest median cost over every case of the study, each case's cost as the statistics
    rank it (:func:`~bench.reporting.summary.ranked_cost`: a failure, or a front that breaks a constraint, costs inf)."""
    study = runs[(runs["objective"] == objective) & (runs["status"] != "not-applicable")]
    medians = ranked_cost(study).groupby(study["tuner"], sort=False).median().sort_values(kind="stable")
    return list(medians.index[:n])


def eaf_difference_table(runs: pd.DataFrame, fronts: pd.DataFrame, objective: str, a: str, b: str) -> pd.DataFrame:
    """Per plant, the rectangles where the attainment of ``a``'s fronts and ``b``'s differ (2 criteria; as many seeds each).

    ``difference`` > 0: more of ``a``'s runs attain the rectangle than ``b``'s.
    """
    x, y = criteria(objective)
    rows = []
    by_case = points_by_case(fronts, objective)
    for plant in dict.fromkeys(runs.loc[runs["objective"] == objective, "plant"]):
        fa, fb = (seed_fronts(runs, by_case, objective, plant, t, (x, y)) for t in (a, b))
        if not fa or len(fa) != len(fb):
            continue
        diff = eaf_difference(fa, fb)
        rows += [{"objective": objective, "plant": plant, "a": a, "b": b, "x": x, "y": y, "x_lower": lo[0], "y_lower": lo[1],
                  "x_upper": hi[0], "y_upper": hi[1], "difference": d}
                 for lo, hi, d in zip(diff.lower.tolist(), diff.upper.tolist(), diff.difference.tolist())]  # fmt: skip
    columns = ["objective", "plant", "a", "b", "x", "y", "x_lower", "y_lower", "x_upper", "y_upper", "difference"]
    return pd.DataFrame(rows, columns=columns)


def knee_table(runs: pd.DataFrame, fronts: pd.DataFrame, objective: str) -> pd.DataFrame:
    """Per plant, the knee point of the best front (the case of the lowest finite cost as the statistics rank it, so
    never an infeasible one): its case, gains and criteria."""
    rows = []
    study = runs[(runs["objective"] == objective) & (runs["status"] == "ok")]
    study = study[np.isfinite(ranked_cost(study))]
    for plant, g in study.groupby("plant", sort=False):
        best = g.loc[g["cost"].astype(float).idxmin()]
        knee = fronts[(fronts["objective"] == objective) & (fronts["plant"] == plant) & (fronts["tuner"] == best["tuner"])
                      & (fronts["seed"] == best["seed"]) & fronts["knee"]]  # fmt: skip
        if knee.empty:
            continue
        point = knee.iloc[0]
        gains = {p: float(point[p]) for p in CONTROLLER_PARAMS[point["controller"]]}
        rows.append({"objective": objective, "plant": plant, "tuner": best["tuner"], "seed": int(best["seed"]),
                     "cost": float(best["cost"]), "hypervolume": float(best["hypervolume"]), "controller": point["controller"],
                     **gains, **{c: float(point[c]) for c in criteria(objective)}})  # fmt: skip
    return pd.DataFrame(rows)
