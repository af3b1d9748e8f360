"""The argument-principle verdict of the delay recursions: Schur-Cohn's where that is sound, the roots' where it is not."""

import numpy as np
import pytest

from bench.experiment.suite import expand
from bench.model.registry import make_plant
from bench.simulation import engine, pid, winding
from bench.simulation.engine import simulate

# 1/((2s + 1)(0.5s + 1)) in controllable form, with a delay of 5 samples of 2e-5: |lambda| dt = 1e-5
FINE = (np.array([[-0.5, 0.0], [2.0, -2.0]]), np.array([[0.5], [0.0]]), np.array([[0.0, 1.0]]), 2e-5, 5)


def gains(n, hi, seed, derivative=None):
    """``n`` feedback rows (kp, ki, kd, tf) in a box, with ki = 0 (the integrator unobservable) and a vanishing ki."""
    rng = np.random.default_rng(seed)
    rows = np.column_stack([rng.uniform(0, hi[0], n), rng.uniform(0, hi[1], n), np.zeros(n), np.zeros(n)])
    rows[:3, 1], rows[3, 1] = 0.0, 1e-14
    if derivative is not None:
        rows[:, 2], rows[:, 3] = rng.uniform(0, hi[0], n), rng.uniform(0.01, 0.5, n) * derivative
    return rows


def recursion_polynomial(A, B, C, row, dt, nd):
    """The characteristic polynomial of the delay path's PI or PID recursion, built directly from its definition."""
    open_den, num = engine.delay_loop_polynomials(A, B, C, dt, nd)
    kp, ki, kd, tf = row
    phi, beta = pid.filter_coefficients(tf, dt) if kd else (0.0, 0.0)
    kd1, half = (kd / tf * (1.0 - beta) if kd else 0.0), 0.5 * dt * ki
    lag = np.array([1.0, -phi]) if kd else np.array([1.0])
    q = kp * np.polymul([1.0, -1.0], lag) + half * np.polymul([1.0, 1.0], lag)
    q = np.polyadd(q, kd1 * np.array([1.0, -2.0, 1.0]))
    if ki == 0:  # the integrator's root at 1 is unobservable: the loop without it
        return np.polyadd(np.polymul(open_den, lag), np.polymul(num, np.polydiv(q, [1.0, -1.0])[0]))
    return np.polyadd(np.polymul(open_den, np.polymul([1.0, -1.0], lag)), np.polymul(num, q))


@pytest.mark.parametrize("spec", ["ah-fotd:T=1", "ah-sotd:T=1", "ah-fotd:T=10"])
@pytest.mark.parametrize("family", ["pi", "pidf"])
def test_on_the_plants_own_grids_the_winding_verdict_is_schur_cohns(spec, family):
    inst = make_plant(spec).instance()
    nd = engine.delay_in_samples(inst.delay, inst.dt)
    rows = gains(40, inst.bounds[1], seed=1, derivative=inst.time_scale if family == "pidf" else None)
    key = engine.plant_key(inst.A, inst.B, inst.C)
    assert not winding.clustered(key, inst.dt)
    if family == "pi":
        schur = engine.delay_loop_stable(inst.A, inst.B, inst.C, rows[:, 0].copy(), rows[:, 1].copy(), inst.dt, nd)
    else:
        schur = pid.delay_pid_stable(inst.A, inst.B, inst.C, rows, inst.dt, nd)
    assert 3 <= schur.sum() <= 37  # both kinds of verdict are tested
    np.testing.assert_array_equal(winding.winding_stable(key, rows, inst.dt, nd), schur)


def test_on_a_fine_grid_the_pi_verdict_is_the_roots_where_schur_cohn_loses_them():
    A, B, C, dt, nd = FINE
    key = engine.plant_key(A, B, C)
    assert winding.clustered(key, dt)
    rows = gains(40, (3.0, 30.0), seed=2)
    radius = np.array([np.abs(np.roots(recursion_polynomial(A, B, C, r, dt, nd))).max() for r in rows])
    clear = np.abs(radius - 1.0) > 1e-6  # numpy's roots are themselves uncertain within ~1e-7 of the circle here
    assert clear.sum() >= 30 and 3 <= (radius[clear] < 1).sum() < clear.sum()
    stable = engine.delay_loop_stable(A, B, C, rows[:, 0].copy(), rows[:, 1].copy(), dt, nd)
    np.testing.assert_array_equal(stable[clear], radius[clear] < 1)


def test_on_a_fine_grid_the_pid_verdict_is_the_continuous_loops():
    # the filter adds a fourth root near z = 1, and numpy's roots of the polynomial are off by 1e-4 there: the oracle
    # is the continuous loop (the recursion converges to it as dt -> 0), its 1e-4 s delay a third-order Pade
    import control

    A, B, C, dt, nd = FINE
    rows = gains(40, (3.0, 30.0), seed=3, derivative=2.0)[4:]  # with integral action: the continuous loop has no s = 0
    plant = control.tf(control.ss(A, B, C, 0)) * control.tf(*control.pade(dt * nd, 3))
    real = np.array([control.poles(control.feedback(control.tf([kp * tf + kd, kp + ki * tf, ki], [tf, 1, 0]) * plant, 1))
                     .real.max() for kp, ki, kd, tf in rows])  # fmt: skip
    clear = np.abs(real) > 1e-3
    assert clear.sum() >= 30 and 3 <= (real[clear] < 0).sum() < clear.sum()
    np.testing.assert_array_equal(pid.delay_pid_stable(A, B, C, rows, dt, nd)[clear], real[clear] < 0)


def test_a_lightly_damped_mode_narrower_than_the_grid_is_not_missed():
    # 1/(100 s + 1) + 0.01/(s^2/300^2 + 0.002 s/300 + 1): the slow pole sends dt = 1e-3 to the winding test, and the
    # resonance (damping 0.001) is narrower than its uniform spacing; numpy's roots: 1.000772 and 0.999995
    import scipy.signal

    slow, mode = np.array([100.0, 1.0]), np.array([1 / 300**2, 0.002 / 300, 1.0])
    A, B, C, _ = scipy.signal.tf2ss(np.polyadd(mode, 0.01 * slow), np.polymul(slow, mode))
    assert winding.clustered(engine.plant_key(A, B, C), 1e-3)
    verdict = engine.delay_loop_stable(A, B, C, np.array([1.27392337, 0.05]), np.array([0.89680123, 0.01]), 1e-3, 2)
    assert verdict.tolist() == [False, True]


def test_a_loop_with_ms_1_54_is_stable_at_every_sample_time():
    # Schur-Cohn called it unstable at dt = 1e-4 (10 000 samples of delay), where the continuous loop and every
    # coarser grid agree that it is stable
    inst = make_plant("ah-sotd:T=1").instance()
    costs = [simulate(inst, [[0.5, 0.3]], dt=dt).integrals[0, 3] for dt in (inst.dt, 2e-4, 1e-4)]
    assert np.all(np.isfinite(costs)) and costs[2] == pytest.approx(costs[1], rel=1e-6)


def test_no_built_in_plant_is_judged_on_a_clustered_grid():
    for spec in [*expand("ah-batch"), "stepper"]:
        plant = make_plant(spec)
        for seed in range(5):
            inst = plant.instance(None if seed == 0 else np.random.default_rng(seed))
            if inst.is_lti and inst.delay > 0:
                assert not winding.clustered(engine.plant_key(inst.A, inst.B, inst.C), inst.dt), (spec, seed)
