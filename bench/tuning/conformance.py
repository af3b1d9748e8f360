"""Conformance checks that every tuner and plant plugin must pass (in the style of scikit-learn's ``check_estimator``).

:func:`tuner_checks` and :func:`plant_checks` yield ``(check name, callable)``
pairs for one class; :func:`check_tuner` and :func:`check_plant` run them all
and raise on the first failure. ``tests/test_conformance.py`` runs them over
every registered tuner and plant (built-ins, and any installed plugin), and a
plugin's own test suite can do the same in one line::

    from bench import parametrize_with_checks

    @parametrize_with_checks([MyTuner, MyPlant])
    def test_conformance(check):
        check()

The checks tune two reference plants with a small budget: the seed paper's
``stepper`` (no delay: the classic rules say not-applicable there) and the
first-order-plus-delay plant ``e^{-s}/(1+2s)`` (every rule applies). Each
tuner-specific check uses the first of them on which the tuner returns ``ok``
with its own controller family; ``check_every_family`` tunes both plants with
every family the tuner declares it can tune.
"""

from __future__ import annotations

import dataclasses
import functools
import inspect
import logging
import math
import os
import pickle
import tempfile
import warnings
from collections.abc import Callable, Iterable, Iterator
from typing import Any

import numpy as np

from bench.model import registry
from bench.model.controllers import CONTROLLER_PARAMS
from bench.model.contracts import LTIInstance, Plant, PlantInstance, Range, TuneResult, Tuner, range_problem
from bench.simulation.engine import SCENARIOS, simulate
from bench.model.errors import PluginError, UsageError
from bench.model.lti import controllable_form
from bench.model.sizes import DEFAULT_BUDGET
from bench.tuning.problem import BOX_TOLERANCE, Problem
from bench.model.spec import parse_spec
from bench.tuning.constraints import check_applicable, default_set
from bench.tuning.problem import problem_for as build_problem
from bench.tuning.run_tuner import run_tuner

BUDGET = 20
# per registered plant in check_every_registered_plant: small, since some plants simulate slowly
PLANT_BUDGET = 10
# per family and reference plant in check_every_family
FAMILY_BUDGET = 12
SEEDS = (0, 1)
# constraints that part of each reference plant's box meets (the peak of u is about kp on stepper's servo step)
FEASIBILITY_CONSTRAINTS = {"stepper": ("peak_u<=40",), "conformance-fopdt": ("Ms<=1.6",)}


def fopdt_plant() -> LTIInstance:
    """``e^{-s}/(1+2s)``: a plant with a real dead time, on a 40 s window at dt = 0.01 s."""
    A, B, C = controllable_form(np.array([1.0]), np.array([2.0, 1.0]))
    return LTIInstance(spec="conformance-fopdt", A=A, B=B, C=C, horizon=40.0, dt=0.01,
                       bounds=(np.zeros(2), np.array([5.0, 2.0])), hand_gains=(1.0, 0.5),
                       time_scale=2.0, delay=1.0)  # fmt: skip


@functools.cache
def reference_plants() -> tuple[PlantInstance, ...]:
    """The plants the checks tune: ``stepper`` (nominal) and :func:`fopdt_plant`."""
    return (registry.make_plant("stepper").instance(), fopdt_plant())


def problem_for(tuner: Tuner, inst: PlantInstance, budget: int = BUDGET, constraints=(), controller=None) -> Problem:
    """The ITSE problem a run would hand ``tuner`` on ``inst``: a controller family (default its own) and its box."""
    return build_problem(tuner, inst, objective="itse", budget=budget, constraints=constraints, controller=controller)


def run(tuner: Tuner, inst: PlantInstance, seed: int, budget: int = BUDGET, constraints=(),
        controller=None) -> tuple[TuneResult, Problem]:  # fmt: skip
    """``run_tuner`` on a fresh problem with the generator of ``seed``."""
    problem = problem_for(tuner, inst, budget, constraints, controller)
    return run_tuner(tuner, problem, np.random.default_rng(np.random.SeedSequence(seed))), problem


@functools.cache
def working_plant(cls: type[Tuner]) -> PlantInstance:
    """The first reference plant on which ``cls()`` tunes with status ``ok`` (AssertionError if none)."""
    messages = []
    for inst in reference_plants():
        result, _ = run(cls(), inst, SEEDS[0])
        if result.status == "ok":
            return inst
        messages.append(f"{inst.spec}: {result.status}: {result.message}")
    raise AssertionError(f"{cls.__name__} tunes none of the reference plants: {'; '.join(messages)}")


def global_random_state() -> bytes:
    """numpy's global random state, in a form ``==`` compares whole."""
    return pickle.dumps(np.random.get_state())


def same_result(a: TuneResult, b: TuneResult) -> bool:
    """Same status, controller, cost, evaluations and history (NaN equal to NaN)."""
    return (a.status == b.status and a.controller == b.controller and a.n_evals == b.n_evals
            and np.array_equal(a.history, b.history) and (a.cost == b.cost or (math.isnan(a.cost) and math.isnan(b.cost))))  # fmt: skip


# --------------------------------------------------------------------------- the checks


def check_constructs_with_defaults(cls: type[Tuner]) -> None:
    """A name and a docstring; every constructor parameter is keyword-only with a default; ``cls()`` works."""
    name = getattr(cls, "name", None)
    assert isinstance(name, str) and name and cls.describe(), f"{cls.__name__}: needs a name and a docstring"
    for p in cls.init_parameters().values():
        assert p.kind is inspect.Parameter.KEYWORD_ONLY, f"{cls.__name__}: parameter {p.name!r} must be keyword-only"
        assert p.default is not inspect.Parameter.empty, f"{cls.__name__}: parameter {p.name!r} needs a default"
    wrong = cls.default_problem()
    assert wrong is None, f"{cls.__name__}: {wrong} (its own ranges)"
    assert isinstance(cls(), Tuner)


def check_init_only_stores_params(cls: type[Tuner]) -> None:
    """``get_params()`` returns exactly the constructor's defaults, stored as given, and round-trips."""
    tuner = cls()
    declared = cls.init_parameters()
    params = tuner.get_params()
    assert list(params) == list(declared)
    for key, value in params.items():
        assert value is declared[key].default, f"{cls.__name__}.__init__ changed parameter {key!r}"
    public_state = {k for k in vars(tuner) if not k.startswith("_")}
    assert public_state == set(params), f"{cls.__name__}() stores {sorted(public_state - set(params))} besides its parameters"
    clone = cls(**params)
    assert clone.get_params() == params and repr(clone) == repr(tuner) == f"{cls.__name__}()"


def check_tunes_a_reference_plant(cls: type[Tuner]) -> None:
    """``cls()`` tunes one of the reference plants with status ``ok`` (the checks below run on the first it tunes)."""
    working_plant(cls)


def check_picklable(cls: type[Tuner]) -> None:
    """A pickled and restored tuner has the same parameters and tunes to the same result."""
    tuner, inst = cls(), working_plant(cls)
    restored = pickle.loads(pickle.dumps(tuner))
    assert type(restored) is cls and restored.get_params() == tuner.get_params()
    assert same_result(run(restored, inst, SEEDS[0])[0], run(tuner, inst, SEEDS[0])[0]), (
        f"{cls.__name__}: a pickled and restored copy tunes to another result"
    )


def check_gains_finite_and_in_box(cls: type[Tuner]) -> None:
    """The proposed controller is of the tuner's family, finite and inside the box; its cost is its own."""
    tuner = cls()
    result, problem = run(tuner, working_plant(cls), SEEDS[0])
    assert result.status == "ok", result.message
    assert result.controller is not None
    values = np.asarray(result.controller.values)
    lo, hi = problem.bounds
    assert result.controller.kind == tuner.controller
    slack = BOX_TOLERANCE * (hi - lo)  # the slack run_tuner allows for rounding in a box mapping
    assert np.all(np.isfinite(values)) and np.all(values >= lo - slack) and np.all(values <= hi + slack), (values, lo, hi)
    fresh = problem_for(tuner, problem.instance, budget=1)
    assert fresh.evaluate(values[None])[0] == result.cost, "the reported cost is not the proposed controller's cost"


def check_respects_budget(cls: type[Tuner]) -> None:
    """``n_evals <= budget`` for several budgets, counted by the problem itself: tiny ones, and a run's default, which
    takes a tuner through many of its batches (the other checks' budget may end within its first)."""
    inst = working_plant(cls)
    for budget in (1, 7, BUDGET, DEFAULT_BUDGET):
        result, problem = run(cls(), inst, SEEDS[0], budget=budget)
        assert result.status in ("ok", "not-applicable"), f"budget {budget}: {result.status}: {result.message}"
        assert result.n_evals == problem.n_evals <= budget
        assert len(result.history) == result.n_evals


def check_history_non_increasing(cls: type[Tuner]) -> None:
    """The best-so-far curve never increases and ends at the reported cost."""
    result, _ = run(cls(), working_plant(cls), SEEDS[0])
    assert len(result.history) >= 1 and np.all(np.diff(result.history) <= 0)
    assert result.history[-1] == result.cost, "the proposed controller must be the best evaluated"


def check_same_seed_same_result(cls: type[Tuner]) -> None:
    """Two runs with one seed give identical results."""
    inst = working_plant(cls)
    assert same_result(run(cls(), inst, SEEDS[1])[0], run(cls(), inst, SEEDS[1])[0]), (
        f"{cls.__name__}: two runs with one seed differ (randomness must come from the rng argument)"
    )


def check_seed_changes_result(cls: type[Tuner]) -> None:
    """Another seed gives another result for a stochastic tuner, the same one for a deterministic tuner."""
    inst = working_plant(cls)
    a, b = (run(cls(), inst, seed)[0] for seed in SEEDS)
    if cls.stochastic:
        assert not np.array_equal(a.history, b.history), f"{cls.__name__} is stochastic but ignores its seed"
    else:
        assert same_result(a, b), f"{cls.__name__} says stochastic = False but depends on its seed"


def check_no_global_side_effects(cls: type[Tuner]) -> None:
    """numpy's global random state, the root logger and the working directory are as they were.

    The tuner must also not *read* the global state: its result is the same
    whatever that state is.
    """
    inst = working_plant(cls)
    root = logging.getLogger()
    handlers, level = list(root.handlers), root.level
    cwd = os.getcwd()
    results = []
    with tempfile.TemporaryDirectory() as scratch:
        os.chdir(scratch)
        try:
            for global_seed in (11, 12):
                np.random.seed(global_seed)
                before = global_random_state()
                results.append(run(cls(), inst, SEEDS[0])[0])
                assert global_random_state() == before, f"{cls.__name__} changed numpy's global random state"
            assert os.listdir(scratch) == [], f"{cls.__name__} wrote {os.listdir(scratch)} to the working directory"
        finally:
            os.chdir(cwd)
    assert root.handlers == handlers and root.level == level, f"{cls.__name__} reconfigured the root logger"
    if not same_result(*results):
        np.random.seed(11)
        again = same_result(results[0], run(cls(), inst, SEEDS[0])[0])  # the same global state: the same result?
        assert not again, f"{cls.__name__} depends on numpy's global random state"
        raise AssertionError(f"{cls.__name__}: two runs with one seed differ (randomness must come from the rng "
                             "argument, not Python's random module, the clock or another generator)")  # fmt: skip


def check_feasible_when_found(cls: type[Tuner]) -> None:
    """Under constraints, a tuner that evaluated a feasible candidate proposes a feasible controller, flagged so."""
    inst = working_plant(cls)
    constraints = FEASIBILITY_CONSTRAINTS[inst.spec]
    result, problem = run(cls(), inst, SEEDS[0], constraints=constraints)
    assert result.status == "ok" and result.controller is not None, result.message
    judged = problem_for(cls(), problem.instance, budget=1, constraints=constraints).evaluate_full([result.controller.values])
    assert result.feasible == bool(judged.feasible[0]), "the result's feasible flag is not its controller's"
    if problem.n_feasible:
        assert result.feasible, (
            f"{cls.__name__} evaluated {problem.n_feasible} feasible candidate(s) but proposes an infeasible one"
        )


def check_every_registered_plant(cls: type[Tuner]) -> None:
    """On every registered plant's nominal model: ``ok``, or ``not-applicable`` with a reason; never ``error``."""
    for name, plant_cls in registry.plants().items():
        try:
            inst = plant_cls().instance()
        except Exception as exc:  # noqa: BLE001 - a broken plant plugin is its own defect, not this tuner's
            warnings.warn(f"plant {name!r} left out: its nominal instance raised {type(exc).__name__}: {exc}", stacklevel=2)
            continue
        result, _ = run(cls(), inst, SEEDS[0], budget=PLANT_BUDGET)
        assert result.status in ("ok", "not-applicable"), f"on {name}: {result.status}: {result.message}"
        assert result.status == "ok" or result.message, f"on {name}: not-applicable without a reason"


def check_every_family(cls: type[Tuner]) -> None:
    """On each controller family it tunes (:meth:`~bench.model.contracts.Tuner.tunes`), on each reference plant:
    ``ok`` with a finite controller of that family inside its box whose cost is its own, within the budget, with a
    non-increasing history, the same for the same seed; or ``not-applicable`` with a reason."""
    tuned = 0
    for family in CONTROLLER_PARAMS:
        if not cls.tunes(family):
            continue
        for inst in reference_plants():
            result, problem = run(cls(), inst, SEEDS[0], budget=FAMILY_BUDGET, controller=family)
            where = f"{family} on {inst.spec}"
            assert result.status in ("ok", "not-applicable"), f"{where}: {result.status}: {result.message}"
            if result.status == "not-applicable":
                assert result.message, f"{where}: not-applicable without a reason"
                continue
            tuned += 1
            assert result.controller is not None and result.controller.kind == family, where
            values = np.asarray(result.controller.values)
            lo, hi = problem.bounds
            slack = BOX_TOLERANCE * (hi - lo)
            assert np.all(np.isfinite(values)) and np.all(values >= lo - slack) and np.all(values <= hi + slack), where
            assert result.n_evals == problem.n_evals <= FAMILY_BUDGET and len(result.history) == result.n_evals, where
            assert np.all(result.history[1:] <= result.history[:-1]) and result.history[-1] == result.cost, where
            fresh = problem_for(cls(), inst, budget=1, controller=family)
            assert fresh.evaluate(values[None])[0] == result.cost, f"{where}: the reported cost is not the controller's"
            assert same_result(result, run(cls(), inst, SEEDS[0], budget=FAMILY_BUDGET, controller=family)[0]), where
    assert tuned, f"{cls.__name__} tunes none of its families on the reference plants"


# in this order the first failure names the fault: a tuner that tunes nothing, or draws from numpy's global
# generator, fails the check that says so before any check that compares two of its runs
CHECKS: tuple[Callable[[type], None], ...] = (
    check_constructs_with_defaults,
    check_init_only_stores_params,
    check_tunes_a_reference_plant,
    check_no_global_side_effects,
    check_same_seed_same_result,
    check_picklable,
    check_gains_finite_and_in_box,
    check_respects_budget,
    check_history_non_increasing,
    check_seed_changes_result,
    check_feasible_when_found,
    check_every_registered_plant,
    check_every_family,
)


def tuner_checks(cls: type[Tuner]) -> Iterator[tuple[str, Callable[[], None]]]:
    """``(name, check)`` for every conformance check of the tuner class ``cls``."""
    for check in CHECKS:
        yield check.__name__.removeprefix("check_"), functools.partial(check, cls)


def check_tuner(cls: type[Tuner]) -> None:
    """Run every tuner check on ``cls``; the first failure propagates, noting the check's name."""
    run_all(cls, tuner_checks(cls))


# --------------------------------------------------------------------------- plant checks


def instance_fingerprint(inst: PlantInstance) -> tuple:
    """Everything that defines ``inst`` (its data, a nonlinear model's fields) and its response to the hand gains.

    Two instances with equal fingerprints simulate alike; the response covers
    nonlinear models whose data is not plain fields.
    """
    response = simulate(inst, [inst.hand_gains]).integrals
    return data_fingerprint(inst), response.tobytes()


def data_fingerprint(value: Any) -> Any:
    """A comparable form of ``value``: arrays as bytes, dataclasses and objects field by field, scalars by repr."""
    if isinstance(value, np.ndarray):
        return value.shape, value.dtype.str, value.tobytes()
    if isinstance(value, (tuple, list)):
        return tuple(data_fingerprint(v) for v in value)
    if isinstance(value, dict):
        return tuple((k, data_fingerprint(v)) for k, v in value.items())
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return type(value).__name__, tuple((f.name, data_fingerprint(getattr(value, f.name))) for f in dataclasses.fields(value))
    if hasattr(value, "__dict__") and not callable(value):
        return type(value).__name__, data_fingerprint(vars(value))
    return repr(value)


def perturbed(plant: Plant, seed: int) -> PlantInstance:
    """The perturbed instance of ``plant`` drawn from the generator of ``seed``."""
    return plant.instance(np.random.default_rng(np.random.SeedSequence(seed)))


def check_plant_defaults(cls: type[Plant]) -> None:
    """Every spec parameter has a default inside its declared range; ``cls()`` works, with a name and a docstring."""
    assert issubclass(cls, Plant) and dataclasses.is_dataclass(cls), f"{cls.__name__} must be a dataclass subclass of Plant"
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init}
    for f in fields.values():
        assert f.default is not dataclasses.MISSING, f"{cls.__name__}: parameter {f.name!r} needs a default"
        problem = range_problem(cls.ranges, f.name, f.default)
        assert problem is None, f"{cls.__name__}: the default of {f.name!r} {problem}, got {f.default!r}"
    unknown = set(cls.ranges) - set(fields)
    assert not unknown, f"{cls.__name__}: ranges name {sorted(unknown)}, which are not parameters"
    plant = cls()
    assert isinstance(cls.name, str) and cls.name and cls.describe(), f"{cls.__name__}: needs a name and a docstring"
    assert cls.spec_shows_defaults or plant.spec == cls.name, (
        f"{cls.__name__}(): the defaults' spec is {plant.spec!r}, not {cls.name!r}"
    )


def check_plant_spec_round_trip(cls: type[Plant]) -> None:
    """``cls.from_params`` of a plant's parsed spec string rebuilds that plant, for the defaults and for each changed parameter."""
    plant = cls()
    variants = [plant]
    for key, value in plant.parameters().items():
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            continue
        changed = value + 1 if isinstance(value, int) else (2.0 * value if value else 0.5)
        try:
            variants.append(dataclasses.replace(plant, **{key: changed}))
        except ValueError:  # outside its range: try the parameter the other way
            try:
                variants.append(dataclasses.replace(plant, **{key: value - 1 if isinstance(value, int) else 0.5 * value}))
            except ValueError:
                pass
    for variant in variants:
        name, raw = parse_spec(variant.spec)
        assert name == cls.name, f"{cls.__name__}: spec {variant.spec!r} does not start with its name {cls.name!r}"
        rebuilt = cls.from_params(raw)
        assert rebuilt == variant, f"{cls.__name__}: spec {variant.spec!r} rebuilds {rebuilt!r}, not {variant!r}"
        assert rebuilt.spec == variant.spec


def check_plant_nominal_simulates(cls: type[Plant]) -> None:
    """The nominal instance carries the plant's spec, is the same every time, and its hand gains give a stable loop with finite integrals and maxima."""
    plant = cls()
    inst = plant.instance()
    assert isinstance(inst, PlantInstance), f"{cls.__name__}.instance() must return a PlantInstance, got {type(inst).__name__}"
    assert inst.spec == plant.spec, f"{cls.__name__}: instance spec {inst.spec!r} is not the plant's {plant.spec!r}"
    sim = simulate(inst, [inst.hand_gains])
    maxima = [np.nan if m is None else m[0] for m in (sim.peak_u, sim.y_max, sim.y_min)]  # None: a path without maxima
    assert bool(sim.stable[0]) and np.all(np.isfinite(sim.integrals)) and np.all(np.isfinite(maxima)), \
        f"{cls.__name__}: the hand gains {inst.hand_gains} do not give a stable loop with finite integrals and maxima"  # fmt: skip
    assert instance_fingerprint(plant.instance()) == instance_fingerprint(inst), (
        f"{cls.__name__}: the nominal instance changes from call to call"
    )


def check_plant_perturbed_reproducible(cls: type[Plant]) -> None:
    """One seed gives the same perturbed instance, another seed another one; numpy's global random state is untouched."""
    plant = cls()
    np.random.seed(13)
    before = global_random_state()
    first, again, other = (instance_fingerprint(perturbed(plant, seed)) for seed in (SEEDS[0], SEEDS[0], SEEDS[1]))
    after = global_random_state()
    assert first == again, f"{cls.__name__}: the same seed gives different perturbed instances"
    assert first != other, f"{cls.__name__}: another seed gives the same perturbed instance"
    assert first != instance_fingerprint(plant.instance()), f"{cls.__name__}: a perturbed instance equals the nominal one"
    assert after == before, f"{cls.__name__} changed numpy's global random state"


def check_plant_instance_valid(cls: type[Plant]) -> None:
    """Nominal and perturbed instances are built, and refuse bad data themselves.

    Building one checks it (a ``dt`` that is not finite, below ``horizon``, or
    does not divide the delay; a negative delay, ``time_scale`` or
    ``u_limit``); the same instance with a negative delay, a delay of half a
    sample, ``dt`` equal to the horizon or a zero ``time_scale`` must be a
    :class:`~bench.model.errors.UsageError`.
    """
    plant = cls()
    for label, build in (("nominal", plant.instance), ("perturbed", lambda: perturbed(plant, SEEDS[0]))):
        try:
            inst = build()
        except UsageError as exc:  # raised by the instance's own validation
            raise AssertionError(f"{cls.__name__}: its {label} instance is refused: {exc}") from None
        assert isinstance(inst, PlantInstance), (
            f"{cls.__name__}: its {label} instance is a {type(inst).__name__}, not a PlantInstance"
        )
        bad_data: list[dict[str, Any]] = [
            {"delay": -inst.dt},
            {"delay": inst.delay + 0.5 * inst.dt},
            {"dt": inst.horizon},
            {"time_scale": 0.0},
        ]
        for bad in bad_data:
            try:
                dataclasses.replace(inst, **bad)
            except UsageError:
                continue
            raise AssertionError(f"{cls.__name__}: its {label} instance accepts {bad} (an instance must check its data)")


def range_ends(cls: type[Plant]) -> Iterator[tuple[str, float]]:
    """``(parameter, value)`` for each closed, finite end of each declared range of ``cls`` (and 0 where admitted)."""
    for key, r in cls.ranges.items():
        if not isinstance(r, Range) or r.kind is bool:
            continue
        ends: list[float] = []
        if math.isfinite(r.lo) and not r.lo_open:
            ends.append(r.lo)
        if math.isfinite(r.hi) and not r.hi_open:
            ends.append(r.hi)
        for end in dict.fromkeys(ends + ([0.0] if r.zero else [])):
            yield key, int(end) if r.kind is int else float(end)


def check_plant_range_ends(cls: type[Plant]) -> None:
    """At each end of each declared range, the nominal and a perturbed instance build, and the hand loop's metrics
    and margins are numbers (never NaN): the ranges admit only plants that work."""
    from bench.loop.margins import margin_record
    from bench.loop.metrics import evaluate_controller
    from bench.model.contracts import Controller

    for key, value in range_ends(cls):
        where = f"{cls.__name__}({key}={value!r})"
        try:
            plant = cls(**{key: value})
            inst = plant.instance()
            controller = Controller("pi", inst.hand_gains)
            with np.errstate(all="ignore"):  # a loop at the edge may overflow on its way to being judged unstable
                record = evaluate_controller(inst, controller) | margin_record(inst, controller)
                perturbed = evaluate_controller(plant.instance(np.random.default_rng(1)), controller)
        except Exception as exc:
            raise AssertionError(f"{where}, an end of its declared range: {type(exc).__name__}: {exc}") from exc
        for metrics in (record, perturbed):
            nan = [k for k, v in metrics.items() if isinstance(v, float) and math.isnan(v)]
            assert not nan, f"{where}: the hand loop's {', '.join(nan)} NaN"
            ise = metrics["ISE"]
            assert metrics["stable"] == (isinstance(ise, float) and math.isfinite(ise)), (
                f"{where}: stable = {metrics['stable']} but ISE = {ise}"
            )


def check_plant_default_constraints(cls: type[Plant]) -> None:
    """``default_constraints`` parses (known metrics, valid bounds) and each applies to the nominal instance in
    every scenario (a frequency constraint needs an LTI model or a linearisation; a step metric, the servo step)."""
    plant = cls()
    for scenario in SCENARIOS:  # a run with plant constraints may have either
        try:
            check_applicable(default_set(plant), plant.instance(), scenario)
        except (UsageError, PluginError) as exc:
            raise AssertionError(f"{cls.__name__}: {exc}") from None


PLANT_CHECKS: tuple[Callable[[type], None], ...] = (
    check_plant_defaults,
    check_plant_spec_round_trip,
    check_plant_instance_valid,  # before the checks that simulate the instances
    check_plant_default_constraints,
    check_plant_nominal_simulates,
    check_plant_perturbed_reproducible,
    check_plant_range_ends,
)


def plant_checks(cls: type[Plant]) -> Iterator[tuple[str, Callable[[], None]]]:
    """``(name, check)`` for every conformance check of the plant class ``cls``."""
    for check in PLANT_CHECKS:
        yield check.__name__.removeprefix("check_plant_"), functools.partial(check, cls)


def check_plant(cls: type[Plant]) -> None:
    """Run every plant check on ``cls``; the first failure propagates, noting the check's name."""
    run_all(cls, plant_checks(cls))


# --------------------------------------------------------------------------- entry points


def run_all(cls: type[Tuner] | type[Plant], checks: Iterable[tuple[str, Callable[[], None]]]) -> None:
    """Run ``checks`` in order; the first exception propagates with a note naming ``cls`` and the check."""
    for name, check in checks:
        try:
            check()
        except Exception as exc:
            exc.add_note(f"conformance check {name!r} failed for {cls.__name__}")
            raise


def checks_of(cls: type[Tuner] | type[Plant]) -> Iterator[tuple[str, Callable[[], None]]]:
    """The tuner or plant checks of ``cls``, by its base class (TypeError for anything else)."""
    if isinstance(cls, type) and issubclass(cls, Tuner):
        return tuner_checks(cls)
    if isinstance(cls, type) and issubclass(cls, Plant):
        return plant_checks(cls)
    raise TypeError(f"expected a Tuner or Plant subclass, got {cls!r}")


def parametrize_with_checks(classes: Iterable[type[Tuner] | type[Plant]]):
    """A pytest mark that runs every check of each tuner or plant class as its own test, with a readable id.

    The decorated test takes one argument, ``check``, and calls it; ids read
    ``<registry name>-<check name>``.
    """
    import pytest

    cases = [(f"{cls.name}-{name}", check) for cls in classes for name, check in checks_of(cls)]
    return pytest.mark.parametrize("check", [check for _, check in cases], ids=[case_id for case_id, _ in cases])
