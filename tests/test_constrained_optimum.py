"""Done-when: PSO under Ms <= 1.4 reaches the true constrained ITSE optimum, found here independently.

The independent optimum: a grid over the search box screened with Ms from the
loop's frequency response evaluated directly, ``(kp + ki/(jw)) C (jwI - A)^-1 B
e^{-jw L}`` on a dense grid (no bench.loop.sensitivity), then a local polish along
the constraint boundary: for each kp the ki at which Ms = 1.4 (Brent), and the
best kp by a bounded scalar minimisation. ITSE is the engine's (checked against
python-control elsewhere).
"""

from __future__ import annotations

import functools
import json

import numpy as np
import pytest
import scipy.optimize

from bench.cli import main
from bench.simulation.engine import simulate
from bench.model.registry import make_plant

BOUND = 1.4
W = np.logspace(-3, 2, 20_000)  # the peaks of these loops lie near 0.3-1 rad/s


def plant_response(inst, w):
    m = inst.A.shape[0]
    M = 1j * w[:, None, None] * np.eye(m)[None] - inst.A[None]
    G = (inst.C[None] @ np.linalg.solve(M, np.broadcast_to(inst.B.astype(complex), (len(w), m, 1))))[:, 0, 0]
    return G * np.exp(-1j * w * inst.delay)


def ms_direct(G, w, kp, ki):
    """max |1/(1 + L)| of each candidate over ``w`` (arrays kp, ki broadcast against w)."""
    kp, ki = np.atleast_1d(kp)[:, None], np.atleast_1d(ki)[:, None]
    return np.abs(1.0 / (1.0 + (kp + ki / (1j * w)) * G)).max(axis=1)


def itse(inst, kp, ki):
    return simulate(inst, np.column_stack([np.atleast_1d(kp), np.atleast_1d(ki)])).integrals[:, 3]


@functools.cache
def constrained_optimum(spec: str):
    """(ITSE, kp, ki) of the smallest ITSE with Ms <= BOUND, independently of the tuners and of bench.loop.sensitivity."""
    inst = make_plant(spec).instance()
    G = plant_response(inst, W)
    coarse = slice(None, None, 10)
    (kp_lo, ki_lo), (kp_hi, ki_hi) = inst.bounds
    kp, ki = (g.ravel() for g in np.meshgrid(np.linspace(kp_lo, kp_hi, 61)[1:], np.linspace(ki_lo, ki_hi, 61)[1:]))
    cost = itse(inst, kp, ki)
    ms = np.concatenate([ms_direct(G[coarse], W[coarse], kp[i : i + 400], ki[i : i + 400]) for i in range(0, len(kp), 400)])
    feasible = np.isfinite(cost) & (ms <= BOUND)
    best = np.flatnonzero(feasible)[np.argmin(cost[feasible])]
    h = (kp_hi - kp_lo) / 60

    def ki_on_boundary(p):
        scan = np.linspace(1e-6 * ki_hi, ki_hi, 400)
        values = ms_direct(G, W, np.full(len(scan), p), scan)
        k = int(np.argmax(values > BOUND))  # the first crossing from a stable, robust loop at small ki
        assert k > 0, "no crossing of the bound along ki"
        return scipy.optimize.brentq(lambda q: ms_direct(G, W, p, q)[0] - BOUND, scan[k - 1], scan[k], xtol=1e-12)

    polish = scipy.optimize.minimize_scalar(lambda p: itse(inst, p, ki_on_boundary(p))[0], method="bounded",
                                            bounds=(max(kp_lo + 1e-6, kp[best] - 2 * h), min(kp_hi, kp[best] + 2 * h)),
                                            options={"xatol": 1e-6})  # fmt: skip
    if polish.fun < cost[best]:
        return float(polish.fun), float(polish.x), ki_on_boundary(float(polish.x))
    return float(cost[best]), float(kp[best]), float(ki[best])


# the miss is the budget's: with 15 iterations (budget 600) seeds 0-4 end 0.007-0.064 % above the optimum, with 20
# (budget 800) 0.005-0.012 % (`tunebench tune ... --budget B --seed S`)
SEED_ZERO_SHORT = pytest.mark.xfail(strict=True, reason="the paper's low-inertia swarm (w=0.3, c1=c2=0.8) of 40 particles "
                                    "makes 10 iterations at budget 400: 1.75 % above the optimum at seed 0 (median of seeds "
                                    "0-9: 0.41 %, worst 2.83 %)")  # fmt: skip


@pytest.mark.slow
@pytest.mark.parametrize("spec", [pytest.param("ah-fotd:T=1", marks=SEED_ZERO_SHORT), "ah-lag:n=4"])
def test_pso_under_ms_bound_reaches_the_constrained_optimum(capsys, spec):
    code = main(["tune", "--tuner", "pso", "--plant", spec, "--constraint", f"Ms<={BOUND}", "--json"])
    out, err = capsys.readouterr()
    record = json.loads(out)
    assert code == 0 and record["status"] == "ok" and record["feasible"], err
    inst = make_plant(spec).instance()
    kp, ki = record["kp"], record["ki"]
    G = plant_response(inst, W)
    assert record["metrics"]["constraints"][0]["value"] <= BOUND and ms_direct(G, W, kp, ki)[0] <= BOUND
    best, kp_opt, ki_opt = constrained_optimum(spec)
    assert best * (1 - 1e-3) <= record["cost"] <= best * 1.01, (record["cost"], best, (kp, ki), (kp_opt, ki_opt))


@pytest.mark.slow
@pytest.mark.parametrize("spec", ["ah-fotd:T=1", "ah-lag:n=4"])
def test_the_independent_optimum_lies_on_the_constraint_and_pso_reaches_it_on_most_seeds(spec):
    from bench.experiment import seeding
    from bench.tuning.problem import problem_for
    from bench.model.registry import make_tuner

    inst = make_plant(spec).instance()
    G = plant_response(inst, W)
    best, kp_opt, ki_opt = constrained_optimum(spec)
    assert ms_direct(G, W, kp_opt, ki_opt)[0] == pytest.approx(BOUND, abs=1e-6)  # the optimum is on the constraint
    free = scipy.optimize.minimize(lambda x: itse(inst, *x)[0], [kp_opt, ki_opt], method="Nelder-Mead")
    assert ms_direct(G, W, *free.x)[0] > BOUND + 0.05 and free.fun < best  # ... because the unconstrained one breaks it
    gaps = []
    for seed in range(8):
        tuner = make_tuner("pso")
        problem = problem_for(tuner, inst, budget=400, constraints=[f"Ms<={BOUND}"])
        result = tuner.tune(problem, seeding.tuner_rng(0, seed, spec, "itse", "pso"))
        assert result.feasible and ms_direct(G, W, *result.controller.values)[0] <= BOUND
        gaps.append(result.cost / best - 1)
    # the swarm of 20 particles had the same median but ended 2x (ah-fotd:T=1) and 63x (ah-lag:n=4) above the optimum
    # on seeds whose first swarm met the bound nowhere
    assert min(gaps) >= -1e-3 and np.median(gaps) <= 0.01 and max(gaps) <= 0.05, gaps
