"""simulate_instances and simulate_each: n candidates on K perturbed plant instances in one call, equal to K separate simulate calls."""

import numpy as np
import pytest

from bench.simulation import engine
from bench.loop import sensitivity
from bench.loop.fuzzy import default_scaling
from bench.model.registry import make_plant
from tests.conftest import lti_instance

FIELDS = ("integrals", "stable", "representable", *engine.MAXIMA)


def separate(insts, X, **kw):
    """The K simulate calls, stacked as simulate_instances stacks them."""
    return engine.InstanceSimulations.stacked([engine.simulate(inst, X, **kw) for inst in insts])


def assert_same(got, want):
    for name in FIELDS:
        np.testing.assert_array_equal(getattr(got, name), getattr(want, name), err_msg=name)


def perturbed(spec, K=5):
    plant = make_plant(spec)
    return [plant.instance(np.random.default_rng(seed)) for seed in range(K)]


def candidates(inst, n, seed=2):
    X = np.asarray(inst.hand_gains, float) * np.random.default_rng(seed).uniform(0.3, 2.5, size=(n, 2))
    X[1] *= -1.0
    X[2, 1] = np.nan
    return X


@pytest.mark.parametrize(("spec", "n"), [("stepper", engine.EXACT_BLOCK + 3), ("ah-lag:n=4", 12), ("ah-osc:w0=2", 3),
                                         ("ah-fotd:T=1", engine.BLOCK + 2), ("ah-sotd:T=1", 4)])  # fmt: skip
@pytest.mark.parametrize("scenario", ["servo", "load"])
def test_equals_separate_calls_bit_for_bit_on_the_exact_and_delay_paths(spec, n, scenario):
    insts = perturbed(spec)
    X = candidates(insts[0], n)
    kw = {"horizon": insts[0].horizon / 2, "scenario": scenario}
    got = engine.simulate_instances(insts, X, **kw)
    assert got.integrals.shape == (len(insts), n, 4) and got.peak_u.shape == (len(insts), n)
    assert_same(got, separate(insts, X, **kw))
    assert 0 < got.stable.sum() < got.stable.size
    both = got.stable[0] & got.stable[1]
    assert not np.array_equal(got.integrals[0, both], got.integrals[1, both])  # the instances differ
    # the instances kernel calls the delay kernel with a runtime store flag, as one simulation does: one compilation
    assert all(str(sig[11]) == "bool" for sig in engine._delay_kernel.signatures)


@pytest.mark.parametrize(("spec", "controller"), [("stepper", "fuzzy-pi"), ("grinding", "pi")])
def test_other_paths_run_one_call_per_instance_with_the_same_results(spec, controller):
    insts = perturbed(spec, K=3)
    X = candidates(insts[0], 5)
    if controller == "fuzzy-pi":
        X = np.hstack([X, np.tile(default_scaling(insts[0]), (len(X), 1))])
    kw = {"controller": controller, "horizon": insts[0].horizon / 8}
    assert_same(engine.simulate_instances(insts, X, **kw), separate(insts, X, **kw))


def test_instances_on_different_paths_or_sizes_are_simulated_each_on_its_own():
    insts = [lti_instance([1.0], [1.0, 2.0, 1.0]), lti_instance([1.0], [1.0, 2.0, 1.0], delay=0.05),
             lti_instance([1.0], [1.0, 3.0, 3.0, 1.0])]  # fmt: skip
    X = np.array([[1.0, 0.5], [3.0, 2.0], [-2.0, 1.0]])
    assert_same(engine.simulate_instances(insts, X), separate(insts, X))


def test_bad_arguments_are_refused():
    insts = perturbed("ah-lag:n=4", K=2)
    with pytest.raises(ValueError, match="at least one"):
        engine.simulate_instances([], [[1.0, 1.0]])
    with pytest.raises(ValueError, match="rows of 2 values"):
        engine.simulate_instances(insts, [[1.0, 1.0, 1.0]])
    with pytest.raises(ValueError, match="unknown scenario"):
        engine.simulate_instances(insts, [[1.0, 1.0]], scenario="ramp")


def test_simulate_each_stores_trajectories_as_separate_calls_do():
    insts = perturbed("ah-lag:n=4", K=3)
    X = candidates(insts[0], 4)
    with pytest.raises(ValueError, match="keeps no trajectory"):  # its stacked fields would drop them unseen
        engine.simulate_instances(insts, X, store=True)
    for got, want in zip(engine.simulate_each(insts, X, store=True), [engine.simulate(i, X, store=True) for i in insts]):
        np.testing.assert_array_equal(got.y, want.y)
        np.testing.assert_array_equal(got.integrals, want.integrals)


@pytest.mark.parametrize("spec", ["ah-lag:n=4", "ah-fotd:T=1"])  # the exact and the delay path
def test_a_robust_problem_simulates_its_instances_in_one_engine_call_per_scenario(monkeypatch, spec):
    from bench.tuning import problem as problem_module
    from bench.tuning.robust import Robust

    calls = {"each": 0, "single": 0, "engine": 0}
    each, single, engine_single = problem_module.simulate_each, problem_module.simulate, engine.simulate

    def counted_each(*args, **kwargs):
        calls["each"] += 1
        return each(*args, **kwargs)

    def counted_single(*args, **kwargs):
        calls["single"] += 1
        return single(*args, **kwargs)

    def counted_engine(*args, **kwargs):  # simulate_each's fallback: one simulate per instance
        calls["engine"] += 1
        return engine_single(*args, **kwargs)

    monkeypatch.setattr(problem_module, "simulate_each", counted_each)
    monkeypatch.setattr(problem_module, "simulate", counted_single)
    monkeypatch.setattr(engine, "simulate", counted_engine)
    kernel = sensitivity._peaks_instances_kernel

    def counted_kernel(*args):  # the peaks of every instance: one call
        calls["peaks"] = calls.get("peaks", 0) + 1
        return kernel(*args)

    monkeypatch.setattr(sensitivity, "_peaks_instances_kernel", counted_kernel)
    insts = perturbed(spec, K=4)
    p = problem_module.Problem(insts[0], budget=10, constraints=["Ms<=1.4"], robust=Robust(4, "max"), instances=insts)
    X = np.asarray(insts[0].hand_gains, float) * np.array([[1.0, 1.0], [0.5, 0.7]])
    robust = p.evaluate_full(X)
    assert calls == {"each": 1, "single": 0, "engine": 0, "peaks": 1}  # one engine call and one peaks call for the K
    nominal = [problem_module.Problem(inst, budget=10, constraints=["Ms<=1.4"]).evaluate_full(X) for inst in insts]
    # the worst case is that of K nominal problems
    np.testing.assert_array_equal(robust.cost, np.max([n.cost for n in nominal], axis=0))
    np.testing.assert_array_equal(robust.values, np.max([n.values for n in nominal], axis=0))
    assert np.isfinite(robust.values).all()
