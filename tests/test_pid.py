"""The PID families (pidf, pid2) on every engine path, against python-control and against the PI."""

import dataclasses
import json

import control
import numpy as np
import pytest

from bench.cli import main
from bench.model.controllers import family
from bench.model.registry import make_plant
from bench.simulation import engine, pid
from tests.conftest import lti_instance

FINE = 20  # the reference's grid: this many steps per sample of ours


def reference_response(inst, row, horizon):
    """``t, y, u`` of the unit reference step from python-control on a grid FINE times finer than the instance's.

    Without a delay: the closed-loop transfer functions ``y/r = G Cr/(1 + G Cy)`` and
    ``u/r = Cr/(1 + G Cy)`` through ``forced_response``. With one: the plant's ZOH and the
    controller's Tustin discretisations on the fine grid (``c2d``), closed through an explicit
    delay buffer. ``Cr = kp b + ki/s + kd c s/(tf s + 1)``, ``Cy`` the same with ``b = c = 1``.
    """
    kp, ki, kd, tf, b, c = row
    G = control.ss(inst.A, inst.B, inst.C, 0)
    Cr, Cy = pid_tf(kp * b, ki, kd * c, tf), pid_tf(kp, ki, kd, tf)
    h = inst.dt / FINE
    n = int(round(horizon / h)) + 1
    t = np.arange(n) * h
    if inst.delay == 0:
        y_r = control.feedback(G, control.ss(Cy)) * control.ss(Cr)  # G Cr / (1 + G Cy)
        u_r = control.feedback(control.ss([], [], [], 1.0), G * control.ss(Cy)) * control.ss(Cr)  # Cr / (1 + G Cy)
        return t, *(np.asarray(control.forced_response(T, t, np.ones(n)).outputs) for T in (y_r, u_r))
    nd = int(round(inst.delay / h))
    P = control.c2d(control.ss(inst.A, inst.B, inst.C, 0), h, "zoh")
    Kr, Ky = (control.c2d(control.ss(K), h, "tustin") for K in (Cr, Cy))
    x, xr, xy = np.zeros(P.nstates), np.zeros(Kr.nstates), np.zeros(Ky.nstates)
    buf, y, u = np.zeros(n + nd), np.zeros(n), np.zeros(n)
    for k in range(n):
        y[k] = (P.C @ x).item()
        u[k] = (Kr.C @ xr).item() + Kr.D.item() - (Ky.C @ xy).item() - Ky.D.item() * y[k]
        buf[k + nd] = u[k]
        xr, xy, x = Kr.A @ xr + Kr.B[:, 0], Ky.A @ xy + Ky.B[:, 0] * y[k], P.A @ x + P.B[:, 0] * buf[k]
    return t, y, u


def pid_tf(kp, ki, kd, tf):
    """``kp + ki/s + kd s/(tf s + 1)`` over the common denominator ``s (tf s + 1)``."""
    return control.tf([kp * tf + kd, kp + ki * tf, ki], [tf, 1.0, 0.0])


def reference_metrics(t, y, u):
    e = 1.0 - y
    trap = np.trapezoid
    return {"ISE": trap(e**2, t), "IAE": trap(np.abs(e), t), "ITAE": trap(t * np.abs(e), t), "ITSE": trap(t * e**2, t),
            "overshoot_pct": 100.0 * max(y.max() - 1.0, 0.0), "peak_u": np.abs(u).max()}  # fmt: skip


CASES = [
    ("ah-lag:n=4", "pidf", [1.2, 0.4, 1.5, 0.15]),
    ("ah-lag:n=4", "pid2", [1.2, 0.4, 1.5, 0.15, 0.7, 0.0]),
    ("ah-fotd:T=1", "pidf", [0.8, 0.6, 0.3, 0.1]),
    ("ah-fotd:T=1", "pid2", [0.8, 0.6, 0.3, 0.1, 0.5, 0.2]),
]


@pytest.mark.parametrize("spec, kind, gains", CASES)
def test_evaluate_matches_a_python_control_fine_grid_reference(spec, kind, gains, capsys):
    names = family(kind).params
    assert main(["evaluate", "--plant", spec, "--controller", kind, "--gains",
                 ",".join(f"{k}={v}" for k, v in zip(names, gains)), "--json"]) == 0  # fmt: skip
    ours = json.loads(capsys.readouterr().out)
    inst = make_plant(spec).instance()
    row = pid.pid_rows(np.array([gains]), kind)[0]
    expected = reference_metrics(*reference_response(inst, row, inst.horizon))
    assert expected["overshoot_pct"] > 0.3  # the overshoot is a real one, not a rounding of zero
    for name, value in expected.items():
        assert ours[name] == pytest.approx(value, rel=5e-3), name


@pytest.mark.parametrize("spec", ["ah-lag:n=4", "ah-fotd:T=1", "grinding"])
def test_pid2_with_unit_weights_is_the_pidf_and_pidf_without_derivative_is_the_pi(spec):
    inst = make_plant(spec).instance()
    lo, hi = family("pidf").default_box(inst)
    X = np.random.default_rng(1).uniform(lo, hi, size=(24, 4))
    pidf = engine.simulate(inst, X, controller="pidf")
    pid2 = engine.simulate(inst, np.hstack([X, np.ones((24, 2))]), controller="pid2")
    np.testing.assert_array_equal(pidf.integrals, pid2.integrals)
    np.testing.assert_array_equal(pidf.peak_u, pid2.peak_u)
    no_d = engine.simulate(inst, np.column_stack([X[:, :2], np.zeros(24), X[:, 3]]), controller="pidf")
    pi = engine.simulate(inst, X[:, :2])
    np.testing.assert_array_equal(no_d.stable, pi.stable)
    assert pi.stable.sum() >= 6
    # exact path: two exact discretisations; delay path: the same recursion; grinding: the same digital loop
    np.testing.assert_allclose(no_d.integrals[pi.stable], pi.integrals[pi.stable], rtol=1e-9 if inst.delay == 0 else 1e-12)


def closed_loop_poles(inst, row, pade_order=0):
    G = control.ss(inst.A, inst.B, inst.C, 0)
    if pade_order:
        G = G * control.ss(control.tf(*control.pade(inst.delay, pade_order)))
    return control.poles(control.feedback(G * control.ss(pid_tf(*row)), 1))


@pytest.mark.parametrize("spec", ["ah-lag:n=4", "ah-osc:w0=2", "ah-fotd:T=1", "ah-sotd:T=2"])
def test_stability_verdicts_agree_with_the_closed_loop_poles(spec):
    # delay-free: python-control's poles; with a delay: a Pade(10) delay, away from the boundary that both approximate
    inst = make_plant(spec).instance()
    lo, hi = family("pidf").default_box(inst)
    X = np.random.default_rng(2).uniform(lo, hi, size=(80, 4))
    ours = pid.loop_stable(inst, X, inst.dt)
    np.testing.assert_array_equal(ours, engine.simulate(inst, X, controller="pidf").stable)
    decided = 0
    for verdict, row in zip(ours, X):
        rightmost = closed_loop_poles(inst, row, 10 if inst.delay else 0).real.max()
        if abs(rightmost) > 0.02:
            assert verdict == (rightmost < 0), row
            decided += 1
    assert decided >= 60 and 10 <= ours.sum() <= 70  # both verdicts occur


def test_an_unreachable_limit_changes_nothing_and_without_delay_the_sampled_path_meets_the_exact_one():
    row = np.array([[2.0, 1.0, 1.0, 0.2]])
    delayed = lti_instance([1.0], [1.0, 3.0, 3.0, 1.0], horizon=30.0, dt=0.02, delay=0.5)
    limited = dataclasses.replace(delayed, u_limit=1e9)
    a, b = (engine.simulate(i, row, controller="pidf") for i in (delayed, limited))
    np.testing.assert_allclose(a.integrals, b.integrals, rtol=1e-12)  # two kernels, one recursion
    free = lti_instance([1.0], [1.0, 3.0, 3.0, 1.0], horizon=30.0, dt=0.02)
    exact = engine.simulate(free, row, controller="pidf")
    sampled = engine.simulate(dataclasses.replace(free, u_limit=1e9), row, controller="pidf")
    assert exact.stable[0] and sampled.stable[0]
    np.testing.assert_allclose(sampled.integrals, exact.integrals, rtol=2e-3)


def continuous_saturated_reference(inst, row, u_limit, M=200):
    """The continuous PIDF with a limit and conditional integration, RK4 on the whole state at dt/M (a python loop)."""
    kp, ki, kd, tf = row
    A, B, c = inst.A, inst.B[:, 0], inst.C[0]
    h = inst.dt / M
    n = int(round(inst.horizon / h)) + 1

    def control_of(x, z, f):
        y = c @ x
        v = kp * (1.0 - y) + ki * z + kd / tf * (1.0 - y - f)
        u = min(max(v, -u_limit), u_limit)
        return u, v, 1.0 - y

    def rate(state):
        x, z, f = state[:-2], state[-2], state[-1]
        u, v, e = control_of(x, z, f)
        held = u != v and (v > u) == (e > 0)  # saturated with the error driving it further
        return np.concatenate([A @ x + B * u, [0.0 if held else e, (1.0 - c @ x - f) / tf]])

    state = np.zeros(len(B) + 2)
    t = np.arange(n) * h
    y, u = np.empty(n), np.empty(n)
    for k in range(n):
        y[k] = c @ state[:-2]
        u[k] = control_of(state[:-2], state[-2], state[-1])[0]
        k1 = rate(state)
        k2 = rate(state + 0.5 * h * k1)
        k3 = rate(state + 0.5 * h * k2)
        k4 = rate(state + h * k3)
        state = state + h / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
    return t[::M], y[::M], u[::M]


def test_a_saturated_pidf_converges_to_the_continuous_loop():
    # the limit's kinks, here hit by the derivative kick, cost the scheme its order: 1.3 % on ITAE at dt = 0.02
    # (the PI's 0.2 %), 0.2 % at dt/4; one reference at 2.5e-4 serves both grids (its integrals are within 1.5e-5
    # of a reference at 1e-4, a hundredth of the tolerance at dt/4)
    row, fine = [3.0, 1.5, 1.5, 0.2], 2.5e-4
    t_fine, y_fine, _ = continuous_saturated_reference(
        lti_instance([1.0], [1.0, 3.0, 3.0, 1.0], horizon=20.0, dt=fine, u_limit=1.5), row, 1.5, M=1
    )
    for dt, rtol in [(0.02, 1.5e-2), (0.005, 2.5e-3)]:
        inst = lti_instance([1.0], [1.0, 3.0, 3.0, 1.0], horizon=20.0, dt=dt, u_limit=1.5)
        ours = engine.simulate(inst, [row], controller="pidf", store=True)
        step = int(round(dt / fine))
        t, y = t_fine[::step], y_fine[::step]
        assert len(t) == len(ours.y[0]) and t[-1] == pytest.approx(inst.horizon)
        assert ours.stable[0] and ours.peak_u[0] == pytest.approx(1.5) and np.all(np.abs(ours.u) <= 1.5)
        e = 1.0 - y
        trap = np.trapezoid
        expected = [trap(e**2, t), trap(np.abs(e), t), trap(t * np.abs(e), t), trap(t * e**2, t)]
        np.testing.assert_allclose(ours.integrals[0], expected, rtol=rtol)
        np.testing.assert_allclose(ours.y[0], y, atol=1e-2)


def test_a_nonpositive_filter_time_is_one_line_and_exit_2(capsys):
    assert main(["evaluate", "--plant", "ah-fotd:T=1", "--controller", "pidf", "--gains", "kp=1,ki=1,kd=1,tf=0"]) == 2
    err = capsys.readouterr().err.strip()
    assert err == "tunebench: error: a pidf controller needs a derivative filter tf > 0, got tf = 0"
