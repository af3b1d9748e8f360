"""The fuzzy gain scheduler: hand-computed inferences, rule-table properties, lookup, loop, tuners."""

import numpy as np
import pytest

from bench.simulation import engine

from bench.loop import fuzzy
from bench.model.contracts import GainSchedule
from bench.model.errors import UsageError
from bench.tuning.problem import Problem
from bench.model.registry import make_tuner
from bench.tuning.run_tuner import run_tuner

# The README's rule tables ("The fuzzy PI"), written out again, as numbers: centroid of each output set on [0, 6].
# Interior triangles have their centre as centroid; VS and VB are cut in half by
# the universe, a right triangle whose centroid is a third of the way from its
# vertical side: VS -> 1/3, VB -> 6 - 1/3.
SET_CENTROID = {"VS": 1 / 3, "S": 1.0, "MS": 2.0, "M": 3.0, "MB": 4.0, "B": 5.0, "VB": 17 / 3}
README_KP = ["VB B MB M M MS S", "VB B MB MS MB B VB", "S MS M M MB B VB"]  # rows ec = N, Z, P
README_KI = ["VS VS S B MB MS S", "VS S M VB M S VS", "S MS MB B S VS VS"]  # columns e = NB .. PB


def table_values(rows):
    return np.array([[SET_CENTROID[name] for name in row.split()] for row in rows])


def test_zero_error_and_zero_change_fire_only_the_zz_rule():
    kp, ki = fuzzy.infer(0.0, 0.0)
    assert kp == pytest.approx(2.0, abs=1e-12)  # MS, a whole triangle
    assert ki == pytest.approx(17 / 3, abs=1e-12)  # VB cut at 6: 5 + 2/3


@pytest.mark.parametrize("j", range(3))
def test_every_rule_centre_gives_the_centroid_of_its_readme_table_entry(j):
    E = fuzzy.E_CENTRES
    EC = np.full(7, fuzzy.EC_CENTRES[j])
    kp, ki = fuzzy.infer(E, EC)
    np.testing.assert_allclose(kp, table_values(README_KP)[j], atol=1e-12)
    np.testing.assert_allclose(ki, table_values(README_KI)[j], atol=1e-12)


def test_two_rules_at_half_strength_by_hand():
    # E = 0.5, EC = 0: Z/Z and PS/Z fire at 0.5.
    # kp: MS and MB clipped at 0.5 are mirror images about 3 -> centroid 3.
    # ki: M clipped at 0.5 (area 3/4, moment 9/4) and VB's half [5, 6] clipped at 0.5
    # (area 3/8, moment 2/3 + 23/16 = 101/48): centroid (101/48 + 108/48) / (54/48) = 209/54.
    kp, ki = fuzzy.infer(0.5, 0.0)
    assert kp == pytest.approx(3.0, abs=1e-12)
    assert ki == pytest.approx(209 / 54, abs=1e-12)


def grid_centroid(strength, n=20001):
    """Brute force: aggregate on a fine output grid and integrate by the trapezoid rule."""
    z = np.linspace(*fuzzy.OUT_RANGE, n)
    agg = np.minimum(strength[:, None, :], fuzzy.triangles(z, fuzzy.OUT_CENTRES)[None]).max(axis=2)
    return np.trapezoid(agg * z, z, axis=1) / np.trapezoid(agg, z, axis=1)


def test_exact_centroid_matches_a_fine_grid():
    rng = np.random.default_rng(0)
    strength = rng.uniform(size=(100, 7)) * (rng.uniform(size=(100, 7)) < 0.6)
    strength[:, 3] += 1e-3  # at least one set fires
    np.testing.assert_allclose(fuzzy.centroid(strength), grid_centroid(strength), atol=1e-6)


def test_inputs_are_clipped_to_their_universes():
    inside = fuzzy.infer([3.0, -3.0, 1.2], [1.0, -1.0, 0.4])
    outside = fuzzy.infer([7.0, -50.0, 1.2], [4.0, -8.0, 0.4])
    far = fuzzy.infer([1.2], [9.0])
    np.testing.assert_array_equal(inside, outside)
    np.testing.assert_array_equal(far, fuzzy.infer([1.2], [1.0]))


def test_surfaces_are_point_symmetric_as_the_rule_tables_are():
    # Both tables satisfy rule(-e, -ec) = rule(e, ec), and the input sets are symmetric.
    rng = np.random.default_rng(1)
    E, EC = rng.uniform(-3, 3, 500), rng.uniform(-1, 1, 500)
    for a, b in zip(fuzzy.infer(E, EC), fuzzy.infer(-E, -EC)):
        np.testing.assert_allclose(a, b, atol=1e-12)


def test_at_zero_change_kp_grows_and_ki_shrinks_with_the_error_magnitude():
    # ec = Z row: kp MS, MB, B, VB and ki VB, M, S, VS from Z outwards.
    E = np.linspace(0.0, 3.0, 601)
    kp, ki = fuzzy.infer(E, np.zeros_like(E))
    assert np.all(np.diff(kp) >= -1e-12) and kp[-1] - kp[0] == pytest.approx(17 / 3 - 2)
    assert np.all(np.diff(ki) <= 1e-12) and ki[0] - ki[-1] == pytest.approx(17 / 3 - 1 / 3)


def test_outputs_stay_in_the_output_universe():
    rng = np.random.default_rng(2)
    for out in fuzzy.infer(rng.uniform(-4, 4, 2000), rng.uniform(-2, 2, 2000)):
        assert out.min() >= 1 / 3 - 1e-12 and out.max() <= 17 / 3 + 1e-12


def test_lookup_matches_direct_inference():
    schedule = fuzzy.paper_schedule()
    rng = np.random.default_rng(3)
    E, EC = rng.uniform(-3.2, 3.2, 20000), rng.uniform(-1.1, 1.1, 20000)
    kp, ki = fuzzy.infer(E, EC)
    lp, li = fuzzy.scheduled_multipliers(schedule, E, EC)
    # measured on 200,000 points: 0.013 (kp), 0.034 (ki), at the cusp of ki around Z/Z
    assert np.abs(lp - kp).max() < 0.02
    assert np.abs(li - ki).max() < 0.05
    assert np.abs(li - ki).mean() < 1e-3
    # at the knots the lookup is the inference itself
    n_e, n_ec = schedule.kp_table.shape
    i, j = rng.integers(n_e, size=50), rng.integers(n_ec, size=50)
    knots = fuzzy.scheduled_multipliers(schedule, -3 + 6 * i / (n_e - 1), -1 + 2 * j / (n_ec - 1))
    np.testing.assert_allclose(knots[0], schedule.kp_table[i, j], atol=1e-12)
    np.testing.assert_allclose(knots[1], schedule.ki_table[i, j], atol=1e-12)


def test_paper_schedule_is_cached_and_read_only():
    schedule = fuzzy.paper_schedule()
    assert fuzzy.paper_schedule() is schedule
    assert schedule.kp_table.shape == fuzzy.SCHEDULE_SHAPE
    with pytest.raises(ValueError):
        schedule.kp_table[0, 0] = 3.0


# skfuzzy 0.5.0 calls np.maximum(a, b, out) positionally, deprecated by numpy 2.4
@pytest.mark.filterwarnings("ignore:Passing more than 2 positional arguments:DeprecationWarning")
def test_scikit_fuzzy_agrees():
    fz = pytest.importorskip("skfuzzy")
    ctrl = pytest.importorskip("skfuzzy.control")
    e = ctrl.Antecedent(np.linspace(-3, 3, 601), "e")
    ec = ctrl.Antecedent(np.linspace(-1, 1, 201), "ec")
    outs = {name: ctrl.Consequent(np.linspace(0, 6, 6001), name) for name in ("kp", "ki")}
    for var, names, centres in ((e, fuzzy.E_SETS, fuzzy.E_CENTRES), (ec, fuzzy.EC_SETS, fuzzy.EC_CENTRES)):
        for name, c in zip(names, centres):
            var[name] = fz.trimf(var.universe, [c - 1, c, c + 1])
    for out in outs.values():
        for name, c in zip(fuzzy.OUT_SETS, fuzzy.OUT_CENTRES):
            out[name] = fz.trimf(out.universe, [c - 1, c, c + 1])
    rules = [
        ctrl.Rule(e[a] & ec[b], (outs["kp"][README_KP[j].split()[i]], outs["ki"][README_KI[j].split()[i]]))
        for j, b in enumerate(fuzzy.EC_SETS)
        for i, a in enumerate(fuzzy.E_SETS)
    ]
    sim = ctrl.ControlSystemSimulation(ctrl.ControlSystem(rules))
    points = np.random.default_rng(4).uniform([-3, -1], [3, 1], size=(25, 2)).round(2)  # on skfuzzy's input grid
    ours = np.column_stack(fuzzy.infer(points[:, 0], points[:, 1]))
    for (E, EC), (kp, ki) in zip(points, ours):
        sim.input["e"], sim.input["ec"] = E, EC
        sim.compute()
        assert (sim.output["kp"], sim.output["ki"]) == pytest.approx((kp, ki), abs=1e-6)


# --------------------------------------------------------------------------- in the loop


def constant_schedule(value):
    table = np.full((5, 3), float(value))
    return GainSchedule(e_range=(-3.0, 3.0), ec_range=(-1.0, 1.0), kp_table=table, ki_table=table)


def test_constant_schedule_of_three_is_the_fixed_gain_sampled_pi(stepper):
    X = np.array([[20.0, 40.0, 3.0, 0.008], [60.0, 900.0, 11.0, 0.3]])
    run = dict(n_samples=8001, dt=stepper.dt, r=1.0, d=0.0, store=True)
    fixed = engine.simulate_sampled(stepper, X[:, :2], schedule=None, **run)
    scheduled = engine.simulate_sampled(stepper, X, schedule=constant_schedule(3.0), **run)
    np.testing.assert_allclose(scheduled.y, fixed.y, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(scheduled.integrals, fixed.integrals, rtol=1e-12)


def test_zero_scaling_is_the_fixed_pi_of_the_zz_rule(stepper):
    # ke = kec = 0: only Z/Z fires, Kp = kp0 * 2/3 and Ki = ki0 * (17/3)/3
    scheduled = engine.simulate(stepper, [[30.0, 90.0, 0.0, 0.0]], controller="fuzzy-pi", horizon=0.04, store=True)
    fixed = engine.simulate_sampled(stepper, np.array([[20.0, 170.0]]), schedule=None, n_samples=8001,
                                    dt=stepper.dt, r=1.0, d=0.0, store=True)  # fmt: skip
    np.testing.assert_allclose(scheduled.y, fixed.y, rtol=1e-9, atol=1e-12)


def test_default_fuzzy_pi_on_stepper_is_stable_and_differs_from_the_fixed_pi(stepper):
    x = [*stepper.hand_gains, *fuzzy.default_scaling(stepper)]
    fuzzy_sim = engine.simulate(stepper, [x], controller="fuzzy-pi")
    fixed = engine.simulate(stepper, [stepper.hand_gains])
    assert fuzzy_sim.stable[0] and np.all(np.isfinite(fuzzy_sim.integrals))
    assert np.all(np.abs(fuzzy_sim.integrals[0] / fixed.integrals[0] - 1) > 1e-3)


def test_default_scaling_follows_amplitude_and_time_scale(stepper):
    assert fuzzy.default_scaling(stepper) == pytest.approx((3.0, stepper.time_scale))
    assert fuzzy.default_scaling(stepper, amplitude=2.0) == pytest.approx((1.5, stepper.time_scale / 2))
    assert stepper.time_scale == pytest.approx(1 / 125.7576, rel=1e-5)  # slowest pole of the paper's G(s)


# --------------------------------------------------------------------------- the tuners


def tune(name, inst, seed=0, budget=400, **params):
    tuner = make_tuner(name, **params)
    problem = Problem(inst, budget=budget, bounds=tuner.search_box(inst), controller=tuner.controller)
    return run_tuner(tuner, problem, np.random.default_rng(seed))


def test_fuzzy_pi_proposes_hand_gains_and_default_scaling(stepper):
    result = tune("fuzzy-pi", stepper)
    assert result.status == "ok" and result.n_evals == 1
    expected = (20.0, 40.0, 3.0, stepper.time_scale)
    assert result.controller.values == pytest.approx(expected)
    itse = engine.simulate(stepper, [expected], controller="fuzzy-pi").integrals[0, 3]
    assert result.cost == itse


def test_fuzzy_pi_takes_its_parameters_and_rejects_negative_ones(stepper):
    result = tune("fuzzy-pi", stepper, kp0=50.0, ke=100.0)
    assert result.status == "ok"
    assert result.controller.values == pytest.approx((50.0, 40.0, 100.0, stepper.time_scale))
    with pytest.raises(UsageError, match="kec must be"):
        make_tuner("fuzzy-pi", kec=-1.0).point(stepper)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_fuzzy_pso_beats_the_default_fuzzy_pi_on_stepper(stepper, seed):
    result = tune("fuzzy-pso", stepper, seed=seed, budget=200)
    assert result.status == "ok" and result.n_evals <= 200
    assert result.controller.kind == "fuzzy-pi"
    assert result.cost < 0.5 * tune("fuzzy-pi", stepper).cost


def test_plot_surfaces_writes_a_png(tmp_path):
    import matplotlib.image

    path = fuzzy.plot_surfaces(tmp_path / "surfaces.png")
    image = matplotlib.image.imread(path)
    assert image.ndim == 3 and image.shape[0] > 200 and image.shape[1] > 400
    assert image[..., :3].std() > 0.05  # something was drawn
