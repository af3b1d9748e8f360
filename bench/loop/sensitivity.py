"""Peak sensitivities of a batch of fixed controllers on an LTI plant: Ms, Mt and Mks.

A candidate is a feedback row ``(kp, ki, kd, tf)``, the controller
``C(s) = kp + ki/s + kd s/(tf s + 1)`` (:func:`feedback_rows`: a PI is the row
with ``kd = tf = 0``, a ``pid2`` its feedback part). With the loop
``L(jw) = C(jw) G(jw) e^(-jw delay)`` (the delay as an exact phase, never a
Padé approximation):

* ``Ms  = max |S|``,   ``S = 1/(1 + L)``      (robustness: 1/Ms is the distance of L to -1)
* ``Mt  = max |T|``,   ``T = L/(1 + L)``      (complementary sensitivity)
* ``Mks = max |C S|``                          (gain from measurement noise to the control signal)

The maxima are taken over a logarithmic grid of :data:`POINTS_PER_DECADE`
points per decade spanning the plant's corner frequencies, then refined around
each candidate's grid maximum on the exact response: :data:`REFINE_POINTS`
points across the bracket of the current maximum's neighbours (in log
frequency), which shrinks the bracket by 4 each time, until the bracket is
flat to :data:`ZOOM_TOLERANCE` (at most :data:`ZOOMS` times), so a peak much
sharper than the grid (a loop near its stability limit) is still resolved
while a broad one costs one or two zooms (after the first, the bracket's ends
and centre are the last zoom's top three points, not evaluated again). A last
evaluation at the vertex of the parabola through the top three points takes a
smooth peak to its maximum to high order (the flat bracket alone would leave
up to ``ZOOM_TOLERANCE``); every value kept is one the response takes, so the
peak is never overestimated.

A candidate is followed past the grid while its loop gain is large, and a
derivative's beyond its filter corner ``1/tf`` (where ``|C|`` rises from about
``kp`` to ``kp + kd/tf``). With a delay, a derivative keeps ``|L|`` up where the
delay turns the phase faster than the grid resolves: ``|S|``, ``|T|`` and ``|C S|``
ripple, peaking where ``L`` passes the negative real axis. For such a
candidate the grid is scanned again in steps of :data:`PHASE_STEP` radians of
the delay's phase, from where the grid's steps exceed it until (past the
grid) the ripple's envelopes ``1/(1 - |L|)``, ``|L|/(1 - |L|)`` and
``max(|C|, |C(j inf)|)/(1 - |L|)``, bounds whatever the phase, fall below the
maxima found. Those steps are even in ``w``; after :data:`RIPPLE_POINTS` of
them (``w = 400/delay``) the envelopes are followed on the grid's steps, and
one turn of the phase is scanned about each step where the ripple could top a
maximum (a filter corner near the ``tf`` floor puts ``|C S|``'s top there). The
scan samples each lobe up to a step from its top, so a lobe whose sample is
highest need not be the highest lobe; but a lobe's top is close to ``1/|1 - |L||``
times ``1``, ``|L|`` or ``|C|`` there (:func:`_lobe_bounds`). Of each peak, the
scan's :data:`RIPPLE_LOBES` lobes of highest bound are kept, and every one
whose bound exceeds the maximum so far is zoomed, highest first (a lobe on
which ``|L|`` crosses 1 has no bound, and is zoomed). A derivative's peaks are
also zoomed at the other two's maxima: its ``|C S|`` has a plateau near
``|C(j inf)|``, and with a delay its ``|S|`` a ripple, either of which can top a
sharp crossover peak on the grid. A PI's loop gain falls with the plant's at
high frequency: its peaks keep the plant's grid and one zoom each.

The ripple scan's limits: it ends where the envelopes are within
:data:`RIPPLE_TOLERANCE` of the maxima (squared), so a peak can be up to about
half that low; and the turns past the even steps are a grid step apart, so a
top between two turns is found a little low (Mks 4e-7 to 6e-6 low on four PIDF
rows of ``ah-fotd:T=1`` with ``tf`` 5e-4 to 0.014, at worst 4e-6 on 260 stable
rows of the default box, half of them near the ``tf`` floor, on
``ah-fotd:T=1``, ``ah-fotd:T=0.2`` and ``ah-sotd``; up to 0.14 % low when the
scan stopped at the even steps). Where ``|L|`` crosses 1 on many turns of the
delay's phase (a loop that passes close to -1 again and again), more than
:data:`RIPPLE_LOBES` lobes can compete, and at Ms above about 1e5 the
:data:`ZOOMS` zooms do not resolve a top (2.7 % low at Ms 790,000). Before the
lobes were kept, only the scan's highest sample was zoomed: PIDF rows near the
``tf`` floor on ``ah-fotd:T=1`` came out with Mks 0.1-0.8 % low at Ms 4.8-10.5,
and 30-95 % low near the stability limit (Ms 94-433,000).

The supremum over all frequencies also counts the limits: ``w -> inf``
(``|S| -> 1``, ``|T| -> 0``, ``|C S| -> |C(j inf)| = |kp + kd/tf|``, for a PI
``|kp|``) and ``w -> 0`` (with integral action ``|T| -> 1`` and ``|C S| ->
1/|P(0)|``), the latter in closed form (:func:`_low_limit`; probed far below the
grid only for a plant with a zero at the origin, or a loop without integral
or proportional action on an integrating plant). A closed loop that is unstable has no finite peak: all
three are ``inf``. Stability is the engine's verdict on the path it simulates
the family on (for a PI Routh-Hurwitz, or Schur-Cohn on the delay path; for
``pidf`` and ``pid2`` the PID path's, :func:`bench.simulation.pid.loop_stable`,
which needs ``tf > 0``), so it matches the simulation's ``stable`` flag.

Everything is batched over candidates, and over plants (:func:`peaks_each`:
the K instances of a robust problem): each plant's response is computed once
on its grid and cached, then one numba call runs the grid and the zooms of
every candidate on every plant; the delay's phase is ``cos - j sin`` of ``w delay`` (no complex exponential).
"""

from __future__ import annotations

import functools
import math
from collections.abc import Sequence

import numpy as np
from numba import njit

from bench.model.contracts import LTIInstance, PlantInstance, delay_in_samples
from bench.model.controllers import PID_FAMILIES

PEAKS = ("Ms", "Mt", "Mks")
POINTS_PER_DECADE = 40
DECADES_BELOW = 1.5  # below the slowest corner frequency of the plant
DECADES_ABOVE = 1.5  # above the fastest one
DELAY_PHASE_LIMIT = 100.0  # with a delay, no grid point beyond w = 100/delay unless |L| is still large there
REFINE_POINTS = 9
ZOOMS = 8  # at most; each zoom shrinks the bracket by 4
ZOOM_TOLERANCE = 1e-4  # stop zooming when the bracket around the peak is this flat (relative, squared magnitude)
LOW_PROBE = 1e-6  # the w -> 0 limit, where it has no closed form, is evaluated at this fraction of the grid's lowest frequency
# a plant polynomial's constant term below this share of its largest coefficient is a root at s = 0 (rounding of np.poly)
ORIGIN_ROOT = 1e-12
CONTINUATION_GAIN = 0.05  # follow a candidate past the grid while |L| is above this
CONTINUATION_POINTS = 400  # at most this many grid steps (10 decades)
LOCAL_PEAKS = 4  # the grid's highest local maxima of each peak that are zoomed, besides the overall maximum,
# ... when their squared magnitude's height above its high-frequency limit (1, 0, |C(j inf)|^2) is at least this
# fraction of the maximum's
LOCAL_PEAK_FRACTION = 0.25
FILTER_DECADES = 1.5  # and a derivative's at least this far above its filter corner 1/tf
PHASE_STEP = 0.1  # radians of the delay's phase between the points of a derivative's ripple scan
RIPPLE_POINTS = 4000  # at most this many points in a ripple scan's even steps (to w = 400/delay), then the grid's steps
TURN_POINTS = math.ceil(2.0 * math.pi / PHASE_STEP) + 3  # a turn of the delay's phase and a step either side
RIPPLE_TOLERANCE = 1e-3  # the scan ends when the envelopes exceed the maxima by less than this (relative, squared)
RIPPLE_LOBES = 16  # the ripple scan's lobes of each peak with the highest bounds, the candidates for a zoom
# the families with fixed linear feedback C(s) = kp + ki/s + kd s/(tf s + 1)
FIXED_FAMILIES = ("pi", *PID_FAMILIES)


@functools.lru_cache(maxsize=256)
def _plant_polynomials(key) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(den, num, corners)`` of the rational part of the plant ``key`` (a ``plant_key``); corners are its
    nonzero pole magnitudes."""
    from bench.simulation.engine import from_key, transfer_polynomials

    A, B, C = from_key(key)
    den, num = transfer_polynomials(A, B, C)
    poles = np.abs(np.linalg.eigvals(A))
    return den, num, poles[poles > 0]


def feedback_rows(X, kind: str = "pi") -> np.ndarray:
    """The ``(kp, ki, kd, tf)`` feedback rows of candidates ``X`` of the fixed family ``kind``.

    A PI is the row with ``kd = tf = 0``, a ``pidf`` its own row, a ``pid2`` its
    first four values (the setpoint weights ``b, c`` are outside the loop).

    >>> feedback_rows([[1.0, 0.5]]).tolist(), feedback_rows([[1.0, 0.5, 0.2, 0.1, 0.7, 0.0]], "pid2").tolist()
    ([[1.0, 0.5, 0.0, 0.0]], [[1.0, 0.5, 0.2, 0.1]])
    """
    X = np.atleast_2d(np.asarray(X, dtype=float))
    if kind == "pi":
        return np.column_stack([X[:, :2], np.zeros((len(X), 2))])
    if kind in PID_FAMILIES:
        return X[:, :4].copy()
    raise ValueError(f"{kind!r} is not a fixed linear controller ({', '.join(FIXED_FAMILIES)}): no feedback rows")


def _as_feedback(P) -> np.ndarray:
    """``P`` as ``(n, 4)`` feedback rows; ``(kp, ki)`` rows are a PI's."""
    P = np.atleast_2d(np.asarray(P, dtype=float))
    if P.ndim != 2 or P.shape[1] not in (2, 4):
        raise ValueError(f"feedback rows are (kp, ki, kd, tf) or a PI's (kp, ki), got shape {P.shape}")
    return feedback_rows(P) if P.shape[1] == 2 else P


def is_stable(inst: LTIInstance, P, kind: str = "pi") -> np.ndarray:
    """The engine's stability verdict of each feedback row of the family ``kind`` (the same as the simulation's).

    A PID family's rows are judged on the PID path
    (:func:`bench.simulation.pid.loop_stable`); the rows of any other family
    are PIs (a scheduled PI's linearisation), judged on the fixed PI's exact or delay path.
    """
    P = _as_feedback(P)
    if kind in PID_FAMILIES:
        from bench.simulation import pid

        return np.asarray(pid.loop_stable(inst, np.ascontiguousarray(P), inst.dt), dtype=bool)
    if np.any(P[:, 2] != 0.0):
        raise ValueError(f"a {kind} candidate has no derivative term, got kd = {P[P[:, 2] != 0.0, 2][0]:g}")
    from bench.simulation import engine

    kp, ki = np.ascontiguousarray(P[:, 0]), np.ascontiguousarray(P[:, 1])
    if inst.delay == 0:
        return engine.closed_loop_stable(inst.A, inst.B, inst.C, kp, ki)
    nd = delay_in_samples(inst.delay, inst.dt)
    return engine.delay_loop_stable(inst.A, inst.B, inst.C, kp, ki, inst.dt, nd)


def stability_verdict(inst: LTIInstance, P, kind: str = "pi", stable=None) -> np.ndarray:
    """Which feedback rows ``P`` close a stable loop: ``stable`` (a verdict the caller has already, e.g. from a
    simulation) or :func:`is_stable`'s, and False wherever a row is not finite."""
    P = _as_feedback(P)
    finite = np.all(np.isfinite(P), axis=1)
    if stable is not None and np.shape(stable) != (len(P),):
        raise ValueError(f"a stability verdict has one entry per row: {len(P)} rows, verdict of shape {np.shape(stable)}")
    if stable is None:
        stable = np.zeros(len(P), dtype=bool)
        if finite.any():
            stable[finite] = is_stable(inst, P[finite], kind)
    return finite & np.asarray(stable, dtype=bool)


@functools.lru_cache(maxsize=256)
def _frequency_grid(key, delay: float, time_scale: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(w, Re G, Im G)`` on the logarithmic grid of the plant ``key`` with ``delay``.

    The grid depends on the plant only, so a candidate's peaks never depend on
    the batch it is evaluated in. It spans the plant's corner frequencies with
    :data:`DECADES_BELOW` and :data:`DECADES_ABOVE` of margin (with a delay, at
    most up to ``DELAY_PHASE_LIMIT / delay``); a candidate whose loop gain is
    still large at the top is followed further by the kernel.
    """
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
def _loop_point(kp, ki, kd, tf, w, gr, gi):
    """``|S|^2, |T|^2, |C S|^2`` of ``C = kp + ki/s + kd s/(tf s + 1)`` at ``w`` where the plant response is ``gr + j gi``."""
    cr, ci = kp, -ki / w
    if kd != 0.0:  # kd jw/(tf jw + 1) = d (tf w^2 + j w) with d = kd/(1 + (tf w)^2); a PI pays nothing for it
        d = kd / (1.0 + (tf * w) * (tf * w))
        cr, ci = cr + d * tf * w * w, ci + d * w
    lr, li = cr * gr - ci * gi, cr * gi + ci * gr
    inv = 1.0 / ((1.0 + lr) * (1.0 + lr) + li * li)
    return inv, (lr * lr + li * li) * inv, (cr * cr + ci * ci) * inv


@njit(cache=True)
def _at_origin(poly) -> bool:
    """Whether the polynomial ``poly`` (highest power first) has a root at s = 0, up to the rounding of np.poly."""
    largest = 0.0
    for c in poly:
        largest = max(largest, abs(c))
    return abs(poly[-1]) <= ORIGIN_ROOT * largest


@njit(cache=True)
def _low_limit(num, den, delay, zero_at_origin, pole_at_origin, kp, ki, kd, tf, probe):
    """``|S|^2, |T|^2, |C S|^2`` in the limit ``w -> 0``: exact where the loop gain grows without bound there (integral
    action, or an integrating plant under a proportional gain: S -> 0, T -> 1, C S -> 1/P(0), 0 for an integrating
    plant) or a proportional loop has a finite, non-zero plant gain; else at the frequency ``probe``.
    ``zero_at_origin``, ``pole_at_origin``: :func:`_at_origin` of ``num`` and ``den``, once per plant."""
    n0, d0 = num[-1].real, den[-1].real  # real coefficients, whatever the array's type
    if not zero_at_origin:
        if ki != 0.0 or (pole_at_origin and kp != 0.0):
            return 0.0, 1.0, 0.0 if pole_at_origin else (d0 / n0) * (d0 / n0)
        if not pole_at_origin:
            loop = kp * n0 / d0
            if 1.0 + loop != 0.0:
                inv = 1.0 / ((1.0 + loop) * (1.0 + loop))
                return inv, loop * loop * inv, kp * kp * inv
    wr, wi = _plant_point(num, den, delay, probe)
    return _loop_point(kp, ki, kd, tf, probe, wr, wi)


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
def _keep(m, x, step, best, arg, span):
    """Keep the values ``m`` at ``log w = x`` where they exceed the maxima; ``step``: the spacing of the points there."""
    for q in range(3):
        if m[q] > best[q]:
            best[q], arg[q], span[q] = m[q], x, step


@njit(cache=True)
def _peaks_kernel(num, den, delay, w, gr, gi, P, todo, zooms, points, wanted, out):
    """Ms, Mt and Mks of the feedback rows ``P[todo]`` on one plant, into ``out``: the maxima of the squared
    magnitudes on the grid, its continuation, a ripple scan and the zooms, then their square roots, and at least
    the limits ``w -> inf`` (1, 0 and ``|C(j inf)|``).

    Only the peaks ``wanted`` (a mask over Ms, Mt, Mks) are zoomed and written; a peak's zooms start from the grid's
    maxima of all three, so a peak's value does not depend on which others are wanted.
    """
    nw = len(w)
    logw = np.log(w)
    h = logw[1] - logw[0]
    best = np.zeros(3)
    arg = np.zeros(3)
    span = np.zeros(3)
    zoom = np.empty(points)  # the zooms' workspace
    grid = np.empty((3, nw))  # one candidate's squared magnitudes on the grid
    local = np.empty(LOCAL_PEAKS, dtype=np.int64)
    lobes = np.empty((3, 3, RIPPLE_LOBES))  # per peak: the ripple scan's lobes (bound on the squared top, log w, spacing)
    n_lobes = np.zeros(3, dtype=np.int64)
    previous = np.empty((2, 3))  # the scan's last two points
    spacing = np.empty(3)  # where the later one lies, the step after it and the step before it
    zero_at_origin, pole_at_origin = _at_origin(num), _at_origin(den)
    for i in range(P.shape[0]):
        if not todo[i]:
            continue
        kp, ki, kd, tf = P[i, 0], P[i, 1], P[i, 2], P[i, 3]
        # the limit w -> 0 (T -> 1 with integral action): in closed form, or probed six decades below the grid
        best[:] = _low_limit(num, den, delay, zero_at_origin, pole_at_origin, kp, ki, kd, tf, w[0] * LOW_PROBE)
        arg[:] = logw[0]
        span[:] = h
        for k in range(nw):
            m = _loop_point(kp, ki, kd, tf, w[k], gr[k], gi[k])
            grid[0, k], grid[1, k], grid[2, k] = m
            _keep(m, logw[k], h, best, arg, span)
        # below the grid while |T| or |C S| still rise towards lower frequencies: a slow closed-loop pole (a
        # small ki) puts their peak below the plant's corners; a rise flatter than ZOOM_TOLERANCE is the approach
        # to the limit w -> 0, which the probe has
        rise = 1.0 + ZOOM_TOLERANCE
        x, rise_t, rise_ks = logw[0], grid[1, 0] > rise * grid[1, 1], grid[2, 0] > rise * grid[2, 1]
        previous_t, previous_ks = grid[1, 0], grid[2, 0]
        for _ in range(CONTINUATION_POINTS):
            if not (rise_t or rise_ks):
                break
            x -= h
            wr, wi = _plant_point(num, den, delay, np.exp(x))
            below = _loop_point(kp, ki, kd, tf, np.exp(x), wr, wi)
            _keep(below, x, h, best, arg, span)
            rise_t, rise_ks = rise_t and below[1] > rise * previous_t, rise_ks and below[2] > rise * previous_ks
            previous_t, previous_ks = below[1], below[2]
        # past the grid while the loop gain is still large (the crossover of a high-gain candidate), and a
        # derivative's past its filter corner, where |C| rises to its high-frequency gain
        reach = -math.inf if kd == 0.0 or tf <= 0.0 else FILTER_DECADES * math.log(10.0) - math.log(tf)
        x = logw[nw - 1]
        for _ in range(CONTINUATION_POINTS):
            loop = m[1] / m[0]  # |L|^2
            if loop < CONTINUATION_GAIN**2 and x >= reach:
                break
            x += h
            wr, wi = _plant_point(num, den, delay, np.exp(x))
            m = _loop_point(kp, ki, kd, tf, np.exp(x), wr, wi)
            _keep(m, x, h, best, arg, span)
        # |C(j inf)|^2, the limit of |C S|^2 at high frequency
        gain_inf = kp * kp if kd == 0.0 else ((kp + kd / tf) * (kp + kd / tf) if tf > 0.0 else math.inf)
        n_lobes[:] = 0
        if kd != 0.0 and tf > 0.0 and delay > 0.0:
            # the delay's ripple, resolved in steps of PHASE_STEP radians; past the grid, it ends where its
            # envelopes (bounds whatever the phase) fall below the maxima found and the limits. The even steps in w
            # end after RIPPLE_POINTS (w = 400/delay), but a filter corner near the tf floor can put the top of
            # |C S|'s ripple beyond: from there the envelopes are followed on the grid's steps, and one turn of the
            # delay's phase is scanned about each point `coarse` where the ripple could top a maximum (k: the points
            # since the scan last began, left: how many it has still, tail: the grid steps left)
            x = max(logw[0], math.log(PHASE_STEP / (delay * h)))
            spacing[0], spacing[1], spacing[2] = x, 0.0, 0.0
            k, left, coarse, tail = 0, RIPPLE_POINTS, x, CONTINUATION_POINTS
            while True:
                step = PHASE_STEP / (np.exp(x) * delay)
                wr, wi = _plant_point(num, den, delay, np.exp(x))
                m = _loop_point(kp, ki, kd, tf, np.exp(x), wr, wi)
                _keep(m, x, step, best, arg, span)
                bounded = False  # the lobe bounds about the previous point, once they are needed
                for q in range(3):  # the previous point, a local maximum of the scan: a lobe
                    if k >= 2 and previous[1, q] > previous[0, q] and previous[1, q] >= m[q]:
                        if not bounded:
                            bounds, bounded = _lobe_bounds(previous, m), True
                        half = max(spacing[1], spacing[2])
                        n_lobes[q] = _keep_lobe(lobes[q], n_lobes[q], bounds[q], spacing[0], half)
                for q in range(3):
                    previous[0, q], previous[1, q] = previous[1, q], m[q]
                spacing[0], spacing[1], spacing[2] = x, step, spacing[1]
                if x >= logw[nw - 1] and _envelopes_hold(m, best, gain_inf, RIPPLE_TOLERANCE):
                    break
                k, left = k + 1, left - 1
                if left > 0:
                    x += step
                    continue
                if tail == CONTINUATION_POINTS:  # the even steps are spent
                    coarse = x
                coarse, tail = _next_turn(num, den, delay, kp, ki, kd, tf, coarse, h, tail, best, gain_inf)
                if tail < 0:
                    break
                x = coarse - (TURN_POINTS // 2) * PHASE_STEP / (np.exp(coarse) * delay)
                k, left = 0, TURN_POINTS
        # a derivative's peaks are also zoomed at the other two's frequencies: its |C S| has a plateau at |C(j inf)|,
        # and with a delay its |S| a ripple, either of which can top a sharp crossover peak on the grid
        centres = 3 if kd != 0.0 else 1
        for q in range(3):
            if not wanted[q]:
                continue
            for c in range(centres):
                p = (q + c) % 3
                best[q] = max(best[q], _zoom(num, den, delay, kp, ki, kd, tf, q, arg[p], span[p], zooms, points, zoom))
            # a sharp peak (a resonance, or the Nyquist curve passing fast near -1) can lie between grid points
            # below a broader one that tops the grid: the grid's other high local maxima are zoomed too
            # (by their height above the high-frequency asymptote: |S| -> 1 and |C S| -> |C(j inf)| there, and a
            # delay's ripple about them is no peak)
            floor = 1.0 if q == 0 else (0.0 if q == 1 else gain_inf)
            for j in range(_local_maxima(grid[q], local)):
                high = grid[q, local[j]] - floor >= LOCAL_PEAK_FRACTION * (best[q] - floor) and floor < math.inf
                if logw[local[j]] != arg[q] and high:
                    best[q] = max(best[q], _zoom(num, den, delay, kp, ki, kd, tf, q, logw[local[j]], h, zooms, points, zoom))
            # each lobe whose top could exceed the maximum so far (_lobe_bounds) is zoomed, the highest bound first
            for j in range(n_lobes[q]):
                bound, centre, half = lobes[q, 0, j], lobes[q, 1, j], lobes[q, 2, j]
                if centre != arg[q] and bound >= best[q]:
                    best[q] = max(best[q], _zoom(num, den, delay, kp, ki, kd, tf, q, centre, half, zooms, points, zoom))
            # the supremum includes the limit w -> inf: |S| -> 1, |T| -> 0, |C S| -> |C(j inf)|
            limit = 1.0 if q == 0 else (0.0 if q == 1 else high_frequency_limit(kp, kd, tf))
            peak = np.sqrt(best[q])
            out[q, i] = peak if peak > limit or math.isnan(peak) else limit  # np.maximum's: NaN stays NaN


@njit(cache=True)
def high_frequency_limit(kp, kd, tf):
    """``|C(j inf)|`` of one feedback row: ``|kp + kd/tf|``, ``|kp|`` without a derivative, ``inf`` at ``tf = 0``."""
    if kd == 0.0:
        return abs(kp)
    return abs(kp + kd / tf) if tf != 0.0 else math.inf


@njit(cache=True)
def _peaks_instances_kernel(num, n_num, den, n_den, delay, w, gr, gi, n_w, P, todo, zooms, points, wanted, out):
    """:func:`_peaks_kernel` on each of K plants: row k of the packed plant arrays is plant k's (its first
    ``n_num[k]``, ``n_den[k]``, ``n_w[k]`` entries), ``todo[k]`` its rows to do and ``out[k]`` its (3, n) peaks."""
    for k in range(len(delay)):
        m = n_w[k]
        _peaks_kernel(num[k, : n_num[k]], den[k, : n_den[k]], delay[k], w[k, :m], gr[k, :m], gi[k, :m], P, todo[k],
                      zooms, points, wanted, out[k])  # fmt: skip


@njit(cache=True)
def _next_turn(num, den, delay, kp, ki, kd, tf, x, h, left, best, gain_inf):
    """From ``log w = x`` on in steps of ``h`` (at most ``left`` of them) to the next point where the ripple about it
    could top a maximum (:func:`_envelopes_hold` with ``|C|`` itself, no tolerance); returns it and the steps left,
    or -1 for the steps left once the envelopes bound every higher frequency, or the steps run out."""
    while left > 0:
        x, left = x + h, left - 1
        wr, wi = _plant_point(num, den, delay, np.exp(x))
        m = _loop_point(kp, ki, kd, tf, np.exp(x), wr, wi)
        if _envelopes_hold(m, best, gain_inf, RIPPLE_TOLERANCE):
            return x, -1
        if not _envelopes_hold(m, best, 0.0, 0.0):
            return x, left
    return x, -1


@njit(cache=True)
def _envelopes_hold(m, best, gain_inf, tolerance):
    """Whether, at a point of a ripple scan with the squared peaks ``m``, the ripple's envelopes (bounds whatever
    the phase: ``1/(1 - |L|)``, ``|L|/(1 - |L|)``, ``max(|C|, |C(j inf)|)/(1 - |L|)``, ``gain_inf`` the squared
    ``|C(j inf)|``, or 0 for the ripple about this point alone) are within ``tolerance`` (relative) of the maxima
    ``best`` and the limits."""
    loop = m[1] / m[0]  # |L|^2
    if loop >= 1.0:
        return False
    ripple = 1.0 / ((1.0 - math.sqrt(loop)) * (1.0 - math.sqrt(loop)))
    above = 1.0 + tolerance
    envelope_s = ripple <= above * max(best[0], 1.0)
    envelope_t = loop * ripple <= above * best[1]
    return envelope_s and envelope_t and max(m[2] / m[0], gain_inf) * ripple <= above * max(best[2], gain_inf)


@njit(cache=True)
def _lobe_bounds(previous, m):
    """Bounds on the squared (|S|, |T|, |C S|) over a lobe of the ripple scan: ``(1, |L|^2, |C|^2) / d^2``.

    ``previous`` holds the squared peaks of the two points before ``m``; the lobe lies between the first and
    ``m``. Whatever the phase, ``|1 + L| >= |1 - |L||``, with equality where ``L`` crosses the negative real axis,
    which it does on each lobe: so ``d``, the least ``|1 - |L||`` of the three points (``|L|`` is taken monotonic
    across two steps), bounds the lobe's top closely, with the largest ``|L|^2`` and ``|C|^2`` of the three; where
    ``|L|`` crosses 1 between them (the lobes of a loop near its stability limit) there is no bound (inf).
    """
    d, loop, gain, last = math.inf, 0.0, 0.0, 1.0
    for j in range(3):
        s2, t2, ks2 = (previous[j, 0], previous[j, 1], previous[j, 2]) if j < 2 else (m[0], m[1], m[2])
        if s2 == 0.0:  # |L| beyond a double
            return math.inf, math.inf, math.inf
        rho = math.sqrt(t2 / s2)
        if j > 0 and (rho - 1.0) * (last - 1.0) <= 0.0:
            return math.inf, math.inf, math.inf
        d, loop, gain, last = min(d, abs(1.0 - rho)), max(loop, t2 / s2), max(gain, ks2 / s2), rho
    return 1.0 / (d * d), loop / (d * d), gain / (d * d)


@njit(cache=True)
def _keep_lobe(lobes, n, bound, x, half):
    """Insert the lobe ``(bound, x, half)`` into ``lobes`` (columns highest bound first, ``n`` of them filled, at
    most ``RIPPLE_LOBES``); returns how many are filled."""
    if n == lobes.shape[1]:
        if bound <= lobes[0, n - 1]:
            return n
    else:
        n += 1
    j = n - 1  # the lower ones move down, the lowest drops out when the list is full
    while j > 0 and lobes[0, j - 1] < bound:
        lobes[:, j] = lobes[:, j - 1]
        j -= 1
    lobes[0, j], lobes[1, j], lobes[2, j] = bound, x, half
    return n


@njit(cache=True)
def _local_maxima(values, local):
    """Fill ``local`` with the indices of the highest interior local maxima of ``values`` (a rise, then no rise),
    highest first; returns how many there are (at most ``len(local)``)."""
    n = 0
    for k in range(1, len(values) - 1):
        v = values[k]
        if not (v > values[k - 1] and v >= values[k + 1]):
            continue
        if n < len(local):
            n += 1
        elif v <= values[local[n - 1]]:
            continue
        j = n - 1  # insertion: the lower ones move down, the lowest drops out when the list is full
        while j > 0 and values[local[j - 1]] < v:
            local[j] = local[j - 1]
            j -= 1
        local[j] = k
    return n


@njit(cache=True)
def _zoom(num, den, delay, kp, ki, kd, tf, q, centre, half, zooms, points, zoom):
    """The largest squared magnitude ``q`` found zooming in from the bracket ``centre +- half`` (in log w)."""
    found = 0.0
    lo, hi = centre - half, centre + half
    at, step, top, left, right, jt = centre, half, 0.0, 0.0, 0.0, 0
    mid = (points - 1) // 2
    for z in range(zooms):
        step = (hi - lo) / (points - 1)
        # after the first zoom the bracket's ends and centre are the last zoom's top three points
        known_left, known_right = z > 0 and jt > 0, z > 0 and jt < points - 1
        previous, at, top, jt = top, centre, -1.0, 0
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
                zoom[j] = _loop_point(kp, ki, kd, tf, np.exp(x), wr, wi)[q]
            if zoom[j] > top:
                top, at, jt = zoom[j], x, j
        found = max(found, top)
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
        found = max(found, _loop_point(kp, ki, kd, tf, np.exp(x), wr, wi)[q])
    return found


def peaks(inst: PlantInstance, P, kind: str = "pi", *, stable: np.ndarray | None = None,
          names=PEAKS) -> dict[str, np.ndarray]:  # fmt: skip
    """The peaks ``names`` (default Ms, Mt and Mks) of every feedback row of ``P`` on the LTI plant ``inst`` (``inf`` where unstable).

    ``P`` holds ``(kp, ki, kd, tf)`` rows (:func:`feedback_rows`), or a PI's
    ``(kp, ki)``; ``kind`` is the family they come from, whose simulation path
    gives the stability verdict (:func:`is_stable`). ``stable`` is that verdict
    when the caller has it already (a simulation of the same candidates); by
    default it is computed here. A peak costs its own zooms, so a caller that
    needs Ms alone asks for it alone; the values do not depend on ``names``.

    Examples
    --------
    >>> from bench.model.registry import make_plant
    >>> p = peaks(make_plant("ah-lag:n=3").instance(), [[1.14, 0.454]])  # 1/(s+1)^3, MATLAB's pidtune PI
    >>> round(float(p["Ms"][0]), 3), round(float(p["Mt"][0]), 3), round(float(p["Mks"][0]), 3)
    (1.629, 1.021, 2.034)
    """
    return peaks_each([inst], P, kind, stable=[stable], names=names)[0]


def peaks_each(insts: Sequence[PlantInstance], P, kind: str = "pi", *, stable: Sequence | None = None,
               names=PEAKS) -> list[dict[str, np.ndarray]]:  # fmt: skip
    """:func:`peaks` of the same feedback rows ``P`` on each of the LTI plants ``insts``, in one kernel call.

    ``stable``: for each plant its stability verdict of the rows, or None to
    compute it (:func:`stability_verdict`); each plant's values are those
    :func:`peaks` gives on it alone, bit for bit.
    """
    models: list[LTIInstance] = []
    for inst in insts:
        if not isinstance(inst, LTIInstance):
            raise ValueError(f"{inst.spec} is nonlinear: peak sensitivities need an LTI plant")
        models.append(inst)
    names = (names,) if isinstance(names, str) else tuple(names)
    unknown = [n for n in names if n not in PEAKS]
    if unknown:
        raise ValueError(f"unknown peak {unknown[0]!r}; valid: {', '.join(PEAKS)}")
    wanted = np.array([n in names for n in PEAKS])
    P = np.array(_as_feedback(P), dtype=float, order="C")  # a writable C array: one type for numba
    verdicts = [None] * len(models) if stable is None else list(stable)
    if len(verdicts) != len(models):
        raise ValueError(f"{len(verdicts)} stability verdicts for {len(models)} plants")
    todo = np.zeros((len(models), len(P)), dtype=bool)
    for k, (model, verdict) in enumerate(zip(models, verdicts)):
        todo[k] = stability_verdict(model, P, kind, verdict)
    out = np.full((len(models), 3, len(P)), np.inf)
    if todo.any():
        num, n_num, den, n_den, delay, w, gr, gi, n_w = _packed_responses(tuple(_response_key(m) for m in models))
        _peaks_instances_kernel(num, n_num, den, n_den, delay, w, gr, gi, n_w, P, todo, ZOOMS, REFINE_POINTS, wanted, out)
    return [{name: row for name, row in zip(PEAKS, found) if name in names} for found in out]


def _response_key(inst: LTIInstance) -> tuple:
    from bench.simulation.engine import plant_key

    return plant_key(inst.A, inst.B, inst.C), float(inst.delay), float(inst.time_scale)


@functools.lru_cache(maxsize=256)
def _packed_responses(keys: tuple) -> tuple[np.ndarray, ...]:
    """The kernel's inputs for the plants ``keys`` (:func:`_response_key`), packed row by row and zero-padded:
    ``(num, n_num, den, n_den, delay, w, gr, gi, n_w)``."""
    polynomials = [_plant_polynomials(key)[:2] for key, _, _ in keys]
    grids = [_frequency_grid(*key) for key in keys]

    def pack(rows, dtype):
        packed = np.zeros((len(rows), max(len(r) for r in rows)), dtype=dtype)
        for k, r in enumerate(rows):
            packed[k, : len(r)] = r
        return packed, np.array([len(r) for r in rows], dtype=np.int64)

    num, n_num = pack([n for _, n in polynomials], complex)
    den, n_den = pack([d for d, _ in polynomials], complex)
    delay = np.array([d for _, d, _ in keys], dtype=float)
    (w, n_w), (gr, _), (gi, _) = (pack([g[j] for g in grids], float) for j in range(3))
    packed = num, n_num, den, n_den, delay, w, gr, gi, n_w
    for a in packed:
        a.flags.writeable = False  # shared by every call on these plants
    return packed
