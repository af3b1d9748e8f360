"""The seed paper: its Table 2, what its own model gives instead, and where the box sets its optimum.

The paper tunes a PI for a robotic grinding force servo driven by a two-phase
hybrid stepping motor (the ``stepper`` plant). Its numbers are reported next to
what this project measures on the paper's own model; nothing is tuned to match them.
"""

from __future__ import annotations

import math

import numpy as np
import pandas as pd

from bench.reporting import figures
from bench.model.contracts import LTIInstance
from bench.model.controllers import CONTROLLER_PARAMS
from bench.reporting.summary import feasible_mask, feasible_runs, fmt, objective_label

PAPER_PLANT = "stepper"
# the seed paper's Table 2: method -> (overshoot %, rise time s, steady-state error)
PAPER_TABLE2 = {"PI (Kp=20, Ki=40)": (20.0, 0.016, 0.083), "Fuzzy-PI": (10.0, 0.010, 0.035), "PSO-PI (ITAE)": (7.0, 0.013, 0.027)}
PAPER_TUNERS = {"PI (Kp=20, Ki=40)": "hand-pi", "Fuzzy-PI": "fuzzy-pi", "PSO-PI (ITAE)": "pso"}
STEP_COLUMNS = ("overshoot_pct", "rise_time", "steady_state_error")


def paper_pi_facts() -> dict:
    """Why the paper's PI(20, 40) row cannot come from its own model, computed from the model.

    Returns the closed-loop poles, the PI zero, the measured step metrics on the
    default window and the amplitude and time constant of the slow error mode.
    """
    import control
    import scipy.signal

    from bench.model.contracts import Controller
    from bench.loop.metrics import evaluate_controller
    from bench.model.registry import make_plant

    inst = make_plant(PAPER_PLANT).instance()
    kp, ki = inst.hand_gains
    G = control.ss2tf(inst.ss)
    loop = control.tf([kp, ki], [1, 0]) * G
    closed = control.feedback(loop, 1)
    poles = np.sort(closed.poles().real)
    # error of a unit step: E(s) = 1 / (s (1 + L(s)))
    num, den = np.ravel(loop.num[0][0]), np.ravel(loop.den[0][0])
    r, p, _ = scipy.signal.residue(den, np.polymul([1, 0], np.polyadd(den, num)))
    slow = int(np.argmin(np.abs(p.real) + (np.abs(p) < 1e-12) * 1e300))
    metrics = evaluate_controller(inst, Controller("pi", (kp, ki)))
    return {"kp": kp, "ki": ki, "poles": poles, "zero": -ki / kp, "horizon": inst.horizon,
            "slow_pole": float(p[slow].real), "slow_amplitude": float(r[slow].real), **metrics}  # fmt: skip


def box_optimum_facts(plant: str, objective: str, n: int = 15) -> dict | None:
    """Where the objective's minimum over a plant's PI box lies, and whether enlarging the box lowers it.

    Grid search (``n`` x ``n``) over the nominal plant's box, then over boxes
    two and ten times as large. Returns None for a plant without an LTI model.

    Returns
    -------
    dict
        ``hi`` (upper corner), ``best_x`` and ``best`` (grid minimum), ``faces``
        (the box faces it lies on, e.g. ``["ki = 1000"]``), ``enlarged``
        (scale -> grid minimum over ``[lo, scale * hi]``), ``stable_grid`` (the
        loop is stable on every grid point of gains up to ten times the box).
    """
    from bench.simulation.engine import closed_loop_stable, simulate
    from bench.tuning.problem import OBJECTIVES
    from bench.model.registry import make_plant

    inst = make_plant(plant).instance()
    if not isinstance(inst, LTIInstance):
        return None
    lo, hi = inst.bounds
    column = OBJECTIVES[objective]

    def grid_min(upper, m):
        kp, ki = (g.ravel() for g in np.meshgrid(np.linspace(lo[0], upper[0], m), np.linspace(lo[1], upper[1], m)))
        cost = simulate(inst, np.c_[kp, ki]).integrals[:, column]
        k = int(np.argmin(cost))
        return np.array([kp[k], ki[k]]), float(cost[k]), (kp, ki)

    best_x, best, _ = grid_min(hi, n)  # ~0.2 s on the stepper's 40,001-sample window
    faces = [f"{name} = {v:g}" for name, v, lo_i, hi_i in zip(("kp", "ki"), best_x, lo, hi) if v in (lo_i, hi_i)]
    enlarged = {scale: grid_min(scale * hi, 9)[1] for scale in (2, 10)}
    kp, ki = (g.ravel() for g in np.meshgrid(np.linspace(0, 10 * hi[0], 41)[1:], np.linspace(0, 10 * hi[1], 41)[1:]))
    stable = inst.delay == 0 and math.isinf(inst.u_limit) and bool(np.all(closed_loop_stable(inst.A, inst.B, inst.C, kp, ki)))
    return {"hi": hi, "best_x": best_x, "best": best, "faces": faces, "enlarged": enlarged, "stable_grid": stable}


def box_optimum_sentence(facts: dict, objective: str, constrained: bool = False) -> str:
    """What :func:`box_optimum_facts` found, in words; ``constrained``: the run itself constrains the plant, so the
    words are about the problem without its constraints."""
    m = objective.upper()
    kp, ki = facts["best_x"]
    text = ("Without constraints, on " if constrained else "On ") + (
        f"{PAPER_PLANT} (no actuator limit) the smallest {m} on a grid over the search box is {fmt(facts['best'])} "
        f"at (kp, ki) = ({kp:.4g}, {ki:.4g})")  # fmt: skip
    text += f", on the box boundary ({', '.join(facts['faces'])}). " if facts["faces"] else ", inside the box. "
    e2, e10 = facts["enlarged"][2], facts["enlarged"][10]
    if not (e10 < e2 < facts["best"]):
        return text
    text += f"Enlarging the box keeps lowering it: {fmt(e2)} over a box twice as large, {fmt(e10)} over one ten times as large. "
    if facts["stable_grid"]:
        text += ("The loop is stable for every positive gain (checked on a grid up to ten times the box), so nothing in "
                 "the plant stops the gains from growing: the optimum is set by the box, not by the plant. ")  # fmt: skip
    problem = "the unconstrained plant" if constrained else "this plant"
    return text + f'Any "PSO-PI is optimal" claim on {problem} is therefore a claim about the chosen box.'


def constrained_box_sentence(runs: pd.DataFrame) -> str | None:
    """Where the feasible solutions on the paper's plant lie when the run constrains it (the runs of one study):
    the shares on the search-box boundary and on an active constraint. None when the plant is unconstrained."""
    sub = runs[(runs["plant"] == PAPER_PLANT) & (runs["status"] != "not-applicable")]
    given = constraints_of(sub)
    if not given:
        return None
    feasible = sub[feasible_mask(sub)]
    if feasible.empty:
        return f"This run constrains {PAPER_PLANT} ({given}), and no tuned controller there meets it."
    on_box = feasible["on_boundary"].astype(bool).mean()
    active = (feasible["active_constraints"].fillna("") != "").mean()
    return (f"This run constrains {PAPER_PLANT} ({given}): of its {len(feasible)} feasible solutions there, "
            f"{on_box:.0%} lie on the search-box boundary and {active:.0%} on an active constraint (the constraints "
            "section).")  # fmt: skip


def reproduction(runs: pd.DataFrame) -> str | tuple[str, pd.DataFrame, list[str]]:
    """The report's paper-reproduction section: its introduction, the Table 2 comparison and the reasons the numbers differ.

    A sentence instead when the paper's plant is not in the run.
    """
    sub = runs[(runs["plant"] == PAPER_PLANT) & (runs["scenario"] == "servo") & (runs["status"] == "ok")]
    if sub.empty:
        return f"The paper's plant ({PAPER_PLANT}, servo scenario) is not in this run."
    objective = "itse" if "itse" in set(sub["objective"]) else sub["objective"].iloc[0]
    sub = sub[sub["objective"] == objective]
    rows = []
    nominal = nominal_step_metrics(sub, objective)
    counts = feasible_runs(runs, objective, "servo", PAPER_PLANT, PAPER_TUNERS.values())  # empty when unconstrained
    for method, (over, rise, sse) in PAPER_TABLE2.items():
        tuner = PAPER_TUNERS[method]
        m = nominal.get(tuner)
        measured = [fmt(m[c]) for c in STEP_COLUMNS] if m else ["not in run"] * 3
        gains = f"{fmt(m['kp'])}, {fmt(m['ki'])}" if m else "--"
        rows.append({"method": method, "paper overshoot %": fmt(over), "paper rise s": fmt(rise), "paper e_ss": fmt(sse),
                     "tuner": tuner, "kp, ki": gains, "overshoot %": measured[0], "rise s": measured[1],
                     "e_ss": measured[2]})  # fmt: skip
        if counts:
            mine = counts[tuner]
            rows[-1]["feasible runs"] = f"{mine['n_feasible']} of {mine['n_runs']}" if mine["n_runs"] else "--"
    intro = (f"The seed paper's Table 2 beside each tuner's median-{objective_label(objective)} controller (over the seeds' plant "
          f"instances) evaluated on the nominal {PAPER_PLANT}, the paper's own model (unity feedback; rise time "
             "10-90 %; e_ss = error at the end of the window).")  # fmt: skip
    if counts:
        intro += (f" The median is over every run that ended ok, feasible or not: a tuner with fewer feasible runs than "
                  f"runs may show a controller that breaks {constraints_of(sub)}.")  # fmt: skip
    f = paper_pi_facts()
    poles = ", ".join(f"{p:.4g}" for p in f["poles"])
    reasons = [
        f"With unity feedback, PI({f['kp']:g}, {f['ki']:g}) around the paper's own G(s) has closed-loop poles {poles}: "
        f"all real. The step response has {fmt(f['overshoot_pct'])} % overshoot and a {1e3 * f['rise_time']:.2g} ms rise time, "
        "not 20 % and 16 ms. The paper's PI row does not follow from its stated model and gains.",
        f"The PI zero at {f['zero']:.4g} nearly cancels the closed-loop pole at {f['slow_pole']:.4g}: that mode keeps an error "
        f"amplitude of {f['slow_amplitude']:.3g} decaying with a time constant of {-1 / f['slow_pole']:.2g} s, longer than the "
        f"{f['horizon']:g} s window. The error at the end of the window is {fmt(f['steady_state_error'])}; the true "
        "steady-state error of this type-1 loop is zero, so any 'steady-state error' here is a property of the window length.",
        "The paper gives neither the fuzzy scaling factors nor the PSO search box. Its PSO listing (PSO_PI.m) sets "
        "2 particles and 2 steps with positions from rand() in [0, 1], which cannot reach gains like Kp=20; its text "
        "selects ITSE (eq. 6) while its Table 2 labels the PSO row ITAE. Here every tuner that searches works under the "
        f"same budget and box and, in this table, minimises {objective_label(objective)}"
        + (f" subject to {constraints_of(sub)}." if constraints_of(sub) else "."),
    ] + ([pso_boundary_sentence(sub)] if "pso" in set(sub["tuner"]) else [])  # fmt: skip
    return intro, pd.DataFrame(rows), reasons


def constraints_of(sub: pd.DataFrame) -> str:
    """The constraints of the runs ``sub`` as written in ``runs.parquet`` (``"peak_u<=2"``); empty when unconstrained."""
    given = [c for c in sub["constraints"].fillna("") if c] if "constraints" in sub else []
    return given[0] if given else ""


def nominal_step_metrics(sub: pd.DataFrame, objective: str) -> dict[str, dict]:
    """Tuner -> gains and step metrics of its median-cost controller on the nominal paper plant."""
    from bench.model.contracts import Controller
    from bench.loop.metrics import evaluate_controller
    from bench.model.registry import make_plant

    inst = make_plant(PAPER_PLANT).instance()
    out = {}
    for _, row in figures.median_controllers(sub, objective, "servo", PAPER_PLANT).iterrows():
        if row["tuner"] in PAPER_TUNERS.values():
            controller = Controller(row["controller"], tuple(row[list(CONTROLLER_PARAMS[row["controller"]])]))
            out[row["tuner"]] = {"kp": controller.kp, "ki": controller.ki} | evaluate_controller(inst, controller)
    return out


def pso_boundary_sentence(sub: pd.DataFrame) -> str:
    """How often PSO's gains ended on the box boundary on the paper's plant."""
    g = sub[sub["tuner"] == "pso"]
    share = float(g["on_boundary"].astype(bool).mean())
    if share == 0:
        return f"PSO's gains on {PAPER_PLANT} never ended on the search-box boundary in this run."
    return (
        f"In {share:.0%} of the runs PSO's gains ended on the search-box boundary (see the boundary section): "
        "there its step metrics describe the box, not an optimum of the plant."
    )
