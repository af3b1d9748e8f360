"""A tuning problem: a plant instance, an objective, constraints, a search box and a budget.

Constrained problems (:mod:`bench.tuning.constraints`) keep one scalar per candidate
for every tuner, ordered by Deb's feasibility rules:

* a feasible candidate scores its cost (the objective);
* a stable infeasible one scores ``INFEASIBLE_BASE * (1 + v)``, ``v`` the sum
  of its normalised violations (each finite one counted up to
  :data:`bench.tuning.constraints.VIOLATION_CEILING`), so every feasible
  candidate scores below every infeasible one and infeasible ones are ordered
  by their violation. Feasible
  costs are capped just below :data:`INFEASIBLE_BASE` (1e20, far above any
  stable loop's integral: the divergence guard bounds them);
* an unstable one scores ``inf`` (infeasible, like an unconstrained unstable loop).

The values stay finite where they did before and small enough that their
squares do not overflow, so comparison-based tuners, Nelder-Mead and CMA-ES
work on them unchanged (scipy's differential evolution and pyswarms take
``inf`` for something else, and see unstable candidates as
:data:`bench.tuning.candidates.UNSTABLE_SCORE`). :meth:`Problem.evaluate_full`
gives the cost and the violations themselves, for tuners that handle
constraints natively. A robust problem (:mod:`bench.tuning.robust`) aggregates the
cost and each constraint over its K instances.

A multi-objective problem (``criteria=("itse", "iae@load", "Ms")``,
:mod:`bench.tuning.criteria`) measures a vector of minimised criteria per
candidate (:meth:`Problem.evaluate_vector`): one simulation per scenario the
criteria use for a whole batch, and a candidate counts once against the budget
whatever its scenarios. Its scalar, for the tuners that see one, is the
augmented Chebyshev scalarisation of the vector at the problem's weights (equal
by default; :meth:`Problem.scalarised` is a view at other weights with a share
of the budget), under the same feasibility rules. Every evaluated vector is
archived (:meth:`Problem.archive`); :meth:`Problem.front` is the non-dominated
feasible part of the archive.
"""

from __future__ import annotations

import copy
import functools
import math
import threading
import time
import weakref
from collections.abc import Iterable, Sequence
from dataclasses import dataclass

import numpy as np

from bench.tuning.constraints import (
    FREQUENCY_PEAKS,
    METRICS,
    Constraint,
    check_applicable,
    constraint_set,
    frequency_model,
    frequency_values_each,
    linear_rows,
    time_values,
)
from bench.model.contracts import Controller, GainSchedule, LTIInstance, PlantInstance, TuneResult, box_fault
from bench.model.controllers import CONTROLLER_PARAMS, family
from bench.simulation.engine import INTEGRALS, SCENARIOS, simulate, simulate_each
from bench.loop.sensitivity import FIXED_FAMILIES
from bench.model.errors import BudgetExceeded, UsageError, shown
from bench.model.sizes import DEFAULT_BUDGET
from bench.tuning.robust import Robust
from bench.tuning.criteria import (DENSE_DESIGN_POINTS, DESIGN_POINTS, Criterion, chebyshev, criteria_values, design, front_box,
                                   parse_criteria, scenarios, stored_scenarios)  # fmt: skip
from bench.tuning.dominance import Normalisation, non_dominated

# relative slack on the search box (a fraction of its width) for rounding in a tuner's box mapping
BOX_TOLERANCE = 1e-9
# the scalar of a stable infeasible candidate is INFEASIBLE_BASE * (1 + total normalised violation)
INFEASIBLE_BASE = 1e20
FEASIBLE_CEILING = float(np.nextafter(INFEASIBLE_BASE, 0.0))
# objective name -> column of Simulation.integrals
OBJECTIVES = {name.lower(): j for j, name in enumerate(INTEGRALS)}

# candidates evaluated through any Problem in this thread: what a tuner's problem counted is checked against it
_ledger = threading.local()


def evaluations_in_thread() -> int:
    """How many candidates every :class:`Problem` has evaluated in this thread so far (a tuner's own problems too)."""
    return getattr(_ledger, "n", 0)


# instance -> {(criteria, family, box, schedule, scenario, constraints): the normalisation of a problem on it} (not
# robust ones: per problem)
NORMALISATIONS: weakref.WeakKeyDictionary[PlantInstance, dict[tuple, Normalisation]] = weakref.WeakKeyDictionary()


def check_objective(objective: str) -> str:
    """The objective name, or a one-line UsageError naming the valid ones."""
    if objective not in OBJECTIVES:
        raise UsageError(f"unknown objective {shown(objective)}; valid: {', '.join(OBJECTIVES)}")
    return objective


@dataclass(frozen=True)
class Archive:
    """Candidates evaluated on a multi-objective problem: ``X`` (n, dim), criteria ``F`` (n, k), ``feasible`` (n,)."""

    X: np.ndarray
    F: np.ndarray
    feasible: np.ndarray

    def __len__(self) -> int:
        return len(self.X)

    def subset(self, mask) -> Archive:
        """The rows of ``mask``."""
        return Archive(self.X[mask], self.F[mask], self.feasible[mask])


@dataclass(frozen=True)
class Evaluation:
    """What :meth:`Problem.evaluate_full` returns for ``n`` candidates and ``m`` constraints.

    Attributes
    ----------
    cost : ndarray, shape (n,)
        The objective (aggregated over the instances of a robust problem; ``inf`` where unstable).
    values : ndarray, shape (n, m)
        Each constraint's metric (aggregated likewise).
    violation : ndarray, shape (n, m)
        Normalised violations, 0 where a constraint holds.
    vector : ndarray, shape (n, k), or None
        The criteria of a multi-objective problem (``cost`` is then their scalarisation); None for a scalar one.
    """

    cost: np.ndarray
    values: np.ndarray
    violation: np.ndarray
    vector: np.ndarray | None = None

    # feasible and scalar are computed once (the bookkeeping and the tuner both read them): the arrays are not to change
    @functools.cached_property
    def feasible(self) -> np.ndarray:
        """Stable (finite cost) and every constraint holding."""
        return np.isfinite(self.cost) & np.all(self.violation == 0.0, axis=1)

    @property
    def total_violation(self) -> np.ndarray:
        """Sum of the normalised violations of each candidate."""
        return self.violation.sum(axis=1)

    @functools.cached_property
    def scalar(self) -> np.ndarray:
        """The Deb-ordered scalar of each candidate (the module docstring); the cost itself without constraints."""
        if self.violation.shape[1] == 0:
            return self.cost
        infeasible = np.where(np.isfinite(self.cost), INFEASIBLE_BASE * (1.0 + self.total_violation), np.inf)
        return np.where(self.feasible, np.minimum(self.cost, FEASIBLE_CEILING), infeasible)


class Problem:
    """Minimise an integral error criterion over a box, within an evaluation budget, subject to constraints.

    Parameters
    ----------
    instance : PlantInstance
    objective : {"ise", "iae", "itae", "itse"}
    budget : int
        Maximum number of candidate evaluations; :meth:`evaluate` refuses to go past it.
    bounds : (array_like, array_like), optional
        Search box ``(lo, hi)``; default the family's (the instance's PI box for a PI).
    controller : {"pi", "pidf", "pid2", "fuzzy-pi"}
        Family of the candidates; rows of ``X`` follow ``CONTROLLER_PARAMS[controller]``.
    scenario : {"servo", "load"}
    schedule : GainSchedule, optional
        Gain tables for a scheduled controller (default: the family's, see :mod:`bench.model.controllers`).
    constraints : iterable of Constraint or str, optional
        E.g. ``["Ms<=1.4"]`` (:mod:`bench.tuning.constraints`).
    robust : Robust, optional
        Aggregate over ``instances`` (its K perturbed instances) instead of simulating ``instance``.
    instances : sequence of PlantInstance, optional
        The K instances of a robust problem.
    criteria : str or sequence of str, optional
        A multi-objective problem's criteria, e.g. ``"itse,iae@load,Ms"``
        (:mod:`bench.tuning.criteria`); ``objective`` is then unused and
        ``scenario`` is that of the time constraints.

    Examples
    --------
    >>> from bench.model.registry import make_plant
    >>> p = Problem(make_plant("stepper").instance(), budget=3)
    >>> p.evaluate([[20.0, 40.0], [40.0, 80.0]]).shape, p.n_evals, p.remaining
    ((2,), 2, 1)
    """

    def __init__(
        self,
        instance: PlantInstance,
        *,
        objective: str = "itse",
        budget: int = DEFAULT_BUDGET,
        bounds=None,
        controller: str = "pi",
        scenario: str = "servo",
        schedule: GainSchedule | None = None,
        constraints: Iterable[Constraint | str] = (),
        robust: Robust | None = None,
        instances: Sequence[PlantInstance] | None = None,
        criteria: str | Iterable[str | Criterion] | None = None,
    ) -> None:
        self._instance = writable(instance)
        self._objective = check_objective(objective)
        if not (isinstance(budget, (int, np.integer)) and budget > 0):
            raise UsageError(f"budget must be a positive integer, got {budget!r}")
        if controller not in CONTROLLER_PARAMS:
            raise UsageError(f"unknown controller {shown(controller)}; valid: {', '.join(CONTROLLER_PARAMS)}")
        if scenario not in SCENARIOS:
            raise UsageError(f"unknown scenario {shown(scenario)}; valid: {', '.join(SCENARIOS)}")
        self._budget = int(budget)
        self._controller = controller
        self._scenario = scenario
        self._schedule = schedule
        lo, hi = family(controller).default_box(instance) if bounds is None else bounds
        lo, hi = np.asarray(lo, dtype=float), np.asarray(hi, dtype=float)
        fault = box_fault(lo, hi, self.dim)
        if fault is not None:
            raise UsageError(f"a {controller} search box {fault}")
        self._bounds = (lo.copy(), hi.copy())
        self._constraints = constraint_set(constraints)
        if (robust is None) != (instances is None) or (
            robust is not None and instances is not None and len(instances) != robust.samples
        ):
            raise UsageError("a robust problem needs its K instances, and only it")
        self._robust = robust
        self._instances = [self._instance] if instances is None else [writable(i) for i in instances]
        for inst in self._instances:
            check_applicable(self._constraints, inst, scenario)
        self._criteria = () if criteria is None else parse_criteria(criteria)
        self._peaks = tuple(c.metric for c in self._criteria if c.metric in FREQUENCY_PEAKS)
        # the scenarios simulated for a batch: the criteria's, and the constraints' (the one the problem is set in)
        self._scenarios = scenarios(self._criteria) or (scenario,)
        if self._constraints and scenario not in self._scenarios:
            self._scenarios = (*self._scenarios, scenario)
        self._stored = stored_scenarios(self._criteria)
        needs_model = bool(self._peaks) or any(METRICS[c.metric].domain == "frequency" for c in self._constraints)
        # the LTI models of the frequency metrics, one per instance (none when no metric needs them)
        self._models = [frequency_model(inst) for inst in self._instances] if needs_model else []
        k = len(self._criteria)
        self._weights = np.full(k, 1.0 / k) if k else np.empty(0)
        self._normalisation: Normalisation | None = None
        self._parent: Problem | None = None  # the multi-objective problem a scalarised view counts against
        self._archive: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []
        self._n_evals = 0
        self._n_feasible = 0
        self._best_x: np.ndarray | None = None
        self._best_cost = math.inf
        self._best_scalar = math.inf
        self._best_values: np.ndarray = np.full(len(self._constraints), math.nan)
        self._best_feasible = False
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
        """The integral criterion minimised (of a scalar problem)."""
        return self._objective

    @property
    def criteria(self) -> tuple[Criterion, ...]:
        """The criteria of a multi-objective problem (empty: a scalar problem)."""
        return self._criteria

    @property
    def weights(self) -> np.ndarray:
        """The weights of the scalarisation :meth:`evaluate` returns on a multi-objective problem (a copy)."""
        return self._weights.copy()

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
    def constraints(self) -> tuple[Constraint, ...]:
        """The constraints every candidate is judged against (empty: unconstrained)."""
        return self._constraints

    @property
    def robust(self) -> Robust | None:
        """The robust aggregation, or None for a single instance."""
        return self._robust

    @property
    def n_feasible(self) -> int:
        """Feasible candidates evaluated so far."""
        return self._n_feasible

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
        """Evaluations left in the budget (and in its problem's, for a scalarised view)."""
        left = self._budget - self._n_evals
        return left if self._parent is None else min(left, self._parent.remaining)

    @property
    def history(self) -> np.ndarray:
        """Best-so-far cost after each evaluation (the scalarisation's on a multi-objective problem), shape (n_evals,)."""
        return np.concatenate(self._history) if self._history else np.empty(0)

    def contains(self, X) -> np.ndarray:
        """Rows of ``X`` inside the box, with a slack of :data:`BOX_TOLERANCE` of its width for rounding."""
        lo, hi = self._bounds
        slack = BOX_TOLERANCE * (hi - lo)
        X = np.atleast_2d(X)
        return np.all((X >= lo - slack) & (X <= hi + slack), axis=1)

    def evaluate(self, X) -> np.ndarray:
        """The Deb-ordered scalar of the candidates ``X`` (shape (n, dim) or (dim,)), counted against the budget.

        Without constraints it is the cost. Every candidate must lie in the
        search box (a tuner that wanders outside would set the targets other
        tuners are measured against); NaN rows are outside too.
        """
        return self.evaluate_full(X).scalar

    def evaluate_full(self, X) -> Evaluation:
        """Cost, constraint values and violations of the candidates ``X``, counted against the budget like :meth:`evaluate`.

        On a multi-objective problem the cost is the scalarisation at :attr:`weights` and ``vector`` holds the criteria.
        """
        X = np.atleast_2d(np.asarray(X, dtype=float))
        if X.ndim != 2 or X.shape[1] != self.dim:
            raise ValueError(f"candidates must have shape (n, {self.dim}), got {X.shape}")
        for counted in (self, self._parent) if self._parent is not None else (self,):
            if counted._n_evals + len(X) > counted._budget:
                raise BudgetExceeded(f"{len(X)} more evaluations would exceed the budget of {counted._budget} "
                                     f"({counted._n_evals} used; problem.remaining says how many are left)")  # fmt: skip
        outside = ~self.contains(X)
        if outside.any():
            first = X[outside][0]
            if not np.all(np.isfinite(first)):
                raise ValueError(f"candidate {first.tolist()} is not finite")
            raise ValueError(f"candidate {first.tolist()} lies outside the search box "
                             f"{self._bounds[0].tolist()}..{self._bounds[1].tolist()}")  # fmt: skip
        if self._criteria:
            _ = self.normalisation  # the fixed design's evaluations, made once, are not the candidates' simulation time
        start = time.perf_counter()
        result = self._assess(X)
        elapsed = time.perf_counter() - start
        _ledger.n = evaluations_in_thread() + len(X)
        self._record(X, result, elapsed)
        if self._parent is not None:  # the same candidates, counted and judged at the parent's weights
            self._parent._record(X, self._parent._scalarised(result), elapsed)
        return result

    def evaluate_vector(self, X) -> np.ndarray:
        """The (n, k) criteria of the candidates ``X`` of a multi-objective problem (``inf`` rows where unstable).

        Counted against the budget and archived like :meth:`evaluate`.
        """
        if not self._criteria:
            raise ValueError("a scalar problem has no criteria vector: build it with criteria=...")
        vector = self.evaluate_full(X).vector
        assert vector is not None
        return vector

    def _record(self, X: np.ndarray, result: Evaluation, elapsed: float) -> None:
        """Count the evaluated candidates ``X``, archive them and keep the best-so-far state."""
        self._sim_time_s += elapsed
        self._n_evals += len(X)
        if result.vector is not None and self._parent is None:
            self._archive.append((X.copy(), result.vector.copy(), result.feasible.copy()))
        if len(X):
            scalar, feasible = result.scalar, result.feasible
            self._n_feasible += int(feasible.sum())
            k = int(np.argmin(scalar))
            if scalar[k] < self._best_scalar or self._best_x is None:  # an all-unstable start still has a best candidate
                self._best_scalar, self._best_cost, self._best_x = float(scalar[k]), float(result.cost[k]), X[k].copy()
                self._best_values, self._best_feasible = result.values[k].copy(), bool(feasible[k])
            best = np.where(feasible, result.cost, np.inf)  # the best-so-far curve follows feasible costs only
            self._history.append(np.minimum.accumulate(np.concatenate([[self._last_best()], best]))[1:])

    def _assess(self, X: np.ndarray) -> Evaluation:
        """The evaluation of ``X`` on every instance, aggregated; no budget, no bookkeeping."""
        if len(self._instances) == 1:  # a nominal problem: the plain call, nothing to batch
            each = {s: [simulate(self._instances[0], X, controller=self._controller, schedule=self._schedule, scenario=s,
                                 store=s in self._stored)] for s in self._scenarios}  # fmt: skip
        else:  # a robust one: the candidates on the K instances in one engine call where the path allows
            each = {s: simulate_each(self._instances, X, controller=self._controller, schedule=self._schedule, scenario=s,
                                     store=s in self._stored) for s in self._scenarios}  # fmt: skip
        sims = [{s: each[s][k] for s in self._scenarios} for k in range(len(self._instances))]
        if self._criteria:
            first = [next(iter(by_scenario.values())) for by_scenario in sims]
            peaks = self._frequency_values(X, first, self._peaks, rows=None) if self._peaks else [{} for _ in sims]
            costs = [criteria_values(self._criteria, by_scenario, found) for by_scenario, found in zip(sims, peaks)]
        else:
            costs = [by_scenario[self._scenario].integrals[:, OBJECTIVES[self._objective]].copy() for by_scenario in sims]
        values = self._constraint_values(X, [by_scenario.get(self._scenario) for by_scenario in sims])
        m = len(self._constraints)
        if self._robust is None:
            cost, vals = costs[0], values[0]
        elif self._criteria:
            stacked_costs = np.stack(costs)  # (K, n, k)
            cost = np.column_stack([self._robust.reduce(stacked_costs[:, :, j]) for j in range(len(self._criteria))])
        else:
            cost = self._robust.reduce(np.stack(costs))
        if self._robust is not None:
            stacked = np.stack(values)  # (K, n, m)
            vals = np.column_stack([self._robust.reduce(stacked[:, :, q], c.upper) for q, c in enumerate(self._constraints)]) \
                if m else np.empty((len(X), 0))  # fmt: skip
        violation = (
            np.column_stack([c.violation(vals[:, q]) for q, c in enumerate(self._constraints)]) if m else np.empty((len(X), 0))
        )
        if self._criteria:
            return self._scalarised(Evaluation(cost=np.empty(len(X)), values=vals, violation=violation, vector=cost))
        return Evaluation(cost=cost, values=vals, violation=violation)

    def _scalarised(self, ev: Evaluation) -> Evaluation:
        """``ev`` with its cost the scalarisation of its criteria at this problem's weights."""
        assert ev.vector is not None
        cost = chebyshev(ev.vector, self._weights, self.normalisation)
        return Evaluation(cost=cost, values=ev.values, violation=ev.violation, vector=ev.vector)

    @property
    def normalisation(self) -> Normalisation:
        """The ideal and nadir estimates of the scalarisation, from the fixed design of the box (:mod:`bench.tuning.criteria`).

        The ideal and nadir bound the front of the design's stable points and,
        under constraints, the front of its feasible points too (of the denser
        design of :data:`~bench.tuning.criteria.DENSE_DESIGN_POINTS` where none
        of the first is feasible): a constraint that leaves only a corner of the
        box would otherwise put every feasible point beyond the reference point.
        (Always the denser design would reach the fronts' thin tails near the
        zero-gain corner, whose nadir scales every good front's criteria towards
        0.) Computed
        outside the budget and the archive, once per plant instance, family,
        box, criteria, scenario and constraints (once per problem for a robust
        one), and shared with the scalarised views.
        """
        if not self._criteria:
            raise ValueError("a scalar problem has no criteria to normalise")
        if self._normalisation is None:
            key = (self._criteria, self._controller, self._bounds[0].tobytes(), self._bounds[1].tobytes(), self._schedule,
                   self._scenario, self._constraints)  # fmt: skip
            known = NORMALISATIONS.setdefault(self._instance, {}) if self._robust is None else {}
            if key not in known:
                points, feasible = self._assess_design(design(*self._bounds))
                estimate = front_box(points, np.all(np.isfinite(points), axis=1))
                if self._constraints:
                    if not feasible.any():
                        points, feasible = self._assess_design(design(*self._bounds, n=DENSE_DESIGN_POINTS))
                    if feasible.any():  # feasible points are stable: their criteria are finite
                        bound = front_box(points, feasible)
                        estimate = Normalisation(np.minimum(estimate.ideal, bound.ideal),
                                                 np.maximum(estimate.nadir, bound.nadir))  # fmt: skip
                # shared: a tuner must not be able to move it
                known[key] = Normalisation(frozen_array(estimate.ideal), frozen_array(estimate.nadir))
            self._normalisation = known[key]
        return self._normalisation

    def _assess_design(self, X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The criteria of ``X`` and whether each point is feasible, without budget or bookkeeping."""
        plain = copy.copy(self)  # every scenario the criteria and the constraints need, as the candidates' evaluation
        plain._normalisation = Normalisation(np.zeros(len(self._criteria)), np.ones(len(self._criteria)))
        # in batches of the coarse design's size: the dense design at once may need a stored trajectory per point (tv_u)
        parts = [plain._assess(X[i : i + DESIGN_POINTS]) for i in range(0, len(X), DESIGN_POINTS)]
        vectors = [ev.vector for ev in parts if ev.vector is not None]
        assert len(vectors) == len(parts)
        return np.concatenate(vectors), np.concatenate([ev.feasible for ev in parts])

    def scalarised(self, weights, budget: int) -> Problem:
        """A scalar view of this multi-objective problem at ``weights``, with ``budget`` of its evaluations.

        Its :meth:`evaluate` is the scalarisation at ``weights``; every
        candidate it evaluates counts against both budgets and enters this
        problem's archive and history. It shares the normalisation.
        """
        if not self._criteria or self._parent is not None:
            raise ValueError("only a multi-objective problem has scalarised views")
        w = np.asarray(weights, dtype=float)
        if w.shape != (len(self._criteria),) or not (np.all(np.isfinite(w)) and np.all(w >= 0) and w.sum() > 0):
            raise UsageError(f"weights must be {len(self._criteria)} finite numbers >= 0, not all 0, got {weights!r}")
        if not (isinstance(budget, (int, np.integer)) and 0 < budget):
            raise UsageError(f"budget must be a positive integer, got {budget!r}")
        view = copy.copy(self)
        view._normalisation = self.normalisation
        view._weights, view._budget, view._parent = w / w.sum(), int(budget), self
        view._n_evals, view._n_feasible, view._sim_time_s = 0, 0, 0.0
        view._best_x, view._best_cost, view._best_scalar, view._best_feasible = None, math.inf, math.inf, False
        view._best_values = np.full(len(self._constraints), math.nan)
        view._history, view._archive, view._view = [], [], None
        return view

    def archive(self) -> Archive:
        """Every candidate a multi-objective problem evaluated (its scalarised views' included), in order."""
        root = self if self._parent is None else self._parent
        if not root._criteria:
            raise ValueError("a scalar problem keeps no archive")
        k = len(root._criteria)
        if not root._archive:
            return Archive(np.empty((0, self.dim)), np.empty((0, k)), np.empty(0, dtype=bool))
        return Archive(*(np.concatenate(part) for part in zip(*root._archive)))

    def front(self) -> Archive:
        """The non-dominated feasible candidates of the :meth:`archive`."""
        everything = self.archive()
        feasible = everything.subset(everything.feasible)
        return feasible.subset(non_dominated(feasible.F)) if len(feasible) else feasible

    def _constraint_values(self, X: np.ndarray, sims: list) -> list[np.ndarray]:
        """The (n, m) constraint metrics of ``X`` on each instance, given its simulation ``sims[k]``."""
        if not self._constraints:
            return [np.empty((len(X), 0)) for _ in sims]
        names = [c.metric for c in self._constraints]
        found: list[dict[str, np.ndarray]] = [{} for _ in sims]
        frequency = [n for n in names if METRICS[n].domain == "frequency"]
        if frequency:
            # margins only where the loop is stable: an unstable candidate is infeasible whatever they are
            for values, more in zip(found, self._frequency_values(X, sims, frequency, rows=[sim.stable for sim in sims])):
                values.update(more)
        timed = [n for n in names if METRICS[n].domain == "time"]
        if timed:
            for values, sim in zip(found, sims):
                values.update(time_values(sim, timed))
        return [np.column_stack([values[n] for n in names]) for values in found]

    def _frequency_values(self, X: np.ndarray, sims: list, names, rows) -> list[dict[str, np.ndarray]]:
        """The frequency metrics ``names`` of ``X`` on each instance (:func:`~bench.tuning.constraints.frequency_values_each`)."""
        # a fixed controller's simulation judges stability as the frequency analysis does on its paths without a limit
        fixed = self._controller in FIXED_FAMILIES
        stable = [sim.stable if fixed and isinstance(inst, LTIInstance) and math.isinf(inst.u_limit) else None
                  for inst, sim in zip(self._instances, sims)]  # fmt: skip
        return frequency_values_each(self._models, linear_rows(X, self._controller, self._schedule), names,
                                     self._controller, stable=stable, rows=rows)  # fmt: skip

    def _last_best(self) -> float:
        return float(self._history[-1][-1]) if self._history else math.inf

    def result(self, x=None, **extra) -> TuneResult:
        """The TuneResult of proposing ``x`` (default the best candidate evaluated so far: the best feasible one if any)."""
        x = self._best_x if x is None else np.asarray(x, dtype=float)
        if x is None:
            raise RuntimeError("nothing was evaluated: no candidate to propose")
        best = self._best_x is not None and np.array_equal(x, self._best_x)
        if best:
            feasible, values = self._best_feasible, self._best_values
        else:  # a candidate the tuner did not evaluate: judged here, outside the budget
            judged = self._assess(np.atleast_2d(x))
            feasible, values = bool(judged.feasible[0]), judged.values[0]
        return TuneResult(
            controller=Controller(self._controller, tuple(x)),
            cost=self._best_cost if best else math.nan,
            n_evals=self._n_evals,
            history=self.history,
            sim_time_s=self._sim_time_s,
            extra=extra,
            feasible=bool(feasible),
            constraint_values={str(c): float(v) for c, v in zip(self._constraints, values)},
        )


def problem_for(tuner, instance: PlantInstance, *, objective: str = "itse", budget: int = DEFAULT_BUDGET, scenario: str = "servo",
                constraints: Iterable[Constraint | str] = (), robust: Robust | None = None,
                instances: Sequence[PlantInstance] | None = None, controller: str | None = None,
                criteria: str | Iterable[str | Criterion] | None = None) -> Problem:  # fmt: skip
    """The problem a run hands ``tuner`` on ``instance``: a controller family and its search box.

    ``controller`` defaults to the tuner's own family, searched in the tuner's
    box (:meth:`~bench.model.contracts.Tuner.search_box`); any other family is
    searched in that family's default box. The one place a run, ``tunebench
    tune`` and the conformance checks build their problems.
    """
    own = controller is None or controller == tuner.controller
    return Problem(instance, objective=objective, budget=budget, bounds=tuner.search_box(instance) if own else None,
                   controller=tuner.controller if controller is None else controller, scenario=scenario, constraints=constraints,
                   robust=robust, instances=instances, criteria=criteria)  # fmt: skip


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
    """``instance`` itself, or a writable copy if its arrays are read-only.

    The engine's kernels take the plant's arrays writable: a read-only array is another numba type, and would
    compile the plant's kernel a second time.
    """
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
