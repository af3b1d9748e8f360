"""Gain margin, phase margin and Ms against python-control, analytic ultimate gains and the engine."""

import json
import math

import control
import numpy as np
import pytest
from scipy.optimize import brentq

from bench.simulation import engine
from bench.cli import main
from bench.loop.margins import margins
from bench.model.registry import make_plant

S = control.tf("s")


def control_margins(inst, kp, ki, pade_order=None):
    """python-control's margins of the rational loop (the delay as a Padé approximant), and Ms = 1/sm."""
    loop = (kp + ki / S) * control.ss2tf(inst.ss)
    if inst.delay:
        loop = loop * control.tf(*control.pade(inst.delay, pade_order))
    gm, pm, sm, *_ = control.stability_margins(loop)
    return gm, pm, 1.0 / sm


@pytest.mark.parametrize(
    "spec", ["stepper", "grinding", "ah-lag:n=4", "ah-alpha:a=0.5", "ah-osc:w0=2", "ah-nmp:a=1", "ah-lag:n=8"]
)
def test_plant_response_agrees_with_a_batched_linear_solve(spec):
    """The compiled elimination against numpy's batched LAPACK solve of (jw I - A) x = B, over ten decades (the
    lag of order 8 is a companion form whose two solves differ by up to 3e-9 where |G| is 1e-11)."""
    from bench.loop.margins import plant_response
    from bench.tuning.constraints import frequency_model

    inst = frequency_model(make_plant(spec).instance(np.random.default_rng(1)))  # grinding: its linearised model
    w = np.logspace(-4, 6, 2001)
    m = inst.A.shape[0]
    solved = np.linalg.solve(1j * w[:, None, None] * np.eye(m) - inst.A, np.broadcast_to(inst.B.astype(complex), (len(w), m, 1)))
    np.testing.assert_allclose(plant_response(inst, w), (inst.C @ solved)[:, 0, 0], rtol=1e-8)


def test_plant_response_reaches_numba_as_one_type_and_refuses_complex_frequencies():
    """Read-only (a tuner's frozen instance), writable and strided inputs compile the kernel once; a pole on the
    axis is NaN, not an exception."""
    import dataclasses

    from bench.loop.margins import _response_kernel, plant_response
    from bench.tuning.problem import read_only

    inst = make_plant("ah-int:n=1").instance()  # a pole at s = 0
    frozen = read_only(inst)
    assert not frozen.A.flags.writeable
    fortran = dataclasses.replace(inst, A=np.asfortranarray(inst.A))
    w = np.logspace(-2, 2, 9)
    want = plant_response(inst, w)
    for variant, x in ((frozen, w), (fortran, w), (inst, np.logspace(-2, 2, 17)[::2]), (inst, w.tolist())):
        np.testing.assert_array_equal(plant_response(variant, x), want)
    assert len(_response_kernel.signatures) == 1
    assert np.isnan(plant_response(inst, np.array([0.0, 1.0]))[0]) and np.isfinite(plant_response(inst, np.array([1.0])))[0]
    with pytest.raises(ValueError, match="real frequencies"):
        plant_response(inst, w * (1 + 0j))


def test_plant_response_of_a_lag_is_its_closed_form():
    from bench.loop.margins import plant_response

    inst = make_plant("ah-lag:n=3").instance()  # 1/(s+1)^3
    w = np.logspace(-3, 3, 600)
    np.testing.assert_allclose(plant_response(inst, w), 1.0 / (1j * w + 1.0) ** 3, rtol=1e-12)
    np.testing.assert_array_equal(plant_response(inst, w.reshape(3, -1)), plant_response(inst, w).reshape(3, -1))


def test_textbook_case_has_a_60_degree_phase_margin():
    # MATLAB's pidtune example: 1/(s+1)^3 with Kp = 1.14, Ki = 0.454 -> PM 60 deg at 0.52 rad/s
    inst = make_plant("ah-lag:n=3").instance()
    m = margins(inst, 1.14, 0.454)
    assert m["phase_margin_deg"] == pytest.approx(60.0, abs=0.05)
    gm, pm, Ms = control_margins(inst, 1.14, 0.454)
    assert m["phase_margin_deg"] == pytest.approx(pm, rel=1e-9)
    assert m["gain_margin"] == pytest.approx(gm, rel=1e-9)
    assert m["Ms"] == pytest.approx(Ms, rel=1e-6)


@pytest.mark.parametrize("spec, gains", [
    ("ah-lag:n=4", None), ("ah-alpha:a=0.5", (1.8, 0.9)), ("ah-nmp:a=1", (0.5, 0.3)),
    ("ah-osc:w0=2", None), ("ah-osc:w0=5", (0.5, 1.5)), ("ah-int:n=2", None),
    ("ah-int:n=1", (0.1, 0.001)),  # round gains whose gain crossover lies exactly on a point of the frequency grid
])  # fmt: skip
def test_delay_free_margins_match_python_control(spec, gains):
    inst = make_plant(spec).instance()
    kp, ki = gains or inst.hand_gains
    m = margins(inst, kp, ki)
    gm, pm, Ms = control_margins(inst, kp, ki)
    assert m["gain_margin"] == pytest.approx(gm, rel=1e-7)
    assert m["phase_margin_deg"] == pytest.approx(pm, rel=1e-7)
    assert m["Ms"] == pytest.approx(Ms, rel=1e-5)


def test_paper_gains_on_the_stepper_keep_the_nyquist_plot_outside_the_unit_circle_around_minus_one():
    # python-control's sm only looks at interior minima of |1 + L| (here 21.3); the supremum of
    # |S| is its high-frequency limit 1, and |1 + L| >= 1 at every frequency
    inst = make_plant("stepper").instance()
    m = margins(inst, 20.0, 40.0)
    gm, pm, _ = control_margins(inst, 20.0, 40.0)
    assert m["gain_margin"] == gm == np.inf
    assert m["phase_margin_deg"] == pytest.approx(pm, rel=1e-7)
    w = np.logspace(-2, 6, 4000)
    assert np.abs(1.0 + np.squeeze((control.tf([20.0, 40.0], [1.0, 0.0]) * control.ss2tf(inst.ss))(1j * w))).min() >= 1.0
    assert m["Ms"] == 1.0


@pytest.mark.parametrize("spec, gains", [("ah-fotd:T=1", (0.5, 0.5)), ("ah-fotd:T=10", None),
                                         ("ah-sotd:T=2", None), ("ah-sotd:T=0.1", (0.2, 0.6))])  # fmt: skip
def test_delay_margins_match_python_control_with_a_high_order_pade(spec, gains):
    inst = make_plant(spec).instance()
    kp, ki = gains or inst.hand_gains
    m = margins(inst, kp, ki)
    gm, pm, Ms = control_margins(inst, kp, ki, pade_order=14)
    assert m["gain_margin"] == pytest.approx(gm, rel=1e-6)
    assert m["phase_margin_deg"] == pytest.approx(pm, rel=1e-6)
    assert m["Ms"] == pytest.approx(Ms, rel=1e-5)


def ultimate(T):
    """Ultimate frequency and gain of e^-s/(1+sT): atan(wT) + w = pi, Ku = sqrt(1 + (wT)^2)."""
    wu = brentq(lambda w: np.arctan(w * T) + w - np.pi, 1e-6, np.pi)
    return wu, np.hypot(1.0, wu * T)


@pytest.mark.parametrize("T", [0.2, 1.0, 5.0])
def test_gain_margin_of_a_p_loop_is_the_analytic_ultimate_gain(T):
    inst = make_plant(f"ah-fotd:T={T}").instance()
    _, Ku = ultimate(T)
    assert margins(inst, 1.0, 0.0)["gain_margin"] == pytest.approx(Ku, rel=1e-9)
    assert margins(inst, 0.5 * Ku, 0.0)["gain_margin"] == pytest.approx(2.0, rel=1e-9)


@pytest.mark.parametrize("spec", ["ah-fotd:T=1", "ah-sotd:T=1", "ah-fotd:T=0.2", "ah-lag:n=4", "ah-nmp:a=2"])
def test_scaling_the_pi_by_its_gain_margin_puts_the_simulated_loop_on_the_stability_boundary(spec):
    inst = make_plant(spec).instance()
    kp, ki = inst.hand_gains
    gm = margins(inst, kp, ki)["gain_margin"]
    X = np.array([[kp, ki]]) * gm * np.array([[0.995], [1.005]])
    assert engine.simulate(inst, X).stable.tolist() == [True, False]


def test_unstable_loop_has_infinite_ms_and_no_nan():
    inst = make_plant("ah-lag:n=3").instance()
    m = margins(inst, 10.0, 1.0)  # above the ultimate gain 8
    assert m["Ms"] == np.inf and m["gain_margin"] < 1.0
    assert not any(np.isnan(v) for v in m.values())


def test_a_pi_cancelling_a_lag_is_an_integrator_loop_with_a_90_degree_phase_margin():
    m = margins(make_plant("ah-lag:n=1").instance(), 1.0, 1.0)  # L = (s + 1)/s * 1/(s + 1) = 1/s, |L(j1)| = 1 on the grid
    assert m["phase_margin_deg"] == pytest.approx(90.0, rel=1e-9)
    assert m["gain_margin"] == math.inf and m["Ms"] == pytest.approx(1.0, rel=1e-9)


def test_a_root_on_a_grid_point_is_found_once():
    from bench.loop.margins import crossings

    grid = np.linspace(0.0, 4.0, 5)
    np.testing.assert_array_equal(crossings(lambda x: x - 2.0, grid), [2.0])  # no sign change between neighbours
    np.testing.assert_allclose(crossings(lambda x: x - 2.5, grid), [2.5])


def test_no_phase_crossover_gives_an_infinite_gain_margin():
    m = margins(make_plant("ah-lag:n=2").instance(), 1.0, 0.5)  # phase never reaches -180 deg
    assert m["gain_margin"] == np.inf and np.isfinite(m["phase_margin_deg"])


def test_evaluate_reports_margins_for_lti_plants_and_null_for_grinding(capsys):
    assert main(["evaluate", "--plant", "ah-lag:n=3", "--kp", "1.14", "--ki", "0.454", "--json"]) == 0
    record = json.loads(capsys.readouterr().out)
    assert record["phase_margin_deg"] == pytest.approx(60.01, abs=0.01)
    assert record["Ms"] == pytest.approx(1.6292, abs=1e-4)
    assert main(["evaluate", "--plant", "ah-lag:n=2", "--kp", "1", "--ki", "0.5", "--json"]) == 0
    out = capsys.readouterr().out
    assert '"gain_margin": Infinity' in out and "NaN" not in out
    assert main(["evaluate", "--plant", "grinding", "--kp", "0.2", "--ki", "13", "--json"]) == 0
    record = json.loads(capsys.readouterr().out)
    assert record["gain_margin"] is None and record["phase_margin_deg"] is None and record["Ms"] is None


@pytest.mark.parametrize("spec, kp, ki", [
    ("ah-lag:n=3", 1e6, 1e6),  # unstable: the crossover lies decades above the plant's corners
    ("stepper", 1e6, 1e6),
    ("stepper:TH=1e-6", 1e4, 1e4),  # stiff: a pole at -1e6
    ("stepper", 1e-12, 1.0),  # the PI zero ki/kp lies nine decades beyond the plant's corners
])  # fmt: skip
def test_margins_of_large_small_and_stiff_loops_match_python_control(spec, kp, ki):
    inst = make_plant(spec).instance()
    gm, pm, *_ = control.stability_margins(inst.ss * control.tf([kp, ki], [1.0, 0.0]))
    m = margins(inst, kp, ki)
    assert m["gain_margin"] == pytest.approx(gm, rel=1e-6)
    assert m["phase_margin_deg"] == pytest.approx(pm, rel=1e-6)


@pytest.mark.parametrize("spec, kp, ki", [
    ("stepper", 0.0, 0.1),  # integral action alone: the crossover, near ki |G(0)|, lies below the plant's corners
    ("ah-lag:n=4", 1e-4, 1e-6),  # a tiny PI: the crossover six decades below the plant's corner
])  # fmt: skip
def test_a_small_integral_gain_crosses_over_on_the_grid(spec, kp, ki):
    inst = make_plant(spec).instance()
    gm, pm, *_ = control.stability_margins(inst.ss * control.tf([kp, ki], [1.0, 0.0]))
    m = margins(inst, kp, ki)
    assert m["phase_margin_deg"] == pytest.approx(pm, rel=1e-6)  # was inf: |L| crossed 1 below the grid
    assert m["gain_margin"] > 1e3 and gm > 1e3  # python-control's, if any, lies where |L| is at rounding level


@pytest.mark.parametrize("kp, ki", [(0.5, 1e-12), (0.1, 1e-13)])
def test_a_crossover_far_below_one_radian_per_second_is_refined_to_its_own_scale(kp, ki):
    # 1/(s+1)^4: the crossover near ki / sqrt(1 - kp^2), solved in log w on L(jw) written out; an absolute tolerance
    # of 1e-14 rad/s left the phase margin 0.03 degrees off at ki = 1e-12
    def loop(w):
        return (kp + ki / (1j * w)) / (1.0 + 1j * w) ** 4

    wc = np.exp(brentq(lambda x: abs(loop(np.exp(x))) - 1.0, np.log(ki) - 5.0, np.log(ki) + 5.0, xtol=1e-14))
    want = 180.0 + np.degrees(np.angle(loop(wc)))
    assert margins(make_plant("ah-lag:n=4").instance(), kp, ki)["phase_margin_deg"] == pytest.approx(want, abs=1e-9)
