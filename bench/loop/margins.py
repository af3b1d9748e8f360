"""Robustness margins of a fixed PI or PIDF on an LTI plant, the input delay included exactly.

The loop transfer function ``L(jw) = C(jw) G(jw) e^(-jw delay)``, with
``C(s) = kp + ki/s + kd s/(tf s + 1)`` (a PI: ``kd = 0``; a ``pid2``: its feedback
part), is evaluated on a dense logarithmic frequency grid (the delay as an exact phase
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
the engine's verdict (for a PI Routh-Hurwitz without a delay, Schur-Cohn on
the delay path; with a derivative the PID path's), so it matches the
simulation's ``stable`` flag.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from bench.model.contracts import LTIInstance, PlantInstance
from bench.model.errors import NotRepresentable
from bench.model.sizes import check_memory

POINTS_PER_DECADE = 1000
DECADES_BELOW = 3.0  # below the slowest corner frequency of plant and controller
DECADES_ABOVE = 3.0  # above the fastest one
DELAY_PHASE_LIMIT = 100.0  # with a delay, stop at w = 100/delay (|L| is tiny there)
REFINE_POINTS = 401
CONTROLLER_CORNER_DECADES = 3.0  # the PI zero and the derivative's filter corner count only this far beyond the plant's corners
GAIN_CROSSOVER_LEVEL = 0.5  # the grid extends upwards until |L| falls below this (large gains)
MAX_DECADES = 40.0  # widest grid: 40 000 points


def plant_response(inst: LTIInstance, w: np.ndarray) -> np.ndarray:
    """``C (jwI - A)^-1 B`` at the real frequencies ``w`` (any shape; delay excluded); NaN at a pole on the axis."""
    if np.iscomplexobj(w):
        raise ValueError("plant_response takes real frequencies w (it evaluates at s = jw)")
    from bench.simulation.engine import frozen_view  # read-only views: one type for numba, whoever calls

    w = frozen_view(w)
    out = np.empty(w.shape, dtype=complex)
    A, b, c = frozen_view(inst.A), frozen_view(np.asarray(inst.B)[:, 0]), frozen_view(np.asarray(inst.C)[0])
    _response_kernel(A, b, c, w.reshape(-1), out.reshape(-1))
    return out


@njit(cache=True)
def _response_kernel(A, b, c, w, out):
    """``c (jw I - A)^-1 b`` at each ``w``: one small complex system per frequency, solved by Gaussian elimination
    with partial pivoting on ``|re| + |im|`` (LAPACK's ``zgesv``, without the call overhead per system that made
    numpy's batched solve most of a margin's cost). A singular system (``w`` at a pole on the axis) gives NaN."""
    m = A.shape[0]
    M = np.empty((m, m), dtype=np.complex128)
    x = np.empty(m, dtype=np.complex128)
    for k in range(len(w)):
        for i in range(m):
            for j in range(m):
                M[i, j] = -A[i, j]
            M[i, i] += 1j * w[k]
            x[i] = b[i]
        singular = False
        for col in range(m):
            p, top = col, abs(M[col, col].real) + abs(M[col, col].imag)
            for r in range(col + 1, m):
                size = abs(M[r, col].real) + abs(M[r, col].imag)
                if size > top:
                    p, top = r, size
            if not top > 0.0:
                singular = True
                break
            if p != col:
                for j in range(m):
                    M[col, j], M[p, j] = M[p, j], M[col, j]
                x[col], x[p] = x[p], x[col]
            for r in range(col + 1, m):
                f = M[r, col] / M[col, col]
                for j in range(col + 1, m):
                    M[r, j] -= f * M[col, j]
                x[r] -= f * x[col]
        if singular:
            out[k] = complex(math.nan, math.nan)
            continue
        acc = 0j
        for i in range(m - 1, -1, -1):
            s = x[i]
            for j in range(i + 1, m):
                s -= M[i, j] * x[j]
            x[i] = s / M[i, i]
            acc += c[i] * x[i]
        out[k] = acc


def controller_response(kp: float, ki: float, w: np.ndarray, kd: float = 0.0, tf: float = 0.0) -> np.ndarray:
    """``C(jw) = kp + ki/(jw) + kd jw/(tf jw + 1)``.

    >>> controller_response(1.0, 2.0, np.array([2.0]), kd=0.5, tf=0.5)  # 1 - 1j + 1j/(1 + 1j)
    array([1.5-0.5j])
    """
    pi = kp + ki / (1j * w)
    return pi + kd * 1j * w / (tf * 1j * w + 1.0) if kd != 0.0 else pi


def loop_response(inst: LTIInstance, kp: float, ki: float, w: np.ndarray, kd: float = 0.0, tf: float = 0.0) -> np.ndarray:
    """``L(jw)`` of the loop with ``C(s) = kp + ki/s + kd s/(tf s + 1)``, the delay included exactly."""
    return controller_response(kp, ki, w, kd, tf) * plant_response(inst, w) * np.exp(-1j * w * inst.delay)


def frequency_grid(inst: LTIInstance, kp: float, ki: float, kd: float = 0.0, tf: float = 0.0) -> np.ndarray:
    """Logarithmic grid spanning the plant's and the controller's corner frequencies with margin.

    The PI zero ``ki/kp`` and a derivative's filter corner ``1/tf`` count only
    within :data:`CONTROLLER_CORNER_DECADES` of the plant's corners (far beyond them they
    shape no crossover, and a tiny kp would put the zero beyond the largest
    float). With integral action the grid extends downwards until ``|L|``
    exceeds ``1/GAIN_CROSSOVER_LEVEL``, so that a small integral gain's
    crossover (near ``ki |G(0)|``, below every corner when ``kp`` is small) lies
    on it; without a delay it then extends upwards until ``|L|`` falls below
    :data:`GAIN_CROSSOVER_LEVEL`, so that a large gain's crossover lies on it,
    up to :data:`MAX_DECADES` in all.
    """
    poles = np.abs(np.linalg.eigvals(inst.A))
    plant = [float(p) for p in poles if p > 0] or [1.0 / inst.time_scale]
    lo, hi = math.log10(min(plant)), math.log10(max(plant))
    corners = [math.log10(ki) - math.log10(kp)] if kp > 0 and ki > 0 else []  # no overflow for a subnormal kp
    corners += [-math.log10(tf)] if kd != 0 and tf > 0 else []
    for corner in corners:
        lo = min(lo, max(corner, lo - CONTROLLER_CORNER_DECADES))
        hi = max(hi, min(corner, hi + CONTROLLER_CORNER_DECADES))
    lo -= DECADES_BELOW
    hi += DECADES_ABOVE

    def gain(x: float) -> float:
        return float(np.abs(loop_response(inst, kp, ki, np.array([10.0**x]), kd, tf))[0])

    with np.errstate(all="ignore"):
        if ki != 0:  # |L| grows without bound as w -> 0, unless the plant has a zero at the origin: then it stops rising
            level = gain(lo)
            while lo > hi - MAX_DECADES and not level > 1.0 / GAIN_CROSSOVER_LEVEL:
                lower = max(lo - DECADES_BELOW, hi - MAX_DECADES)
                below = gain(lower)
                if not below > level:
                    break
                lo, level = lower, below
    if inst.delay > 0:
        hi = max(min(hi, math.log10(DELAY_PHASE_LIMIT / inst.delay)), lo + 1.0)
    else:
        with np.errstate(all="ignore"):
            while hi < lo + MAX_DECADES and not gain(hi) < GAIN_CROSSOVER_LEVEL:
                hi = min(hi + DECADES_ABOVE, lo + MAX_DECADES)
    points = (hi - lo) * POINTS_PER_DECADE + 1
    check_memory("a frequency grid", points, "points", 16.0 * (inst.A.shape[0] ** 2 + 4))
    return np.logspace(lo, hi, int(points))


def is_stable(inst: LTIInstance, kp: float, ki: float, kd: float = 0.0, tf: float = 0.0) -> bool:
    """The engine's stability verdict for this controller (the simulation's): a PI's, with a derivative a PIDF's."""
    from bench.loop.sensitivity import is_stable as batch_is_stable

    return bool(batch_is_stable(inst, np.array([[kp, ki, kd, tf]], dtype=float), "pi" if kd == 0 else "pidf")[0])


def sensitivity_peak(inst: LTIInstance, kp: float, ki: float, w: np.ndarray, kd: float = 0.0, tf: float = 0.0) -> float:
    """``max |1/(1 + L(jw))|`` over ``w``, refined on a fine grid between the neighbours of the peak."""
    S = np.abs(1.0 / (1.0 + loop_response(inst, kp, ki, w, kd, tf)))
    k = int(np.argmax(S))
    fine = np.linspace(w[max(k - 1, 0)], w[min(k + 1, len(w) - 1)], REFINE_POINTS)
    # |S| -> 1 as w -> inf (strictly proper plant): the supremum is at least that limit
    return float(max(S[k], np.abs(1.0 / (1.0 + loop_response(inst, kp, ki, fine, kd, tf))).max(), 1.0))


def max_sensitivity(inst: LTIInstance, kp: float, ki: float, kd: float = 0.0, tf: float = 0.0) -> float:
    """Ms of the controller ``(kp, ki, kd, tf)`` on ``inst``: the sensitivity peak, ``inf`` for an unstable loop."""
    if not is_stable(inst, kp, ki, kd, tf):
        return math.inf
    return sensitivity_peak(inst, kp, ki, frequency_grid(inst, kp, ki, kd, tf), kd, tf)


def crossings(f, w: np.ndarray, values: np.ndarray | None = None, *, xtol: float = 0.0, rtol: float = 1e-12,
              max_iterations: int = 200) -> np.ndarray:  # fmt: skip
    """Roots of ``f``: between consecutive grid points where its sign changes, and the grid points where it is 0.

    Every bracket is refined at once (vectorised Illinois regula falsi: one
    call of ``f`` per iteration for all of them) to ``xtol + rtol |x|``, by
    default relative alone, so a crossover of 1e-12 rad/s (a tiny integral
    gain) is found as closely as one of 1 rad/s; a sign change that is a jump of
    ``f`` converges to the jump, as Brent's method would. ``values``: ``f(w)`` when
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
    # a root on a grid point leaves no sign change between neighbours (the product with a zero is zero)
    return np.sort(np.concatenate([b, w[values == 0].astype(float)]))


def margins(inst: PlantInstance, kp: float, ki: float, kd: float = 0.0, tf: float = 0.0, *,
            with_ms: bool = True) -> dict[str, float]:  # fmt: skip
    """Gain margin, phase margin (degrees) and (``with_ms``) Ms of ``kp + ki/s + kd s/(tf s + 1)`` on the LTI plant ``inst``.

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
    if not all(math.isfinite(v) for v in (kp, ki, kd, tf)):
        derivative = f", kd={kd}, tf={tf}" if kd != 0 else ""
        raise ValueError(f"margins need finite gains, got kp={kp}, ki={ki}{derivative}")
    w = frequency_grid(inst, kp, ki, kd, tf)

    def L(x):
        return loop_response(inst, kp, ki, x, kd, tf)

    with np.errstate(all="ignore"):
        Lw = L(w)
        if not np.all(np.isfinite(Lw)):
            derivative = f", kd={kd:g}, tf={tf:g}" if kd != 0 else ""
            raise NotRepresentable(f"not representable: the loop response of {inst.spec} with kp={kp:g}, ki={ki:g}{derivative} "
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
    return found | {"Ms": max_sensitivity(inst, kp, ki, kd, tf)} if with_ms else found


MARGINS = ("gain_margin", "phase_margin_deg", "Ms", "Mt", "Mks")


def margin_record(inst: PlantInstance, controller) -> dict[str, float | None]:
    """``gain_margin``, ``phase_margin_deg``, ``Ms``, ``Mt`` and ``Mks`` of a fixed PI or PID on an LTI plant; None otherwise.

    A ``pidf`` or ``pid2`` is judged by its feedback part ``C(s)`` (a ``pid2``'s
    setpoint weights change neither). The peaks come from
    :func:`bench.loop.sensitivity.peaks`, the batched computation the searches
    use, so a row's Ms is the number a tuner's constraint saw. An unstable loop
    has infinite peaks and no margins (None): a margin is a stable loop's
    distance to instability, and the crossings of an unstable one give numbers
    that look like margins (a gain margin of 1.59 for PI(5, 3) on ``ah-fotd:T=1``).
    """
    from bench.loop.sensitivity import FIXED_FAMILIES, feedback_rows, peaks

    if isinstance(inst, LTIInstance) and controller.kind in FIXED_FAMILIES:
        row = feedback_rows([controller.values], controller.kind)
        found = {k: float(v[0]) for k, v in peaks(inst, row, controller.kind).items()}
        record: dict[str, float | None] = dict.fromkeys(("gain_margin", "phase_margin_deg"))
        if not math.isinf(found["Ms"]):  # the peaks' stability verdict: inf exactly where the loop is unstable
            m = margins(inst, *(float(v) for v in row[0]), with_ms=False)  # Ms from the peaks above
            record.update(gain_margin=m["gain_margin"], phase_margin_deg=m["phase_margin_deg"])
        return record | found
    return dict.fromkeys(MARGINS)
