"""Reference costs: the procedure against independent optima, the caches, the runner's table and the CLI."""

from __future__ import annotations

import json
import math

import control
import numpy as np
import pandas as pd
import pytest
import scipy.linalg
import scipy.optimize

from bench.experiment import reference, seeding
from bench.model.contracts import LTIInstance
from bench.simulation.engine import simulate
from bench.model.lti import controllable_form
from bench.tuning.problem import OBJECTIVES, Problem
from bench.experiment.reference import BEAT_TOLERANCE, N_EVALS, Reference, compute, instance_key, reference_for
from bench.model.registry import make_plant, make_tuner
from bench.tuning.run_tuner import run_tuner

CUBIC = ([1.0], [1.0, 3.0, 3.0, 1.0])  # 1/(s+1)^3: an interior PI optimum for ISE and ITSE


def lti_instance(num, den, *, horizon=10.0, dt=1e-3, box=10.0) -> LTIInstance:
    """A delay-free LTIInstance of a transfer function with the PI box [0, box]^2."""
    A, B, C = controllable_form(np.asarray(num, float), np.asarray(den, float))
    return LTIInstance(spec="test", A=A, B=B, C=C, horizon=horizon, dt=dt, bounds=(np.zeros(2), np.full(2, box)),
                       hand_gains=(1.0, 1.0), time_scale=1.0)  # fmt: skip


def lyapunov_integrals(num, den, kp, ki) -> tuple[float, float]:
    """Infinite-horizon ISE and ITSE of a unit reference step under PI(kp, ki), from two Lyapunov equations."""
    closed = np.polyadd(np.polymul([1.0, 0.0], den), np.polymul([kp, ki], num))
    if np.any(np.roots(closed).real >= 0):
        return math.inf, math.inf
    e = control.tf2ss(control.tf(den, closed))  # E(s) = den / (s den + (kp s + ki) num)
    X = scipy.linalg.solve_continuous_lyapunov(e.A, -e.B @ e.B.T)
    Y = scipy.linalg.solve_continuous_lyapunov(e.A, -X)
    return (e.C @ X @ e.C.T).item(), (e.C @ Y @ e.C.T).item()


def box_minimum(f, lo, hi, starts):
    """Best of bounded Nelder-Mead runs of ``f`` from ``starts``: an optimiser independent of the procedure."""
    options = {"xatol": 1e-10, "fatol": 1e-15, "maxfev": 3000}
    runs = [scipy.optimize.minimize(f, x0, method="Nelder-Mead", bounds=list(zip(lo, hi)), options=options) for x0 in starts]
    best = min(runs, key=lambda r: r.fun)
    return best.x, best.fun


def test_the_procedure_spends_more_than_twenty_default_budgets():
    assert N_EVALS == reference.GRID**2 + reference.STARTS * reference.LEVELS * reference.ZOOM**2 >= 20 * 400


@pytest.mark.parametrize("objective, column", [("ise", 0), ("itse", 1)])
def test_reference_matches_the_lyapunov_optimum_of_a_delay_free_plant(objective, column):
    inst = lti_instance(*CUBIC, horizon=50.0, dt=4e-3, box=3.0)
    ref = compute(inst, objective)
    x, best = box_minimum(lambda x: lyapunov_integrals(*CUBIC, *np.clip(x, 0.0, 3.0))[column], [0, 0], [3, 3],
                          [[1.0, 0.3], [2.0, 1.0]])  # fmt: skip
    assert 0.1 < x[0] < 2.9 and 0.1 < x[1] < 2.9  # interior: the box does not set it
    assert ref.cost == pytest.approx(best, rel=2e-5)  # the window's tail and the trapezoid, nothing else
    np.testing.assert_allclose([ref.kp, ref.ki], x, rtol=2e-3)
    assert ref.n_evals == N_EVALS


@pytest.mark.parametrize("spec, objective", [("ah-lag:n=2", "itse"), ("ah-osc:w0=2", "iae"), ("grinding", "itse")])
def test_reference_matches_an_independent_optimisation_of_the_same_cost(spec, objective):
    inst = make_plant(spec).instance(seeding.plant_rng(0, 1, make_plant(spec).spec))
    lo, hi = inst.bounds
    ref = compute(inst, objective)

    def cost(x):
        return float(simulate(inst, np.clip(x, lo, hi)[None]).integrals[0, OBJECTIVES[objective]])

    _, best = box_minimum(cost, lo, hi, [[ref.kp, ref.ki], lo + 0.3 * (hi - lo)])
    assert ref.cost <= best * (1 + 1e-8)  # the polish from the reference's own point finds nothing lower
    assert ref.cost == pytest.approx(best, rel=1e-8)
    assert ref.cost == cost([ref.kp, ref.ki])  # the gains reproduce the cost exactly


@pytest.mark.parametrize("tuner, spec", [("pso", "stepper"), ("pso", "ah-fotd:T=1"), ("pso", "grinding"),
                                         ("optuna-tpe", "stepper"), ("optuna-tpe", "ah-lag:n=4")])  # fmt: skip
def test_no_tuner_of_fixed_pi_in_the_box_beats_the_reference(tuner, spec):
    plant = make_plant(spec)
    inst = plant.instance(seeding.plant_rng(0, 2, plant.spec))
    ref = compute(inst, "itse")
    for seed in range(2 if tuner == "pso" else 1):  # TPE's own work costs more than its simulations
        problem = Problem(inst, objective="itse", budget=400)
        result = run_tuner(make_tuner(tuner), problem, seeding.tuner_rng(0, seed, plant.spec, "itse", tuner))
        assert result.status == "ok"
        assert problem.best_cost >= ref.cost * (1 - BEAT_TOLERANCE)


def test_no_stable_point_in_the_box_gives_an_infinite_reference():
    inst = lti_instance([-1.0], [1.0, 1.0]).with_bounds([5.0, 5.0], [10.0, 10.0])  # positive feedback everywhere
    ref = compute(inst)
    assert math.isinf(ref.cost) and math.isnan(ref.kp) and ref.n_evals == reference.GRID**2


@pytest.mark.slow
@pytest.mark.parametrize("spec", ["ah-fotd:T=1", "ah-lag:n=4"])
def test_a_constrained_reference_is_the_independent_constrained_optimum(spec):
    # the optimum on Ms = 1.4 from a grid, Ms by direct evaluation of the loop and a Brent search along the boundary;
    # the zoom alone stalled 0.26 % above it on ah-lag:n=4, the COBYLA polish reaches it
    from tests.test_constrained_optimum import BOUND, W, constrained_optimum, ms_direct, plant_response

    inst = make_plant(spec).instance()
    ref = compute(inst, "itse", constraints=[f"Ms<={BOUND}"])
    best, _, _ = constrained_optimum(spec)
    assert ref.cost == pytest.approx(best, rel=1e-6) and ref.cost >= best * (1 - 1e-6)
    assert ms_direct(plant_response(inst, W), W, ref.kp, ref.ki)[0] <= BOUND * (1 + 1e-9)
    assert N_EVALS < ref.n_evals <= N_EVALS + reference.POLISH_EVALS
    assert ref.cost > compute(inst, "itse").cost * 1.5  # the constraint is active and costs a lot: the old target was not one


def test_a_constrained_reference_in_a_corner_of_the_box_and_the_constraint_is_that_corner():
    # ah-osc:w0=2 seed 6 under Ms <= 1.4: pure integral action (kp = 0) with the largest ki that keeps Ms <= 1.4.
    # COBYLA's answer there broke the bound by 1e-12 and was refused, so the reference stayed 0.1 % above three tuners
    from tests.test_constrained_optimum import W, itse, ms_direct, plant_response

    plant = make_plant("ah-osc:w0=2")
    inst = plant.instance(seeding.plant_rng(0, 6, plant.spec))
    G = plant_response(inst, W)
    ki = scipy.optimize.brentq(lambda k: ms_direct(G, W, 0.0, k)[0] - 1.4, 0.1, 0.6, xtol=1e-14)
    ref = compute(inst, "itse", constraints=["Ms<=1.4"])
    assert ref.kp == 0.0 and ref.ki == pytest.approx(ki, rel=1e-6)
    assert ref.cost == pytest.approx(itse(inst, 0.0, ki)[0], rel=1e-6)


@pytest.mark.parametrize("spec, constraints", [("stepper", ["peak_u<=2"]), ("grinding", ["Ms<=1.4"]),
                                                ("ah-osc:w0=2", ["Ms<=1.4", "overshoot_pct<=5"])])  # fmt: skip
def test_a_constrained_reference_is_feasible_and_beats_every_feasible_grid_point(spec, constraints):
    inst = make_plant(spec).instance()
    ref = compute(inst, "itse", constraints=constraints)
    judge = Problem(inst, objective="itse", budget=10**4, constraints=constraints)
    ev = judge.evaluate_full([[ref.kp, ref.ki]])
    assert ev.feasible[0] and ev.cost[0] == ref.cost
    lo, hi = inst.bounds
    kp, ki = np.meshgrid(np.linspace(lo[0], hi[0], 90), np.linspace(lo[1], hi[1], 90))  # not the procedure's grid
    grid = judge.evaluate_full(np.c_[kp.ravel(), ki.ravel()])
    assert grid.feasible.any() and ref.cost <= grid.cost[grid.feasible].min()


def test_a_block_without_a_feasible_point_has_an_infinite_reference():
    inst = make_plant("ah-lag:n=4").instance().with_bounds([0.5, 0.5], [3.0, 3.0])
    ref = compute(inst, "itse", constraints=["peak_u<=0.4"])  # u(0+) = kp >= 0.5 on every stable candidate
    assert math.isinf(ref.cost) and math.isnan(ref.kp) and math.isnan(ref.ki) and reference.valid(ref)


def test_a_subnormal_bound_is_a_constraint_like_any_other():
    # Mks <= 1e-310: only C = 0 holds it (max |C S| = 0), the open loop's ITSE of a unit step over 24 s is 24**2 / 2;
    # the polish's normalised slack overflows there, which warned (pytest makes a warning an error)
    ref = compute(make_plant("ah-fotd:T=1").instance(), "itse", constraints=["Mks<=1e-310"])
    assert ref.kp == 0.0 and ref.ki == 0.0 and ref.cost == pytest.approx(24.0**2 / 2, rel=1e-9)


# --------------------------------------------------------------------------- keys and the user cache


def test_the_key_follows_the_instance_and_the_study():
    plant = make_plant("ah-lag:n=2")
    inst = plant.instance()
    key = instance_key(inst, "itse", "servo")
    assert key == instance_key(plant.instance(), "itse", "servo")  # a rebuilt instance: the same key
    others = {
        instance_key(inst, "ise", "servo"),
        instance_key(inst, "itse", "load"),
        instance_key(inst.with_bounds([0, 0], [9, 9]), "itse", "servo"),
        instance_key(plant.instance(seeding.plant_rng(0, 0, plant.spec)), "itse", "servo"),
        instance_key(make_plant("ah-lag:n=3").instance(), "itse", "servo"),
    }
    assert key not in others and len(others) == 5
    ms, mks = "Ms<=1.4", "Mks<=3"
    constrained = instance_key(inst, "itse", "servo", [ms, mks])
    assert constrained == instance_key(inst, "itse", "servo", [mks, ms])  # a set: in any order
    assert (
        len({key, constrained, instance_key(inst, "itse", "servo", [ms]), instance_key(inst, "itse", "servo", ["Ms<=1.5"])}) == 4
    )
    grinding = make_plant("grinding")
    assert instance_key(grinding.instance(), "itse", "servo") == instance_key(grinding.instance(), "itse", "servo")
    assert instance_key(grinding.instance(), "itse", "servo") != instance_key(
        grinding.instance(np.random.default_rng(1)), "itse", "servo"
    )


def test_a_cache_hit_returns_the_identical_reference(tmp_path, monkeypatch):
    monkeypatch.setenv("TUNEBENCH_CACHE", str(tmp_path))
    inst = make_plant("ah-lag:n=2").instance()
    first, cached = reference_for(inst)
    assert not cached and reference.cache_path(instance_key(inst, "itse", "servo")).parent.parent == tmp_path
    monkeypatch.setattr(reference, "compute", lambda *a: pytest.fail("a cached reference was recomputed"))
    second, cached = reference_for(inst)
    assert cached and second == first  # bit for bit: floats round-trip through JSON


@pytest.mark.parametrize("damage", [
    lambda text: text[: len(text) // 2],  # truncated
    lambda text: "\x00\x01 not json",
    lambda text: json.dumps(json.loads(text) | {"cost": -1.0}),  # parses, but no procedure returns it
    lambda text: json.dumps(json.loads(text) | {"key": "0" * 32}),  # somebody else's entry
    lambda text: json.dumps({k: v for k, v in json.loads(text).items() if k != "kp"}),
    lambda text: "[1, 2]",
])  # fmt: skip
def test_a_corrupt_cache_entry_is_recomputed(tmp_path, monkeypatch, damage):
    monkeypatch.setenv("TUNEBENCH_CACHE", str(tmp_path))
    inst = make_plant("ah-lag:n=2").instance()
    first, _ = reference_for(inst)
    path = reference.cache_path(instance_key(inst, "itse", "servo"))
    path.write_text(damage(path.read_text()))
    again, cached = reference_for(inst)
    assert not cached and again == first
    assert reference.read_cached(instance_key(inst, "itse", "servo")) == first  # the entry was rewritten


def test_the_cache_folder_defaults_to_xdg_then_home(monkeypatch, tmp_path):
    monkeypatch.delenv("TUNEBENCH_CACHE")
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert reference.cache_dir() == tmp_path / "xdg" / "tunebench"
    monkeypatch.delenv("XDG_CACHE_HOME")
    monkeypatch.setenv("HOME", str(tmp_path / "home"))
    assert reference.cache_dir() == tmp_path / "home" / ".cache" / "tunebench"


def test_an_unwritable_cache_does_not_stop_the_computation(tmp_path, monkeypatch):
    blocker = tmp_path / "file"
    blocker.write_text("")
    monkeypatch.setenv("TUNEBENCH_CACHE", str(blocker / "below-a-file"))
    ref, cached = reference_for(make_plant("ah-lag:n=2").instance())
    assert not cached and math.isfinite(ref.cost)


# --------------------------------------------------------------------------- the references of a run


def small_run(tmp_path, **overrides):
    from bench.experiment.config import parse_experiment
    from bench.experiment.runner import run_experiment

    data = {"name": "r", "tuners": ["hand-pi", "random-search"], "plants": ["ah-lag:n=2", "ah-int:n=1"], "seeds": 2,
            "budget": 10, "n_jobs": 2, "perturbed": True} | overrides  # fmt: skip
    exp = parse_experiment(data).resolved()
    return exp, run_experiment(exp, tmp_path, quiet=True, resume=(tmp_path / "config.toml").exists())


def test_a_run_writes_one_reference_per_block_and_a_resume_reuses_them(tmp_path, monkeypatch):
    exp, out = small_run(tmp_path / "run", plants=["ah-lag:n=2", "ah-fotd:T=1"])
    table = pd.read_parquet(out / "references.parquet")
    assert list(table.columns) == list(reference.COLUMNS) and len(table) == 4
    for row in table.itertuples():
        inst = exp.instance(row.plant, seeding.plant_rng(0, row.seed, row.plant))
        assert row.key == instance_key(inst, "itse", "servo")
        assert Reference(row.kp, row.ki, row.cost, row.n_evals) == compute(inst, "itse")
        lag = row.plant == "ah-lag:n=2"  # its optimum wants more kp than the box allows
        assert row.on_boundary == lag and (row.kp == inst.bounds[1][0]) == lag
    assert table["key"].nunique() == 4  # perturbed: every seed its own instance
    monkeypatch.setattr(reference, "read_cached", lambda key: None)  # only the run folder can answer now
    monkeypatch.setattr(reference, "safe_compute", lambda *a: pytest.fail("a stored reference was recomputed"))
    small_run(tmp_path / "run", plants=["ah-lag:n=2", "ah-fotd:T=1"])
    pd.testing.assert_frame_equal(pd.read_parquet(out / "references.parquet"), table)


def test_a_constrained_run_measures_its_feasible_tuners_against_the_constrained_reference(tmp_path):
    exp, out = small_run(tmp_path / "run", plants=["ah-fotd:T=1"], tuners=["hand-pi", "random-search", "pso"], budget=200,
                         plant_constraints=True)  # fmt: skip
    table = pd.read_parquet(out / "references.parquet")
    constraints = exp.constraints_for("ah-fotd:T=1")
    assert [str(c) for c in constraints] == ["Ms<=1.4"]
    for row in table.itertuples():
        inst = exp.instance(row.plant, seeding.plant_rng(0, row.seed, row.plant))
        assert row.key == instance_key(inst, "itse", "servo", constraints) != instance_key(inst, "itse", "servo")
        assert Reference(row.kp, row.ki, row.cost, row.n_evals) == compute(inst, "itse", constraints=constraints)
    runs = pd.read_parquet(out / "runs.parquet").merge(table[["seed", "cost"]].rename(columns={"cost": "ref"}), on="seed")
    feasible = runs[runs["feasible"].astype(bool)]
    assert len(feasible) >= 4 and (feasible["cost"] >= feasible["ref"] * (1 - BEAT_TOLERANCE)).all()


def test_a_damaged_references_file_is_rebuilt(tmp_path):
    _, out = small_run(tmp_path / "run", seeds=1)
    table = pd.read_parquet(out / "references.parquet")
    (out / "references.parquet").write_bytes(b"PAR1 damaged")
    small_run(tmp_path / "run", seeds=1)
    pd.testing.assert_frame_equal(pd.read_parquet(out / "references.parquet"), table)


def test_nominal_seeds_share_one_reference(tmp_path, monkeypatch):
    from bench.experiment import execution

    calls = []  # the computations asked for: in the case pool (n_jobs 1: this process asks its case server) or after it
    real, real_task = reference.safe_compute, execution.reference_task
    monkeypatch.setattr(reference, "safe_compute", lambda *a: calls.append(a) or real(*a))
    monkeypatch.setattr(execution, "reference_task", lambda *a: calls.append(a) or real_task(*a))
    monkeypatch.setenv("TUNEBENCH_CACHE", str(tmp_path / "empty-cache"))
    _, out = small_run(tmp_path / "run", perturbed=False, seeds=3, plants=["ah-lag:n=2"], n_jobs=1)
    table = pd.read_parquet(out / "references.parquet")
    assert len(table) == 3 and table["key"].nunique() == 1 and table["cost"].nunique() == 1 and len(calls) == 1
    assert (
        table["cost"].iloc[0] == compute(make_plant("ah-lag:n=2").instance(), "itse").cost
    )  # computed in the case server: the same value


def test_the_reference_command_prints_the_run_s_reference(capsys):
    from bench.cli import main

    plant = make_plant("ah-lag:n=2")
    assert main(["reference", "--plant", "ah-lag:n=2", "--seed", "1", "--json"]) == 0
    record = json.loads(capsys.readouterr().out)
    expected = compute(plant.instance(seeding.plant_rng(0, 1, plant.spec)), "itse")
    assert (record["kp"], record["ki"], record["cost"], record["n_evals"]) == (expected.kp, expected.ki, expected.cost, N_EVALS)
    assert record["instance"] == "seed 1"
    assert main(["reference", "--plant", "ah-lag:n=2", "--objective", "iae"]) == 0
    out = capsys.readouterr().out
    assert "iae" in out and f"{compute(plant.instance(), 'iae').cost:.6g}" in out


def test_the_reference_command_with_a_box_prints_the_reference_of_a_run_with_that_box(tmp_path, capsys):
    from bench.cli import main

    box = [[0.1, 0.05], [1.5, 0.8]]
    _, out = small_run(tmp_path / "run", plants=["ah-lag:n=2"], seeds=1, n_jobs=1, boxes={"ah-lag:n=2": box})
    (row,) = pd.read_parquet(out / "references.parquet").itertuples()
    capsys.readouterr()
    assert main(["reference", "--plant", "ah-lag:n=2", "--seed", "0", "--box", "0.1,0.05,1.5,0.8", "--json"]) == 0
    record = json.loads(capsys.readouterr().out)
    assert record["box"] == box
    assert (record["key"], record["kp"], record["ki"], record["cost"]) == (row.key, row.kp, row.ki, row.cost)
    assert main(["reference", "--plant", "ah-lag:n=2", "--seed", "0", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["key"] != row.key  # the plant's own box is another block


@pytest.mark.parametrize("argv, words", [
    (["reference", "--plant", "ah-lag:n=2", "--objective", "mse"], "unknown objective 'mse'"),
    (["reference", "--plant", "ah-lag:n=2", "--box", "1,1,0.5,2"], "lo < hi"),
    (["reference", "--plant", "steper"], "unknown plant 'steper'"),
    (["reference", "--plant", "ah-lag:n=2", "--seed", "-1"], "must be >= 0"),
    (["reference", "--plant", "ah-lag:n=2", "--scenario", "ramp"], "invalid choice"),
])  # fmt: skip
def test_reference_command_bad_input_is_one_line(capsys, argv, words):
    from bench.cli import main

    assert main(argv) == 2
    err = capsys.readouterr().err
    assert words in err and len(err.strip().splitlines()) == 1


def test_a_reference_whose_plant_crashes_is_a_nan_reference_with_the_message(monkeypatch):
    import os

    from bench.experiment import execution
    from bench.experiment.config import parse_experiment

    exp = parse_experiment({"plants": ["ah-lag:n=2"], "seeds": 1}).resolved()
    execution.close_case_server()  # the next call forks a case server that has the crash below
    monkeypatch.setattr(reference, "safe_compute", lambda *a: os._exit(3))
    try:
        slot, ref = execution.reference_task("k", reference.Task(make_plant("ah-lag:n=2").instance(), "itse"), exp)
    finally:
        execution.close_case_server()
    assert slot == "k" and math.isnan(ref.cost) and ref.n_evals == 0 and "exit code 3" in ref.message and not reference.valid(ref)


@pytest.mark.parametrize("fault, words", [("hang", "timed out after 1 s"), ("crash", "exit code 3")])
def test_the_references_left_after_the_cases_are_supervised_as_the_case_pool_supervises_them(tmp_path, monkeypatch,
                                                                                            fault, words):  # fmt: skip
    # a Dask run and a merge compute the references they lack after the cases: each in a supervised child within the
    # reference's limit (25 case timeouts), as the loky case pool does, so a plant that hangs or crashes there leaves
    # its block without a target, on every backend
    import os
    import time

    from bench.experiment import execution
    from bench.experiment.config import parse_experiment

    monkeypatch.setenv("TUNEBENCH_CACHE", str(tmp_path / "cache"))
    exp = parse_experiment({"plants": ["ah-lag:n=2"], "seeds": 1, "case_timeout": 0.04, "n_jobs": 1}).resolved()
    execution.close_case_server()  # the next call forks a case server that has the fault below
    monkeypatch.setattr(reference, "safe_compute", (lambda *a: time.sleep(30)) if fault == "hang" else (lambda *a: os._exit(3)))
    try:
        table = reference.run_references(exp, tmp_path)
    finally:
        execution.close_case_server()
    assert len(table) == 1 and math.isnan(table["cost"].iloc[0]) and words in table["message"].iloc[0]
    assert not list((tmp_path / "cache").rglob("*.json"))  # a block without a target is not cached
