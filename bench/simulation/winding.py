"""Stability of the delay path's PI recursion by the argument principle, for grids fine enough to defeat Schur-Cohn.

The delay path's PI closed loop (:func:`bench.simulation.engine.delay_loop_polynomials`) has the
characteristic polynomial ``P(z) = det(zI - Phi) [z^nd (z - 1) + H(z) q(z)]`` of degree
``N = m + nd + 1``, with ``H`` the first-order-hold plant and ``q(z) = kp (z - 1) + ki dt/2 (z + 1)``.
On a fine grid (``|lambda| dt`` small for a plant pole ``lambda``) ``m + 1`` of its roots crowd
within ``|lambda| dt`` of ``z = 1``, and the Schur-Cohn recursion on its coefficients, whose
reflection coefficients then approach 1 in modulus, loses the verdict: on ``ah-sotd:T=1``
with ``dt = 1e-4`` it called a loop with Ms = 1.54 unstable. This test never forms ``P``:

    Z(P) = m_s + nd + W(F),    F(z) = (z - 1) + H(z) q(z) z^-nd,

where ``Z(P)`` counts the roots inside the unit circle, ``m_s`` the eigenvalues of ``Phi``
inside it (of ``A`` in the open left half-plane) and ``W(F)`` the winding number of ``F`` along
the circle. The loop is stable when ``Z(P) = N``, that is ``W(F) = m - m_s + 1``. ``F`` is
evaluated in the shifted variable: ``z - 1 = expm1(j theta)`` and ``zI - Phi = (z - 1) I - (Phi - I)``
with ``Phi - I = A int_0^dt expm(A s) ds`` from one ``expm``, so nothing cancels near ``z = 1``.
The winding is the sum of the phase steps of ``F`` over ``theta`` in [0, pi] (``F`` is real at both
ends and ``F(conj z) = conj F(z)``), on a grid that resolves ``z^-nd`` and the scale
``|lambda| dt`` near ``theta = 0`` and the neighbourhood of each plant pole's angle at the pole's
distance from the circle, refined wherever ``F`` changes by more than half its size between two points.
The PID recursion (:func:`bench.simulation.pid.delay_pid_stable`) is judged alike, its filter's
``(z - phi)`` in both the denominator and ``q`` (:func:`_phase_steps`).
"""

from __future__ import annotations

import functools

import numpy as np
import scipy.linalg

from bench.model.sizes import check_memory

# a plant pole closer to z = 1 than this (|lambda| dt) crowds the roots near 1: Schur-Cohn's coefficients lose them
CLUSTER = 1e-3
REFINEMENTS = 30
CHUNK_BYTES = 64 * 2**20  # the candidates whose F is held at once fit in this, with its temporaries (8 per candidate)
ROW_BYTES = 8 * 16  # per candidate and grid point: F and its temporaries, complex


def point_bytes(m: int) -> int:
    """Bytes per grid point of the plant part and its solve for an m-state plant (complex)."""
    return 16 * (m * m + 2 * m + 4) + ROW_BYTES


POINTS_PER_TURN = 16  # of z^-nd over the circle
NEAR_ONE_POINTS = 400  # log-spaced points between the smallest scale near theta = 0 and the uniform grid
POLE_OFFSETS = np.geomspace(1e-2, 1e3, 60)  # around a plant pole's angle, in units of its distance from the circle
# an interval over which F changes by more than this part of its smaller end value is refined: over a smaller
# change the path between the samples cannot pass round the origin unseen
MAX_CHANGE = 0.5


@functools.lru_cache(maxsize=64)
def _poles(key) -> np.ndarray:
    """The poles (eigenvalues of ``A``) of the plant ``key``."""
    from bench.simulation.engine import from_key

    poles = np.linalg.eigvals(from_key(key)[0])
    poles.flags.writeable = False
    return poles


@functools.lru_cache(maxsize=256)
def clustered(key, dt: float) -> bool:
    """Whether ``dt`` is fine enough against the poles of the plant ``key`` (:func:`~bench.simulation.engine.plant_key`)
    that Schur-Cohn's coefficients cannot be trusted, and the argument principle applies (no pole on the
    imaginary axis, so ``Phi`` has none on the circle). No instance of the built-in plants is: the nearest,
    ``ah-fotd:T=10`` and ``ah-sotd:T=10`` on their own grid, have ``|lambda| dt`` = 4.6e-3 at the least."""
    poles = _poles(key)
    return bool(np.min(np.abs(poles)) * dt < CLUSTER and np.all(np.abs(poles.real) * dt > 1e-12))


@functools.lru_cache(maxsize=64)
def _shifted(key, dt: float):
    """``(Phi - I, Gamma0 - Gamma1, Gamma1, c, m_s)`` of the first-order hold (``c`` the output row, ``m_s`` the poles
    inside the circle), ``Phi - I`` without cancellation."""
    from bench.simulation.engine import foh, from_key

    A, B, C = from_key(key)
    m = len(A)
    M = np.zeros((2 * m, 2 * m))
    M[:m, :m] = A * dt
    M[:m, m:] = np.eye(m) * dt
    shift = A @ scipy.linalg.expm(M)[:m, m:]  # Phi - I = A int_0^dt expm(A s) ds
    _, G0, G1 = foh(A, B, dt)
    inside = int(np.sum(_poles(key).real < 0))
    return shift, G0 - G1, G1, C[0].copy(), inside


def _plant_part(key, dt: float, nd: int, theta: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(z - 1, z + 1, H(z) z^-nd)`` at ``z = exp(j theta)``."""
    shift, g_const, g_lin, c, _ = _shifted(key, dt)
    m = len(shift)
    zm1 = np.expm1(1j * theta)
    z = zm1 + 1.0
    lhs = zm1[:, None, None] * np.eye(m) - shift  # zI - Phi
    rhs = g_const[None, :] + g_lin[None, :] * z[:, None]
    x = np.linalg.solve(lhs, rhs[:, :, None])[:, :, 0]
    return zm1, z + 1.0, (x @ c) * np.exp(-1j * nd * theta)


def _phase_steps(rows: np.ndarray, dt: float, zm1, zp1, g) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Phase steps of each candidate's ``F`` between consecutive grid points, the steps too coarse to trust
    (:data:`MAX_CHANGE`), whether ``F`` is non-finite or vanishes on the grid, and the winding ``F`` has when the loop
    is stable, less ``m - m_s``.

    ``rows`` are ``(kp, ki, kd, tf)``; ``kd = 0``: the PI recursion, ``F = (z - 1) + H q z^-nd``
    (``q = kp (z - 1) + ki dt/2 (z + 1)``); else the PID recursion's, ``(z - 1)(z - phi)`` and
    ``q = kp (z - 1)(z - phi) + ki dt/2 (z + 1)(z - phi) + kd/tf (1 - beta) (z - 1)^2`` (the filter
    ``phi = exp(-dt/tf)``, ``z - phi`` as ``(z - 1) + (1 - phi)``). With ``ki = 0`` the root at ``z = 1``
    is the integrator's, unobservable: ``F / (z - 1)`` is wound instead.
    """
    kp, ki, kd, tf = (rows[:, j][:, None] for j in range(4))
    derivative = kd != 0.0
    with np.errstate(divide="ignore", invalid="ignore"):
        h = np.where(derivative, dt / np.where(derivative, tf, 1.0), 1.0)
        lag = np.where(derivative, zm1[None, :] - np.expm1(-h), 1.0)  # z - phi, or 1 without a derivative
        kd1 = np.where(derivative, kd / np.where(derivative, tf, 1.0) * (-np.expm1(-h) / h), 0.0)  # kd/tf (1 - beta)
    gz = g[None, :]
    proportional = gz * (kp * lag + kd1 * zm1[None, :])  # H z^-nd (q without its integral term) / (z - 1)
    F = np.where(ki == 0.0, lag + proportional, zm1[None, :] * (lag + proportional) + gz * (0.5 * dt) * ki * zp1[None, :] * lag)
    bad = ~np.all(np.isfinite(F) & (np.abs(F) > 0.0), axis=1)
    extra = np.where(ki[:, 0] == 0.0, 0, 1) + derivative[:, 0].astype(int)
    with np.errstate(invalid="ignore", divide="ignore"):
        ratio = F[:, 1:] / F[:, :-1]
        size = np.abs(F)
        rough = ~(np.abs(np.diff(F, axis=1)) <= MAX_CHANGE * np.minimum(size[:, 1:], size[:, :-1]))
        return np.angle(ratio), rough, bad, extra


@functools.lru_cache(maxsize=4)
def _base_grid(key, dt: float, nd: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """``(theta, z - 1, z + 1, H z^-nd)`` on the starting grid: uniform at POINTS_PER_TURN per turn of ``z^-nd``,
    and log-spaced from a thousandth of the slowest ``|lambda| dt`` (``F``'s finest feature near ``theta = 0``)."""
    poles = _poles(key) * dt
    uniform = np.linspace(0.0, np.pi, POINTS_PER_TURN * max(nd, 1) + 64)
    # the eigenvalues of Phi - I are expm1(lambda dt)
    near = np.geomspace(1e-3 * np.abs(np.expm1(poles)).min(), uniform[1], NEAR_ONE_POINTS)
    # around each plant pole's angle, points at its distance from the circle: a lightly damped mode, narrower than
    # the uniform spacing, would otherwise wind F between two points unseen
    angle = np.abs(np.angle(np.exp(1j * poles.imag)))  # folded into [0, pi]
    width = np.maximum(-np.expm1(poles.real), 1e-300)
    offsets = np.concatenate([-POLE_OFFSETS[::-1], [0.0], POLE_OFFSETS])
    around = (angle[:, None] + width[:, None] * offsets[None, :]).ravel()
    theta = np.unique(np.clip(np.concatenate([uniform, near, around]), 0.0, np.pi))
    m = len(poles)
    check_memory("a winding grid", len(theta), "points", point_bytes(m), hint="use a coarser dt for this delay")
    zm1, zp1, g = _plant_part(key, dt, nd, theta)
    for a in (theta, zm1, zp1, g):
        a.flags.writeable = False
    return theta, zm1, zp1, g


def winding_stable(key, rows, dt: float, nd: int) -> np.ndarray:
    """True where the delay path's recursion of each feedback row ``(kp, ki, kd, tf)`` is stable (module doc)."""
    rows = np.atleast_2d(np.asarray(rows, dtype=float))
    shift, _, _, _, inside = _shifted(key, dt)
    m = len(shift)
    out = np.zeros(len(rows), dtype=bool)
    base = _base_grid(key, float(dt), int(nd))
    chunk = int(max(1, min(len(rows), CHUNK_BYTES // (ROW_BYTES * len(base[0])))))
    for start in range(0, len(rows), chunk):
        todo = np.arange(start, min(start + chunk, len(rows)))
        theta, zm1, zp1, g = base
        for _ in range(REFINEMENTS):
            steps, rough, bad, extra = _phase_steps(rows[todo], dt, zm1, zp1, g)
            settled = ~rough.any(axis=1) | bad  # a row with a non-finite or vanishing F: not stable
            turns = np.rint(np.nansum(steps, axis=1) / np.pi)
            out[todo[settled]] = ~bad[settled] & (turns[settled] == m - inside + extra[settled])
            todo = todo[~settled]
            if not len(todo):
                break
            tight = rough[~settled].any(axis=0)  # intervals an unsettled row steps through too fast: halved
            mid = 0.5 * (theta[:-1][tight] + theta[1:][tight])
            order = np.argsort(np.concatenate([theta, mid]), kind="stable")
            theta = np.concatenate([theta, mid])[order]
            zm1, zp1, g = (np.concatenate([old, new])[order] for old, new in zip((zm1, zp1, g), _plant_part(key, dt, nd, mid)))
        # a row unresolved after every refinement has a root on the circle to double precision: not stable
    return out
