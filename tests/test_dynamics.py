"""The engine's loop around a plant's own dynamics: against the digital LTI path, RK4, delay, equilibrium, the cache."""

import json
import subprocess
import sys

import numpy as np
import pytest

from bench import Dynamics, NonlinearInstance

from bench.simulation import engine
from bench.simulation.dynamics import zoh
from bench.loop.fuzzy import paper_schedule
from tests.conftest import lti_instance
from tests.dynamics_plants import lag_map, lag_output, lag_rate

A = np.array([[0.0, 1.0], [-2.0, -3.0]])
B = np.array([[0.0], [2.0]])
DT = 0.01
X = np.array([[1.0, 1.0], [2.0, 1.0], [0.5, 1.2], [1.5, 0.5]])


def reference(delay=0.0, u_limit=np.inf, horizon=8.0):
    """The same plant as an LTI instance (controllable form of 2/((s+1)(s+2)))."""
    return lti_instance([2.0], [1.0, 3.0, 2.0], horizon=horizon, dt=DT, delay=delay, u_limit=u_limit)


def lag(dynamics: Dynamics, delay=0.0, u_limit=np.inf, horizon=8.0) -> NonlinearInstance:
    ref = reference(delay, u_limit, horizon)
    return NonlinearInstance(spec="lag", model=dynamics, horizon=horizon, dt=DT, bounds=ref.bounds, hand_gains=(1.0, 1.0),
                             time_scale=1.0, delay=delay, u_limit=u_limit)  # fmt: skip


def mapped(**kwargs) -> Dynamics:
    return Dynamics(output=lag_output, update=lag_map, x0=[0.0, 0.0], data=zoh(A, B, DT), **kwargs)


def run(inst, X, **kwargs):
    n_samples = int(round(inst.horizon / inst.dt)) + 1
    kwargs = {"schedule": None, "r": 1.0, "d": 0.0, "store": True} | kwargs
    if isinstance(inst, NonlinearInstance):
        return engine.simulate_nonlinear(inst, X, n_samples=n_samples, dt=inst.dt, **kwargs)
    return engine.simulate_sampled(inst, X, n_samples=n_samples, dt=inst.dt, digital=True, **kwargs)


@pytest.mark.parametrize("delay, u_limit, scenario", [(0.0, np.inf, "servo"), (0.0, 0.8, "servo"), (0.3, np.inf, "servo"),
                                                      (0.3, 1.2, "load")])  # fmt: skip
def test_a_plants_exact_map_is_the_digital_lti_loop(delay, u_limit, scenario):
    r, d = engine.SCENARIOS[scenario]
    ours = run(lag(mapped(), delay, u_limit), X, r=r, d=d)
    ref = run(reference(delay, u_limit), X, r=r, d=d)
    assert ours.stable.tolist() == ref.stable.tolist() == [True] * 4
    np.testing.assert_allclose(ours.u, ref.u, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(ours.y, ref.y, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(ours.integrals, ref.integrals, rtol=1e-9)
    for name in engine.MAXIMA:  # the running maxima too
        np.testing.assert_allclose(getattr(ours, name), getattr(ref, name), rtol=1e-9, atol=1e-12)
    if np.isfinite(u_limit):
        assert np.abs(ours.u).max() == u_limit  # the engine applies the instance's limit


def test_the_fuzzy_schedule_runs_on_the_plants_dynamics_as_on_the_lti_path():
    XF = np.column_stack([X, np.full(len(X), 2.0), np.full(len(X), 0.5)])
    ours = run(lag(mapped()), XF, schedule=paper_schedule())
    ref = run(reference(), XF, schedule=paper_schedule())
    np.testing.assert_allclose(ours.u, ref.u, rtol=1e-9, atol=1e-12)


def test_runge_kutta_on_the_rate_converges_to_the_exact_map_at_fourth_order():
    exact = run(lag(mapped()), X).integrals
    rate = Dynamics(output=lag_output, rate=lag_rate, x0=[0.0, 0.0])
    errors = []
    for horizon_dt in (DT, DT / 2):
        inst = NonlinearInstance(spec="lag", model=rate, horizon=8.0, dt=horizon_dt, bounds=reference().bounds,
                                 hand_gains=(1.0, 1.0), time_scale=1.0)  # fmt: skip
        ref_inst = lti_instance([2.0], [1.0, 3.0, 2.0], horizon=8.0, dt=horizon_dt)
        ours, ref = run(inst, X).integrals, run(ref_inst, X).integrals
        errors.append(np.max(np.abs(ours - ref) / ref))
    assert errors[0] < 1e-8  # RK4 with the input held is the ZOH to O(dt^4)
    assert 10 < errors[0] / errors[1] < 24  # 16 for fourth order
    np.testing.assert_allclose(run(lag(rate), X).integrals, exact, rtol=1e-8)


def test_the_load_scenario_starts_from_the_models_equilibrium():
    u_eq = 0.7
    x_eq = -np.linalg.solve(A, B[:, 0] * u_eq)
    inst = lag(mapped(equilibrium=(x_eq, u_eq, x_eq[0])))
    rest = run(inst, X, r=0.0, d=0.0)
    np.testing.assert_allclose(rest.y, 0.0, atol=1e-12)  # in equilibrium, and the output is the deviation from it
    np.testing.assert_allclose(rest.u, u_eq, rtol=1e-12)
    load = run(inst, X, r=0.0, d=1.0)
    shifted = run(lag(mapped()), X, r=0.0, d=1.0)  # a linear plant: the same deviation from any equilibrium
    np.testing.assert_allclose(load.y, shifted.y, atol=1e-12)


def test_divergence_and_bad_candidates_are_results():
    sim = engine.simulate(lag(mapped()), [[np.nan, 1.0], [-3.0, 0.0], [1.0, 1.0]])
    assert sim.stable.tolist() == [False, False, True]
    assert np.all(np.isinf(sim.integrals[:2])) and np.all(np.isfinite(sim.integrals[2]))


def test_a_candidate_gets_the_same_result_in_any_batch():
    inst = lag(mapped(), delay=0.2, u_limit=1.2)
    batch = engine.simulate(inst, np.tile(X, (20, 1))).integrals
    for i, x in enumerate(X):
        np.testing.assert_array_equal(engine.simulate(inst, x[None]).integrals[0], batch[i])
        np.testing.assert_array_equal(batch[i + len(X)], batch[i])


def test_dynamics_needs_exactly_one_of_update_and_rate():
    with pytest.raises(ValueError, match="exactly one of update"):
        Dynamics(output=lag_output, x0=[0.0])
    with pytest.raises(ValueError, match="exactly one of update"):
        Dynamics(output=lag_output, update=lag_map, rate=lag_rate, x0=[0.0])


FRESH_PROCESS = """
import json, numpy as np
from bench.simulation import engine
from bench.model.registry import make_plant
inst = make_plant("grinding").instance()
engine.simulate(inst, [inst.hand_gains])
kernel = engine.nonlinear_kernel(inst.model.output, inst.model.update, False, "pi")
laws = [len(engine.nonlinear_kernel(inst.model.output, inst.model.update, False, law).signatures)
        for law in engine.NONLINEAR_LAWS]
print(json.dumps([inst.model.output._uuid, sum(kernel.stats.cache_hits.values()), sum(kernel.stats.cache_misses.values()),
                  laws]))
"""


def test_a_fresh_process_loads_the_plants_kernel_from_numbas_cache():
    runs = [json.loads(subprocess.run([sys.executable, "-c", FRESH_PROCESS], capture_output=True, text=True, check=True).stdout)
            for _ in range(2)]  # fmt: skip
    assert runs[0][0] == runs[1][0] and runs[0][0].startswith("tunebench:plants.grinding.grinding_output:")
    assert runs[1][1:3] == [1, 0]  # the second one at the latest finds what the first compiled
    # a fixed PI loads only its law's kernel (that this kernel holds only its law shows in the compile time alone:
    # BENCHMARKS.md, "Compiling only what runs")
    assert engine.NONLINEAR_LAWS[0] == "pi" and runs[0][3] == runs[1][3] == [1, 0, 0]


def test_an_unknown_control_law_is_refused():
    with pytest.raises(ValueError, match="unknown control law 'pd': one of pi, scheduled, pid"):
        engine.nonlinear_kernel(lag_output, lag_map, False, "pd")
