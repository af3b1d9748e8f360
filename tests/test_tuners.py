"""The built-in tuners: rule values against hand computations, budget accounting, the PSO claims, ``tunebench tune``."""

import itertools
import json
import logging
import math
import os
import subprocess
import sys

import control
import numpy as np
import pytest

from bench.simulation import engine
from bench.cli import main
from bench.model.contracts import NonlinearInstance
from bench.model.errors import NotApplicable
from bench.loop.fopdt import (
    ILPDT,
    IPDT,
    SOPDT,
    cancel_lead,
    has_ultimate_gain,
    reduce_for_rules,
    reduce_to_fopdt,
    reduce_to_ilpdt,
    reduce_to_ipdt,
    reduce_to_sopdt,
    step_response,
)
from bench.tuning.problem import Problem, problem_for
from bench.model.registry import make_plant
from bench.tuning.run_tuner import run_tuner
from bench.tuning.conformance import fopdt_plant
from tests.conftest import lti_instance
from tuners.hand_pi import HandPI
from tuners import optuna_samplers
from tuners.optuna_samplers import OptunaCMAES, OptunaTPE
from tuners.pso import PSOTuner, StandardPSOTuner
from tuners.rules import AMIGO, IMC, SIMC, ZieglerNichols, amigo_pid, imc_pid, rule_model, simc_pid, ziegler_nichols_pid
from tuners.sampling import GridSearch, RandomSearch, cell_centres
from tuners.scipy_optimisers import DifferentialEvolution, NelderMead


def rng(seed=0):
    return np.random.default_rng(np.random.SeedSequence(seed))


def wide_box(inst, hi=(100.0, 100.0)):
    return Problem(inst, budget=400, bounds=(np.zeros(2), np.array(hi)))


class Recording(Problem):
    """A Problem that keeps every candidate it evaluates."""

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self.seen = []

    def evaluate(self, X):
        self.seen.append(np.atleast_2d(np.asarray(X, dtype=float)).copy())
        return super().evaluate(X)


# --------------------------------------------------------------------------- FOPDT reduction


@pytest.mark.parametrize("num, den, delay, lag, dead", [
    ([1], np.poly(-np.ones(4)), 0.0, 1.5, 2.5),              # Skogestad's half-rule check value: tau = 1.5, theta = 2.5
    ([1], np.poly(-np.ones(8)), 0.0, 1.5, 6.5),              # an 8-fold pole, numerically split by ~2 %
    ([0.05], np.poly([-1, -0.5, -0.1]), 0.3, 10 + 1, 0.3 + 1 + 1),  # lags 10, 2, 1 and a 0.3 s delay
    ([-0.5, 1], np.poly(-np.ones(3)), 0.0, 1.5, 0.5 + 1 + 0.5),  # RHP zero at 2: inverse-response time 0.5 joins the delay
    ([1], [2, 1], 1.0, 2.0, 1.0),                            # already first order plus delay
])  # fmt: skip
def test_half_rule_matches_skogestad_by_hand(num, den, delay, lag, dead):
    model = reduce_to_fopdt(lti_instance(num, den, delay=delay))
    assert model.method == "half-rule"
    np.testing.assert_allclose([model.gain, model.lag, model.delay], [1.0, lag, dead], rtol=1e-9)


def test_left_half_plane_zero_follows_skogestads_rules_on_his_example():
    # Skogestad (2003): (-0.3s+1)(0.08s+1)/((2s+1)(s+1)(0.4s+1)(0.2s+1)(0.05s+1)^3); the 0.08 lead
    # cancels against the 0.2 lag (rule T3) leaving a 0.12 lag, so T = 2 + 1/2 and
    # L = 1/2 + 0.4 + 0.12 + 3 (0.05) + 0.3 = 1.47 (a step fit would give 1.631)
    num = np.polymul([-0.3, 1], [0.08, 1])
    den = np.polymul(np.polymul([2, 1], [1, 1]), np.polymul(np.polymul([0.4, 1], [0.2, 1]), np.poly([-20.0] * 3) / 8000))
    model = reduce_to_fopdt(lti_instance(num, den))
    assert model.method == "half-rule"
    np.testing.assert_allclose([model.gain, model.lag, model.delay], [1.0, 2.5, 1.47], rtol=1e-9)


@pytest.mark.parametrize("t0, lags, theta, factor, left", [
    (0.5, [1.0, 0.25], 0.5, 1.0, [0.25, 0.5]),     # T3: tau0 = 1 >= t0, 5 theta above tau0
    (0.5, [1.0, 0.25], 0.05, 0.5, [0.25]),         # T2: tau0 = 1 >= t0 = 0.5 >= 5 theta: the lead becomes the gain t0/tau0
    (0.5, [0.3, 0.25], 0.2, 0.5 / 0.3, [0.25]),    # no lag above t0: the closest below, and tau0 >= theta: T1
    (5.0, [1.0, 0.25], 0.125, 5.0, [0.25]),        # T1: t0 >= tau0 >= theta
    (5.0, [1.0, 0.25], 2.0, 2.5, [0.25]),          # T1a: t0 >= theta >= tau0, factor t0/theta
    (0.5, [0.2], 2.0, 1.0, []),                    # T1b: theta >= t0 >= tau0: lead and lag cancel
])  # fmt: skip
def test_each_of_skogestads_lead_rules(t0, lags, theta, factor, left):
    f, rest = cancel_lead(t0, np.array(lags), theta)
    assert f == pytest.approx(factor, rel=1e-12)
    np.testing.assert_allclose(np.sort(rest), np.sort(left), rtol=1e-12)


def test_step_fit_passes_through_the_two_points_of_the_true_response():
    # lightly damped (complex poles) plant with a delay: the two-point fit; its FOPDT response
    # K(1 - exp(-(t - L)/T)) reaches 28.3 % at t = L + T/3 and 63.2 % at t = L + T, so the plant must too
    inst = lti_instance([4.0], [1.0, 1.2, 4.0], delay=0.5)
    model = reduce_to_fopdt(inst)
    assert model.method == "step-fit" and model.delay > 0.5
    t = np.array([model.delay + model.lag / 3.0, model.delay + model.lag]) - inst.delay
    y = control.step_response(control.tf([4.0], [1.0, 1.2, 4.0]), T=np.linspace(0, 20, 40001)).outputs.squeeze()
    grid = np.linspace(0, 20, 40001)
    np.testing.assert_allclose(np.interp(t, grid, y), [1 - np.exp(-1 / 3), 1 - np.exp(-1)], atol=2e-3)


@pytest.mark.parametrize(
    "num, den", [([4.0], [1.0, 1.2, 4.0]), ([1.0, 0.5], np.poly([-1, -1, -1, -1])), ([-1.0, 1.0], [1.0, 0.2, 1.0, 0.3])]
)
def test_the_doubling_step_response_is_python_controls(num, den):
    # lightly damped, a fourfold pole with a zero, an inverse response: x[k+m] = Ad^m x[k] + x[m] by matrix products
    inst = lti_instance(num, den)
    t = np.linspace(0.0, 40.0, 20001)
    expected = control.step_response(control.tf(num, den), T=t).outputs.squeeze()
    np.testing.assert_allclose(step_response(inst, t[1], len(t)), expected, rtol=0, atol=1e-11 * np.abs(expected).max())
    assert len(step_response(inst, t[1], 5)) == 5 and step_response(inst, t[1], 1).tolist() == [0.0]


def test_ultimate_gain_exists_only_where_the_phase_reaches_minus_180():
    assert not has_ultimate_gain(lti_instance([1], [1, 1]))
    assert not has_ultimate_gain(lti_instance([1], np.poly([-1, -2])))
    assert has_ultimate_gain(lti_instance([1], np.poly([-1, -2, -3])))
    assert has_ultimate_gain(lti_instance([1], [1, 1], delay=0.1))


@pytest.mark.parametrize("num, den, words", [
    ([1], [1, -1], "unstable"),
    ([1], [1, 1, 0], "integrating"),
    ([-1], [1, 1], "DC gain"),
])  # fmt: skip
def test_reduction_refuses_plants_outside_the_rules_premise(num, den, words):
    with pytest.raises(NotApplicable, match=words):
        reduce_to_fopdt(lti_instance(num, den))


@pytest.mark.parametrize("num, den, delay, kv, dead", [
    ([1], np.polymul([1, 0], np.poly(-np.ones(3))), 0.0, 1.0, 0.5 + 2.0),  # 1/(s(s+1)^3): the first lag halved, the rest delay
    ([2], [2, 1, 0], 0.3, 2.0, 0.3 + 1.0),                                # 2/(s(2s+1)), delay 0.3
    ([-0.5, 1], np.polymul([1, 0], [1, 1]), 0.0, 1.0, 0.5 + 0.5),        # RHP zero at 2 joins the delay
])  # fmt: skip
def test_integrating_half_rule_matches_skogestad_by_hand(num, den, delay, kv, dead):
    model = reduce_for_rules(lti_instance(num, den, delay=delay))
    assert isinstance(model, IPDT) and model.method == "half-rule"
    np.testing.assert_allclose([model.velocity_gain, model.delay], [kv, dead], rtol=1e-9)


def test_integrating_ramp_asymptote_matches_the_simulated_step_response():
    # complex poles: no half rule; the step response of Kv G0(s)/s approaches Kv (t - L), checked on
    # python-control's own step response (the delay added to the delay-free asymptote)
    num, den, delay = [3.0], np.polymul([1, 0], [1.0, 0.8, 4.0]), 0.2
    model = reduce_to_ipdt(lti_instance(num, den, delay=delay))
    t = np.linspace(0.0, 60.0, 60001)
    y = control.step_response(control.tf(num, den), T=t).outputs.squeeze()
    kv, lag = 3.0 / 4.0, (y[-1] - 0.75 * t[-1]) / -0.75
    assert model.method == "ramp-asymptote"
    np.testing.assert_allclose([model.velocity_gain, model.delay], [kv, delay + lag], rtol=1e-6)


@pytest.mark.parametrize("num, den, delay, kv, lag, dead", [
    ([1], np.polymul([1, 0], [1, 1]), 0.0, 1.0, 1.0, 0.0),                # 1/(s(s+1)): the lag kept whole, no delay left
    ([1], np.polymul([1, 0], np.poly(-np.ones(2))), 0.0, 1.0, 1.5, 0.5),  # 1/(s(s+1)^2): T = 1 + 1/2, L = 1/2
    ([1], np.polymul([1, 0], np.poly(-np.ones(3))), 0.0, 1.0, 1.5, 1.5),  # 1/(s(s+1)^3): T = 1 + 1/2, L = 1/2 + 1
    ([2], np.polymul([1, 0], np.polymul([2, 1], [0.5, 1])), 0.3, 2.0, 2.25, 0.55),  # 2 e^{-0.3s}/(s(2s+1)(0.5s+1))
])  # fmt: skip
def test_integrating_half_rule_to_second_order_matches_skogestad_by_hand(num, den, delay, kv, lag, dead):
    model = reduce_to_ilpdt(lti_instance(num, den, delay=delay))
    assert isinstance(model, ILPDT) and model.method == "half-rule"
    np.testing.assert_allclose([model.velocity_gain, model.lag, model.delay], [kv, lag, dead], rtol=1e-9, atol=1e-12)


def test_integrating_second_order_model_without_the_half_rule_is_the_ramp_asymptote_with_no_lag():
    inst = lti_instance([3.0], np.polymul([1, 0], [1.0, 0.8, 4.0]), delay=0.2)
    model, first = reduce_to_ilpdt(inst), reduce_to_ipdt(inst)
    assert model == ILPDT(first.velocity_gain, 0.0, first.delay, "ramp-asymptote")


@pytest.mark.parametrize("num, den, words", [
    ([1], [1, 0], "no delay"),                  # a pure integrator: nothing for the rules to scale by
    ([1], [1, 0, 0], "integrating"),            # two integrators are outside both models
    ([-1], [1, 1, 0], "velocity gain"),
])  # fmt: skip
def test_integrating_rules_refuse_plants_outside_their_premise(num, den, words):
    with pytest.raises(NotApplicable, match=words):
        rule_model(lti_instance(num, den))


def test_reduction_refuses_a_nonlinear_plant():
    inst = make_plant("grinding").instance()
    assert isinstance(inst, NonlinearInstance)
    with pytest.raises(NotApplicable, match="nonlinear"):
        reduce_to_fopdt(inst)


# --------------------------------------------------------------------------- the rules


def test_simc_on_four_lags_gives_the_design_check_values():
    # Skogestad (2003): SIMC on 1/(s+1)^4 by the half rule: tau = 1.5, theta = 2.5, Kc = 0.30, Ti = 1.5
    result = SIMC().tune(wide_box(lti_instance([1], np.poly(-np.ones(4)), horizon=60.0, dt=0.01)), rng())
    kp, ki = result.controller.values
    assert kp == pytest.approx(0.30, rel=1e-9) and kp / ki == pytest.approx(1.5, rel=1e-9)
    assert result.n_evals == 1 and result.extra["clipped"] is False and np.isfinite(result.cost)


@pytest.mark.parametrize("tuner, kp, ti", [
    # e^{-s}/(1+2s): K = 1, T = 2, L = 1, worked by hand from the rules' published formulas
    (ZieglerNichols(), 0.9 * 2 / 1, 3.33),
    (SIMC(), 2 / (1 + 1), min(2, 4 * 2)),
    (AMIGO(), 0.15 + (0.35 - 2 / 9) * 2, 0.35 + 13 * 4 / (4 + 24 + 7)),
    (IMC(), (4 + 1) / (2 * 1.7), 2 + 0.5),  # lambda = 1.7 L by default
    (IMC(lambda_ratio=2.0), (4 + 1) / 4, 2 + 0.5),
    (SIMC(tau_c_ratio=3.0), 2 / (3 + 1), min(2, 4 * 4)),
])  # fmt: skip
def test_rules_on_first_order_plus_delay(tuner, kp, ti):
    result = tuner.tune(wide_box(fopdt_plant()), rng())
    np.testing.assert_allclose(result.controller.values, [kp, kp / ti], rtol=1e-12)
    assert result.extra["model"] == {"K": 1.0, "T": 2.0, "L": 1.0, "method": "half-rule"}


@pytest.mark.parametrize("tuner, kp, ti", [
    # 2 e^{-0.3 s}/(s(2s+1)): Kv = 2, L = 0.3 + 1 = 1.3, worked by hand from the rules' published integrating forms
    (ZieglerNichols(), 0.9 / (2 * 1.3), 3.33 * 1.3),                     # a = Kv L
    (SIMC(), 1 / (2 * 2.6), 4 * 2.6),                                      # tau_c = L
    (AMIGO(), 0.35 / (2 * 1.3), 13.4 * 1.3),
    (IMC(), (2 * 1.7 * 1.3 + 1.3) / (2 * (2.7 * 1.3) ** 2), 2 * 1.7 * 1.3 + 1.3),  # lambda = 1.7 L
])  # fmt: skip
def test_rules_on_integrating_plus_delay(tuner, kp, ti):
    result = tuner.tune(wide_box(lti_instance([2], [2, 1, 0], delay=0.3, horizon=200.0, dt=0.01)), rng())
    np.testing.assert_allclose(result.controller.values, [kp, kp / ti], rtol=1e-9)
    assert result.extra["model"]["method"] == "half-rule" and np.isfinite(result.cost)


@pytest.mark.parametrize("spec, rule, expected", [
    # e^{-s}/(1+s): K = T = L = 1; parallel (kp, ki = kp/Ti, kd = kp Td, tf = Td/10), worked by hand
    ("ah-fotd:T=1", lambda m1, m2: ziegler_nichols_pid(m1), (1.2, 1.2 / 2, 1.2 * 0.5, 0.05)),
    ("ah-fotd:T=1", lambda m1, m2: amigo_pid(m1), (0.65, 0.65 / (1.2 / 1.1), 0.65 * 0.5 / 1.3, 0.5 / 13)),
    # IMC: Kc K = (2T + L)/(2 lambda + L), Ti = T + L/2, Td = T L/(2T + L)
    ("ah-fotd:T=1", lambda m1, m2: imc_pid(m1, 0.8), (3 / 2.6, (3 / 2.6) / 1.5, (3 / 2.6) / 3, 1 / 30)),
    ("ah-fotd:T=1", lambda m1, m2: simc_pid(m2, 1.0), (0.5, 0.5, 0.0, 0.0)),  # T2 = 0: SIMC's PID is its PI
    # e^{-s}/(1+s)^2: first order by the half rule K = 1, T = 1.5, L = 1.5; second order T1 = T2 = L = 1
    ("ah-sotd:T=1", lambda m1, m2: ziegler_nichols_pid(m1), (1.2, 1.2 / 3, 1.2 * 0.75, 0.075)),
    ("ah-sotd:T=1", lambda m1, m2: amigo_pid(m1), (0.65, 0.65 / (1.8 / 1.65 * 1.5), 0.65 * 1.125 / 1.95, 1.125 / 19.5)),
    ("ah-sotd:T=1", lambda m1, m2: imc_pid(m1, 1.2), (4.5 / 3.9, (4.5 / 3.9) / 2.25, (4.5 / 3.9) * 0.5, 0.05)),
    # tau_c = L = 1: Kc = 1/2, tau_I = min(1, 8) = 1, tau_D = 1 -> Kp = 1, Ti = 2, Td = 1/2
    ("ah-sotd:T=1", lambda m1, m2: simc_pid(m2, 1.0), (1.0, 0.5, 0.5, 0.05)),
])  # fmt: skip
def test_pid_rules_reproduce_their_formulas(spec, rule, expected):
    inst = make_plant(spec).instance()
    np.testing.assert_allclose(rule(rule_model(inst), reduce_to_sopdt(inst)), expected, rtol=1e-12)


PIDF_ON_DELAYED_LAGS = [
    # e^{-s}/(1+s): K = T = L = 1; (kp, ki = kp/Ti, kd = kp Td, tf = Td/10), worked by hand from the published PID forms
    (ZieglerNichols(), "ah-fotd:T=1", (1.2, 1.2 / 2, 1.2 * 0.5, 0.5 / 10)),
    (AMIGO(), "ah-fotd:T=1", (0.2 + 0.45, 0.65 / (1.2 / 1.1 * 1), 0.65 * 0.5 / 1.3, 0.5 / 1.3 / 10)),
    # lambda = 1.7: Kc = (2 + 1)/(3.4 + 1), Ti = 1 + 1/2, Td = 1/(2 + 1)
    (IMC(), "ah-fotd:T=1", (3 / 4.4, 3 / 4.4 / 1.5, 3 / 4.4 / 3, 1 / 30)),
    # the second-order model has T2 = 0: tau_c = L = 1, Kc = 1/2, tau_I = min(1, 8), tau_D = 0 (SIMC's PI)
    (SIMC(), "ah-fotd:T=1", (0.5, 0.5, 0.0, 0.0)),
    # e^{-s}/(1+s)^2: first order K = 1, T = 1.5, L = 1.5; second order T1 = T2 = 1, L = 1
    (ZieglerNichols(), "ah-sotd:T=1", (1.2 * 1.5 / 1.5, 1.2 / 3, 1.2 * 0.75, 0.075)),
    (AMIGO(), "ah-sotd:T=1", (0.2 + 0.45, 0.65 / (1.8 / 1.65 * 1.5), 0.65 * 0.75 * 1.5 / 1.95, 0.75 * 1.5 / 1.95 / 10)),
    # lambda = 1.7 * 1.5 = 2.55: Kc = (3 + 1.5)/(5.1 + 1.5), Ti = 1.5 + 0.75, Td = 2.25/4.5
    (IMC(), "ah-sotd:T=1", (4.5 / 6.6, 4.5 / 6.6 / 2.25, 4.5 / 6.6 * 0.5, 0.05)),
    # tau_c = L = 1: Kc = 1/2, tau_I = min(1, 8) = 1, tau_D = 1 -> Kp = 1/2 (1 + 1), Ti = 2, Td = 1/2
    (SIMC(), "ah-sotd:T=1", (1.0, 0.5, 0.5, 0.05)),
]


@pytest.mark.parametrize("tuner, spec, expected", PIDF_ON_DELAYED_LAGS)
def test_rule_tuners_give_their_pid_form_as_a_parallel_pidf(tuner, spec, expected):
    problem = problem_for(tuner, make_plant(spec).instance(), budget=5, controller="pidf")
    result = run_tuner(tuner, problem, rng())
    assert result.status == "ok" and result.n_evals == 1 and np.isfinite(result.cost), result.message
    np.testing.assert_allclose(result.extra["rule_gains"], expected, rtol=1e-12)
    # every one lies in the box, but SIMC's tf = 0 with kd = 0, where the filter acts on nothing: it takes the box's floor
    floor = problem.bounds[0][3]
    np.testing.assert_allclose(result.controller.values, expected[:3] + (expected[3] or floor,), rtol=1e-12)
    assert result.controller.kind == "pidf" and result.extra["clipped"] is False and result.message == ""


@pytest.mark.parametrize("tuner, spec, expected", PIDF_ON_DELAYED_LAGS)
def test_rule_tuners_give_the_same_feedback_as_a_pid2_with_the_derivative_on_the_measurement(tuner, spec, expected):
    pidf = run_tuner(tuner, problem_for(tuner, make_plant(spec).instance(), budget=5, controller="pidf"), rng())
    pid2 = run_tuner(tuner, problem_for(tuner, make_plant(spec).instance(), budget=5, controller="pid2"), rng())
    assert pid2.status == "ok" and pid2.controller.kind == "pid2"
    assert pid2.controller.values == pidf.controller.values + (1.0, 0.0)  # b = 1, c = 0
    assert pid2.extra["rule_gains"] == pidf.extra["rule_gains"] + [1.0, 0.0] and pid2.extra["model"] == pidf.extra["model"]
    np.testing.assert_allclose(pid2.extra["rule_gains"], expected + (1.0, 0.0), rtol=1e-12)


@pytest.mark.parametrize("tuner, spec, plant, loop", [
    # SIMC's cascade PID cancels both lags: with tau_I = T1 the loop is e^{-Ls}/((tau_c + L) s), tau_c = L = 1
    (SIMC(), "ah-sotd:T=1", lambda s: 1 / (s + 1) ** 2, lambda s: 1 / (2 * s)),
    # IMC's PID on the first-order Pade model cancels it up to its all-pass: (1 - Ls/2)/((lambda + L/2) s), lambda = 1.7
    (IMC(), "ah-fotd:T=1", lambda s: (1 - s / 2) / ((s + 1) * (1 + s / 2)), lambda s: (1 - s / 2) / (2.2 * s)),
])  # fmt: skip
def test_pid_rules_are_the_loops_they_are_designed_for(tuner, spec, plant, loop):
    result = run_tuner(tuner, problem_for(tuner, make_plant(spec).instance(), budget=1, controller="pidf"), rng())
    kp, ki, kd, _ = result.extra["rule_gains"]
    s = control.tf("s")
    omega = np.logspace(-2, 2, 9)
    designed = control.frequency_response((kp + ki / s + kd * s) * plant(s), omega).complex.squeeze()
    np.testing.assert_allclose(designed, control.frequency_response(loop(s), omega).complex.squeeze(), rtol=1e-9)


def test_simc_pid_on_a_step_fit_model_is_its_pi():
    # complex poles: no half rule to second order, the step-fit first-order model with T2 = 0
    inst = lti_instance([4.0], [1.0, 1.2, 4.0], delay=0.5, horizon=20.0, dt=0.01)
    first = reduce_to_fopdt(inst)
    assert reduce_to_sopdt(inst) == reduce_to_sopdt(inst, first) == SOPDT(first.gain, first.lag, 0.0, first.delay, "step-fit")
    pi = run_tuner(SIMC(), wide_box(inst), rng())
    pid = run_tuner(SIMC(), Problem(inst, budget=1, controller="pidf"), rng())
    assert pid.extra["rule_gains"] == pi.extra["rule_gains"] + [0.0, 0.0]


def test_simc_pid_uses_the_second_order_model():
    result = run_tuner(SIMC(), problem_for(SIMC(), make_plant("ah-sotd:T=1").instance(), budget=1, controller="pidf"), rng())
    assert result.extra["model"] == {"K": 1.0, "T1": 1.0, "T2": 1.0, "L": 1.0, "method": "half-rule"}


@pytest.mark.parametrize("tuner, n, expected", [
    # 1/(s(s+1)^n): Kv = 1, first-order L = 0.5, 1.5, 2.5; worked by hand from the published integrating PID forms
    # Ziegler-Nichols, a = Kv L: Kp = 1.2/a, Ti = 2 L, Td = L/2
    (ZieglerNichols(), 1, (1.2 / 0.5, 1.2 / 0.5 / 1.0, 1.2 / 0.5 * 0.25, 0.025)),
    (ZieglerNichols(), 2, (1.2 / 1.5, 1.2 / 1.5 / 3.0, 1.2 / 1.5 * 0.75, 0.075)),
    (ZieglerNichols(), 3, (1.2 / 2.5, 1.2 / 2.5 / 5.0, 1.2 / 2.5 * 1.25, 0.125)),
    # AMIGO: K = 0.45/(Kv L), Ti = 8 L, Td = L/2
    (AMIGO(), 1, (0.45 / 0.5, 0.45 / 0.5 / 4.0, 0.45 / 0.5 * 0.25, 0.025)),
    (AMIGO(), 2, (0.45 / 1.5, 0.45 / 1.5 / 12.0, 0.45 / 1.5 * 0.75, 0.075)),
    (AMIGO(), 3, (0.45 / 2.5, 0.45 / 2.5 / 20.0, 0.45 / 2.5 * 1.25, 0.125)),
    # SIMC on Kv e^{-Ls}/(s(T2 s + 1)): Kc = 1/(Kv (tau_c + L)), tau_I = 4 (tau_c + L), tau_D = T2, then
    # Kp = Kc (1 + tau_D/tau_I), Ti = tau_I + tau_D, Td = tau_I tau_D/Ti.
    # n = 1: T2 = 1, L = 0, so tau_c = the first-order L = 0.5: Kc = 2, tau_I = 2 -> Kp = 3, Ti = 3, Td = 2/3
    (SIMC(), 1, (3.0, 1.0, 2.0, 2 / 30)),
    # n = 2: T2 = 1.5, L = 0.5 = tau_c: Kc = 1, tau_I = 4 -> Kp = 1.375, Ti = 5.5, Td = 6/5.5
    (SIMC(), 2, (1.375, 1.375 / 5.5, 1.375 * 6 / 5.5, 0.6 / 5.5)),
    # n = 3: T2 = 1.5, L = 1.5 = tau_c: Kc = 1/3, tau_I = 12 -> Kp = 0.375, Ti = 13.5, Td = 18/13.5
    (SIMC(), 3, (0.375, 0.375 / 13.5, 0.375 * 18 / 13.5, 1.8 / 13.5)),
])  # fmt: skip
def test_rule_pid_forms_on_integrating_plants(tuner, n, expected):
    for controller in ("pidf", "pid2"):
        problem = problem_for(tuner, make_plant(f"ah-int:n={n}").instance(), budget=1, controller=controller)
        result = run_tuner(tuner, problem, rng())
        assert result.status == "ok" and np.isfinite(result.cost), result.message
        np.testing.assert_allclose(result.extra["rule_gains"][:4], expected, rtol=1e-12)
        values = np.array(result.controller.values)
        assert np.all(np.isfinite(values)) and np.all(values[:4] > 0)
        np.testing.assert_allclose(values, np.clip(result.extra["rule_gains"], *problem.bounds), rtol=1e-12)


def test_imc_has_no_pid_form_for_an_integrating_model():
    result = run_tuner(IMC(), problem_for(IMC(), make_plant("ah-int:n=2").instance(), budget=1, controller="pidf"), rng())
    assert result.status == "not-applicable" and result.n_evals == 0
    assert "integrating" in result.message and "Rivera, Morari and Skogestad" in result.message


@pytest.mark.parametrize("rule", [ZieglerNichols, SIMC, AMIGO, IMC])
def test_rule_tuners_tune_the_pi_and_both_pid_families_only(rule):
    assert all(rule.tunes(f) for f in ("pi", "pidf", "pid2")) and not rule.tunes("fuzzy-pi")


@pytest.mark.parametrize("tuner, controller, expected", [
    # 1/(s+1): no delay, so tau_c = T/5 = 0.2: Kc = 1/0.2 = 5, Ti = min(1, 4 * 0.2) = 0.8
    (SIMC(), "pi", (5.0, 5.0 / 0.8)),
    (SIMC(tau_c_ratio=2.0), "pi", (2.5, 2.5 / min(1.0, 1.6))),
    (SIMC(), "pidf", (5.0, 5.0 / 0.8, 0.0, 0.0)),  # the second-order model has T2 = 0 too
])  # fmt: skip
def test_simc_on_a_delay_free_lag_takes_a_fifth_of_the_lag_for_tau_c(tuner, controller, expected):
    problem = problem_for(tuner, make_plant("ah-lag:n=1").instance(), budget=1, controller=controller)
    result = run_tuner(tuner, problem, rng())
    assert result.status == "ok" and np.isfinite(result.cost) and result.extra["clipped"] is False
    np.testing.assert_allclose(result.extra["rule_gains"], expected, rtol=1e-12)
    assert result.extra["model"]["L"] == 0.0


def test_simc_pid_without_a_second_order_delay_takes_the_first_order_one():
    # 1/(s+1)^2: second order T1 = T2 = 1, L = 0; first order L = 1/2 = tau_c:
    # Kc = 1/0.5 = 2, tau_I = min(1, 2) = 1, tau_D = 1 -> Kp = 2 (1 + 1), Ti = 2, Td = 1/2
    result = run_tuner(SIMC(), problem_for(SIMC(), make_plant("ah-lag:n=2").instance(), budget=1, controller="pidf"), rng())
    np.testing.assert_allclose(result.extra["rule_gains"], (4.0, 2.0, 2.0, 0.05), rtol=1e-12)


@pytest.mark.parametrize("rule", [ZieglerNichols, AMIGO, IMC])
@pytest.mark.parametrize("controller", ["pi", "pidf"])
def test_rules_other_than_simc_stay_not_applicable_without_a_delay(rule, controller):
    result = run_tuner(rule(), problem_for(rule(), make_plant("ah-lag:n=1").instance(), budget=1, controller=controller), rng())
    assert result.status == "not-applicable" and "negligible delay" in result.message


@pytest.mark.parametrize("rule", [ZieglerNichols, SIMC, AMIGO, IMC])
@pytest.mark.parametrize("controller", ["pidf", "pid2"])
def test_pid_rules_are_not_applicable_on_stepper_with_the_reason(rule, controller, stepper):
    result = run_tuner(rule(), problem_for(rule(), stepper, budget=1, controller=controller), rng())
    assert result.status == "not-applicable" and "no dead time" in result.message and "no ultimate gain" in result.message


def test_simc_has_no_time_scale_on_a_pure_integrator():
    result = run_tuner(SIMC(), Problem(lti_instance([1], [1, 0]), budget=1), rng())
    assert result.status == "not-applicable" and "no time scale" in result.message


def test_second_order_half_rule_matches_skogestad_by_hand():
    # 1/(s+1)^4 to second order: T1 = 1, T2 = 1 + 1/2, L = 1/2 + 1; his worked example keeps the same split
    model = reduce_to_sopdt(lti_instance([1], np.poly(-np.ones(4))))
    np.testing.assert_allclose([model.gain, model.lag, model.lag2, model.delay], [1.0, 1.0, 1.5, 1.5], rtol=1e-9)


@pytest.mark.parametrize("rule", [ZieglerNichols, SIMC, AMIGO, IMC])
def test_rules_are_not_applicable_on_stepper_with_the_reason(rule, stepper):
    result = run_tuner(rule(), Problem(stepper, budget=10), rng())
    assert result.status == "not-applicable" and result.n_evals == 0
    assert "no dead time" in result.message and "no ultimate gain" in result.message


def test_rules_are_not_applicable_on_a_delay_free_first_order_lag():
    with pytest.raises(NotApplicable, match="negligible delay"):
        rule_model(lti_instance([1], [2, 1]))


def test_rule_gains_outside_the_box_are_clipped_and_reported():
    problem = Problem(fopdt_plant(), budget=5, bounds=(np.zeros(2), np.array([1.0, 0.3])))
    result = run_tuner(ZieglerNichols(), problem, rng())
    assert result.status == "ok" and result.controller.values == (1.0, 0.3)
    assert result.extra["clipped"] is True and result.extra["rule_gains"] == pytest.approx([1.8, 1.8 / 3.33])
    assert "clipped" in result.message and result.n_evals == 1


# --------------------------------------------------------------------------- the search tuners


def test_hand_pi_is_the_paper_gains_at_their_evaluate_cost(stepper, capsys):
    result = HandPI().tune(Problem(stepper, budget=400), rng())
    assert result.controller.values == (20.0, 40.0) and result.n_evals == 1
    assert main(["evaluate", "--plant", "stepper", "--kp", "20", "--ki", "40", "--json"]) == 0
    assert result.cost == json.loads(capsys.readouterr().out)["ITSE"]


def test_random_search_evaluates_the_generators_uniform_draws(stepper):
    problem = Recording(stepper, budget=250)
    RandomSearch().tune(problem, rng(4))
    lo, hi = stepper.bounds
    expected = rng(4).uniform(lo, hi, size=(250, 2))  # two batches of 100 and one of 50 draw the same stream
    np.testing.assert_array_equal(np.concatenate(problem.seen), expected)


def test_grid_search_evaluates_the_cell_centres(stepper):
    problem = Recording(stepper, budget=12)
    result = GridSearch().tune(problem, rng())
    (X,) = problem.seen
    assert result.extra["grid"] == [4, 3] and len(X) == 12
    np.testing.assert_allclose(
        sorted(map(tuple, X)), list(itertools.product([12.5, 37.5, 62.5, 87.5], [1000 / 6, 500.0, 5000 / 6]))
    )
    np.testing.assert_allclose(cell_centres(np.zeros(2), np.ones(2), (2, 1)), [[0.25, 0.5], [0.75, 0.5]])


def test_pso_makes_budget_over_particles_iterations_inside_the_box(stepper):
    for tuner in (PSOTuner(), PSOTuner(boundary="reflective", velocity_clamp=None), StandardPSOTuner(n_particles=7)):
        problem = Recording(stepper, budget=50)
        result = tuner.tune(problem, rng(2))
        n = tuner.n_particles
        assert [len(X) for X in problem.seen] == [n] * (50 // n)
        assert result.extra == {"n_particles": n, "iterations": 50 // n}
        X = np.concatenate(problem.seen)
        assert np.all(X >= stepper.bounds[0]) and np.all(X <= stepper.bounds[1])


def test_pso_swarm_shrinks_to_a_budget_smaller_than_the_swarm(stepper):
    result = PSOTuner().tune(Problem(stepper, budget=6), rng())
    assert result.n_evals == 6 and result.extra == {"n_particles": 6, "iterations": 1}


def test_pso_survives_a_box_where_every_loop_is_unstable():
    # e^{-s}/(1+2s) has an ultimate gain of about 4.7, so no PI with kp >= 5 is stable; pyswarms kept no
    # personal best when every first cost was inf and failed on an empty array
    problem = Problem(fopdt_plant(), budget=60, bounds=(np.array([5.0, 0.0]), np.array([60.0, 60.0])))
    result = run_tuner(PSOTuner(n_particles=10), problem, rng(0))
    assert result.status == "ok", result.message
    assert math.isinf(result.cost) and result.n_evals == 60


@pytest.mark.parametrize("seed", range(5))
def test_pso_beats_hand_pi_on_stepper_for_itse(stepper, seed):
    hand = run_tuner(HandPI(), Problem(stepper, budget=400), rng(seed))
    pso = run_tuner(PSOTuner(), Problem(stepper, budget=400), rng(seed))
    assert pso.status == hand.status == "ok"
    assert pso.cost < hand.cost / 10  # measured: about 2.2e-7 against 2.75e-5


def test_pso_leaves_logging_and_the_working_directory_alone(tmp_path):
    # a fresh interpreter: pyswarms configures logging when imported and whenever an optimiser is built
    script = (
        "import logging, numpy as np\n"
        "root = logging.getLogger(); marker = logging.NullHandler(); root.addHandler(marker); root.setLevel(logging.ERROR)\n"
        "from plants.stepper import Stepper\nfrom bench.tuning.problem import Problem\nfrom tuners.pso import PSOTuner\n"
        "PSOTuner().tune(Problem(Stepper().instance(), budget=40), np.random.default_rng(0))\n"
        "assert root.handlers == [marker] and root.level == logging.ERROR, (root.handlers, root.level)\n"
        "assert not marker.__dict__.get('_closed'), 'handler closed'\n"
    )
    env = {k: v for k, v in os.environ.items() if k != "LOG_CFG"}
    env["PYTHONPATH"] = os.pathsep.join([os.getcwd(), *filter(None, [env.get("PYTHONPATH")])])
    done = subprocess.run([sys.executable, "-W", "error", "-c", script], cwd=tmp_path, env=env, capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    assert done.stderr == "" and list(tmp_path.iterdir()) == []


def test_differential_evolution_stops_at_the_last_generation_that_fits(stepper):
    problem = Recording(stepper, budget=100)
    result = DifferentialEvolution().tune(problem, rng())
    assert [len(X) for X in problem.seen] == [30, 30, 30]  # population 15 x 2; a fourth generation would not fit
    assert result.n_evals == 90


def test_differential_evolution_shrinks_its_population_to_a_small_budget(stepper):
    problem = Recording(stepper, budget=12)
    DifferentialEvolution().tune(problem, rng())
    assert [len(X) for X in problem.seen] == [12]


# ah-osc:w0=10 in a box where about 0.9 % of the gains give a stable loop: the first population is all unstable
SPARSE_BOX = ((1.9, 3.0), (4.69, 6.2))


@pytest.mark.parametrize("popsize, spent", [(15, 390), (20, 400)])
def test_differential_evolution_does_not_evaluate_an_all_unstable_population_again(popsize, spent):
    # scipy takes a population whose energies are all inf for one not evaluated yet, and evaluated it again at
    # every generation (seed 1: 390 evaluations, 209 points); unstable candidates are now finite to it, and 40
    # equal ones (their standard deviation exactly 0) are not a converged population
    problem = Recording(make_plant("ah-osc:w0=10").instance(), budget=400, bounds=SPARSE_BOX)
    DifferentialEvolution(popsize=popsize).tune(problem, rng(1))
    first = Problem(problem.instance, budget=2 * popsize, bounds=SPARSE_BOX).evaluate(problem.seen[0])
    assert not np.isfinite(first).any()
    assert problem.n_evals == spent and not any(np.array_equal(a, b) for a, b in itertools.combinations(problem.seen, 2))


def test_differential_evolution_is_not_applicable_below_its_smallest_population():
    # scipy's population is max(5, popsize x dim): a pid2 has 6 parameters
    problem = Problem(make_plant("ah-fotd:T=2").instance(), budget=5, controller="pid2")
    result = run_tuner(DifferentialEvolution(), problem, rng())
    assert result.status == "not-applicable" and "at least 6" in result.message and result.n_evals == 0


@pytest.mark.parametrize("spec, budget, constraints", [("ah-int:n=3", 400, []), ("ah-fotd:T=1", 400, ["Ms<=1.4"]),
                                                       ("ah-osc:w0=10", 400, [])])  # fmt: skip
def test_nelder_mead_never_evaluates_a_point_twice(spec, budget, constraints):
    # scipy asks again for a continued simplex's vertices, for points clipped onto a face and for shrink points
    # (ah-int:n=3: 129 evaluations of 89 points)
    bounds = SPARSE_BOX if spec == "ah-osc:w0=10" else None
    problem = Recording(make_plant(spec).instance(), budget=budget, constraints=constraints, bounds=bounds)
    NelderMead().tune(problem, rng())
    points = np.vstack(problem.seen)
    assert len(np.unique(points, axis=0)) == len(points) == problem.n_evals <= budget


def test_nelder_mead_on_a_small_budget_starts_from_a_design_not_the_box_centre():
    # budget 15: two cells per axis fit in half of it; the centre of ah-fotd:T=2's box alone is an unstable loop
    inst = make_plant("ah-fotd:T=2").instance()
    problem = Recording(inst, budget=15)
    result = NelderMead().tune(problem, rng())
    np.testing.assert_allclose(problem.seen[0], cell_centres(*problem.bounds, (2, 2)))
    assert not engine.simulate(inst, [np.mean(inst.bounds, axis=0)]).stable[0] and np.isfinite(result.cost)


def test_nelder_mead_starts_from_the_best_point_of_its_design_and_stops_at_the_budget():
    problem = Recording(fopdt_plant(), budget=64)
    result = NelderMead().tune(problem, rng())
    lo, hi = problem.bounds
    np.testing.assert_allclose(problem.seen[0], cell_centres(lo, hi, (4, 4)))  # the 4 x 4 design, one batch
    design_costs = Problem(fopdt_plant(), budget=16).evaluate(problem.seen[0])
    best = problem.seen[0][np.argmin(design_costs)]
    first_vertex = problem.seen[1][0]  # the simplex around the best design point, one step of 1/8 of the box
    assert np.count_nonzero(first_vertex != best) == 1
    np.testing.assert_allclose(np.abs(first_vertex - best).max(), (hi - lo)[first_vertex != best] / 8)
    assert all(len(X) == 1 for X in problem.seen[1:]) and result.n_evals == 64
    assert result.cost < design_costs.min()


@pytest.mark.parametrize("spec", ["ah-fotd:T=1", "ah-nmp:a=1", "ah-osc:w0=2", "ah-sotd:T=1"])
def test_nelder_mead_finds_a_stable_controller_where_the_box_centre_is_unstable(spec):
    from bench.model.registry import make_plant

    plant = make_plant(spec)
    nominal = plant.instance()
    assert not engine.simulate(nominal, [np.mean(nominal.bounds, axis=0)]).stable[0]
    for seed in range(5):
        inst = plant.instance(np.random.default_rng(seed))
        problem = Problem(inst, budget=100)
        result = run_tuner(NelderMead(), problem, rng(seed))
        assert result.status == "ok" and result.n_evals <= 100
        assert np.isfinite(result.cost) and engine.simulate(inst, [result.controller.values]).stable[0]


@pytest.mark.slow
@pytest.mark.parametrize("spec", ["ah-fotd:T=1", "ah-lag:n=4"])
def test_nelder_mead_under_an_ms_bound_leaves_the_ki_face_for_the_constrained_optimum(spec):
    # no design point meets Ms <= 1.4 and the least violating vertices are those scipy clips onto ki = 0: a simplex
    # of them never left that face (ITSE 110 against 2.18 on ah-fotd:T=1, 504 against 7.85 on ah-lag:n=4)
    from tests.test_constrained_optimum import BOUND, constrained_optimum

    inst = make_plant(spec).instance()
    problem = Problem(inst, budget=400, constraints=[f"Ms<={BOUND}"])
    result = run_tuner(NelderMead(), problem, rng())
    best, _, ki_opt = constrained_optimum(spec)
    assert result.status == "ok" and result.feasible and result.n_evals <= 400
    assert result.controller.values[1] > 0.5 * ki_opt  # strictly inside the box in ki, near the optimum's
    assert best * (1 - 1e-3) <= result.cost <= best * 1.01, (result.cost, best)


@pytest.mark.parametrize("tuner", [OptunaTPE(), OptunaCMAES()])
def test_optuna_tuners_use_the_budget_and_restore_optunas_verbosity(tuner, stepper):
    import optuna

    optuna.logging.set_verbosity(optuna.logging.DEBUG)
    try:
        result = tuner.tune(Problem(stepper, budget=25), rng())
        assert optuna.logging.get_verbosity() == optuna.logging.DEBUG
    finally:
        optuna.logging.set_verbosity(optuna.logging.INFO)
    assert result.n_evals == 25 and np.isfinite(result.cost)


def tpe_proposals(sampler_class, problem, seed, **sampler_args):
    """The candidates an Optuna sampler proposes on ``problem`` (ask/tell, as the Optuna tuners run it)."""
    import optuna

    names, (lo, hi) = ("kp", "ki"), problem.bounds
    space = {k: optuna.distributions.FloatDistribution(lo[j], hi[j]) for j, k in enumerate(names)}
    with optuna_samplers.optuna_verbosity(optuna.logging.WARNING):
        study = optuna.create_study(direction="minimize", sampler=sampler_class(seed=seed, **sampler_args))
        out = []
        while problem.remaining > 0:
            trial = study.ask(space)
            out.append([trial.params[k] for k in names])
            study.tell(trial, float(problem.evaluate(np.array(out[-1])[None])[0]))
    return np.array(out)


@pytest.mark.parametrize("plant, args", [
    ("stepper", {}),
    ("ah-fotd:T=1", {"n_startup_trials": 3, "multivariate": False}),  # unstable (inf) candidates among the trials
    ("ah-lag:n=4", {"constant_liar": True}),  # Optuna's default is False
])  # fmt: skip
def test_lean_tpe_proposes_what_optunas_tpe_proposes(plant, args):
    import optuna

    from bench.model.registry import make_plant

    inst = make_plant(plant).instance()
    lean, stock = (
        tpe_proposals(cls, Problem(inst, budget=120), 7, **args)
        for cls in (optuna_samplers.lean_tpe_sampler(), optuna.samplers.TPESampler)
    )
    assert np.array_equal(lean, stock)  # bit for bit, trial by trial
    if plant == "ah-fotd:T=1":
        assert np.isinf(Problem(inst, budget=120).evaluate(stock)).any()


@pytest.mark.parametrize("plant, args", [("ah-fotd:T=1", {}), ("stepper", {"popsize": 4})])
def test_lean_cmaes_proposes_what_optunas_cmaes_proposes(plant, args):
    import optuna

    from bench.model.registry import make_plant

    inst = make_plant(plant).instance()
    lean, stock = (
        tpe_proposals(cls, Problem(inst, budget=150), 11, **args)
        for cls in (optuna_samplers.lean_cmaes_sampler(), optuna.samplers.CmaEsSampler)
    )
    assert np.array_equal(lean, stock)  # bit for bit over some 25 generations


def test_optuna_tpe_tunes_with_optunas_proposals(stepper):
    import optuna

    problem = Problem(stepper, budget=60)
    OptunaTPE().tune(problem, rng(4))
    stock = tpe_proposals(
        optuna.samplers.TPESampler,
        Problem(stepper, budget=60),
        int(rng(4).integers(2**32)),
        n_startup_trials=10,
        multivariate=True,
    )
    assert np.array_equal(problem.history, np.minimum.accumulate(Problem(stepper, budget=60).evaluate(stock)))


def test_tpe_kernels_give_optunas_values_bit_for_bit():
    from optuna.samplers._tpe import _erf, _truncnorm

    from tuners import tpe_kernels

    gen = np.random.default_rng(0)
    edges = [-20.0, np.nextafter(-20.0, 0), np.nextafter(-20.0, -np.inf), 6.0, np.nextafter(6.0, 7), 2**-0.5, -(2**-0.5), 0.0, -0.0,
             1e-300, -38.5, -1e5, 40.0, np.inf, -np.inf]  # fmt: skip
    for x in [gen.normal(0.0, scale, 20_000) for scale in (1.0, 8.0, 40.0)] + [np.array(edges)]:
        _truncnorm._log_ndtr_single.cache_clear()
        want, got = _truncnorm._log_ndtr(x), tpe_kernels.log_ndtr(x, _truncnorm._log_ndtr)
        assert np.array_equal(want.view(np.int64), got.view(np.int64))
        x = x[: tpe_kernels.ERF_POLYNOMIAL_SIZE - 1]
        assert np.array_equal(_erf.erf(x).view(np.int64), tpe_kernels.erf(x, _erf.erf).view(np.int64))
    with tpe_kernels.compiled():
        assert _truncnorm._log_ndtr is not tpe_kernels.log_ndtr
    assert _truncnorm._log_ndtr.__module__ == _truncnorm.__name__ and _truncnorm.erf is _erf.erf  # restored


def test_lean_tpe_splits_infeasible_trials_as_optuna_does():
    import warnings

    import optuna

    def proposals(cls):
        def objective(trial):
            x, y = trial.suggest_float("x", 0.0, 10.0), trial.suggest_float("y", 0.0, 20.0)
            return (x - 3.3) ** 2 + 10 * (y - 0.7 * x) ** 2

        with warnings.catch_warnings(), optuna_samplers.optuna_verbosity(optuna.logging.WARNING):
            warnings.simplefilter("ignore", FutureWarning)  # constraints_func is deprecated in Optuna 5
            study = optuna.create_study(sampler=cls(seed=5, constraints_func=lambda t: [t.params["x"] - 6.0]))
            study.optimize(objective, n_trials=60)
        return [t.params for t in study.trials]

    assert proposals(optuna_samplers.lean_tpe_sampler()) == proposals(optuna.samplers.TPESampler)


# a first study of 6 trials leaves a table of 5 (TPE's first trial reads 5); the second study's first TPE trial reads 5
# again, with the same trial ids (a new storage starts at 0)
@pytest.mark.parametrize("direction, first_study", [("maximize", 0), ("minimize", 6), ("maximize", 30)])
def test_lean_tpe_maximises_and_serves_a_second_study_as_optunas_tpe_does(direction, first_study):
    import optuna

    def proposals(cls):
        def objective(trial):
            x, y = trial.suggest_float("x", 0.0, 10.0), trial.suggest_float("y", 0.0, 20.0)
            return (x - 3.3) ** 2 + 10 * (y - 0.7 * x) ** 2 + (x == 10.0)  # ties at the box edges too

        sampler = cls(seed=9, n_startup_trials=5, multivariate=True)
        with optuna_samplers.optuna_verbosity(optuna.logging.WARNING):
            if first_study:  # the same sampler object, then a study whose trial ids start at 0 again
                optuna.create_study(sampler=sampler).optimize(objective, n_trials=first_study)
            study = optuna.create_study(direction=direction, sampler=sampler)
            study.optimize(objective, n_trials=40)
        return [t.params for t in study.trials]

    assert proposals(optuna_samplers.lean_tpe_sampler()) == proposals(optuna.samplers.TPESampler)


def test_lean_tpe_univariate_keeps_one_table_per_parameter():
    import optuna

    sampler = optuna_samplers.lean_tpe_sampler()(seed=1, n_startup_trials=3, multivariate=False)
    with optuna_samplers.optuna_verbosity(optuna.logging.WARNING):
        study = optuna.create_study(sampler=sampler)
        study.optimize(lambda t: t.suggest_float("x", -1.0, 1.0) ** 2 + t.suggest_float("y", -1.0, 1.0) ** 2, n_trials=12)
    assert sorted(sampler._tables) == [("x",), ("y",)]
    assert [len(table.ids) for table in sampler._tables.values()] == [11, 11]  # read up to the last trial but one


@pytest.mark.parametrize("tuner, criteria, constraints", [
    ("optuna-tpe", None, ["Ms<=1.4"]),  # the native constraints: infeasible trials split by their score
    ("optuna-motpe", "itse,Ms", []),
    ("optuna-motpe", "itse,iae@load,Mks", ["Ms<=1.4"]),
])  # fmt: skip
def test_lean_tpe_tuners_propose_what_optunas_tpe_proposes(tuner, criteria, constraints):
    from bench.model.registry import lookup
    from bench.perf import proposals, stock_tpe

    inst = make_plant("ah-fotd:T=1").instance()
    lean, stock = (
        proposals(t, Problem(inst, criteria=criteria, budget=90, constraints=constraints), rng(2))
        for t in (lookup("tuner", tuner)(), stock_tpe(lookup("tuner", tuner)))
    )
    assert lean.shape == (90, 2) and np.array_equal(lean, stock)  # bit for bit, trial by trial
    if constraints:  # the infeasible trials are split too
        feasible = Problem(inst, budget=90, constraints=constraints).evaluate_full(stock).feasible
        assert 0 < np.count_nonzero(~feasible) < len(stock)


def test_a_search_whose_every_candidate_is_unstable_still_proposes_one():
    # on e^{-s}/(1+2s) the ultimate gain is about 4.7: the whole box is unstable
    problem = Problem(fopdt_plant(), budget=15, bounds=(np.array([6.0, 1.0]), np.array([7.0, 2.0])))
    result = run_tuner(NelderMead(), problem, rng())
    assert result.status == "ok" and result.cost == np.inf and result.controller is not None


# --------------------------------------------------------------------------- tunebench tune


TUNE_KEYS = {"tuner", "plant", "objective", "seed", "budget", "n_evals", "kp", "ki", "cost", "status", "message",
             "wall_time_s", "metrics"}  # fmt: skip


def tune_json(capsys, *argv):
    code = main(["tune", *argv, "--json"])
    out, err = capsys.readouterr()
    return code, json.loads(out), err


def test_tune_json_cost_matches_evaluate(capsys):
    code, record, err = tune_json(
        capsys, "--tuner", "random-search", "--plant", "stepper", "--budget", "30", "--objective", "iae"
    )
    assert code == 0 and err == "" and TUNE_KEYS <= set(record)
    assert record["status"] == "ok" and record["n_evals"] == 30 and record["objective"] == "iae"
    main(["evaluate", "--plant", "stepper", "--kp", repr(record["kp"]), "--ki", repr(record["ki"]), "--json"])
    evaluated = json.loads(capsys.readouterr().out)
    assert record["cost"] == evaluated["IAE"] and record["metrics"] == evaluated


def test_tune_json_is_identical_for_one_seed_except_wall_time(capsys):
    argv = ("--tuner", "pso", "--plant", "stepper", "--budget", "60", "--seed", "3")
    first, second = (tune_json(capsys, *argv)[1] for _ in range(2))
    other = tune_json(capsys, *argv[:-1], "4")[1]
    assert first.pop("wall_time_s") >= 0 and second.pop("wall_time_s") >= 0
    assert first == second
    assert (other["kp"], other["ki"]) != (first["kp"], first["ki"])


def test_tune_reports_not_applicable_with_exit_status_0(capsys):
    code, record, _ = tune_json(capsys, "--tuner", "amigo", "--plant", "stepper")
    assert code == 0 and record["status"] == "not-applicable" and "no dead time" in record["message"]
    assert record["kp"] is None and record["metrics"] is None and record["n_evals"] == 0


def test_tune_load_scenario_reports_load_metrics(capsys):
    code, record, _ = tune_json(capsys, "--tuner", "hand-pi", "--plant", "stepper", "--scenario", "load")
    assert code == 0 and record["metrics"]["scenario"] == "load"
    main(["evaluate", "--plant", "stepper", "--kp", "20", "--ki", "40", "--scenario", "load", "--json"])
    assert record["cost"] == json.loads(capsys.readouterr().out)["ITSE"]


@pytest.mark.parametrize("argv, words", [
    (["--tuner", "psx", "--plant", "stepper"], ["unknown tuner 'psx'", "did you mean 'pso'"]),
    (["--tuner", "pso", "--plant", "stepper", "--budget", "0"], ["budget"]),
    (["--tuner", "pso", "--plant", "stepper", "--budget", "x"], ["--budget"]),
    (["--tuner", "pso", "--plant", "stepper", "--seed", "-1"], ["--seed"]),
    (["--tuner", "pso", "--plant", "stepper", "--objective", "mse"], ["unknown objective 'mse'"]),
])  # fmt: skip
def test_tune_bad_input_is_one_line_and_exit_2(capsys, argv, words):
    code = main(["tune", *argv])
    out, err = capsys.readouterr()
    assert code == 2 and out == "" and len(err.strip().splitlines()) == 1
    assert all(w in err for w in words), err


def test_tune_prints_a_readable_table(capsys):
    assert main(["tune", "--tuner", "grid-search", "--plant", "stepper", "--budget", "9"]) == 0
    out = capsys.readouterr().out
    assert "grid-search" in out and "metrics:" in out and "ITSE" in out


@pytest.mark.parametrize("argv", [["--tuner", "random-search", "--plant", "ah-fotd:T=1", "--controller", "pidf"],
                                  ["--tuner", "fuzzy-pso", "--plant", "stepper"]])  # fmt: skip
def test_tune_text_names_the_family_and_every_parameter_of_the_json(capsys, argv):
    _, record, _ = tune_json(capsys, *argv, "--budget", "20")
    assert main(["tune", *argv, "--budget", "20"]) == 0
    lines = dict(line.split(maxsplit=1) for line in capsys.readouterr().out.partition("metrics:")[0].splitlines()
                 if len(line.split(maxsplit=1)) == 2)  # fmt: skip
    assert lines["controller"] == record["metrics"]["controller"] and len(record["controller"]) == 4
    for name, value in record["controller"].items():  # each parameter, to the 6 digits shown
        assert float(lines[name]) == pytest.approx(value, rel=1e-5, abs=1e-12), name


def test_no_tuner_writes_a_log_or_touches_the_root_logger_in_process(stepper):
    root = logging.getLogger()
    handlers, level = list(root.handlers), root.level
    PSOTuner().tune(Problem(stepper, budget=20), rng())
    assert root.handlers == handlers and root.level == level


@pytest.mark.parametrize("kept", [True, False])
def test_an_error_result_counts_the_evaluations_its_history_holds_whatever_the_tuner_did_to_the_counter(stepper, kept):
    from bench.tuning.run_tuner import failed

    problem = Problem(stepper, budget=20)
    lo, hi = problem.bounds
    problem.evaluate(lo + (hi - lo) * np.linspace(0.1, 0.9, 12)[:, None])
    problem._n_evals = 0  # a hostile tuner's doing
    problem.evaluate(((lo + hi) / 2)[None])
    result = failed(problem, "error", "RuntimeError: boom", bounds=problem.bounds if kept else (lo, lo))
    assert (result.controller is not None) == kept  # the best candidate kept only inside the runner's box
    assert result.n_evals == len(result.history) == 13 and result.status == "error"
