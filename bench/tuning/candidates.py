"""Candidate helpers for tuners: a unit-cube view of the search box, a hard budget stop, one-shot proposals.

Optimisers whose step sizes or velocity limits are scalars (PSO, Nelder-Mead)
search the unit cube ``[0, 1]^dim`` and map each candidate affinely onto the
problem's box, so that a gain box like ``[0, 100] x [0, 1000]`` is searched
with the same resolution in every direction.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:  # pragma: no cover
    from bench.model.contracts import TuneResult
    from bench.tuning.problem import Problem


class BudgetSpent(Exception):
    """Raised inside an optimiser's objective when the next batch would not fit the budget."""


# the score an optimiser that cannot take inf sees for an unstable candidate: above every finite score (an
# infeasible one is 1e20 (1 + v), v <= 1e100 per constraint), and small enough that a population's mean, which
# pyswarms and scipy keep, does not overflow
UNSTABLE_SCORE = 1e300


def finite_scores(scores: np.ndarray) -> np.ndarray:
    """The scores with ``inf`` (unstable) as :data:`UNSTABLE_SCORE`, their order kept.

    For optimisers that read ``inf`` as something else: pyswarms keeps no personal best when every particle's
    first cost is ``inf`` (``inf < inf`` is false) and then fails on an empty array; scipy's differential
    evolution takes a population whose energies are all ``inf`` for one not yet evaluated, and evaluates it
    again, unchanged, at every generation until a member is stable.
    """
    return np.where(np.isfinite(scores), scores, UNSTABLE_SCORE)


def to_box(problem: Problem, Z) -> np.ndarray:
    """Points of the unit cube ``Z`` (shape (n, dim)) mapped onto the problem's box, clipped into it."""
    lo, hi = problem.bounds
    return np.clip(lo + np.asarray(Z, dtype=float) * (hi - lo), lo, hi)


def budgeted(problem: Problem, *, unit: bool = False, finite: bool = False):
    """An objective ``f(X) -> costs`` that refuses a batch the budget cannot take.

    The returned function evaluates the rows of ``X`` on ``problem`` (after
    :func:`to_box` if ``unit``) and raises :class:`BudgetSpent` instead of
    :class:`~bench.model.errors.BudgetExceeded` when they would not all fit, so an
    optimiser that cannot be told its budget stops cleanly at a generation
    boundary and the tuner returns the best point evaluated so far. ``finite``:
    the scores through :func:`finite_scores`.
    """

    def objective(X) -> np.ndarray:
        X = np.atleast_2d(np.asarray(X, dtype=float))
        if len(X) > problem.remaining:
            raise BudgetSpent(f"a batch of {len(X)} does not fit the {problem.remaining} evaluations left: catch "
                              "BudgetSpent around the optimiser and return problem.result()")  # fmt: skip
        scores = problem.evaluate(to_box(problem, X) if unit else X)
        return finite_scores(scores) if finite else scores

    return objective


# the words of a one-shot tuner's message when it moved its own gains into the search box (the report looks for them)
CLIPPED = "clipped into the search box"


def propose(problem: Problem, x) -> TuneResult:
    """Evaluate the single candidate ``x`` and return it as the result, with its own cost.

    For the one-shot tuners (hand gains, tuning rules): their controller is the
    proposal whatever it costs, even an unstable loop (infinite cost).
    """
    x = np.asarray(x, dtype=float)
    cost = problem.evaluate_full(x[None]).cost[0]  # the cost itself, not the Deb-ordered scalar of a constrained problem
    result = problem.result(x)
    result.cost = float(cost)
    return result
