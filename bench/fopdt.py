"""First-order-plus-dead-time (FOPDT) reduction of an LTI plant, for the classic tuning rules.

``K e^{-Ls} / (1 + Ts)`` from the plant's state space and input delay:

* **Skogestad's half rule** when every pole is real and stable and no zero is
  in the left half-plane: with the time constants sorted ``tau1 >= tau2 >= ...``,
  ``T = tau1 + tau2/2`` and ``L = delay + tau2/2 + sum(tau3...) + sum(1/z)`` over
  the right-half-plane zeros ``z`` (their inverse-response times).
* **Smith's two-point step-response fit** otherwise (complex poles, left-half-
  plane zeros): with ``t28``, ``t63`` the times at which the delay-free step
  response reaches 28.3 % and 63.2 % of ``K``, ``T = 1.5 (t63 - t28)`` and
  ``L = delay + max(0, t63 - T)``.

``K`` is the exact DC gain. A multiple pole comes out of the eigenvalue solver
split into a tight ring of complex poles (multiplicity 8: by about 2 %); poles
within :data:`CLUSTER_RTOL` of a cluster's centroid are replaced by that
centroid, which is accurate, so ``1/(s+1)^8`` reduces as eight real poles at -1.

Examples
--------
>>> from bench.lti import controllable_form
>>> from bench.contracts import LTIInstance
>>> A, B, C = controllable_form(np.array([1.0]), np.poly(-np.ones(4)))
>>> inst = LTIInstance(spec="1/(s+1)^4", A=A, B=B, C=C, horizon=20.0, dt=0.01, bounds=(np.zeros(2), np.ones(2)),
...                    hand_gains=(1.0, 1.0), time_scale=1.0)
>>> m = reduce_to_fopdt(inst)
>>> m.method, round(m.gain, 6), round(m.lag, 3), round(m.delay, 3)
('half-rule', 1.0, 1.5, 2.5)
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from bench.contracts import LTIInstance, PlantInstance
from bench.errors import NotApplicable
from bench.metrics import crossing_time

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


def reduce_to_fopdt(inst: PlantInstance) -> FOPDT:
    """The FOPDT model of ``inst``; NotApplicable for a nonlinear, unstable, integrating or sign-reversing plant."""
    import control

    if not isinstance(inst, LTIInstance):
        raise NotApplicable(f"{inst.spec} is nonlinear: no LTI model to reduce to first order plus delay")
    poles = np.asarray(control.poles(inst.ss))
    if np.any(np.abs(poles) < 1e-12 * max(1.0, np.abs(poles).max())):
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
    if is_real(merged) and len(lhp_zeros) == 0 and is_real(rhp_zeros):
        return half_rule(gain, -1.0 / merged.real, 1.0 / rhp_zeros.real, inst.delay)
    return step_fit(inst, gain, poles)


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
    return FOPDT(gain, float(lag), float(dead), "half-rule")


def step_fit(inst: LTIInstance, gain: float, poles: np.ndarray) -> FOPDT:
    """Smith's two-point fit (28.3 % and 63.2 %) of the delay-free step response, plus the input delay."""
    import control

    t = np.linspace(0.0, 10.0 / np.min(-poles.real), FIT_SAMPLES)
    y = np.squeeze(control.step_response(inst.ss, T=t).outputs)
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
    response = control.frequency_response(inst.ss, omega)
    phase = np.unwrap(np.angle(np.squeeze(response.complex)))
    return bool(np.any(phase <= -np.pi))
