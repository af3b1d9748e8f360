"""The seed paper's plant: the current loop of a two-phase hybrid stepping motor.

Eq. (1)-(3) of the paper::

    G(s) = A(s) / B(s)
    A(s) = (K_Pi s + K_Ii) KH
    B(s) = L TH s^3 + (R TH + L) s^2 + R s + (K_Pi s + K_Ii) KH

With L = 0.33 H, R = 8 ohm, K_Pi = 5, K_Ii = 500, KH = 15 and TH = 0 this is
eq. (4), G(s) = (75 s + 7500) / (0.33 s^2 + 83 s + 7500): DC gain 1, poles
-125.76 +/- 83.14j. The model is built from the physical parameters, not from
the final polynomial, so each of them can be overridden in the spec string.

Valid ranges (:attr:`Stepper.ranges`, shown by ``tunebench list``): a winding
of 1 uH to 1 kH and 1 mOhm to 10 kOhm, drive gains up to 1e4 (K_Pi, KH) and
1e6 (K_Ii), and TH = 0 (no filter) or a filter time constant from 1 ns to 1 s.
Below 1 ns the filter pole lies beyond 1e9 rad/s, faster than any current
sensor; the limits keep every closed-loop quantity of the model within
double precision.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from bench.model.contracts import LTIInstance, Plant, Range
from bench.model.lti import controllable_form

# Relative half-widths of the uniform perturbations of a perturbed instance:
# winding resistance and inductance drift with temperature and current (+/-10 %),
# the drive's current-loop gains are set digitally and stay within +/-5 %.
SPREAD = {"L": 0.10, "R": 0.10, "KH": 0.05}


@dataclass(frozen=True)
class Stepper(Plant):
    """Two-phase hybrid stepping motor current loop of the seed paper, eq. (1)-(4)."""

    name = "stepper"
    # the drive's 2 A current rating (grinding's I_max for this motor size): the command of a 1 A step may not exceed it
    default_constraints = {"peak_u": 2.0}

    L: float = 0.33
    R: float = 8.0
    K_Pi: float = 5.0
    K_Ii: float = 500.0
    KH: float = 15.0
    TH: float = 0.0

    ranges = {
        "L": Range(float, 1e-6, 1e3),
        "R": Range(float, 1e-3, 1e4),
        "K_Pi": Range(float, 0.0, 1e4),
        "K_Ii": Range(float, 1e-3, 1e6),
        "KH": Range(float, 1e-3, 1e4),
        "TH": Range(float, 1e-9, 1.0, zero=True),
    }

    def polynomials(self, L: float | None = None, R: float | None = None, KH: float | None = None):
        """Numerator and denominator coefficients of G(s), highest power first, leading zeros removed."""
        L = self.L if L is None else L
        R = self.R if R is None else R
        KH = self.KH if KH is None else KH
        num = np.array([self.K_Pi * KH, self.K_Ii * KH])
        den = np.array([L * self.TH, R * self.TH + L, R, 0.0]) + np.array([0.0, 0.0, self.K_Pi * KH, self.K_Ii * KH])
        den = np.trim_zeros(den, "f")
        return num, den

    def instance(self, rng: np.random.Generator | None = None) -> LTIInstance:
        """The nominal current loop, or one with L, R, KH drawn within :data:`SPREAD`."""
        values = {k: getattr(self, k) for k in SPREAD}
        if rng is not None:
            values = {k: v * (1.0 + SPREAD[k] * rng.uniform(-1.0, 1.0)) for k, v in values.items()}
        num, den = self.polynomials(**values)
        A, B, C = controllable_form(num, den)
        # from the nominal model, like the box and the hand gains: a tuner does not know the perturbation
        slowest = np.min(np.abs(np.roots(self.polynomials()[1]).real))
        return LTIInstance(
            spec=self.spec,
            A=A,
            B=B,
            C=C,
            horizon=0.2,
            dt=5e-6,
            bounds=(np.array([0.0, 0.0]), np.array([100.0, 1000.0])),
            hand_gains=(20.0, 40.0),
            time_scale=float(1.0 / slowest),
        )
