"""Like-for-like simulation: every controller compared on a plant is simulated to the same accuracy.

With ``ke = kec = 0`` only the Z/Z rule fires and the fuzzy PI *is* the fixed PI
``(2/3 kp0, 17/9 ki0)``; the scheduled (sampled) kernel must then agree with the
fixed-PI path of the plant (exact ZOH of the loop, or the delay recursion). The
same for the sampled kernel running a fixed PI.
"""

import numpy as np
import pytest

from bench import engine
from bench.fuzzy import infer
from bench.registry import make_plant
from bench.suite import DEFAULT_SUITE, expand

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
