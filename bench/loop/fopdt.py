"""First-order-plus-dead-time (FOPDT) and integrating-plus-dead-time (IPDT) reductions of an LTI plant, for the classic tuning rules.

A self-regulating plant becomes ``K e^{-Ls} / (1 + Ts)``, from its state space and input delay:

* **Skogestad's half rule** when every pole and zero is real and every pole
  stable: with the time constants sorted ``tau1 >= tau2 >= ...``,
  ``T = tau1 + tau2/2`` and ``L = delay + tau2/2 + sum(tau3...) + sum(1/z)`` over
  the right-half-plane zeros ``z`` (their inverse-response times). A
  left-half-plane zero ``(T0 s + 1)`` is first cancelled against a lag ``tau0``
  by Skogestad's (2003) rules T1-T3 (:func:`cancel_lead`), which may scale the
  gain (``K`` is then the gain that matters at the loop's bandwidth, not the
  DC gain).
* **Smith's two-point step-response fit** otherwise (complex poles, left-half-
  plane zeros): with ``t28``, ``t63`` the times at which the delay-free step
  response reaches 28.3 % and 63.2 % of ``K``, ``T = 1.5 (t63 - t28)`` and
  ``L = delay + max(0, t63 - T)``.

``K`` is otherwise the exact DC gain. A plant with one pole at the origin becomes
``Kv e^{-Ls} / s`` (:func:`reduce_to_ipdt`): ``Kv = lim s P(s)`` exactly, and
``L`` from the half rule with the integrator as the dominant lag (the largest
remaining lag is split, half into ``L``), or, when the remaining poles are not
all real, from the ramp asymptote of the step response, ``Kv (t - L)``, whose
``L`` is the delay plus the mean residence time ``sum(-1/p) + sum(1/z)``. A multiple pole comes out of the eigenvalue solver
split into a tight ring of complex poles (multiplicity 8: by about 2 %); poles
within :data:`CLUSTER_RTOL` of a cluster's centroid are replaced by that
centroid, which is accurate, so ``1/(s+1)^8`` reduces as eight real poles at -1.

The PID rules that keep a second lag (SIMC's) use the half rule to second
order (:func:`reduce_for_pid_rules`): ``K e^{-Ls}/((T1 s + 1)(T2 s + 1))``
(:func:`reduce_to_sopdt`), or ``Kv e^{-Ls}/(s (T s + 1))`` with one integrator
(:func:`reduce_to_ilpdt`); where the first-order model is not the half rule's,
the second lag is zero and the model is the first-order one.

Examples
--------
>>> from bench.model.lti import controllable_form
>>> from bench.model.contracts import LTIInstance
>>> A, B, C = controllable_form(np.array([1.0]), np.poly(-np.ones(4)))
>>> inst = LTIInstance(spec="1/(s+1)^4", A=A, B=B, C=C, horizon=20.0, dt=0.01, bounds=(np.zeros(2), np.ones(2)),
...                    hand_gains=(1.0, 1.0), time_scale=1.0)
>>> m = reduce_to_fopdt(inst)
>>> m.method, round(m.gain, 6), round(m.lag, 3), round(m.delay, 3)
('half-rule', 1.0, 1.5, 2.5)
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TypeGuard

import numpy as np
import scipy.linalg

from bench.model.contracts import LTIInstance, PlantInstance
from bench.model.errors import NotApplicable
from bench.loop.margins import plant_response
from bench.loop.metrics import crossing_time

# poles this close (relative to the magnitude) to a cluster's centroid are one multiple pole
CLUSTER_RTOL = 0.05
# samples of the step response used by the two-point fit
FIT_SAMPLES = 20001


@dataclass(frozen=True)
class FOPDT:
    """The model ``gain * exp(-delay s) / (1 + lag s)`` and how it was obtained."""

    gain: float
    lag: float
    delay: float
    method: str

    def as_dict(self) -> dict[str, float | str]:
        """The model as a flat record (K, T, L, method)."""
        return {"K": self.gain, "T": self.lag, "L": self.delay, "method": self.method}


@dataclass(frozen=True)
class SOPDT:
    """The model ``gain * exp(-delay s) / ((lag s + 1)(lag2 s + 1))`` and how it was obtained.

    From the half rule, ``lag`` is the largest lag and ``lag2`` the second plus
    half the third, so ``lag2`` may exceed ``lag`` (``1/(s+1)^4``: 1 and 1.5).
    """

    gain: float
    lag: float
    lag2: float
    delay: float
    method: str

    def as_dict(self) -> dict[str, float | str]:
        """The model as a flat record (K, T1, T2, L, method)."""
        return {"K": self.gain, "T1": self.lag, "T2": self.lag2, "L": self.delay, "method": self.method}


@dataclass(frozen=True)
class ILPDT:
    """The integrating model ``velocity_gain * exp(-delay s) / (s (lag s + 1))`` and how it was obtained."""

    velocity_gain: float
    lag: float
    delay: float
    method: str

    def as_dict(self) -> dict[str, float | str]:
        """The model as a flat record (Kv, T, L, method)."""
        return {"Kv": self.velocity_gain, "T": self.lag, "L": self.delay, "method": self.method}


@dataclass(frozen=True)
class IPDT:
    """The integrating model ``velocity_gain * exp(-delay s) / s`` and how it was obtained."""

    velocity_gain: float
    delay: float
    method: str

    def as_dict(self) -> dict[str, float | str]:
        """The model as a flat record (Kv, L, method)."""
        return {"Kv": self.velocity_gain, "L": self.delay, "method": self.method}


def reduce_for_rules(inst: PlantInstance) -> FOPDT | IPDT:
    """The IPDT model of a plant with one pole at the origin, else its FOPDT model (NotApplicable outside both)."""
    return reduce_to_ipdt(inst) if has_one_integrator(inst) else reduce_to_fopdt(inst)


def reduce_for_pid_rules(inst: PlantInstance, first: FOPDT | None = None) -> SOPDT | ILPDT:
    """The second-order counterpart of :func:`reduce_for_rules`: ILPDT with one pole at the origin, else SOPDT.

    ``first``, the plant's FOPDT model when at hand, spares a second step fit.
    """
    if not isinstance(inst, LTIInstance):
        raise NotApplicable(f"{inst.spec} is nonlinear: no LTI model to reduce to second order plus delay")
    return reduce_to_ilpdt(inst) if has_one_integrator(inst) else reduce_to_sopdt(inst, first)


def has_one_integrator(inst: PlantInstance) -> TypeGuard[LTIInstance]:
    """True for an LTI plant with exactly one pole at the origin."""
    import control

    return isinstance(inst, LTIInstance) and int(np.sum(at_origin(np.asarray(control.poles(inst.ss))))) == 1


def at_origin(poles: np.ndarray) -> np.ndarray:
    """Which of ``poles`` are at the origin (to rounding, relative to the largest)."""
    return np.abs(poles) < 1e-12 * max(1.0, np.abs(poles).max(initial=0.0))


def reduce_to_ipdt(inst: LTIInstance) -> IPDT:
    """The IPDT model ``Kv e^{-Ls}/s`` of a plant with one integrator and otherwise stable poles."""
    velocity_gain, rest, zeros = integrating_parts(inst)
    merged = merge_clusters(rest)
    if is_real(merged) and is_real(zeros):
        # the integrator is the dominant lag: the largest remaining lag is the one the half rule splits
        model = half_rule_with_leads(velocity_gain, -1.0 / merged.real, -1.0 / zeros[zeros.real < 0].real,
                                     1.0 / zeros[zeros.real > 0].real, inst.delay, integrating=True)  # fmt: skip
        return IPDT(model.gain, model.delay, "half-rule")
    residence = float(np.real(np.sum(-1.0 / rest) + np.sum(1.0 / zeros)))
    return IPDT(velocity_gain, inst.delay + residence, "ramp-asymptote")


def reduce_to_ilpdt(inst: LTIInstance) -> ILPDT:
    """The model ``Kv e^{-Ls}/(s (T s + 1))`` of a plant with one integrator, for the SIMC PID rule.

    The half rule to second order with the integrator as the dominant lag:
    ``T`` is the largest remaining lag plus half the next, which joins the
    delay with the rest (1/(s(s+1)^3): T = 1.5, L = 1.5). With remaining poles
    not all real, the ramp-asymptote IPDT with ``T = 0``.
    """
    velocity_gain, rest, zeros = integrating_parts(inst)
    merged = merge_clusters(rest)
    if not (is_real(merged) and is_real(zeros)):
        first = reduce_to_ipdt(inst)
        return ILPDT(first.velocity_gain, 0.0, first.delay, first.method)
    model = half_rule_with_leads(velocity_gain, -1.0 / merged.real, -1.0 / zeros[zeros.real < 0].real,
                                 1.0 / zeros[zeros.real > 0].real, inst.delay, integrating=True,
                                 rule=half_rule_second_order)  # fmt: skip
    return ILPDT(model.gain, model.lag2, model.delay, "half-rule")


def integrating_parts(inst: LTIInstance) -> tuple[float, np.ndarray, np.ndarray]:
    """``(Kv, poles, zeros)`` of a plant with one integrator: the velocity gain, the other poles and the zeros.

    NotApplicable unless there is exactly one integrator, every other pole is
    stable and the velocity gain is positive.
    """
    import control

    poles = np.asarray(control.poles(inst.ss))
    origin = at_origin(poles)
    rest = poles[~origin]
    if origin.sum() != 1 or np.any(rest.real >= 0):
        raise NotApplicable(f"{inst.spec}: the integrating rules need one integrator and otherwise stable poles")
    num, den = tf_coefficients(inst)
    den = np.trim_zeros(den, "f")
    velocity_gain = float(num[-1] / den[-2])  # s P(s) at s = 0: the denominator's constant term is the integrator's zero
    if not velocity_gain > 0:
        raise NotApplicable(f"{inst.spec} has velocity gain {velocity_gain:g}: the rules assume a positive gain")
    return velocity_gain, rest, np.asarray(control.zeros(inst.ss))


def tf_coefficients(inst: LTIInstance) -> tuple[np.ndarray, np.ndarray]:
    """Numerator and denominator coefficients of the delay-free SISO plant (highest power first)."""
    import control

    tf = control.ss2tf(inst.ss)
    return np.asarray(tf.num[0][0], dtype=float), np.asarray(tf.den[0][0], dtype=float)


def reduce_to_fopdt(inst: PlantInstance) -> FOPDT:
    """The FOPDT model of ``inst``; NotApplicable for a nonlinear, unstable, integrating or sign-reversing plant."""
    import control

    if not isinstance(inst, LTIInstance):
        raise NotApplicable(f"{inst.spec} is nonlinear: no LTI model to reduce to first order plus delay")
    poles = np.asarray(control.poles(inst.ss))
    if np.any(at_origin(poles)):
        raise NotApplicable(f"{inst.spec} is integrating: the FOPDT rules need a self-regulating plant")
    if np.any(poles.real >= 0):
        raise NotApplicable(f"{inst.spec} is open-loop unstable: the FOPDT rules need a stable plant")
    gain = float(np.real(control.dcgain(inst.ss)))
    if not gain > 0:
        raise NotApplicable(f"{inst.spec} has DC gain {gain:g}: the rules assume a positive gain")
    zeros = np.asarray(control.zeros(inst.ss))
    merged = merge_clusters(poles)
    lhp_zeros = zeros[zeros.real < 0]
    rhp_zeros = zeros[zeros.real > 0]
    if is_real(merged) and is_real(zeros):
        return half_rule_with_leads(gain, -1.0 / merged.real, -1.0 / lhp_zeros.real, 1.0 / rhp_zeros.real, inst.delay)
    return step_fit(inst, gain, poles)


def half_rule_with_leads(gain: float, lags, leads, inverse_times, delay: float, *, integrating: bool = False,
                         rule=None, max_iterations: int = 50):  # fmt: skip
    """The half rule after cancelling each lead ``(T0 s + 1)`` against a lag by Skogestad's rules.

    The rules depend on the final model's effective delay, so the cancellation
    and the half rule are repeated until that delay stops changing. With
    ``integrating`` the integrator is the dominant lag (``lag`` is then infinite).
    ``rule`` is the reduction applied after the cancellation: :func:`half_rule`
    (first order, the default) or :func:`half_rule_second_order`.
    """
    lags = np.asarray(lags, dtype=float)
    dominant = [np.inf] if integrating else []
    rule = rule or half_rule

    def reduce(gain, lags):
        return rule(gain, np.concatenate([dominant, lags]), inverse_times, delay)

    model = reduce(gain, lags)
    for _ in range(max_iterations):
        factor, remaining = 1.0, lags
        for t0 in sorted(np.asarray(leads, dtype=float), reverse=True):
            f, remaining = cancel_lead(t0, remaining, model.delay)
            factor *= f
        new = reduce(gain * factor, remaining)
        if abs(new.delay - model.delay) <= 1e-12 * max(1.0, new.delay) and new.gain == model.gain:
            return new
        model = new
    return model


def cancel_lead(t0: float, lags: np.ndarray, theta: float) -> tuple[float, np.ndarray]:
    """Skogestad's (2003) approximation of ``(t0 s + 1)/(tau0 s + 1)``, ``theta`` the effective delay.

    ``tau0`` is the closest lag above ``t0`` or, when there is none, the closest
    below. Returns the gain factor and the lags with ``tau0`` replaced:

    * T3, ``min(tau0, 5 theta) = tt0 >= t0``: ``(tt0/tau0) / ((tt0 - t0) s + 1)``;
    * T2, ``tau0 >= t0 >= 5 theta``: ``t0/tau0``;
    * T1, ``t0 >= tau0 >= theta``: ``t0/tau0``; T1a, ``t0 >= theta >= tau0``:
      ``t0/theta``; T1b, ``theta >= t0 >= tau0``: 1.

    >>> cancel_lead(0.08, np.array([2.0, 1.0, 0.4, 0.2, 0.05]), 1.47)  # his example: T3 leaves a 0.12 lag
    (1.0, array([2.  , 1.  , 0.4 , 0.05, 0.12]))
    """
    above = np.flatnonzero(lags >= t0)
    i = above[np.argmin(lags[above])] if len(above) else int(np.argmax(lags))
    tau0, rest = float(lags[i]), np.delete(lags, i)
    if tau0 >= t0:
        capped = min(tau0, 5.0 * theta)
        if capped >= t0:
            return capped / tau0, (np.append(rest, capped - t0) if capped > t0 else rest)
        return t0 / tau0, rest
    if tau0 >= theta:
        return t0 / tau0, rest
    return (float(t0 / theta) if t0 >= theta else 1.0), rest


def merge_clusters(roots: np.ndarray, rtol: float = CLUSTER_RTOL) -> np.ndarray:
    """``roots`` with each cluster (members within ``rtol * |centroid|`` of its centroid) set to its centroid."""
    clusters: list[list[complex]] = []
    for r in sorted(np.asarray(roots, dtype=complex), key=lambda z: (z.real, z.imag)):
        for members in clusters:
            centre = np.mean(members)
            if abs(r - centre) <= rtol * abs(centre):
                members.append(r)
                break
        else:
            clusters.append([r])
    return np.concatenate([np.full(len(m), np.mean(m)) for m in clusters]) if clusters else np.empty(0, complex)


def is_real(roots: np.ndarray) -> bool:
    """True when every root has a negligible imaginary part."""
    roots = np.asarray(roots, dtype=complex)
    return bool(np.all(np.abs(roots.imag) <= 1e-9 * np.maximum(np.abs(roots), 1e-300)))


def half_rule(gain: float, lags, inverse_times, delay: float) -> FOPDT:
    """Skogestad's half rule: keep the largest lag, split the second, the rest become delay."""
    tau = np.sort(np.asarray(lags, dtype=float))[::-1]
    second = tau[1] if len(tau) > 1 else 0.0
    lag = tau[0] + second / 2.0
    dead = delay + second / 2.0 + float(np.sum(tau[2:])) + float(np.sum(inverse_times))
    return FOPDT(float(gain), float(lag), float(dead), "half-rule")


def half_rule_second_order(gain: float, lags, inverse_times, delay: float) -> SOPDT:
    """Skogestad's half rule to second order: keep the two largest lags, split the third, the rest become delay."""
    tau = np.concatenate([np.sort(np.asarray(lags, dtype=float))[::-1], [0.0, 0.0]])
    dead = delay + tau[2] / 2.0 + float(np.sum(tau[3:])) + float(np.sum(inverse_times))
    return SOPDT(float(gain), float(tau[0]), float(tau[1] + tau[2] / 2.0), float(dead), "half-rule")


def reduce_to_sopdt(inst: LTIInstance, first: FOPDT | None = None) -> SOPDT:
    """The second-order model ``K e^{-Ls}/((T1 s + 1)(T2 s + 1))`` of ``inst`` for the SIMC PID rule.

    The half rule when every pole and zero is real (leads cancelled as for the
    first-order model); otherwise the first-order model with ``T2 = 0``.
    ``first`` is that model when at hand (:func:`reduce_to_fopdt` otherwise).
    """
    import control

    first = first or reduce_to_fopdt(inst)  # the premises: LTI, stable, self-regulating, positive gain
    if first.method != "half-rule":
        return SOPDT(first.gain, first.lag, 0.0, first.delay, first.method)
    poles, zeros = np.asarray(control.poles(inst.ss)), np.asarray(control.zeros(inst.ss))
    lags = -1.0 / merge_clusters(poles).real
    gain = float(np.real(control.dcgain(inst.ss)))
    return half_rule_with_leads(gain, lags, -1.0 / zeros[zeros.real < 0].real, 1.0 / zeros[zeros.real > 0].real, inst.delay,
                                rule=half_rule_second_order)  # fmt: skip


def step_fit(inst: LTIInstance, gain: float, poles: np.ndarray) -> FOPDT:
    """Smith's two-point fit (28.3 % and 63.2 %) of the delay-free step response, plus the input delay."""
    t = np.linspace(0.0, 10.0 / np.min(-poles.real), FIT_SAMPLES)
    y = step_response(inst, t[1] - t[0], len(t))
    t28, t63 = crossing_time(t, y, 0.283 * gain), crossing_time(t, y, 0.632 * gain)
    lag = 1.5 * (t63 - t28)
    return FOPDT(gain, float(lag), float(inst.delay + max(0.0, t63 - lag)), "step-fit")


def has_ultimate_gain(inst: LTIInstance) -> bool:
    """True when the loop transfer function's phase reaches -180 degrees (a finite ultimate gain exists)."""
    import control

    if inst.delay > 0:
        return True  # the delay's phase lag grows without bound
    p = np.abs(np.concatenate([control.poles(inst.ss), control.zeros(inst.ss)]))
    p = p[p > 0]
    omega = np.logspace(np.log10(p.min()) - 3, np.log10(p.max()) + 3, 4000)
    phase = np.unwrap(np.angle(plant_response(inst, omega)))
    return bool(np.any(phase <= -np.pi))


def step_response(inst: LTIInstance, dt: float, n: int) -> np.ndarray:
    """The delay-free unit-step response of ``inst`` at ``t = 0, dt, ..., (n - 1) dt`` (a step is constant between samples: exact).

    The zero-order-hold recursion ``x[k+1] = Ad x[k] + bd`` (from one matrix
    exponential) by doubling: ``x[k+m] = Ad^m x[k] + x[m]`` fills ``m`` more
    samples per matrix product, so ``n`` samples cost about ``log2(n)`` products
    instead of ``n`` steps of a loop.
    """
    m = inst.A.shape[0]
    M = np.zeros((m + 1, m + 1))
    M[:m, :m], M[:m, m] = inst.A, inst.B[:, 0]
    E = scipy.linalg.expm(dt * M)
    Ad, bd = E[:m, :m], E[:m, m]
    X = np.zeros((m, n))  # X[:, k] = x[k], x[0] = 0
    filled, power = 1, Ad  # power = Ad^filled
    while filled < n:
        last = Ad @ X[:, filled - 1] + bd  # x[filled]
        more = min(filled, n - filled)
        X[:, filled : filled + more] = power @ X[:, :more] + last[:, None]
        filled += more
        power = power @ power
    return inst.C[0] @ X
