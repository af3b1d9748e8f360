"""Every registered tuner and plant (built-in or plugin) passes every conformance check of bench/tuning/conformance.py."""

import dataclasses
import subprocess
import sys
from dataclasses import dataclass

import numpy as np
import pytest

import bench
from bench import LTIInstance, Plant, Range, Tuner, check_plant, check_tuner, parametrize_with_checks, plant_checks
from bench.model import registry
from bench.tuning.conformance import (check_constructs_with_defaults, check_gains_finite_and_in_box, check_init_only_stores_params, check_no_global_side_effects,
                               check_plant_defaults, check_plant_instance_valid, check_plant_nominal_simulates,
                               check_plant_perturbed_reproducible, check_plant_spec_round_trip, check_respects_budget,
                               check_seed_changes_result, tuner_checks)  # fmt: skip
from bench.model.lti import controllable_form

CASES = [(f"{name}-{check_name}", check) for name, cls in registry.tuners().items() for check_name, check in tuner_checks(cls)]
PLANT_CASES = [
    (f"{name}-{check_name}", check) for name, cls in registry.plants().items() for check_name, check in plant_checks(cls)
]


@pytest.mark.parametrize("check", [check for _, check in CASES], ids=[case_id for case_id, _ in CASES])
def test_tuner_conformance(check):
    check()


@pytest.mark.parametrize("check", [check for _, check in PLANT_CASES], ids=[case_id for case_id, _ in PLANT_CASES])
def test_plant_conformance(check):
    check()


# --------------------------------------------------------------------------- the public API


def test_import_bench_loads_no_numerics_and_every_public_name_resolves():
    code = ("import sys, bench; heavy = [m for m in ('numpy', 'numba', 'scipy') if m in sys.modules]; "
            "from bench import Tuner, Plant, Problem, NotApplicable, check_tuner, plant_checks; print(heavy)")  # fmt: skip
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert done.stdout.strip() == "[]"
    for name in bench.__all__:
        assert getattr(bench, name) is not None
    assert bench.propose.__module__ == "bench.tuning.candidates" and bench.Problem.__module__ == "bench.tuning.problem"
    with pytest.raises(AttributeError, match="no attribute 'nope'"):
        _ = bench.nope


# --------------------------------------------------------------------------- the checks can fail


class _Sampler(Tuner):
    """A well-behaved random sampler; the faulty tuners below each break one rule."""

    name = "sampler"

    def __init__(self, *, n=5):
        self.n = n

    def draw(self, problem, rng):
        lo, hi = problem.bounds
        return rng.uniform(lo, hi, size=(min(self.n, problem.remaining), problem.dim))

    def tune(self, problem, rng):
        problem.evaluate(self.draw(problem, rng))
        return problem.result()


class UsesGlobalRNG(_Sampler):
    """Draws from numpy's global generator."""

    def draw(self, problem, rng):
        lo, hi = problem.bounds
        return lo + np.random.random_sample((min(self.n, problem.remaining), problem.dim)) * (hi - lo)


class IgnoresBudget(_Sampler):
    """Asks for a fixed batch whatever the budget (BudgetExceeded becomes an error)."""

    def draw(self, problem, rng):
        lo, hi = problem.bounds
        return rng.uniform(lo, hi, size=(self.n, problem.dim))


class WorksInInit(_Sampler):
    """Derives state in its constructor."""

    def __init__(self, *, n=5):
        self.n = n
        self.batch = 2 * n


class LeavesTheBox(_Sampler):
    """Proposes a point past the upper bound."""

    def tune(self, problem, rng):
        super().tune(problem, rng)
        return problem.result(problem.bounds[1] * 1.5)


class FailsAfterItsFirstBatches(_Sampler):
    """Batches of 20, and a fault in the third: only a budget above 40 meets it (for tests)."""

    def tune(self, problem, rng):
        for batch in range(3):
            if problem.remaining == 0:
                break
            if batch == 2:
                raise IndexError("the third batch")
            problem.evaluate(np.random.default_rng(batch).uniform(*problem.bounds, size=(min(20, problem.remaining), 2)))
        return problem.result()


class FalselyDeterministic(_Sampler):
    """Says stochastic = False but uses its generator."""

    stochastic = False


class IgnoresSeed(_Sampler):
    """Stochastic by declaration, but always samples the same points."""

    def draw(self, problem, rng):
        return super().draw(problem, np.random.default_rng(0))


class DefaultOutsideItsRange(_Sampler):
    """Its default batch size lies outside the range it declares."""

    ranges = {"n": Range(int, 1, 3)}


class StoresUnderAnotherName(_Sampler):
    """Keeps its parameter as ``_n``: ``get_params`` cannot read it back."""

    def __init__(self, *, n=5):
        self._n = n


class WithoutInit(_Sampler):
    """No constructor of its own anywhere in its bases but Tuner's: it has no parameters."""

    __init__ = object.__init__
    n = 5


class Bare(Tuner):
    """Subclasses Tuner directly and writes no constructor (its ``__init__`` is ``object.__init__``)."""

    name = "bare"

    def tune(self, problem, rng):
        problem.evaluate(rng.uniform(*problem.bounds, size=(1, problem.dim)))
        return problem.result()


@pytest.mark.parametrize("cls", [WithoutInit, Bare])
def test_a_tuner_without_init_has_no_parameters_and_passes_check_tuner(cls):
    assert cls.__init__ is object.__init__
    assert cls.parameters() == {} and cls().get_params() == {} and repr(cls()) == f"{cls.__name__}()"
    assert cls.parameters_text() == ""
    check_tuner(cls)


def test_make_tuner_takes_a_tuner_without_init_and_refuses_any_parameter_for_it(monkeypatch):
    from bench.model.errors import UsageError

    monkeypatch.setattr(registry, "lookup", lambda kind, name: Bare)
    assert registry.make_tuner("bare").get_params() == {}
    with pytest.raises(UsageError, match=r"tuner 'bare' has no parameter 'args'; valid: \(none\)"):
        registry.make_tuner("bare", args=1)


def test_check_tuner_raises_the_first_failure_naming_its_check():
    with pytest.raises(AssertionError) as caught:
        check_tuner(WorksInInit)
    assert "conformance check 'init_only_stores_params' failed for WorksInInit" in caught.value.__notes__


@parametrize_with_checks([_Sampler])
def test_parametrize_with_checks_gives_one_test_per_check(check, request):
    assert request.node.callspec.id.startswith("sampler-")
    check()


class AlwaysRaises(_Sampler):
    """Fails on every plant."""

    def tune(self, problem, rng):
        raise RuntimeError("no gains today")


class UsesPythonRandom(_Sampler):
    """Draws from Python's random module, which no check seeds."""

    def draw(self, problem, rng):
        import random

        lo, hi = problem.bounds
        return lo + np.array([[random.random() for _ in range(problem.dim)] for _ in range(self.n)]) * (hi - lo)


class ReadsGlobalRNG(_Sampler):
    """Reads numpy's global generator and puts its state back: it changes nothing, but its result depends on it."""

    def draw(self, problem, rng):
        state = np.random.get_state()
        try:
            return super().draw(problem, np.random.default_rng(np.random.randint(2**31)))
        finally:
            np.random.set_state(state)


class Nameless(Tuner):
    """A tuner that forgot its name."""

    def tune(self, problem, rng):
        return problem.result()


@pytest.mark.parametrize("faulty, name, words", [
    (Nameless, "constructs_with_defaults", "Nameless: needs a name and a docstring"),
    (UsesGlobalRNG, "no_global_side_effects", "changed numpy's global random state"),
    (ReadsGlobalRNG, "no_global_side_effects", "depends on numpy's global random state"),
    (UsesPythonRandom, "no_global_side_effects", "two runs with one seed differ"),
    (AlwaysRaises, "tunes_a_reference_plant", "RuntimeError: no gains today"),
])  # fmt: skip
def test_check_tuner_names_the_check_that_says_what_is_wrong(faulty, name, words):
    with pytest.raises(AssertionError, match=words) as caught:
        check_tuner(faulty)
    assert f"conformance check {name!r} failed for {faulty.__name__}" in caught.value.__notes__


@pytest.mark.parametrize("faulty, check", [
    (UsesGlobalRNG, check_no_global_side_effects),
    (IgnoresBudget, check_respects_budget),
    (FailsAfterItsFirstBatches, check_respects_budget),
    (WorksInInit, check_init_only_stores_params),
    (DefaultOutsideItsRange, check_constructs_with_defaults),
    (LeavesTheBox, check_gains_finite_and_in_box),
    (FalselyDeterministic, check_seed_changes_result),
    (IgnoresSeed, check_seed_changes_result),
])  # fmt: skip
def test_a_check_fails_for_a_tuner_that_breaks_its_rule(faulty, check):
    check(_Sampler)  # the well-behaved version passes
    with pytest.raises(AssertionError):
        check(faulty)


def test_a_parameter_kept_under_another_name_is_named_by_get_params():
    with pytest.raises(TypeError, match="tuner 'sampler' keeps no attribute 'n' for its constructor parameter"):
        StoresUnderAnotherName().get_params()


# --------------------------------------------------------------------------- the plant checks can fail


@dataclass(frozen=True)
class _Lag(Plant):
    """A well-behaved first-order lag K e^(-Ls)/(1+Ts), K and T perturbed by up to 10 %; the faulty plants below each break one rule."""

    name = "lag"
    ranges = {"K": Range(float, 0.0, lo_open=True), "T": Range(float, 0.0, lo_open=True), "L": Range(float, 0.0)}
    K: float = 1.0
    T: float = 2.0
    L: float = 0.5

    def draw(self, rng):
        if rng is None:
            return self.K, self.T
        return self.K * (1 + 0.1 * rng.uniform(-1, 1)), self.T * (1 + 0.1 * rng.uniform(-1, 1))

    def instance(self, rng=None, *, delay=None, dt=0.01, time_scale=None, hand_gains=(0.5, 0.3)):
        K, T = self.draw(rng)
        A, B, C = controllable_form(np.array([K]), np.array([T, 1.0]))
        return LTIInstance(spec=self.spec, A=A, B=B, C=C, horizon=20.0, dt=dt, bounds=(np.zeros(2), np.array([5.0, 2.0])),
                           hand_gains=hand_gains, time_scale=T if time_scale is None else time_scale,
                           delay=self.L if delay is None else delay)  # fmt: skip


@dataclass(frozen=True)
class DefaultOutOfRange(_Lag):
    """Its default gain lies outside its own range."""

    ranges = {**_Lag.ranges, "K": Range(float, 2.0, 3.0)}


class LosesItsSpec(_Lag):
    """Its spec string drops the changed parameters."""

    @property
    def spec(self):
        return self.name


class UnstableHandGains(_Lag):
    """Its documented hand gains destabilise the loop."""

    def instance(self, rng=None):
        return super().instance(rng, hand_gains=(-5.0, 1.0))


class UsesGlobalRandom(_Lag):
    """Perturbs with numpy's global generator."""

    def draw(self, rng):
        return super().draw(None if rng is None else np.random.default_rng(np.random.randint(2**31)))


class IgnoresItsSeed(_Lag):
    """Perturbs the same way whatever the generator."""

    def draw(self, rng):
        return super().draw(None if rng is None else np.random.default_rng(0))


class NegativeDelay(_Lag):
    """Reports a negative input delay."""

    def instance(self, rng=None):
        return super().instance(rng, delay=-0.5)


class DelayOffTheGrid(_Lag):
    """Its delay is not a whole number of samples."""

    def instance(self, rng=None):
        return super().instance(rng, dt=0.02, delay=0.51)


class NoTimeScale(_Lag):
    """Reports a zero time scale."""

    def instance(self, rng=None):
        return super().instance(rng, time_scale=0.0)


@dataclass(frozen=True, eq=False, kw_only=True)
class UncheckedInstance(LTIInstance):
    """An instance type that skips the data checks."""

    def __post_init__(self):
        pass


class SkipsTheChecks(_Lag):
    """Builds its instances with a type that does not check their data."""

    def instance(self, rng=None):
        inst = super().instance(rng)
        return UncheckedInstance(**{f.name: getattr(inst, f.name) for f in dataclasses.fields(inst)})


@pytest.mark.parametrize("faulty, check", [
    (DefaultOutOfRange, check_plant_defaults),
    (LosesItsSpec, check_plant_spec_round_trip),
    (UnstableHandGains, check_plant_nominal_simulates),
    (UsesGlobalRandom, check_plant_perturbed_reproducible),
    (IgnoresItsSeed, check_plant_perturbed_reproducible),
    (NegativeDelay, check_plant_instance_valid),
    (DelayOffTheGrid, check_plant_instance_valid),
    (NoTimeScale, check_plant_instance_valid),
    (SkipsTheChecks, check_plant_instance_valid),
], ids=lambda value: getattr(value, "__name__", None))  # fmt: skip
def test_a_plant_check_fails_for_a_plant_that_breaks_its_rule(faulty, check):
    check(_Lag)  # the well-behaved version passes
    with pytest.raises(AssertionError):
        check(faulty)


@dataclass(frozen=True)
class DividesByItsDelay(_Lag):
    """Its time scale is 1/L, and its range admits L = 0."""

    def instance(self, rng=None, **kwargs):
        return super().instance(rng, time_scale=1.0 / self.L)


def test_check_plant_tries_every_end_of_every_declared_range():
    from bench.tuning.conformance import check_plant_range_ends, range_ends

    assert list(range_ends(_Lag)) == [("L", 0.0)]  # K and T are open at 0 and unbounded above: no end to try
    check_plant_range_ends(_Lag)
    with pytest.raises(AssertionError, match=r"DividesByItsDelay\(L=0.0\), an end of its declared range: ZeroDivisionError"):
        check_plant_range_ends(DividesByItsDelay)
    with pytest.raises(AssertionError) as caught:
        check_plant(DividesByItsDelay)
    assert "conformance check 'range_ends' failed for DividesByItsDelay" in caught.value.__notes__


@dataclass(frozen=True)
class MisspeltConstraint(_Lag):
    """Its default constraint set names a metric that does not exist."""

    default_constraints = {"ms": 1.4}


@dataclass(frozen=True)
class NegativeBound(_Lag):
    """Its default constraint set has a bound of the wrong sign."""

    default_constraints = {"peak_u": -1.0}


@dataclass(frozen=True)
class StepMetricByDefault(_Lag):
    """Its default constraint set has a step metric, which a load-scenario run cannot evaluate."""

    default_constraints = {"overshoot_pct": 10.0}


@pytest.mark.parametrize("faulty, words", [
    (MisspeltConstraint, "unknown constraint metric 'ms'"),
    (NegativeBound, "peak_u"),
    (StepMetricByDefault, "the load scenario has none"),
], ids=lambda value: getattr(value, "__name__", None))  # fmt: skip
def test_check_plant_refuses_a_default_constraint_set_that_would_stop_every_run(faulty, words):
    with pytest.raises(AssertionError, match=words) as caught:
        check_plant(faulty)
    assert f"conformance check 'default_constraints' failed for {faulty.__name__}" in caught.value.__notes__
    if faulty is not StepMetricByDefault:  # its set parses: the fault is where it applies
        assert "plant 'lag': its default_constraints" in str(caught.value)


def test_a_runs_error_for_a_plants_default_constraint_set_names_the_plant(monkeypatch):
    from bench.experiment.config import parse_experiment
    from bench.model.errors import PluginError

    monkeypatch.setattr(registry, "make_plant", lambda spec: MisspeltConstraint())
    exp = parse_experiment({"name": "t", "tuners": ["random-search"], "plants": ["lag"], "seeds": 1, "budget": 4,
                            "plant_constraints": True})  # fmt: skip
    with pytest.raises(PluginError, match=r"^plant 'lag': its default_constraints \{'ms': 1.4\}: unknown constraint metric 'ms'"):
        exp.constraints_for("lag")  # the plugin's fault: a run records the plant's cases as error rows


def test_check_plant_passes_a_good_plant_and_names_the_failing_check():
    check_plant(_Lag)
    assert dataclasses.replace(_Lag(), K=2.0).spec == "lag:K=2"
    with pytest.raises(AssertionError) as caught:
        check_plant(NoTimeScale)
    assert "conformance check 'instance_valid' failed for NoTimeScale" in caught.value.__notes__
