"""The Åström–Hägglund benchmark batch for PID control (IFAC PID'00), as plant families.

=================  ==========================================  =======================
spec               transfer function                           batch values
=================  ==========================================  =======================
``ah-lag:n=N``     1/(s+1)^n                                   n = 1, 2, 3, 4, 8
``ah-alpha:a=A``   1/((1+s)(1+a s)(1+a^2 s)(1+a^3 s))          a = 0.1, 0.2, 0.5, 1
``ah-nmp:a=A``     (1-a s)/(s+1)^3                             a = 0.1, 0.2, 0.5, 1, 2, 5
``ah-fotd:T=T``    e^-s/(1+sT)                                 T = 0.1, 0.2, 0.5, 2, 5, 10
``ah-sotd:T=T``    e^-s/(1+sT)^2                               T = 0.1, 0.2, 0.5, 2, 5, 10
``ah-osc:w0=W``    w0^2/((s+1)(s^2+0.2 w0 s+w0^2))             w0 = 1, 2, 5, 10
``ah-int:n=N``     1/(s(s+1)^n)                                n = 1, 2, 3
=================  ==========================================  =======================

Every family is a :class:`Factored` model: gain, real lags, an optional
right-half-plane zero, an optional resonant pair, an optional integrator and
the delay. Shared conventions, all derived from that description:

* **Reduced model** -- Skogestad's half rule gives the first-order-plus-delay
  model ``K e^(-theta s)/(1 + tau1 s)``: the largest lag plus half the second
  is ``tau1``; half the second lag, every smaller lag, the inverse-response
  time ``a`` of a zero ``(1 - a s)`` and the delay add up to ``theta``. A
  resonant pair ``w0^2/(s^2 + 2 zeta w0 s + w0^2)`` counts as its low-frequency
  lag ``2 zeta/w0``. For an integrating plant every lag goes to ``theta``.
* **Hand gains** -- SIMC on the reduced model (Skogestad 2003) with the tight
  choice ``tau_c = theta``: ``Kc = tau1/(K (tau_c + theta))``,
  ``Ti = min(tau1, 4 (tau_c + theta))``; for an integrating plant
  ``Kc = 1/(K (tau_c + theta))``, ``Ti = 4 (tau_c + theta)``. Without a delay
  (``ah-lag:n=1``) ``tau_c = tau1/5``. Where the reduced model hides a
  resonance (``ah-osc``) this is unstable or fragile, so ``tau_c`` is doubled
  until the loop's maximum sensitivity is at most :data:`MS_TARGET` (SIMC's
  tight setting already gives Ms between 1.0 and 1.8 on the other families).
* **Window** -- ``horizon = HORIZON_FACTOR x`` a settling scale: ``tau1 +
  theta``, or the hand loop's integral time ``1/(K ki)`` when that is longer
  (the detuned ``ah-osc``); ``theta`` plus the SIMC integral time for the
  integrating plants. About :data:`TARGET_SAMPLES` samples; with a delay, dt
  divides it (a multiple of 10 samples per delay, at least
  :data:`MIN_DELAY_SAMPLES`): the delay path is second order in dt, and 20
  samples per delay keep the integrals within 0.1 % of a fine-step reference.
* **PI search box** -- ``[0, BOX_KP x Kc] x [0, BOX_KI x Ki]`` around the hand
  gains; the dense-grid test in ``tests/test_plants_astrom.py`` checks that the
  ITSE optimum lies inside it for the suite's members. No box holds it for
  ``ah-lag:n=1,2`` (the ITSE falls as the gains grow) nor for ``ah-int`` in
  the servo scenario: P control already removes a step error on an
  integrating plant, so the optimum is on ``ki = 0`` (integral action is
  needed against a load step).
* **Time scale** (fuzzy PI's change-of-error scaling) -- ``tau1 + theta``
  (``theta`` for an integrating plant).
* **Valid ranges** (``ranges`` of each family, shown by ``tunebench list``)
  -- one to two decades around the batch on each side: ``n`` from 1 to 12
  (beyond, ``(s+1)^n`` has coefficients that no longer determine its roots in
  double precision), ``a`` of ``ah-alpha`` from 0.01 to 10, of ``ah-nmp``
  from 0.01 to 100, ``T`` from 0.001 to 100 (against the unit delay; beyond,
  the detuned hand loop of ``ah-sotd`` needs a window of 1e8 samples), ``w0``
  from 0.01 to 100. Every value in range gives a working instance, hand gains
  and margins (a test sweeps the ends of each range).
* **Uncertainty** -- ``instance(rng)`` scales the gain and every time constant
  (each lag, ``a``, ``1/w0``) independently by ``1 + UNIFORM_SPREAD u`` with ``u``
  uniform on [-1, 1]; the delay and the damping stay nominal. Hand gains, box,
  window and time scale always come from the nominal model (the tuner does not
  know the perturbation).
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field, replace

import numpy as np

from bench.model.contracts import LTIInstance, Plant, Range
from bench.model.lti import controllable_form

# relative half-width of the uniform perturbation of the gain and of each time constant (one value for
# all of them; the SPREAD of the other plants maps each parameter to its own)
UNIFORM_SPREAD = 0.10
MS_TARGET = 2.0
HORIZON_FACTOR = 12.0
TARGET_SAMPLES = 2000
MIN_DELAY_SAMPLES = 20
BOX_KP = 6.0
BOX_KI = 8.0
OSC_DAMPING = 0.1
MAX_LAGS = 12  # largest n of ah-lag and ah-int (see "Valid ranges")


@dataclass(frozen=True)
class Factored:
    """A transfer function by factors: ``K (1 - a s) e^(-delay s) / (s^int prod(1 + T s) (resonant pair))``."""

    gain: float = 1.0
    lags: tuple[float, ...] = ()
    rhp_zero: float = 0.0  # a of (1 - a s)
    resonance: tuple[float, float] | None = None  # (w0, zeta) of w0^2/(s^2 + 2 zeta w0 s + w0^2)
    integrator: bool = False
    delay: float = 0.0

    def polynomials(self) -> tuple[np.ndarray, np.ndarray]:
        """Numerator and denominator, highest power first (the delay excluded)."""
        num = self.gain * np.array([-self.rhp_zero, 1.0]) if self.rhp_zero else np.array([self.gain])
        den = np.array([1.0])
        for T in self.lags:
            den = np.polymul(den, [T, 1.0])
        if self.resonance is not None:
            w0, zeta = self.resonance
            den = np.polymul(den, [1.0 / w0**2, 2.0 * zeta / w0, 1.0])
        if self.integrator:
            den = np.polymul(den, [1.0, 0.0])
        return num, den

    def half_rule(self) -> tuple[float, float]:
        """``(tau1, theta)`` of Skogestad's half-rule first-order-plus-delay model."""
        lags = sorted(self.lags, reverse=True)
        if self.resonance is not None:
            w0, zeta = self.resonance
            lags = sorted([*lags, 2.0 * zeta / w0], reverse=True)
        theta = self.delay + self.rhp_zero
        if self.integrator:
            return math.inf, theta + sum(lags)
        tau1 = lags[0] + (lags[1] / 2 if len(lags) > 1 else 0.0)
        theta += (lags[1] / 2 if len(lags) > 1 else 0.0) + sum(lags[2:])
        return tau1, theta

    def simc(self, tau_c: float) -> tuple[float, float]:
        """SIMC PI gains ``(kp, ki)`` on the half-rule model for closed-loop time constant ``tau_c``."""
        tau1, theta = self.half_rule()
        if self.integrator:
            kc, ti = 1.0 / (self.gain * (tau_c + theta)), 4.0 * (tau_c + theta)
        else:
            kc, ti = tau1 / (self.gain * (tau_c + theta)), min(tau1, 4.0 * (tau_c + theta))
        return kc, kc / ti

    def perturbed(self, rng: np.random.Generator) -> Factored:
        """Gain and every time constant scaled independently within :data:`UNIFORM_SPREAD`."""

        def scale() -> float:
            return 1.0 + UNIFORM_SPREAD * rng.uniform(-1.0, 1.0)

        resonance = None if self.resonance is None else (self.resonance[0] / scale(), self.resonance[1])
        return replace(self, gain=self.gain * scale(), lags=tuple(T * scale() for T in self.lags),
                       rhp_zero=self.rhp_zero * scale(), resonance=resonance)  # fmt: skip


@dataclass(frozen=True)
class Design:
    """What a family derives from its nominal model: window, grid, hand gains, box, time scale."""

    horizon: float
    dt: float
    hand_gains: tuple[float, float]
    bounds: tuple[np.ndarray, np.ndarray] = field(repr=False)
    time_scale: float


@functools.lru_cache(maxsize=256)
def design(model: Factored) -> Design:
    """Window, grid, SIMC hand gains (detuned to Ms <= MS_TARGET), PI box and time scale of ``model``."""
    from bench.loop.margins import max_sensitivity

    tau1, theta = model.half_rule()
    scale = theta + (0.0 if model.integrator else tau1)
    tau_c = theta if theta > 0 else tau1 / 5.0
    probe_dt = model.delay / MIN_DELAY_SAMPLES if model.delay else 1.0
    probe = lti_instance("probe", model, horizon=2.0 * probe_dt, dt=probe_dt, hand=(1.0, 1.0), scale=scale)
    for _ in range(12):
        kp, ki = model.simc(tau_c)
        if max_sensitivity(probe, kp, ki) <= MS_TARGET:
            break
        tau_c *= 2.0
    # settling scale: the open-loop one, or the integral action's 1/(K ki) when slower
    settle = scale + kp / ki if model.integrator else max(scale, 1.0 / (model.gain * ki))
    horizon = HORIZON_FACTOR * settle
    dt = horizon / TARGET_SAMPLES
    if model.delay:
        dt = model.delay / max(MIN_DELAY_SAMPLES, 10 * math.ceil(model.delay / dt / 10))
    n = math.ceil(horizon / dt)
    return Design(horizon=n * dt, dt=dt, hand_gains=(kp, ki), time_scale=scale,
                  bounds=(np.zeros(2), np.array([BOX_KP * kp, BOX_KI * ki])))  # fmt: skip


def lti_instance(spec, model: Factored, *, horizon, dt, hand, scale, bounds=None) -> LTIInstance:
    """The LTIInstance of ``model`` (controllable canonical form, exact delay)."""
    A, B, C = controllable_form(*model.polynomials())
    bounds = (np.zeros(2), np.ones(2)) if bounds is None else bounds
    return LTIInstance(spec=spec, A=A, B=B, C=C, horizon=horizon, dt=dt, bounds=bounds,
                       hand_gains=hand, time_scale=scale, delay=model.delay)  # fmt: skip


@dataclass(frozen=True)
class AstromFamily(Plant):
    """Base of the A&H families: subclasses give their nominal :class:`Factored` model."""

    spec_shows_defaults = True  # "ah-fotd:T=1", not "ah-fotd": the parameter names the batch member
    # the design value of AMIGO/MIGO tuning: gain margin >= 3.5 and phase margin >= 41 degrees follow from it
    default_constraints = {"Ms": 1.4}

    def model(self) -> Factored:
        """The nominal factored model."""
        raise NotImplementedError

    def instance(self, rng: np.random.Generator | None = None) -> LTIInstance:
        """The nominal model, or one with gain and time constants drawn within :data:`UNIFORM_SPREAD`."""
        nominal = self.model()
        plan = design(nominal)
        model = nominal if rng is None else nominal.perturbed(rng)
        return lti_instance(self.spec, model, horizon=plan.horizon, dt=plan.dt, hand=plan.hand_gains,
                            scale=plan.time_scale, bounds=plan.bounds)  # fmt: skip


@dataclass(frozen=True)
class AhLag(AstromFamily):
    """A&H multiple lag 1/(s+1)^n (batch n = 1, 2, 3, 4, 8)."""

    name = "ah-lag"
    n: int = 4
    ranges = {"n": Range(int, 1, MAX_LAGS)}

    def model(self) -> Factored:
        return Factored(lags=(1.0,) * self.n)


@dataclass(frozen=True)
class AhAlpha(AstromFamily):
    """A&H four lags 1/((1+s)(1+a s)(1+a^2 s)(1+a^3 s)) (batch a = 0.1, 0.2, 0.5, 1)."""

    name = "ah-alpha"
    a: float = 0.5
    ranges = {"a": Range(float, 0.01, 10.0)}

    def model(self) -> Factored:
        return Factored(lags=tuple(self.a**k for k in range(4)))


@dataclass(frozen=True)
class AhNmp(AstromFamily):
    """A&H non-minimum phase (1-a s)/(s+1)^3 (batch a = 0.1, 0.2, 0.5, 1, 2, 5)."""

    name = "ah-nmp"
    a: float = 1.0
    ranges = {"a": Range(float, 0.01, 100.0)}

    def model(self) -> Factored:
        return Factored(lags=(1.0, 1.0, 1.0), rhp_zero=self.a)


@dataclass(frozen=True)
class AhFotd(AstromFamily):
    """A&H first order with delay e^-s/(1+sT), exact delay (batch T = 0.1, 0.2, 0.5, 2, 5, 10)."""

    name = "ah-fotd"
    T: float = 1.0
    ranges = {"T": Range(float, 1e-3, 100.0)}

    def model(self) -> Factored:
        return Factored(lags=(self.T,), delay=1.0)


@dataclass(frozen=True)
class AhSotd(AstromFamily):
    """A&H second order with delay e^-s/(1+sT)^2, exact delay (batch T = 0.1, 0.2, 0.5, 2, 5, 10)."""

    name = "ah-sotd"
    T: float = 1.0
    ranges = {"T": Range(float, 1e-3, 100.0)}

    def model(self) -> Factored:
        return Factored(lags=(self.T, self.T), delay=1.0)


@dataclass(frozen=True)
class AhOsc(AstromFamily):
    """A&H lightly damped w0^2/((s+1)(s^2+0.2 w0 s+w0^2)) (batch w0 = 1, 2, 5, 10)."""

    name = "ah-osc"
    w0: float = 2.0
    ranges = {"w0": Range(float, 0.01, 100.0)}

    def model(self) -> Factored:
        return Factored(lags=(1.0,), resonance=(self.w0, OSC_DAMPING))


@dataclass(frozen=True)
class AhInt(AstromFamily):
    """A&H integrating 1/(s(s+1)^n) (batch n = 1, 2, 3)."""

    name = "ah-int"
    n: int = 1
    ranges = {"n": Range(int, 1, MAX_LAGS)}

    def model(self) -> Factored:
        return Factored(lags=(1.0,) * self.n, integrator=True)


FAMILIES = (AhLag, AhAlpha, AhNmp, AhFotd, AhSotd, AhOsc, AhInt)

# The benchmark batch of the paper: family -> (parameter, values)
BATCH = {
    AhLag: ("n", (1, 2, 3, 4, 8)),
    AhAlpha: ("a", (0.1, 0.2, 0.5, 1.0)),
    AhNmp: ("a", (0.1, 0.2, 0.5, 1.0, 2.0, 5.0)),
    AhFotd: ("T", (0.1, 0.2, 0.5, 2.0, 5.0, 10.0)),
    AhSotd: ("T", (0.1, 0.2, 0.5, 2.0, 5.0, 10.0)),
    AhOsc: ("w0", (1.0, 2.0, 5.0, 10.0)),
    AhInt: ("n", (1, 2, 3)),
}


def batch_specs() -> list[str]:
    """Spec strings of the whole A&H batch (34 plants)."""
    return [f"{cls.name}:{key}={value:g}" for cls, (key, values) in BATCH.items() for value in values]
