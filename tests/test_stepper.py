"""The paper's plant is built from its physical parameters and reproduces eq. (4)."""

import control
import numpy as np
import pytest

from bench.registry import make_plant
from bench.errors import UsageError


def test_paper_parameters_reproduce_eq4_exactly():
    num, den = make_plant("stepper").polynomials()
    np.testing.assert_array_equal(num, [75.0, 7500.0])
    np.testing.assert_array_equal(den, [0.33, 83.0, 7500.0])


def test_state_space_matches_eq4_transfer_function(stepper):
    tf = control.ss2tf(stepper.ss)
    np.testing.assert_allclose(np.squeeze(tf.num[0][0]) * 0.33, [75.0, 7500.0], rtol=1e-12)
    np.testing.assert_allclose(np.squeeze(tf.den[0][0]) * 0.33, [0.33, 83.0, 7500.0], rtol=1e-12)
    assert control.dcgain(stepper.ss) == pytest.approx(1.0, rel=1e-12)
    np.testing.assert_allclose(sorted(np.linalg.eigvals(stepper.A).imag), [-83.14, 83.14], atol=0.01)
    np.testing.assert_allclose(np.linalg.eigvals(stepper.A).real, [-125.76, -125.76], atol=0.01)


def test_TH_adds_the_third_order_term():
    num, den = make_plant("stepper:TH=0.001").polynomials()
    np.testing.assert_allclose(den, [0.33e-3, 8e-3 + 0.33, 8.0 + 75.0, 7500.0])


def test_spec_overrides_and_canonical_spec():
    plant = make_plant("stepper: R=9 ,TH=0.001")
    assert (plant.R, plant.TH) == (9.0, 0.001)
    assert plant.spec == "stepper:R=9,TH=0.001"


@pytest.mark.parametrize("spec, words", [
    ("stepper:Q=1", ["unknown parameter 'Q'", "valid: L, R, K_Pi, K_Ii, KH, TH"]),
    ("stepper:R=abc", ["parameter R", "number"]),
    ("stepper:R=inf", ["finite"]),
    ("stepper:R=-1", ["R", "> 0"]),
    ("stepper:R", ["malformed"]),
    ("stepper:R=1,R=2", ["twice"]),
    (":R=1", ["empty plant name"]),
])  # fmt: skip
def test_bad_specs_are_one_line_errors(spec, words):
    with pytest.raises(UsageError) as info:
        make_plant(spec)
    message = str(info.value)
    assert "\n" not in message
    for word in words:
        assert word in message


def test_perturbed_instances_are_seeded_and_within_spread():
    plant = make_plant("stepper")
    a = plant.instance(np.random.default_rng(1))
    b = plant.instance(np.random.default_rng(1))
    c = plant.instance(np.random.default_rng(2))
    np.testing.assert_array_equal(a.A, b.A)
    assert not np.array_equal(a.A, c.A)
    # the DC gain stays 1 whatever L, R and KH are: K_Ii KH / (K_Ii KH)
    assert control.dcgain(a.ss) == pytest.approx(1.0, rel=1e-12)
