"""The running maxima of every kernel path (peak |u|, max y, min y) against the stored trajectories and python-control."""

import control
import numpy as np
import pytest

from bench.simulation import engine
from bench.loop.fuzzy import default_scaling
from bench.model.registry import make_plant
from tests.conftest import lti_instance


def candidates(inst, controller, n, seed=5):
    """``n`` candidates around the hand gains, two of them negated (unstable on these plants), one not finite."""
    X = np.asarray(inst.hand_gains, float) * np.random.default_rng(seed).uniform(0.3, 1.5, size=(n, 2))
    X[1:3] *= -1.0
    X[3, 0] = np.nan
    if controller == "fuzzy-pi":
        X = np.hstack([X, np.tile(default_scaling(inst), (n, 1))])
    return X


def assert_maxima_of_stored(sim, stored):
    """The maxima equal those of the stored trajectories where stable; ``inf, inf, -inf`` where not."""
    st = stored.stable
    np.testing.assert_array_equal(sim.stable, st)
    for name in engine.MAXIMA:
        np.testing.assert_array_equal(getattr(sim, name), getattr(stored, name))  # another loop order, same arithmetic
    np.testing.assert_array_equal(sim.peak_u[st], np.max(np.abs(stored.u[st]), axis=1))
    np.testing.assert_array_equal(sim.y_max[st], np.max(stored.y[st], axis=1))
    np.testing.assert_array_equal(sim.y_min[st], np.min(stored.y[st], axis=1))
    assert np.all(sim.peak_u[~st] == np.inf) and np.all(sim.y_max[~st] == np.inf) and np.all(sim.y_min[~st] == -np.inf)


@pytest.mark.parametrize(
    ("plant", "controller", "n"),
    [("stepper", "pi", engine.EXACT_BLOCK + engine.SIMD_WIDTH - 1),  # exact: the flat block, then a narrow one
     ("ah-lag:n=4", "pi", 2 * engine.SIMD_WIDTH + 3),  # exact: one pass per operation (five states), narrow
     ("ah-lag:n=4", "pi", 5), ("ah-fotd:T=1", "pi", engine.BLOCK + 3),  # delay
     ("stepper", "fuzzy-pi", 9), ("ah-fotd:T=1", "fuzzy-pi", 5)],  # sampled, without and with a delay
)  # fmt: skip
@pytest.mark.parametrize("scenario", ["servo", "load"])
def test_maxima_are_those_of_the_stored_trajectories(plant, controller, n, scenario):
    inst = make_plant(plant).instance()
    X = candidates(inst, controller, n)
    kw = {"controller": controller, "horizon": inst.horizon / 4, "scenario": scenario}
    sim, stored = engine.simulate(inst, X, **kw), engine.simulate(inst, X, store=True, **kw)
    assert 0 < stored.stable.sum() < n
    assert_maxima_of_stored(sim, stored)


@pytest.mark.parametrize("digital", [False, True])
def test_maxima_on_the_sampled_path_with_an_actuator_limit(digital):
    inst = lti_instance([1.0], [1.0, 2.0, 1.0], u_limit=1.5)
    X = np.array([[8.0, 6.0], [0.5, 0.4], [-5.0, 1.0], [30.0, 40.0]])
    kw = {"schedule": None, "n_samples": 5001, "dt": inst.dt, "r": 1.0, "d": 0.0, "digital": digital}
    sim, stored = engine.simulate_sampled(inst, X, store=False, **kw), engine.simulate_sampled(inst, X, store=True, **kw)
    assert_maxima_of_stored(sim, stored)
    assert sim.stable.tolist() == [True, True, False, True]
    assert sim.peak_u[0] == 1.5 and sim.peak_u[1] < 1.5  # the limit is reached, or not


def test_an_unstable_loop_judged_by_its_growing_envelope_has_no_finite_maxima():
    # 1/(s+1)^3 with kp above its critical gain 8: the oscillation grows but stays far from the divergence band
    inst = lti_instance([1.0], [1.0, 3.0, 3.0, 1.0], horizon=30.0, dt=1e-2)
    X = np.array([[10.0, 0.1], [1.0, 0.5]])
    sim = engine.simulate_sampled(inst, X, schedule=None, n_samples=3001, dt=inst.dt, r=1.0, d=0.0, store=False)
    assert sim.stable.tolist() == engine.closed_loop_stable(inst.A, inst.B, inst.C, X[:, 0], X[:, 1]).tolist() == [False, True]
    assert (sim.peak_u[0], sim.y_max[0], sim.y_min[0]) == (np.inf, np.inf, -np.inf)
    assert np.isfinite([sim.peak_u[1], sim.y_max[1], sim.y_min[1]]).all()


def test_maxima_match_python_control_forced_response():
    num, den = [1.0], [1.0, 3.0, 3.0, 1.0]  # 1/(s+1)^3 with MATLAB's pidtune PI
    inst = lti_instance(num, den, horizon=30.0, dt=0.01)
    kp, ki = 1.14, 0.454
    sim = engine.simulate(inst, [[kp, ki]])
    G, C = control.tf(num, den), control.tf([kp, ki], [1.0, 0.0])
    t = sim.t
    y = control.forced_response(control.feedback(C * G, 1), T=t, U=np.ones_like(t)).outputs
    u = control.forced_response(control.feedback(C, G), T=t, U=np.ones_like(t)).outputs
    assert sim.stable[0]
    np.testing.assert_allclose([sim.peak_u[0], sim.y_max[0], sim.y_min[0]], [np.abs(u).max(), y.max(), y.min()],
                               rtol=1e-9, atol=1e-12)  # fmt: skip
    assert sim.y_max[0] > 1.0 and sim.peak_u[0] > kp  # an overshoot, and u grows past its initial kp r


@pytest.mark.parametrize("controller", ["pi", "fuzzy-pi"])
@pytest.mark.parametrize("scenario", ["servo", "load"])
def test_the_nonlinear_loop_keeps_the_maxima_too(controller, scenario):
    inst = make_plant("grinding:I_max=0.2").instance()  # the current limit is reached
    X = candidates(inst, controller, 6)
    X[4] = [0.6, 40.0, *X[4, 2:]]
    sim, stored = engine.simulate(inst, X, controller=controller, scenario=scenario), \
        engine.simulate(inst, X, controller=controller, scenario=scenario, store=True)  # fmt: skip
    assert_maxima_of_stored(sim, stored)
    assert np.all(sim.peak_u[sim.stable] <= inst.u_limit)
    assert controller != "pi" or sim.peak_u[4] == inst.u_limit


def test_a_simulation_without_maxima_has_nan():
    sim = engine.Simulation(t=np.zeros(3), integrals=np.zeros((2, 4)), stable=np.ones(2, bool), y=None, u=None, r=1.0, d=0.0)
    assert all(np.isnan(getattr(sim, name)).all() and getattr(sim, name).shape == (2,) for name in engine.MAXIMA)
