"""scipy's differential evolution and Nelder-Mead simplex, held to the evaluation budget.

Neither optimiser can be told a budget in evaluations exactly, so both call an
objective from :func:`bench.tuning.candidates.budgeted` that stops the run when the next
batch would not fit; the tuner then returns the best candidate evaluated.
"""

from __future__ import annotations

import contextlib
import math

import numpy as np
import scipy.optimize

from bench.tuning.candidates import UNSTABLE_SCORE, BudgetSpent, budgeted
from bench.model.contracts import OneOf, Pair, Range, Tuner
from bench.model.errors import NotApplicable
from tuners.sampling import cell_centres

# scipy's differential_evolution refuses populations smaller than this
MIN_POPULATION = 5
# Nelder-Mead has converged when every vertex lies this close to the best (unit cube: a fraction of the box width)
CONVERGED = 1e-6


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
        smallest = max(MIN_POPULATION, problem.dim)  # scipy's population: max(5, popsize * dim) members
        if problem.remaining < smallest:
            raise NotApplicable(f"differential evolution needs a budget of at least {smallest}, {problem.remaining} left")
        lo, hi = problem.bounds
        popsize = min(int(self.popsize), max(1, problem.remaining // problem.dim))
        # scipy reads a population whose energies are all inf as one not evaluated yet, and would evaluate it again
        # at every generation: unstable candidates are finite to it (UNSTABLE_SCORE), and its convergence test, which
        # never holds while an energy is inf, is made here on the energies as they are (atol -inf switches its own off)
        objective = budgeted(problem, finite=True)

        def converged(intermediate_result) -> bool:
            energies = intermediate_result.population_energies
            return bool(np.all(energies < UNSTABLE_SCORE) and np.std(energies) <= self.tol * abs(np.mean(energies)))

        with np.errstate(invalid="ignore", over="ignore"), contextlib.suppress(BudgetSpent):
            scipy.optimize.differential_evolution(
                lambda X: objective(X.T),  # vectorised: scipy hands a (dim, S) batch
                bounds=list(zip(lo, hi)),
                popsize=popsize,
                mutation=self.mutation,
                recombination=self.recombination,
                strategy=self.strategy,
                tol=self.tol,
                atol=-np.inf,
                callback=converged,
                maxiter=problem.remaining,  # never the binding limit: the budget stops the run
                polish=False,
                vectorized=True,
                updating="deferred",
                rng=rng,
            )
        return problem.result()


class NelderMead(Tuner):
    """scipy's Nelder-Mead simplex from the best point of a small grid design, within the box, restarted when stuck.

    Works in the unit cube. A simplex that starts where every vertex is an
    unstable loop (infinite cost) never moves, and the box centre is such a
    point on several plants, so the search first evaluates the centres of a
    regular grid of ``design_points`` cells per axis (one batch, counted in the
    budget; fewer per axis when the grid would take more than a quarter of the
    budget, but two as long as they take at most half) and starts the simplex at
    the best of them, with edges of half a cell towards the box's interior. Deterministic: the design does not depend
    on the seed. No point is evaluated twice: every point paid for is kept with
    its cost (scipy asks again for the vertices of a simplex it goes on with,
    for points clipped onto a face, and for shrink points), and an iteration
    back at a simplex it had before counts as converged, as it would go round
    the same cycle again.

    scipy keeps the simplex in the box by clipping each new vertex onto it, so
    a simplex driven against a face can end with every vertex on that face,
    and no reflection, expansion, contraction or shrink of a flat simplex ever
    leaves it. Under ``Ms <= 1.4`` on most A&H plants the design holds no
    feasible point, the least violating vertices are the clipped ones at
    ``ki = 0``, and the simplex then searched that face alone, ending 40 to
    110 times above the constrained optimum. The search therefore runs scipy
    one iteration at a time and restarts from the best vertex when the simplex
    is flat (rank-deficient) or has converged (every vertex within
    :data:`CONVERGED` of the best), with a fresh simplex oriented as in Kelley's restart
    (Kelley 1999, *SIAM J. Optim.* 10(1)): one edge along each axis, towards
    lower cost by the sign of the old simplex's gradient, towards the centre
    where it gives none, shortened to the box. The restart edge starts at half
    a cell and halves after each restart that found nothing better than the
    one before; the search stops when it falls below :data:`CONVERGED`, or when
    the budget is spent. Every new vertex is counted in the budget.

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
        """The initial design in the unit cube: cell centres of the largest grid within a quarter of the budget, or
        of two cells per axis when they fit in half of it (the box centre alone is unstable on several plants)."""
        per_axis = self.design_points
        while per_axis > 1 and per_axis**dim > budget // 4 and not (per_axis == 2 and 2**dim <= budget // 2):
            per_axis -= 1
        return cell_centres(np.zeros(dim), np.ones(dim), (per_axis,) * dim), per_axis

    def tune(self, problem, rng):
        objective = budgeted(problem, unit=True)
        Z, per_axis = self.design(problem.dim, problem.remaining)
        costs = objective(Z)
        known = dict(zip(map(tuple, Z), costs))  # every point paid for, with its cost
        step = 0.5 / per_axis
        simplex = axis_simplex(Z[int(np.argmin(costs))], step)  # the first of equals: argmin of all-inf is the first cell
        best_before = math.inf  # the best cost when the current simplex was started
        had = set()  # the simplices iterations started from

        def cost(z):
            key = tuple(z)
            if key not in known:
                known[key] = objective(z[None])[0]
            return known[key]

        def one_iteration(intermediate_result):
            raise StopIteration  # scipy's way to halt a run; it returns the simplex it has

        with np.errstate(invalid="ignore"), contextlib.suppress(BudgetSpent):
            while step >= CONVERGED:
                had.add(simplex.tobytes())
                run = scipy.optimize.minimize(
                    cost,
                    x0=simplex[0],
                    method="Nelder-Mead",
                    bounds=[(0.0, 1.0)] * problem.dim,
                    callback=one_iteration,
                    # never the binding limit: past the vertices paid for, the budget stops the run
                    options={"maxfev": problem.remaining + problem.dim + 2, "xatol": 0.0, "fatol": 0.0,
                             "adaptive": self.adaptive, "initial_simplex": simplex},
                )  # fmt: skip
                simplex, values = run.final_simplex
                edges = simplex[1:] - simplex[0]
                if (np.linalg.matrix_rank(edges) == problem.dim and np.abs(edges).max() > CONVERGED
                        and simplex.tobytes() not in had):  # fmt: skip
                    continue
                if not values[0] < best_before:
                    step /= 2
                best_before = min(best_before, values[0])
                rise = values[1:] - values[0]
                slope = np.linalg.lstsq(edges, rise, rcond=None)[0] if np.all(np.isfinite(rise)) else None
                simplex = axis_simplex(simplex[0], step, slope)
        return problem.result()


def axis_simplex(start: np.ndarray, step: float, slope: np.ndarray | None = None) -> np.ndarray:
    """``start`` and one vertex along each axis of the unit cube, ``step`` away or up to the face it meets.

    Each edge points against ``slope`` (a simplex gradient) where it has a
    sign, else towards the cube's centre; at a face it would point out of,
    it points back in.
    """
    descent = -np.sign(slope) if slope is not None else np.zeros(len(start))
    toward = np.where(descent != 0, descent, np.where(start <= 0.5, 1.0, -1.0))
    room = np.where(toward > 0, 1.0 - start, start)
    toward = np.where(room > 0, toward, -toward)
    length = np.where(room > 0, np.minimum(step, room), step)
    return np.vstack([start, start + np.diag(toward * length)])
