"""Every registered tuner (built-in or plugin) passes every conformance check of bench/conformance.py."""

import numpy as np
import pytest

from bench import registry
from bench.contracts import Tuner
from bench.conformance import (check_gains_finite_and_in_box, check_init_only_stores_params, check_no_global_side_effects,
                               check_respects_budget, check_seed_changes_result, tuner_checks)  # fmt: skip

CASES = [(f"{name}-{check_name}", check) for name, cls in registry.tuners().items() for check_name, check in tuner_checks(cls)]


@pytest.mark.parametrize("check", [check for _, check in CASES], ids=[case_id for case_id, _ in CASES])
def test_tuner_conformance(check):
    check()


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


class FalselyDeterministic(_Sampler):
    """Says stochastic = False but uses its generator."""

    stochastic = False


class IgnoresSeed(_Sampler):
    """Stochastic by declaration, but always samples the same points."""

    def draw(self, problem, rng):
        return super().draw(problem, np.random.default_rng(0))


@pytest.mark.parametrize("faulty, check", [
    (UsesGlobalRNG, check_no_global_side_effects),
    (IgnoresBudget, check_respects_budget),
    (WorksInInit, check_init_only_stores_params),
    (LeavesTheBox, check_gains_finite_and_in_box),
    (FalselyDeterministic, check_seed_changes_result),
    (IgnoresSeed, check_seed_changes_result),
])  # fmt: skip
def test_a_check_fails_for_a_tuner_that_breaks_its_rule(faulty, check):
    check(_Sampler)  # the well-behaved version passes
    with pytest.raises(AssertionError):
        check(faulty)
