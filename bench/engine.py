"""Closed-loop simulation engine, batched over candidates (the hot path).

Two kernels serve every LTI plant:

* **exact** -- a fixed-gain PI around a delay-free LTI plant with no actuator
  limit. The closed loop is LTI; a step input is piecewise constant, so the ZOH
  discretisation ``expm([[Acl, b], [0, 0]] dt)`` of the augmented closed loop is
  exact at the samples. One ``expm`` per candidate (batched in scipy), then a
  numba recursion.
* **delay** -- a fixed-gain PI around an LTI plant with an input delay, no
  limit: the continuous PI, approximated to second order in dt. The delayed
  control signal is a whole-sample ring buffer (dt must divide the delay) and
  enters the plant through a first-order hold (linear interpolation between
  samples, which are all known because the delay is at least one sample); the
  integral of the error is trapezoidal. A digital PI with a ZOH lags the
  continuous one by dt/2, an O(dt) error; this path is O(dt^2), so a modest dt
  (delay/20) meets 0.5 % on the integrals. Stability is exact for this
  recursion: the Schur-Cohn test on its characteristic polynomial.
* **sampled** -- a digital (gain-scheduled) PI around a ZOH-discretised plant,
  exact input delay as a whole-sample ring buffer, actuator limit with
  conditional-integration anti-windup. The fuzzy PI and every loop with a
  limit run here.

Nonlinear plants bring their own ``simulate`` (same signature as
:func:`simulate_sampled`), built from the helpers below.

The kernels accumulate the four integrals (trapezoid on the sample grid) while
they run, so a cost evaluation stores no trajectory. A loop that is unstable
(exact kernel: closed-loop eigenvalues; delay kernel: Schur-Cohn; sampled
kernel: divergence, or an error envelope that still grows over the last tenth
of the window) gets
``stable = False`` and infinite integrals, never NaN.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import scipy.linalg
from numba import njit

from bench.contracts import CONTROLLER_PARAMS, GainSchedule, PlantInstance, delay_in_samples

INTEGRALS = ("ISE", "IAE", "ITAE", "ITSE")
# scenario -> (reference step r, step disturbance d at the plant input)
SCENARIOS = {"servo": (1.0, 0.0), "load": (0.0, 1.0)}
# |y| beyond this multiple of the input amplitude counts as divergence
DIVERGENCE = 1e6
# the still-growing test ignores envelopes below this fraction of the input amplitude
SETTLED_BAND = 0.05


@dataclass
class Simulation:
    """A batch of closed-loop responses.

    Attributes
    ----------
    t : ndarray, shape (N,)
    integrals : ndarray, shape (n, 4)
        ISE, IAE, ITAE, ITSE per candidate (``inf`` where unstable).
    stable : ndarray of bool, shape (n,)
    y, u : ndarray, shape (n, N), or None
        Output and controller output, when ``store=True``.
    r, d : float
        Reference step and input-disturbance step of the scenario.
    """

    t: np.ndarray
    integrals: np.ndarray
    stable: np.ndarray
    y: np.ndarray | None
    u: np.ndarray | None
    r: float
    d: float


def simulate(
    inst: PlantInstance,
    X: np.ndarray,
    *,
    controller: str = "pi",
    schedule: GainSchedule | None = None,
    horizon: float | None = None,
    dt: float | None = None,
    scenario: str = "servo",
    store: bool = False,
) -> Simulation:
    """Unit-step responses of ``len(X)`` closed loops in one call.

    Parameters
    ----------
    inst : PlantInstance
    X : array_like, shape (n, d)
        One row per candidate, laid out as ``CONTROLLER_PARAMS[controller]``
        (``(kp, ki)`` for ``"pi"``; ``(kp, ki, ke, kec)`` for ``"fuzzy-pi"``).
    controller : {"pi", "fuzzy-pi"}
    schedule : GainSchedule, optional
        Gain tables of a scheduled controller; default the paper's fuzzy rule base.
    horizon, dt : float, optional
        Window and sample time; default the instance's.
    scenario : {"servo", "load"}
        Unit reference step, or unit load step at the plant input with zero reference.
    store : bool
        Keep the trajectories ``y`` and ``u`` (needed for step metrics).

    Examples
    --------
    >>> from bench.registry import make_plant
    >>> inst = make_plant("stepper").instance()
    >>> sim = simulate(inst, [[20.0, 40.0]])
    >>> bool(sim.stable[0]), round(float(sim.integrals[0, 1]), 4)  # IAE
    (True, 0.008)
    """
    horizon = inst.horizon if horizon is None else float(horizon)
    dt = inst.dt if dt is None else float(dt)
    if scenario not in SCENARIOS:
        raise ValueError(f"unknown scenario {scenario!r}; valid: {', '.join(SCENARIOS)}")
    names = CONTROLLER_PARAMS.get(controller)
    if names is None:
        raise ValueError(f"unknown controller {controller!r}; valid: {', '.join(CONTROLLER_PARAMS)}")
    X = np.atleast_2d(np.asarray(X, dtype=float))
    if X.ndim != 2 or X.shape[1] != len(names):
        raise ValueError(f"a {controller} controller takes rows of {len(names)} values {names}, got shape {X.shape}")
    if not (dt > 0 and horizon > dt and math.isfinite(horizon)):
        raise ValueError(f"need 0 < dt < horizon, got dt={dt}, horizon={horizon}")
    r, d = SCENARIOS[scenario]
    n_samples = int(round(horizon / dt)) + 1
    t = np.arange(n_samples) * dt
    if controller == "fuzzy-pi" and schedule is None:
        from bench.fuzzy import paper_schedule

        schedule = paper_schedule()
    if not inst.is_lti:
        return inst.nonlinear.simulate(X, schedule=schedule, n_samples=n_samples, dt=dt, r=r, d=d, store=store)
    if controller == "pi" and math.isinf(inst.u_limit):
        if inst.delay == 0:
            return simulate_exact(inst, X, n_samples=n_samples, dt=dt, r=r, d=d, store=store)
        return simulate_delay(inst, X, n_samples=n_samples, dt=dt, r=r, d=d, store=store)
    return simulate_sampled(inst, X, schedule=schedule, n_samples=n_samples, dt=dt, r=r, d=d, store=store)


def finite_rows(X: np.ndarray) -> np.ndarray:
    """Mask of candidates whose parameters are all finite (the others are unstable by definition)."""
    return np.all(np.isfinite(X), axis=1)


def _allocate(n: int, n_samples: int, store: bool):
    integrals = np.full((n, 4), np.inf)
    shape = (n, n_samples) if store else (1, 1)
    return integrals, np.full(shape, np.nan), np.full(shape, np.nan)


def _result(t, integrals, stable, Y, U, r, d, store) -> Simulation:
    if store:
        Y[~stable] = np.nan
        U[~stable] = np.nan
    return Simulation(t=t, integrals=integrals, stable=stable, y=Y if store else None, u=U if store else None, r=r, d=d)


# --------------------------------------------------------------------------- exact LTI


def closed_loop_matrices(A, B, C, kp, ki):
    """Batched closed-loop matrix of plant (A, B, C) with PI (kp, ki); state ``[x, integral of e]``.

    Returns ``Acl`` of shape (n, m+1, m+1).
    """
    m = A.shape[0]
    n = len(kp)
    Acl = np.zeros((n, m + 1, m + 1))
    Acl[:, :m, :m] = A[None] - kp[:, None, None] * (B @ C)[None]
    Acl[:, :m, m] = ki[:, None] * B[:, 0][None]
    Acl[:, m, :m] = -C[0][None]
    return Acl


def closed_loop_stable(A, B, C, kp, ki) -> np.ndarray:
    """True where the PI loop around (A, B, C) has all eigenvalues in the open left half-plane.

    With ``ki = 0`` the integrator state does not feed back (its zero eigenvalue
    is unobservable from y and u), so only the proportional loop is judged.
    """
    Acl = closed_loop_matrices(A, B, C, kp, ki)
    Acl[ki == 0, -1, -1] = -1.0
    return np.max(np.linalg.eigvals(Acl).real, axis=1) < 0


def simulate_exact(inst, X, *, n_samples, dt, r, d, store) -> Simulation:
    """Fixed PI around a delay-free LTI plant, exact at the samples."""
    n = len(X)
    t = np.arange(n_samples) * dt
    integrals, Y, U = _allocate(n, n_samples, store)
    stable = finite_rows(X)
    if stable.any():
        kp, ki = X[stable, 0], X[stable, 1]
        stable[stable] = closed_loop_stable(inst.A, inst.B, inst.C, kp, ki)
    idx = np.flatnonzero(stable)
    if len(idx):
        kp, ki = X[idx, 0], X[idx, 1]
        Acl = closed_loop_matrices(inst.A, inst.B, inst.C, kp, ki)
        m1 = Acl.shape[1]
        M = np.zeros((len(idx), m1 + 1, m1 + 1))
        M[:, :m1, :m1] = Acl * dt
        M[:, : m1 - 1, m1] = inst.B[:, 0][None] * (kp[:, None] * r + d) * dt
        M[:, m1 - 1, m1] = r * dt
        with np.errstate(all="ignore"):
            E = scipy.linalg.expm(M)
        ok = np.all(np.isfinite(E.reshape(len(idx), -1)), axis=1)
        stable[idx[~ok]] = False
        idx, E, kp, ki = idx[ok], E[ok], kp[ok], ki[ok]
        Ad = np.ascontiguousarray(E[:, :m1, :m1])
        bd = np.ascontiguousarray(E[:, :m1, m1])
        out = np.empty((len(idx), 4))
        Ys, Us = (np.empty((len(idx), n_samples)), np.empty((len(idx), n_samples))) if store else (Y, U)
        _exact_kernel(Ad, bd, inst.C[0].copy(), kp, ki, r, n_samples, dt, store, Ys, Us, out)
        integrals[idx] = out
        if store:
            Y[idx], U[idx] = Ys, Us
    return _result(t, integrals, stable, Y, U, r, d, store)


@njit(cache=True, inline="always")
def trapezoid_weight(k, n_samples, dt):
    """Weight of sample k in the trapezoid rule on a uniform grid."""
    return 0.5 * dt if (k == 0 or k == n_samples - 1) else dt


@njit(cache=True)
def _exact_kernel(Ad, bd, c, kp, ki, r, n_samples, dt, store, Y, U, out):
    n, s = bd.shape
    m = s - 1
    z = np.empty(s)
    zn = np.empty(s)
    for i in range(n):
        z[:] = 0.0
        ise = iae = itae = itse = 0.0
        for k in range(n_samples):
            y = 0.0
            for j in range(m):
                y += c[j] * z[j]
            e = r - y
            w = trapezoid_weight(k, n_samples, dt)
            tk = k * dt
            ae = abs(e)
            ise += w * e * e
            iae += w * ae
            itae += w * tk * ae
            itse += w * tk * e * e
            if store:
                Y[i, k] = y
                U[i, k] = kp[i] * e + ki[i] * z[m]
            for a in range(s):
                acc = bd[i, a]
                for b in range(s):
                    acc += Ad[i, a, b] * z[b]
                zn[a] = acc
            for a in range(s):
                z[a] = zn[a]
        out[i, 0] = ise
        out[i, 1] = iae
        out[i, 2] = itae
        out[i, 3] = itse


# --------------------------------------------------------------------------- LTI with input delay


def foh(A, B, dt):
    """ZOH and first-order-hold input matrices ``(Phi, Gamma0, Gamma1)`` of ``x' = A x + B u``.

    With ``u`` linear between samples, ``x[k+1] = Phi x[k] + Gamma0 u[k] + Gamma1 (u[k+1] - u[k])``.
    """
    m = A.shape[0]
    M = np.zeros((m + 2, m + 2))
    M[:m, :m] = A * dt
    M[:m, m] = B[:, 0] * dt
    M[m, m + 1] = 1.0
    E = scipy.linalg.expm(M)
    return np.ascontiguousarray(E[:m, :m]), np.ascontiguousarray(E[:m, m]), np.ascontiguousarray(E[:m, m + 1])


def delay_loop_polynomials(A, B, C, dt, nd):
    """Polynomials (highest power first) of the delay recursion's characteristic equation.

    Returns ``(open_den, num)``: the discrete loop with PI polynomial ``q(z)`` has
    characteristic polynomial ``open_den(z) + num(z) q(z)``, where
    ``open_den = det(zI - Phi) z^nd`` and ``num`` is the numerator of the
    first-order-hold plant ``C (zI - Phi)^-1 ((Gamma0 - Gamma1) + Gamma1 z)``.
    """
    Phi, G0, G1 = foh(A, B, dt)
    c = C[0]
    den = np.poly(Phi)

    def numerator(b):  # C adj(zI - Phi) b = det(zI - Phi + b c) - det(zI - Phi)
        return (np.poly(Phi - np.outer(b, c)) - den)[1:]

    num = np.polyadd(numerator(G0 - G1), np.polymul(numerator(G1), [1.0, 0.0]))
    return np.concatenate([den, np.zeros(nd)]), num


def delay_loop_stable(A, B, C, kp, ki, dt, nd) -> np.ndarray:
    """True where the PI recursion of :func:`simulate_delay` is stable (Schur-Cohn test).

    PI polynomial: ``kp (z - 1) + ki dt/2 (z + 1)`` over ``(z - 1)``; with ``ki = 0``
    the integrator's root at 1 is unobservable and only ``open_den + kp num`` is judged.
    """
    open_den, num = delay_loop_polynomials(A, B, C, dt, nd)
    width = len(open_den) + 1  # the PI loop's polynomial has degree m + nd + 1

    def padded(poly):
        return np.concatenate([np.zeros(width - len(poly)), poly])

    # linear in the gains: base + kp * per_kp + ki * per_ki
    base, per_kp, per_ki = (padded(np.polymul(open_den, [1.0, -1.0])), padded(np.polymul(num, [1.0, -1.0])),
                            padded(np.polymul(num, [0.5 * dt, 0.5 * dt])))  # fmt: skip
    kp, ki = np.asarray(kp, dtype=float)[:, None], np.asarray(ki, dtype=float)[:, None]
    coeffs = np.where(ki == 0, padded(open_den) + kp * padded(num), base + kp * per_kp + ki * per_ki)
    return schur_stable(coeffs)


@njit(cache=True)
def _schur_kernel(coeffs, out):
    n_poly, width = coeffs.shape
    p = np.empty(width)
    q = np.empty(width)
    for i in range(n_poly):
        first = 0
        while first < width and coeffs[i, first] == 0.0:
            first += 1
        deg = width - 1 - first
        for j in range(deg + 1):  # ascending powers
            p[j] = coeffs[i, width - 1 - j]
        ok = deg >= 0
        while ok and deg > 0:
            k = p[0] / p[deg]
            if not abs(k) < 1.0:
                ok = False
                break
            lead = p[deg] * (1.0 - k * k)
            for j in range(deg):  # (p - k p*) / z, normalised to a monic polynomial
                q[j] = (p[j + 1] - k * p[deg - 1 - j]) / lead
            deg -= 1
            p[: deg + 1] = q[: deg + 1]
        out[i] = ok


def schur_stable(coeffs) -> np.ndarray:
    """True where every root of a real polynomial lies strictly inside the unit circle.

    ``coeffs`` has one polynomial per row, highest power first (leading zeros
    allowed). The Schur-Cohn recursion: a reflection coefficient of modulus >= 1
    means a root on or outside the circle.
    """
    coeffs = np.ascontiguousarray(np.atleast_2d(np.asarray(coeffs, dtype=float)))
    out = np.zeros(len(coeffs), dtype=np.bool_)
    _schur_kernel(coeffs, out)
    return out


def simulate_delay(inst, X, *, n_samples, dt, r, d, store) -> Simulation:
    """Fixed (continuous) PI around an LTI plant with an input delay; see the module docstring."""
    n = len(X)
    t = np.arange(n_samples) * dt
    integrals, Y, U = _allocate(n, n_samples, store)
    nd = delay_in_samples(inst.delay, dt)
    stable = finite_rows(X)
    if stable.any():
        stable[stable] = delay_loop_stable(inst.A, inst.B, inst.C, X[stable, 0], X[stable, 1], dt, nd)
    Phi, G0, G1 = foh(inst.A, inst.B, dt)
    P = controller_rows(X)
    _delay_kernel(Phi, G0, G1, inst.C[0].copy(), P, stable, r, d, n_samples, dt, nd, store, Y, U, integrals)
    return _result(t, integrals, stable, Y, U, r, d, store)


@njit(cache=True)
def _delay_kernel(Phi, G0, G1, c, P, stable, r, d, n_samples, dt, nd, store, Y, U, out):
    n = P.shape[0]
    m = Phi.shape[0]
    amplitude = max(abs(r), abs(d), 1e-12)
    ring = nd + 1  # holds u[k - nd] .. u[k]
    x = np.empty(m)
    xn = np.empty(m)
    buf = np.zeros(ring)
    for i in range(n):
        if not stable[i]:
            continue
        kp = P[i, 0]
        ki = P[i, 1]
        x[:] = 0.0
        buf[:] = 0.0
        integ = 0.0
        e_prev = 0.0
        ise = iae = itae = itse = 0.0
        diverged = False
        for k in range(n_samples):
            y = 0.0
            for j in range(m):
                y += c[j] * x[j]
            if not (abs(y) < DIVERGENCE * amplitude):
                diverged = True
                break
            e = r - y
            if k > 0:
                integ += 0.5 * dt * (e_prev + e)
            u = kp * e + ki * integ
            w = trapezoid_weight(k, n_samples, dt)
            tk = k * dt
            ae = abs(e)
            ise += w * e * e
            iae += w * ae
            itae += w * tk * ae
            itse += w * tk * e * e
            if store:
                Y[i, k] = y
                U[i, k] = u
            buf[k % ring] = u
            # the plant sees (u + d)(t - delay): zero before the delay (u and d jump at t = 0),
            # then linear between samples k - nd and k - nd + 1, both already computed
            if k >= nd:
                left = buf[(k - nd) % ring]
                slope = buf[(k - nd + 1) % ring] - left
                left += d
            else:
                left = slope = 0.0
            for a in range(m):
                acc = G0[a] * left + G1[a] * slope
                for b in range(m):
                    acc += Phi[a, b] * x[b]
                xn[a] = acc
            for a in range(m):
                x[a] = xn[a]
            e_prev = e
        if diverged:
            stable[i] = False
            continue
        out[i, 0] = ise
        out[i, 1] = iae
        out[i, 2] = itae
        out[i, 3] = itse


# --------------------------------------------------------------------------- sampled-data


def zoh(A, B, dt):
    """Exact zero-order-hold discretisation ``(Phi, Gamma)`` of ``x' = A x + B u``."""
    m = A.shape[0]
    M = np.zeros((m + 1, m + 1))
    M[:m, :m] = A * dt
    M[:m, m] = B[:, 0] * dt
    E = scipy.linalg.expm(M)
    return np.ascontiguousarray(E[:m, :m]), np.ascontiguousarray(E[:m, m])


def schedule_arrays(schedule: GainSchedule | None):
    """The schedule as plain arrays for the kernels (a 1x1 table of ones for a fixed PI)."""
    if schedule is None:
        one = np.ones((1, 1))
        return False, (-1.0, 2.0, -1.0, 2.0), one, one
    (e0, e1), (c0, c1) = schedule.e_range, schedule.ec_range
    ne, nc = schedule.kp_table.shape
    geometry = (e0, (e1 - e0) / (ne - 1), c0, (c1 - c0) / (nc - 1))
    return True, geometry, np.ascontiguousarray(schedule.kp_table), np.ascontiguousarray(schedule.ki_table)


def controller_rows(X: np.ndarray) -> np.ndarray:
    """Rows ``(kp0, ki0, ke, kec)`` for :func:`pi_step` (``ke = kec = 1`` for a fixed PI; non-finite -> 0)."""
    n = len(X)
    P = np.hstack([X[:, :2], X[:, 2:4] if X.shape[1] >= 4 else np.ones((n, 2))])
    return np.ascontiguousarray(np.where(np.isfinite(P), P, 0.0))


def simulate_sampled(inst, X, *, schedule, n_samples, dt, r, d, store) -> Simulation:
    """Digital (scheduled) PI around the ZOH-discretised LTI plant, with delay and actuator limit."""
    n = len(X)
    t = np.arange(n_samples) * dt
    integrals, Y, U = _allocate(n, n_samples, store)
    stable = finite_rows(X)
    nd = delay_in_samples(inst.delay, dt)
    Phi, Gam = zoh(inst.A, inst.B, dt)
    P = controller_rows(X)
    scheduled, geometry, Tp, Ti = schedule_arrays(schedule)
    _sampled_kernel(
        Phi, Gam, inst.C[0].copy(), P, stable, scheduled, geometry, Tp, Ti,
        r, d, n_samples, dt, nd, float(inst.u_limit), store, Y, U, integrals,
    )  # fmt: skip
    return _result(t, integrals, stable, Y, U, r, d, store)


@njit(cache=True, inline="always")
def bilinear(T, x0, dx, y0, dy, x, y):
    """Bilinear interpolation in table ``T`` on a uniform grid, inputs clipped to the table."""
    nx, ny = T.shape
    fx = min(max((x - x0) / dx, 0.0), nx - 1.0)
    fy = min(max((y - y0) / dy, 0.0), ny - 1.0)
    i = min(int(fx), nx - 2) if nx > 1 else 0
    j = min(int(fy), ny - 2) if ny > 1 else 0
    ax = fx - i
    ay = fy - j
    if nx == 1 and ny == 1:
        return T[0, 0]
    return (T[i, j] * (1 - ax) * (1 - ay) + T[i + 1, j] * ax * (1 - ay)
            + T[i, j + 1] * (1 - ax) * ay + T[i + 1, j + 1] * ax * ay)  # fmt: skip


@njit(cache=True, inline="always")
def pi_step(e, e_prev, integ, p, scheduled, geometry, Tp, Ti, dt, u_limit):
    """One sample of the digital (scheduled) PI; returns ``(u, new integral)``.

    ``p = (kp0, ki0, ke, kec)``. Scheduled: ``Kp = kp0*kp(ke*e, kec*ec)/3`` and
    ``Ki = ki0*ki(...)/3`` (the tables are centred on 3), the integral accumulates
    ``Ki(t) e dt`` (bumpless). The integral stops while the output is saturated
    and the error would drive it further (conditional integration).
    """
    kp = p[0]
    ki = p[1]
    if scheduled:
        ec = (e - e_prev) / dt
        kp = kp * bilinear(Tp, geometry[0], geometry[1], geometry[2], geometry[3], p[2] * e, p[3] * ec) / 3.0
        ki = ki * bilinear(Ti, geometry[0], geometry[1], geometry[2], geometry[3], p[2] * e, p[3] * ec) / 3.0
    v = kp * e + integ
    u = min(max(v, -u_limit), u_limit)
    if u == v or (v > u and e < 0) or (v < u and e > 0):
        integ += ki * e * dt
    return u, integ


@njit(cache=True)
def still_growing(late_max, last_max, amplitude):
    """The sampled-data instability test: the error envelope grows over the last tenth."""
    return last_max > SETTLED_BAND * amplitude and last_max > late_max


@njit(cache=True)
def _sampled_kernel(Phi, Gam, c, P, stable, scheduled, geometry, Tp, Ti, r, d, n_samples, dt, nd, u_limit, store, Y, U, out):
    n = P.shape[0]
    m = Phi.shape[0]
    amplitude = max(abs(r), abs(d), 1e-12)
    window = max(n_samples // 10, 1)
    x = np.empty(m)
    xn = np.empty(m)
    buf = np.zeros(max(nd, 1))
    for i in range(n):
        if not stable[i]:
            continue
        x[:] = 0.0
        buf[:] = 0.0
        pos = 0
        integ = 0.0
        e_prev = r
        ise = iae = itae = itse = 0.0
        late_max = last_max = 0.0
        diverged = False
        for k in range(n_samples):
            y = 0.0
            for j in range(m):
                y += c[j] * x[j]
            if not (abs(y) < DIVERGENCE * amplitude):
                diverged = True
                break
            e = r - y
            w = trapezoid_weight(k, n_samples, dt)
            tk = k * dt
            ae = abs(e)
            ise += w * e * e
            iae += w * ae
            itae += w * tk * ae
            itse += w * tk * e * e
            if k >= n_samples - window:
                last_max = max(last_max, ae)
            elif k >= n_samples - 2 * window:
                late_max = max(late_max, ae)
            u, integ = pi_step(e, e_prev if k > 0 else e, integ, P[i], scheduled, geometry, Tp, Ti, dt, u_limit)
            if store:
                Y[i, k] = y
                U[i, k] = u
            if nd > 0:
                u_in = buf[pos]
                buf[pos] = u + d
                pos = (pos + 1) % nd
            else:
                u_in = u + d
            for a in range(m):
                acc = Gam[a] * u_in
                for b in range(m):
                    acc += Phi[a, b] * x[b]
                xn[a] = acc
            for a in range(m):
                x[a] = xn[a]
            e_prev = e
        if diverged or still_growing(late_max, last_max, amplitude):
            stable[i] = False
            continue
        out[i, 0] = ise
        out[i, 1] = iae
        out[i, 2] = itae
        out[i, 3] = itse
