"""Constraints: parsing, bounds, normalised violations, the metrics' values, and the Deb-ordered problem."""

from __future__ import annotations

import math

import numpy as np
import pytest

from bench.tuning.constraints import (
    Constraint,
    constraint_set,
    frequency_model,
    frequency_values,
    frequency_values_each,
    linear_pi,
    parse_constraint,
    time_values,
)
from bench.model.contracts import NonlinearInstance
from bench.simulation.engine import Simulation, simulate
from bench.model.errors import UsageError
from bench.loop.metrics import metrics_table
from bench.tuning.problem import INFEASIBLE_BASE, Problem, problem_for
from bench.model.registry import make_plant, make_tuner
from tests.conftest import lti_instance


# --------------------------------------------------------------------------- parsing and bounds


def test_parse_both_directions_and_spaces():
    c = parse_constraint(" Ms <= 1.4 ")
    assert (c.metric, c.bound, c.upper, str(c)) == ("Ms", 1.4, True, "Ms<=1.4")
    g = parse_constraint("phase_margin_deg>=45")
    assert (g.metric, g.bound, g.upper) == ("phase_margin_deg", 45.0, False)


@pytest.mark.parametrize("text, fragment", [
    ("Sm<=1.4", "unknown constraint metric 'Sm'"),
    ("Ms>=1.4", "Ms takes an upper bound, write Ms<=BOUND"),
    ("gain_margin<=2", "takes a lower bound"),
    ("Ms<1.4", "'Ms<1.4': a bound is not strict, write Ms<=BOUND"),
    ("gain_margin>2", "a bound is not strict, write gain_margin>=BOUND"),
    ("gain_margin<2", "takes a lower bound"),
    ("Ms<=abc", "is not a number"),
    ("Ms<=1.4,Mt<=1.2", "is not a number (one constraint per --constraint"),
    ("Ms<=inf", "must be finite"),
    ("Ms<=nan", "must be finite"),
    ("Ms<=0.9", "Ms >= 1"),
    ("Mt<=0.5", "Mt >= 1"),
    ("Mks<=-1", "must be in (0"),
    ("peak_u<=0", "must be in (0"),
    ("phase_margin_deg>=180", "must be in (0, 180)"),
    ("Ms", "malformed constraint"),
    ("<=1.4", "malformed constraint"),
    ("Ms<=1_4", "the bound '1_4' is not a number"),  # float() reads it as 14
    ("Ms<=\uff11.\uff14", "is not a number"),  # full-width digits, which float() reads as 1.4
    ("Ms==1.4", "'==' is not a comparison a constraint takes; write Ms<=BOUND"),
    ("Ms=1.4", "'=' is not a comparison"),
    ("Ms=>1.4", "'=>' is not a comparison"),
])  # fmt: skip
def test_bad_constraints_are_one_line_usage_errors(text, fragment):
    with pytest.raises(UsageError, match=None) as info:
        parse_constraint(text)
    assert fragment in str(info.value) and "\n" not in str(info.value)


def test_table_form_takes_the_natural_direction_and_refuses_bad_values():
    assert constraint_set({"Ms": 1.4, "phase_margin_deg": 45}) == (Constraint("Ms", 1.4), Constraint("phase_margin_deg", 45.0))
    for table in ({"Ms": True}, {"Ms": "1.4"}, {"Ms": math.inf}, {"bogus": 1.0}, {"Ms": 0.5}):
        with pytest.raises(UsageError):
            constraint_set(table)
    with pytest.raises(UsageError, match="given twice"):
        constraint_set(["Ms<=1.4", "Ms<=1.6"])
    with pytest.raises(UsageError, match="a list of texts, got the text 'Ms<=1\\.4'"):
        constraint_set("Ms<=1.4")  # not read letter by letter


@pytest.mark.parametrize("bound, label", [(1.4, "Ms<=1.4"), (2.0, "Ms<=2"), (1.0000000000000002, "Ms<=1.0000000000000002"),
                                          (1.7976931348623157e308, "Ms<=1.7976931348623157e+308")])  # fmt: skip
def test_a_constraint_s_label_reads_back_as_its_bound(bound, label):
    c = Constraint("Ms", bound)
    assert str(c) == label and parse_constraint(str(c)) == c


def test_normalised_violation_of_upper_and_lower_bounds():
    upper, lower = Constraint("Ms", 1.4), Constraint("gain_margin", 2.0)
    np.testing.assert_allclose(upper.violation([1.2, 1.4, 2.1, np.inf]), [0.0, 0.0, 0.5, np.inf])
    np.testing.assert_allclose(lower.violation([3.0, 2.0, 1.0, np.inf]), [0.0, 0.0, 0.5, 0.0])
    assert upper.violation([np.nan])[0] == np.inf  # a value that cannot be computed violates
    assert upper.active(1.395) and upper.active(1.4) and not upper.active(1.3)
    assert lower.active(2.01) and not lower.active(2.1)
    # a broken constraint is violated, not active: within 1 % beyond the bound too
    assert not upper.active(1.41) and not lower.active(1.99) and not upper.active(np.inf)


# --------------------------------------------------------------------------- where they apply


def no_linearisation():
    """A nonlinear plant (a lag written as dynamics) that offers no linearisation."""
    from bench.simulation.dynamics import Dynamics
    from tests.dynamics_plants import lag_output, lag_rate

    return Dynamics(output=lag_output, rate=lag_rate, x0=np.zeros(2))


def nonlinear_instance(model) -> NonlinearInstance:
    return NonlinearInstance(spec="opaque", horizon=1.0, dt=0.01, bounds=(np.zeros(2), np.ones(2)),
                             hand_gains=(0.5, 0.5), time_scale=1.0, model=model)  # fmt: skip


def test_frequency_constraint_on_a_plant_without_lti_model_is_refused():
    with pytest.raises(UsageError, match="no LTI model and no linearisation"):
        Problem(nonlinear_instance(no_linearisation()), constraints=["Ms<=1.4"])
    Problem(nonlinear_instance(no_linearisation()), constraints=["peak_u<=3"])  # a time constraint is fine


def test_step_constraints_need_the_servo_scenario():
    with pytest.raises(UsageError, match="servo step"):
        Problem(make_plant("ah-lag:n=3").instance(), scenario="load", constraints=["overshoot_pct<=10"])


def test_grinding_frequency_model_is_its_contact_mode_from_command_to_measured_force():
    inst = make_plant("grinding").instance()
    model = frequency_model(inst)
    nl = inst.model
    np.testing.assert_allclose(np.sort_complex(np.linalg.eigvals(model.A)), np.sort_complex(np.linalg.eigvals(nl.A_contact)))
    # static gain from u to the measured force equals the contact force's (the sensor filter has unit DC gain)
    dc_measured = float((-model.C @ np.linalg.solve(model.A, model.B))[0, 0])
    dc_true = float(-nl.C_force @ np.linalg.solve(nl.A_contact, nl.B_contact[:, 0]))
    assert dc_measured == pytest.approx(dc_true, rel=1e-9)


def test_grinding_margins_are_those_of_its_linear_model_and_absent_where_that_loop_is_unstable():
    import control

    inst = make_plant("grinding").instance()
    model = frequency_model(inst)
    X = np.array([[0.5, 5.0], [50.0, 5000.0]])  # the second's linear loop is unstable, its saturated simulation bounded
    values = frequency_values(model, X, ["Ms", "gain_margin", "phase_margin_deg"])
    assert simulate(inst, X).stable.all()
    loops = [control.tf([kp, ki], [1, 0]) * control.ss2tf(control.ss(model.A, model.B, model.C, 0)) for kp, ki in X]
    assert [bool(np.all(control.feedback(L).poles().real < 0)) for L in loops] == [True, False]
    gm, pm = control.stability_margins(loops[0])[:2]
    np.testing.assert_allclose([values["gain_margin"][0], values["phase_margin_deg"][0]], [gm, pm], rtol=1e-3)
    assert values["Ms"][1] == np.inf and np.isnan(values["gain_margin"][1]) and np.isnan(values["phase_margin_deg"][1])


def test_frequency_values_on_several_models_are_each_models_own():
    insts = [make_plant("ah-fotd:T=1").instance(np.random.default_rng(k)) for k in range(3)]
    X = np.asarray(insts[0].hand_gains, float) * np.array([[1.0, 1.0], [0.6, 0.8], [3.0, 3.0]])
    names = ["Ms", "Mks", "phase_margin_deg"]
    rows = [None, np.array([True, False, True]), None]
    for inst, mask, got in zip(insts, rows, frequency_values_each(insts, X, names, rows=rows)):
        want = frequency_values(inst, X, names, rows=mask)
        for name in names:
            np.testing.assert_array_equal(got[name], want[name], err_msg=name)
    assert np.isnan(frequency_values_each(insts, X, names, rows=rows)[1]["phase_margin_deg"][1])
    with pytest.raises(ValueError, match="3 stability verdicts and 5 masks for 3 models"):
        frequency_values_each(insts, X, ["Ms"], rows=[None] * 5)
    with pytest.raises(ValueError, match=r"one entry per row \(3\)"):
        frequency_values_each(insts, X, ["phase_margin_deg"], rows=[None, np.array([True]), None])


def test_scheduled_pi_is_judged_by_its_linearisation_at_rest():
    from bench.loop.fuzzy import paper_schedule, scheduled_multipliers

    kp0, ki0 = scheduled_multipliers(paper_schedule(), np.array([0.0]), np.array([0.0]))
    P = linear_pi(np.array([[2.0, 3.0, 1.0, 1.0]]), "fuzzy-pi", None)
    np.testing.assert_allclose(P[0], [2.0 * kp0[0] / 3.0, 3.0 * ki0[0] / 3.0])


# --------------------------------------------------------------------------- values


def dense_ms(inst, kp, ki):
    """Ms by brute force: |1/(1 + C(jw) G(jw) e^{-jw L})| on a very dense grid, G = C (jwI - A)^-1 B."""
    w = np.logspace(-4, 3, 200_000)
    m = inst.A.shape[0]
    G = np.array([(inst.C @ np.linalg.solve(1j * x * np.eye(m) - inst.A, inst.B))[0, 0] for x in w[::50]])
    G = np.interp(np.log(w), np.log(w[::50]), G.real) + 1j * np.interp(np.log(w), np.log(w[::50]), G.imag)
    L = (kp + ki / (1j * w)) * G * np.exp(-1j * w * inst.delay)
    return float(np.abs(1.0 / (1.0 + L)).max())


def test_ms_constraint_value_matches_a_direct_frequency_response():
    inst = make_plant("ah-fotd:T=1").instance()
    p = Problem(inst, constraints=["Ms<=1.4"], budget=5)
    ev = p.evaluate_full([[0.3, 0.4], [0.6, 0.8]])
    for (kp, ki), value in zip([[0.3, 0.4], [0.6, 0.8]], ev.values[:, 0]):
        assert value == pytest.approx(dense_ms(inst, kp, ki), rel=1e-3)


def test_time_values_are_the_running_maxima_in_percent_of_the_step():
    sim = Simulation(
        t=np.zeros(3), integrals=np.zeros((3, 4)), stable=np.array([True, True, False]), y=None, u=None, r=1.0, d=0.0
    )
    sim.peak_u, sim.y_max, sim.y_min = np.array([3.0, 1.5, np.nan]), np.array([1.25, 0.9, np.nan]), np.array([-0.1, 0.0, np.nan])
    out = time_values(sim, ["peak_u", "overshoot_pct", "undershoot_pct"])
    np.testing.assert_allclose(out["peak_u"], [3.0, 1.5, np.inf])
    np.testing.assert_allclose(out["overshoot_pct"], [25.0, 0.0, np.inf])
    np.testing.assert_allclose(out["undershoot_pct"], [10.0, 0.0, np.inf])
    assert not np.signbit(out["undershoot_pct"][1])  # 0, not -0 (printed "-0" in evaluate's table)


@pytest.mark.parametrize("u_limit", [5.0, np.inf])  # the sampled path; the exact path
def test_time_values_are_those_of_the_stored_trajectories(u_limit):
    inst = lti_instance([1.0], [1.0, 2.0, 1.0], horizon=20.0, dt=0.01, u_limit=u_limit)
    X = np.array([[2.0, 1.5], [0.5, 0.2], [8.0, 9.0]])
    p = Problem(inst, constraints=["peak_u<=4", "overshoot_pct<=10", "undershoot_pct<=1"], budget=3)
    values = p.evaluate_full(X).values
    stored = metrics_table(simulate(inst, X, store=True))
    np.testing.assert_allclose(values[:, 0], stored["peak_u"])
    np.testing.assert_allclose(values[:, 1], stored["overshoot_pct"])
    sim = simulate(inst, X, store=True)
    np.testing.assert_allclose(values[:, 2], 100 * np.maximum(0, -sim.y.min(axis=1)))


def test_time_constraints_of_a_nonlinear_plant_are_its_stored_trajectories_metrics():
    inst = make_plant("grinding").instance()
    X = np.array([[0.1, 14.0], [0.05, 6.0]])
    values = Problem(inst, constraints=["peak_u<=3", "overshoot_pct<=10"], budget=2).evaluate_full(X).values
    stored = metrics_table(simulate(inst, X, store=True))
    np.testing.assert_allclose(values, np.column_stack([stored["peak_u"], stored["overshoot_pct"]]))


# --------------------------------------------------------------------------- the Deb-ordered problem


def test_unconstrained_evaluate_is_the_simulated_cost_bit_for_bit():
    inst = make_plant("ah-fotd:T=1").instance()
    X = np.random.default_rng(1).uniform(inst.bounds[0], inst.bounds[1], size=(30, 2))
    p = Problem(inst, budget=30)
    cost = p.evaluate(X)
    assert np.array_equal(cost, simulate(inst, X).integrals[:, 3])
    assert np.array_equal(p.history, np.minimum.accumulate(cost)) and p.n_feasible == int(np.isfinite(cost).sum())


def test_deb_order_feasible_below_infeasible_by_violation_unstable_infinite():
    inst = make_plant("ah-fotd:T=1").instance()
    X = np.random.default_rng(2).uniform(inst.bounds[0], inst.bounds[1], size=(60, 2))
    p = Problem(inst, budget=60, constraints=["Ms<=1.4", "Mks<=2"])
    ev = p.evaluate_full(X)
    s, feasible, stable = ev.scalar, ev.feasible, np.isfinite(ev.cost)
    assert feasible.any() and (stable & ~feasible).any() and (~stable).any()
    assert s[feasible].max() < s[~feasible].min()
    np.testing.assert_array_equal(s[feasible], ev.cost[feasible])
    assert np.all(np.isinf(s[~stable]))
    infeasible = stable & ~feasible
    order = np.argsort(ev.total_violation[infeasible])
    assert np.all(np.diff(s[infeasible][order]) > 0)
    np.testing.assert_allclose(s[infeasible], INFEASIBLE_BASE * (1 + ev.total_violation[infeasible]))


@pytest.mark.parametrize("constraint", ["peak_u<=1e-290", "Mks<=1e-320"])
def test_a_tiny_bound_keeps_stable_infeasible_candidates_finite_and_below_unstable_ones_without_warnings(constraint):
    import warnings

    from bench.tuning.constraints import VIOLATION_CEILING

    inst = make_plant("ah-fotd:T=1").instance()
    X = np.random.default_rng(2).uniform(inst.bounds[0], inst.bounds[1], size=(40, 2))
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # an overflow warning fails the test
        ev = Problem(inst, budget=40, constraints=[constraint]).evaluate_full(X)
        scalar = ev.scalar
    stable = np.isfinite(ev.cost)
    assert stable.any() and (~stable).any() and not ev.feasible.any()
    np.testing.assert_array_equal(scalar[stable], INFEASIBLE_BASE * (1 + VIOLATION_CEILING))
    assert np.all(np.isfinite(scalar[stable] ** 2)) and np.all(np.isinf(scalar[~stable]))
    # a value infinite on the wrong side of its bound or that cannot be computed still violates by inf (a stable
    # simulation with Ms = inf); an infinite gain margin (no phase crossover) holds
    np.testing.assert_array_equal(Constraint("Ms", 1.4).violation([np.inf, np.nan, 2.8, 1.0]), [np.inf, np.inf, 1.0, 0.0])
    np.testing.assert_array_equal(Constraint("gain_margin", 2.0).violation([np.inf, np.nan, 1.0]), [0.0, np.inf, 0.5])


def test_result_is_the_best_feasible_candidate_and_history_follows_feasible_costs():
    inst = make_plant("ah-fotd:T=1").instance()
    aggressive, cautious = [0.9, 0.5], [0.3, 0.3]  # the first has a lower ITSE and Ms > 1.4
    p = Problem(inst, budget=2, constraints=["Ms<=1.4"])
    ev = p.evaluate_full([aggressive, cautious])
    assert ev.cost[0] < ev.cost[1] and ev.values[0, 0] > 1.4 >= ev.values[1, 0]
    r = p.result()
    assert r.controller.values == tuple(cautious) and r.feasible and r.cost == ev.cost[1]
    assert r.constraint_values == {"Ms<=1.4": ev.values[1, 0]}
    np.testing.assert_array_equal(p.history, [np.inf, ev.cost[1]])
    free = Problem(inst, budget=2)
    free.evaluate([aggressive, cautious])
    assert free.result().controller.values == tuple(aggressive) and free.result().feasible


def test_no_feasible_candidate_gives_the_least_violating_one_flagged_infeasible():
    inst = make_plant("ah-fotd:T=1").instance()
    p = Problem(inst, budget=2, constraints=["Ms<=1.4"])
    ev = p.evaluate_full([[1.0, 1.2], [1.2, 1.5]])
    assert not ev.feasible.any()
    r = p.result()
    assert not r.feasible and r.controller.values == (1.0, 1.2) and r.cost == ev.cost[0]
    assert np.all(np.isinf(p.history))


def test_evaluate_full_counts_against_the_budget():
    from bench.model.errors import BudgetExceeded

    p = Problem(make_plant("ah-fotd:T=1").instance(), budget=2, constraints=["Ms<=1.4"])
    p.evaluate_full([[0.3, 0.3]])
    p.evaluate([[0.4, 0.3]])
    assert p.n_evals == 2 and p.remaining == 0
    with pytest.raises(BudgetExceeded):
        p.evaluate_full([[0.3, 0.3]])


# --------------------------------------------------------------------------- tuners under constraints


def test_conformance_catches_a_tuner_that_proposes_an_infeasible_controller_after_a_feasible_one():
    from bench.tuning.conformance import check_feasible_when_found
    from bench.model.contracts import Tuner

    class CheapestCost(Tuner):
        """Proposes the candidate of lowest cost, feasible or not."""

        name = "cheapest-cost"
        stochastic = False

        def tune(self, problem, rng):
            lo, hi = problem.bounds
            X = np.array([lo + 0.2 * (hi - lo), lo + 0.9 * (hi - lo)])
            cost = problem.evaluate_full(X).cost
            return problem.result(X[int(np.argmin(cost))])

    with pytest.raises(AssertionError, match="proposes an infeasible one"):
        check_feasible_when_found(CheapestCost)


def test_tpe_gets_native_constraints_and_returns_a_feasible_controller():
    from tuners.optuna_samplers import OptunaTPE

    tuner = OptunaTPE()
    problem = problem_for(tuner, make_plant("ah-fotd:T=1").instance(), budget=40, constraints=["Ms<=1.4"])
    result = tuner.tune(problem, np.random.default_rng(0))
    assert result.feasible and result.constraint_values["Ms<=1.4"] <= 1.4 and problem.n_feasible > 0


def test_a_one_shot_tuner_reports_its_cost_not_the_deb_scalar_when_infeasible():
    inst = make_plant("ah-fotd:T=1").instance()
    tuner = make_tuner("hand-pi")
    result = tuner.tune(problem_for(tuner, inst, budget=1, constraints=["Ms<=1.05"]), np.random.default_rng(0))
    unconstrained = Problem(inst, budget=1).evaluate([list(result.controller.values)])[0]
    assert result.feasible is False and result.cost == unconstrained


def test_a_constraint_is_shown_with_every_digit_of_its_bound():
    assert [str(c) for c in constraint_set(["Ms<=1.4000001", "peak_u<=2", "phase_margin_deg>=45.5"])] == [
        "Ms<=1.4000001", "peak_u<=2", "phase_margin_deg>=45.5"]  # fmt: skip
