"""Classic PI and PID tuning rules from a first-order (or second-order) plus-dead-time model.

A self-regulating plant's model ``K e^{-Ls}/(1 + Ts)`` comes from
:func:`bench.loop.fopdt.reduce_to_fopdt`, an integrating plant's ``Kv e^{-Ls}/s``
from :func:`bench.loop.fopdt.reduce_to_ipdt`; every rule has a published PI form
for each. A problem's family chooses the form (:meth:`RuleTuner.tune`):

* ``pi``: the rule's PI gains ``(kp, ki)``;
* ``pidf``: the rule's PID form ``Kp (1 + 1/(Ti s) + Td s)`` as MATLAB's parallel
  PIDF ``(kp, ki, kd, tf) = (Kp, Kp/Ti, Kp Td, Td/N)`` with ``N = 10``
  (:data:`DERIVATIVE_FILTER_N`, a common industrial default): no rule
  designs the filter, so every rule gets the same one;
* ``pid2``: the same feedback gains with setpoint weights ``b = 1`` (the
  proportional term acts on the error, as in the rule's design) and ``c = 0``
  (the derivative acts on the measurement only, so a setpoint step gives no
  derivative kick); the servo response is the rule's with that kick removed.

Ziegler-Nichols and AMIGO have PID forms for both models, IMC (Rivera, Morari
and Skogestad 1986) for the FOPDT only, SIMC on the half rule's second-order
model (:func:`bench.loop.fopdt.reduce_for_pid_rules`). Premises, each a
``not-applicable`` result with its reason when it fails:

* the plant is LTI and either stable and self-regulating with a positive DC
  gain, or has one integrator, otherwise stable poles and a positive velocity gain;
* the model has a real apparent delay: ``L >= NEGLIGIBLE_DELAY * T`` (every
  rule's gain grows like ``T/L``, so it means nothing as ``L -> 0``; an
  integrating model needs ``L > 0``), and when the model is a step-response
  fit, the plant's phase reaches -180 degrees (a delay-free plant without an
  ultimate gain has no dead time to find: the fitted ``L`` is an artefact).
  The seed paper's ``stepper`` fails both. SIMC alone does without the delay
  (not the ultimate gain): its closed-loop time constant is then a free
  choice (:class:`SIMC`);
* the rule has a PID form for the model (IMC has none for the IPDT).

Gains outside the search box are clipped into it (the box is the benchmark's
admissible set for every tuner); the result then says so in its ``message``,
and ``extra`` keeps the rule's own gains, the model and ``clipped``. A rule
evaluates its controller once.
"""

from __future__ import annotations

import contextlib
from abc import abstractmethod

import numpy as np

from bench.tuning.candidates import CLIPPED, propose
from bench.model.contracts import LTIInstance, Range, Tuner
from bench.model.controllers import PID_FAMILIES, family
from bench.model.errors import NotApplicable
from bench.loop.fopdt import FOPDT, ILPDT, IPDT, SOPDT, has_ultimate_gain, reduce_for_pid_rules, reduce_for_rules

# below this fraction of the lag T, the model's delay counts as none
NEGLIGIBLE_DELAY = 0.01
# SIMC's closed-loop time constant on a model with no delay at all, as a fraction of its lag T
DELAY_FREE_TAU_C = 0.2
# the setpoint weights (b, c) of a pid2 rule: proportional on the error, derivative on the measurement
SETPOINT_WEIGHTS = (1.0, 0.0)

Model = FOPDT | IPDT | SOPDT | ILPDT

# (order, model key) -> the reduced model, or the reason the rules do not apply: every seed of a
# nominal plant shares one model, and the step fit behind it costs up to a second
_MODELS: dict[tuple, Model | str] = {}


def rule_model(inst, *, order: int = 1, delay_free: bool = False) -> Model:
    """The rules' model of ``inst`` if their premises hold, else NotApplicable with the reason (cached).

    ``order`` 1 gives the FOPDT or IPDT model, 2 the SOPDT or ILPDT one of the
    PID rules that keep a second lag (the first-order premises hold for both).
    ``delay_free`` waives the delay premise.
    """
    first = reduction(inst, 1)
    if not delay_free:
        check_delay(inst, first)
    return first if order == 1 else reduction(inst, 2)


def reduction(inst, order: int) -> Model:
    """:func:`reduced_model` of ``inst``, cached."""
    key = (
        (order, inst.spec, inst.delay, *(m.tobytes() for m in (inst.A, inst.B, inst.C)))
        if isinstance(inst, LTIInstance)
        else (order, inst.spec)
    )
    if key not in _MODELS:
        try:
            _MODELS[key] = reduced_model(inst, order)
        except NotApplicable as exc:
            _MODELS[key] = str(exc)
    found = _MODELS[key]
    if isinstance(found, str):
        raise NotApplicable(found)
    return found


def reduced_model(inst, order: int = 1) -> Model:
    """The model of ``order`` (see :func:`rule_model`), checked against every premise but the delay; no cache."""
    if order == 2:
        first = reduction(inst, 1)
        return reduce_for_pid_rules(inst, first if isinstance(first, FOPDT) else None)
    model = reduce_for_rules(inst)
    if isinstance(model, FOPDT) and model.method == "step-fit" and not has_ultimate_gain(inst):
        raise NotApplicable(
            f"{inst.spec} has no dead time (delay {inst.delay:g} s) and no ultimate gain (its phase never reaches "
            f"-180 deg): a first-order-plus-delay model of it has no real delay"
        )
    return model


def check_delay(inst, model: Model) -> None:
    """NotApplicable with the reason unless the first-order ``model`` has a real delay (:func:`has_real_delay`)."""
    if has_real_delay(model):
        return
    if isinstance(model, IPDT):
        raise NotApplicable(f"{inst.spec}: the integrating model has no delay (L={model.delay:.3g} s); the rules need L > 0")
    raise NotApplicable(
        f"{inst.spec}: the first-order-plus-delay model ({model.method}) has a negligible delay "
        f"L={model.delay:.3g} s against T={model.lag:.3g} s; the rules need L > {NEGLIGIBLE_DELAY:g} T"
    )


def has_real_delay(model: Model) -> bool:
    """``L > 0`` for the IPDT, ``L >= NEGLIGIBLE_DELAY * T`` (T the model's first lag) otherwise."""
    return model.delay > 0 if isinstance(model, IPDT) else model.delay >= NEGLIGIBLE_DELAY * model.lag


def tangent_intercept(m: FOPDT | IPDT) -> float:
    """Ziegler and Nichols' ``a = K L/T`` (``Kv L`` integrating): where the step response's steepest tangent meets the y axis."""
    return m.velocity_gain * m.delay if isinstance(m, IPDT) else m.gain * m.delay / m.lag


def ziegler_nichols(m: FOPDT | IPDT) -> tuple[float, float]:
    """Ziegler-Nichols step-response PI: Kp = 0.9/a, Ti = 3.33 L with a = K L/T (Kv L when integrating); returns (kp, ki)."""
    kp = 0.9 / tangent_intercept(m)
    return kp, kp / (3.33 * m.delay)


def simc(m: FOPDT | IPDT, tau_c: float) -> tuple[float, float]:
    """Skogestad's SIMC PI: Kc = T/(K (tau_c + L)), Ti = min(T, 4 (tau_c + L)); integrating: Kc = 1/(Kv (tau_c + L)), Ti = 4 (tau_c + L); returns (kp, ki)."""
    if isinstance(m, IPDT):
        kp = 1.0 / (m.velocity_gain * (tau_c + m.delay))
        return kp, kp / (4.0 * (tau_c + m.delay))
    kp = m.lag / (m.gain * (tau_c + m.delay))
    return kp, kp / min(m.lag, 4.0 * (tau_c + m.delay))


def amigo(m: FOPDT | IPDT) -> tuple[float, float]:
    """Astrom-Hagglund AMIGO PI (integrating: K = 0.35/(Kv L), Ti = 13.4 L); returns (kp, ki)."""
    if isinstance(m, IPDT):
        kp = 0.35 / (m.velocity_gain * m.delay)
        return kp, kp / (13.4 * m.delay)
    K, T, L = m.gain, m.lag, m.delay
    kp = 0.15 / K + (0.35 - L * T / (L + T) ** 2) * T / (K * L)
    ti = 0.35 * L + 13.0 * L * T**2 / (T**2 + 12.0 * L * T + 7.0 * L**2)
    return kp, kp / ti


def imc(m: FOPDT | IPDT, lam: float) -> tuple[float, float]:
    """IMC / lambda PI: Kc K = (2T + L)/(2 lambda), Ti = T + L/2; integrating: Kc = (2 lambda + L)/(Kv (lambda + L)^2), Ti = 2 lambda + L; returns (kp, ki)."""
    if isinstance(m, IPDT):
        ti = 2.0 * lam + m.delay
        kp = ti / (m.velocity_gain * (lam + m.delay) ** 2)
        return kp, kp / ti
    kp = (2.0 * m.lag + m.delay) / (2.0 * lam * m.gain)
    return kp, kp / (m.lag + m.delay / 2.0)


# ------------------------------------------------------------------- PID forms (parallel, filtered derivative)

# the derivative filter of every PID rule: tf = Td / N
DERIVATIVE_FILTER_N = 10.0


def parallel_pidf(kp: float, ti: float, td: float, n: float = DERIVATIVE_FILTER_N) -> tuple[float, float, float, float]:
    """``(kp, ki, kd, tf)`` of ``kp (1 + 1/(Ti s) + Td s)`` with the derivative filtered by ``tf = Td/N``."""
    return kp, kp / ti, kp * td, td / n


def ziegler_nichols_pid(m: FOPDT | IPDT) -> tuple[float, float, float, float]:
    """Ziegler-Nichols step-response PID: Kp = 1.2/a, Ti = 2 L, Td = 0.5 L with a = K L/T (Kv L when integrating)."""
    return parallel_pidf(1.2 / tangent_intercept(m), 2.0 * m.delay, 0.5 * m.delay)


def simc_pid(m: SOPDT | ILPDT, tau_c: float) -> tuple[float, float, float, float]:
    """Skogestad's (2003) SIMC PID: Kc = T1/(K (tau_c + L)), tau_I = min(T1, 4 (tau_c + L)), tau_D = T2.

    Integrating with lag, ``Kv e^{-Ls}/(s (T2 s + 1))``: Kc = 1/(Kv (tau_c + L)),
    tau_I = 4 (tau_c + L), tau_D = T2. SIMC's cascade form
    ``Kc (1 + 1/(tau_I s)) (tau_D s + 1)`` in parallel form: Kp = Kc (1 + tau_D/tau_I),
    Ti = tau_I + tau_D, Td = tau_I tau_D/(tau_I + tau_D). With ``T2 = 0`` it is SIMC's PI.
    """
    if isinstance(m, ILPDT):
        kc, tau_i, tau_d = 1.0 / (m.velocity_gain * (tau_c + m.delay)), 4.0 * (tau_c + m.delay), m.lag
    else:
        kc, tau_i, tau_d = m.lag / (m.gain * (tau_c + m.delay)), min(m.lag, 4.0 * (tau_c + m.delay)), m.lag2
    return parallel_pidf(kc * (1.0 + tau_d / tau_i), tau_i + tau_d, tau_i * tau_d / (tau_i + tau_d))


def amigo_pid(m: FOPDT | IPDT) -> tuple[float, float, float, float]:
    """Astrom-Hagglund AMIGO PID: K = (0.2 + 0.45 T/L)/Kp, Ti = (0.4 L + 0.8 T)/(L + 0.1 T) L, Td = 0.5 L T/(0.3 L + T).

    Integrating: K = 0.45/(Kv L), Ti = 8 L, Td = 0.5 L, the limit ``T -> inf`` at
    ``Kp/T = Kv`` (Astrom and Hagglund 2006).
    """
    if isinstance(m, IPDT):
        return parallel_pidf(0.45 / (m.velocity_gain * m.delay), 8.0 * m.delay, 0.5 * m.delay)
    K, T, L = m.gain, m.lag, m.delay
    return parallel_pidf((0.2 + 0.45 * T / L) / K, (0.4 * L + 0.8 * T) / (L + 0.1 * T) * L, 0.5 * L * T / (0.3 * L + T))


def imc_pid(m: FOPDT, lam: float) -> tuple[float, float, float, float]:
    """IMC PID (Rivera, Morari and Skogestad 1986): Kc K = (2T + L)/(2 lambda + L), Ti = T + L/2, Td = T L/(2T + L).

    Their table's PID for the first-order-plus-delay model: with the delay by its
    first-order Pade approximation ``(1 - Ls/2)/(1 + Ls/2)`` and the IMC filter
    ``1/(lambda s + 1)`` the controller is exactly this PID. (The same table's
    PID with a series filter has Kc K = (2T + L)/(2 (lambda + L)) and needs
    that filter, which the parallel PIDF does not have.)
    """
    K, T, L = m.gain, m.lag, m.delay
    return parallel_pidf((2.0 * T + L) / (K * (2.0 * lam + L)), T + L / 2.0, T * L / (2.0 * T + L))


def simc_time_scale(inst, model: Model, first: FOPDT | IPDT) -> float:
    """What SIMC's ``tau_c`` is a multiple of: ``model``'s delay, else ``first``'s, else a fraction of its lag (:class:`SIMC`)."""
    for m in (model, first):
        if has_real_delay(m):
            return m.delay
    if isinstance(first, IPDT):
        raise NotApplicable(f"{inst.spec}: the integrating model has no delay and no lag; SIMC has no time scale for tau_c")
    return DELAY_FREE_TAU_C * first.lag


class RuleTuner(Tuner):
    """Base of the rule tuners: subclasses turn the plant's model into PI or PID gains (:meth:`design`)."""

    families = ("pi", *PID_FAMILIES)
    stochastic = False

    @abstractmethod
    def design(self, instance, pid: bool) -> tuple[tuple[float, ...], Model]:
        """The rule's PI gains ``(kp, ki)``, or with ``pid`` its PID form ``(kp, ki, kd, tf)``, and the model they come from."""

    @classmethod
    def warm(cls, instance) -> None:
        """Fit the plant's model once per process, so every case on that plant finds it cached."""
        with contextlib.suppress(NotApplicable):
            reduction(instance, 1)

    def tune(self, problem, rng):
        """The rule's controller of the problem's family (module docstring), clipped into the box and evaluated once."""
        if not self.tunes(problem.controller):
            raise NotApplicable(f"{self.name} has no {problem.controller} form")
        pid = problem.controller in PID_FAMILIES
        gains, model = self.design(problem.instance, pid)
        rule_gains = np.array(gains + (SETPOINT_WEIGHTS if problem.controller == "pid2" else ()), dtype=float)
        lo, hi = problem.bounds
        x = np.clip(rule_gains, lo, hi)
        moved = x != rule_gains
        if pid and x[2] == 0.0:
            moved[3] = False  # without a derivative the filter acts on nothing: its value in the box changes no controller
        clipped = bool(np.any(moved))
        result = propose(problem, x)
        result.extra.update(model=model.as_dict(), rule_gains=rule_gains.tolist(), clipped=clipped)
        if clipped:
            named = ", ".join(f"{name}={value:.4g}" for name, value in zip(family(problem.controller).params, rule_gains))
            result.message = f"rule gains {named} {CLIPPED} {lo.tolist()}..{hi.tolist()}"
        return result


class ZieglerNichols(RuleTuner):
    """Ziegler-Nichols step-response PI or PID rule on the FOPDT or IPDT model."""

    name = "ziegler-nichols"

    def design(self, instance, pid):
        model = rule_model(instance)
        return (ziegler_nichols_pid if pid else ziegler_nichols)(model), model


class SIMC(RuleTuner):
    """Skogestad's SIMC PI rule on the first-order, PID rule on the second-order model (tight: tau_c = L).

    The PID form uses the half rule to second order (``T2`` becomes the
    derivative time), so its delay ``L`` is the second-order model's. Without
    a delay Skogestad (2003) leaves ``tau_c`` free. When the second-order model
    has none (``1/(s+1)^2``, ``1/(s(s+1))``), ``tau_c`` is ``tau_c_ratio`` times
    the first-order model's delay (half the lag the second-order model keeps as
    ``T2``), so the PID is as fast as the PI; when neither model has one (a
    single lag, ``ah-lag:n=1``), ``tau_c_ratio`` times :data:`DELAY_FREE_TAU_C`
    of the lag ``T`` (a closed loop five times faster than the plant, the A&H
    plants' hand-gain choice). A delay below :data:`NEGLIGIBLE_DELAY` of the
    lag counts as none; a pure integrator has neither a delay nor a lag, and no form.

    Parameters
    ----------
    tau_c_ratio : float
        Closed-loop time constant as a multiple of the model delay L.
    """

    name = "simc"
    ranges = {"tau_c_ratio": Range(float, 0.0, 1e3, lo_open=True)}

    def __init__(self, *, tau_c_ratio: float = 1.0) -> None:
        self.tau_c_ratio = tau_c_ratio

    def design(self, instance, pid):
        first = rule_model(instance, delay_free=True)
        model = rule_model(instance, order=2, delay_free=True) if pid else first
        tau_c = self.tau_c_ratio * simc_time_scale(instance, model, first)
        return (simc_pid if pid else simc)(model, tau_c), model


class AMIGO(RuleTuner):
    """Astrom-Hagglund AMIGO PI or PID rule on the FOPDT or IPDT model."""

    name = "amigo"

    def design(self, instance, pid):
        model = rule_model(instance)
        return (amigo_pid if pid else amigo)(model), model


class IMC(RuleTuner):
    """IMC (lambda) PI rule on the FOPDT or IPDT model, PID on the FOPDT, lambda = 1.7 L by default.

    Parameters
    ----------
    lambda_ratio : float
        Closed-loop time constant lambda as a multiple of the model delay L.
        Rivera, Morari and Skogestad (1986) recommend lambda > 1.7 L for the PI
        form (lambda > 0.8 L for the PID); at lambda = L the loop on e^{-s}/(1+s)
        has Ms = 5.6 (phase margin 23 deg), at 1.7 L Ms = 2.0 (61 deg). The PID
        form takes the same lambda.
    """

    name = "imc"
    ranges = {"lambda_ratio": Range(float, 0.0, 1e3, lo_open=True)}

    def __init__(self, *, lambda_ratio: float = 1.7) -> None:
        self.lambda_ratio = lambda_ratio

    def design(self, instance, pid):
        model = rule_model(instance)
        lam = self.lambda_ratio * model.delay
        if not pid:
            return imc(model, lam), model
        if isinstance(model, IPDT):
            raise NotApplicable(f"{instance.spec} is integrating: the IMC PID rules (Rivera, Morari and Skogestad 1986) "
                                f"have no form for an integrating-plus-delay model")  # fmt: skip
        return imc_pid(model, lam), model
