"""Synthetic run folders with exactly the columns the runner writes, for the analysis tests."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pandas as pd

from bench.loop.margins import MARGINS
from bench.loop.metrics import METRICS as METRIC_NAMES


def make_runs(
    *,
    tuners=("good", "mid", "bad"),
    plants=("stepper", "ah-fotd:T=1"),
    seeds=range(6),
    objectives=("itse",),
    scenario="servo",
    budget=20,
    scale=None,
    rng_seed=0,
) -> tuple[pd.DataFrame, pd.DataFrame]:
    """``(runs, history)``: tuner i's cost is ``scale[i] * (1 + 0.1 * noise)`` on every block.

    With the default ``scale`` (1, 2, 4, ...) the order of the tuners is the order given.
    """
    rng = np.random.default_rng(rng_seed)
    scale = scale or {t: 2.0**i for i, t in enumerate(tuners)}
    runs, history = [], []
    for objective in objectives:
        for plant in plants:
            for seed in seeds:
                for tuner in tuners:
                    cost = scale[tuner] * (1.0 + 0.1 * rng.random())
                    curve = np.minimum.accumulate(cost * (1.0 + 10.0 / np.arange(1, budget + 1)))
                    curve[-1] = cost
                    runs.append(case_row(tuner, plant, seed, objective, scenario, cost, budget))
                    history += [
                        {"tuner": tuner, "plant": plant, "seed": seed, "objective": objective,
                         "scenario": scenario, "eval": e + 1, "best": float(b)}
                        for e, b in enumerate(curve)
                    ]  # fmt: skip
    return pd.DataFrame(runs), pd.DataFrame(history)


def case_row(tuner, plant, seed, objective, scenario, cost, budget, *, status="ok", message="", controller="pi", traceback=""):
    """One runs.parquet row; metrics follow the cost (``inf`` everywhere when it is infinite).

    The margins are those of a stable fixed PI, a phase margin falling and a peak sensitivity rising with the
    seed; a scheduled or failed controller has none, as in the runner's rows.
    """
    stable = math.isfinite(cost) and status == "ok"
    m = {name: (cost * (j + 1) if stable else math.inf) for j, name in enumerate(METRIC_NAMES)}
    m[objective.upper()] = cost if stable else math.inf
    if stable and controller == "pi":
        m |= dict(zip(MARGINS, (4.0, 60.0 - seed, 1.2 + 0.05 * seed, 1.05, 2.0 + seed)))
    else:
        m |= dict.fromkeys(MARGINS)
    return {
        "tuner": tuner, "plant": plant, "seed": int(seed), "objective": objective, "scenario": scenario,
        "tuner_params": json.dumps({}), "controller": controller, "kp": 1.0 + seed, "ki": 2.0,
        "ke": 1.0 if controller == "fuzzy-pi" else math.nan, "kec": 1.0 if controller == "fuzzy-pi" else math.nan,
        **dict.fromkeys(("kd", "tf", "b", "c"), math.nan),
        "cost": cost if status == "ok" else math.inf, **m, "stable": stable,
        "n_evals": budget if status == "ok" else 0, "budget": budget, "wall_time_s": 0.5, "sim_time_s": 0.25,
        "status": status, "message": message, "traceback": traceback, "on_boundary": False, "zero_terms": "",
        "tunebench_version": "0.0-synthetic", "code_fingerprint": "synthetic",
        "constraints": "", "feasible": stable, "violation": 0.0 if stable else math.inf, "active_constraints": "",
        "constraint_values": "{}", "robust_cost": None,
    }  # fmt: skip


def write_run(run_dir: Path, runs: pd.DataFrame, history: pd.DataFrame, *, name="synthetic") -> Path:
    """Write ``runs.parquet``, ``history.parquet`` and ``config.toml`` as the runner does."""
    run_dir.mkdir(parents=True, exist_ok=True)
    runs.to_parquet(run_dir / "runs.parquet", index=False)
    history.to_parquet(run_dir / "history.parquet", index=False)
    tuners = "\n".join(f'[[tuners]]\nname = "{t}"\n' for t in dict.fromkeys(runs["tuner"]))
    plants = ", ".join(f'"{p}"' for p in dict.fromkeys(runs["plant"]))
    objectives = ", ".join(f'"{o}"' for o in dict.fromkeys(runs["objective"]))
    (run_dir / "config.toml").write_text(
        f'name = "{name}"\nplants = [{plants}]\nobjectives = [{objectives}]\nseeds = {runs["seed"].nunique()}\n'
        f'budget = {int(runs["budget"].max())}\nroot_seed = 1\nn_jobs = 2\nscenario = "servo"\n\n{tuners}'
    )
    return run_dir
