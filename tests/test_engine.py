"""The engine against independent references: python-control, Lyapunov closed forms, identities."""

import control
import numpy as np
import pytest
import scipy.linalg

from bench.simulation import engine
from bench.model.registry import make_plant
from bench.loop.metrics import evaluate_controller
from bench.model.contracts import Controller
from tests.conftest import lti_instance

GAINS = [(20.0, 40.0), (5.0, 500.0), (60.0, 900.0), (1.0, 2000.0), (0.5, 10.0), (100.0, 1000.0)]


def trapezoid_integrals(t, e):
    """ISE, IAE, ITAE, ITSE of a sampled error by numpy's trapezoid rule."""
    return np.array([np.trapezoid(f, t) for f in (e**2, np.abs(e), t * np.abs(e), t * e**2)])


def control_reference(inst, kp, ki, horizon, dt):
    """python-control step response of the unity-feedback PI loop, integrated on a fine grid."""
    C = control.tf([kp, ki], [1.0, 0.0])
    loop = control.feedback(C * control.ss2tf(inst.ss), 1)
    t = np.linspace(0.0, horizon, int(round(horizon / dt)) + 1)
    response = control.step_response(loop, T=t)
    return trapezoid_integrals(t, 1.0 - np.squeeze(response.outputs))


@pytest.mark.parametrize("kp, ki", GAINS)
def test_integrals_match_python_control_on_a_fine_grid(stepper, kp, ki):
    ours = engine.simulate(stepper, [[kp, ki]]).integrals[0]
    reference = control_reference(stepper, kp, ki, stepper.horizon, 1e-6)
    np.testing.assert_allclose(ours, reference, rtol=5e-3)


def lyapunov_ise_itse(inst, kp, ki):
    """Infinite-horizon ISE and ITSE from the Lyapunov equations of the error's realisation."""
    Acl = engine.closed_loop_matrices(inst.A, inst.B, inst.C, np.array([kp]), np.array([ki]))[0]
    b = np.concatenate([inst.B[:, 0] * kp, [1.0]])
    z_ss = np.linalg.solve(Acl, -b)  # steady state of the closed loop under a unit step
    Ce = -np.concatenate([inst.C[0], [0.0]])  # e = -Ce @ (z - z_ss)
    w0 = -z_ss  # e(t) = Ce expm(Acl t) w0
    X = scipy.linalg.solve_continuous_lyapunov(Acl, -np.outer(w0, w0))
    Y = scipy.linalg.solve_continuous_lyapunov(Acl, -X)
    return Ce @ X @ Ce, Ce @ Y @ Ce


@pytest.mark.parametrize("kp, ki", [(20.0, 400.0), (5.0, 500.0), (60.0, 900.0)])
def test_long_horizon_matches_lyapunov_closed_forms(stepper, kp, ki):
    sim = engine.simulate(stepper, [[kp, ki]], horizon=2.0)
    ise, itse = lyapunov_ise_itse(stepper, kp, ki)
    assert sim.integrals[0, 0] == pytest.approx(ise, rel=2e-3)
    assert sim.integrals[0, 3] == pytest.approx(itse, rel=2e-3)


def test_iae_is_one_over_ki_for_an_error_of_one_sign(stepper):
    # type-1 loop, plant DC gain 1: integral of e = 1/Ki, and |e| = e when e never changes sign
    kp, ki = 20.0, 40.0
    sim = engine.simulate(stepper, [[kp, ki]], horizon=8.0, store=True)
    e = 1.0 - sim.y[0]
    assert e.min() > 0, "the error must keep its sign for the identity to apply"
    assert sim.integrals[0, 1] == pytest.approx(1.0 / ki, rel=1e-3)


def test_iae_identity_on_a_first_order_loop():
    # PI zero cancels the pole of 1/(s+1): e(t) = exp(-kp t), IAE = 1/ki, ISE = 1/(2 kp)
    inst = lti_instance([1.0], [1.0, 1.0], horizon=40.0, dt=1e-3)
    sim = engine.simulate(inst, [[0.5, 0.5]])
    assert sim.integrals[0, 1] == pytest.approx(2.0, rel=1e-6)
    assert sim.integrals[0, 0] == pytest.approx(1.0, rel=1e-6)


def test_batched_and_one_at_a_time_agree_exactly(stepper):
    X = np.random.default_rng(3).uniform([0, 0], [100, 1000], size=(17, 2))
    X[4] = [np.nan, 1.0]
    X[9] = [-50.0, 10.0]
    batch = engine.simulate(stepper, X, store=True)
    for i, x in enumerate(X):
        one = engine.simulate(stepper, x[None], store=True)
        np.testing.assert_array_equal(one.integrals[0], batch.integrals[i])
        assert one.stable[0] == batch.stable[i]
        np.testing.assert_array_equal(one.y[0], batch.y[i])


@pytest.mark.parametrize("x", [[-100.0, 1.0], [1.0, -5.0], [np.nan, 1.0], [np.inf, 1.0], [1.0, -np.inf]])
def test_unstable_and_non_finite_gains_give_infinite_costs(stepper, x):
    m = evaluate_controller(stepper, Controller("pi", tuple(x)))
    assert m["stable"] is False
    for key, value in m.items():
        if key != "stable":
            assert value == np.inf, key


def test_unstable_loop_on_the_sampled_path_is_detected():
    # 1/(s+1)^3 with kp = 10 is unstable (ultimate gain 8); route it through the sampled kernel
    inst = lti_instance([1.0], [1.0, 3.0, 3.0, 1.0], horizon=30.0, dt=1e-2, u_limit=1e9)
    sim = engine.simulate(inst, [[10.0, 0.1], [1.0, 0.5]])
    assert sim.stable.tolist() == [False, True]
    assert np.all(np.isinf(sim.integrals[0])) and np.all(np.isfinite(sim.integrals[1]))


def test_sampled_path_converges_to_the_exact_path_as_dt_shrinks():
    inst = lti_instance([1.0], [1.0, 3.0, 3.0, 1.0], horizon=30.0, dt=1e-3)
    exact = engine.simulate(inst, [[1.0, 0.5]]).integrals[0]
    sampled = engine.simulate_sampled(inst, np.array([[1.0, 0.5]]), schedule=None, n_samples=30001,
                                      dt=1e-3, r=1.0, d=0.0, store=False).integrals[0]  # fmt: skip
    np.testing.assert_allclose(sampled, exact, rtol=2e-3)


def test_load_scenario_error_integrates_to_minus_one_over_ki():
    # unit step at the plant input, zero reference: the integral of e = -y is -1/Ki (plant DC gain 1)
    inst = lti_instance([1.0], [1.0, 3.0, 3.0, 1.0], horizon=80.0, dt=1e-2)
    sim = engine.simulate(inst, [[1.0, 0.5]], scenario="load", store=True)
    e = -sim.y[0]
    assert np.trapezoid(e, sim.t) == pytest.approx(-2.0, rel=1e-3)
    # and the kernel's own integrals are those of that error
    np.testing.assert_allclose(sim.integrals[0], trapezoid_integrals(sim.t, e), rtol=1e-10)


def test_step_metrics_of_a_second_order_loop_match_python_control():
    # P-like loop with a known overshoot: compare to control.step_info on the same grid
    inst = lti_instance([1.0], [1.0, 1.0, 0.0], horizon=60.0, dt=1e-3)  # integrating plant 1/(s(s+1))
    m = evaluate_controller(inst, Controller("pi", (2.0, 0.0)))
    loop = control.feedback(control.tf([2.0], [1.0, 1.0, 0.0]), 1)
    t = np.arange(60001) * 1e-3
    info = control.step_info(loop, T=t, SettlingTimeThreshold=0.02, RiseTimeLimits=(0.1, 0.9))
    assert m["overshoot_pct"] == pytest.approx(info["Overshoot"], rel=1e-3)
    assert m["rise_time"] == pytest.approx(info["RiseTime"], abs=2e-3)
    assert m["settling_time"] == pytest.approx(info["SettlingTime"], abs=2e-3)


def test_undershoot_and_total_variation_of_u_match_python_control():
    # the IMC rule's PI on (1 - s)/(s + 1)^3 undershoots by 8.6 %: python-control's closed-loop
    # responses r -> y and r -> u on the same grid give the same undershoot, total variation and peak
    inst = make_plant("ah-nmp:a=1").instance()
    kp, ki = 0.6470588235294118, 0.2352941176470587  # imc on the half-rule model K = 1, T = 1.5, L = 2.5
    m = evaluate_controller(inst, Controller("pi", (kp, ki)))
    G = control.ss(inst.A, inst.B, inst.C, np.zeros((1, 1)))
    C = control.ss([[0.0]], [[1.0]], [[ki]], [[kp]])  # kp + ki/s, kept in state space (no ill-conditioned tf)
    t = np.arange(round(inst.horizon / inst.dt) + 1) * inst.dt
    y = control.step_response(control.feedback(C * G, 1), T=t).outputs.squeeze()
    u = control.step_response(control.feedback(C, G), T=t).outputs.squeeze()
    assert m["undershoot_pct"] == pytest.approx(-100 * y.min(), rel=1e-9) and m["undershoot_pct"] == pytest.approx(8.6, abs=0.01)
    assert m["total_variation_u"] == pytest.approx(abs(u[0]) + np.abs(np.diff(u)).sum(), rel=1e-9)
    assert m["peak_u"] == pytest.approx(np.abs(u).max(), rel=1e-9)
    assert evaluate_controller(inst, Controller("pi", (kp, ki)), scenario="load")["undershoot_pct"] == 0.0


def test_settling_time_is_interpolated_between_samples():
    # P control kp = 1 on 1/s: y = 1 - e^{-t} settles into the 2 % band at ln 50 = 3.912 s; on a
    # 0.1 s grid the first sample inside is 4.0 s, the interpolated time within O(dt^2) of ln 50
    inst = lti_instance([1.0], [1.0, 0.0], horizon=10.0, dt=0.1)
    m = evaluate_controller(inst, Controller("pi", (1.0, 0.0)))
    assert m["settling_time"] == pytest.approx(np.log(50.0), abs=2e-3) and m["settling_time"] < 3.95


def test_settling_time_is_inf_not_nan_when_it_never_settles(stepper):
    m = evaluate_controller(stepper, Controller("pi", (20.0, 40.0)))
    assert m["settling_time"] == np.inf  # the slow tail: 3 % error left at 0.2 s
    assert 0 < m["steady_state_error"] < 0.05
