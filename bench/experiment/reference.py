"""Reference costs: the best fixed PI of a block, found by a high-budget search that no tuner takes part in.

A block is one (plant instance, objective, scenario) under the constraints of
its plant in the run and, in a run with a robust cost, the block's K perturbed
instances and their aggregate. Its reference is what the fixed-target targets
and the "gap to reference" columns are measured against, so it must not depend
on which tuners run (COCO keeps stored reference values for the same reason).
It is the best fixed PI of the problem the tuners solve: with a robust cost,
of the aggregate over the same K instances (each candidate simulated on each).
Under constraints it is the best **feasible** fixed PI:
the candidates are ranked by the tuners' Deb-ordered scalar
(:meth:`bench.tuning.problem.Problem.evaluate`), so a feasible candidate beats
every infeasible one and the zooms close in on an active constraint from its
feasible side; a block where neither the grid nor the zooms find a feasible
point has no reference (``inf``). The
procedure (version :data:`PROCEDURE_VERSION`):

1. a dense grid of ``GRID x GRID`` fixed-PI candidates over the instance's PI
   box, in one batch;
2. from the ``STARTS`` best grid minima (grid points no neighbour beats, then the
   best remaining points), ``LEVELS`` rounds of zooming: a ``ZOOM x ZOOM`` grid
   over ``+-HALF_WIDTH`` cells around each start's best point, clipped to the box.
   A round shrinks the cell by the factor ``2 HALF_WIDTH / (ZOOM - 1)`` (3/11), except where the
   best point lies on the edge of its window inside the box: there the window
   moves at the same cell size (a valley that leaves the window is followed).
   All starts of a round are one batch;
3. under constraints, a polish: COBYLA (a deterministic, derivative-free
   solver of inequality-constrained problems) from the best point, in the unit
   box, on the cost and each constraint's normalised slack, at most
   :data:`POLISH_EVALS` evaluations (:func:`polish`); the reference is the best
   feasible point it evaluated, if better. A grid zoom stalls on an active
   constraint: the feasible grid points nearest the boundary form a staircase,
   and the zoom settles on the step closest to the unconstrained optimum instead
   of moving along the boundary (on ``ah-lag:n=4`` under Ms <= 1.4, 0.26 %
   above the optimum; on ``grinding``, 10 %).

That is ``GRID**2 + STARTS * LEVELS * ZOOM**2`` = 8704 evaluations (fewer only
when fewer than ``STARTS`` grid points are stable), 21.8 times the default
budget of 400, in batched calls of :func:`bench.simulation.engine.simulate`, and
at most :data:`POLISH_EVALS` more under constraints; no random numbers. The
reference is the best fixed PI **inside the plant's PI box**: a scheduled
controller or a PID family may beat it (a rule's gains are clipped into the
box), and the report flags every tuner that does.

The reference of a multi-objective study (:mod:`bench.experiment.tradeoff`) is
the cost of the front of the feasible points of the ``GRID x GRID`` grid of
fixed PIs over the PI box, on the study's fixed normalisation of the PI family;
``kp, ki`` are the front's knee point (:func:`compute_front`).

References are cached twice: in the run folder (``references.parquet``, one row
per block) and in a user cache keyed by a digest of the instance (see
:func:`instance_key`), one JSON file per key under :func:`cache_dir`. A cache
entry that cannot be read or does not check out is recomputed.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import os
import shlex
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import NamedTuple

import numpy as np
import pandas as pd

from bench.model import atomic

from bench.experiment import provenance
from bench.model.contracts import LTIInstance, NonlinearInstance, PlantInstance
from bench.simulation.engine import simulate
from bench.model.errors import OutputError, UsageError
from bench.experiment import tradeoff
from bench.experiment.tradeoff import is_study
from bench.tuning.constraints import constraint_set
from bench.tuning.problem import INFEASIBLE_BASE, OBJECTIVES, Problem
from bench.tuning.robust import Robust

# 3: a study's normalisation under its constraints, and no reference without a feasible grid point; 2: constraint-aware
# (1 ignored the constraints)
PROCEDURE_VERSION = 3
GRID = 64
STARTS = 4
ZOOM = 12
LEVELS = 8
HALF_WIDTH = 1.5
N_EVALS = GRID**2 + STARTS * LEVELS * ZOOM**2
# the polish of a constrained reference: most evaluations, the first step and the final trust radius (unit box)
POLISH_EVALS = 200
POLISH_STEP = 0.02
POLISH_TOL = 1e-8
# COBYLA's answer may break a constraint by its own tolerance (1e-12 seen), which the tuners' rules do not forgive:
# it sees each bound tightened by this relative margin
POLISH_MARGIN = 1e-9
# a tuner's cost below reference * (1 - BEAT_TOLERANCE) beats the reference
BEAT_TOLERANCE = 1e-6
REFERENCES_FILE = "references.parquet"
CACHE_ENV = "TUNEBENCH_CACHE"
BLOCK = ("objective", "scenario", "plant", "seed")
COLUMNS = (*BLOCK, "key", "kp", "ki", "on_boundary", "cost", "n_evals", "procedure", "message")


@dataclass(frozen=True)
class Reference:
    """The result of the reference procedure on one block.

    ``kp, ki`` are NaN and ``cost`` is ``inf`` when no candidate gave a stable
    loop that meets the constraints; ``cost`` is NaN (and ``message`` says why)
    when the simulation failed.
    """

    kp: float
    ki: float
    cost: float
    n_evals: int
    message: str = ""


class Task(NamedTuple):
    """What the reference of a block is computed from (the scenario is the run's)."""

    inst: PlantInstance
    objective: str
    constraints: tuple = ()
    robust: Robust | None = None
    instances: tuple | None = None  # the K instances of a robust cost


def compute(inst: PlantInstance, objective: str = "itse", scenario: str = "servo", constraints=(),
            robust: Robust | None = None, instances=None) -> Reference:  # fmt: skip
    """The reference fixed PI of ``inst`` for ``objective`` and ``scenario`` under ``constraints`` (the module docstring).

    ``robust`` and ``instances``: a robust cost, the aggregate over those K
    instances (``inst`` then gives the PI box).

    Examples
    --------
    >>> from bench.model.registry import make_plant
    >>> inst = make_plant("ah-lag:n=4").instance()
    >>> free, constrained = compute(inst, "itse"), compute(inst, "itse", constraints=["Ms<=1.4"])
    >>> free.n_evals, round(free.cost, 4), round(constrained.cost, 4)
    (8704, 4.0523, 7.8547)
    """
    if is_study(objective):
        return compute_front(inst, objective, scenario, constraints, robust, instances)
    column = OBJECTIVES[objective]
    lo, hi = (np.asarray(b, dtype=float) for b in inst.bounds)
    judge = Problem(inst, objective=objective, scenario=scenario, budget=N_EVALS + POLISH_EVALS, constraints=constraints,
                    robust=robust, instances=instances) if constraints or robust else None  # fmt: skip

    def cost(X: np.ndarray) -> np.ndarray:
        if judge is not None:  # the tuners' (robust, Deb-ordered) scalar: below INFEASIBLE_BASE exactly where feasible
            return judge.evaluate(X)
        return simulate(inst, X, controller="pi", scenario=scenario).integrals[:, column]

    axes = [np.linspace(lo[j], hi[j], GRID) for j in range(2)]
    kp, ki = np.meshgrid(*axes, indexing="ij")
    grid = cost(np.c_[kp.ravel(), ki.ravel()]).reshape(GRID, GRID)
    n_evals = GRID**2
    starts = grid_starts(grid)
    if not starts:
        return Reference(math.nan, math.nan, math.inf, n_evals)
    centre = np.array([[axes[0][i], axes[1][j]] for i, j in starts])
    best = np.array([grid[i, j] for i, j in starts])
    h = np.tile((hi - lo) / (GRID - 1), (len(starts), 1))
    for _ in range(LEVELS):
        windows = [zoom_window(c, s, lo, hi) for c, s in zip(centre, h)]
        X = np.concatenate([w[0] for w in windows])
        c = cost(X).reshape(len(starts), ZOOM * ZOOM)
        n_evals += len(X)
        for s, (points, w_lo, w_hi) in enumerate(windows):
            k = int(np.argmin(c[s]))
            if c[s, k] < best[s]:
                best[s], centre[s] = c[s, k], points[k]
            at_edge = ((centre[s] <= w_lo) & (w_lo > lo)) | ((centre[s] >= w_hi) & (w_hi < hi))
            h[s] = np.where(at_edge, h[s], (w_hi - w_lo) / (ZOOM - 1))
    s = int(np.argmin(best))
    if not best[s] < INFEASIBLE_BASE:  # every candidate broke a constraint: no feasible PI, no target
        return Reference(math.nan, math.nan, math.inf, n_evals)
    x, value = centre[s], float(best[s])
    if judge is not None:
        if constraints:
            x, value = polish(judge, x, value)
        n_evals = judge.n_evals
    return Reference(float(x[0]), float(x[1]), value, n_evals)


def polish(judge: Problem, x0: np.ndarray, cost0: float) -> tuple[np.ndarray, float]:
    """The best feasible point (and its cost) of a COBYLA run from the feasible ``x0`` on ``judge``'s constraints.

    COBYLA sees the cost (``inf``: a large number) and each constraint's slack
    normalised by its bound, less :data:`POLISH_MARGIN` (NaN or infinite: a
    large violation), in the unit box; every point it asks for is judged by
    ``judge``, and only a point that is feasible there counts, so the result is
    feasible by the tuners' rules.
    """
    import scipy.optimize

    lo, hi = (np.asarray(b, dtype=float) for b in judge.bounds)
    best_x, best_cost = np.asarray(x0, dtype=float), float(cost0)
    seen: dict[bytes, tuple[float, np.ndarray]] = {}

    def judged(u: np.ndarray) -> tuple[float, np.ndarray]:
        nonlocal best_x, best_cost
        x = np.clip(lo + u * (hi - lo), lo, hi)
        key = x.tobytes()
        if key not in seen:  # COBYLA asks for the cost and the constraints of each point separately
            if judge.remaining == 0:
                return 1e300, np.full(len(judge.constraints), -1e3)
            ev = judge.evaluate_full(x[None])
            cost = float(ev.cost[0])
            if ev.feasible[0] and cost < best_cost:
                best_x, best_cost = x, cost
            with np.errstate(over="ignore"):  # a bound such as Mks <= 1e-310 overflows the quotient: capped below
                slack = np.array([-c.excess(v) / abs(c.bound) - POLISH_MARGIN for c, v in zip(judge.constraints, ev.values[0])])
            seen[key] = (cost if math.isfinite(cost) else 1e300, np.nan_to_num(slack, nan=-1e3, posinf=1e3, neginf=-1e3))
        return seen[key]

    scipy.optimize.minimize(lambda u: judged(u)[0], (best_x - lo) / (hi - lo), method="COBYLA",
                            constraints=[{"type": "ineq", "fun": lambda u: judged(u)[1]}],
                            bounds=scipy.optimize.Bounds(np.zeros(2), np.ones(2)),
                            options={"rhobeg": POLISH_STEP, "tol": POLISH_TOL, "maxiter": POLISH_EVALS})  # fmt: skip
    return best_x, best_cost


def compute_front(inst: PlantInstance, study: str, scenario: str = "servo", constraints=(), robust: Robust | None = None,
                  instances=None) -> Reference:  # fmt: skip
    """The reference of a multi-objective study: the cost of the front of the feasible fixed PIs of a ``GRID x GRID`` grid.

    The cost is :func:`~bench.experiment.tradeoff.front_cost` on the fixed
    normalisation of (instance, criteria, pi, constraints); ``kp, ki`` the
    front's knee. When no grid point is stable and feasible the block has no
    reference, as a scalar one: NaN gains, cost ``inf``. No random numbers. With
    a robust cost, every criterion is the aggregate over ``instances``, as the
    tuners' are.
    """
    lo, hi = (np.asarray(b, dtype=float) for b in inst.bounds)
    kp, ki = np.meshgrid(*(np.linspace(lo[j], hi[j], GRID) for j in range(2)), indexing="ij")
    X = np.c_[kp.ravel(), ki.ravel()]
    problem = Problem(inst, criteria=study, budget=len(X), scenario=scenario, constraints=constraints, robust=robust,
                      instances=instances)  # fmt: skip
    problem.evaluate_vector(X)
    front = problem.front()
    if not len(front):
        return Reference(math.nan, math.nan, math.inf, len(X))
    scale = tradeoff.fixed_normalisation(inst, study, "pi", scenario=scenario, robust=robust, instances=instances,
                                         constraints=constraints)  # fmt: skip
    knee = tradeoff.knee(front, scale)
    gains = front.X[knee]
    return Reference(float(gains[0]), float(gains[1]), tradeoff.front_cost(front.F, scale)[1], len(X))


def grid_starts(grid: np.ndarray, n: int = STARTS) -> list[tuple[int, int]]:
    """Indices of the ``n`` best finite grid minima (no 8-neighbour lower), then the best other finite points."""
    padded = np.pad(grid, 1, constant_values=np.inf)
    neighbours = np.min([padded[1 + di:padded.shape[0] - 1 + di, 1 + dj:padded.shape[1] - 1 + dj]
                         for di in (-1, 0, 1) for dj in (-1, 0, 1) if (di, dj) != (0, 0)], axis=0)  # fmt: skip
    finite = np.isfinite(grid)
    order = np.lexsort((np.arange(grid.size), grid.ravel()))  # by cost, ties by position: deterministic
    minima = [k for k in order if finite.flat[k] and grid.flat[k] <= neighbours.flat[k]]
    chosen = set(minima)
    rest = [k for k in order if finite.flat[k] and k not in chosen]
    return [(int(i), int(j)) for i, j in (np.unravel_index(k, grid.shape) for k in (minima + rest)[:n])]


def zoom_window(centre: np.ndarray, h: np.ndarray, lo: np.ndarray, hi: np.ndarray):
    """``ZOOM x ZOOM`` candidates over ``centre +- HALF_WIDTH h``, clipped to the box; returns ``(points, w_lo, w_hi)``."""
    w_lo = np.maximum(lo, centre - HALF_WIDTH * h)
    w_hi = np.minimum(hi, centre + HALF_WIDTH * h)
    a, b = np.meshgrid(np.linspace(w_lo[0], w_hi[0], ZOOM), np.linspace(w_lo[1], w_hi[1], ZOOM), indexing="ij")
    return np.c_[a.ravel(), b.ravel()], w_lo, w_hi


# --------------------------------------------------------------------------- the instance key


def instance_key(inst: PlantInstance, objective: str, scenario: str, constraints=(), robust: Robust | None = None,
                 instances=None) -> str | None:  # fmt: skip
    """A digest of everything the reference depends on, or None when the instance cannot be keyed.

    It covers the matrices, delay, horizon, dt, PI box and actuator limit (or the
    fields of a nonlinear model, which must be a dataclass), the objective, the
    scenario, the constraints (in any order), a robust cost's aggregate and each
    of its K instances (in order), the procedure version and the source of the
    code that simulates (so a changed kernel never serves a stale reference).
    The spec string is not part of it: two specs that build the same model share
    their reference.
    """
    parts = {"procedure": PROCEDURE_VERSION, "objective": objective, "scenario": scenario, "code": code_digest(inst),
             "instance": model_parts(inst)}  # fmt: skip
    if constraints:  # the constraint code (frequency peaks, margins) is part of what the reference depends on then
        parts["constraints"] = sorted([c.metric, c.bound] for c in constraint_set(constraints))
        parts["constraint_code"] = files_digest(m.__file__ for m in constraint_modules())
    if is_study(objective):  # the criteria, the design of the normalisation and the cost are code of their own
        parts["front_code"] = files_digest(m.__file__ for m in front_modules())
    if robust is not None:
        drawn = [model_parts(i) for i in instances or ()]
        if None in drawn:
            return None
        parts["robust"] = {"aggregate": robust.aggregate, "instances": drawn,
                           "code": files_digest(sys.modules[c.__module__].__file__ for c in (Robust, Problem))}  # fmt: skip
    if parts["instance"] is None:
        return None
    h = hashlib.sha256()
    _feed(h, parts)
    return h.hexdigest()[:32]


def model_parts(inst: PlantInstance) -> dict | None:
    """What an instance's simulation depends on, for :func:`instance_key`; None for a model that cannot be keyed."""
    parts = {"horizon": inst.horizon, "dt": inst.dt, "delay": inst.delay, "u_limit": inst.u_limit, "bounds": list(inst.bounds)}
    if isinstance(inst, LTIInstance):
        return parts | {"A": inst.A, "B": inst.B, "C": inst.C}
    if isinstance(inst, NonlinearInstance) and dataclasses.is_dataclass(inst.model):
        return parts | {"nonlinear": inst.model}
    return None


def _feed(h, value) -> None:
    """Feed a canonical, type-tagged encoding of ``value`` to the hash ``h``."""
    if value is None or isinstance(value, (bool, int, str)):
        h.update(f"{type(value).__name__}:{value!r};".encode())
    elif isinstance(value, (float, np.floating)):
        h.update(f"f:{float(value).hex()};".encode())
    elif isinstance(value, (np.ndarray, np.integer, np.bool_)):
        a = np.ascontiguousarray(value)
        h.update(f"a:{a.dtype.str}:{a.shape};".encode())
        h.update(a.tobytes())
    elif isinstance(value, (list, tuple)):
        h.update(f"l:{len(value)};".encode())
        for v in value:
            _feed(h, v)
    elif isinstance(value, dict):
        h.update(f"d:{len(value)};".encode())
        for k in sorted(value):
            _feed(h, k)
            _feed(h, value[k])
    elif callable(value) and hasattr(value, "py_func"):  # a plant's compiled function: its source is in code_digest
        h.update(f"fn:{value.py_func.__module__}.{value.py_func.__qualname__};".encode())
    elif dataclasses.is_dataclass(value):
        h.update(f"c:{type(value).__module__}.{type(value).__qualname__};".encode())
        _feed(h, {f.name: getattr(value, f.name) for f in dataclasses.fields(value) if not f.name.startswith("_")})
    else:
        raise TypeError(f"cannot key a {type(value).__name__}")


def constraint_modules() -> list:
    """The modules a constrained reference depends on beyond the engine: the constraints, peaks, margins and problem."""
    import bench.loop.margins
    import bench.loop.sensitivity
    import bench.tuning.constraints
    import bench.tuning.problem

    return [bench.tuning.constraints, bench.loop.sensitivity, bench.loop.margins, bench.tuning.problem]


def front_modules() -> list:
    """The modules a study's reference depends on beyond the engine: criteria, problem, dominance, pareto, tradeoff,
    and the peaks (a criterion may be Ms, Mt or Mks, constrained or not)."""
    import bench.experiment.pareto
    import bench.loop.sensitivity
    import bench.tuning.criteria
    import bench.tuning.dominance
    import bench.tuning.problem

    return [bench.tuning.criteria, bench.tuning.problem, bench.tuning.dominance, bench.experiment.pareto, tradeoff,
            bench.loop.sensitivity]  # fmt: skip


def code_digest(inst: PlantInstance) -> str:
    """Digest of the engine's source and, for a nonlinear plant, the source of its model's and its functions' modules."""
    import bench.simulation.engine

    files = [bench.simulation.engine.__file__]
    if isinstance(inst, NonlinearInstance):
        functions = (getattr(inst.model, name, None) for name in ("output", "update", "rate"))
        modules = {type(inst.model).__module__, *(getattr(f, "py_func", f).__module__ for f in functions if f is not None)}
        files += sorted(f for f in (getattr(sys.modules.get(m), "__file__", None) for m in modules) if f)
    return files_digest(files)


def files_digest(paths) -> str:
    """SHA-256 of the concatenated contents of the files ``paths``, in order."""
    return hashlib.sha256(b"".join(Path(p).read_bytes() for p in paths)).hexdigest()


# --------------------------------------------------------------------------- the user cache


def cache_dir() -> Path:
    """``$TUNEBENCH_CACHE``, else ``$XDG_CACHE_HOME/tunebench``, else ``~/.cache/tunebench``."""
    if os.environ.get(CACHE_ENV):
        return Path(os.environ[CACHE_ENV])
    base = os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache"
    return Path(base) / "tunebench"


def cache_path(key: str) -> Path:
    """The user-cache file of a key."""
    return cache_dir() / "references" / f"{key}.json"


def read_cached(key: str | None) -> Reference | None:
    """The cached reference of ``key``; None when absent, unreadable or not a valid entry."""
    if key is None:
        return None
    try:
        entry = json.loads(cache_path(key).read_text())
        if entry["key"] != key or entry["procedure"] != PROCEDURE_VERSION:
            return None
        ref = Reference(float(entry["kp"]), float(entry["ki"]), float(entry["cost"]), int(entry["n_evals"]))
    except (OSError, ValueError, KeyError, TypeError):
        return None
    return ref if valid(ref) else None


def valid(ref: Reference) -> bool:
    """True for a result the procedure can return: a finite PI with a cost >= 0, or no stable, feasible point (cost inf)."""
    if ref.n_evals <= 0 or ref.message:
        return False
    if math.isinf(ref.cost):
        return ref.cost > 0
    return math.isfinite(ref.kp) and math.isfinite(ref.ki) and math.isfinite(ref.cost) and ref.cost >= 0


def write_cached(key: str | None, ref: Reference) -> None:
    """Store a reference in the user cache, atomically; a cache that cannot be written is skipped."""
    if key is None or not valid(ref):
        return
    path = cache_path(key)
    entry = {"key": key, "procedure": PROCEDURE_VERSION, **dataclasses.asdict(ref)}
    entry.pop("message")
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        atomic.write_text(path, json.dumps(entry))
    except (OSError, OutputError):
        pass


def reference_for(inst: PlantInstance, objective: str = "itse", scenario: str = "servo",
                  constraints=()) -> tuple[Reference, bool]:  # fmt: skip
    """The reference of a block from the user cache, or computed and cached; returns ``(reference, from_cache)``."""
    key = instance_key(inst, objective, scenario, constraints)
    ref = read_cached(key)
    if ref is not None:
        return ref, True
    ref = compute(inst, objective, scenario, constraints)
    write_cached(key, ref)
    return ref, False


def safe_compute(task: Task, scenario: str) -> Reference:
    """:func:`compute` of a block's task that turns an exception into a reference with a NaN cost and the message."""
    try:
        return compute(task.inst, task.objective, scenario, task.constraints, task.robust, task.instances)
    except Exception as exc:  # noqa: BLE001 - a plant that cannot be simulated leaves its blocks without a target
        return Reference(math.nan, math.nan, math.nan, 0, f"{type(exc).__name__}: {exc}")


# --------------------------------------------------------------------------- the references of a run


def run_references(exp, out: Path, computed: dict[str, Reference] | None = None) -> pd.DataFrame:
    """Reference of every block of a resolved experiment, written to ``out/references.parquet``.

    Rows already in the run folder with the same key are kept (a resumed run
    reuses them), then ``computed`` (slot -> reference, those a run computed
    beside its cases: see :func:`missing`), then the user cache is asked; the
    rest are computed once per distinct instance key on a local pool of
    ``exp.n_jobs`` workers (:func:`bench.experiment.execution.run_local`), each in
    a supervised child within its time limit, as a run's case pool computes them
    (so a Dask run and a merge find the references a local run finds).
    ``on_boundary``: the reference gains lie on a face of the box (as the
    runner's column of the same name), so the box, not the plant, sets them.
    """
    from bench.experiment import execution
    from bench.experiment.runner import on_boundary

    blocks, instances, known = _plan(exp, out)
    known.update(computed or {})
    todo = [(slot, task) for slot, task in instances.items() if slot not in known]
    if todo:  # each cached as it arrives: an interrupted run keeps what it finished
        n_jobs = execution.local_jobs(max(1, min(exp.n_jobs, len(todo))), quiet=True)
        try:
            known.update(execution.run_local([], exp, out, n_jobs, lambda: None, todo))
        finally:
            execution.close_case_server()  # the one of this process (one job)

    rows = []
    for b in blocks:
        ref = known[b["slot"]]
        rows.append({**{k: b[k] for k in BLOCK}, "key": b["key"] or "", **dataclasses.asdict(ref),
                     "on_boundary": b["bounds"] is not None and on_boundary(np.array([ref.kp, ref.ki]), b["bounds"]),
                     "procedure": PROCEDURE_VERSION})  # fmt: skip
    table = pd.DataFrame(rows, columns=list(COLUMNS)).astype({"seed": "int64", "n_evals": "int64", "procedure": "int64"})
    provenance.to_parquet(table, out / REFERENCES_FILE)
    return table


def missing(exp, out: Path) -> list[tuple[str, Task]]:
    """``(slot, task)`` of each reference that neither the run folder nor the user cache holds.

    A run computes these beside its cases and hands them to :func:`run_references`
    (store each with :func:`store_computed` as it arrives).
    """
    _, instances, known = _plan(exp, out)
    return [(slot, task) for slot, task in instances.items() if slot not in known]


def store_computed(slot: str, ref: Reference) -> None:
    """Put a reference computed for ``slot`` in the user cache (an unkeyed slot is not cached)."""
    write_cached(None if slot.startswith("unkeyed:") else slot, ref)


def _plan(exp, out: Path):
    """The blocks of ``exp``, one :class:`Task` per distinct slot, and the references already known."""
    blocks: list[dict] = []
    instances: dict[str, Task] = {}
    robust = exp.robust_cost()
    draws = {(plant, seed): _draw(exp, plant, seed) for plant in exp.plants for seed in exp.seed_numbers()}
    known: dict[str, Reference] = {}
    for objective in exp.objective_names:
        for plant in exp.plants:
            for seed in exp.seed_numbers():
                if isinstance(draws[plant, seed], Reference):  # the plant raised: the block has no target
                    slot = f"failed:{len(blocks)}"
                    known[slot] = draws[plant, seed]
                    blocks.append({"objective": objective, "scenario": exp.scenario, "plant": plant, "seed": seed,
                                   "key": None, "slot": slot, "bounds": None})  # fmt: skip
                    continue
                inst, drawn, constraints = draws[plant, seed]
                key = instance_key(inst, objective, exp.scenario, constraints, robust, drawn)
                slot = key or f"unkeyed:{len(blocks)}"  # an instance without a key is computed on its own
                instances.setdefault(slot, Task(inst, objective, tuple(constraints), robust,
                                                None if drawn is None else tuple(drawn)))  # fmt: skip
                blocks.append({"objective": objective, "scenario": exp.scenario, "plant": plant, "seed": seed, "key": key,
                               "slot": slot, "bounds": inst.bounds})  # fmt: skip
    stored = load_references(out)
    if stored is not None:
        for row in stored.itertuples(index=False):
            ref = Reference(float(row.kp), float(row.ki), float(row.cost), int(row.n_evals), str(row.message))
            if isinstance(row.key, str) and row.key and row.procedure == PROCEDURE_VERSION and valid(ref):
                known[row.key] = ref
    for slot in instances:
        if slot not in known and (cached := read_cached(slot if not slot.startswith("unkeyed:") else None)) is not None:
            known[slot] = cached
    return blocks, instances, known


def _draw(exp, plant: str, seed: int):
    """``(instance, robust instances, constraints)`` of a block; a reference with a NaN cost and the message when the
    plant raises (in its instance or its default constraint set)."""
    try:
        return exp.block_instance(plant, seed), exp.robust_instances(plant, seed), exp.constraints_for(plant)
    except Exception as exc:  # noqa: BLE001 - a plant plugin's fault: its cases record it as their error rows
        return Reference(math.nan, math.nan, math.nan, 0, f"{type(exc).__name__}: {exc}")


def load_references(folder: Path, *, strict: bool = False, runs: pd.DataFrame | None = None) -> pd.DataFrame | None:
    """``references.parquet`` of a run folder; None when it is absent or unreadable (a run computes it again).

    ``strict`` (the report): a file that is there but unreadable is a one-line UsageError naming it, not "no
    references", and so is one whose blocks are not those of ``runs`` (another run's table, or a part of one).
    """
    path = Path(folder) / REFERENCES_FILE
    if not path.is_file():
        return None
    try:
        table = pd.read_parquet(path)
        problem = None if set(COLUMNS) <= set(table.columns) else "not a tunebench table of references"
    except Exception as exc:  # noqa: BLE001 - a damaged file is recomputed, never trusted
        problem = f"unreadable ({str(exc).splitlines()[0] if str(exc) else type(exc).__name__})"
    if problem is None and runs is not None:
        held, wanted = (set(t[list(BLOCK)].itertuples(index=False, name=None)) for t in (table, runs))
        if held != wanted or len(table) != len(held):
            problem = f"its {len(table)} rows are not the references of the run's {len(wanted)} blocks"
    if problem is None:
        return table
    if strict:
        raise UsageError(
            f"{path}: {problem}; `tunebench run --resume {shlex.quote(str(path.parent))}` computes the references again"
        )
    return None
