"""A tuning problem: a plant instance, an objective, a search box and a budget."""

from __future__ import annotations

import math
import time

import numpy as np

from bench.contracts import CONTROLLER_PARAMS, Controller, GainSchedule, PlantInstance, TuneResult
from bench.engine import INTEGRALS, SCENARIOS, simulate
from bench.errors import BudgetExceeded, UsageError

# relative slack on the search box (a fraction of its width) for rounding in a tuner's box mapping
BOX_TOLERANCE = 1e-9
# objective name -> column of Simulation.integrals
OBJECTIVES = {name.lower(): j for j, name in enumerate(INTEGRALS)}


def check_objective(objective: str) -> str:
    """The objective name, or a one-line UsageError naming the valid ones."""
    if objective not in OBJECTIVES:
        raise UsageError(f"unknown objective {objective!r}; valid: {', '.join(OBJECTIVES)}")
    return objective


class Problem:
    """Minimise an integral error criterion over a box, within an evaluation budget.

    Parameters
    ----------
    instance : PlantInstance
    objective : {"ise", "iae", "itae", "itse"}
    budget : int
        Maximum number of candidate evaluations; :meth:`evaluate` refuses to go past it.
    bounds : (array_like, array_like), optional
        Search box ``(lo, hi)``; default the instance's PI box.
    controller : {"pi", "fuzzy-pi"}
        Family of the candidates; rows of ``X`` follow ``CONTROLLER_PARAMS[controller]``.
    scenario : {"servo", "load"}
    schedule : GainSchedule, optional
        Gain tables for a scheduled controller (default: the paper's fuzzy rule base).

    Examples
    --------
    >>> from bench.registry import make_plant
    >>> p = Problem(make_plant("stepper").instance(), budget=3)
    >>> p.evaluate([[20.0, 40.0], [40.0, 80.0]]).shape, p.n_evals, p.remaining
    ((2,), 2, 1)
    """

    def __init__(
        self,
        instance: PlantInstance,
        *,
        objective: str = "itse",
        budget: int = 400,
        bounds=None,
        controller: str = "pi",
        scenario: str = "servo",
        schedule: GainSchedule | None = None,
    ) -> None:
        self.instance = instance
        self.objective = check_objective(objective)
        if not (isinstance(budget, (int, np.integer)) and budget > 0):
            raise UsageError(f"budget must be a positive integer, got {budget!r}")
        if controller not in CONTROLLER_PARAMS:
            raise UsageError(f"unknown controller {controller!r}; valid: {', '.join(CONTROLLER_PARAMS)}")
        if scenario not in SCENARIOS:
            raise UsageError(f"unknown scenario {scenario!r}; valid: {', '.join(SCENARIOS)}")
        self.budget = int(budget)
        self.controller = controller
        self.scenario = scenario
        self.schedule = schedule
        lo, hi = instance.bounds if bounds is None else bounds
        lo, hi = np.asarray(lo, dtype=float), np.asarray(hi, dtype=float)
        if lo.shape != (self.dim,) or hi.shape != (self.dim,):
            raise UsageError(f"a {controller} search box needs {self.dim} bounds per side, got {lo.shape} and {hi.shape}")
        if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi)) and np.all(lo < hi)):
            raise UsageError(f"search box needs finite lo < hi, got lo={lo.tolist()}, hi={hi.tolist()}")
        self.bounds = (lo, hi)
        self.n_evals = 0
        self.best_x: np.ndarray | None = None
        self.best_cost = math.inf
        self.sim_time_s = 0.0
        self._history: list[np.ndarray] = []

    @property
    def dim(self) -> int:
        """Number of parameters per candidate."""
        return len(CONTROLLER_PARAMS[self.controller])

    @property
    def remaining(self) -> int:
        """Evaluations left in the budget."""
        return self.budget - self.n_evals

    @property
    def history(self) -> np.ndarray:
        """Best-so-far cost after each evaluation, shape (n_evals,)."""
        return np.concatenate(self._history) if self._history else np.empty(0)

    def contains(self, X) -> np.ndarray:
        """Rows of ``X`` inside the box, with a slack of :data:`BOX_TOLERANCE` of its width for rounding."""
        lo, hi = self.bounds
        slack = BOX_TOLERANCE * (hi - lo)
        X = np.atleast_2d(X)
        return np.all((X >= lo - slack) & (X <= hi + slack), axis=1)

    def evaluate(self, X) -> np.ndarray:
        """Costs of the candidates ``X`` (shape (n, dim) or (dim,)), counted against the budget.

        Every candidate must lie in the search box (a tuner that wanders outside
        would set the targets other tuners are measured against); NaN rows are
        outside too.
        """
        X = np.atleast_2d(np.asarray(X, dtype=float))
        if X.ndim != 2 or X.shape[1] != self.dim:
            raise ValueError(f"candidates must have shape (n, {self.dim}), got {X.shape}")
        if self.n_evals + len(X) > self.budget:
            raise BudgetExceeded(f"{len(X)} more evaluations would exceed the budget of {self.budget} ({self.n_evals} used)")
        outside = ~self.contains(X)
        if outside.any():
            raise ValueError(f"candidate {X[outside][0].tolist()} lies outside the search box "
                             f"{self.bounds[0].tolist()}..{self.bounds[1].tolist()}")  # fmt: skip
        start = time.perf_counter()
        sim = simulate(self.instance, X, controller=self.controller, schedule=self.schedule, scenario=self.scenario)
        self.sim_time_s += time.perf_counter() - start
        cost = sim.integrals[:, OBJECTIVES[self.objective]].copy()
        self.n_evals += len(X)
        if len(cost):
            k = int(np.argmin(cost))
            if cost[k] < self.best_cost or self.best_x is None:  # an all-unstable start still has a best candidate
                self.best_cost, self.best_x = float(cost[k]), X[k].copy()
            self._history.append(np.minimum.accumulate(np.concatenate([[self._last_best()], cost]))[1:])
        return cost

    def _last_best(self) -> float:
        return float(self._history[-1][-1]) if self._history else math.inf

    def result(self, x=None, **extra) -> TuneResult:
        """The TuneResult of proposing ``x`` (default the best candidate evaluated so far)."""
        x = self.best_x if x is None else np.asarray(x, dtype=float)
        if x is None:
            raise RuntimeError("nothing was evaluated: no candidate to propose")
        return TuneResult(
            controller=Controller(self.controller, tuple(x)),
            cost=self.best_cost if self.best_x is not None and np.array_equal(x, self.best_x) else math.nan,
            n_evals=self.n_evals,
            history=self.history,
            sim_time_s=self.sim_time_s,
            extra=extra,
        )
