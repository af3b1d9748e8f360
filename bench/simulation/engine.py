"""Closed-loop simulation engine, batched over candidates (the hot path).

Three kernels serve the PI on every LTI plant, a fourth the nonlinear ones; the
PID families (``pidf``, ``pid2``) on LTI plants run in :mod:`bench.simulation.pid`
on the same principles (exact without delay or limit, second order in dt otherwise).

* **exact** -- a fixed-gain PI around a delay-free LTI plant with no actuator
  limit. The closed loop is LTI; a step input is piecewise constant, so the ZOH
  discretisation ``expm([[Acl, b], [0, 0]] dt)`` of the augmented closed loop is
  exact at the samples. Stability, one ``expm`` per candidate and the
  recursion run in a single numba call.
* **delay** -- a fixed-gain PI around an LTI plant with an input delay, no
  limit: the continuous PI, approximated to second order in dt. The delayed
  control signal is a whole-sample ring buffer (dt must divide the delay) and
  enters the plant through a first-order hold (linear interpolation between
  samples, which are all known because the delay is at least one sample); the
  integral of the error is trapezoidal. A digital PI with a ZOH lags the
  continuous one by dt/2, an O(dt) error; this path is O(dt^2), so a modest dt
  (delay/20) meets 0.5 % on the integrals. Stability is exact for this
  recursion: the Schur-Cohn test on its characteristic polynomial (on a grid
  too fine for its coefficients, the argument principle: :mod:`bench.simulation.winding`).
* **sampled** -- a (gain-scheduled) PI around an LTI plant, with exact input
  delay as a whole-sample ring buffer and an actuator limit with
  conditional-integration anti-windup. The fuzzy PI and every loop with a
  limit run here. It simulates the same continuous PI as the two paths above,
  to their accuracy, so that every controller compared on a plant is simulated
  alike (with ``ke = kec = 0`` the fuzzy PI is a fixed PI, and agrees with the
  exact or delay path to well within 0.1 %): with a delay, the delay path's
  recursion (first-order hold, trapezoidal integral, second order in dt);
  without one, a quadratic hold through the controls of the samples before,
  at and after each interval and an Adams-Moulton 3 integral (third order in
  dt: on each suite and A&H plant's own grid it agrees with the exact path to
  0.06 % on stable loops drawn from the PI box, where a digital ZOH loop was
  up to 135 % off). In both cases the fuzzy PI's rate of change of error is
  the second-order backward difference ``(3 e[k] - 4 e[k-1] + e[k-2])/(2 dt)``.
  Through the hold the output at a sample depends on the control computed
  there: one linear equation per sample, solved exactly (the scheduled gains
  are looked up at the error the previous control would give, O(dt^2) away).
  ``simulate_sampled(..., digital=True)`` is a digital PI at dt instead (ZOH,
  rectangular integral): the model of a controller that really runs at that
  rate, and an independent first-order reference in the tests.

* **nonlinear** -- a digital (scheduled) PI at dt around a nonlinear plant
  that supplies only its dynamics, outputs and data (:mod:`bench.simulation.dynamics`):
  :func:`pi_step` for the fixed and the fuzzy PI alike, :func:`pid_step` for the
  PID families (limit, conditional integration; a backward-Euler derivative
  filter), a whole-sample input delay, the plant's discrete map or
  Runge-Kutta 4 on its rate. :func:`nonlinear_kernel` compiles the loop once
  per plant and control law, with the plant's functions inlined. The grinding servo's PI really
  is digital (1 kHz), and so is its PID here.

Every kernel advances a block of candidates together, sample by sample, with
the candidates in the inner loop: there is no dependency between candidates, so
the compiler vectorises across them (exact and delay kernels) or the processor
overlaps their serial chains (sampled kernels). A candidate's arithmetic is the
same whatever the batch it is in, so its results are bit-identical.

The kernels accumulate the four integrals (trapezoid on the sample grid) and
the running maxima (``max |u|``, ``max y``, ``min y`` over the samples) while
they run, so a cost evaluation stores no trajectory. A loop that is unstable
(exact kernel: Routh-Hurwitz; delay kernel: Schur-Cohn; sampled
kernel: divergence, or an error envelope that still grows over the last tenth
of the window) gets
``stable = False``, infinite integrals and maxima ``inf, inf, -inf``, never NaN.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np
import scipy.linalg
from numpy.typing import ArrayLike
from numba import njit

from bench.model.contracts import GainSchedule, LTIInstance, NonlinearInstance, PlantInstance, delay_in_samples
from bench.model.controllers import CONTROLLER_PARAMS, PID_FAMILIES, family
from bench.model.lti import balanced
from bench.model.sizes import check_memory
from bench.simulation import winding

INTEGRALS = ("ISE", "IAE", "ITAE", "ITSE")
# the running maxima of Simulation, in the column order of the kernels' (n, 3) array, and their value when unstable
MAXIMA = ("peak_u", "y_max", "y_min")
UNSTABLE_MAXIMA = (np.inf, np.inf, -np.inf)
# scenario -> (reference step r, step disturbance d at the plant input)
SCENARIOS = {"servo": (1.0, 0.0), "load": (0.0, 1.0)}
# |y| beyond this multiple of the input amplitude counts as divergence
DIVERGENCE = 1e6
# the still-growing test ignores envelopes below this fraction of the input amplitude
SETTLED_BAND = 0.05
# the exact path's largest ||Acl|| dt on the balanced realisation (see in_numeric_range)
NUMERIC_RANGE = 1e8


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
    representable : ndarray of bool, shape (n,), or None
        False where double precision cannot represent the loop (exact path,
        see :func:`in_numeric_range`): neither stable nor unstable, ``stable``
        False and infinite integrals so that no search prefers it. None: all are.
    peak_u, y_max, y_min : ndarray, shape (n,)
        Running maxima kept by the kernels (no trajectory needed): ``max |u[k]|``
        of the controller output, and the largest and smallest output sample,
        over the samples of the window. An unstable (or unrepresentable) loop
        has ``inf, inf, -inf``; NaN where a kernel does not keep them.
    """

    t: np.ndarray
    integrals: np.ndarray
    stable: np.ndarray
    y: np.ndarray | None
    u: np.ndarray | None
    r: float
    d: float
    representable: np.ndarray | None = None
    peak_u: np.ndarray | None = None
    y_max: np.ndarray | None = None
    y_min: np.ndarray | None = None

    def __post_init__(self):
        for name in MAXIMA:
            if getattr(self, name) is None:
                setattr(self, name, np.full(len(self.stable), np.nan))


def simulate(
    inst: PlantInstance,
    X: ArrayLike,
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
        (``(kp, ki)`` for ``"pi"``; ``(kp, ki, kd, tf)`` for ``"pidf"``, plus ``b, c``
        for ``"pid2"``; ``(kp, ki, ke, kec)`` for ``"fuzzy-pi"``).
    controller : {"pi", "pidf", "pid2", "fuzzy-pi"}
    schedule : GainSchedule, optional
        Gain tables of a scheduled controller; default the family's (:mod:`bench.model.controllers`).
    horizon, dt : float, optional
        Window and sample time; default the instance's.
    scenario : {"servo", "load"}
        Unit reference step, or unit load step at the plant input with zero reference.
    store : bool
        Keep the trajectories ``y`` and ``u`` (needed for step metrics).

    Examples
    --------
    >>> from bench.model.registry import make_plant
    >>> inst = make_plant("stepper").instance()
    >>> sim = simulate(inst, [[20.0, 40.0]])
    >>> bool(sim.stable[0]), round(float(sim.integrals[0, 1]), 4)  # IAE
    (True, 0.008)
    """
    horizon = inst.horizon if horizon is None else float(horizon)
    dt = inst.dt if dt is None else float(dt)
    X = checked_call(X, controller=controller, horizon=horizon, dt=dt, scenario=scenario)
    r, d = SCENARIOS[scenario]
    # the time grid, the nonlinear models' input sequences and, when stored, y and u of every candidate
    check_memory("a simulation grid", horizon / dt + 1.0, "samples", 8.0 * (3 + (2 * len(X) if store else 0)),
                 "use a larger dt or a shorter horizon")  # fmt: skip
    n_samples = int(round(horizon / dt)) + 1
    if schedule is None:
        schedule = family(controller).default_schedule()
    if isinstance(inst, NonlinearInstance):
        return simulate_nonlinear(inst, X, controller=controller, schedule=schedule, n_samples=n_samples, dt=dt, r=r, d=d,
                                  store=store)  # fmt: skip
    if controller in PID_FAMILIES and isinstance(inst, LTIInstance):
        from bench.simulation.pid import simulate_pid  # it builds on this module's kernels

        return simulate_pid(inst, X, controller=controller, n_samples=n_samples, dt=dt, r=r, d=d, store=store)
    if not isinstance(inst, LTIInstance):
        raise TypeError(f"expected an LTIInstance or a NonlinearInstance, got {type(inst).__name__}")
    if controller == "pi" and math.isinf(inst.u_limit):
        if inst.delay == 0:
            return simulate_exact(inst, X, n_samples=n_samples, dt=dt, r=r, d=d, store=store)
        return simulate_delay(inst, X, n_samples=n_samples, dt=dt, r=r, d=d, store=store)
    return simulate_sampled(inst, X, schedule=schedule, n_samples=n_samples, dt=dt, r=r, d=d, store=store)


@dataclass
class InstanceSimulations:
    """The responses of n candidates on K plant instances (:func:`simulate_instances`).

    Every array has the instance first: ``integrals`` (K, n, 4); ``stable``,
    ``representable`` (False where the exact path cannot represent the loop),
    ``peak_u``, ``y_max`` and ``y_min`` (K, n), each row equal to the same field
    of ``simulate(insts[k], X)``.
    """

    integrals: np.ndarray
    stable: np.ndarray
    representable: np.ndarray
    peak_u: np.ndarray
    y_max: np.ndarray
    y_min: np.ndarray
    r: float
    d: float

    @classmethod
    def stacked(cls, sims: list[Simulation]) -> InstanceSimulations:
        """The K simulations of one candidate batch, stacked."""
        representable = [np.ones(len(s.stable), dtype=bool) if s.representable is None else s.representable for s in sims]
        fields = {name: np.stack([getattr(s, name) for s in sims]) for name in ("integrals", "stable", *MAXIMA)}
        return cls(representable=np.stack(representable), r=sims[0].r, d=sims[0].d, **fields)


def simulate_instances(insts: list[PlantInstance], X: np.ndarray, **options) -> InstanceSimulations:
    """Unit-step responses of ``len(X)`` candidates on each of K plant instances, in one call (robust costs).

    The instances are K perturbed draws of one plant (common random numbers: the
    same K for every candidate). Row k of every result is bit for bit
    ``simulate(insts[k], X, ...)`` with the same ``options`` (those of
    :func:`simulate_each`, which gives the K simulations themselves, but
    ``store``: no trajectory is kept).

    Examples
    --------
    >>> from bench.model.registry import make_plant
    >>> plant = make_plant("ah-lag:n=4")
    >>> insts = [plant.instance(np.random.default_rng(seed)) for seed in range(3)]
    >>> sims = simulate_instances(insts, [[0.5, 0.2], [0.8, 0.3]])
    >>> sims.integrals.shape, sims.peak_u.shape
    ((3, 2, 4), (3, 2))
    """
    if options.get("store"):
        raise ValueError("simulate_instances keeps no trajectory: use simulate_each(..., store=True)")
    return InstanceSimulations.stacked(simulate_each(insts, X, **options))


def simulate_each(
    insts: list[PlantInstance],
    X: np.ndarray,
    *,
    controller: str = "pi",
    schedule: GainSchedule | None = None,
    horizon: float | None = None,
    dt: float | None = None,
    scenario: str = "servo",
    store: bool = False,
) -> list[Simulation]:
    """``[simulate(inst, X, ...) for inst in insts]``, bit for bit, with the K instances batched where a path allows.

    A fixed PI on the exact path (no delay, no limit) or on the delay path runs
    every instance in one numba call when the instances share the path, the
    grid and their state size; on the exact path the (instance, candidate)
    pairs fill the vectorised blocks together, so a few candidates on many
    instances cost less than separate calls. Any other combination, and
    ``store``, runs :func:`simulate` per instance.
    """
    insts = list(insts)
    if not insts:
        raise ValueError("a simulation of instances needs at least one plant instance")
    grids = {(inst.horizon if horizon is None else float(horizon), inst.dt if dt is None else float(dt)) for inst in insts}
    paths = {_fixed_pi_path(inst, controller) for inst in insts}
    lti = [inst for inst in insts if isinstance(inst, LTIInstance)]
    if (store or len(grids) > 1 or len(paths) > 1 or None in paths or len(lti) < len(insts)
            or len({inst.A.shape[0] for inst in lti}) > 1):  # fmt: skip
        return [simulate(inst, X, controller=controller, schedule=schedule, horizon=horizon, dt=dt, scenario=scenario,
                         store=store) for inst in insts]  # fmt: skip
    ((span, step),) = grids
    X = checked_call(X, controller=controller, horizon=span, dt=step, scenario=scenario)
    n_samples = int(round(span / step)) + 1
    r, d = SCENARIOS[scenario]
    simulate_batch = _exact_instances if paths == {"exact"} else _delay_instances
    return simulate_batch(insts, X, n_samples, step, r, d)


def checked_call(X, *, controller: str, horizon: float, dt: float, scenario: str) -> np.ndarray:
    """The candidates as a float array (n, d) after the checks of a simulation's arguments (ValueError)."""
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
    return X


def _fixed_pi_path(inst: PlantInstance, controller: str) -> str | None:
    """``"exact"`` or ``"delay"``: the kernel of a fixed PI on ``inst``; None for any other."""
    if not inst.is_lti or controller != "pi" or not math.isinf(inst.u_limit):
        return None
    return "exact" if inst.delay == 0 else "delay"


def _exact_instances(insts, X, n_samples, dt, r, d) -> list[Simulation]:
    """:func:`simulate_exact` of every instance, the kernels in one numba call."""
    K, n = len(insts), len(X)
    inputs = [exact_inputs(inst, X, dt) for inst in insts]
    A, b, c, polys, X_in = (np.ascontiguousarray(np.stack([row[q] for row in inputs])) for q in range(5))
    integrals, maxima, stable = (
        np.full((K, n, 4), np.inf),
        _allocate_maxima(K * n).reshape(K, n, 3),
        np.empty((K, n), dtype=np.bool_),
    )
    _exact_instances_kernel(A, b, c, polys, X_in, r, d, n_samples, dt, integrals, maxima, stable)
    t, unused = sample_times(n_samples, dt), np.full((1, 1), np.nan)
    return [_exact_result(t, integrals[k], stable[k], unused, unused, r, d, False, maxima[k], inputs[k][5]) for k in range(K)]


@njit(cache=True)
def _exact_instances_kernel(A, b, c, polys, X, r, d, n_samples, dt, integrals, maxima, stable):
    """:func:`_exact_kernel` of K instances (``A[k]``, ... ``X[k]``) with every stable (instance, candidate)
    pair a column of one batch: a few candidates on many instances still fill the vectorised blocks.

    A column carries its instance's output row ``c``; its arithmetic is that of the
    same candidate in a call on its instance alone, so the results are the same bits.
    """
    K, n = X.shape[0], X.shape[1]
    s = b.shape[1] + 1
    coeffs = np.empty(polys.shape[2])
    for k in range(K):
        for i in range(n):
            stable[k, i] = (math.isfinite(X[k, i, 0]) and math.isfinite(X[k, i, 1])
                            and pi_loop_hurwitz(polys[k], X[k, i, 0], X[k, i, 1], coeffs))  # fmt: skip
    total = 0
    for k in range(K):
        for i in range(n):
            total += stable[k, i]
    Ad = np.empty((s, s, total))
    bd = np.empty((s, total))
    cc = np.empty((s - 1, total))
    kp = np.empty(total)
    ki = np.empty(total)
    ok = np.empty(total, dtype=np.bool_)
    owner = np.empty(total, dtype=np.int64)
    column = np.empty(total, dtype=np.int64)
    p = 0
    for k in range(K):
        idx = np.flatnonzero(stable[k])
        q = len(idx)
        kpk, kik = np.empty(q), np.empty(q)
        for j in range(q):
            kpk[j], kik[j] = X[k, idx[j], 0], X[k, idx[j], 1]
        Adk, bdk = np.empty((s, s, q)), np.empty((s, q))
        okk = exact_discretisation(A[k], b[k], c[k], kpk, kik, r, d, dt, Adk, bdk)
        for j in range(q):
            Ad[:, :, p + j] = Adk[:, :, j]
            bd[:, p + j] = bdk[:, j]
            cc[:, p + j] = c[k]
            kp[p + j], ki[p + j], ok[p + j], owner[p + j], column[p + j] = kpk[j], kik[j], okk[j], k, idx[j]
        p += q
    out = np.empty((total, 4))
    top = np.empty((total, 3))
    unused = np.full((1, 1), np.nan)
    _exact_blocks(Ad, bd, cc, kp, ki, r, n_samples, dt, s, False, unused, unused, out, top)
    for p in range(total):
        k, i = owner[p], column[p]
        if not ok[p]:
            stable[k, i] = False
            continue
        integrals[k, i] = out[p]
        maxima[k, i] = top[p]


def _delay_instances(insts, X, n_samples, dt, r, d) -> list[Simulation]:
    """:func:`simulate_delay` of every instance, the kernels in one numba call."""
    K, n = len(insts), len(X)
    inputs = [delay_inputs(inst, X, dt) for inst in insts]
    Phi, G0, G1, c = (np.ascontiguousarray(np.stack([row[q] for row in inputs])) for q in range(4))
    nd = np.array([row[4] for row in inputs], dtype=np.int64)
    stable = np.ascontiguousarray(np.stack([row[5] for row in inputs]))
    integrals, maxima = np.full((K, n, 4), np.inf), _allocate_maxima(K * n).reshape(K, n, 3)
    _delay_instances_kernel(Phi, G0, G1, c, controller_rows(X), stable, r, d, n_samples, dt, nd, False, integrals, maxima)
    t, unused = sample_times(n_samples, dt), np.full((1, 1), np.nan)
    return [_result(t, integrals[k], stable[k], unused, unused, r, d, False, maxima[k]) for k in range(K)]


@njit(cache=True)
def _delay_instances_kernel(Phi, G0, G1, c, P, stable, r, d, n_samples, dt, nd, store, integrals, maxima):
    """:func:`_delay_kernel` of each instance; ``store`` is False, passed in so that it is a runtime flag as in
    :func:`simulate_delay`'s call (a constant would be a literal type, and compile :func:`_delay_kernel` again)."""
    unused = np.full((1, 1), np.nan)
    for k in range(Phi.shape[0]):
        _delay_kernel(Phi[k], G0[k], G1[k], c[k], P, stable[k], r, d, n_samples, dt, nd[k], store, unused, unused,
                      integrals[k], maxima[k])  # fmt: skip


@functools.lru_cache(maxsize=64)
def sample_times(n_samples: int, dt: float) -> np.ndarray:
    """The sample grid ``k dt``, read-only and shared between calls (allocating it costs ~10 us)."""
    t = np.arange(n_samples) * dt
    t.flags.writeable = False
    return t


def finite_rows(X: np.ndarray) -> np.ndarray:
    """Mask of candidates whose parameters are all finite (the others are unstable by definition)."""
    return np.all(np.isfinite(X), axis=1)


def _allocate(n: int, n_samples: int, store: bool):
    integrals = np.full((n, 4), np.inf)
    shape = (n, n_samples) if store else (1, 1)
    return integrals, np.full(shape, np.nan), np.full(shape, np.nan)


def _allocate_maxima(n: int) -> np.ndarray:
    """The kernels' running maxima, (n, 3) in :data:`MAXIMA` order, as an unstable loop has them."""
    return np.tile(np.array(UNSTABLE_MAXIMA), (n, 1))


def _result(t, integrals, stable, Y, U, r, d, store, maxima=None) -> Simulation:
    """The :class:`Simulation` of a kernel's outputs; ``maxima`` (n, 3) or None (NaN: not kept)."""
    if store:
        Y[~stable] = np.nan
        U[~stable] = np.nan
    columns = {}
    if maxima is not None:
        maxima[~stable] = UNSTABLE_MAXIMA
        columns = dict(zip(MAXIMA, maxima.T.copy()))
    return Simulation(t=t, integrals=integrals, stable=stable, y=Y if store else None, u=U if store else None, r=r, d=d,
                      **columns)  # fmt: skip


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


def transfer_polynomials(A, B, C) -> tuple[np.ndarray, np.ndarray]:
    """``(den, num)`` of ``C (sI - A)^-1 B``, highest power first, ``len(num) == len(den) - 1``."""
    den = np.poly(A)
    # C adj(sI - A) B = det(sI - A + B C) - det(sI - A)
    num = (np.poly(A - np.outer(B[:, 0], C[0])) - den)[1:]
    # its leading coefficient is the first Markov parameter C B, exactly: the difference above leaves
    # rounding noise there on a stiff plant, which a large kp would turn into a spurious leading root
    num[0] = float(C[0] @ B[:, 0])
    return den, num


def plant_key(A, B, C) -> tuple[bytes, int]:
    """A hashable key of a SISO realisation, for caches of quantities computed from it."""
    A = np.ascontiguousarray(A, dtype=float)
    return b"".join(np.ascontiguousarray(M, dtype=float).tobytes() for M in (A, B, C)), A.shape[0]


def from_key(key: tuple[bytes, int]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The ``(A, B, C)`` of a :func:`plant_key`."""
    raw, m = key
    values = np.frombuffer(raw)
    return values[: m * m].reshape(m, m), values[m * m : m * m + m].reshape(m, 1), values[m * m + m :].reshape(1, m)


@functools.lru_cache(maxsize=256)
def _pi_loop_polynomials(key) -> np.ndarray:
    den, num = transfer_polynomials(*from_key(key))
    m = len(num)
    rows = np.zeros((3, m + 2))
    rows[0, : m + 1] = den  # s den(s)
    rows[1, 1:-1] = num  # s num(s)
    rows[2, 2:] = num
    return rows


def pi_loop_polynomials(A, B, C) -> np.ndarray:
    """Rows ``(base, per_kp, per_ki)``: the PI loop's characteristic polynomial is ``base + kp per_kp + ki per_ki``.

    With plant ``num/den`` and PI ``(kp s + ki)/s`` it is ``s den(s) + (kp s + ki) num(s)``
    (highest power first), computed on the balanced realisation. Cached per plant: computing
    it costs two eigenvalue problems.
    """
    return _pi_loop_polynomials(balanced_key(plant_key(A, B, C)))


def closed_loop_stable(A, B, C, kp, ki) -> np.ndarray:
    """True where the PI loop around (A, B, C) has all its poles in the open left half-plane.

    The Routh-Hurwitz test on the characteristic polynomial (:func:`pi_loop_polynomials`).
    With ``ki = 0`` the integrator state does not feed back (its pole at 0 is
    unobservable from y and u), so only the proportional loop ``den + kp num`` is judged.
    """
    kp, ki = frozen_view(kp), frozen_view(ki)  # at least 1-d; a batch's column reaches the kernel as one type
    out = np.zeros(len(kp), dtype=np.bool_)
    _pi_hurwitz_kernel(pi_loop_polynomials(A, B, C), kp, ki, out)
    return out


@njit(cache=True)
def _pi_hurwitz_kernel(rows, kp, ki, out):
    coeffs = np.empty(rows.shape[1])
    for i in range(len(kp)):
        out[i] = pi_loop_hurwitz(rows, kp[i], ki[i], coeffs)


@njit(cache=True)
def pi_loop_hurwitz(rows, kp, ki, coeffs):
    """Routh-Hurwitz verdict of one PI loop (rows of :func:`pi_loop_polynomials`, workspace ``coeffs``)."""
    width = rows.shape[1]
    if ki == 0.0:  # s (den + kp num) without its factor s
        coeffs[0] = 0.0
        for j in range(width - 1):
            coeffs[j + 1] = rows[0, j] + kp * rows[1, j]
    else:
        for j in range(width):
            coeffs[j] = rows[0, j] + kp * rows[1, j] + ki * rows[2, j]
    return hurwitz(coeffs)


@njit(cache=True)
def hurwitz(p):
    """True where every root of the real polynomial ``p`` (highest power first, leading zeros
    allowed) has a negative real part: the first column of the Routh array is all positive.

    A zero in that column means a root on the imaginary axis or to its right.
    """
    first = 0
    while first < len(p) and p[first] == 0.0:
        first += 1
    deg = len(p) - 1 - first
    if deg < 0:
        return False
    sign = 1.0 if p[first] > 0 else -1.0
    half = deg // 2 + 2
    upper = np.zeros(half)  # Routh rows, padded with zeros
    lower = np.zeros(half)
    for j in range(deg + 1):
        if j % 2 == 0:
            upper[j // 2] = sign * p[first + j]
        else:
            lower[j // 2] = sign * p[first + j]
    for _ in range(deg):
        if not lower[0] > 0.0:
            return False
        ratio = upper[0] / lower[0]
        for j in range(half - 1):
            upper[j] = upper[j + 1] - ratio * lower[j + 1]
        upper[half - 1] = 0.0
        upper, lower = lower, upper
    return True


# Pade(13) coefficients and the 1-norm up to which it is accurate to unit roundoff (Higham 2005)
PADE13 = np.array([64764752532480000.0, 32382376266240000.0, 7771770303897600.0, 1187353796428800.0,
                   129060195264000.0, 10559470521600.0, 670442572800.0, 33522128640.0, 1323241920.0,
                   40840800.0, 960960.0, 16380.0, 182.0, 1.0])  # fmt: skip
THETA13 = 5.371920351148152


@njit(cache=True)
def _matmul(A, B, out):
    s = A.shape[0]
    for a in range(s):
        for b in range(s):
            acc = 0.0
            for k in range(s):
                acc += A[a, k] * B[k, b]
            out[a, b] = acc


@njit(cache=True)
def expm_small(M):
    """Matrix exponential of a small square matrix: Pade(13) with scaling and squaring (Higham 2005).

    In numba, so that a single candidate does not pay scipy's dispatch; agrees
    with ``scipy.linalg.expm`` to a few units of roundoff.
    """
    s = M.shape[0]
    norm = 0.0
    for b in range(s):
        col = 0.0
        for a in range(s):
            col += abs(M[a, b])
        norm = max(norm, col)
    squarings = 0
    if norm > THETA13:
        squarings = int(math.ceil(math.log2(norm / THETA13)))
    A = M / 2.0**squarings
    A2 = np.empty((s, s))
    A4 = np.empty((s, s))
    A6 = np.empty((s, s))
    _matmul(A, A, A2)
    _matmul(A2, A2, A4)
    _matmul(A4, A2, A6)
    c = PADE13
    W = c[13] * A6 + c[11] * A4 + c[9] * A2
    inner = np.empty((s, s))
    _matmul(A6, W, inner)
    W = inner + c[7] * A6 + c[5] * A4 + c[3] * A2 + c[1] * np.eye(s)
    U = np.empty((s, s))
    _matmul(A, W, U)
    Z = c[12] * A6 + c[10] * A4 + c[8] * A2
    _matmul(A6, Z, inner)
    V = inner + c[6] * A6 + c[4] * A4 + c[2] * A2 + c[0] * np.eye(s)
    E = np.linalg.solve(V - U, V + U)
    for _ in range(squarings):
        _matmul(E, E, inner)
        E[:, :] = inner
    return E


def simulate_exact(inst: LTIInstance, X, *, n_samples, dt, r, d, store) -> Simulation:
    """Fixed PI around a delay-free LTI plant, exact at the samples (on the plant's balanced realisation)."""
    integrals, Y, U = _allocate(len(X), n_samples, store)
    maxima = _allocate_maxima(len(X))
    stable = np.empty(len(X), dtype=np.bool_)
    A, b, c, polys, X_in, representable = exact_inputs(inst, X, dt)
    _exact_kernel(A, b, c, polys, X_in, r, d, n_samples, dt, store, Y, U, integrals, maxima, stable)
    return _exact_result(sample_times(n_samples, dt), integrals, stable, Y, U, r, d, store, maxima, representable)


def exact_inputs(inst, X, dt):
    """``(A, b, c, polys, X, representable)`` of :func:`_exact_kernel` for one plant instance.

    The balanced realisation, the PI loop's polynomial rows, and the candidates with
    non-representable rows (see :func:`in_numeric_range`) set to NaN.
    """
    key = balanced_key(plant_key(inst.A, inst.B, inst.C))
    A, B, C = (np.array(M) for M in from_key(key))
    # non-finite gains are unstable by definition (finite_rows), finite ones beyond the range not representable
    representable = in_numeric_range(inst, X, dt) | ~finite_rows(X)
    in_range = representable & finite_rows(X)
    if not in_range.all():
        X = np.where(in_range[:, None], X, np.nan)
    return (A, np.ascontiguousarray(B[:, 0]), np.ascontiguousarray(C[0]), _pi_loop_polynomials(key), frozen_view(X),
            representable)  # fmt: skip


def _exact_result(t, integrals, stable, Y, U, r, d, store, maxima, representable) -> Simulation:
    lost = stable & ~np.all(np.isfinite(integrals), axis=1)  # overflow in a loop judged stable: no result
    stable[lost], integrals[lost] = False, np.inf
    sim = _result(t, integrals, stable, Y, U, r, d, store, maxima)
    sim.representable = representable & ~lost
    return sim


@functools.lru_cache(maxsize=256)
def balanced_key(key):
    """The :func:`plant_key` of the balanced realisation of the plant of ``key`` (:func:`bench.model.lti.balanced`)."""
    return plant_key(*balanced(*from_key(key)))


def in_numeric_range(inst: LTIInstance, X: np.ndarray, dt: float) -> np.ndarray:
    """Candidates whose closed loop the exact path represents faithfully in double precision.

    A bound on ``||Acl|| dt`` (1-norms) of at most :data:`NUMERIC_RANGE`, on the
    plant's balanced realisation: a norm of the controllable form would measure
    the scaling of its states, not the loop (on ``stepper:TH=1e-6`` it is 1e4
    times larger). Far beyond the bound the gains' terms swamp the plant's in
    ``Acl`` and the ZOH loses every digit (on ``stepper``, kp ~ 1e16 gave wrong
    costs). Such candidates -- gains of about 1e11 and more on the suite's
    plants, far outside any search box -- are not representable, which
    :func:`bench.loop.metrics.evaluate_controller` reports as such, never as unstable.
    """
    n_a, n_bc, n_b, n_c = _norms(balanced_key(plant_key(inst.A, inst.B, inst.C)))
    with np.errstate(all="ignore"):
        reach = dt * (n_a + np.abs(X[:, 0]) * n_bc + np.abs(X[:, 1]) * n_b + n_c)
    return reach <= NUMERIC_RANGE  # False for NaN too


@functools.lru_cache(maxsize=256)
def _norms(key) -> tuple[float, ...]:
    """1-norms of A, B C, B and C of a plant (see :func:`in_numeric_range`)."""
    A, B, C = from_key(key)
    return tuple(float(np.max(np.sum(np.abs(M), axis=0))) for M in (A, B @ C, B, C))


@njit(cache=True, inline="always")
def accumulate(acc, i, w, tk, e):
    """Add error sample ``e`` (trapezoid weight ``w``, time ``tk``) to candidate i's ISE, IAE, ITAE, ITSE; returns |e|."""
    ae = abs(e)
    acc[0, i] += w * e * e
    acc[1, i] += w * ae
    acc[2, i] += w * tk * ae
    acc[3, i] += w * tk * e * e
    return ae


@njit(cache=True, inline="always")
def trapezoid_weight(k, n_samples, dt):
    """Weight of sample k in the trapezoid rule on a uniform grid."""
    return 0.5 * dt if (k == 0 or k == n_samples - 1) else dt


@njit(cache=True, inline="always")
def running_maxima(n):
    """The running maxima of n candidates, candidate-last: ``max |u|``, ``max y``, ``-min y`` (all start at -inf)."""
    return np.full((3, n), -np.inf)


@njit(cache=True, inline="always")
def track(ext, i, u, y):
    """Add sample ``(u, y)`` to candidate i's running maxima (selects, not branches: the loop stays vectorisable)."""
    au = abs(u)
    ny = -y
    ext[0, i] = au if au > ext[0, i] else ext[0, i]
    ext[1, i] = y if y > ext[1, i] else ext[1, i]
    ext[2, i] = ny if ny > ext[2, i] else ext[2, i]


@njit(cache=True, inline="always")
def finish(acc, ext, out, top):
    """Copy a block's integrals and maxima out to rows ``(n, 4)`` and ``(n, 3)`` (:data:`MAXIMA` order)."""
    for i in range(acc.shape[1]):
        for q in range(4):
            out[i, q] = acc[q, i]
        store_maxima(ext, i, top, i)


@njit(cache=True, inline="always")
def store_maxima(ext, i, top, row):
    """Candidate i's running maxima into ``top[row]`` as ``(peak_u, y_max, y_min)``."""
    top[row, 0] = ext[0, i]
    top[row, 1] = ext[1, i]
    top[row, 2] = -ext[2, i]


# candidates per block of the exact recursion: its state stays in the L1 cache
EXACT_BLOCK = 128
# narrower blocks run the fused loop (no SIMD gain below a few vector widths)
SIMD_WIDTH = 8


@njit(cache=True)
def exact_discretisation(A, b, c, kp, ki, r, d, dt, Ad, bd):
    """ZOH of the PI loops: ``z[k+1] = Ad z[k] + bd`` with ``z = [x, integral of e]``, exact for steps.

    ``expm([[Acl, g], [0, 0]] dt)`` per candidate, ``g = [b (kp r + d), r]``; written
    candidate-last (``Ad`` (s, s, n), ``bd`` (s, n)) for the recursion. Returns the
    mask of finite discretisations.
    """
    m = len(b)
    s = m + 1
    M = np.zeros((s + 1, s + 1))
    ok = np.ones(len(kp), dtype=np.bool_)
    for i in range(len(kp)):
        for a in range(m):
            for j in range(m):
                M[a, j] = (A[a, j] - kp[i] * b[a] * c[j]) * dt
            M[a, m] = ki[i] * b[a] * dt
            M[a, s] = b[a] * (kp[i] * r + d) * dt
        for j in range(m):
            M[m, j] = -c[j] * dt
        M[m, s] = r * dt
        E = expm_small(M)
        for a in range(s):
            for j in range(s):
                Ad[a, j, i] = E[a, j]
                ok[i] = ok[i] and math.isfinite(E[a, j])
            bd[a, i] = E[a, s]
            ok[i] = ok[i] and math.isfinite(E[a, s])
    return ok


@njit(cache=True)
def _exact_kernel(A, b, c, polys, X, r, d, n_samples, dt, store, Y, U, integrals, maxima, stable):
    """Stability, discretisation and recursion of every candidate; fills ``integrals``, ``maxima`` and ``stable``."""
    coeffs = np.empty(polys.shape[1])
    for i in range(X.shape[0]):
        stable[i] = (math.isfinite(X[i, 0]) and math.isfinite(X[i, 1])
                     and pi_loop_hurwitz(polys, X[i, 0], X[i, 1], coeffs))  # fmt: skip
    idx = np.flatnonzero(stable)
    n = len(idx)
    s = len(b) + 1
    kp = np.empty(n)
    ki = np.empty(n)
    for i in range(n):
        kp[i] = X[idx[i], 0]
        ki[i] = X[idx[i], 1]
    Ad = np.empty((s, s, n))
    bd = np.empty((s, n))
    ok = exact_discretisation(A, b, c, kp, ki, r, d, dt, Ad, bd)
    cc = np.empty((s - 1, n))
    for j in range(s - 1):
        cc[j, :] = c[j]
    out = np.empty((n, 4))
    top = np.empty((n, 3))
    Ys = np.empty((n, n_samples)) if store else Y
    Us = np.empty((n, n_samples)) if store else U
    _exact_blocks(Ad, bd, cc, kp, ki, r, n_samples, dt, s, store, Ys, Us, out, top)
    for i in range(n):
        if not ok[i]:
            stable[idx[i]] = False
            continue
        integrals[idx[i]] = out[i]
        maxima[idx[i]] = top[i]
        if store:
            Y[idx[i]] = Ys[i]
            U[idx[i]] = Us[i]


@njit(cache=True, inline="always")
def _exact_blocks(Ad, bd, cc, kp, ki, r, n_samples, dt, s, store, Ys, Us, out, top):
    """The recursion of candidates in blocks of :data:`EXACT_BLOCK` columns (``cc``: each column's output row ``c``)."""
    n = bd.shape[1]
    for start in range(0, n, EXACT_BLOCK):
        stop = min(start + EXACT_BLOCK, n)
        Adb, bdb, ccb, kpb, kib = Ad[:, :, start:stop], bd[:, start:stop], cc[:, start:stop], kp[start:stop], ki[start:stop]
        outb, topb = out[start:stop], top[start:stop]
        Yb, Ub = (Ys[start:stop], Us[start:stop]) if store else (Ys, Us)
        # Three loop orders with the same arithmetic per candidate: a block wide enough for SIMD
        # runs one fused body over a flat buffer with three closed-loop states (the paper
        # plant), else one simple pass per operation (the loop vectoriser gives up on a fused
        # body touching this many arrays); a narrow one runs a fused body, with a literal state
        # size so that numba unrolls the small matrix product. Literal flags drop the stores.
        # Only the passes are inlined (called, they lose the vectoriser); the others are called, each
        # compiled once per literal flag rather than inlined into every copy of this function (this
        # function is inlined into two kernels): a third less compile time.
        if store:
            _exact_fused(Adb, bdb, ccb, kpb, kib, r, n_samples, dt, s, True, Yb, Ub, outb, topb)
        elif stop - start >= SIMD_WIDTH and s == 3:
            _exact_flat3(Adb, bdb, ccb, kpb, kib, r, n_samples, dt, outb, topb)
        elif stop - start >= SIMD_WIDTH:
            _exact_passes(Adb, bdb, ccb, kpb, kib, r, n_samples, dt, s, outb, topb)
        elif s == 3:
            _exact_scalar3(Adb, bdb, ccb, kpb, kib, r, n_samples, dt, outb, topb)
        else:
            _exact_fused(Adb, bdb, ccb, kpb, kib, r, n_samples, dt, s, False, Yb, Ub, outb, topb)


@njit(cache=True, inline="always")
def _exact_passes(Ad, bd, cc, kp, ki, r, n_samples, dt, s, out, top):
    """The recursion for a block of candidates, one pass over the block per operation.

    No candidate's arithmetic depends on another's or on the block's width, so a
    candidate gets bit-identical results whatever batch it is evaluated in.
    """
    n = bd.shape[1]
    m = s - 1
    z = np.zeros((s, n))
    zn = np.empty((s, n))
    e = np.empty(n)
    y = np.empty(n)
    acc = np.zeros((4, n))  # ISE, IAE, ITAE, ITSE
    ext = running_maxima(n)
    for k in range(n_samples):
        w = trapezoid_weight(k, n_samples, dt)
        tk = k * dt
        for i in range(n):
            y[i] = 0.0
        for j in range(m):  # the output one pass per state, each innermost loop over candidates
            for i in range(n):
                y[i] += cc[j, i] * z[j, i]
        for i in range(n):
            e[i] = r - y[i]
            track(ext, i, kp[i] * e[i] + ki[i] * z[m, i], y[i])
        for i in range(n):
            ei = e[i]
            accumulate(acc, i, w, tk, ei)
        for a in range(s):  # one pass per matrix entry, the same sums in the same order
            for i in range(n):
                zn[a, i] = bd[a, i]
            for j in range(s):
                for i in range(n):
                    zn[a, i] += Ad[a, j, i] * z[j, i]
        z, zn = zn, z
    finish(acc, ext, out, top)


# rows of the flat buffer of _exact_flat3, each EXACT_BLOCK wide: state, Ad row-major, bd, integrals, maxima, gains
_F_Z, _F_AD, _F_BD, _F_ACC, _F_EXT, _F_KP, _F_KI, _F_C, _F_ROWS = 0, 3, 12, 15, 19, 22, 23, 24, 26


@njit(cache=True)
def _exact_flat3(Ad, bd, cc, kp, ki, r, n_samples, dt, out, top):
    """The recursion of a block of candidates with three closed-loop states, one fused pass per sample.

    Everything a candidate carries lives in one flat buffer at constant offsets
    (rows of :data:`EXACT_BLOCK`), so the vectoriser sees no possible aliasing and
    each value is loaded once per sample; the state is updated in place from its
    old values held in registers. The arithmetic is :func:`_exact_fused`'s,
    operation for operation, so the results are bit-identical to it.
    """
    n = bd.shape[1]
    B = EXACT_BLOCK
    W = np.zeros(_F_ROWS * B)
    for i in range(n):
        for a in range(3):
            for j in range(3):
                W[(_F_AD + 3 * a + j) * B + i] = Ad[a, j, i]
            W[(_F_BD + a) * B + i] = bd[a, i]
        for q in range(3):
            W[(_F_EXT + q) * B + i] = -np.inf
        W[_F_KP * B + i] = kp[i]
        W[_F_KI * B + i] = ki[i]
        W[_F_C * B + i] = cc[0, i]
        W[(_F_C + 1) * B + i] = cc[1, i]
    for k in range(n_samples):
        w = trapezoid_weight(k, n_samples, dt)
        tk = k * dt
        for i in range(n):
            z0, z1, z2 = W[i], W[B + i], W[2 * B + i]
            y = 0.0 + W[_F_C * B + i] * z0 + W[(_F_C + 1) * B + i] * z1
            e = r - y
            au = abs(W[_F_KP * B + i] * e + W[_F_KI * B + i] * z2)
            ny = -y
            # the maxima as selects (track's arithmetic), written out: a helper would index another array
            W[_F_EXT * B + i] = au if au > W[_F_EXT * B + i] else W[_F_EXT * B + i]
            W[(_F_EXT + 1) * B + i] = y if y > W[(_F_EXT + 1) * B + i] else W[(_F_EXT + 1) * B + i]
            W[(_F_EXT + 2) * B + i] = ny if ny > W[(_F_EXT + 2) * B + i] else W[(_F_EXT + 2) * B + i]
            ae = abs(e)  # accumulate's arithmetic
            W[_F_ACC * B + i] += w * e * e
            W[(_F_ACC + 1) * B + i] += w * ae
            W[(_F_ACC + 2) * B + i] += w * tk * ae
            W[(_F_ACC + 3) * B + i] += w * tk * e * e
            # written out: a loop over the rows here keeps the vectoriser away (four times slower)
            W[i] = W[_F_BD * B + i] + W[_F_AD * B + i] * z0 + W[(_F_AD + 1) * B + i] * z1 + W[(_F_AD + 2) * B + i] * z2
            W[B + i] = (W[(_F_BD + 1) * B + i] + W[(_F_AD + 3) * B + i] * z0 + W[(_F_AD + 4) * B + i] * z1
                        + W[(_F_AD + 5) * B + i] * z2)  # fmt: skip
            W[2 * B + i] = (W[(_F_BD + 2) * B + i] + W[(_F_AD + 6) * B + i] * z0 + W[(_F_AD + 7) * B + i] * z1
                            + W[(_F_AD + 8) * B + i] * z2)  # fmt: skip
    for i in range(n):
        for q in range(4):
            out[i, q] = W[(_F_ACC + q) * B + i]
        top[i, 0] = W[_F_EXT * B + i]
        top[i, 1] = W[(_F_EXT + 1) * B + i]
        top[i, 2] = -W[(_F_EXT + 2) * B + i]


@njit(cache=True)
def _exact_fused(Ad, bd, cc, kp, ki, r, n_samples, dt, s, store, Y, U, out, top):
    """The recursion for a narrow block, one candidate after the other (same arithmetic as
    :func:`_exact_passes`); stores the trajectories when ``store``.

    The integrals and maxima are scalars through the sample loop (in registers): what
    :func:`accumulate` and :func:`track` do, written out on scalars.
    """
    n = bd.shape[1]
    m = s - 1
    z = np.empty(s)
    zn = np.empty(s)
    for i in range(n):
        z[:] = 0.0
        kpi, kii = kp[i], ki[i]
        ise = iae = itae = itse = 0.0
        peak, hi, neg_lo = -np.inf, -np.inf, -np.inf
        for k in range(n_samples):
            w = trapezoid_weight(k, n_samples, dt)
            tk = k * dt
            y = 0.0
            for j in range(m):
                y += cc[j, i] * z[j]
            e = r - y
            u = kpi * e + kii * z[m]
            if store:
                Y[i, k] = y
                U[i, k] = u
            au = abs(u)
            ny = -y
            peak = au if au > peak else peak
            hi = y if y > hi else hi
            neg_lo = ny if ny > neg_lo else neg_lo
            ae = abs(e)
            ise += w * e * e
            iae += w * ae
            itae += w * tk * ae
            itse += w * tk * e * e
            for a in range(s):
                v = bd[a, i]
                for j in range(s):
                    v += Ad[a, j, i] * z[j]
                zn[a] = v
            z, zn = zn, z
        out[i, 0], out[i, 1], out[i, 2], out[i, 3] = ise, iae, itae, itse
        top[i, 0], top[i, 1], top[i, 2] = peak, hi, -neg_lo


@njit(cache=True)
def _exact_scalar3(Ad, bd, cc, kp, ki, r, n_samples, dt, out, top):
    """:func:`_exact_fused` without stores for three closed-loop states, the state in scalars.

    A state kept in a small array makes every sample wait on a store and a
    load; in scalars it stays in registers. The arithmetic is
    :func:`_exact_fused`'s, operation for operation (left to right from the
    same first term), so the results are bit-identical to it.
    """
    for i in range(bd.shape[1]):
        a00, a01, a02 = Ad[0, 0, i], Ad[0, 1, i], Ad[0, 2, i]
        a10, a11, a12 = Ad[1, 0, i], Ad[1, 1, i], Ad[1, 2, i]
        a20, a21, a22 = Ad[2, 0, i], Ad[2, 1, i], Ad[2, 2, i]
        b0, b1, b2 = bd[0, i], bd[1, i], bd[2, i]
        c0, c1 = cc[0, i], cc[1, i]
        kpi, kii = kp[i], ki[i]
        z0 = z1 = z2 = 0.0
        ise = iae = itae = itse = 0.0
        peak, hi, neg_lo = -np.inf, -np.inf, -np.inf
        for k in range(n_samples):
            w = trapezoid_weight(k, n_samples, dt)
            tk = k * dt
            y = 0.0 + c0 * z0 + c1 * z1
            e = r - y
            au = abs(kpi * e + kii * z2)
            ny = -y
            peak = au if au > peak else peak
            hi = y if y > hi else hi
            neg_lo = ny if ny > neg_lo else neg_lo
            ae = abs(e)
            ise += w * e * e
            iae += w * ae
            itae += w * tk * ae
            itse += w * tk * e * e
            z0, z1, z2 = (b0 + a00 * z0 + a01 * z1 + a02 * z2, b1 + a10 * z0 + a11 * z1 + a12 * z2,
                          b2 + a20 * z0 + a21 * z1 + a22 * z2)  # fmt: skip
        out[i, 0], out[i, 1], out[i, 2], out[i, 3] = ise, iae, itae, itse
        top[i, 0], top[i, 1], top[i, 2] = peak, hi, -neg_lo


# --------------------------------------------------------------------------- LTI with input delay


def foh(A, B, dt):
    """ZOH and first-order-hold input matrices ``(Phi, Gamma0, Gamma1)`` of ``x' = A x + B u``.

    With ``u`` linear between samples, ``x[k+1] = Phi x[k] + Gamma0 u[k] + Gamma1 (u[k+1] - u[k])``.
    """
    return input_moments(A, B, dt)[:3]


def input_moments(A, B, dt):
    """``(Phi, Gamma0, Gamma1, Gamma2)``: ``Gamma_j = int_0^dt expm(A (dt - s)) B (s/dt)^j ds``.

    The input matrices of polynomial holds: an input ``u(s) = sum_j a_j (s/dt)^j`` over one
    sample moves the state by ``sum_j Gamma_j a_j``. One ``expm`` of the augmented matrix.
    """
    m = A.shape[0]
    M = np.zeros((m + 3, m + 3))
    M[:m, :m] = A * dt
    M[:m, m] = B[:, 0] * dt
    M[m, m + 1] = 1.0
    M[m + 1, m + 2] = 1.0
    E = scipy.linalg.expm(M)
    return tuple(np.ascontiguousarray(v) for v in (E[:m, :m], E[:m, m], E[:m, m + 1], 2.0 * E[:m, m + 2]))


def delay_loop_polynomials(A, B, C, dt, nd):
    """Polynomials (highest power first) of the delay recursion's characteristic equation.

    Returns ``(open_den, num)``: the discrete loop with PI polynomial ``q(z)`` has
    characteristic polynomial ``open_den(z) + num(z) q(z)``, where
    ``open_den = det(zI - Phi) z^nd`` and ``num`` is the numerator of the
    first-order-hold plant ``C (zI - Phi)^-1 ((Gamma0 - Gamma1) + Gamma1 z)``.
    """
    Phi, G0, G1 = foh(A, B, dt)
    den, num0 = transfer_polynomials(Phi, (G0 - G1)[:, None], C)
    num1 = transfer_polynomials(Phi, G1[:, None], C)[1]
    return np.concatenate([den, np.zeros(nd)]), np.polyadd(num0, np.polymul(num1, [1.0, 0.0]))


@functools.lru_cache(maxsize=256)
def _delay_loop_polynomials(key, dt: float, nd: int):
    return delay_loop_polynomials(*from_key(key), dt, nd)


def cached_delay_loop_polynomials(A, B, C, dt, nd):
    """:func:`delay_loop_polynomials`, cached per plant and grid (it costs ~0.1 ms)."""
    return _delay_loop_polynomials(plant_key(A, B, C), float(dt), int(nd))


# an integrator root closer to z = 1 than this is judged by first-order perturbation, not by Schur-Cohn
SLOW_ROOT_SHIFT = 1e-9


def delay_loop_stable(A, B, C, kp, ki, dt, nd) -> np.ndarray:
    """True where the PI recursion of :func:`simulate_delay` is stable (Schur-Cohn test).

    PI polynomial: ``kp (z - 1) + ki dt/2 (z + 1)`` over ``(z - 1)``; with ``ki = 0``
    the integrator's root at 1 is unobservable and only ``open_den + kp num`` is judged.
    With a ``ki`` so small that the integrator's root lies within
    :data:`SLOW_ROOT_SHIFT` of 1 (beyond what the test's arithmetic resolves), the
    proportional loop is judged and the slow root by its first-order position.
    On a grid fine against the plant's poles (:func:`bench.simulation.winding.clustered`) the
    recursion's roots crowd ``z = 1`` beyond what Schur-Cohn resolves, and the argument
    principle judges instead (:mod:`bench.simulation.winding`).
    """
    key = plant_key(A, B, C)
    if winding.clustered(key, float(dt)):  # a grid so fine that the recursion below loses the roots crowding z = 1
        zero = np.zeros(len(kp))
        return winding.winding_stable(key, np.column_stack([kp, ki, zero, zero]), float(dt), int(nd))
    (base, per_kp, per_ki, p_den, p_num), den_1, num_1 = _delay_pi_rows(key, float(dt), int(nd))
    kp, ki = frozen_view(kp), frozen_view(ki)
    out = np.empty(len(kp), dtype=np.bool_)
    if len(kp) < SCHUR_BATCH_MIN:  # one kernel call and no array work here: a sequential tuner's candidate
        _delay_stable_kernel(base, per_kp, per_ki, p_den, p_num, den_1, num_1, kp, ki, float(dt), out)
        return out
    coeffs = np.empty((len(kp), len(base)))
    _delay_rows_kernel(base, per_kp, per_ki, p_den, p_num, den_1, num_1, kp, ki, float(dt), coeffs, out)
    return schur_stable(coeffs) & out  # the recursion vectorised across the candidates, the same verdicts


# a batch of at least this many delay-loop candidates runs the Schur-Cohn recursion across candidates (SIMD)
SCHUR_BATCH_MIN = 4


# numpy's error model: the shift of a loop whose proportional part cancels divides by 0 (inf or NaN, as in numpy)
@njit(cache=True, inline="always", error_model="numpy")
def _delay_row(base, per_kp, per_ki, p_den, p_num, den_1, num_1, kpi, kii, dt, row):
    """Fill ``row`` with one candidate's polynomial of :func:`delay_loop_stable`; False when its slow root is outside.

    The integrator's closed-loop root near z = 1 sits at 1 - shift, shift = ki dt num(1) / (open_den(1) + kp num(1))
    to first order; when it is too small for the Schur-Cohn arithmetic to resolve, the loop is judged as the
    proportional loop (the other roots) and the sign of the shift (the slow root inside the unit circle or not).
    The slow root is inside the unit circle when the shift is positive (judged by signs: the product may underflow).
    """
    loop_1 = den_1 + kpi * num_1
    shift = kii * dt * num_1 / loop_1
    slow = kii != 0 and abs(shift) < SLOW_ROOT_SHIFT
    if kii == 0 or slow:
        for j in range(len(base)):
            row[j] = p_den[j] + kpi * p_num[j]
    else:
        for j in range(len(base)):
            row[j] = base[j] + kpi * per_kp[j] + kii * per_ki[j]
    inward = np.sign(kii) * np.sign(num_1) * np.sign(loop_1) > 0
    return not (slow and not inward)


@njit(cache=True, error_model="numpy")
def _delay_stable_kernel(base, per_kp, per_ki, p_den, p_num, den_1, num_1, kp, ki, dt, out):
    """:func:`delay_loop_stable` one candidate at a time: its row (:func:`_delay_row`), then :func:`_schur_kernel`."""
    row = np.empty((1, len(base)))
    verdict = np.empty(1, dtype=np.bool_)
    for i in range(len(kp)):
        keep = _delay_row(base, per_kp, per_ki, p_den, p_num, den_1, num_1, kp[i], ki[i], dt, row[0])
        _schur_kernel(row, verdict)
        out[i] = verdict[0] and keep


@njit(cache=True, error_model="numpy")
def _delay_rows_kernel(base, per_kp, per_ki, p_den, p_num, den_1, num_1, kp, ki, dt, coeffs, keep):
    """Every candidate's row of :func:`delay_loop_stable` into ``coeffs``, and whether its slow root is inside."""
    for i in range(len(kp)):
        keep[i] = _delay_row(base, per_kp, per_ki, p_den, p_num, den_1, num_1, kp[i], ki[i], dt, coeffs[i])


@functools.lru_cache(maxsize=256)
def _delay_pi_rows(key, dt: float, nd: int) -> tuple[tuple[np.ndarray, ...], float, float]:
    """Rows ``(base, per_kp, per_ki, open_den, num)`` of :func:`delay_loop_stable`, padded to one width, and
    ``open_den(1)``, ``num(1)``: the PI loop's polynomial is ``base + kp per_kp + ki per_ki``, the proportional
    loop's ``open_den + kp num``. Cached per plant and grid (numpy's polynomial helpers cost ~0.1 ms a call)."""
    open_den, num = _delay_loop_polynomials(key, dt, nd)
    width = len(open_den) + 1  # the PI loop's polynomial has degree m + nd + 1

    def padded(poly):
        row = np.concatenate([np.zeros(width - len(poly)), poly])
        row.flags.writeable = False
        return row

    rows = (padded(np.polymul(open_den, [1.0, -1.0])), padded(np.polymul(num, [1.0, -1.0])),
            padded(np.polymul(num, [0.5 * dt, 0.5 * dt])), padded(open_den), padded(num))  # fmt: skip
    return rows, float(open_den.sum()), float(num.sum())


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
        a, b = p, q
        while ok and deg > 0:
            k = a[0] / a[deg]
            if not abs(k) < 1.0:
                ok = False
                break
            scale = 1.0 / (a[deg] * (1.0 - k * k))
            for j in range(deg):  # (p - k p*) / z, normalised to a monic polynomial
                b[j] = (a[j + 1] - k * a[deg - 1 - j]) * scale
            deg -= 1
            a, b = b, a
        out[i] = ok


# numpy's error model: a polynomial whose verdict is known keeps being updated (the block runs on) and may divide by 0
@njit(cache=True, error_model="numpy")
def _schur_batch_kernel(coeffs, out):
    """:func:`_schur_kernel` for polynomials of full degree (nonzero leading coefficient), candidates inner.

    A block of polynomials runs the recursion together, one pass over the block
    per coefficient, so the compiler vectorises across them; a polynomial's
    arithmetic is the scalar kernel's, operation for operation, so its verdict
    is the same. A block stops as soon as every verdict in it is known.
    """
    n_poly, width = coeffs.shape
    deg0 = width - 1
    for start in range(0, n_poly, BLOCK):
        n = min(BLOCK, n_poly - start)
        a = np.empty((width, n))
        b = np.empty((width, n))
        for j in range(width):  # ascending powers
            for i in range(n):
                a[j, i] = coeffs[start + i, deg0 - j]
        ok = np.ones(n, dtype=np.bool_)
        k = np.empty(n)
        scale = np.empty(n)
        for deg in range(deg0, 0, -1):
            for i in range(n):
                k[i] = a[0, i] / a[deg, i]
                scale[i] = 1.0 / (a[deg, i] * (1.0 - k[i] * k[i]))
            alive = False
            for i in range(n):
                ok[i] = ok[i] and abs(k[i]) < 1.0
                alive = alive or ok[i]
            if not alive:
                break
            for j in range(deg):  # (p - k p*) / z, normalised to a monic polynomial
                for i in range(n):
                    b[j, i] = (a[j + 1, i] - k[i] * a[deg - 1 - j, i]) * scale[i]
            a, b = b, a
        for i in range(n):
            out[start + i] = ok[i]


def schur_stable(coeffs) -> np.ndarray:
    """True where every root of a real polynomial lies strictly inside the unit circle.

    ``coeffs`` has one polynomial per row, highest power first (leading zeros
    allowed). The Schur-Cohn recursion: a reflection coefficient of modulus >= 1
    means a root on or outside the circle. Rows of full degree run batched
    (:func:`_schur_batch_kernel`), the others one at a time, with the same verdicts.
    """
    coeffs = np.ascontiguousarray(np.atleast_2d(np.asarray(coeffs, dtype=float)))
    out = np.zeros(len(coeffs), dtype=np.bool_)
    full = coeffs[:, 0] != 0.0 if coeffs.shape[1] else np.zeros(len(coeffs), dtype=np.bool_)
    if full.all():
        _schur_batch_kernel(coeffs, out)
    elif full.any():
        verdict = np.zeros(int(full.sum()), dtype=np.bool_)
        _schur_batch_kernel(np.ascontiguousarray(coeffs[full]), verdict)
        out[full] = verdict
        rest = np.zeros(len(coeffs) - len(verdict), dtype=np.bool_)
        _schur_kernel(np.ascontiguousarray(coeffs[~full]), rest)
        out[~full] = rest
    else:
        _schur_kernel(coeffs, out)
    return out


def simulate_delay(inst: LTIInstance, X, *, n_samples, dt, r, d, store) -> Simulation:
    """Fixed (continuous) PI around an LTI plant with an input delay; see the module docstring."""
    n = len(X)
    integrals, Y, U = _allocate(n, n_samples, store)
    maxima = _allocate_maxima(n)
    Phi, G0, G1, c, nd, stable = delay_inputs(inst, X, dt)
    _delay_kernel(Phi, G0, G1, c, controller_rows(X), stable, r, d, n_samples, dt, nd, store, Y, U, integrals, maxima)
    return _result(sample_times(n_samples, dt), integrals, stable, Y, U, r, d, store, maxima)


def delay_inputs(inst, X, dt):
    """``(Phi, G0, G1, c, nd, stable)`` of :func:`_delay_kernel` for one plant instance (``stable``: the Schur-Cohn verdict)."""
    nd = delay_in_samples(inst.delay, dt)
    stable = finite_rows(X)
    if stable.any():
        stable[stable] = delay_loop_stable(inst.A, inst.B, inst.C, X[stable, 0], X[stable, 1], dt, nd)
    Phi, G0, G1 = (M.copy() for M in _cached_foh(plant_key(inst.A, inst.B, inst.C), float(dt)))
    return Phi, G0, G1, inst.C[0].copy(), nd, stable


@functools.lru_cache(maxsize=256)
def _cached_foh(key, dt: float):
    """:func:`foh` per plant and grid (its ``expm`` costs tens of microseconds, most of a one-candidate call)."""
    A, B, _ = from_key(key)
    return foh(A, B, dt)


# candidates per block of the batched recursions (their state stays in the L1 cache)
BLOCK = 64


@njit(cache=True)
def _delay_kernel(Phi, G0, G1, c, P, stable, r, d, n_samples, dt, nd, store, Y, U, out, top):
    idx = np.flatnonzero(stable)
    for start in range(0, len(idx), BLOCK):
        rows = idx[start : start + BLOCK]
        if store:  # a literal flag: the loop without stores has no branch
            _delay_block(Phi, G0, G1, c, P, rows, r, d, n_samples, dt, nd, True, Y, U, stable, out, top)
        elif len(rows) < SIMD_WIDTH:
            _delay_narrow(Phi, G0, G1, c, P, rows, r, d, n_samples, dt, nd, stable, out, top)
        else:
            _delay_block(Phi, G0, G1, c, P, rows, r, d, n_samples, dt, nd, False, Y, U, stable, out, top)


@njit(cache=True, inline="always")
def _delay_block(Phi, G0, G1, c, P, rows, r, d, n_samples, dt, nd, store, Y, U, stable, out, top):
    """The delay recursion for candidates ``rows``: samples outer, candidates inner (the SIMD axis).

    Each candidate's arithmetic is that of a one-candidate run, whatever the block.
    A loop whose output leaves the divergence band is marked unstable at the end.
    """
    n = len(rows)
    m = Phi.shape[0]
    kp = np.empty(n)
    ki = np.empty(n)
    for i in range(n):
        kp[i] = P[rows[i], 0]
        ki[i] = P[rows[i], 1]
    limit = DIVERGENCE * max(abs(r), abs(d), 1e-12)
    ring = nd + 1  # holds u[k - nd] .. u[k]
    x = np.zeros((m, n))
    xn = np.empty((m, n))
    buf = np.zeros((ring, n))
    e = np.empty(n)
    e_prev = np.zeros(n)
    integ = np.zeros(n)
    left = np.zeros(n)
    slope = np.zeros(n)
    acc = np.zeros((4, n))  # ISE, IAE, ITAE, ITSE
    ext = running_maxima(n)
    diverged = np.zeros(n, dtype=np.bool_)
    head = tail = 0  # where u[k] goes, where u[k - nd] is (by increment: an integer division costs ~12 %)
    for k in range(n_samples):
        w = trapezoid_weight(k, n_samples, dt)
        tk = k * dt
        for i in range(n):
            e[i] = 0.0
        for j in range(m):  # e holds y for a moment
            for i in range(n):
                e[i] += c[j] * x[j, i]
        half = 0.5 * dt if k > 0 else 0.0  # trapezoidal integral of e; nothing before t = 0
        for i in range(n):
            y = e[i]
            diverged[i] |= not (abs(y) < limit)  # no short circuit: the loop stays branch-free
            ei = r - y
            if store:
                Y[rows[i], k] = y
            integ[i] += half * (e_prev[i] + ei)
            u = kp[i] * ei + ki[i] * integ[i]
            buf[head, i] = u
            e_prev[i] = ei
            accumulate(acc, i, w, tk, ei)
            track(ext, i, u, y)
            if store:
                U[rows[i], k] = u
        # the plant sees (u + d)(t - delay): zero before the delay (u and d jump at t = 0),
        # then linear between samples k - nd and k - nd + 1, both already computed
        if k >= nd:
            nxt = tail + 1 if tail + 1 < ring else 0
            for i in range(n):
                left[i] = buf[tail, i]
                slope[i] = buf[nxt, i] - left[i]
                left[i] += d
            tail = nxt
        head = head + 1 if head + 1 < ring else 0
        for a in range(m):
            for i in range(n):
                xn[a, i] = G0[a] * left[i] + G1[a] * slope[i]
            for b in range(m):
                for i in range(n):
                    xn[a, i] += Phi[a, b] * x[b, i]
        x, xn = xn, x
    for i in range(n):
        if diverged[i]:
            stable[rows[i]] = False
            continue
        for q in range(4):
            out[rows[i], q] = acc[q, i]
        store_maxima(ext, i, top, rows[i])


@njit(cache=True, inline="always")
def _delay_narrow(Phi, G0, G1, c, P, rows, r, d, n_samples, dt, nd, stable, out, top):
    """:func:`_delay_block` without stores for a block too narrow for SIMD, one candidate after the other.

    A block of one candidate pays for the block's arrays on every sample; here the
    error, the integral, the held input and the integrals and maxima are scalars
    (in registers). The arithmetic is :func:`_delay_block`'s, operation for
    operation, so the results are bit-identical to it.
    """
    m = Phi.shape[0]
    limit = DIVERGENCE * max(abs(r), abs(d), 1e-12)
    ring = nd + 1
    x = np.empty(m)
    xn = np.empty(m)
    buf = np.empty(ring)
    for row in rows:
        kp, ki = P[row, 0], P[row, 1]
        x[:] = 0.0
        buf[:] = 0.0
        e_prev = integ = left = slope = 0.0
        ise = iae = itae = itse = 0.0
        peak, hi, neg_lo = -np.inf, -np.inf, -np.inf
        diverged = False
        head = tail = 0
        for k in range(n_samples):
            w = trapezoid_weight(k, n_samples, dt)
            tk = k * dt
            y = 0.0
            for j in range(m):
                y += c[j] * x[j]
            half = 0.5 * dt if k > 0 else 0.0
            diverged |= not (abs(y) < limit)
            e = r - y
            integ += half * (e_prev + e)
            u = kp * e + ki * integ
            buf[head] = u
            e_prev = e
            ae = abs(e)
            ise += w * e * e
            iae += w * ae
            itae += w * tk * ae
            itse += w * tk * e * e
            au = abs(u)
            ny = -y
            peak = au if au > peak else peak
            hi = y if y > hi else hi
            neg_lo = ny if ny > neg_lo else neg_lo
            if k >= nd:
                nxt = tail + 1 if tail + 1 < ring else 0
                left = buf[tail]
                slope = buf[nxt] - left
                left += d
                tail = nxt
            head = head + 1 if head + 1 < ring else 0
            for a in range(m):
                v = G0[a] * left + G1[a] * slope
                for b in range(m):
                    v += Phi[a, b] * x[b]
                xn[a] = v
            x, xn = xn, x
        if diverged:
            stable[row] = False
            continue
        out[row, 0], out[row, 1], out[row, 2], out[row, 3] = ise, iae, itae, itse
        top[row, 0], top[row, 1], top[row, 2] = peak, hi, -neg_lo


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
    """The schedule as plain arrays for the kernels (a 1x1 table of ones for a fixed PI).

    The tables are read-only whatever the schedule's, so every schedule shares one compiled kernel
    (:func:`frozen_view`), and on the sampled path a fixed PI shares it too.
    """
    if schedule is None:
        return False, (-1.0, 2.0, -1.0, 2.0), FIXED_TABLE, FIXED_TABLE
    (e0, e1), (c0, c1) = schedule.e_range, schedule.ec_range
    ne, nc = schedule.kp_table.shape
    geometry = (float(e0), (e1 - e0) / (ne - 1), float(c0), (c1 - c0) / (nc - 1))  # floats: one type, as the tables
    return True, geometry, frozen_view(schedule.kp_table), frozen_view(schedule.ki_table)


def frozen_view(a) -> np.ndarray:
    """``a`` as a read-only C-contiguous float array: a view, with no copy when ``a`` already is C-contiguous float.

    numba compiles a kernel once per argument type, and a read-only array is a type of its own: an input that is
    read-only on some calls (a cached or a frozen array) and writable on others would compile the kernel twice, a
    cost of tens of seconds on the exact path. The inputs that callers hand over either way (the candidates of
    the exact path, a schedule's tables, the gains of the stability tests) go to the kernels through this view.
    The caller's own array keeps its flags.
    """
    view = np.ascontiguousarray(a, dtype=float)
    if view.flags.writeable:
        view = view.view()
        view.setflags(write=False)
    return view


FIXED_TABLE = np.frombuffer(np.ones(1).tobytes()).reshape(1, 1)  # a fixed PI's "schedule": the gains times one
# (its memory is immutable bytes: no caller can make it writable again and change every later fixed PI)


def controller_rows(X: np.ndarray) -> np.ndarray:
    """Rows ``(kp0, ki0, ke, kec)`` for :func:`pi_step` (``ke = kec = 1`` for a fixed PI; non-finite -> 0)."""
    n = len(X)
    P = np.hstack([X[:, :2], X[:, 2:4] if X.shape[1] >= 4 else np.ones((n, 2))])
    return np.ascontiguousarray(np.where(np.isfinite(P), P, 0.0))


# Weights (alpha, beta, gamma) of the integral I[k] = I[k-1] + dt (alpha f[k] + beta f[k-1] + gamma f[k-2]),
# f = Ki e, at k = 0 (I[0] = 0), k = 1 and k >= 2: rectangle (digital PI), trapezoid, Adams-Moulton 3.
RECTANGLE = ((0.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 1.0, 0.0))
TRAPEZOID = ((0.0, 0.0, 0.0), (0.5, 0.5, 0.0), (0.5, 0.5, 0.0))
ADAMS_MOULTON3 = ((0.0, 0.0, 0.0), (0.5, 0.5, 0.0), (5.0 / 12.0, 8.0 / 12.0, -1.0 / 12.0))


@dataclass(frozen=True)
class SampledRecursion:
    """The sampled kernel's plant and integral on one grid (see :func:`sampled_recursion`).

    The state part ``z`` advances as ``z[k+1] = Phi z[k] + H_now[q] w[k] + H_back[q] w[k-1]
    + H_left w[k-nd] + H_right w[k-nd+1]`` with ``w = u + d`` and ``q = min(k, 2)``; the output
    is ``y[k] = C z[k] + g[q] w[k]``; ``weights[q]`` are ``dt (alpha, beta, gamma)`` of the integral.
    """

    Phi: np.ndarray
    H_now: np.ndarray  # (3, m)
    H_back: np.ndarray  # (3, m)
    H_left: np.ndarray  # (m,)
    H_right: np.ndarray  # (m,)
    g: np.ndarray  # (3,)
    weights: np.ndarray  # (3, 3)
    bdf2: bool  # the scheduled PI's rate of change of error to second order (else the backward difference)


def sampled_recursion(A, B, C, dt, nd, digital=False) -> SampledRecursion:
    """The sampled kernel's recursion: a continuous PI to second or third order in dt, or a digital PI.

    * continuous, no delay -- the control is interpolated between samples by a
      quadratic through ``w[k-1], w[k], w[k+1]`` (linear over the first sample) and
      the integral is Adams-Moulton 3: third order in dt. The output at sample k
      depends on the control of sample k through the hold (``g != 0``).
    * continuous, with a delay -- first-order hold between ``w[k-nd]`` and
      ``w[k-nd+1]``, trapezoidal integral: the delay path's recursion.
    * digital -- zero-order hold and a rectangular integral: a PI that really
      runs at dt (first order in dt: an effective dt/2 lag).
    """
    Phi, G0, G1, G2 = input_moments(A, B, dt)
    c = C[0]
    m = len(G0)
    zero = np.zeros(m)
    H_now, H_back, g = np.zeros((3, m)), np.zeros((3, m)), np.zeros(3)
    H_left, H_right = zero, zero
    if digital:
        weights = RECTANGLE
        if nd == 0:
            H_now[:] = G0
        else:
            H_left = G0
    elif nd == 0:
        weights = ADAMS_MOULTON3
        # quadratic hold over [k, k+1] for k >= 1: w[k-1], w[k], w[k+1] weigh Q_back, Q_mid, Q_next
        Q_back, Q_mid, Q_next = (G2 - G1) / 2.0, G0 - G2, (G1 + G2) / 2.0
        # x[k] = z[k] + carried w[k]: nothing at k = 0, G1 from the linear first sample, then Q_next
        carried = (zero, G1, Q_next)
        mids = (G0 - G1, Q_mid, Q_mid)
        for q in range(3):
            H_now[q] = Phi @ carried[q] + mids[q]
            H_back[q] = Q_back if q > 0 else zero
            g[q] = c @ carried[q]
    else:
        weights = TRAPEZOID
        H_left, H_right = G0 - G1, G1
    contiguous = np.ascontiguousarray
    return SampledRecursion(Phi=contiguous(Phi), H_now=H_now, H_back=H_back, H_left=contiguous(H_left),
                            H_right=contiguous(H_right), g=g, weights=dt * np.array(weights), bdf2=not digital)  # fmt: skip


def simulate_sampled(inst: LTIInstance, X, *, schedule, n_samples, dt, r, d, store, digital=False) -> Simulation:
    """(Scheduled) PI around an LTI plant, with delay and actuator limit, on the sample grid.

    The continuous PI ``u = Kp(t) e + I``, ``I' = Ki(t) e`` by :func:`sampled_recursion`
    (what :func:`simulate` uses), or with ``digital=True`` a digital PI at dt.
    """
    n = len(X)
    t = sample_times(n_samples, dt)
    integrals, Y, U = _allocate(n, n_samples, store)
    maxima = _allocate_maxima(n)
    stable = finite_rows(X)
    nd = delay_in_samples(inst.delay, dt)
    rec = sampled_recursion(inst.A, inst.B, inst.C, dt, nd, digital)
    P = controller_rows(X)
    scheduled, geometry, Tp, Ti = schedule_arrays(schedule)
    _sampled_kernel(
        rec.Phi, rec.H_now, rec.H_back, rec.H_left, rec.H_right, rec.g, rec.weights, rec.bdf2, inst.C[0].copy(), P, stable,
        scheduled, geometry, Tp, Ti, r, d, n_samples, dt, nd, float(inst.u_limit), store, Y, U, integrals, maxima,
    )  # fmt: skip
    return _result(t, integrals, stable, Y, U, r, d, store, maxima)


@njit(cache=True, inline="always")
def bilinear_pair(Tp, Ti, x0, dx, y0, dy, x, y):
    """Bilinear interpolation in two tables on one uniform grid, inputs clipped to the grid.

    The cell and its weights are found once for both tables.
    """
    nx, ny = Tp.shape
    fx = min(max((x - x0) * (1.0 / dx), 0.0), nx - 1.0)
    fy = min(max((y - y0) * (1.0 / dy), 0.0), ny - 1.0)
    i = min(int(fx), nx - 2) if nx > 1 else 0
    j = min(int(fy), ny - 2) if ny > 1 else 0
    ax = fx - i
    ay = fy - j
    if nx == 1 and ny == 1:
        return Tp[0, 0], Ti[0, 0]
    w00 = (1 - ax) * (1 - ay)
    w10 = ax * (1 - ay)
    w01 = (1 - ax) * ay
    w11 = ax * ay
    return (Tp[i, j] * w00 + Tp[i + 1, j] * w10 + Tp[i, j + 1] * w01 + Tp[i + 1, j + 1] * w11,
            Ti[i, j] * w00 + Ti[i + 1, j] * w10 + Ti[i, j + 1] * w01 + Ti[i + 1, j + 1] * w11)  # fmt: skip


@njit(cache=True, inline="always")
def scheduled_gains(e, e_prev, kp0, ki0, ke, kec, geometry, Tp, Ti, dt):
    """``(Kp, Ki)`` of the scheduled PI at error ``e``, its rate of change ``ec = (e - e_prev)/dt``.

    ``Kp = kp0*kp(ke*e, kec*ec)/3`` and ``Ki = ki0*ki(...)/3``; the tables are
    centred on 3. ``e_prev`` is the previous sample's error (the backward
    difference) or the point that makes ``ec`` the second-order one. Divisions by
    loop constants are written as products (the compiler hoists the reciprocals).
    """
    ec = (e - e_prev) * (1.0 / dt)
    mp, mi = bilinear_pair(Tp, Ti, geometry[0], geometry[1], geometry[2], geometry[3], ke * e, kec * ec)
    return kp0 * (1.0 / 3.0) * mp, ki0 * (1.0 / 3.0) * mi


@njit(cache=True, inline="always")
def integrating(u, v, e):
    """Conditional integration: the integral runs unless the output is saturated and ``e`` would drive it further."""
    return u == v or (v > u and e < 0) or (v < u and e > 0)


@njit(cache=True, inline="always")
def pi_step(e, e_prev, integ, kp0, ki0, ke, kec, scheduled, geometry, Tp, Ti, dt, u_limit):
    """One sample of a digital (scheduled) PI at dt; returns ``(u, new integral)``.

    Scheduled: the gains of :func:`scheduled_gains`, the integral accumulates
    ``Ki(t) e dt`` (bumpless). A fixed PI uses ``kp0, ki0``. Anti-windup by
    :func:`integrating`. The controller of a plant whose PI really is digital
    (the grinding servo's 1 kHz loop).
    """
    kp = kp0
    ki = ki0
    if scheduled:
        kp, ki = scheduled_gains(e, e_prev, kp0, ki0, ke, kec, geometry, Tp, Ti, dt)
    v = kp * e + integ
    u = min(max(v, -u_limit), u_limit)
    if integrating(u, v, e):
        integ += ki * e * dt
    return u, integ


@njit(cache=True, inline="always")
def pid_step(r, e, integ, dterm, v_prev, kp, ki, kd, tf, b, c, dt, u_limit):
    """One sample of a digital PID at dt; returns ``(u, new integral, new derivative term, c r - y)``.

    ``u = kp (b r - y) + I + D``: the integral accumulates ``ki e dt`` after the
    sample (forward Euler, as :func:`pi_step`), with :func:`integrating` as
    anti-windup; the derivative term is the backward-Euler discretisation of
    ``kd s/(tf s + 1)`` on ``v = c r - y``, ``D[k] = (tf D[k-1] + kd (v[k] - v[k-1]))/(tf + dt)``
    (MATLAB's ``pid2`` with ``IFormula = DFormula = 'BackwardEuler'`` for D and
    ``'ForwardEuler'`` for I); ``v`` is 0 before ``t = 0``. The error is on the
    measured output, ``e = r - y``.
    """
    y = r - e
    v = c * r - y
    dterm = (tf * dterm + kd * (v - v_prev)) / (tf + dt)
    demand = kp * (b * r - y) + integ + dterm
    u = min(max(demand, -u_limit), u_limit)
    if integrating(u, demand, e):
        integ += ki * e * dt
    return u, integ, dterm, v


@njit(cache=True)
def still_growing(late_max, last_max, amplitude):
    """The sampled-data instability test: the error envelope grows over the last tenth."""
    return last_max > SETTLED_BAND * amplitude and last_max > late_max


@njit(cache=True)
def _sampled_kernel(Phi, H_now, H_back, H_left, H_right, g, weights, bdf2, c, P, stable, scheduled, geometry, Tp, Ti,
                    r, d, n_samples, dt, nd, u_limit, store, Y, U, out, top):  # fmt: skip
    idx = np.flatnonzero(stable)
    for start in range(0, len(idx), BLOCK):
        rows = idx[start : start + BLOCK]
        # a literal flag lets the compiler drop the schedule lookup of a fixed PI
        if scheduled:
            _sampled_block(Phi, H_now, H_back, H_left, H_right, g, weights, bdf2, c, P, rows, True, geometry, Tp, Ti,
                           r, d, n_samples, dt, nd, u_limit, store, Y, U, stable, out, top)  # fmt: skip
        else:
            _sampled_block(Phi, H_now, H_back, H_left, H_right, g, weights, bdf2, c, P, rows, False, geometry, Tp, Ti,
                           r, d, n_samples, dt, nd, u_limit, store, Y, U, stable, out, top)  # fmt: skip


@njit(cache=True, inline="always")
def _sampled_block(Phi, H_now, H_back, H_left, H_right, g, weights, bdf2, c, P, rows, scheduled, geometry, Tp, Ti,
                   r, d, n_samples, dt, nd, u_limit, store, Y, U, stable, out, top):  # fmt: skip
    """The recursion of :class:`SampledRecursion` for candidates ``rows``, samples outer and candidates inner.

    The loops are independent, so the processor overlaps their long serial chains
    (output, error, table lookup, control, state); each candidate's arithmetic is
    that of a one-candidate run. A diverged loop stops being updated.

    Per sample: the output without this sample's control, ``y0 = c z``; the control
    ``u = sat(v)``, ``v = K e + base`` (``K = Kp + dt alpha Ki``, ``base`` the integral
    without this sample), and the error ``e = r - y0 - g (u + d)``, solved together:
    ``v = (K e0 + base)/(1 + K g)``. The scheduled gains are looked up at the error
    the previous control would give (it differs from the final one by O(dt^2)).
    A sample whose output is saturated with the error driving it further adds no
    ``Ki e`` to the integral (conditional integration). A loop with ``1 + K g <= 0``
    (gains far beyond any box) counts as diverged.
    """
    n = len(rows)
    m = Phi.shape[0]
    amplitude = max(abs(r), abs(d), 1e-12)
    window = max(n_samples // 10, 1)
    z = np.zeros((m, n))
    zn = np.empty((m, n))
    ring = nd + 1  # holds w[k - nd] .. w[k], w = u + d
    buf = np.zeros((ring, n))
    head = tail = 0
    integ = np.zeros(n)
    f1 = np.zeros(n)  # Ki e of the last two samples (0 where the integral was held)
    f2 = np.zeros(n)
    e_prev = np.zeros(n)
    e_prev2 = np.zeros(n)
    w_now = np.zeros(n)
    w_back = np.zeros(n)
    left = np.zeros(n)
    right = np.zeros(n)
    acc = np.zeros((4, n))  # ISE, IAE, ITAE, ITSE
    late_max = np.zeros(n)
    last_max = np.zeros(n)
    ext = running_maxima(n)
    alive = np.ones(n, dtype=np.bool_)
    for k in range(n_samples):
        wk = trapezoid_weight(k, n_samples, dt)
        tk = k * dt
        q = min(k, 2)
        gk = g[q]
        alpha, beta, gamma = weights[q, 0], weights[q, 1], weights[q, 2]
        for i in range(n):
            if not alive[i]:
                continue
            y0 = 0.0
            for j in range(m):
                y0 += c[j] * z[j, i]
            e0 = r - y0 - gk * d
            row = rows[i]
            kp = P[row, 0]
            ki = P[row, 1]
            if scheduled:
                e_pred = e0 - gk * (w_now[i] - d)  # the error if the control stayed where it was
                # de/dt at this sample: second order, (3 e - 4 e1 + e2)/(2 dt) = (e - e_back)/dt, or backward
                if bdf2 and k > 1:
                    e_back = 2.0 * e_prev[i] - 0.5 * (e_pred + e_prev2[i])
                else:
                    e_back = e_prev[i] if k > 0 else e_pred
                kp, ki = scheduled_gains(e_pred, e_back, kp, ki, P[row, 2], P[row, 3], geometry, Tp, Ti, dt)
            base = integ[i] + beta * f1[i] + gamma * f2[i]
            gain = kp + alpha * ki
            den = 1.0 + gain * gk
            v = (gain * e0 + base) / den
            u = min(max(v, -u_limit), u_limit)
            e = e0 - gk * u
            if u != v:
                v = gain * e + base
            y = r - e
            if not (abs(y) < DIVERGENCE * amplitude and den > 0.0):
                alive[i] = False
                continue
            ae = accumulate(acc, i, wk, tk, e)
            track(ext, i, u, y)
            # written out, not a helper: an inline helper for these four lines doubled the kernel's cost
            if k >= n_samples - window:
                last_max[i] = max(last_max[i], ae)
            elif k >= n_samples - 2 * window:
                late_max[i] = max(late_max[i], ae)
            f = ki * e if integrating(u, v, e) else 0.0
            integ[i] = base + alpha * f
            f2[i] = f1[i]
            f1[i] = f
            if store:
                Y[row, k] = y
                U[row, k] = u
            w_back[i] = w_now[i]
            w_now[i] = u + d
            e_prev2[i] = e_prev[i]
            e_prev[i] = e
            if nd > 0:
                buf[head, i] = w_now[i]
        if nd > 0:
            # the plant sees w(t - delay): zero before the delay, then linear between w[k-nd] and w[k-nd+1]
            if k >= nd:
                nxt = tail + 1 if tail + 1 < ring else 0
                for i in range(n):
                    left[i] = buf[tail, i]
                    right[i] = buf[nxt, i]
                tail = nxt
            head = head + 1 if head + 1 < ring else 0
        for i in range(n):
            if not alive[i]:
                continue
            for a in range(m):
                if nd > 0:
                    v = H_left[a] * left[i] + H_right[a] * right[i]
                else:
                    v = H_now[q, a] * w_now[i] + H_back[q, a] * w_back[i]
                for b in range(m):
                    v += Phi[a, b] * z[b, i]
                zn[a, i] = v
            for a in range(m):
                z[a, i] = zn[a, i]
    for i in range(n):
        if not alive[i] or still_growing(late_max[i], last_max[i], amplitude):
            stable[rows[i]] = False
            continue
        for q in range(4):
            out[rows[i], q] = acc[q, i]
        store_maxima(ext, i, top, rows[i])


# --------------------------------------------------------------------------- nonlinear plants


def simulate_nonlinear(inst: NonlinearInstance, X, *, schedule, n_samples, dt, r, d, store, controller="pi") -> Simulation:
    """A digital (scheduled) PI or PID at dt around a nonlinear plant's dynamics (:mod:`bench.simulation.dynamics`).

    Per sample and candidate: the plant's outputs, the error of ``y`` into the
    integrals and the stability test, the controller on the measured output
    (:func:`pi_step` or :func:`pid_step`: limit and anti-windup), the running maxima of ``|u|``
    and ``y``, then the plant's update, or four
    evaluations of its rate (Runge-Kutta 4), with the control delayed by
    ``inst.delay``.
    """
    model = inst.model
    X = np.atleast_2d(np.asarray(X, dtype=float))
    n = len(X)
    t = sample_times(n_samples, dt)
    integrals, Y, U = _allocate(n, n_samples, store)
    maxima = _allocate_maxima(n)
    stable = finite_rows(X)
    x0, u0, y0 = model.start(r, d)
    continuous = model.rate is not None
    if controller in PID_FAMILIES:
        from bench.simulation.pid import pid_rows

        P, law = pid_rows(X, controller), "pid"
        _, geometry, Tp, Ti = schedule_arrays(None)
    else:
        P = controller_rows(X)
        scheduled, geometry, Tp, Ti = schedule_arrays(schedule)
        law = "scheduled" if scheduled else "pi"
    kernel = nonlinear_kernel(model.output, model.rate if continuous else model.update, continuous, law)
    kernel(model.grid_data(t, dt), np.array(x0, dtype=float), float(u0), float(y0), P, stable, geometry, Tp, Ti, r, d,
           n_samples, dt, delay_in_samples(inst.delay, dt), float(inst.u_limit), 1.0 + float(model.growth_tolerance),
           store, Y, U, integrals, maxima)  # fmt: skip
    return _result(t, integrals, stable, Y, U, r, d, store, maxima)


NONLINEAR_LAWS = ("pi", "scheduled", "pid")


@functools.cache
def nonlinear_kernel(output, step, continuous: bool, law: str):
    """The engine's loop compiled around one plant's ``output`` and ``update`` (or ``rate``) and one control law.

    A generated kernel per plant, not the plant's functions passed as
    arguments: numba inlines them into the loop (they are compiled with
    ``inline="always"`` by :func:`bench.simulation.dynamics.jit`), as fast as a loop
    written by hand for the plant (passed as arguments, they cost twice as
    much), and the plant functions' stable identity lets numba's on-disk cache
    serve the kernel to every process. One kernel per ``law`` of
    :data:`NONLINEAR_LAWS` (fixed PI, scheduled PI, PID), each with its law as a
    constant, not one kernel with a branch per law: numba compiles only the laws
    a process runs, and compiles the three apart faster than one function
    holding all three.
    """
    if law not in NONLINEAR_LAWS:
        raise ValueError(f"unknown control law {law!r}: one of {', '.join(NONLINEAR_LAWS)}")
    scheduled, derivative = law == "scheduled", law == "pid"

    # the closure holds only the plant's functions and constants: numba's cache key pickles it, and the plant's
    # functions have a stable identity where the engine's dispatchers (the advance rules) would not
    def kernel(data, x0, u0, y0, P, stable, geometry, Tp, Ti, r, d, n_samples, dt, nd, u_limit, growth, store, Y, U, out,
               top):  # fmt: skip
        idx = np.flatnonzero(stable)
        for start in range(0, len(idx), BLOCK):
            rows = idx[start : start + BLOCK]
            # constant flags: the compiler drops the schedule lookup of a fixed PI (2x faster) and the PID's filter
            if continuous:
                _nonlinear_block(output, step, _advance_by_rk4, True, data, x0, u0, y0, P, rows, scheduled, derivative,
                                 geometry, Tp, Ti, r, d, n_samples, dt, nd, u_limit, growth, store, Y, U, stable, out,
                                 top)  # fmt: skip
            else:
                _nonlinear_block(output, step, _advance_by_map, False, data, x0, u0, y0, P, rows, scheduled, derivative,
                                 geometry, Tp, Ti, r, d, n_samples, dt, nd, u_limit, growth, store, Y, U, stable, out,
                                 top)  # fmt: skip

    # a name per law and rule: each gets its own index file in numba's cache, which two processes then do not
    # rewrite at once for different kernels
    kernel.__name__ = kernel.__qualname__ = f"nonlinear_{law}_{'rk4' if continuous else 'map'}_kernel"
    return njit(cache=True)(kernel)


@njit(cache=True, inline="always")
def _advance_by_map(update, x, i, u, d, k, data, x_next, k1, k2, k3, k4, stage, dt):
    """The next state of candidate i by the plant's own map over one sample."""
    update(x, i, u, d, k, data, x_next)


@njit(cache=True, inline="always")
def _advance_by_rk4(rate, x, i, u, d, k, data, x_next, k1, k2, k3, k4, stage, dt):
    """The next state of candidate i by the classic Runge-Kutta 4 rule on the plant's rate, ``u``, ``d`` and sample k held."""
    m = x.shape[0]
    rate(x, i, u, d, k, data, k1)
    for a in range(m):
        stage[a, i] = x[a, i] + 0.5 * dt * k1[a, i]
    rate(stage, i, u, d, k, data, k2)
    for a in range(m):
        stage[a, i] = x[a, i] + 0.5 * dt * k2[a, i]
    rate(stage, i, u, d, k, data, k3)
    for a in range(m):
        stage[a, i] = x[a, i] + dt * k3[a, i]
    rate(stage, i, u, d, k, data, k4)
    for a in range(m):
        x_next[a, i] = x[a, i] + dt / 6.0 * (k1[a, i] + 2.0 * k2[a, i] + 2.0 * k3[a, i] + k4[a, i])


@njit(cache=True, inline="always")
def _nonlinear_block(output, step, advance, stages, data, x0, u0, y0, P, rows, scheduled, derivative, geometry, Tp, Ti,
                     r, d, n_samples, dt, nd, u_limit, growth, store, Y, U, stable, out, top):  # fmt: skip
    """The closed loops of candidates ``rows``, samples outer and candidates inner.

    The loops are independent, so the processor overlaps their serial chains;
    each candidate's arithmetic is that of a one-candidate run. A diverged loop
    stops being updated. The outputs are taken relative to ``y0`` and the
    integral starts at ``u0`` (the load scenario's equilibrium, or zero).
    """
    n = len(rows)
    m = len(x0)
    amplitude = max(abs(r), abs(d), 1e-12)
    window = max(n_samples // 10, 1)
    x = np.empty((m, n))
    for i in range(n):
        for a in range(m):
            x[a, i] = x0[a]
    xn = np.empty((m, n))
    width = n if stages else 0  # the Runge-Kutta stages
    k1 = np.empty((m, width))
    k2 = np.empty((m, width))
    k3 = np.empty((m, width))
    k4 = np.empty((m, width))
    stage = np.empty((m, width))
    ring = nd + 1  # the controls u[k - nd] .. u[k]; before t = 0 the loop held u0
    buf = np.full((ring, n if nd > 0 else 0), u0)
    head = 0
    integ = np.full(n, u0)
    e_prev = np.zeros(n)
    dterm = np.zeros(n)  # the PID's filtered derivative and its input c r - y at the last sample
    v_prev = np.zeros(n)
    acc = np.zeros((4, n))  # ISE, IAE, ITAE, ITSE
    ext = running_maxima(n)
    late_max = np.zeros(n)
    last_max = np.zeros(n)
    alive = np.ones(n, dtype=np.bool_)
    for k in range(n_samples):
        w = trapezoid_weight(k, n_samples, dt)
        tk = k * dt
        tail = head + 1 if head + 1 < ring else 0
        d_in = d if k >= nd else 0.0  # the disturbance steps at t = 0 and passes the delay like u
        for i in range(n):
            if not alive[i]:
                continue
            y, y_meas = output(x, i, k, data)
            y = y - y0
            if not (abs(y) < DIVERGENCE * amplitude):
                alive[i] = False
                continue
            e = r - y
            ae = accumulate(acc, i, w, tk, e)
            # written out, not a helper: an inline helper for these four lines doubled the kernel's cost
            if k >= n_samples - window:
                last_max[i] = max(last_max[i], ae)
            elif k >= n_samples - 2 * window:
                late_max[i] = max(late_max[i], ae)
            e_meas = r - (y_meas - y0)
            row = rows[i]
            if derivative:
                u, integ[i], dterm[i], v_prev[i] = pid_step(r, e_meas, integ[i], dterm[i], v_prev[i], P[row, 0], P[row, 1],
                                                            P[row, 2], P[row, 3], P[row, 4], P[row, 5], dt, u_limit)  # fmt: skip
            else:
                u, integ[i] = pi_step(e_meas, e_prev[i] if k > 0 else e_meas, integ[i], P[row, 0], P[row, 1], P[row, 2],
                                      P[row, 3], scheduled, geometry, Tp, Ti, dt, u_limit)  # fmt: skip
            track(ext, i, u, y)
            if store:
                Y[row, k] = y
                U[row, k] = u
            u_in = u
            if nd > 0:
                buf[head, i] = u
                u_in = buf[tail, i]
            advance(step, x, i, u_in, d_in, k, data, xn, k1, k2, k3, k4, stage, dt)
            e_prev[i] = e_meas
        x, xn = xn, x
        head = tail
    for i in range(n):
        if not alive[i] or still_growing(late_max[i] * growth, last_max[i], amplitude):
            stable[rows[i]] = False
            continue
        for q in range(4):
            out[rows[i], q] = acc[q, i]
        store_maxima(ext, i, top, rows[i])
