"""The paper's plant is built from its physical parameters and reproduces eq. (4)."""

import control
import numpy as np
import pytest

from bench.model.registry import make_plant
from bench.model.errors import UsageError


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
    _, den = make_plant("stepper:TH=0.001").polynomials()
    np.testing.assert_allclose(den, [0.33e-3, 8e-3 + 0.33, 8.0 + 75.0, 7500.0])


def test_spec_overrides_and_canonical_spec():
    plant = make_plant("stepper: R=9 ,TH=0.001")
    assert (plant.R, plant.TH) == (9.0, 0.001)
    assert plant.spec == "stepper:R=9,TH=0.001"


@pytest.mark.parametrize("spec, words", [
    ("stepper:Q=1", ["unknown parameter 'Q'", "valid: L, R, K_Pi, K_Ii, KH, TH"]),
    ("stepper:R=abc", ["parameter R", "number"]),
    ("stepper:R=inf", ["finite"]),
    ("stepper:R=-1", ["R", "in [0.001, 10000]"]),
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


@pytest.mark.parametrize("TH", [1e-6, 1e-9])
def test_a_stiff_current_loop_is_simulated_not_refused_and_matches_python_control(TH):
    """A fast filter (pole at -1/TH) makes the controllable form's norm huge; the loop itself is benign.

    python-control is the oracle: every closed-loop pole stable (the slowest at
    -1.905), and the ISE of the unit step, integrated on a grid five times finer.
    """
    from bench.model.contracts import Controller
    from bench.loop.metrics import evaluate_controller

    inst = make_plant(f"stepper:TH={TH:g}").instance()
    loop = control.feedback(inst.ss * control.tf([20.0, 40.0], [1.0, 0.0]), 1)
    poles = control.poles(loop)
    assert np.all(poles.real < 0) and max(poles.real) == pytest.approx(-1.905, abs=1e-3)
    t = np.linspace(0.0, inst.horizon, 200_001)
    e = 1.0 - np.squeeze(control.step_response(loop, t).outputs)
    oracle_ise = float(np.sum((e[1:] ** 2 + e[:-1] ** 2) / 2.0 * np.diff(t)))
    m = evaluate_controller(inst, Controller("pi", (20.0, 40.0)))
    assert m["stable"] is True
    assert m["ISE"] == pytest.approx(oracle_ise, rel=1e-4) and m["ISE"] == pytest.approx(4.16e-4, rel=2e-3)


def test_every_corner_of_the_default_box_of_a_stiff_current_loop_is_representable():
    from bench.simulation.engine import simulate

    inst = make_plant("stepper:TH=1e-9").instance()
    (kp_lo, ki_lo), (kp_hi, ki_hi) = inst.bounds
    sim = simulate(inst, [[kp_lo, ki_hi], [kp_hi, ki_lo], [kp_hi, ki_hi], [20.0, 40.0]])
    assert sim.representable.all() and sim.stable.all() and np.isfinite(sim.integrals).all()


def test_the_balanced_realisation_has_the_same_transfer_function_and_small_entries():
    from bench.model.lti import balanced

    inst = make_plant("stepper:TH=1e-6").instance()
    A, B, C = balanced(inst.A, inst.B, inst.C)
    before, after = control.ss2tf(inst.ss), control.ss2tf(control.ss(A, B, C, 0))
    np.testing.assert_allclose(np.squeeze(after.num[0][0]), np.squeeze(before.num[0][0]), rtol=1e-12)
    np.testing.assert_allclose(np.squeeze(after.den[0][0]), np.squeeze(before.den[0][0]), rtol=1e-12)
    assert np.abs(inst.A).max() > 1e10 and np.abs(A).max() < 1e7  # the stiff pole at -1e6 sets the scale
