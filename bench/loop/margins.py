"""Robustness margins of a fixed PI on an LTI plant, the input delay included exactly.

The loop transfer function ``L(jw) = (kp + ki/(jw)) G(jw) e^(-jw delay)`` is
evaluated on a dense logarithmic frequency grid (the delay as an exact phase
``-w delay``, never a Padé approximation). Crossover frequencies are sign
changes on the grid refined by regula falsi on the exact ``L``, and the
margins follow python-control's ``stability_margins`` conventions (the tests
use it as the oracle: on the rational loop without a delay, with a high-order
Padé loop with one). Passing the grid to ``stability_margins`` itself would
give the same numbers but costs about 0.6 s per call (it interpolates the data
with splines); this costs milliseconds, so the runs table can afford it. The
maximum sensitivity ``Ms = max |1/(1 + L)|`` is the peak over the grid,
refined locally around its maximum.

Conventions (JSON keys of ``evaluate``): ``gain_margin`` is a factor (``inf``
when the phase never crosses -180 degrees), ``phase_margin_deg`` is in degrees
(``inf`` when ``|L|`` never crosses 1), ``Ms`` is ``inf`` for a closed loop
that is unstable (the peak of ``|S(jw)|`` is then not its norm). Stability is
the engine's verdict (Routh-Hurwitz without a delay, Schur-Cohn on
the delay path), so it matches the simulation's ``stable`` flag.
"""

from __future__ import annotations

import math

import numpy as np

from bench.model.contracts import LTIInstance, PlantInstance
from bench.model.errors import NotRepresentable
from bench.model.sizes import check_memory

POINTS_PER_DECADE = 1000
DECADES_BELOW = 3.0  # below the slowest corner frequency of plant and PI
DECADES_ABOVE = 3.0  # above the fastest one
DELAY_PHASE_LIMIT = 100.0  # with a delay, stop at w = 100/delay (|L| is tiny there)
REFINE_POINTS = 401
PI_CORNER_DECADES = 3.0  # the PI zero counts as a corner only this far beyond the plant's corners
GAIN_CROSSOVER_LEVEL = 0.5  # the grid extends upwards until |L| falls below this (large gains)
MAX_DECADES = 40.0  # widest grid: 40 000 points


def plant_response(inst: LTIInstance, w: np.ndarray) -> np.ndarray:
    """``C (jwI - A)^-1 B`` at the frequencies ``w`` (delay excluded)."""
    m = inst.A.shape[0]
    M = 1j * w[:, None, None] * np.eye(m)[None] - inst.A[None]
    rhs = np.broadcast_to(inst.B.astype(complex), (len(w), m, 1))
    return (inst.C[None] @ np.linalg.solve(M, rhs))[:, 0, 0]


def loop_response(inst: LTIInstance, kp: float, ki: float, w: np.ndarray) -> np.ndarray:
    """``L(jw)`` of the PI loop, the delay included exactly."""
    return (kp + ki / (1j * w)) * plant_response(inst, w) * np.exp(-1j * w * inst.delay)


def frequency_grid(inst: LTIInstance, kp: float, ki: float) -> np.ndarray:
    """Logarithmic grid spanning the plant's and the PI's corner frequencies with margin.

    The PI zero ``ki/kp`` counts only within :data:`PI_CORNER_DECADES` of the
    plant's corners (far beyond them it shapes no crossover, and a tiny kp would
    put it beyond the largest float). Without a delay the grid then extends
    upwards until ``|L|`` falls below :data:`GAIN_CROSSOVER_LEVEL`, so that a
    large gain's crossover lies on it, up to :data:`MAX_DECADES` in all.
    """
    poles = np.abs(np.linalg.eigvals(inst.A))
    plant = [float(p) for p in poles if p > 0] or [1.0 / inst.time_scale]
    lo, hi = math.log10(min(plant)), math.log10(max(plant))
    if kp > 0 and ki > 0:
        zero = math.log10(ki) - math.log10(kp)  # no overflow for a subnormal kp
        lo = min(lo, max(zero, lo - PI_CORNER_DECADES))
        hi = max(hi, min(zero, hi + PI_CORNER_DECADES))
    lo -= DECADES_BELOW
    hi += DECADES_ABOVE
    if inst.delay > 0:
        hi = max(min(hi, math.log10(DELAY_PHASE_LIMIT / inst.delay)), lo + 1.0)
    else:
        with np.errstate(all="ignore"):
            while (
                hi < lo + MAX_DECADES and not np.abs(loop_response(inst, kp, ki, np.array([10.0**hi])))[0] < GAIN_CROSSOVER_LEVEL
            ):
                hi = min(hi + DECADES_ABOVE, lo + MAX_DECADES)
    points = (hi - lo) * POINTS_PER_DECADE + 1
    check_memory("a frequency grid", points, "points", 16.0 * (inst.A.shape[0] ** 2 + 4))
    return np.logspace(lo, hi, int(points))


def is_stable(inst: LTIInstance, kp: float, ki: float) -> bool:
    """The engine's stability verdict for this fixed PI (same as the simulation's)."""
    from bench.loop.sensitivity import is_stable as batch_is_stable

    return bool(batch_is_stable(inst, np.array([[kp, ki]], dtype=float))[0])


def sensitivity_peak(inst: LTIInstance, kp: float, ki: float, w: np.ndarray) -> float:
    """``max |1/(1 + L(jw))|`` over ``w``, refined on a fine grid between the neighbours of the peak."""
    S = np.abs(1.0 / (1.0 + loop_response(inst, kp, ki, w)))
    k = int(np.argmax(S))
    fine = np.linspace(w[max(k - 1, 0)], w[min(k + 1, len(w) - 1)], REFINE_POINTS)
    # |S| -> 1 as w -> inf (strictly proper plant): the supremum is at least that limit
    return float(max(S[k], np.abs(1.0 / (1.0 + loop_response(inst, kp, ki, fine))).max(), 1.0))


def max_sensitivity(inst: LTIInstance, kp: float, ki: float) -> float:
    """Ms of PI ``(kp, ki)`` on ``inst``: the sensitivity peak, ``inf`` for an unstable loop."""
    if not is_stable(inst, kp, ki):
        return math.inf
    return sensitivity_peak(inst, kp, ki, frequency_grid(inst, kp, ki))


def crossings(f, w: np.ndarray, values: np.ndarray | None = None, *, xtol: float = 1e-14, rtol: float = 1e-12,
              max_iterations: int = 200) -> np.ndarray:  # fmt: skip
    """Roots of ``f`` between consecutive grid points where its sign changes.

    Every bracket is refined at once (vectorised Illinois regula falsi: one
    call of ``f`` per iteration for all of them) to ``xtol + rtol |x|``, the
    tolerance of Brent's method it replaces; a sign change that is a jump of
    ``f`` converges to the jump, as Brent's would. ``values``: ``f(w)`` when
    the caller has it.

    >>> crossings(np.cos, np.linspace(0.0, 10.0, 11)) / np.pi  # the roots pi/2, 3 pi/2, 5 pi/2
    array([0.5, 1.5, 2.5])
    """
    values = f(w) if values is None else values
    idx = np.flatnonzero(np.sign(values[:-1]) * np.sign(values[1:]) < 0)
    a, b = w[idx].astype(float), w[idx + 1].astype(float)
    fa, fb = values[idx].astype(float), values[idx + 1].astype(float)
    active = np.ones(len(idx), dtype=bool)
    for _ in range(max_iterations):
        active &= np.abs(b - a) > xtol + rtol * np.abs(b)
        if not active.any():
            break
        k = np.flatnonzero(active)
        c = b[k] - fb[k] * (b[k] - a[k]) / (fb[k] - fa[k])
        c = np.where((c - a[k]) * (c - b[k]) < 0, c, 0.5 * (a[k] + b[k]))  # inside the bracket, else bisect
        fc = f(c)
        crossed = np.sign(fc) * np.sign(fb[k]) < 0
        a[k] = np.where(crossed, b[k], a[k])
        fa[k] = np.where(crossed, fb[k], 0.5 * fa[k])  # Illinois: halve the retained end's value
        b[k], fb[k] = c, fc
        done = fc == 0
        a[k[done]] = b[k[done]]
    return b


def margins(inst: PlantInstance, kp: float, ki: float, *, with_ms: bool = True) -> dict[str, float]:
    """Gain margin, phase margin (degrees) and (``with_ms``) Ms of PI ``(kp, ki)`` on the LTI plant ``inst``.

    Crossovers are found as sign changes on the grid and refined on the exact
    ``L(jw)``, with python-control's conventions: of several phase crossovers
    the gain margin closest to 1 (in log), of several gain crossovers the phase
    margin ``angle(L) mod 360 - 180`` smallest in modulus.

    Examples
    --------
    >>> from bench.model.registry import make_plant
    >>> m = margins(make_plant("ah-lag:n=3").instance(), 1.14, 0.454)  # 1/(s+1)^3
    >>> round(m["phase_margin_deg"], 1), round(m["gain_margin"], 2), round(m["Ms"], 3)
    (60.0, 4.4, 1.629)
    """
    if not isinstance(inst, LTIInstance):
        raise ValueError(f"{inst.spec} is nonlinear: margins need an LTI plant")
    if not (math.isfinite(kp) and math.isfinite(ki)):
        raise ValueError(f"margins need finite gains, got kp={kp}, ki={ki}")
    w = frequency_grid(inst, kp, ki)

    def L(x):
        return loop_response(inst, kp, ki, x)

    with np.errstate(all="ignore"):
        Lw = L(w)
        if not np.all(np.isfinite(Lw)):
            raise NotRepresentable(f"not representable: the loop response of {inst.spec} with kp={kp:g}, ki={ki:g} "
                                   f"overflows double precision, so it has no margins")  # fmt: skip

    w180 = crossings(lambda x: np.angle(-L(x)), w, np.angle(-Lw))
    w180 = w180[L(w180).real <= 0] if len(w180) else w180
    wc = crossings(lambda x: np.abs(L(x)) - 1.0, w, np.abs(Lw) - 1.0)
    gm = math.inf
    if len(w180):
        with np.errstate(divide="ignore"):
            candidates = 1.0 / np.abs(L(w180))
        gm = float(candidates[np.argmin(np.abs(np.log(candidates)))])
    pm = math.inf
    if len(wc):
        candidates = np.remainder(np.angle(L(wc), deg=True), 360.0) - 180.0
        pm = float(candidates[np.argmin(np.abs(candidates))])
    found = {"gain_margin": gm, "phase_margin_deg": pm}
    return found | {"Ms": max_sensitivity(inst, kp, ki)} if with_ms else found


MARGINS = ("gain_margin", "phase_margin_deg", "Ms", "Mt", "Mks")


def margin_record(inst: PlantInstance, controller) -> dict[str, float | None]:
    """``gain_margin``, ``phase_margin_deg`` and the peaks ``Ms``, ``Mt``, ``Mks`` of a fixed PI on an LTI plant; None otherwise.

    The peaks come from :func:`bench.loop.sensitivity.peaks`, the batched computation
    the searches use, so a row's Ms is the number a tuner's constraint saw.
    """
    if isinstance(inst, LTIInstance) and controller.kind == "pi":
        from bench.loop.sensitivity import peaks

        m = margins(inst, controller.kp, controller.ki, with_ms=False)  # Ms from the peaks below
        found = peaks(inst, [[controller.kp, controller.ki]])
        record: dict[str, float | None] = {"gain_margin": m["gain_margin"], "phase_margin_deg": m["phase_margin_deg"]}
        return record | {k: float(v[0]) for k, v in found.items()}
    return dict.fromkeys(MARGINS)
