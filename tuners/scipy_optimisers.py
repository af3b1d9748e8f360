"""scipy's differential evolution and Nelder-Mead simplex, held to the evaluation budget.

Neither optimiser can be told a budget in evaluations exactly, so both call an
objective from :func:`tuners.search.budgeted` that stops the run when the next
batch would not fit; the tuner then returns the best candidate evaluated.
"""

from __future__ import annotations

import contextlib

import numpy as np
import scipy.optimize

from bench.contracts import OneOf, Pair, Range, Tuner
from bench.errors import NotApplicable
from tuners.search import BudgetSpent, budgeted

# scipy's differential_evolution refuses populations smaller than this
MIN_POPULATION = 5


class DifferentialEvolution(Tuner):
    """scipy's differential evolution, vectorised, without the final local polish.

    Parameters
    ----------
    popsize : int
        Population size as a multiple of the dimension (scipy's convention),
        reduced when the budget cannot pay for one generation.
    mutation, recombination : float or tuple
        scipy's differential weight (a tuple: dithering range) and crossover probability.
    strategy : str
        scipy's mutation strategy.
    tol : float
        scipy's relative convergence tolerance; 0 spends the whole budget.
    """

    name = "differential-evolution"
    ranges = {
        "popsize": Range(int, 1, 10**4),
        "mutation": Pair(Range(float, 0.0, 2.0, hi_open=True)),  # scipy's: 0 <= F < 2
        "recombination": Range(float, 0.0, 1.0),
        "strategy": OneOf(("best1bin", "best1exp", "rand1bin", "rand1exp", "rand2bin", "rand2exp", "randtobest1bin",
                           "randtobest1exp", "currenttobest1bin", "currenttobest1exp", "best2exp", "best2bin")),
        "tol": Range(float, 0.0),
    }  # fmt: skip

    def __init__(self, *, popsize: int = 15, mutation=(0.5, 1.0), recombination: float = 0.7,
                 strategy: str = "best1bin", tol: float = 0.0) -> None:  # fmt: skip
        self.popsize = popsize
        self.mutation = mutation
        self.recombination = recombination
        self.strategy = strategy
        self.tol = tol

    def tune(self, problem, rng):
        if problem.remaining < MIN_POPULATION:
            raise NotApplicable(f"differential evolution needs a budget of at least {MIN_POPULATION}, {problem.remaining} left")
        lo, hi = problem.bounds
        popsize = min(int(self.popsize), max(1, problem.remaining // problem.dim))
        objective = budgeted(problem)
        # unstable candidates cost inf: scipy's convergence test then meets inf - inf
        with np.errstate(invalid="ignore"), contextlib.suppress(BudgetSpent):
            scipy.optimize.differential_evolution(
                lambda X: objective(X.T),  # vectorised: scipy hands a (dim, S) batch
                bounds=list(zip(lo, hi)),
                popsize=popsize,
                mutation=self.mutation,
                recombination=self.recombination,
                strategy=self.strategy,
                tol=self.tol,
                maxiter=problem.remaining,  # never the binding limit: the budget stops the run
                polish=False,
                vectorized=True,
                updating="deferred",
                rng=rng,
            )
        return problem.result()


class NelderMead(Tuner):
    """scipy's Nelder-Mead simplex from the centre of the box, within the box.

    Works in the unit cube (scipy's initial simplex steps 5 % of each
    coordinate, so the centre 0.5 gives steps of 2.5 % of each box width).

    Parameters
    ----------
    adaptive : bool
        scipy's dimension-adapted coefficients.
    """

    name = "nelder-mead"
    ranges = {"adaptive": Range(bool)}
    stochastic = False

    def __init__(self, *, adaptive: bool = False) -> None:
        self.adaptive = adaptive

    def tune(self, problem, rng):
        objective = budgeted(problem, unit=True)
        with np.errstate(invalid="ignore"), contextlib.suppress(BudgetSpent):
            scipy.optimize.minimize(
                lambda z: objective(z[None])[0],
                x0=np.full(problem.dim, 0.5),
                method="Nelder-Mead",
                bounds=[(0.0, 1.0)] * problem.dim,
                options={"maxfev": problem.remaining, "xatol": 0.0, "fatol": 0.0, "adaptive": self.adaptive},
            )
        return problem.result()
