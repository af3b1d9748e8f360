"""PID with a filtered derivative (``pidf``) and its two-degree-of-freedom form (``pid2``) around LTI plants.

A candidate of either family becomes a row ``(kp, ki, kd, tf, b, c)`` (``pidf``: ``b = c = 1``)
of the continuous controller

    u = kp (b r - y) + ki z + kd/tf (c r - y - f),    z' = r - y,    f' = (c r - y - f)/tf,

that is ``C(s) = kp + ki/s + kd s/(tf s + 1)`` on the error in feedback, with the
reference weighted by ``b`` in the proportional and ``c`` in the derivative term
(MATLAB's ``pid2``). The filter state ``f`` starts at 0, so a reference step with
``c > 0`` gives the derivative kick ``kd c r/tf`` at ``t = 0``, as the continuous
controller does. Two paths, chosen as the fixed PI's in :mod:`bench.simulation.engine`:

* **exact** -- no delay, no actuator limit: the closed loop in ``[x, z, f]`` is LTI
  and a step input is constant, so the ZOH ``expm([[Acl, g], [0, 0]] dt)`` of the
  augmented loop is exact at the samples. Stable where every eigenvalue of ``Acl``
  has a negative real part; as for the PI, a loop with ``||Acl|| dt`` beyond
  :data:`bench.simulation.engine.NUMERIC_RANGE` (a ``tf`` of 1e-10 at dt = 0.03) is
  not representable, neither stable nor unstable.
* **sampled** -- an input delay or an actuator limit: the continuous controller to
  second order in dt, as the fixed PI's delay path. The output is taken linear
  between samples: the error integral is then the trapezoid, and the filter state
  is exact, ``f[k+1] = phi f[k] + (1 - phi) v[k] + beta (v[k+1] - v[k])`` with
  ``v = c r - y``, ``phi = exp(-dt/tf)``, ``beta = 1 - (tf/dt)(1 - phi)``. The control
  enters the plant through a first-order hold (linear between samples), after the
  whole-sample delay. Without a delay the output at a sample depends on the control
  there through the hold: one linear equation per sample, solved exactly. An
  actuator limit saturates ``u`` with conditional-integration anti-windup (the
  integral holds while the output is saturated and the error drives it further).
  Without a limit the stability verdict is exact for the recursion (Schur-Cohn on
  its characteristic polynomial) and, with a delay, a branch-free kernel runs it;
  with a limit, the engine's sampled-data divergence test. The hold is second order where ``u`` is smooth over a sample: the
  derivative's fast mode decays with ``tf``, and the default box keeps ``tf`` at
  least one sample (:func:`bench.model.controllers.pid_box`).

Both paths accumulate the integrals and running maxima as the PI kernels do and
store no trajectory unless asked.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from bench.model.contracts import LTIInstance, delay_in_samples
from bench.simulation import winding
from bench.simulation.engine import (
    BLOCK,
    DIVERGENCE,
    NUMERIC_RANGE,
    SLOW_ROOT_SHIFT,
    Simulation,
    _allocate,
    _allocate_maxima,
    _cached_foh,
    _exact_result,
    _result,
    accumulate,
    balanced_key,
    cached_delay_loop_polynomials,
    expm_small,
    finite_rows,
    from_key,
    integrating,
    plant_key,
    running_maxima,
    sample_times,
    schur_stable,
    still_growing,
    store_maxima,
    track,
    trapezoid_weight,
)

# the columns of a PID row
ROW = ("kp", "ki", "kd", "tf", "b", "c")


def pid_rows(X: np.ndarray, controller: str) -> np.ndarray:
    """Candidates of ``pidf`` or ``pid2`` as rows ``(kp, ki, kd, tf, b, c)`` (a ValueError for ``tf <= 0``).

    Examples
    --------
    >>> pid_rows(np.array([[1.0, 0.5, 0.2, 0.1]]), "pidf").tolist()
    [[1.0, 0.5, 0.2, 0.1, 1.0, 1.0]]
    """
    X = np.asarray(X, dtype=float)
    P = X if controller == "pid2" else np.hstack([X, np.ones((len(X), 2))])
    tf = P[:, 3]
    if np.any(np.isfinite(tf) & ~(tf > 0)):
        raise ValueError(f"a {controller} controller needs a derivative filter tf > 0, got tf = {tf[~(tf > 0)][0]:g}")
    return np.ascontiguousarray(P)


def simulate_pid(inst: LTIInstance, X, *, controller: str, n_samples, dt, r, d, store) -> Simulation:
    """``pidf`` or ``pid2`` candidates ``X`` around ``inst`` on the path of the module docstring."""
    P = pid_rows(X, controller)
    if inst.delay == 0 and np.isinf(inst.u_limit):
        return simulate_pid_exact(inst, P, n_samples=n_samples, dt=dt, r=r, d=d, store=store)
    return simulate_pid_sampled(inst, P, n_samples=n_samples, dt=dt, r=r, d=d, store=store)


# --------------------------------------------------------------------------- exact


def closed_loop(A, B, C, P, r, d):
    """The PID loops of rows ``P`` around ``(A, B, C)``: ``(Acl, g, cu, du)``, batched over candidates.

    State ``[x, z, f]``: ``s' = Acl s + g`` for a constant reference ``r`` and input
    disturbance ``d``; the control is ``u = cu s + du``, the output ``y = [C, 0, 0] s``.
    """
    n, m = len(P), A.shape[0]
    kp, ki, kd, tf, b, c = (P[:, j] for j in range(6))
    with np.errstate(all="ignore"):  # kd/tf beyond a double: an Acl of inf and NaN, which is not representable
        kdt = kd / tf
        bv, cv = B[:, 0], C[0]
        Acl = np.zeros((n, m + 2, m + 2))
        Acl[:, :m, :m] = A - (kp + kdt)[:, None, None] * np.outer(bv, cv)
        Acl[:, :m, m] = ki[:, None] * bv
        Acl[:, :m, m + 1] = -kdt[:, None] * bv
        Acl[:, m, :m] = -cv
        Acl[:, m + 1, :m] = -cv / tf[:, None]
        Acl[:, m + 1, m + 1] = -1.0 / tf
        du = (kp * b + kdt * c) * r
        g = np.zeros((n, m + 2))
        g[:, :m] = (du + d)[:, None] * bv
        g[:, m] = r
        g[:, m + 1] = c * r / tf
        cu = np.zeros((n, m + 2))
        cu[:, :m] = -(kp + kdt)[:, None] * cv
        cu[:, m] = ki
        cu[:, m + 1] = -kdt
    return Acl, g, cu, du


def simulate_pid_exact(inst: LTIInstance, P, *, n_samples, dt, r, d, store) -> Simulation:
    """PID rows ``P`` around a delay-free LTI plant without a limit, exact at the samples (balanced realisation)."""
    n = len(P)
    integrals, Y, U = _allocate(n, n_samples, store)
    maxima = _allocate_maxima(n)
    stable = finite_rows(P)
    A, B, C = from_key(balanced_key(plant_key(inst.A, inst.B, inst.C)))
    rows = np.flatnonzero(stable)
    M = A.shape[0] + 2
    Ad, bd, cu, du = np.zeros((n, M, M)), np.zeros((n, M)), np.zeros((n, M)), np.zeros(n)
    representable = np.ones(n, dtype=bool)
    if len(rows):
        Acl, g, cu_s, du_s = closed_loop(A, B, C, P[rows], r, d)
        with np.errstate(all="ignore"):  # the 1-norm, the PI path's bound (in_numeric_range)
            representable[rows] = dt * np.abs(Acl).sum(axis=1).max(axis=1) <= NUMERIC_RANGE
        ok = hurwitz_matrices(Acl) & np.all(np.isfinite(g), axis=1) & representable[rows]
        stable[rows] = ok
        aug = np.zeros((int(ok.sum()), M + 1, M + 1))
        aug[:, :M, :M] = Acl[ok] * dt
        aug[:, :M, M] = g[ok] * dt
        E = np.empty_like(aug)
        _expm_stack(aug, E)
        kept = rows[ok]
        Ad[kept], bd[kept], cu[kept], du[kept] = E[:, :M, :M], E[:, :M, M], cu_s[ok], du_s[ok]
    cy = np.concatenate([C[0], [0.0, 0.0]])
    _pid_exact_kernel(Ad, bd, cy, cu, du, stable, r, n_samples, dt, store, Y, U, integrals, maxima)
    return _exact_result(sample_times(n_samples, dt), integrals, stable, Y, U, r, d, store, maxima, representable)


def hurwitz_matrices(Acl) -> np.ndarray:
    """True where every eigenvalue of each (finite) matrix of the stack has a negative real part."""
    with np.errstate(all="ignore"):
        ok = np.all(np.isfinite(Acl), axis=(1, 2))
        if ok.any():
            ok[ok] = np.linalg.eigvals(Acl[ok]).real.max(axis=1) < 0.0
    return ok


@njit(cache=True)
def _expm_stack(M, out):
    """``out[i] = expm(M[i])`` (numba's Pade(13), without scipy's per-matrix dispatch)."""
    for i in range(len(M)):
        out[i] = expm_small(M[i])


@njit(cache=True)
def _pid_exact_kernel(Ad, bd, cy, cu, du, stable, r, n_samples, dt, store, Y, U, out, top):
    """``s[k+1] = Ad s[k] + bd`` from ``s = 0``, per block of candidates.

    Samples outer, candidates inner: a block's matrices are laid out candidate-last
    so that every inner loop runs across candidates (the SIMD axis).
    """
    idx = np.flatnonzero(stable)
    M = len(cy)
    for start in range(0, len(idx), BLOCK):
        rows = idx[start : start + BLOCK]
        n = len(rows)
        Ab = np.empty((M, M, n))
        bb = np.empty((M, n))
        cb = np.empty((M, n))
        db = np.empty(n)
        for i in range(n):
            db[i] = du[rows[i]]
            for a in range(M):
                bb[a, i] = bd[rows[i], a]
                cb[a, i] = cu[rows[i], a]
                for j in range(M):
                    Ab[a, j, i] = Ad[rows[i], a, j]
        s = np.zeros((M, n))
        sn = np.empty((M, n))
        y = np.empty(n)
        u = np.empty(n)
        acc = np.zeros((4, n))
        ext = running_maxima(n)
        for k in range(n_samples):
            w = trapezoid_weight(k, n_samples, dt)
            tk = k * dt
            for i in range(n):
                y[i] = 0.0
                u[i] = db[i]
            for j in range(M):
                for i in range(n):
                    y[i] += cy[j] * s[j, i]
                    u[i] += cb[j, i] * s[j, i]
            for i in range(n):
                accumulate(acc, i, w, tk, r - y[i])
                track(ext, i, u[i], y[i])
            if store:
                for i in range(n):
                    Y[rows[i], k] = y[i]
                    U[rows[i], k] = u[i]
            for a in range(M):
                for i in range(n):
                    sn[a, i] = bb[a, i]
                for j in range(M):
                    for i in range(n):
                        sn[a, i] += Ab[a, j, i] * s[j, i]
            s, sn = sn, s
        for i in range(n):
            for q in range(4):
                out[rows[i], q] = acc[q, i]
            store_maxima(ext, i, top, rows[i])


# --------------------------------------------------------------------------- sampled (delay, limit)


def filter_coefficients(tf, dt):
    """``(phi, beta)`` of the filter state's exact update for an input linear between samples."""
    h = dt / tf
    return np.exp(-h), 1.0 + np.expm1(-h) / h


def delay_pid_stable(A, B, C, P, dt, nd) -> np.ndarray:
    """True where the PID recursion of the sampled path without a limit is stable (Schur-Cohn test).

    The recursion's controller is ``kp + ki dt/2 (z + 1)/(z - 1) + kd/tf (1 - beta)(z - 1)/(z - phi)``
    on the first-order-hold plant with its delay (``open_den``, ``num`` of
    :func:`bench.simulation.engine.delay_loop_polynomials`), so the characteristic
    polynomial is ``open_den (z - 1)(z - phi) + num q(z)``. With ``ki = 0`` the
    integrator's root at 1 is unobservable and the loop without it is judged; with
    a ``ki`` so small that the root lies within ``SLOW_ROOT_SHIFT`` of 1, that loop
    and the root's first-order position, as for the PI
    (:func:`bench.simulation.engine.delay_loop_stable`: the derivative term adds
    nothing to the root's first-order shift). On a grid too fine for these
    coefficients, the argument principle judges (:mod:`bench.simulation.winding`).
    """
    key = plant_key(A, B, C)
    if winding.clustered(key, float(dt)):  # as for the PI: a grid too fine for Schur-Cohn's coefficients
        return winding.winding_stable(key, P, float(dt), int(nd))
    open_den, num = cached_delay_loop_polynomials(A, B, C, dt, nd)
    kp, ki, kd, tf = (P[:, j][:, None] for j in range(4))
    phi, beta = filter_coefficients(tf, dt)
    kd1 = kd / tf * (1.0 - beta)
    half = 0.5 * dt * ki
    w = len(open_den) + 2
    od = [times_power(open_den, w, 2 - s) for s in range(3)]
    nm = [times_power(num, w, 2 - s) for s in range(3)]
    den_1, num_1 = float(open_den.sum()), float(num.sum())
    with np.errstate(all="ignore"):
        coeffs = (od[0] - (1.0 + phi) * od[1] + phi * od[2]
                  + (kp + half + kd1) * nm[0] + (-kp * (1.0 + phi) + half * (1.0 - phi) - 2.0 * kd1) * nm[1]
                  + (kp * phi - half * phi + kd1) * nm[2])  # fmt: skip
        shift = ki[:, 0] * dt * num_1 / (den_1 + kp[:, 0] * num_1)
        slow = (ki[:, 0] != 0) & (np.abs(shift) < SLOW_ROOT_SHIFT)
        q = (ki[:, 0] == 0) | slow
        if q.any():  # open_den (z - phi) + num (kp (z - phi) + kd1 (z - 1)), one degree less
            od1, nm1 = [times_power(open_den, w - 1, 1 - s) for s in range(2)], [times_power(num, w - 1, 1 - s) for s in range(2)]
            low = od1[0] - phi[q] * od1[1] + (kp[q] + kd1[q]) * nm1[0] - (kp[q] * phi[q] + kd1[q]) * nm1[1]
            coeffs[q] = np.hstack([np.zeros((int(q.sum()), 1)), low])
        inward = np.sign(ki[:, 0]) * np.sign(num_1) * np.sign(den_1 + kp[:, 0] * num_1) > 0
    return schur_stable(coeffs) & np.all(np.isfinite(coeffs), axis=1) & ~(slow & ~inward)


def times_power(poly, width: int, power: int) -> np.ndarray:
    """``poly * z^power`` as a row of ``width`` coefficients, highest power first."""
    row = np.zeros(width)
    row[width - len(poly) - power : width - power] = poly
    return row


def loop_stable(inst: LTIInstance, P, dt: float) -> np.ndarray:
    """Stability of feedback rows ``(kp, ki, kd, tf)`` on ``inst`` as the PID paths judge it (the limit ignored).

    Delay-free: the exact path's eigenvalue test; with a delay: :func:`delay_pid_stable`.
    """
    P = np.asarray(P, dtype=float)
    rows = pid_rows(P[:, :4], "pidf")
    stable = finite_rows(rows)
    if not stable.any():
        return stable
    if inst.delay == 0:
        A, B, C = from_key(balanced_key(plant_key(inst.A, inst.B, inst.C)))
        stable[stable] = hurwitz_matrices(closed_loop(A, B, C, rows[stable], 0.0, 0.0)[0])
    else:
        stable[stable] = delay_pid_stable(inst.A, inst.B, inst.C, rows[stable], dt, delay_in_samples(inst.delay, dt))
    return stable


def simulate_pid_sampled(inst: LTIInstance, P, *, n_samples, dt, r, d, store) -> Simulation:
    """PID rows ``P`` around an LTI plant with an input delay or an actuator limit (second order in dt)."""
    n = len(P)
    integrals, Y, U = _allocate(n, n_samples, store)
    maxima = _allocate_maxima(n)
    stable = finite_rows(P)
    nd = delay_in_samples(inst.delay, dt)
    limited = bool(np.isfinite(inst.u_limit))
    if not limited and stable.any():
        stable[stable] = delay_pid_stable(inst.A, inst.B, inst.C, P[stable], dt, nd)
    Phi, G0, G1 = (M.copy() for M in _cached_foh(plant_key(inst.A, inst.B, inst.C), float(dt)))
    phi, beta = filter_coefficients(np.where(stable, P[:, 3], 1.0), dt)
    coefficients = np.ascontiguousarray(np.column_stack([phi, beta]))
    if limited or nd == 0:
        _pid_sampled_kernel(Phi, G0, G1, inst.C[0].copy(), P, coefficients, stable, r, d, n_samples, dt, nd,
                            float(inst.u_limit), limited, store, Y, U, integrals, maxima)  # fmt: skip
    else:
        _pid_delay_kernel(Phi, G0, G1, inst.C[0].copy(), P, coefficients, stable, r, d, n_samples, dt, nd, store, Y, U,
                          integrals, maxima)  # fmt: skip
    return _result(sample_times(n_samples, dt), integrals, stable, Y, U, r, d, store, maxima)


@njit(cache=True)
def _pid_delay_kernel(Phi, G0, G1, c, P, coefficients, stable, r, d, n_samples, dt, nd, store, Y, U, out, top):
    """The sampled recursion with a delay and no limit, branch-free over a block of candidates (the SIMD axis).

    With the control known a whole sample ahead of the plant and no saturation,
    each sample is explicit: output, trapezoidal integral, filter, control. The
    same recursion as :func:`_pid_sampled_kernel`, written without its
    per-candidate branches (the engine's PI delay kernel does the same).
    """
    idx = np.flatnonzero(stable)
    m = Phi.shape[0]
    limit = DIVERGENCE * max(abs(r), abs(d), 1e-12)
    ring = nd + 1  # holds w[k - nd] .. w[k]
    for start in range(0, len(idx), BLOCK):
        rows = idx[start : start + BLOCK]
        n = len(rows)
        kp = np.empty(n)
        ki = np.empty(n)
        kdt = np.empty(n)
        br = np.empty(n)
        cr = np.empty(n)
        phi = np.empty(n)
        beta = np.empty(n)
        for i in range(n):
            row = rows[i]
            kp[i], ki[i] = P[row, 0], P[row, 1]
            kdt[i] = P[row, 2] / P[row, 3]
            br[i], cr[i] = P[row, 4] * r, P[row, 5] * r
            phi[i], beta[i] = coefficients[row, 0], coefficients[row, 1]
        x = np.zeros((m, n))
        xn = np.empty((m, n))
        buf = np.zeros((ring, n))
        y = np.empty(n)
        integ = np.zeros(n)
        e_prev = np.zeros(n)
        f_prev = np.zeros(n)
        v_prev = np.zeros(n)
        left = np.zeros(n)
        slope = np.zeros(n)
        acc = np.zeros((4, n))
        ext = running_maxima(n)
        diverged = np.zeros(n, dtype=np.bool_)
        head = tail = 0
        for k in range(n_samples):
            wk = trapezoid_weight(k, n_samples, dt)
            tk = k * dt
            half = 0.5 * dt if k > 0 else 0.0
            later = 1.0 if k > 0 else 0.0  # the filter state is 0 at t = 0
            for i in range(n):
                y[i] = 0.0
            for j in range(m):
                for i in range(n):
                    y[i] += c[j] * x[j, i]
            for i in range(n):
                yi = y[i]
                diverged[i] |= not (abs(yi) < limit)
                e = r - yi
                integ[i] += half * (e_prev[i] + e)
                v = cr[i] - yi
                f = later * (phi[i] * f_prev[i] + (1.0 - phi[i] - beta[i]) * v_prev[i] + beta[i] * v)
                u = kp[i] * (br[i] - yi) + ki[i] * integ[i] + kdt[i] * (v - f)
                buf[head, i] = u + d
                accumulate(acc, i, wk, tk, e)
                track(ext, i, u, yi)
                if store:
                    Y[rows[i], k] = yi
                    U[rows[i], k] = u
                e_prev[i] = e
                f_prev[i] = f
                v_prev[i] = v
            # the plant sees w(t - delay): zero before the delay, then linear between w[k-nd] and w[k-nd+1]
            if k >= nd:
                nxt = tail + 1 if tail + 1 < ring else 0
                for i in range(n):
                    left[i] = buf[tail, i]
                    slope[i] = buf[nxt, i] - left[i]
                tail = nxt
            head = head + 1 if head + 1 < ring else 0
            for a in range(m):
                for i in range(n):
                    xn[a, i] = G0[a] * left[i] + G1[a] * slope[i]
                for j in range(m):
                    for i in range(n):
                        xn[a, i] += Phi[a, j] * x[j, i]
            x, xn = xn, x
        for i in range(n):
            if diverged[i]:
                stable[rows[i]] = False
                continue
            for q in range(4):
                out[rows[i], q] = acc[q, i]
            store_maxima(ext, i, top, rows[i])


@njit(cache=True)
def _pid_sampled_kernel(Phi, G0, G1, c, P, coefficients, stable, r, d, n_samples, dt, nd, u_limit, limited, store, Y, U,
                        out, top):  # fmt: skip
    """The sampled PID recursion, per block of candidates (samples outer, candidates inner).

    Per sample: the output without this sample's control ``y0`` (plus ``g w`` through
    the hold when there is no delay, ``g = c Gamma1``); the control ``u = sat(v)`` with
    ``v = K0 - Ky y`` affine in the output (``Ky`` the weight of this sample's output
    on the trapezoid, the filter and the proportional term); both solved together.
    """
    idx = np.flatnonzero(stable)
    m = Phi.shape[0]
    g = 0.0
    for j in range(m):
        g += c[j] * G1[j]
    H = Phi @ G1 + G0 - G1  # carries w[k] in the no-delay split x[k] = x_part[k] + G1 w[k]
    amplitude = max(abs(r), abs(d), 1e-12)
    limit = DIVERGENCE * amplitude
    window = max(n_samples // 10, 1)
    ring = nd + 1  # w[k - nd] .. w[k]
    for start in range(0, len(idx), BLOCK):
        rows = idx[start : start + BLOCK]
        n = len(rows)
        x = np.zeros((m, n))
        xn = np.empty((m, n))
        buf = np.zeros((ring, n))
        integ = np.zeros(n)
        q_prev = np.zeros(n)
        f_prev = np.zeros(n)
        v_prev = np.zeros(n)
        w_now = np.zeros(n)
        acc = np.zeros((4, n))
        late_max = np.zeros(n)
        last_max = np.zeros(n)
        ext = running_maxima(n)
        alive = np.ones(n, dtype=np.bool_)
        head = tail = 0
        for k in range(n_samples):
            wk = trapezoid_weight(k, n_samples, dt)
            tk = k * dt
            gk = g if (nd == 0 and k > 0) else 0.0
            half = 0.5 * dt if k > 0 else 0.0
            for i in range(n):
                if not alive[i]:
                    continue
                row = rows[i]
                kp, ki, kd, tf, b, cw = P[row, 0], P[row, 1], P[row, 2], P[row, 3], P[row, 4], P[row, 5]
                kdt = kd / tf
                phi, beta = coefficients[row, 0], coefficients[row, 1]
                bk = beta if k > 0 else 0.0
                F0 = phi * f_prev[i] + (1.0 - phi - beta) * v_prev[i] if k > 0 else 0.0
                y0 = 0.0
                for j in range(m):
                    y0 += c[j] * x[j, i]
                zb = integ[i] + half * q_prev[i]
                Ky = kp + ki * half + kdt * (1.0 - bk)
                K0 = kp * b * r + ki * (zb + half * r) + kdt * ((1.0 - bk) * cw * r - F0)
                den = 1.0 + Ky * gk
                v = (K0 - Ky * (y0 + gk * d)) / den
                u = min(max(v, -u_limit), u_limit)
                y = y0 + gk * (u + d)
                e = r - y
                if u != v:
                    v = K0 - Ky * y
                if not (abs(y) < limit and den > 0.0):
                    alive[i] = False
                    continue
                ae = accumulate(acc, i, wk, tk, e)
                track(ext, i, u, y)
                if k >= n_samples - window:
                    last_max[i] = max(last_max[i], ae)
                elif k >= n_samples - 2 * window:
                    late_max[i] = max(late_max[i], ae)
                qk = e if integrating(u, v, e) else 0.0
                integ[i] = zb + half * qk
                q_prev[i] = qk
                vk = cw * r - y
                f_prev[i] = F0 + bk * vk
                v_prev[i] = vk
                w_now[i] = u + d
                if store:
                    Y[row, k] = y
                    U[row, k] = u
                if nd > 0:
                    buf[head, i] = w_now[i]
            if nd > 0:
                # the plant sees w(t - delay): zero before the delay, then linear between w[k-nd] and w[k-nd+1]
                if k >= nd:
                    nxt = tail + 1 if tail + 1 < ring else 0
                    for i in range(n):
                        if alive[i]:
                            left = buf[tail, i]
                            slope = buf[nxt, i] - left
                            for a in range(m):
                                v = G0[a] * left + G1[a] * slope
                                for j in range(m):
                                    v += Phi[a, j] * x[j, i]
                                xn[a, i] = v
                    tail = nxt
                else:
                    for i in range(n):
                        for a in range(m):
                            v = 0.0
                            for j in range(m):
                                v += Phi[a, j] * x[j, i]
                            xn[a, i] = v
                head = head + 1 if head + 1 < ring else 0
            else:
                # x holds the part of the state without this sample's control: x[k] = x_part[k] + G1 w[k]
                for i in range(n):
                    if alive[i]:
                        for a in range(m):
                            v = (H[a] if k > 0 else G0[a] - G1[a]) * w_now[i]
                            for j in range(m):
                                v += Phi[a, j] * x[j, i]
                            xn[a, i] = v
            x, xn = xn, x
        for i in range(n):
            if not alive[i] or (limited and still_growing(late_max[i], last_max[i], amplitude)):
                stable[rows[i]] = False
                continue
            for q in range(4):
                out[rows[i], q] = acc[q, i]
            store_maxima(ext, i, top, rows[i])
