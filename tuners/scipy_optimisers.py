"""scipy's differential evolution and Nelder-Mead simplex, held to the evaluation budget.

Neither optimiser can be told a budget in evaluations exactly, so both call an
objective from :func:`bench.tuning.candidates.budgeted` that stops the run when the next
batch would not fit; the tuner then returns the best candidate evaluated.
"""

from __future__ import annotations

import contextlib

import numpy as np
import scipy.optimize

from bench.tuning.candidates import BudgetSpent, budgeted
from bench.model.contracts import OneOf, Pair, Range, Tuner
from bench.model.errors import NotApplicable
from tuners.sampling import cell_centres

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
    """scipy's Nelder-Mead simplex from the best point of a small grid design, within the box.

    Works in the unit cube. A simplex that starts where every vertex is an
    unstable loop (infinite cost) never moves, and the box centre is such a
    point on several plants, so the search first evaluates the centres of a
    regular grid of ``design_points`` cells per axis (one batch, counted in the
    budget; fewer per axis when the grid would take more than a quarter of the
    budget) and starts the simplex at the best of them, with edges of half a
    cell towards the box's interior. Deterministic: the design does not depend
    on the seed. The design is not evaluated twice.

    Parameters
    ----------
    adaptive : bool
        scipy's dimension-adapted coefficients.
    design_points : int
        Grid cells per axis of the initial design (1: start at the box centre).
    """

    name = "nelder-mead"
    ranges = {"adaptive": Range(bool), "design_points": Range(int, 1, 100)}
    stochastic = False

    def __init__(self, *, adaptive: bool = False, design_points: int = 4) -> None:
        self.adaptive = adaptive
        self.design_points = design_points

    def design(self, dim: int, budget: int) -> np.ndarray:
        """The initial design in the unit cube: cell centres of the largest grid within a quarter of the budget."""
        per_axis = self.design_points
        while per_axis > 1 and per_axis**dim > budget // 4:
            per_axis -= 1
        return cell_centres(np.zeros(dim), np.ones(dim), (per_axis,) * dim), per_axis

    def tune(self, problem, rng):
        objective = budgeted(problem, unit=True)
        Z, per_axis = self.design(problem.dim, problem.remaining)
        costs = objective(Z)
        known = {tuple(z): c for z, c in zip(Z, costs)}
        start = Z[int(np.argmin(costs))]  # the first of equals: argmin of all-inf is the first cell
        step = 0.5 / per_axis
        simplex = np.vstack([start] + [start + np.eye(problem.dim)[j] * (step if start[j] <= 0.5 else -step)
                                       for j in range(problem.dim)])  # fmt: skip

        def cost(z):
            hit = known.pop(tuple(z), None)
            return hit if hit is not None else objective(z[None])[0]

        with np.errstate(invalid="ignore"), contextlib.suppress(BudgetSpent):
            scipy.optimize.minimize(
                cost,
                x0=start,
                method="Nelder-Mead",
                bounds=[(0.0, 1.0)] * problem.dim,
                options={"maxfev": problem.remaining + 1, "xatol": 0.0, "fatol": 0.0, "adaptive": self.adaptive,
                         "initial_simplex": simplex},
            )  # fmt: skip
        return problem.result()
