"""A tuning problem: a plant instance, an objective, a search box and a budget."""

from __future__ import annotations

import copy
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
        self._instance = writable(instance)
        self._objective = check_objective(objective)
        if not (isinstance(budget, (int, np.integer)) and budget > 0):
            raise UsageError(f"budget must be a positive integer, got {budget!r}")
        if controller not in CONTROLLER_PARAMS:
            raise UsageError(f"unknown controller {controller!r}; valid: {', '.join(CONTROLLER_PARAMS)}")
        if scenario not in SCENARIOS:
            raise UsageError(f"unknown scenario {scenario!r}; valid: {', '.join(SCENARIOS)}")
        self._budget = int(budget)
        self._controller = controller
        self._scenario = scenario
        self._schedule = schedule
        lo, hi = instance.bounds if bounds is None else bounds
        lo, hi = np.asarray(lo, dtype=float), np.asarray(hi, dtype=float)
        if lo.shape != (self.dim,) or hi.shape != (self.dim,):
            raise UsageError(f"a {controller} search box needs {self.dim} bounds per side, got {lo.shape} and {hi.shape}")
        if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi)) and np.all(lo < hi)):
            raise UsageError(f"search box needs finite lo < hi, got lo={lo.tolist()}, hi={hi.tolist()}")
        self._bounds = (lo.copy(), hi.copy())
        self._n_evals = 0
        self._best_x: np.ndarray | None = None
        self._best_cost = math.inf
        self._sim_time_s = 0.0
        self._history: list[np.ndarray] = []
        self._view: PlantInstance | None = None

    # The state is read-only from a tuner's side: properties over private attributes, and copies that
    # cannot be written to, so a tuner cannot widen its box or budget, reset its count or change the plant.

    @property
    def instance(self) -> PlantInstance:
        """The plant instance (a read-only copy: changing it does not change what :meth:`evaluate` simulates)."""
        if self._view is None:
            self._view = read_only(self._instance)
        return self._view

    @property
    def objective(self) -> str:
        """The integral criterion minimised."""
        return self._objective

    @property
    def budget(self) -> int:
        """Maximum number of candidate evaluations."""
        return self._budget

    @property
    def controller(self) -> str:
        """Family of the candidates."""
        return self._controller

    @property
    def scenario(self) -> str:
        """Servo (reference step) or load (input disturbance step)."""
        return self._scenario

    @property
    def schedule(self) -> GainSchedule | None:
        """The gain tables of a scheduled controller."""
        return self._schedule

    @property
    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """The search box ``(lo, hi)`` (read-only arrays)."""
        return frozen_array(self._bounds[0]), frozen_array(self._bounds[1])

    @property
    def n_evals(self) -> int:
        """Evaluations used so far."""
        return self._n_evals

    @property
    def best_x(self) -> np.ndarray | None:
        """The best candidate evaluated so far (a copy), or None."""
        return None if self._best_x is None else self._best_x.copy()

    @property
    def best_cost(self) -> float:
        """The cost of :attr:`best_x` (``inf`` before the first evaluation)."""
        return self._best_cost

    @property
    def sim_time_s(self) -> float:
        """Seconds spent simulating candidates."""
        return self._sim_time_s

    @property
    def dim(self) -> int:
        """Number of parameters per candidate."""
        return len(CONTROLLER_PARAMS[self._controller])

    @property
    def remaining(self) -> int:
        """Evaluations left in the budget."""
        return self._budget - self._n_evals

    @property
    def history(self) -> np.ndarray:
        """Best-so-far cost after each evaluation, shape (n_evals,)."""
        return np.concatenate(self._history) if self._history else np.empty(0)

    def contains(self, X) -> np.ndarray:
        """Rows of ``X`` inside the box, with a slack of :data:`BOX_TOLERANCE` of its width for rounding."""
        lo, hi = self._bounds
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
        if self._n_evals + len(X) > self._budget:
            raise BudgetExceeded(f"{len(X)} more evaluations would exceed the budget of {self._budget} ({self._n_evals} used)")
        outside = ~self.contains(X)
        if outside.any():
            raise ValueError(f"candidate {X[outside][0].tolist()} lies outside the search box "
                             f"{self._bounds[0].tolist()}..{self._bounds[1].tolist()}")  # fmt: skip
        start = time.perf_counter()
        sim = simulate(self._instance, X, controller=self._controller, schedule=self._schedule, scenario=self._scenario)
        self._sim_time_s += time.perf_counter() - start
        cost = sim.integrals[:, OBJECTIVES[self._objective]].copy()
        self._n_evals += len(X)
        if len(cost):
            k = int(np.argmin(cost))
            if cost[k] < self._best_cost or self._best_x is None:  # an all-unstable start still has a best candidate
                self._best_cost, self._best_x = float(cost[k]), X[k].copy()
            self._history.append(np.minimum.accumulate(np.concatenate([[self._last_best()], cost]))[1:])
        return cost

    def _last_best(self) -> float:
        return float(self._history[-1][-1]) if self._history else math.inf

    def result(self, x=None, **extra) -> TuneResult:
        """The TuneResult of proposing ``x`` (default the best candidate evaluated so far)."""
        x = self._best_x if x is None else np.asarray(x, dtype=float)
        if x is None:
            raise RuntimeError("nothing was evaluated: no candidate to propose")
        return TuneResult(
            controller=Controller(self._controller, tuple(x)),
            cost=self._best_cost if self._best_x is not None and np.array_equal(x, self._best_x) else math.nan,
            n_evals=self._n_evals,
            history=self.history,
            sim_time_s=self._sim_time_s,
            extra=extra,
        )


def frozen_array(a) -> np.ndarray:
    """A read-only copy of ``a`` whose WRITEABLE flag cannot be set back (its memory is an immutable bytes object)."""
    a = np.asarray(a)
    return np.frombuffer(a.tobytes(), dtype=a.dtype).reshape(a.shape)


def read_only(instance: PlantInstance) -> PlantInstance:
    """A copy of ``instance`` whose arrays (and those of its nonlinear model) cannot be written to."""
    view = copy.deepcopy(instance)
    for obj in (view, getattr(view, "model", None)):
        for name, value in list(vars(obj).items()) if obj is not None and hasattr(obj, "__dict__") else ():
            if isinstance(value, np.ndarray):
                object.__setattr__(obj, name, frozen_array(value))
            elif isinstance(value, tuple) and value and all(isinstance(v, np.ndarray) for v in value):
                object.__setattr__(obj, name, tuple(frozen_array(v) for v in value))
    return view


def writable(instance: PlantInstance) -> PlantInstance:
    """``instance`` itself, or a writable copy if its arrays are read-only (the engine's kernels take writable arrays)."""
    model = getattr(instance, "model", None)
    arrays = [v for v in (getattr(instance, name, None) for name in "ABC") if isinstance(v, np.ndarray)]
    if all(a.flags.writeable for a in arrays) and (model is None or not _has_frozen(model)):
        return instance
    view = copy.deepcopy(instance)
    for obj in (view, getattr(view, "model", None)):
        for name, value in list(vars(obj).items()) if obj is not None and hasattr(obj, "__dict__") else ():
            if isinstance(value, np.ndarray) and not value.flags.writeable:
                object.__setattr__(obj, name, value.copy())
    return view


def _has_frozen(obj) -> bool:
    return hasattr(obj, "__dict__") and any(isinstance(v, np.ndarray) and not v.flags.writeable for v in vars(obj).values())
