"""Multi-objective studies in runs: config, fronts in the run folder, their cost, history and report, and ``tune --objectives``."""

import json

import numpy as np
import pandas as pd
import pytest

from bench.cli import main
from bench.experiment import run_folder, seeding
from bench.experiment.config import parse_experiment
from bench.experiment.pareto import hypervolume, knee_point, non_dominated
from bench.experiment.runner import FRONT_FILE, experiment_digest, run_experiment
from tests.conftest import assert_one_line_usage_error
from bench.model.registry import make_plant
from bench.tuning.criteria import DESIGN_POINTS, design
from bench.tuning.dominance import non_dominated as mutually_non_dominated
from bench.tuning.problem import Problem

STUDY = ["itse", "Ms"]
PLANTS = ["ah-lag:n=4", "stepper"]


def experiment(**overrides):
    data = {"name": "mo", "tuners": ["random-search", "pso"], "plants": PLANTS, "objectives": [STUDY], "seeds": 2,
            "budget": 20, "n_jobs": 1, "plant_constraints": True} | overrides  # fmt: skip
    return parse_experiment(data).resolved()


@pytest.fixture(scope="module")
def study_run(tmp_path_factory):
    exp = experiment()
    return exp, run_experiment(exp, tmp_path_factory.mktemp("mo") / "run", quiet=True)


def case_instance(exp, plant: str, seed: int):
    return exp.instance(plant, seeding.plant_rng(exp.root_seed, seed, plant))


def fixed_scale(inst, criteria, constraints=()):
    """Ideal and nadir bounding the fronts of the design's stable points and of those that meet ``constraints`` (of
    the dense design's where none of the design does), computed here from the designs themselves."""
    problem = Problem(inst, criteria=criteria, budget=10_000, constraints=constraints)
    lo, hi = problem.bounds
    ev = problem.evaluate_full(design(lo, hi))
    F = ev.vector
    front = F[non_dominated(F)]
    ideal, nadir = front.min(axis=0), front.max(axis=0)
    if constraints and not ev.feasible.any():
        ev = problem.evaluate_full(design(lo, hi, n=4096))
    if constraints and ev.feasible.any():
        feasible = ev.vector[ev.feasible]
        feasible = feasible[non_dominated(feasible)]
        ideal, nadir = np.minimum(ideal, feasible.min(axis=0)), np.maximum(nadir, feasible.max(axis=0))
    return ideal, nadir


def direct_cost(F, ideal, nadir) -> float:
    """1 - HV/1.1^m of ``F`` normalised by (ideal, nadir), criteria below the ideal at the ideal; each span at least
    1e-6 of max(|ideal|, |nadir|), 1 where both are 0."""
    floor = 1e-6 * np.maximum(np.abs(ideal), np.abs(nadir))
    span = np.where(floor > 0, np.maximum(nadir - ideal, floor), 1.0)
    Z = np.maximum((np.asarray(F, dtype=float) - ideal) / span, 0.0)
    return 1.0 - hypervolume(Z, 1.1) / 1.1 ** Z.shape[1]


# --------------------------------------------------------------------------- config


def test_a_list_of_criteria_is_one_study_in_its_canonical_spelling():
    exp = parse_experiment({"objectives": ["iae", ["ITSE", "iae@load", "ms"]]})
    assert exp.objectives == ["iae", ["itse", "iae@load", "Ms"]]
    assert exp.objective_names == ["iae", "itse,iae@load,Ms"]


@pytest.mark.parametrize("objectives, words", [
    ([["itse"]], ["objectives.0", "at least 2 criteria"]),
    ([["itse", "gain_margin"]], ["objectives.0", "gain_margin is maximised"]),
    ([["itse", "Ms@load"]], ["objectives.0", "takes no scenario"]),
    ([["itse", "iae@ramp"]], ["objectives.0", "unknown scenario 'ramp'"]),
    ([["itse", "mse"]], ["objectives.0", "unknown criterion metric 'mse'"]),
    (["itse", ["itse", "Ms"], ["itse@servo", "ms"]], ["objective 'itse,Ms' is listed twice"]),
    (["mse"], ["objectives.0", "unknown objective 'mse'"]),
])  # fmt: skip
def test_bad_criteria_in_a_config_are_one_line_errors(objectives, words):
    assert_one_line_usage_error(parse_experiment, {"objectives": objectives}, words=words)


def test_a_config_without_studies_keeps_its_digest():
    # the digest of this experiment before objectives could hold studies
    exp = parse_experiment({"name": "t", "tuners": ["pso"], "plants": ["stepper"], "objectives": ["itse", "iae"], "seeds": 2,
                            "budget": 10})  # fmt: skip
    assert experiment_digest(exp) == "d695054a7ea88b3d96e3d7a9df730e341b1881609d0f63e45009375f1f679236"


def test_the_config_of_a_study_round_trips(study_run):
    from bench.experiment.config import read_toml

    exp, out = study_run
    again = parse_experiment(read_toml(out / "config.toml"))
    assert again.objectives == [STUDY] and experiment_digest(again) == experiment_digest(exp)


@pytest.mark.parametrize("argv, words", [
    (["run", "--objectives", "itse", "--tuners", "pso"], ["--objectives", "at least 2 criteria"]),
    (["run", "--objectives", "itse,phase_margin_deg"], ["--objectives", "phase_margin_deg is maximised"]),
    (["tune", "--tuner", "pso", "--plant", "stepper", "--objectives", "itse,itse@servo"], ["--objectives", "given twice"]),
])  # fmt: skip
def test_bad_objectives_flags_are_one_line_usage_errors(argv, words, capsys):
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1
    for word in words:
        assert word in err


# --------------------------------------------------------------------------- a run with a study


def test_the_front_table_holds_each_cases_non_dominated_feasible_points_as_evaluated(study_run):
    exp, out = study_run
    runs, fronts = pd.read_parquet(out / "runs.parquet"), pd.read_parquet(out / FRONT_FILE)
    assert set(runs["objective"]) == {"itse,Ms"} and len(runs) == 2 * 2 * 2
    assert {"tuner", "plant", "objective", "seed", "controller", "point", "knee", "kp", "ki", "itse", "Ms"} <= set(fronts)
    assert "front" not in runs  # the text the case stores goes to front.parquet
    for (_, plant, seed), f in fronts.groupby(["tuner", "plant", "seed"]):
        F = f[STUDY].to_numpy()
        assert mutually_non_dominated(F).all()  # duplicates of a front point are all kept
        inst = case_instance(exp, plant, seed)
        fresh = Problem(inst, criteria=STUDY, budget=len(f), constraints=exp.constraints_for(plant))
        ev = fresh.evaluate_full(f[["kp", "ki"]].to_numpy())
        np.testing.assert_allclose(ev.vector, F, rtol=1e-12)
        assert ev.feasible.all()
    assert len(fronts.groupby(["tuner", "plant", "seed"])) >= 6  # most cases found a feasible point


def test_the_cost_is_one_minus_the_normalised_hypervolume_of_the_stored_front(study_run):
    exp, out = study_run
    runs, fronts = pd.read_parquet(out / "runs.parquet"), pd.read_parquet(out / FRONT_FILE)
    for row in runs.itertuples():
        ideal, nadir = fixed_scale(case_instance(exp, row.plant, row.seed), STUDY, exp.constraints_for(row.plant))
        mine = fronts[(fronts.tuner == row.tuner) & (fronts.plant == row.plant) & (fronts.seed == row.seed)]
        expected = direct_cost(mine[STUDY].to_numpy(), ideal, nadir) if len(mine) else 1.0
        assert row.cost == pytest.approx(expected, abs=1e-12)
        assert row.hypervolume == pytest.approx((1.0 - expected) * 1.21, abs=1e-12)
        assert 0.0 <= row.cost <= 1.0
    # most cases on ah-lag:n=4 have a front inside the reference box; on stepper peak_u <= 2 leaves a slice of the box
    # whose front 20 evaluations do not reach (its old scale, the unconstrained design's, was a point: every cost 0)
    assert (runs.loc[runs["plant"] == "ah-lag:n=4", "cost"] < 1.0).sum() >= 3


def test_the_history_is_the_anytime_cost_and_ends_at_the_cost(study_run):
    _, out = study_run
    runs, history = pd.read_parquet(out / "runs.parquet"), pd.read_parquet(out / "history.parquet")
    for row in runs.itertuples():
        best = history[(history.tuner == row.tuner) & (history.plant == row.plant) & (history.seed == row.seed)]["best"]
        assert len(best) == row.n_evals == 20
        assert np.all(np.diff(best.to_numpy()) <= 0)
        assert best.iloc[-1] == row.cost


def test_the_row_reports_the_knee_point_of_its_front(study_run):
    exp, out = study_run
    runs, fronts = pd.read_parquet(out / "runs.parquet"), pd.read_parquet(out / FRONT_FILE)
    for row in runs.itertuples():
        mine = fronts[(fronts.tuner == row.tuner) & (fronts.plant == row.plant) & (fronts.seed == row.seed)]
        if mine.empty:
            continue
        ideal, nadir = fixed_scale(case_instance(exp, row.plant, row.seed), STUDY, exp.constraints_for(row.plant))
        knee = mine.iloc[knee_point(mine[STUDY].to_numpy(), ideal, nadir)]
        assert bool(knee["knee"]) and int(mine["knee"].sum()) == 1
        assert (row.kp, row.ki) == (knee["kp"], knee["ki"])
        assert row.ITSE == pytest.approx(knee["itse"], rel=1e-9) and row.Ms == pytest.approx(knee["Ms"], rel=1e-9)


def test_adding_a_tuner_changes_no_other_tuners_cost(study_run, tmp_path):
    _, out = study_run
    alone = run_experiment(experiment(tuners=["random-search"]), tmp_path / "alone", quiet=True)
    both = pd.read_parquet(out / "runs.parquet").set_index(["tuner", "plant", "seed"])
    one = pd.read_parquet(alone / "runs.parquet").set_index(["tuner", "plant", "seed"])
    pd.testing.assert_series_equal(one["cost"], both.loc[one.index, "cost"])
    pd.testing.assert_frame_equal(pd.read_parquet(alone / FRONT_FILE),
                                  pd.read_parquet(out / FRONT_FILE).query("tuner == 'random-search'").reset_index(drop=True))  # fmt: skip


def test_a_run_without_studies_writes_the_tables_it_always_did(study_run, tmp_path):
    """The scalar cases of a run with a study are those of the same run without it, column for column."""
    scalar = run_experiment(experiment(objectives=["itse"]), tmp_path / "scalar", quiet=True)
    mixed = run_experiment(experiment(objectives=["itse", STUDY]), tmp_path / "mixed", quiet=True)
    assert not (scalar / FRONT_FILE).exists() and (mixed / FRONT_FILE).exists()
    a, b = pd.read_parquet(scalar / "runs.parquet"), pd.read_parquet(mixed / "runs.parquet")
    assert "hypervolume" not in a and "front" not in a and "hypervolume" in b
    np.testing.assert_array_equal(a["cost"], a["ITSE"])
    same = b[b["objective"] == "itse"].reset_index(drop=True)[a.columns]
    timing = ["wall_time_s", "sim_time_s"]
    pd.testing.assert_frame_equal(a.drop(columns=timing), same.drop(columns=timing), check_dtype=False)
    ha, hb = pd.read_parquet(scalar / "history.parquet"), pd.read_parquet(mixed / "history.parquet")
    pd.testing.assert_frame_equal(ha, hb[hb["objective"] == "itse"].reset_index(drop=True))
    refs = pd.read_parquet(mixed / "references.parquet")
    scalar_refs = pd.read_parquet(scalar / "references.parquet")
    pd.testing.assert_frame_equal(scalar_refs, refs[refs["objective"] == "itse"].reset_index(drop=True))


def test_a_studys_reference_is_the_cost_of_a_dense_grids_front(study_run):
    from bench.experiment.reference import GRID

    exp, out = study_run
    refs = pd.read_parquet(out / "references.parquet")
    assert set(refs["objective"]) == {"itse,Ms"} and len(refs) == len(PLANTS) * 2
    ref = refs[(refs.plant == "ah-lag:n=4") & (refs.seed == 1)].iloc[0]
    inst = case_instance(exp, "ah-lag:n=4", 1)
    lo, hi = inst.bounds
    X = np.array([[kp, ki] for kp in np.linspace(lo[0], hi[0], GRID) for ki in np.linspace(lo[1], hi[1], GRID)])
    ev = Problem(inst, criteria=STUDY, budget=len(X), constraints=exp.constraints_for("ah-lag:n=4")).evaluate_full(X)
    F, feasible = ev.vector, ev.feasible & np.isfinite(ev.vector).all(axis=1)  # the front of the run's problem: Ms <= 1.4
    ideal, nadir = fixed_scale(inst, STUDY, exp.constraints_for("ah-lag:n=4"))
    assert ref["n_evals"] == GRID**2 and 0.0 < ref["cost"] < 1.0 and 0 < feasible.sum() < len(X)
    assert ref["cost"] == pytest.approx(direct_cost(F[feasible], ideal, nadir), abs=1e-12)
    assert ref["cost"] > direct_cost(F[np.isfinite(F).all(axis=1)], ideal, nadir)  # the constraint cuts the front
    # the tuners' costs lie above the grid's front's on that plant: 20 evaluations against 4096
    runs = pd.read_parquet(out / "runs.parquet")
    assert (runs.loc[runs.plant == "ah-lag:n=4", "cost"] > refs.loc[refs.plant == "ah-lag:n=4", "cost"].min()).all()


def test_the_report_has_a_trade_off_section_with_its_figures_and_tables(study_run):
    from bench.reporting.report import build_report

    _, out = study_run
    build_report(out)
    text = (out / "report.md").read_text()
    assert "## Trade-offs (trade-off itse / Ms, servo)" in text and "1 - HV/1.21" in text
    assert not run_folder._foreign_inside(out)  # the report recorded every table and figure: --force may delete them
    for name in ("fronts-itse_Ms.png", "eaf-difference-itse_Ms.png", "knee-itse_Ms.png", "convergence-itse_Ms.png"):
        assert (out / "figures" / name).is_file() and f"figures/{name}" in text
    knees = pd.read_csv(out / "stats" / "knees-itse_Ms.csv")
    runs = pd.read_parquet(out / "runs.parquet")
    best = runs.loc[runs[runs.plant == PLANTS[0]]["cost"].idxmin()]
    row = knees[knees.plant == PLANTS[0]].iloc[0]
    assert (row["tuner"], row["seed"], row["kp"]) == (best["tuner"], best["seed"], best["kp"])
    surfaces = pd.read_csv(out / "stats" / "attainment-itse_Ms.csv")
    assert set(surfaces["tuner"]) <= {"random-search", "pso"} and len(surfaces)
    verdicts = json.loads((out / "stats" / "verdicts.json").read_text())
    assert any(v["objective"] == "itse,Ms" for v in verdicts)
    assert "on the trade-off cost (1 - HV/prod(r)) of itse / Ms over all plants" in text and "ITSE,MS" not in text


def test_the_report_names_a_studys_blocks_without_a_fixed_target(study_run, tmp_path):
    import shutil

    from bench.reporting.report import build_report

    _, out = study_run
    copy = tmp_path / "run"
    shutil.copytree(out, copy)
    refs = pd.read_parquet(copy / "references.parquet")
    refs.loc[refs.plant == "stepper", "cost"] = [np.inf, 1.0]  # no feasible grid point; a grid front without volume
    refs.loc[(refs.plant == "ah-lag:n=4") & (refs.seed == 0), "cost"] = 0.995  # even its 1 % target is above 1
    refs.loc[(refs.plant == "ah-lag:n=4") & (refs.seed == 1), "cost"] = 0.9  # its 20 % target is above 1
    refs.to_parquet(copy / "references.parquet", index=False)
    text = build_report(copy).with_suffix(".md").read_text()
    assert "Blocks without a fixed target (no stable fixed PI of the grid meets the constraints" in text
    assert "reaches the ideal or has no volume): ah-lag:n=4 (1); stepper (2)." in text
    assert "so a block has no target of 1 or more: 1 block(s) have no 20 % target." in text
    hits = pd.read_csv(copy / "stats" / "fixed_target.csv")
    assert set(zip(hits["plant"], hits["seed"], hits["precision"])) == {("ah-lag:n=4", 1, 0.01), ("ah-lag:n=4", 1, 0.05)}


# --------------------------------------------------------------------------- tune --objectives


def test_tune_objectives_prints_the_front_and_its_hypervolume(capsys):
    argv = ["tune", "--tuner", "random-search", "--plant", "ah-lag:n=4", "--objectives", "itse,Ms", "--budget", "16", "--json"]
    assert main(argv) == 0
    record = json.loads(capsys.readouterr().out)
    assert record["objective"] == "itse,Ms" and record["status"] == "ok" and record["n_evals"] == 16
    X = np.array([[p["gains"]["kp"], p["gains"]["ki"]] for p in record["front"]])
    F = np.array([[p["criteria"]["itse"], p["criteria"]["Ms"]] for p in record["front"]])
    assert len(F) and non_dominated(F).all()
    inst = make_plant("ah-lag:n=4").instance()
    np.testing.assert_allclose(Problem(inst, criteria=STUDY, budget=len(X)).evaluate_vector(X), F, rtol=1e-12)
    ideal, nadir = fixed_scale(inst, STUDY)
    assert record["cost"] == pytest.approx(direct_cost(F, ideal, nadir), abs=1e-12)
    assert record["hypervolume"] == pytest.approx(1.21 * (1.0 - record["cost"]), abs=1e-12)
    assert record["front"][record["knee"]]["gains"] == {"kp": record["kp"], "ki": record["ki"]}


def test_a_constraint_that_leaves_a_corner_of_the_box_is_scored_on_its_feasible_front_s_scale(capsys):
    # peak_u <= 0.8 on e^-s/(s+1): no point of the 255-point design meets it, and on the unconstrained design's scale
    # every feasible point lay beyond the reference point (cost 1 for every tuner); the dense design's feasible
    # points widen the scale, so the fronts score below 1 and the tuners can be told apart
    from bench.experiment.reference import compute_front
    from bench.tuning.constraints import constraint_set

    constraints = constraint_set(["peak_u<=0.8"])
    inst = make_plant("ah-fotd:T=1").instance()
    ideal, nadir = fixed_scale(inst, STUDY, constraints)
    unconstrained = fixed_scale(inst, STUDY)
    assert nadir[0] > 10 * unconstrained[1][0]  # the feasible front's ITSE lies far beyond the unconstrained nadir
    argv = ["tune", "--tuner", "optuna-nsga2", "--plant", "ah-fotd:T=1", "--objectives", "itse,Ms", "--budget", "200",
            "--constraint", "peak_u<=0.8", "--json"]  # fmt: skip
    assert main(argv) == 0
    record = json.loads(capsys.readouterr().out)
    F = np.array([[p["criteria"]["itse"], p["criteria"]["Ms"]] for p in record["front"]])
    assert len(F) and record["cost"] == pytest.approx(direct_cost(F, ideal, nadir), abs=1e-12) and record["cost"] < 0.9
    assert direct_cost(F, *unconstrained) == 1.0
    ref = compute_front(inst, "itse,Ms", constraints=constraints)
    assert 0.0 < ref.cost < record["cost"]
    from bench.experiment.reference import GRID

    lo, hi = inst.bounds
    X = np.array([[kp, ki] for kp in np.linspace(lo[0], hi[0], GRID) for ki in np.linspace(lo[1], hi[1], GRID)])
    ev = Problem(inst, criteria=STUDY, budget=len(X), constraints=constraints).evaluate_full(X)
    assert ref.cost == pytest.approx(direct_cost(ev.vector[ev.feasible], ideal, nadir), abs=1e-12)


def test_a_study_under_constraints_in_another_scenario_than_its_criteria_is_scored(capsys):
    # the design is evaluated as the candidates are: in the criteria's scenarios and the constraints' own
    assert main(["tune", "--tuner", "random-search", "--plant", "ah-fotd:T=1", "--objectives", "iae@load,Ms",
                 "--constraint", "Ms<=1.6", "--budget", "60", "--json"]) == 0  # fmt: skip
    record = json.loads(capsys.readouterr().out)
    assert record["status"] == "ok" and len(record["front"]) and 0.0 <= record["cost"] <= 1.0  # it was a traceback
    inst = make_plant("ah-fotd:T=1").instance()
    servo, load = (Problem(inst, criteria="itse,iae@load", budget=1, scenario=s, constraints=["peak_u<=0.8"])
                   for s in ("servo", "load"))  # fmt: skip
    first = servo.normalisation.nadir.copy()  # peak_u is judged on the servo step here, on the load step there
    fresh = Problem(make_plant("ah-fotd:T=1").instance(), criteria="itse,iae@load", budget=1, scenario="load",
                    constraints=["peak_u<=0.8"])  # fmt: skip
    np.testing.assert_array_equal(load.normalisation.nadir, fresh.normalisation.nadir)  # not the servo problem's
    assert not np.array_equal(load.normalisation.nadir, first)


def test_a_criterion_without_spread_on_the_front_adds_no_rounding_noise_to_the_cost():
    # on grinding every PI that meets Ms <= 1.4 has Mks = 1/|P(0)|, the limit as w -> 0: probed, it came out below
    # that by about 1e-11, a noise that put most of the design on the front and, scaled by a span of 1e-11, gave each
    # front point a random Mks coordinate. Taken exactly, the feasible fronts are what they are: a single point
    from bench.experiment.reference import GRID, compute_front
    from bench.experiment.tradeoff import fixed_normalisation, normalised
    from bench.tuning.constraints import default_set

    plant, study = make_plant("grinding"), "itse,iae@load,Mks"
    inst, constraints = plant.instance(), default_set(plant)
    ev = Problem(inst, criteria=study, budget=DESIGN_POINTS, constraints=constraints).evaluate_full(design(*inst.bounds))
    Mks = ev.vector[ev.feasible, 2]
    assert len(Mks) and np.ptp(Mks) == 0.0  # the plant's property, exactly
    scale = fixed_normalisation(inst, study, "pi", constraints=constraints)
    assert scale.span[2] == pytest.approx(1e-6 * Mks[0]) and normalised(ev.vector[ev.feasible], scale)[:, 2].max() == 0.0
    lo, hi = inst.bounds
    X = np.array([[kp, ki] for kp in np.linspace(lo[0], hi[0], GRID) for ki in np.linspace(lo[1], hi[1], GRID)])
    grid = Problem(inst, criteria=study, budget=len(X), constraints=constraints).evaluate_full(X)
    ref = compute_front(inst, study, constraints=constraints)
    assert ref.cost == pytest.approx(direct_cost(grid.vector[grid.feasible], scale.ideal, scale.nadir), abs=1e-12)


def test_the_dense_design_of_a_scale_is_evaluated_in_batches():
    # tv_u keeps a trajectory per point: the 4,095 points of stepper at once would need 2.4 GiB, above the limit
    from bench.experiment.tradeoff import fixed_normalisation
    from bench.tuning.constraints import constraint_set

    scale = fixed_normalisation(make_plant("stepper").instance(), "itse,tv_u", "pi", constraints=constraint_set(["peak_u<=0.8"]))
    assert np.all(np.isfinite(scale.nadir)) and np.all(scale.nadir > scale.ideal)


def test_a_study_block_with_no_feasible_fixed_pi_has_no_reference_as_a_scalar_one():
    from bench.experiment.reference import compute_front, valid
    from bench.tuning.constraints import constraint_set

    inst = make_plant("ah-fotd:T=1").instance().with_bounds([0.5, 0.5], [3.0, 4.0])  # kp >= 0.5: peak_u >= 0.5
    ref = compute_front(inst, "itse,Ms", constraints=constraint_set(["peak_u<=0.4"]))
    assert ref.cost == np.inf and np.isnan(ref.kp) and valid(ref)  # no target, and cached like a scalar one


@pytest.mark.parametrize("name, study", [("tradeoffs", "itse,Ms"), ("tradeoffs3", "itse,iae@load,Mks")])
def test_the_shipped_trade_off_experiments_pit_the_native_tuners_against_scalarised_ones(name, study):
    from bench.experiment.config import experiment_data, shipped_experiments
    from bench.model.registry import lookup

    assert name in shipped_experiments()
    exp = parse_experiment(experiment_data(name)).resolved()
    assert exp.objective_names == [study]
    assert exp.seeds == 10 and exp.budget == 400 and exp.plant_constraints
    assert exp.plants == parse_experiment({}).resolved().plants  # the built-in suite
    native = {t.name for t in exp.tuners if lookup("tuner", t.name).multiobjective}
    assert native == {"optuna-nsga2", "optuna-motpe", "pymoo-nsga2", "random-search"}
    assert {t.name for t in exp.tuners} - native == {"pso", "optuna-tpe", "differential-evolution"}
    # the two differ in their study alone, so a run of both is the one experiment with both studies
    other = parse_experiment(experiment_data("tradeoffs3" if name == "tradeoffs" else "tradeoffs")).resolved()
    assert exp.model_dump(exclude={"name", "objectives"}) == other.model_dump(exclude={"name", "objectives"})


def test_a_missing_front_table_is_rebuilt_from_the_stored_cases(study_run, capsys):
    from bench.experiment.runner import restore_tables

    _, out = study_run
    before = pd.read_parquet(out / FRONT_FILE)
    (out / FRONT_FILE).unlink()
    assert restore_tables(out)
    assert f"rebuilt runs.parquet, history.parquet and {FRONT_FILE}" in capsys.readouterr().err
    pd.testing.assert_frame_equal(pd.read_parquet(out / FRONT_FILE), before)
    assert not restore_tables(out)
