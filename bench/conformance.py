"""Conformance checks that every tuner plugin must pass (in the style of scikit-learn's ``check_estimator``).

:func:`tuner_checks` yields ``(check name, callable)`` pairs for one tuner
class; ``tests/test_conformance.py`` parametrises them over every registered
tuner (built-ins, and any installed plugin), and a plugin's own test suite can
run them the same way, since this module ships with the package::

    from bench.conformance import tuner_checks

    @pytest.mark.parametrize("check", [c for _, c in tuner_checks(MyTuner)], ids=[n for n, _ in tuner_checks(MyTuner)])
    def test_my_tuner(check):
        check()

The checks tune two reference plants with a small budget: the seed paper's
``stepper`` (no delay: the classic rules say not-applicable there) and the
first-order-plus-delay plant ``e^{-s}/(1+2s)`` (every rule applies). Each
tuner-specific check uses the first of them on which the tuner returns ``ok``.
"""

from __future__ import annotations

import functools
import inspect
import logging
import math
import os
import pickle
import tempfile
from collections.abc import Callable, Iterator

import numpy as np

from bench import registry
from bench.contracts import PlantInstance, TuneResult, Tuner
from bench.lti import controllable_form
from bench.problems import BOX_TOLERANCE, Problem
from bench.tuning import run_tuner

BUDGET = 20
# per registered plant in check_every_registered_plant: small, since some plants simulate slowly
PLANT_BUDGET = 10
SEEDS = (0, 1)


def fopdt_plant() -> PlantInstance:
    """``e^{-s}/(1+2s)``: a plant with a real dead time, on a 40 s window at dt = 0.01 s."""
    A, B, C = controllable_form(np.array([1.0]), np.array([2.0, 1.0]))
    return PlantInstance(spec="conformance-fopdt", A=A, B=B, C=C, horizon=40.0, dt=0.01,
                         bounds=(np.zeros(2), np.array([5.0, 2.0])), hand_gains=(1.0, 0.5),
                         time_scale=2.0, delay=1.0)  # fmt: skip


@functools.cache
def reference_plants() -> tuple[PlantInstance, ...]:
    """The plants the checks tune: ``stepper`` (nominal) and :func:`fopdt_plant`."""
    return (registry.make_plant("stepper").instance(), fopdt_plant())


def problem_for(tuner: Tuner, inst: PlantInstance, budget: int = BUDGET) -> Problem:
    """The ITSE problem a run would hand ``tuner`` on ``inst``: its controller family and search box."""
    return Problem(inst, objective="itse", budget=budget, bounds=tuner.search_box(inst), controller=tuner.controller)


def run(tuner: Tuner, inst: PlantInstance, seed: int, budget: int = BUDGET) -> tuple[TuneResult, Problem]:
    """``run_tuner`` on a fresh problem with the generator of ``seed``."""
    problem = problem_for(tuner, inst, budget)
    return run_tuner(tuner, problem, np.random.default_rng(np.random.SeedSequence(seed))), problem


@functools.cache
def working_plant(cls: type) -> PlantInstance:
    """The first reference plant on which ``cls()`` tunes with status ``ok`` (AssertionError if none)."""
    messages = []
    for inst in reference_plants():
        result, _ = run(cls(), inst, SEEDS[0])
        if result.status == "ok":
            return inst
        messages.append(f"{inst.spec}: {result.status}: {result.message}")
    raise AssertionError(f"{cls.__name__} tunes none of the reference plants: {'; '.join(messages)}")


def same_result(a: TuneResult, b: TuneResult) -> bool:
    """Same status, controller, cost, evaluations and history (NaN equal to NaN)."""
    return (a.status == b.status and a.controller == b.controller and a.n_evals == b.n_evals
            and np.array_equal(a.history, b.history) and (a.cost == b.cost or (math.isnan(a.cost) and math.isnan(b.cost))))  # fmt: skip


# --------------------------------------------------------------------------- the checks


def check_constructs_with_defaults(cls: type) -> None:
    """Every constructor parameter is keyword-only with a default; ``cls()`` works."""
    params = list(inspect.signature(cls.__init__).parameters.values())[1:]
    for p in params:
        assert p.kind is inspect.Parameter.KEYWORD_ONLY, f"{cls.__name__}: parameter {p.name!r} must be keyword-only"
        assert p.default is not inspect.Parameter.empty, f"{cls.__name__}: parameter {p.name!r} needs a default"
    assert isinstance(cls(), Tuner)
    assert isinstance(cls.name, str) and cls.name and cls.describe(), f"{cls.__name__}: needs a name and a docstring"


def check_init_only_stores_params(cls: type) -> None:
    """``get_params()`` returns exactly the constructor's defaults, stored as given, and round-trips."""
    tuner = cls()
    sig = inspect.signature(cls.__init__)
    params = tuner.get_params()
    assert list(params) == [p for p in sig.parameters if p != "self"]
    for key, value in params.items():
        assert value is sig.parameters[key].default, f"{cls.__name__}.__init__ changed parameter {key!r}"
    public_state = {k for k in vars(tuner) if not k.startswith("_")}
    assert public_state == set(params), f"{cls.__name__}() stores {sorted(public_state - set(params))} besides its parameters"
    clone = cls(**params)
    assert clone.get_params() == params and repr(clone) == repr(tuner) == f"{cls.__name__}()"


def check_picklable(cls: type) -> None:
    """A pickled and restored tuner has the same parameters and tunes to the same result."""
    tuner = cls()
    restored = pickle.loads(pickle.dumps(tuner))
    assert type(restored) is cls and restored.get_params() == tuner.get_params()
    inst = working_plant(cls)
    assert same_result(run(restored, inst, SEEDS[0])[0], run(tuner, inst, SEEDS[0])[0])


def check_gains_finite_and_in_box(cls: type) -> None:
    """The proposed controller is of the tuner's family, finite and inside the box; its cost is its own."""
    tuner = cls()
    result, problem = run(tuner, working_plant(cls), SEEDS[0])
    assert result.status == "ok", result.message
    values = np.asarray(result.controller.values)
    lo, hi = problem.bounds
    assert result.controller.kind == tuner.controller
    slack = BOX_TOLERANCE * (hi - lo)  # the slack run_tuner allows for rounding in a box mapping
    assert np.all(np.isfinite(values)) and np.all(values >= lo - slack) and np.all(values <= hi + slack), (values, lo, hi)
    fresh = problem_for(tuner, problem.instance, budget=1)
    assert fresh.evaluate(values[None])[0] == result.cost, "the reported cost is not the proposed controller's cost"


def check_respects_budget(cls: type) -> None:
    """``n_evals <= budget`` for several budgets (tiny ones included), counted by the problem itself."""
    inst = working_plant(cls)
    for budget in (1, 7, BUDGET):
        result, problem = run(cls(), inst, SEEDS[0], budget=budget)
        assert result.status in ("ok", "not-applicable"), f"budget {budget}: {result.status}: {result.message}"
        assert result.n_evals == problem.n_evals <= budget
        assert len(result.history) == result.n_evals


def check_history_non_increasing(cls: type) -> None:
    """The best-so-far curve never increases and ends at the reported cost."""
    result, _ = run(cls(), working_plant(cls), SEEDS[0])
    assert len(result.history) >= 1 and np.all(np.diff(result.history) <= 0)
    assert result.history[-1] == result.cost, "the proposed controller must be the best evaluated"


def check_same_seed_same_result(cls: type) -> None:
    """Two runs with one seed give identical results."""
    inst = working_plant(cls)
    assert same_result(run(cls(), inst, SEEDS[1])[0], run(cls(), inst, SEEDS[1])[0])


def check_seed_changes_result(cls: type) -> None:
    """Another seed gives another result for a stochastic tuner, the same one for a deterministic tuner."""
    inst = working_plant(cls)
    a, b = (run(cls(), inst, seed)[0] for seed in SEEDS)
    if cls.stochastic:
        assert not np.array_equal(a.history, b.history), f"{cls.__name__} is stochastic but ignores its seed"
    else:
        assert same_result(a, b), f"{cls.__name__} says stochastic = False but depends on its seed"


def check_no_global_side_effects(cls: type) -> None:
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
                before = np.random.get_state()
                results.append(run(cls(), inst, SEEDS[0])[0])
                after = np.random.get_state()
                assert before[0] == after[0] and np.array_equal(before[1], after[1]) and before[2:] == after[2:], \
                    f"{cls.__name__} changed numpy's global random state"  # fmt: skip
            assert os.listdir(scratch) == [], f"{cls.__name__} wrote {os.listdir(scratch)} to the working directory"
        finally:
            os.chdir(cwd)
    assert root.handlers == handlers and root.level == level, f"{cls.__name__} reconfigured the root logger"
    assert same_result(*results), f"{cls.__name__} depends on numpy's global random state"


def check_every_registered_plant(cls: type) -> None:
    """On every registered plant's nominal model: ``ok``, or ``not-applicable`` with a reason; never ``error``."""
    for name, plant_cls in registry.plants().items():
        inst = plant_cls().instance()
        result, _ = run(cls(), inst, SEEDS[0], budget=PLANT_BUDGET)
        assert result.status in ("ok", "not-applicable"), f"on {name}: {result.status}: {result.message}"
        assert result.status == "ok" or result.message, f"on {name}: not-applicable without a reason"


CHECKS: tuple[Callable[[type], None], ...] = (
    check_constructs_with_defaults,
    check_init_only_stores_params,
    check_picklable,
    check_gains_finite_and_in_box,
    check_respects_budget,
    check_history_non_increasing,
    check_same_seed_same_result,
    check_seed_changes_result,
    check_no_global_side_effects,
    check_every_registered_plant,
)


def tuner_checks(cls: type) -> Iterator[tuple[str, Callable[[], None]]]:
    """``(name, check)`` for every conformance check of the tuner class ``cls``."""
    for check in CHECKS:
        yield check.__name__.removeprefix("check_"), functools.partial(check, cls)
