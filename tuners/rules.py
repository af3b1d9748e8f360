"""Classic PI tuning rules from a first-order-plus-dead-time model.

The model ``K e^{-Ls}/(1 + Ts)`` comes from :func:`bench.fopdt.reduce_to_fopdt`.
Premises, each a ``not-applicable`` result with its reason when it fails:

* the plant is LTI, stable, self-regulating, with a positive DC gain;
* the model has a real apparent delay: ``L >= NEGLIGIBLE_DELAY * T`` (every
  rule's gain grows like ``T/L``, so it means nothing as ``L -> 0``), and when
  the model is a step-response fit, the plant's phase reaches -180 degrees (a
  delay-free plant without an ultimate gain has no dead time to find: the
  fitted ``L`` is an artefact). The seed paper's ``stepper`` fails both.

Gains outside the search box are clipped into it (the box is the benchmark's
admissible set for every tuner); the result then says so in its ``message``,
and ``extra`` keeps the rule's own gains, the model and ``clipped``. A rule
evaluates its controller once.
"""

from __future__ import annotations

import contextlib

from abc import abstractmethod

import numpy as np

from bench.candidates import propose
from bench.contracts import LTIInstance, Range, Tuner
from bench.errors import NotApplicable
from bench.fopdt import FOPDT, has_ultimate_gain, reduce_to_fopdt

# below this fraction of the lag T, the model's delay counts as none
NEGLIGIBLE_DELAY = 0.01


# model key -> FOPDT, or the reason the rules do not apply: every seed of a nominal plant
# shares one model, and the step fit behind it costs up to a second
_MODELS: dict[tuple, FOPDT | str] = {}


def rule_model(inst) -> FOPDT:
    """The FOPDT model of ``inst`` if the rules' premises hold, else NotApplicable with the reason (cached)."""
    key = (inst.spec, inst.delay, *(m.tobytes() for m in (inst.A, inst.B, inst.C))) if isinstance(inst, LTIInstance) else (inst.spec,)
    if key not in _MODELS:
        try:
            _MODELS[key] = checked_model(inst)
        except NotApplicable as exc:
            _MODELS[key] = str(exc)
    found = _MODELS[key]
    if isinstance(found, str):
        raise NotApplicable(found)
    return found


def checked_model(inst) -> FOPDT:
    """:func:`rule_model` without the cache."""
    model = reduce_to_fopdt(inst)
    if model.method == "step-fit" and not has_ultimate_gain(inst):
        raise NotApplicable(
            f"{inst.spec} has no dead time (delay {inst.delay:g} s) and no ultimate gain (its phase never reaches "
            f"-180 deg): a first-order-plus-delay model of it has no real delay"
        )
    if model.delay < NEGLIGIBLE_DELAY * model.lag:
        raise NotApplicable(
            f"{inst.spec}: the first-order-plus-delay model ({model.method}) has a negligible delay "
            f"L={model.delay:.3g} s against T={model.lag:.3g} s; the rules need L > {NEGLIGIBLE_DELAY:g} T"
        )
    return model


def ziegler_nichols(m: FOPDT) -> tuple[float, float]:
    """Ziegler-Nichols step-response PI: Kp = 0.9 T/(K L), Ti = 3.33 L; returns (kp, ki)."""
    kp = 0.9 * m.lag / (m.gain * m.delay)
    return kp, kp / (3.33 * m.delay)


def simc(m: FOPDT, tau_c: float) -> tuple[float, float]:
    """Skogestad's SIMC PI: Kc = T/(K (tau_c + L)), Ti = min(T, 4 (tau_c + L)); returns (kp, ki)."""
    kp = m.lag / (m.gain * (tau_c + m.delay))
    return kp, kp / min(m.lag, 4.0 * (tau_c + m.delay))


def amigo(m: FOPDT) -> tuple[float, float]:
    """Astrom-Hagglund AMIGO PI; returns (kp, ki)."""
    K, T, L = m.gain, m.lag, m.delay
    kp = 0.15 / K + (0.35 - L * T / (L + T) ** 2) * T / (K * L)
    ti = 0.35 * L + 13.0 * L * T**2 / (T**2 + 12.0 * L * T + 7.0 * L**2)
    return kp, kp / ti


def imc(m: FOPDT, lam: float) -> tuple[float, float]:
    """IMC / lambda PI: Kc K = (2T + L)/(2 lambda), Ti = T + L/2; returns (kp, ki)."""
    kp = (2.0 * m.lag + m.delay) / (2.0 * lam * m.gain)
    return kp, kp / (m.lag + m.delay / 2.0)


class RuleTuner(Tuner):
    """Base of the rule tuners: subclasses turn the FOPDT model into (kp, ki)."""

    stochastic = False

    @abstractmethod
    def gains(self, model: FOPDT) -> tuple[float, float]:
        """The rule's PI gains for ``model``."""

    @classmethod
    def warm(cls, instance) -> None:
        """Fit the plant's model once per process, so every case on that plant finds it cached."""
        with contextlib.suppress(NotApplicable):
            rule_model(instance)

    def tune(self, problem, rng):
        model = rule_model(problem.instance)
        rule_gains = np.array(self.gains(model), dtype=float)
        lo, hi = problem.bounds
        x = np.clip(rule_gains, lo, hi)
        clipped = bool(np.any(x != rule_gains))
        result = propose(problem, x)
        result.extra.update(model=model.as_dict(), rule_gains=rule_gains.tolist(), clipped=clipped)
        if clipped:
            result.message = (f"rule gains kp={rule_gains[0]:.4g}, ki={rule_gains[1]:.4g} clipped into the "
                              f"search box {lo.tolist()}..{hi.tolist()}")  # fmt: skip
        return result


class ZieglerNichols(RuleTuner):
    """Ziegler-Nichols step-response PI rule on the FOPDT model."""

    name = "ziegler-nichols"

    def gains(self, model):
        return ziegler_nichols(model)


class SIMC(RuleTuner):
    """Skogestad's SIMC PI rule on the FOPDT model (tight: tau_c = L).

    Parameters
    ----------
    tau_c_ratio : float
        Closed-loop time constant as a multiple of the model delay L.
    """

    name = "simc"
    ranges = {"tau_c_ratio": Range(float, 0.0, 1e3, lo_open=True)}

    def __init__(self, *, tau_c_ratio: float = 1.0) -> None:
        self.tau_c_ratio = tau_c_ratio

    def gains(self, model):
        return simc(model, self.tau_c_ratio * model.delay)


class AMIGO(RuleTuner):
    """Astrom-Hagglund AMIGO PI rule on the FOPDT model."""

    name = "amigo"

    def gains(self, model):
        return amigo(model)


class IMC(RuleTuner):
    """IMC (lambda) PI rule on the FOPDT model, lambda = 1.7 L by default.

    Parameters
    ----------
    lambda_ratio : float
        Closed-loop time constant lambda as a multiple of the model delay L.
        Rivera, Morari and Skogestad (1986) recommend lambda > 1.7 L for the PI
        form; at lambda = L the loop on e^{-s}/(1+s) has Ms = 5.6 (phase margin
        23 deg), at 1.7 L Ms = 2.0 (61 deg).
    """

    name = "imc"
    ranges = {"lambda_ratio": Range(float, 0.0, 1e3, lo_open=True)}

    def __init__(self, *, lambda_ratio: float = 1.7) -> None:
        self.lambda_ratio = lambda_ratio

    def gains(self, model):
        return imc(model, self.lambda_ratio * model.delay)
