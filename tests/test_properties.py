"""Properties of the engine over random gains, unstable ones included, on every registered plant."""

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from bench.model import registry
from bench.simulation.engine import simulate

PLANTS = sorted(registry.plants())
huge = st.floats(0.0, 300.0).map(lambda e: 10.0**e)  # log-uniform magnitudes up to 1e300
gain = st.one_of(st.floats(-1e4, 1e4, allow_nan=False), huge, huge.map(lambda v: -v),
                 st.sampled_from([0.0, np.inf, -np.inf, np.nan, 1e12, 1e16, 1e28]))  # fmt: skip


@pytest.mark.parametrize("name", PLANTS)
@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(X=st.lists(st.tuples(gain, gain), min_size=1, max_size=6))
def test_costs_are_finite_or_inf_never_nan_and_nonnegative(name, X):
    inst = registry.plants()[name]().instance()
    for controller, rows in (("pi", np.array(X)), ("fuzzy-pi", np.hstack([np.array(X), np.ones((len(X), 2))]))):
        sim = simulate(inst, rows, controller=controller)  # warnings are errors in this suite
        assert not np.isnan(sim.integrals).any()
        assert (sim.integrals >= 0).all()
        assert np.all(np.isfinite(sim.integrals[sim.stable])) and np.all(np.isinf(sim.integrals[~sim.stable]))
        assert not sim.stable[~np.all(np.isfinite(rows), axis=1)].any()


@pytest.mark.parametrize("name", PLANTS)
@settings(max_examples=10, deadline=None)
@given(kp=st.floats(0.0, 1e3), ki=st.floats(0.0, 1e3))
def test_step_metrics_are_never_nan(name, kp, ki):
    from bench.model.contracts import Controller
    from bench.loop.metrics import evaluate_controller

    m = evaluate_controller(registry.plants()[name]().instance(), Controller("pi", (kp, ki)))
    assert not any(isinstance(v, float) and np.isnan(v) for v in m.values()), m
