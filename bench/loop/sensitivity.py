"""Peak sensitivities of a batch of fixed controllers on an LTI plant: Ms, Mt and Mks.

With the loop ``L(jw) = C(jw) G(jw) e^(-jw delay)`` (the delay as an exact
phase, never a Padé approximation):

* ``Ms  = max |S|``,   ``S = 1/(1 + L)``      (robustness: 1/Ms is the distance of L to -1)
* ``Mt  = max |T|``,   ``T = L/(1 + L)``      (complementary sensitivity)
* ``Mks = max |C S|``                          (gain from measurement noise to the control signal)

The maxima are taken over a logarithmic grid of :data:`POINTS_PER_DECADE`
points per decade spanning the plant's and the controllers' corner
frequencies, then refined around each candidate's grid maximum on the exact
response: :data:`REFINE_POINTS` points across the bracket of the current
maximum's neighbours (in log frequency), which shrinks the bracket by 4 each
time, until the bracket is flat to :data:`ZOOM_TOLERANCE` (at most :data:`ZOOMS` times), so
a peak much sharper than the grid (a loop near its stability limit) is still
resolved while a broad one costs one or two zooms (after the first, the
bracket's ends and centre are the last zoom's top three points, not evaluated
again). A last evaluation at the vertex of the parabola through the top three
points takes a smooth peak to its maximum to high order (the flat bracket
alone would leave up to ``ZOOM_TOLERANCE``); every value kept is one the
response takes, so the peak is never overestimated. The supremum
over all frequencies also counts the limits: ``w -> inf`` (``|S| -> 1``,
``|T| -> 0``, ``|C S| -> |C(inf)|``; for a PI, ``kp``) and ``w -> 0`` (with
integral action ``|T| -> 1``), the latter probed far below the grid. A closed loop that is
unstable has no finite peak: all three are ``inf``. Stability is the
engine's verdict (Routh-Hurwitz, or Schur-Cohn on the delay path), so it
matches the simulation's ``stable`` flag.

Everything is batched over candidates: the plant response is computed once on
the grid, then a numba kernel runs the grid and the zooms of every candidate;
the delay's phase is ``cos - j sin`` of ``w delay`` (no complex exponential).
"""

from __future__ import annotations

import functools
import math

import numpy as np
from numba import njit

from bench.model.contracts import LTIInstance, PlantInstance, delay_in_samples

PEAKS = ("Ms", "Mt", "Mks")
POINTS_PER_DECADE = 40
DECADES_BELOW = 1.5  # below the slowest corner frequency of the plant
DECADES_ABOVE = 1.5  # above the fastest one
DELAY_PHASE_LIMIT = 100.0  # with a delay, no grid point beyond w = 100/delay unless |L| is still large there
REFINE_POINTS = 9
ZOOMS = 8  # at most; each zoom shrinks the bracket by 4
ZOOM_TOLERANCE = 1e-4  # stop zooming when the bracket around the peak is this flat (relative, squared magnitude)
LOW_PROBE = 1e-6  # the w -> 0 limit is evaluated at this fraction of the grid's lowest frequency
CONTINUATION_GAIN = 0.05  # follow a candidate past the grid while |L| is above this
CONTINUATION_POINTS = 400  # at most this many grid steps (10 decades)


@functools.lru_cache(maxsize=256)
def _plant_polynomials(key) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    from bench.simulation.engine import from_key, transfer_polynomials

    A, B, C = from_key(key)
    den, num = transfer_polynomials(A, B, C)
    poles = np.abs(np.linalg.eigvals(A))
    return den, num, poles[poles > 0]


def plant_polynomials(inst: LTIInstance) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(den, num, corners)`` of the plant's rational part; corners are its nonzero pole magnitudes."""
    from bench.simulation.engine import plant_key

    return _plant_polynomials(plant_key(inst.A, inst.B, inst.C))


def high_frequency_gain(kind: str, X: np.ndarray) -> np.ndarray:
    """``|C(j inf)|`` of each candidate."""
    return np.abs(X[:, 0])


def is_stable(inst: LTIInstance, X: np.ndarray) -> np.ndarray:
    """The engine's stability verdict of each fixed PI candidate (the same as the simulation's)."""
    from bench.simulation import engine

    kp, ki = np.ascontiguousarray(X[:, 0]), np.ascontiguousarray(X[:, 1])
    if inst.delay == 0:
        return engine.closed_loop_stable(inst.A, inst.B, inst.C, kp, ki)
    nd = delay_in_samples(inst.delay, inst.dt)
    return engine.delay_loop_stable(inst.A, inst.B, inst.C, kp, ki, inst.dt, nd)


def frequency_grid(inst: LTIInstance) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(w, Re G, Im G)`` on the plant's logarithmic grid (cached per plant and delay).

    The grid depends on the plant only, so a candidate's peaks never depend on
    the batch it is evaluated in. It spans the plant's corner frequencies with
    :data:`DECADES_BELOW` and :data:`DECADES_ABOVE` of margin (with a delay, at
    most up to ``DELAY_PHASE_LIMIT / delay``); a candidate whose loop gain is
    still large at the top is followed further by the kernel.
    """
    from bench.simulation.engine import plant_key

    return _frequency_grid(plant_key(inst.A, inst.B, inst.C), float(inst.delay), float(inst.time_scale))


@functools.lru_cache(maxsize=256)
def _frequency_grid(key, delay: float, time_scale: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    den, num, corners = _plant_polynomials(key)
    corners = corners if len(corners) else np.array([1.0 / time_scale])
    lo = np.log10(corners.min()) - DECADES_BELOW
    hi = np.log10(corners.max()) + DECADES_ABOVE
    if delay > 0:
        hi = max(min(hi, np.log10(DELAY_PHASE_LIMIT / delay)), lo + 1.0)
    w = np.logspace(lo, hi, int(np.ceil((hi - lo) * POINTS_PER_DECADE)) + 1)
    s = 1j * w
    G = np.polyval(num, s) / np.polyval(den, s) * np.exp(-s * delay)
    return w, G.real.copy(), G.imag.copy()


@njit(cache=True)
def _pi_point(kp, ki, w, gr, gi):
    """``|S|^2, |T|^2, |C S|^2`` of PI ``(kp, ki)`` at ``w`` where the plant response is ``gr + j gi``."""
    cr, ci = kp, -ki / w
    lr, li = cr * gr - ci * gi, cr * gi + ci * gr
    inv = 1.0 / ((1.0 + lr) * (1.0 + lr) + li * li)
    return inv, (lr * lr + li * li) * inv, (cr * cr + ci * ci) * inv


@njit(cache=True)
def _plant_point(num, den, delay, w):
    """``G(jw) e^(-jw delay)`` by Horner's rule, as (real, imaginary); the delay as ``cos - j sin`` (no complex exp)."""
    s = 1j * w
    n = 0j
    for c in num:
        n = n * s + c
    d = 0j
    for c in den:
        d = d * s + c
    g = n / d
    if delay == 0.0:
        return g.real, g.imag
    cr, ci = math.cos(w * delay), -math.sin(w * delay)
    return g.real * cr - g.imag * ci, g.real * ci + g.imag * cr


@njit(cache=True)
def _pi_peaks_kernel(num, den, delay, w, gr, gi, X, zooms, points, out):
    """Maxima of the three squared magnitudes of every candidate: the grid, its continuation, the zooms."""
    nw = len(w)
    logw = np.log(w)
    h = logw[1] - logw[0]
    best = np.zeros(3)
    arg = np.zeros(3)
    zoom = np.empty(points)
    for i in range(X.shape[0]):
        kp, ki = X[i, 0], X[i, 1]
        # the limit w -> 0 (T -> 1 with integral action), probed six decades below the grid
        wr, wi = _plant_point(num, den, delay, w[0] * LOW_PROBE)
        best[:] = _pi_point(kp, ki, w[0] * LOW_PROBE, wr, wi)
        arg[:] = logw[0]
        for k in range(nw):
            m = _pi_point(kp, ki, w[k], gr[k], gi[k])
            for q in range(3):
                if m[q] > best[q]:
                    best[q], arg[q] = m[q], logw[k]
        # past the grid while the loop gain is still large: the crossover of a high-gain candidate
        x = logw[nw - 1]
        for _ in range(CONTINUATION_POINTS):
            loop = m[1] / m[0]  # |L|^2
            if loop < CONTINUATION_GAIN**2:
                break
            x += h
            wr, wi = _plant_point(num, den, delay, np.exp(x))
            m = _pi_point(kp, ki, np.exp(x), wr, wi)
            for q in range(3):
                if m[q] > best[q]:
                    best[q], arg[q] = m[q], x
        for q in range(3):
            lo, hi = arg[q] - h, arg[q] + h
            at, step, top, left, right, jt = arg[q], h, 0.0, 0.0, 0.0, 0
            mid = (points - 1) // 2
            for z in range(zooms):
                step = (hi - lo) / (points - 1)
                # after the first zoom the bracket's ends and centre are the last zoom's top three points
                known_left, known_right = z > 0 and jt > 0, z > 0 and jt < points - 1
                previous, at, top, jt = top, arg[q], -1.0, 0
                for j in range(points):
                    x = lo + j * step
                    if j == 0 and known_left:
                        zoom[j] = left
                    elif j == points - 1 and known_right:
                        zoom[j] = right
                    elif j == mid and z > 0:
                        zoom[j] = previous
                    else:
                        wr, wi = _plant_point(num, den, delay, np.exp(x))
                        zoom[j] = _pi_point(kp, ki, np.exp(x), wr, wi)[q]
                    if zoom[j] > top:
                        top, at, jt = zoom[j], x, j
                if top > best[q]:
                    best[q] = top
                lo, hi = at - step, at + step
                # converged when the new bracket is flat: refining inside it cannot raise the peak further
                left, right = zoom[max(jt - 1, 0)], zoom[min(jt + 1, points - 1)]
                if top - min(left, right) <= ZOOM_TOLERANCE * top:
                    break
            # one more point, where the parabola through the top three has its vertex (a smooth peak's
            # maximum to a high order); evaluated, so the result stays a value the response takes
            curvature = left - 2.0 * top + right
            if 0 < jt < points - 1 and curvature < 0.0:
                x = at + 0.5 * step * (left - right) / curvature
                wr, wi = _plant_point(num, den, delay, np.exp(x))
                best[q] = max(best[q], _pi_point(kp, ki, np.exp(x), wr, wi)[q])
            out[q, i] = np.sqrt(best[q])


def peaks(inst: PlantInstance, X, kind: str = "pi", *, stable: np.ndarray | None = None) -> dict[str, np.ndarray]:
    """Ms, Mt and Mks of every candidate row of ``X`` on the LTI plant ``inst`` (``inf`` where unstable).

    ``stable`` is the engine's stability verdict of each candidate when the
    caller has it already (a simulation of the same candidates); by default it
    is computed here.

    Examples
    --------
    >>> from bench.model.registry import make_plant
    >>> p = peaks(make_plant("ah-lag:n=3").instance(), [[1.14, 0.454]])  # 1/(s+1)^3, MATLAB's pidtune PI
    >>> round(float(p["Ms"][0]), 3), round(float(p["Mt"][0]), 3), round(float(p["Mks"][0]), 3)
    (1.629, 1.021, 2.034)
    """
    if not isinstance(inst, LTIInstance):
        raise ValueError(f"{inst.spec} is nonlinear: peak sensitivities need an LTI plant")
    if kind != "pi":
        raise ValueError(f"peak sensitivities need a fixed PI, not {kind!r}")
    X = np.atleast_2d(np.asarray(X, dtype=float))
    out = np.full((3, len(X)), np.inf)
    finite = np.all(np.isfinite(X), axis=1)
    stable = finite & (is_stable(inst, np.where(finite[:, None], X, 0.0)) if stable is None else np.asarray(stable, bool))
    if stable.any():
        Xs = np.ascontiguousarray(X[stable])
        den, num, _ = plant_polynomials(inst)
        w, gr, gi = frequency_grid(inst)
        found = np.empty((3, len(Xs)))
        _pi_peaks_kernel(num.astype(complex), den.astype(complex), float(inst.delay), w, gr, gi, Xs, ZOOMS, REFINE_POINTS, found)
        limits = np.stack([np.ones(len(Xs)), np.zeros(len(Xs)), high_frequency_gain(kind, Xs)])
        out[:, stable] = np.maximum(found, limits)
    return dict(zip(PEAKS, out))
