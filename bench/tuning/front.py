"""A trade-off front from any tuner: natively, or through scalarised runs over a fixed design of weights.

A tuner that declares ``multiobjective = True`` searches the multi-objective
problem itself. Any other tuner runs once per weight vector of
:func:`~bench.tuning.criteria.weight_design` (5 for 2 criteria, 6 for 3), each run
on the problem's :meth:`~bench.tuning.problem.Problem.scalarised` view with an
equal share of the budget (the remainder going to the first runs) and its own
generator spawned from the case's. Every evaluation of every run goes into the
problem's one archive, whose non-dominated feasible part is the front.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from bench.model.contracts import Tuner, TuneResult
from bench.tuning.criteria import weight_design
from bench.tuning.problem import Archive, Problem
from bench.tuning.run_tuner import run_tuner


@dataclass
class FrontResult:
    """What :func:`tune_front` hands back.

    Attributes
    ----------
    result : TuneResult
        The problem's own result (its best candidate at its weights), with the
        status of the runs: ``ok`` if any run was, else the first failed run's
        (with its message and traceback); when some runs failed and others did
        not, the message counts them and quotes the first.
    front : Archive
        The non-dominated feasible candidates evaluated.
    archive : Archive
        Every candidate evaluated, in order.
    weights : ndarray, shape (W, k)
        The weight vectors of the scalarised runs (none for a native tuner).
    runs : list of TuneResult
        One per weight vector (the native tuner's single run otherwise).
    """

    result: TuneResult
    front: Archive
    archive: Archive
    weights: np.ndarray
    runs: list[TuneResult] = field(default_factory=list)


def tune_front(tuner: Tuner, problem: Problem, rng: np.random.Generator) -> FrontResult:
    """The front ``tuner`` finds on the multi-objective ``problem`` within its budget.

    Examples
    --------
    >>> from bench.model.registry import make_plant, make_tuner
    >>> problem = Problem(make_plant("stepper").instance(), criteria="itse,Ms", budget=10)
    >>> found = tune_front(make_tuner("hand-pi"), problem, np.random.default_rng(0))  # one evaluation per run
    >>> len(found.weights), len(found.archive), problem.n_evals, len(found.front)  # the same point five times, once on the front
    (5, 5, 5, 1)
    """
    if not problem.criteria:
        raise ValueError("tune_front needs a multi-objective problem (criteria=...)")
    k = len(problem.criteria)
    if tuner.multiobjective:
        runs = [run_tuner(tuner, problem, rng)]
        weights = np.empty((0, k))
    else:
        weights = weight_design(k)[: problem.remaining]
        shares = np.full(len(weights), problem.remaining // len(weights))
        shares[: problem.remaining % len(weights)] += 1
        runs = [run_tuner(tuner, problem.scalarised(w, int(n)), child)
                for w, n, child in zip(weights, shares, rng.spawn(len(weights)))]  # fmt: skip
    ok = [r for r in runs if r.status == "ok"]
    if problem.n_evals:
        result = problem.result(runs=len(runs))
        first = next((r for r in runs if r.status != "ok"), None)
        if not ok:
            assert first is not None
            result.status, result.message, result.traceback = first.status, first.message, first.traceback
        elif first is not None:  # the front of the runs that ended well, and the word that some did not
            result.message = f"{len(runs) - len(ok)} of {len(runs)} scalarised runs failed, the first: {first.message}"
            result.traceback = first.traceback
    else:
        result = runs[0]
    return FrontResult(result=result, front=problem.front(), archive=problem.archive(), weights=weights, runs=runs)
