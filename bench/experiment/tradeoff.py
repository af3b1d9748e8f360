"""Multi-objective studies: a case that trades criteria off, scored by the hypervolume of its front.

An entry of an experiment's ``objectives`` that is a list of criteria
(``["itse", "iae@load", "Ms"]``, :mod:`bench.tuning.criteria`) is one study. Its
cases' ``objective`` is the canonical text of the criteria (:func:`study_name`:
``"itse,iae@load,Ms"``, the default scenario left out). A tuner that declares
``multiobjective = True`` searches the problem itself, any other one through the
scalarised runs of :func:`~bench.tuning.front.tune_front`; either way the case's
front is the non-dominated feasible part of everything it evaluated.

The cost of such a case, so that every statistic of a scalar study applies
unchanged (0 best, lower better, non-increasing over a run), is

    ``cost = 1 - HV / prod(r)``

with ``HV`` the hypervolume of the front in a normalised space and ``r`` the
reference point :func:`~bench.experiment.pareto.reference_point` (1.1 in each
criterion). The normalisation is fixed per (plant instance, criteria,
controller family, constraints): the ideal and nadir points of the fixed
deterministic design of the family's box on the instance, bounding its
stable front and, under constraints, its feasible front too
(:func:`~bench.tuning.criteria.design`,
:attr:`~bench.tuning.problem.Problem.normalisation`), never taken from the run,
so it is the same for every tuner and adding a tuner moves no other tuner's
cost. A criterion below the design's ideal counts as the ideal (the normalised
values are clipped at 0), so ``HV <= prod(r)`` and the cost lies in [0, 1]; a
front that dominates no point below ``r`` has cost 1. The history of a case is
the same cost of the front of its first ``k`` evaluations, for every ``k``
(:func:`~bench.experiment.pareto.anytime_hypervolume`), and the controller its row
reports is the front's knee point (:func:`~bench.experiment.pareto.knee_point`).
The reference of a study's block is the same cost of the front of a dense grid
(:func:`bench.experiment.reference.compute_front`; with a robust cost, of the
criteria aggregated over the block's K instances). ``robustness_samples``
re-evaluate a scalar objective; a study's rows leave those columns out.
"""

from __future__ import annotations

import json
from collections.abc import Iterable, Sequence

import numpy as np

from bench.experiment.pareto import anytime_hypervolume, hypervolume, knee_point, reference_point
from bench.model.contracts import PlantInstance
from bench.model.controllers import CONTROLLER_PARAMS
from bench.tuning.criteria import DEFAULT_SCENARIO, Criterion, parse_criteria
from bench.tuning.dominance import Normalisation
from bench.tuning.problem import Archive, Problem
from bench.tuning.robust import Robust


def criterion_label(criterion: Criterion) -> str:
    """The criterion as a study names it: ``"itse"`` for ``itse@servo``, else ``"iae@load"``, ``"Ms"``."""
    return criterion.metric if criterion.scenario == DEFAULT_SCENARIO else str(criterion)


def canonical_criteria(spec: str | Iterable[str | Criterion]) -> list[str]:
    """The labels of the criteria of ``spec`` (a one-line UsageError for a bad one, from :func:`parse_criteria`).

    Examples
    --------
    >>> canonical_criteria(["ITSE", "iae@load", "ms"])
    ['itse', 'iae@load', 'Ms']
    """
    return [criterion_label(c) for c in parse_criteria(spec)]


def study_name(spec: str | Iterable[str]) -> str:
    """The ``objective`` of a study's cases: its criteria's labels joined by commas.

    Examples
    --------
    >>> study_name(["itse", "iae@load", "Ms"]), study_name("itse@servo,Ms")
    ('itse,iae@load,Ms', 'itse,Ms')
    """
    return ",".join(canonical_criteria(spec))


def is_study(objective: str) -> bool:
    """Whether a case's ``objective`` names a multi-objective study (a scalar objective is one name)."""
    return "," in objective


def objective_names(objectives: Sequence[str | Sequence[str]]) -> list[str]:
    """The ``objective`` of each entry of an experiment's ``objectives``: a name, or a study's :func:`study_name`."""
    return [entry if isinstance(entry, str) else study_name(entry) for entry in objectives]


def study_problem(tuner, instance: PlantInstance, criteria: str, *, budget: int, scenario: str, constraints=(),
                  robust: Robust | None = None, instances=None, controller: str | None = None) -> Problem:  # fmt: skip
    """The multi-objective problem a run hands ``tuner``: the box and family rules of :func:`~bench.tuning.problem.problem_for`."""
    own = controller is None or controller == tuner.controller
    return Problem(instance, criteria=criteria, budget=budget, bounds=tuner.search_box(instance) if own else None,
                   controller=tuner.controller if controller is None else controller, scenario=scenario,
                   constraints=constraints, robust=robust, instances=instances)  # fmt: skip


def fixed_normalisation(instance: PlantInstance, criteria: str, controller: str, *, scenario: str = "servo",
                        robust: Robust | None = None, instances=None, constraints=()) -> Normalisation:  # fmt: skip
    """The ideal and nadir points of (instance, criteria, family, constraints): bounding the fronts of the stable and,
    under constraints, the feasible points of the design of the family's box on the instance
    (:attr:`~bench.tuning.problem.Problem.normalisation`)."""
    problem = Problem(instance, criteria=criteria, budget=1, controller=controller, scenario=scenario, robust=robust,
                      instances=instances, constraints=constraints)  # fmt: skip
    return problem.normalisation


def reference_volume(k: int) -> float:
    """The volume ``prod(r)`` the reference point of ``k`` criteria bounds in the normalised space."""
    return float(np.prod(reference_point(k)))


def normalised(F, normalisation: Normalisation) -> np.ndarray:
    """``F`` in the normalised space of the cost: ideal 0, nadir 1, clipped at 0 (non-finite rows stay so)."""
    with np.errstate(invalid="ignore"):
        return np.maximum(normalisation(F), 0.0)


def front_cost(F, normalisation: Normalisation) -> tuple[float, float]:
    """``(HV, 1 - HV / prod(r))`` of the points ``F`` (a front, or any points: dominated ones add nothing)."""
    F = np.asarray(F, dtype=float).reshape(-1, len(normalisation.ideal))
    k = F.shape[1]
    volume = hypervolume(normalised(F, normalisation), reference_point(k)) if len(F) else 0.0
    return volume, 1.0 - volume / reference_volume(k)


def anytime_cost(archive: Archive, normalisation: Normalisation) -> np.ndarray:
    """The cost of the front of the first ``k`` evaluations of ``archive`` (in evaluation order), for every ``k``."""
    k = archive.F.shape[1]
    if not len(archive):
        return np.empty(0)
    F = np.where(archive.feasible[:, None], normalised(archive.F, normalisation), np.inf)  # an infeasible point adds nothing
    return 1.0 - anytime_hypervolume(F, reference_point(k)) / reference_volume(k)


def knee(front: Archive, normalisation: Normalisation) -> int | None:
    """The index of the front's knee point in the fixed normalisation, None for an empty front."""
    if not len(front):
        return None
    return knee_point(front.F, normalisation.ideal, normalisation.nadir)


def front_text(front: Archive, controller: str, criteria: Iterable[str | Criterion], knee_index: int | None) -> str:
    """The front as the JSON text a case's row stores (``front``): gains, criteria and which point is the knee."""
    return json.dumps({"controller": controller, "params": list(CONTROLLER_PARAMS[controller]),
                       "criteria": canonical_criteria(criteria), "X": front.X.tolist(), "F": front.F.tolist(),
                       "knee": knee_index})  # fmt: skip


def front_rows(key: dict, text: str) -> list[dict]:
    """The rows of ``front.parquet`` of one case: its ``key``, then per point its number, gains, criteria and knee flag."""
    stored = json.loads(text)
    return [{**key, "controller": stored["controller"], "point": i, "knee": i == stored["knee"],
             **dict(zip(stored["params"], x)), **dict(zip(stored["criteria"], f))}
            for i, (x, f) in enumerate(zip(stored["X"], stored["F"]))]  # fmt: skip
