"""Properties of the engine over random gains, unstable ones included, on every registered plant."""

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from bench import registry
from bench.engine import simulate

PLANTS = sorted(registry.plants())
gain = st.one_of(st.floats(-1e4, 1e4, allow_nan=False), st.sampled_from([0.0, np.inf, -np.inf, np.nan, 1e12]))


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
