"""Like-for-like simulation: every controller compared on a plant is simulated to the same accuracy.

With ``ke = kec = 0`` only the Z/Z rule fires and the fuzzy PI *is* the fixed PI
``(2/3 kp0, 17/9 ki0)``; the scheduled (sampled) kernel must then agree with the
fixed-PI path of the plant (exact ZOH of the loop, or the delay recursion). The
same for the sampled kernel running a fixed PI.
"""

import numpy as np
import pytest

from bench.simulation import engine
from bench.loop.fuzzy import default_scaling, fuzzy_box, infer, paper_schedule
from bench.model.registry import make_plant
from bench.experiment.suite import DEFAULT_SUITE, expand

PLANTS = list(dict.fromkeys([*DEFAULT_SUITE, *expand("ah-batch")]))
TOLERANCE = 2e-3  # relative, on each of ISE, IAE, ITAE, ITSE
ZZ = np.array([float(v[0]) / 3.0 for v in infer([0.0], [0.0])])  # the Z/Z multipliers (2/3, 17/9)


def fixed_pis(inst) -> np.ndarray:
    """The hand PI and two stable points of the PI box (a fixed draw)."""
    lo, hi = inst.bounds
    X = np.vstack([inst.hand_gains, np.random.default_rng(1).uniform(lo, hi, size=(40, 2))])
    X = X[engine.simulate(inst, X).stable]
    return X[:3]


def test_the_zz_multipliers_are_two_thirds_and_seventeen_ninths():
    np.testing.assert_allclose(ZZ, [2.0 / 3.0, 17.0 / 9.0], rtol=1e-12)


@pytest.mark.parametrize("scenario", ["servo", "load"])
@pytest.mark.parametrize("spec", PLANTS)
def test_fuzzy_pi_with_zero_scaling_is_the_fixed_pi(spec, scenario):
    inst = make_plant(spec).instance()
    X = fixed_pis(inst)
    fixed = engine.simulate(inst, X, scenario=scenario)
    fuzzy = engine.simulate(inst, np.hstack([X / ZZ, np.zeros((len(X), 2))]), controller="fuzzy-pi", scenario=scenario)
    assert fixed.stable.all() and fuzzy.stable.all()
    np.testing.assert_allclose(fuzzy.integrals, fixed.integrals, rtol=TOLERANCE)


@pytest.mark.parametrize("spec", [s for s in PLANTS if make_plant(s).instance().is_lti])
def test_sampled_path_with_a_fixed_pi_is_the_fixed_pi_path(spec):
    inst = make_plant(spec).instance()
    X = fixed_pis(inst)
    n_samples = int(round(inst.horizon / inst.dt)) + 1
    for scenario, (r, d) in engine.SCENARIOS.items():
        fixed = engine.simulate(inst, X, scenario=scenario)
        sampled = engine.simulate_sampled(inst, X, schedule=None, n_samples=n_samples, dt=inst.dt, r=r, d=d, store=False)
        assert sampled.stable.all()
        np.testing.assert_allclose(sampled.integrals, fixed.integrals, rtol=TOLERANCE, err_msg=scenario)


@pytest.mark.parametrize("spec", ["stepper", "ah-lag:n=4", "ah-fotd:T=1", "ah-osc:w0=2", "ah-int:n=1"])
def test_a_scheduled_pi_is_simulated_to_within_two_percent_of_a_four_times_finer_grid(spec):
    # no exact reference for a scheduled loop: its own simulation on dt/4 (the digital ZOH loop at dt
    # is 5-135 % off on these candidates)
    inst = make_plant(spec).instance()
    lo, hi = fuzzy_box(inst)
    X = np.vstack([[*inst.hand_gains, *default_scaling(inst)], np.random.default_rng(0).uniform(lo, hi, size=(30, 4))])
    X = X[engine.simulate(inst, X, controller="fuzzy-pi").stable][:5]
    n_samples = int(round(inst.horizon / inst.dt)) + 1
    coarse, fine = (engine.simulate_sampled(inst, X, schedule=paper_schedule(), n_samples=(n_samples - 1) * M + 1,
                                            dt=inst.dt / M, r=1.0, d=0.0, store=False).integrals for M in (1, 4))  # fmt: skip
    assert len(X) == 5
    np.testing.assert_allclose(coarse, fine, rtol=2e-2)


@pytest.mark.parametrize("den", [[1.0, 1.0], [1.0, 3.0, 3.0, 1.0]])
def test_a_saturated_loop_is_within_one_percent_of_the_fine_step_limit(den):
    # the limit's kinks cost the scheme its order; the reference: the digital PI (first order) on dt/100 and
    # dt/200, Richardson-extrapolated (the digital loop at dt itself is 1.0 % and 1.3 % off)
    from tests.conftest import lti_instance

    inst = lti_instance([1.0], den, horizon=20.0, dt=0.02, u_limit=1.3)
    X = np.array([[4.0, 3.0], [1.0, 0.5]])
    n = int(round(inst.horizon / inst.dt)) + 1
    ours = engine.simulate(inst, X, store=True)
    fine = [engine.simulate_sampled(inst, X, schedule=None, n_samples=(n - 1) * M + 1, dt=inst.dt / M, r=1.0, d=0.0,
                                    store=True, digital=True) for M in (100, 200)]  # fmt: skip
    assert ours.stable.all() and np.abs(ours.u).max() == pytest.approx(1.3)  # the limit is reached
    assert np.all(np.abs(ours.u) <= 1.3)
    np.testing.assert_allclose(ours.integrals, 2.0 * fine[1].integrals - fine[0].integrals, rtol=1e-2)
    np.testing.assert_allclose(ours.y, fine[1].y[:, ::200], atol=1e-2)
