"""Performance metrics of closed-loop step responses.

Integral metrics over [0, horizon] by the trapezoid rule on the sample grid
(accumulated inside the engine's kernels), and step metrics in the vocabulary
of python-control's ``step_info``: overshoot %, undershoot % (``100 max(0,
-y_min)/|r|`` over the window: an inverse response), 10-90 % rise time, 2 % settling time (interpolated
between samples), steady-state error ``e(horizon)``, peak ``|u|`` and the total
variation of ``u``, ``|u_0| + sum |u_{k+1} - u_k|`` (the jump at the step
included: the controller's output is 0 before it).

Servo scenario (unit reference step): overshoot, undershoot and the bands refer
to the reference. Load scenario (unit step at the plant input, zero reference):
``overshoot_pct`` is the peak output deviation in % of the disturbance step,
``rise_time`` the time of that peak, ``undershoot_pct`` 0, and the settling
band is 2 % of the disturbance step around zero.

Unstable loops get ``inf`` for every metric: never NaN. A loop that double
precision cannot represent (see :func:`bench.simulation.engine.in_numeric_range`) has no
metrics: :func:`evaluate_controller` raises :class:`~bench.model.errors.NotRepresentable`.
"""

from __future__ import annotations

import math

import numpy as np

from bench.model.contracts import Controller, PlantInstance
from bench.simulation.engine import INTEGRALS, Simulation, simulate
from bench.model.errors import NotRepresentable

STEP_METRICS = ("overshoot_pct", "undershoot_pct", "rise_time", "settling_time", "steady_state_error", "peak_u",
                "total_variation_u")  # fmt: skip
METRICS = INTEGRALS + STEP_METRICS
SETTLING_BAND = 0.02


def crossing_time(t: np.ndarray, y: np.ndarray, level: float) -> float:
    """First time ``y`` reaches ``level`` (linear interpolation between samples), ``inf`` if never."""
    above = np.flatnonzero(y >= level)
    if len(above) == 0:
        return np.inf
    k = above[0]
    if k == 0:
        return float(t[0])
    y0, y1 = y[k - 1], y[k]
    return float(t[k - 1] + (level - y0) / (y1 - y0) * (t[k] - t[k - 1]))


def settling_time(t: np.ndarray, y: np.ndarray, target: float, band: float) -> float:
    """Time after which ``|y - target| <= band`` for good; ``inf`` if still outside at the end.

    The last exit from the band is interpolated linearly between the two
    samples around it, so the time is not rounded up to the next sample.

    >>> t = np.linspace(0.0, 10.0, 101)
    >>> round(settling_time(t, 1 - np.exp(-t), 1.0, 0.02), 2), round(float(np.log(50)), 2)  # 1 - e^{-t} settles at ln 50
    (3.91, 3.91)
    """
    e = y - target
    outside = np.flatnonzero(np.abs(e) > band)
    if len(outside) == 0:
        return 0.0
    k = outside[-1]
    if k == len(t) - 1:
        return np.inf
    edge = np.sign(e[k]) * band  # the band edge the response crosses last, from e[k] towards e[k + 1]
    return float(t[k] + (e[k] - edge) / (e[k] - e[k + 1]) * (t[k + 1] - t[k]))


def total_variation(u) -> np.ndarray:
    """``|u_0| + sum |u_{k+1} - u_k|`` along the last axis (the jump at the step included: u is 0 before it).

    >>> total_variation(np.array([[1.0, 3.0, 2.0], [0.0, 0.0, 0.0]])).tolist()
    [4.0, 0.0]
    """
    u = np.asarray(u, dtype=float)
    return np.abs(u[..., 0]) + np.abs(np.diff(u, axis=-1)).sum(axis=-1)


def step_metrics(t: np.ndarray, y: np.ndarray, u: np.ndarray, r: float, d: float) -> dict[str, float]:
    """Step metrics of one stable response (see the module docstring)."""
    if r != 0:
        s = np.sign(r) * y  # work on the positive-going response
        overshoot = max(0.0, (s.max() - abs(r)) / abs(r) * 100.0)
        undershoot = max(0.0, -s.min() / abs(r) * 100.0)
        t90 = crossing_time(t, s, 0.9 * abs(r))
        rise = np.inf if np.isinf(t90) else t90 - crossing_time(t, s, 0.1 * abs(r))
        band = SETTLING_BAND * abs(r)
    else:
        overshoot = float(np.abs(y).max() / abs(d) * 100.0)
        undershoot = 0.0
        rise = float(t[np.argmax(np.abs(y))])
        band = SETTLING_BAND * abs(d)
    return {
        "overshoot_pct": float(overshoot),
        "undershoot_pct": float(undershoot),
        "rise_time": float(rise),
        "settling_time": settling_time(t, y, r, band),
        "steady_state_error": float(r - y[-1]),
        "peak_u": float(np.abs(u).max()),
        "total_variation_u": float(total_variation(u)),
    }


def metrics_table(sim: Simulation) -> dict[str, np.ndarray]:
    """All metrics of every candidate of a stored simulation, name -> array of shape (n,)."""
    if sim.y is None or sim.u is None:
        raise ValueError("step metrics need the trajectories: simulate with store=True")
    n = len(sim.stable)
    out = {name: sim.integrals[:, j].copy() for j, name in enumerate(INTEGRALS)}
    for name in STEP_METRICS:
        out[name] = np.full(n, np.inf)
    for i in np.flatnonzero(sim.stable):
        for name, value in step_metrics(sim.t, sim.y[i], sim.u[i], sim.r, sim.d).items():
            out[name][i] = value
    out["stable"] = sim.stable.copy()
    return out


def evaluate_controller(
    inst: PlantInstance,
    controller: Controller,
    *,
    horizon: float | None = None,
    dt: float | None = None,
    scenario: str = "servo",
) -> dict[str, float | bool]:
    """Every metric of one controller on one plant instance, as plain Python values.

    Examples
    --------
    >>> from bench.model.registry import make_plant
    >>> m = evaluate_controller(make_plant("stepper").instance(), Controller("pi", (20.0, 40.0)))
    >>> m["stable"], round(m["overshoot_pct"], 3), m["settling_time"] > 0.1
    (True, 0.0, True)
    """
    sim = simulate(inst, [controller.values], controller=controller.kind, horizon=horizon, dt=dt, scenario=scenario, store=True)
    if sim.representable is not None and not sim.representable[0]:
        gains = ", ".join(f"{k}={v:g}" for k, v in controller.as_dict().items())
        raise NotRepresentable(f"not representable: the closed loop of {inst.spec} with {gains} is beyond what double "
                               f"precision can simulate (gains far outside any search box); it is neither stable nor unstable")  # fmt: skip
    record = {k: (bool(v[0]) if k == "stable" else float(v[0])) for k, v in metrics_table(sim).items()}
    if any(isinstance(v, float) and math.isnan(v) for v in record.values()):  # a loop judged stable whose numbers broke
        raise NotRepresentable(f"not representable: the response of {inst.spec} to {controller.as_dict()} has NaN values "
                               f"({', '.join(k for k, v in record.items() if isinstance(v, float) and math.isnan(v))})")  # fmt: skip
    return record
