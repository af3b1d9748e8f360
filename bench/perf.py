"""``tunebench perf``: time the simulation engine against straightforward baselines, in one process.

Each case times :func:`bench.simulation.engine.simulate` after a warm-up, as the median of
several repeats, and a baseline of the same loop one candidate at a time in the
same run, so the speed-up is a ratio measured under the same machine load:

* LTI cases: python-control's ``step_response`` plus the same trapezoid ITSE on
  the same grid;
* the others: the same recursion written as a plain Python/numpy loop over the
  samples (:func:`delay_loop_itse`, :func:`sampled_loop_itse`,
  :func:`grinding_loop_itse`), which also checks the kernels' arithmetic.

``max_rel_err`` is the largest relative ITSE difference from the baseline over
the candidates the baseline ran. Candidates are drawn in the plant's box and
kept only if stable, so no case is flattered by early exits. Numba's compile
time (first calls with an empty cache) and its warm time from the on-disk cache
are measured in fresh subprocesses.

Three cases time something else: ``ms-batch64`` the batched peak sensitivity
against python-control's frequency response; ``tpe-ms`` a whole run of
``optuna-tpe`` under Ms <= 1.4 and ``motpe-3obj`` one of the multi-objective
``optuna-motpe`` (their lean sampler), each against the same run with Optuna's
own sampler, whose proposals it must repeat bit for bit.
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from bench.simulation import engine
from bench.model.contracts import delay_in_samples
from bench.model.controllers import family
from bench.model.registry import make_plant

STEPPER_DT = 2e-5  # 10,001 samples over the stepper's 0.2 s window
ITSE = engine.INTEGRALS.index("ITSE")


@dataclass(frozen=True)
class TimedCase:
    """One timed configuration: plant spec, controller, batch, and its targets."""

    name: str
    plant: str
    controller: str
    batch: int
    baseline: str
    dt: float | None = None  # None: the plant's own grid
    max_ns: float | None = None  # ns per sample per candidate
    max_us_per_call: float | None = None
    min_speedup: float | None = None


CASES = (
    TimedCase("lti-single", "stepper", "pi", 1, "python-control step_response", STEPPER_DT, max_us_per_call=150.0),
    TimedCase("lti-batch64", "stepper", "pi", 64, "python-control step_response", STEPPER_DT, max_ns=8.0, min_speedup=300.0),
    TimedCase("lti-batch1024", "stepper", "pi", 1024, "python-control step_response", STEPPER_DT),
    TimedCase("delay-batch64", "ah-fotd:T=1", "pi", 64, "numpy loop", max_ns=10.0),
    TimedCase("fuzzy-batch64", "stepper", "fuzzy-pi", 64, "numpy loop", STEPPER_DT, max_ns=30.0),
    TimedCase("grinding-batch64", "grinding", "pi", 64, "numpy loop", max_ns=30.0),
    TimedCase("pidf-batch64", "ah-lag:n=4", "pidf", 64, "python-control step_response"),
    TimedCase("pidfdelay-batch64", "ah-fotd:T=1", "pidf", 64, "numpy loop"),
)


def median_time(fn: Callable[[], object], repeats: int) -> float:
    """Median wall time (s) of ``fn()`` over ``repeats`` calls, after one warm-up call."""
    fn()
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return float(np.median(times))


def stable_candidates(inst, controller: str, batch: int, dt: float, rng: np.random.Generator) -> np.ndarray:
    """``batch`` candidates drawn uniformly in the controller's box, all of them stable loops."""
    lo, hi = family(controller).default_box(inst)
    kept = np.empty((0, len(lo)))
    while len(kept) < batch:
        X = rng.uniform(lo, hi, size=(max(2 * batch, 16), len(lo)))
        sim = engine.simulate(inst, X, controller=controller, dt=dt)
        kept = np.vstack([kept, X[sim.stable]])
    return kept[:batch]


# --------------------------------------------------------------------------- baselines


def trapezoid_itse(t: np.ndarray, e: np.ndarray) -> float:
    """ITSE by the trapezoid rule on the sample grid."""
    return float(np.trapezoid(t * e * e, t))


def control_itse(inst, x: np.ndarray, n_samples: int, dt: float) -> float:
    """python-control step response of one fixed PI loop, ITSE by the trapezoid rule."""
    import control

    kp, ki = x[:2]
    t = np.arange(n_samples) * dt
    loop = control.feedback(control.tf([kp, ki], [1.0, 0.0]) * control.ss2tf(inst.ss), 1)
    return trapezoid_itse(t, 1.0 - np.squeeze(control.step_response(loop, T=t).outputs))


def control_pid_itse(inst, x: np.ndarray, n_samples: int, dt: float) -> float:
    """python-control step response of one PIDF loop ``C(s) = kp + ki/s + kd s/(tf s + 1)``, ITSE by the trapezoid rule."""
    import control

    kp, ki, kd, tf = x[:4]
    t = np.arange(n_samples) * dt
    pidf = control.tf([kp * tf + kd, kp + ki * tf, ki], [tf, 1.0, 0.0])
    loop = control.feedback(control.ss(pidf) * inst.ss, 1)
    return trapezoid_itse(t, 1.0 - np.squeeze(control.step_response(loop, T=t).outputs))


def delay_pid_loop_itse(inst, x: np.ndarray, n_samples: int, dt: float) -> float:
    """The PIDF's delay recursion (first-order hold, trapezoidal integral, exact filter for a linear output), one sample at a time."""
    kp, ki, kd, tf = x[:4]
    Phi, G0, G1 = engine.foh(inst.A, inst.B, dt)
    c = inst.C[0]
    nd = delay_in_samples(inst.delay, dt)
    phi = np.exp(-dt / tf)
    beta = 1.0 - tf / dt * (1.0 - phi)
    state = np.zeros(len(Phi))
    u = np.zeros(n_samples)
    e = np.zeros(n_samples)
    integral = f = 0.0
    for k in range(n_samples):
        e[k] = 1.0 - c @ state
        if k > 0:
            integral += 0.5 * dt * (e[k - 1] + e[k])
            f = phi * f + (1.0 - phi) * e[k - 1] + beta * (e[k] - e[k - 1])
        u[k] = kp * e[k] + ki * integral + kd / tf * (e[k] - f)
        left, slope = (u[k - nd], u[k - nd + 1] - u[k - nd]) if k >= nd else (0.0, 0.0)
        state = Phi @ state + G0 * left + G1 * slope
    return trapezoid_itse(np.arange(n_samples) * dt, e)


def delay_loop_itse(inst, x: np.ndarray, n_samples: int, dt: float) -> float:
    """The delay path's recursion (first-order hold, trapezoidal PI), one sample at a time."""
    kp, ki = x[:2]
    Phi, G0, G1 = engine.foh(inst.A, inst.B, dt)
    c = inst.C[0]
    nd = delay_in_samples(inst.delay, dt)
    state = np.zeros(len(Phi))
    u = np.zeros(n_samples)
    e = np.zeros(n_samples)
    integral = 0.0
    for k in range(n_samples):
        e[k] = 1.0 - c @ state
        if k > 0:
            integral += 0.5 * dt * (e[k - 1] + e[k])
        u[k] = kp * e[k] + ki * integral
        left, slope = (u[k - nd], u[k - nd + 1] - u[k - nd]) if k >= nd else (0.0, 0.0)
        state = Phi @ state + G0 * left + G1 * slope
    return trapezoid_itse(np.arange(n_samples) * dt, e)


def table_lookup(T: np.ndarray, x0: float, dx: float, y0: float, dy: float, x: float, y: float) -> float:
    """Bilinear interpolation in ``T`` on a uniform grid, inputs clipped to the table."""
    fx = min(max((x - x0) / dx, 0.0), T.shape[0] - 1.0)
    fy = min(max((y - y0) / dy, 0.0), T.shape[1] - 1.0)
    i, j = min(int(fx), T.shape[0] - 2), min(int(fy), T.shape[1] - 2)
    ax, ay = fx - i, fy - j
    return float(T[i, j] * (1 - ax) * (1 - ay) + T[i + 1, j] * ax * (1 - ay)
                 + T[i, j + 1] * (1 - ax) * ay + T[i + 1, j + 1] * ax * ay)  # fmt: skip


def scheduled_gains(e, e_prev, x, schedule, dt):
    """``(Kp, Ki)`` of the PI ``x`` at error ``e`` (gain-scheduled when ``schedule`` is given)."""
    kp, ki = x[0], x[1]
    if schedule is not None:
        (e0, e1), (c0, c1) = schedule.e_range, schedule.ec_range
        ne, nc = schedule.kp_table.shape
        grid = (e0, (e1 - e0) / (ne - 1), c0, (c1 - c0) / (nc - 1))
        E, EC = x[2] * e, x[3] * (e - e_prev) / dt
        kp = kp * table_lookup(schedule.kp_table, *grid, E, EC) / 3.0
        ki = ki * table_lookup(schedule.ki_table, *grid, E, EC) / 3.0
    return kp, ki


def scheduled_pi(e, e_prev, integral, x, schedule, dt, u_limit):
    """One sample of the digital PI (gain-scheduled when ``schedule`` is given); ``(u, new integral)``."""
    kp, ki = scheduled_gains(e, e_prev, x, schedule, dt)
    v = kp * e + integral
    u = min(max(v, -u_limit), u_limit)
    if u == v or (v > u and e < 0) or (v < u and e > 0):  # conditional integration
        integral += ki * e * dt
    return u, integral


def sampled_loop_itse(inst, x: np.ndarray, n_samples: int, dt: float) -> float:
    """The fuzzy PI as a continuous controller (no delay, no limit here), one sample at a time.

    The plant input between samples is the quadratic through ``u[k-1], u[k], u[k+1]``
    (linear over the first sample), the integral Adams-Moulton 3, the rate of change of
    error the second-order backward difference; ``u[k+1]``, which the output at ``k+1``
    depends on through that hold, solves a linear equation.
    """
    from bench.loop.fuzzy import paper_schedule

    schedule = paper_schedule()
    Phi, G0, G1, G2 = engine.input_moments(inst.A, inst.B, dt)
    c = inst.C[0]
    state = np.zeros(len(Phi))
    e, u, f = np.zeros(n_samples), np.zeros(n_samples), np.zeros(n_samples)  # f = Ki e
    kp, ki = scheduled_gains(1.0, 1.0, x, schedule, dt)
    e[0], u[0], f[0], integral = 1.0, kp, ki, 0.0
    for k in range(n_samples - 1):
        if k == 0:  # linear over the first sample, trapezoidal first step of the integral
            known, ahead, weights = Phi @ state + (G0 - G1) * u[0], G1, (0.5, 0.5, 0.0)
        else:
            known = Phi @ state + (G2 - G1) / 2.0 * u[k - 1] + (G0 - G2) * u[k]
            ahead, weights = (G1 + G2) / 2.0, (5.0 / 12.0, 8.0 / 12.0, -1.0 / 12.0)
        y_known, g = c @ known, c @ ahead
        e_pred = 1.0 - y_known - g * u[k]  # the gains at the error if u stayed at u[k], its rate by BDF2
        kp, ki = scheduled_gains(e_pred, 2.0 * e[k] - 0.5 * (e_pred + e[k - 1]) if k > 0 else e[k], x, schedule, dt)
        base = integral + dt * (weights[1] * f[k] + weights[2] * (f[k - 1] if k > 0 else 0.0))
        gain = kp + dt * weights[0] * ki
        u[k + 1] = (gain * (1.0 - y_known) + base) / (1.0 + gain * g)
        e[k + 1] = 1.0 - y_known - g * u[k + 1]
        f[k + 1] = ki * e[k + 1]
        integral = base + dt * weights[0] * f[k + 1]
        state = known + ahead * u[k + 1]
    return trapezoid_itse(np.arange(n_samples) * dt, e)


def grinding_loop_itse(inst, x: np.ndarray, n_samples: int, dt: float) -> float:
    """The grinding servo (contact switching, filtered noisy force, current limit), one sample at a time."""
    model = inst.model
    Pc, Gc, Pf, Gf = model.discretised(dt)
    t = np.arange(n_samples) * dt
    surface, noise = model.surface(t), model.noise(n_samples)
    ix, i_force = 2, 4  # tool position, filtered force (plants.grinding state layout)
    state = np.zeros(len(Pc))
    e = np.zeros(n_samples)
    e_meas_prev, integral = 0.0, 0.0
    for k in range(n_samples):
        penetration = state[ix] - surface[k]
        contact = penetration >= 0.0
        e[k] = 1.0 - (model.k_c / model.F_nom * penetration if contact else 0.0)
        e_meas = 1.0 - state[i_force] / model.F_nom
        u, integral = scheduled_pi(e_meas, e_meas_prev if k > 0 else e_meas, integral, x, None, dt, model.u_limit)
        Phi, Gam = (Pc, Gc) if contact else (Pf, Gf)
        state = Phi @ state + Gam @ np.array([u, surface[k], noise[k]])
        e_meas_prev = e_meas
    return trapezoid_itse(t, e)


def control_ms(inst, x: np.ndarray, points_per_decade: int = 1000) -> float:
    """Ms of one fixed PI from python-control's frequency response of the loop, on a dense log grid."""
    import control

    from bench.loop.margins import frequency_grid

    kp, ki = x[:2]
    w = frequency_grid(inst, kp, ki)
    loop = control.tf([kp, ki], [1.0, 0.0]) * control.ss2tf(inst.ss)
    L = control.frequency_response(loop, w).complex.ravel() * np.exp(-1j * w * inst.delay)
    return float(max(np.abs(1.0 / (1.0 + L)).max(), 1.0))


def run_ms_case(name: str, plant: str, batch: int, repeats: int, baseline_candidates: int, max_us: float,
                min_speedup: float) -> dict:  # fmt: skip
    """Time Ms by :func:`bench.loop.sensitivity.peaks` (Ms alone, as an Ms constraint asks for it) on ``batch`` stable
    candidates against :func:`control_ms`."""
    from bench.loop.sensitivity import peaks

    inst = make_plant(plant).instance()
    X = stable_candidates(inst, "pi", batch, inst.dt, np.random.default_rng(0))
    ours = median_time(lambda: peaks(inst, X, names=("Ms",)), repeats) / batch
    checked = X[: max(1, min(baseline_candidates, batch))]
    control_ms(inst, checked[0])
    start = time.perf_counter()
    reference = np.array([control_ms(inst, x) for x in checked])
    base = (time.perf_counter() - start) / len(checked)
    rel_err = float(np.max(np.abs(peaks(inst, checked, names=("Ms",))["Ms"] - reference) / reference))
    row = {"case": name, "samples": None, "batch": batch, "us_per_candidate": ours * 1e6, "ns_per_sample_candidate": None,
           "baseline": "python-control frequency_response", "baseline_us_per_candidate": base * 1e6,
           "speedup": base / ours, "max_rel_err": rel_err}  # fmt: skip
    checks = [rel_err <= 1e-3, ours * 1e6 <= max_us, base / ours >= min_speedup]
    row["target"], row["met"] = f"Ms rel err <= 1e-3, <= {max_us:g} us/cand, >= {min_speedup:g}x", all(checks)
    return row


def stock_tpe(tuner_class=None):
    """A TPE tuner (default ``optuna-tpe``) on Optuna's own TPESampler instead of the lean one: the reference its
    proposals must repeat."""
    import optuna

    from tuners.optuna_samplers import OptunaTPE

    class Stock(tuner_class or OptunaTPE):
        @staticmethod
        def sampler_class():
            return optuna.samplers.TPESampler

    return Stock()


def proposals(tuner, problem, rng) -> np.ndarray:
    """Every candidate ``tuner`` evaluates on ``problem`` from ``rng``, in order, shape (n_evals, dim)."""
    seen: list[np.ndarray] = []
    evaluate_full = problem.evaluate_full

    def recorded(X):
        seen.append(np.atleast_2d(np.array(X, dtype=float)))
        return evaluate_full(X)

    problem.evaluate_full = recorded  # evaluate and evaluate_vector go through it
    try:
        tuner.tune(problem, rng)
    finally:
        del problem.evaluate_full  # the class's method again (a scalarised view copied later must not inherit this one)
    return np.concatenate(seen) if seen else np.empty((0, problem.dim))


def run_sampler_case(name: str, tuner: str, plant: str, criteria: str | None, constraints: list[str], budget: int,
                     repeats: int = 1) -> dict:  # fmt: skip
    """Time one whole run of a TPE tuner (its lean sampler) against the same run on Optuna's own TPESampler.

    Both run the same problem (``criteria``: a multi-objective one) from the
    same seed, ``repeats`` times each, alternately (the median counts); their
    proposals must be the same, bit for bit (``max_rel_err`` 0, else inf). A
    candidate's time includes its evaluation.
    """
    from bench.model.registry import lookup
    from bench.tuning.problem import Problem

    inst = make_plant(plant).instance()
    lean = lookup("tuner", tuner)

    def run(entrant, n: int) -> tuple[float, np.ndarray]:
        problem = Problem(inst, criteria=criteria, budget=n, constraints=constraints)
        start = time.perf_counter()
        X = proposals(entrant, problem, np.random.default_rng(0))
        return time.perf_counter() - start, X

    run(lean(), 30)  # imports and compiled kernels
    ours_t, base_t, same = [], [], True
    for _ in range(repeats):  # alternated, so a drift of the machine's speed falls on both
        (t, X), (t_stock, X_stock) = run(lean(), budget), run(stock_tpe(lean), budget)
        ours_t.append(t)
        base_t.append(t_stock)
        same = same and bool(np.array_equal(X, X_stock))
    ours, base = float(np.median(ours_t)), float(np.median(base_t))
    row = {"case": name, "samples": None, "batch": 1, "us_per_candidate": ours / budget * 1e6, "ns_per_sample_candidate": None,
           "baseline": "Optuna's TPESampler", "baseline_us_per_candidate": base / budget * 1e6, "speedup": base / ours,
           "max_rel_err": 0.0 if same else math.inf}  # fmt: skip
    row["target"], row["met"] = f"Optuna's proposals bit for bit ({criteria or 'itse'}, budget {budget})", same
    return row


BASELINES = {
    "lti": control_itse, "delay": delay_loop_itse, "fuzzy": sampled_loop_itse, "grinding": grinding_loop_itse,
    "pidf": control_pid_itse, "pidfdelay": delay_pid_loop_itse,
}  # fmt: skip


# --------------------------------------------------------------------------- measurement


def time_case(case: TimedCase, repeats: int, baseline_candidates: int) -> dict:
    """Time one case and its baseline; the row of the table (and of ``--json``)."""
    inst = make_plant(case.plant).instance()
    dt = inst.dt if case.dt is None else case.dt
    n_samples = int(round(inst.horizon / dt)) + 1
    X = stable_candidates(inst, case.controller, case.batch, dt, np.random.default_rng(0))
    ours = median_time(lambda: engine.simulate(inst, X, controller=case.controller, dt=dt), repeats) / case.batch
    baseline = BASELINES[case.name.split("-")[0]]
    checked = X[: max(1, min(baseline_candidates, case.batch))]
    baseline(inst, checked[0], n_samples, dt)  # warm-up: imports, caches
    start = time.perf_counter()
    reference = np.array([baseline(inst, x, n_samples, dt) for x in checked])
    base = (time.perf_counter() - start) / len(checked)
    itse = engine.simulate(inst, checked, controller=case.controller, dt=dt).integrals[:, ITSE]
    row = {
        "case": case.name, "samples": n_samples, "batch": case.batch,
        "us_per_candidate": ours * 1e6, "ns_per_sample_candidate": ours / n_samples * 1e9,
        "baseline": case.baseline, "baseline_us_per_candidate": base * 1e6, "speedup": base / ours,
        "max_rel_err": float(np.max(np.abs(itse - reference) / np.abs(reference))),
    }  # fmt: skip
    row["target"], row["met"] = target_check(case, row)
    return row


def target_check(case: TimedCase, row: dict) -> tuple[str, bool]:
    """The case's targets in words, and whether this row meets them (ITSE to 1e-6 always)."""
    checks = [("ITSE rel err <= 1e-6", row["max_rel_err"] <= 1e-6)]
    if case.max_ns is not None:
        checks.append((f"<= {case.max_ns:g} ns", row["ns_per_sample_candidate"] <= case.max_ns))
    if case.max_us_per_call is not None:
        checks.append((f"<= {case.max_us_per_call:g} us/call", row["us_per_candidate"] * case.batch <= case.max_us_per_call))
    if case.min_speedup is not None:
        checks.append((f">= {case.min_speedup:g}x", row["speedup"] >= case.min_speedup))
    return ", ".join(text for text, _ in checks[1:]) or "-", all(ok for _, ok in checks)


# Run in a fresh interpreter: the first call of every case, each timed (the cache decides compile or load).
FIRST_CALLS = """
import json, sys, time
import numpy as np
from bench.simulation import engine
from bench.perf import CASES
from bench.model.controllers import family
from bench.model.registry import make_plant
times = {}
for case in CASES:
    inst = make_plant(case.plant).instance()
    X = np.tile(inst.hand_gains, (2, 1))
    if case.controller == "pidf":
        lo, hi = family("pidf").default_box(inst)
        X = np.hstack([X, np.tile((lo[2:] + hi[2:]) / 2, (2, 1))])
    if case.controller == "fuzzy-pi":
        from bench.loop.fuzzy import default_scaling, paper_schedule
        paper_schedule()  # tabulating the rule base is not compilation
        X = np.hstack([X, np.tile(default_scaling(inst), (2, 1))])
    start = time.perf_counter()
    engine.simulate(inst, X, controller=case.controller, horizon=10 * inst.dt)
    engine.simulate(inst, X, controller=case.controller, horizon=10 * inst.dt, store=True)
    times[case.name] = time.perf_counter() - start
json.dump(times, sys.stdout)
"""


def first_calls(cache_dir: str | None) -> dict[str, float]:
    """Seconds of each case's first ``simulate`` calls in a fresh process, with numba's cache in ``cache_dir``."""
    env = dict(os.environ)
    if cache_dir is not None:
        env["NUMBA_CACHE_DIR"] = cache_dir
    done = subprocess.run([sys.executable, "-c", FIRST_CALLS], env=env, capture_output=True, text=True, check=True)
    return json.loads(done.stdout)


def compile_times(cold: bool) -> tuple[dict[str, float] | None, dict[str, float]]:
    """``(compile, from_cache)`` seconds per case: an empty cache, then the same cache warm.

    Without ``cold``, only the warm time, from the project's own cache.
    """
    if not cold:
        first_calls(None)  # make sure the cache is populated
        return None, first_calls(None)
    with tempfile.TemporaryDirectory() as cache_dir:
        compiled = first_calls(cache_dir)
        return compiled, first_calls(cache_dir)


def main(*, json_out: bool = False, quick: bool = False) -> int:
    """Run every case and print the table (or a JSON list of rows); a missed target is marked, not an error."""
    repeats, baseline_candidates = (3, 1) if quick else (15, 3)
    rows = [time_case(case, repeats, baseline_candidates) for case in CASES]
    compiled, cached = compile_times(cold=not quick)
    for row in rows:
        row["compile_s"] = None if compiled is None else compiled[row["case"]]
        row["from_cache_s"] = cached[row["case"]]
    rows.append(run_ms_case("ms-batch64", "ah-fotd:T=1", 64, repeats, baseline_candidates, max_us=10.0, min_speedup=100.0)
                | {"compile_s": None, "from_cache_s": None})  # fmt: skip
    for name, tuner, criteria in (("tpe-ms", "optuna-tpe", None), ("motpe-3obj", "optuna-motpe", "itse,iae@load,Mks")):
        rows.append(run_sampler_case(name, tuner, "ah-fotd:T=1", criteria, ["Ms<=1.4"], 120 if quick else 400, 1 if quick else 3)
                    | {"compile_s": None, "from_cache_s": None})  # fmt: skip
    load = os.getloadavg()[0]
    if json_out:
        print(json.dumps(rows))
        return 0
    print(f"{'case':<18}{'samples':>8}{'batch':>6}{'us/cand':>10}{'ns/sample':>10}{'baseline us':>13}{'speedup':>9}"
          f"{'rel err':>9}{'compile s':>10}{'cached s':>9}  target")  # fmt: skip
    for r in rows:
        compile_s = "-" if r["compile_s"] is None else f"{r['compile_s']:.1f}"
        cached_s = "-" if r["from_cache_s"] is None else f"{r['from_cache_s']:.3f}"
        samples = "-" if r["samples"] is None else r["samples"]
        ns = "-" if r["ns_per_sample_candidate"] is None else f"{r['ns_per_sample_candidate']:.2f}"
        print(f"{r['case']:<18}{samples:>8}{r['batch']:>6}{r['us_per_candidate']:>10.1f}{ns:>10}"
              f"{r['baseline_us_per_candidate']:>13.0f}{r['speedup']:>8.{0 if r['speedup'] >= 10 else 1}f}x{r['max_rel_err']:>9.0e}{compile_s:>10}"
              f"{cached_s:>9}  {r['target']} {'ok' if r['met'] else 'MISSED'}")  # fmt: skip
    print(f"median of {repeats} repeats after a warm-up; load average {load:.2f} on {os.cpu_count()} cores")
    return 0
