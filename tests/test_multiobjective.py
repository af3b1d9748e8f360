"""Multi-objective problems: criteria, the criteria vector, budget and archive, scalarised runs, the native tuners' fronts."""

import itertools
import tomllib
from importlib import import_module
from pathlib import Path

import numpy as np
import pytest

from bench import parametrize_with_checks
from bench.loop.metrics import evaluate_controller
from bench.loop.sensitivity import feedback_rows, peaks
from bench.model import registry
from bench.model.contracts import Controller, Tuner, first_line
from bench.model.errors import BudgetExceeded, UsageError
from bench.experiment import pareto
from bench.simulation.engine import simulate
from bench.tuning.criteria import Criterion, chebyshev, parse_criteria, weight_design
from bench.tuning.dominance import dominates, non_dominated
from bench.tuning.front import tune_front
from bench.tuning.problem import Problem
from bench.tuning.run_tuner import run_tuner
from tuners.optuna_motpe import OptunaMOTPE
from tuners.optuna_nsga2 import OptunaNSGA2
from tuners.pso import PSOTuner
from tuners.pymoo_nsga2 import PymooNSGA2
from tuners.sampling import RandomSearch

ROOT = Path(__file__).resolve().parents[1]
NATIVE = (OptunaNSGA2, OptunaMOTPE, PymooNSGA2)


@pytest.fixture(scope="module")
def fotd():
    return registry.make_plant("ah-fotd:T=1").instance()


def box_points(inst, n, seed=0):
    lo, hi = inst.bounds
    return np.random.default_rng(seed).uniform(lo, hi, size=(n, 2))


# --------------------------------------------------------------------------- criteria


def test_criteria_parse_with_servo_as_the_default_scenario_and_no_scenario_for_the_peaks():
    assert parse_criteria("itse, IAE@load ,Ms,peak_u@load,tv_u") == (
        Criterion("itse", "servo"), Criterion("iae", "load"), Criterion("Ms"), Criterion("peak_u", "load"),
        Criterion("tv_u", "servo"))  # fmt: skip
    assert parse_criteria(["ise@servo", "Mks"]) == (Criterion("ise", "servo"), Criterion("Mks"))


@pytest.mark.parametrize("spec, message", [
    ("itse,overshoot", r"unknown criterion metric 'overshoot' in 'overshoot'; valid: ise, iae, itae, itse, peak_u, tv_u, Ms"),
    ("itse,iae@ramp", r"unknown scenario 'ramp' in criterion 'iae@ramp'; valid: servo, load"),
    ("itse,itse@servo", r"criterion itse@servo is given twice"),
    ("itse", r"at least 2 criteria, got 1: itse@servo"),
    ("itse,gain_margin", r"gain_margin is maximised and cannot be a criterion"),
    ("itse,Ms@load", r"Ms is a property of the loop and takes no scenario"),
])  # fmt: skip
def test_bad_criteria_are_one_line_usage_errors(spec, message):
    with pytest.raises(UsageError, match=message) as caught:
        parse_criteria(spec)
    assert "\n" not in str(caught.value)


def test_the_weight_design_is_the_simplex_lattice_and_the_scalarisation_is_the_augmented_chebyshev(fotd):
    assert weight_design(2).tolist() == [[0, 1], [0.25, 0.75], [0.5, 0.5], [0.75, 0.25], [1, 0]]
    assert len(weight_design(3)) == 6 and np.allclose(weight_design(3).sum(axis=1), 1.0)
    problem = Problem(fotd, criteria="itse,Ms", budget=1)
    norm = problem.normalisation
    F = np.array([[2.0, 1.5], [1.3, 1.9]])
    Z = (F - norm.ideal) / (norm.nadir - norm.ideal)  # by hand: max_j w_j z_j + 0.05 sum_j w_j z_j
    w = np.array([0.25, 0.75])
    expected = [max(w * z) + 0.05 * sum(w * z) for z in Z]
    assert chebyshev(F, w, norm) == pytest.approx(expected, rel=1e-12)
    # the normalisation is fixed by the box, not by what a run evaluates
    problem.evaluate(box_points(fotd, 1))
    again = Problem(fotd, criteria="itse,Ms", budget=1).normalisation
    assert again is norm and np.array_equal(again.ideal, norm.ideal) and np.array_equal(again.nadir, norm.nadir)
    with pytest.raises(ValueError, match="read-only"):
        norm.ideal[0] = 0.0
    narrower = Problem(fotd, criteria="itse,Ms", budget=1, bounds=([0.0, 0.0], [1.5, 2.0])).normalisation
    assert not np.array_equal(narrower.nadir, norm.nadir)
    assert norm.ideal[1] >= 1.0 and np.all(norm.nadir > norm.ideal)


# --------------------------------------------------------------------------- the vector


def test_the_vector_equals_the_separate_scalar_problems_candidate_for_candidate(fotd):
    X = box_points(fotd, 40)
    F = Problem(fotd, criteria="itse,iae@load,Ms", budget=40).evaluate_vector(X)
    itse = Problem(fotd, objective="itse", budget=40).evaluate(X)
    iae_load = Problem(fotd, objective="iae", scenario="load", budget=40).evaluate(X)
    ms = Problem(fotd, constraints=["Ms<=100"], budget=40).evaluate_full(X).values[:, 0]
    unstable = ~np.isfinite(itse)
    assert 0 < unstable.sum() < len(X)  # both kinds in the sample
    assert np.array_equal(F[:, 0], itse) and np.array_equal(F[:, 1], iae_load) and np.array_equal(F[:, 2], ms)
    assert np.all(np.isinf(F[unstable]))


def test_the_peak_and_total_variation_of_u_are_the_step_metrics_of_the_stored_response(fotd):
    X = np.array([[0.5, 0.5], [1.0, 0.3], [0.2, 0.9]])
    F = Problem(fotd, criteria="tv_u@load,peak_u@servo", budget=3).evaluate_vector(X)
    for x, (tv, peak) in zip(X, F):
        load = evaluate_controller(fotd, Controller("pi", tuple(x)), scenario="load")
        servo = evaluate_controller(fotd, Controller("pi", tuple(x)), scenario="servo")
        assert tv == pytest.approx(load["total_variation_u"], rel=1e-12)
        assert peak == pytest.approx(servo["peak_u"], rel=1e-12)


def test_constraints_judge_a_vector_as_they_judge_a_scalar_and_the_front_is_feasible(fotd):
    X = box_points(fotd, 40, seed=1)
    constraints = ["peak_u<=1.5", "Mt<=1.3"]
    problem = Problem(fotd, criteria="itse,iae@load", constraints=constraints, budget=40)
    ev = problem.evaluate_full(X)
    scalar = Problem(fotd, constraints=constraints, budget=40).evaluate_full(X)
    assert np.array_equal(ev.feasible, scalar.feasible) and np.array_equal(ev.values, scalar.values)
    assert 0 < ev.feasible.sum() < len(X)
    assert np.array_equal(ev.vector[:, 0], scalar.cost)
    front = problem.front()
    assert len(front) and np.all(front.feasible)
    assert {tuple(x) for x in front.X} <= {tuple(x) for x in X[ev.feasible]}


# --------------------------------------------------------------------------- budget and archive


def test_a_candidate_counts_once_whatever_its_scenarios_and_the_archive_holds_what_was_evaluated(fotd):
    problem = Problem(fotd, criteria="itse,iae@load,tv_u@load", budget=7)
    X = box_points(fotd, 5)
    problem.evaluate_vector(X)
    assert problem.n_evals == 5 and problem.remaining == 2 and len(problem.history) == 5
    with pytest.raises(BudgetExceeded):
        problem.evaluate_vector(box_points(fotd, 3, seed=2))
    archive = problem.archive()
    assert np.array_equal(archive.X, X) and archive.F.shape == (5, 3) and problem.n_evals == 5
    view = problem.scalarised([1.0, 0.0, 0.0], 5)
    with pytest.raises(BudgetExceeded):  # the view's budget is 5, its problem has 2 left
        view.evaluate(box_points(fotd, 3, seed=3))


class Recording(Tuner):
    """Random batches of three, each recorded."""

    name = "recording"

    def __init__(self, *, log=None):
        self.log = log

    def tune(self, problem, rng):
        lo, hi = problem.bounds
        while problem.remaining:
            X = rng.uniform(lo, hi, size=(min(3, problem.remaining), problem.dim))
            problem.evaluate(X)
            self.log.append(X)
        return problem.result()


def test_tune_front_splits_the_budget_over_the_weights_and_archives_every_evaluation(fotd):
    log: list = []
    problem = Problem(fotd, criteria="itse,Ms", budget=37)
    found = tune_front(Recording(log=log), problem, np.random.default_rng(0))
    assert [r.n_evals for r in found.runs] == [8, 8, 7, 7, 7] and problem.n_evals == 37
    assert found.result.status == "ok" and found.result.n_evals == len(found.result.history) == 37
    assert np.array_equal(found.archive.X, np.concatenate(log))
    assert np.array_equal(found.weights, weight_design(2))


class FailsAtSomeWeights(Recording):
    """Raises after its first batch on the runs whose first weight is below ``below`` (for tests)."""

    def __init__(self, *, log=None, below=0.5):
        self.log, self.below = log, below

    def tune(self, problem, rng):
        lo, hi = problem.bounds
        problem.evaluate(rng.uniform(lo, hi, size=(1, problem.dim)))
        if problem.weights[0] < self.below:
            raise RuntimeError(f"no front at weight {problem.weights[0]:g}")
        return super().tune(problem, rng)


def test_a_front_says_which_of_its_scalarised_runs_failed_and_keeps_the_traceback(fotd):
    found = tune_front(FailsAtSomeWeights(log=[]), Problem(fotd, criteria="itse,Ms", budget=20), np.random.default_rng(0))
    assert found.result.status == "ok" and len(found.front)  # the front of the runs that ended well
    assert found.result.message.startswith("2 of 5 scalarised runs failed, the first: RuntimeError: no front at weight 0")
    assert found.result.traceback.endswith("RuntimeError: no front at weight 0")
    every = tune_front(FailsAtSomeWeights(log=[], below=2.0), Problem(fotd, criteria="itse,Ms", budget=20),
                       np.random.default_rng(0))  # fmt: skip
    assert every.result.status == "error" and every.result.message == "RuntimeError: no front at weight 0"
    assert "in tune" in every.result.traceback and len(every.archive) == 5  # each run's one evaluation is kept


def test_a_scalar_tuner_runs_on_a_multi_objective_problem_itself_and_through_tune_front(fotd):
    direct = run_tuner(PSOTuner(), Problem(fotd, criteria="itse,Ms", budget=60), np.random.default_rng(0))
    assert direct.status == "ok" and direct.n_evals <= 60
    problem = Problem(fotd, criteria="itse,Ms", budget=200)
    found = tune_front(PSOTuner(), problem, np.random.default_rng(0))
    assert found.result.status == "ok" and len(found.archive) == problem.n_evals <= 200
    archived = {tuple(x) for x in found.archive.X}
    assert len(found.front) >= 3 and all(tuple(x) in archived for x in found.front.X)
    feasible = found.archive.F[found.archive.feasible]
    for f in found.front.F:  # no evaluated point dominates a front point, and every other one is dominated
        assert not any(dominates(g, f) for g in feasible)
    others = [g for g in feasible if not any(np.array_equal(g, f) for f in found.front.F)]
    assert all(any(dominates(f, g) for f in found.front.F) for g in others)


def test_the_non_dominated_filter_agrees_with_the_definition():
    rng = np.random.default_rng(5)
    for k in (2, 3):
        F = rng.integers(0, 6, size=(60, k)).astype(float)  # many ties and duplicates
        brute = [not any(dominates(g, f) for g in F) and not any(np.array_equal(g, f) for g in F[:i])
                 for i, f in enumerate(F)]  # fmt: skip
        assert non_dominated(F).tolist() == brute
        assert non_dominated(F).tolist() == pareto.non_dominated(F).tolist()  # the reports' filter: the same one
    with pytest.raises(ValueError, match="finite"):
        non_dominated([[1.0, np.inf]])


# --------------------------------------------------------------------------- native tuners


@pytest.mark.parametrize("cls", [*NATIVE, RandomSearch])
def test_a_native_tuner_fills_the_archive_within_budget_and_one_seed_gives_one_front(cls, fotd):
    fronts = []
    for _ in range(2):
        problem = Problem(fotd, criteria="itse,Ms", budget=60, constraints=["peak_u<=3"])
        found = tune_front(cls(), problem, np.random.default_rng(3))
        assert cls.multiobjective and found.result.status == "ok", found.result.message
        assert len(found.archive) == problem.n_evals <= 60 and len(found.weights) == 0
        fronts.append(found.front)
    assert len(fronts[0]) >= 1
    assert np.array_equal(fronts[0].X, fronts[1].X) and np.array_equal(fronts[0].F, fronts[1].F)
    other = tune_front(cls(), Problem(fotd, criteria="itse,iae@load", budget=60), np.random.default_rng(4)).archive
    assert not np.array_equal(other.X, tune_front(cls(), Problem(fotd, criteria="itse,iae@load", budget=60),
                                                  np.random.default_rng(3)).archive.X)  # fmt: skip


def hypervolume_2d(F, ref) -> float:
    """The area dominated by the points ``F`` (minimised) and bounded by ``ref``: sorted by the first criterion, rectangles."""
    F = np.asarray([f for f in F if np.all(f < ref)])
    if not len(F):
        return 0.0
    F = F[non_dominated(F)]
    F = F[np.argsort(F[:, 0])]
    right = np.append(F[1:, 0], ref[0])
    return float(np.sum((right - F[:, 0]) * (ref[1] - F[:, 1])))


def test_hypervolume_2d_by_hand_and_as_moocore_computes_it():
    assert hypervolume_2d([[0.0, 0.5], [0.5, 0.0], [0.6, 0.6]], np.array([1.0, 1.0])) == pytest.approx(0.5 + 0.25)
    F = np.random.default_rng(2).uniform(0.0, 1.2, size=(50, 2))
    ref = np.array([1.1, 1.1])
    assert hypervolume_2d(F, ref) == pytest.approx(pareto.hypervolume(F, ref), rel=1e-12)


# the share of the dense grid's hypervolume each native tuner's front reaches at 1000 evaluations (measured: optuna-nsga2
# 0.9996-1.0039 over seeds 0-9, pymoo-nsga2 0.999-1.004 and optuna-motpe 1.004-1.006 over seeds 0-2); with Optuna's
# default mutation, a uniform redraw of a gene, NSGA-II stays short in the thin tail towards Ms = 1 near the zero-gain
# corner (0.940-0.976 over seeds 0-2)
@pytest.mark.slow
@pytest.mark.parametrize("tuner", [OptunaNSGA2(), PymooNSGA2(), OptunaMOTPE()], ids=lambda t: t.name)
def test_a_native_front_matches_a_dense_grid_front_of_itse_and_ms(tuner, fotd):
    lo, hi = fotd.bounds
    axes = [lo[j] + (np.arange(200) + 0.5) * (hi[j] - lo[j]) / 200 for j in range(2)]
    G = np.array(list(itertools.product(*axes)))
    sim = simulate(fotd, G)
    grid = np.column_stack([sim.integrals[:, 3], peaks(fotd, feedback_rows(G), "pi", stable=sim.stable)["Ms"]])
    grid = grid[np.all(np.isfinite(grid), axis=1)]
    grid_front = grid[non_dominated(grid)]
    ideal, nadir = grid_front.min(axis=0), grid_front.max(axis=0)
    ref = np.array([1.1, 1.1])

    problem = Problem(fotd, criteria="itse,Ms", budget=1000)
    found = tune_front(tuner, problem, np.random.default_rng(0))
    assert found.result.status == "ok" and problem.n_evals == 1000
    tuned = hypervolume_2d((found.front.F - ideal) / (nadir - ideal), ref)
    dense = hypervolume_2d((grid_front - ideal) / (nadir - ideal), ref)
    assert tuned >= 0.99 * dense, (tuned, dense)


# --------------------------------------------------------------------------- plugin checks


def test_every_tuner_entry_point_of_the_project_is_described_by_its_docstring_line():
    entry_points = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["entry-points"]["tunebench.tuners"]
    described = tomllib.loads((ROOT / "tuners" / "plugins.toml").read_text())["tuners"]
    assert set(described) == set(entry_points)
    for name, target in entry_points.items():
        module, _, attr = target.partition(":")
        cls = getattr(import_module(module), attr)
        assert cls.name == name and described[name] == first_line(cls.__doc__), name


@parametrize_with_checks(list(NATIVE))
def test_native_tuner_conformance(check):
    check()


def test_a_robust_vector_aggregates_each_criterion_over_the_instances(fotd):
    from bench.tuning.robust import Robust

    plant = registry.make_plant("ah-fotd:T=1")
    instances = [plant.instance(np.random.default_rng(s)) for s in (1, 2)]
    X = box_points(fotd, 12, seed=4)
    F = Problem(fotd, criteria="itse,Ms", budget=12, robust=Robust(2, "max"), instances=instances).evaluate_vector(X)
    each = [Problem(inst, criteria="itse,Ms", budget=12).evaluate_vector(X) for inst in instances]
    assert np.array_equal(F, np.maximum(*each))


def test_a_pid_vector_has_the_peak_sensitivity_of_the_constraints(fotd):
    X = np.array([[0.6, 0.4, 0.2, 0.05], [0.3, 0.2, 0.1, 0.1]])
    F = Problem(fotd, controller="pidf", criteria="iae,Ms", budget=2).evaluate_vector(X)
    scalar = Problem(fotd, controller="pidf", objective="iae", constraints=["Ms<=100"], budget=2).evaluate_full(X)
    assert np.all(np.isfinite(F)) and np.array_equal(F[:, 0], scalar.cost) and np.array_equal(F[:, 1], scalar.values[:, 0])


@pytest.mark.parametrize("cls", NATIVE)
def test_a_native_tuner_declares_a_range_for_every_parameter_and_refuses_a_population_of_one(cls):
    assert set(cls.ranges) == set(cls.parameters())
    assert all(cls.ranges[key].problem(default) is None for key, default in cls.parameters().items())
    size = next((key for key in ("population_size", "pop_size") if key in cls.ranges), None)
    if size:
        with pytest.raises(UsageError, match=rf"parameter {size} must be in \[2, "):
            cls.check_params({size: 1})


def test_an_experiment_that_names_no_tuners_runs_the_scalar_ones_as_before():
    from bench.experiment.config import Experiment
    from bench.model import registry

    names = {e.name for e in Experiment().resolved().tuners}
    assert names == {n for n, cls in registry.tuners().items() if cls.scalar}
    assert names == {"amigo", "differential-evolution", "fuzzy-pi", "fuzzy-pso", "grid-search", "hand-pi", "imc", "nelder-mead",
                     "optuna-cmaes", "optuna-tpe", "pso", "pso-standard", "random-search", "simc", "ziegler-nichols"}  # fmt: skip
