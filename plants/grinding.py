"""The seed paper's machine as a nonlinear force servo: robotic grinding of a propeller blade.

The PI force controller (1 kHz) commands the current of the stepping motor
whose current loop is the ``stepper`` plant; the motor torque drives the tool
through a ball screw against a compliant wrist, and the tool presses on the
blade through a unilateral contact. A force sensor with a low-pass filter and
measurement noise closes the loop. The blade surface moves under the tool as
the robot feeds along the profile.

Chain and parameters (paper values where it gives them)::

    u --limit--> i_ref --[stepper current loop G(s)]--> i --k_e--> torque
      --ball screw 2 pi/p--> F_act on the tool mass m (wrist spring k_w, damper c)
      --contact F_c = k_c max(x - s(t), 0)--> sensor 1/(tau_f s + 1) + noise --> F_meas

========  ==================  ================================================================
name      value               reason
========  ==================  ================================================================
G(s)      ``stepper``         the paper's current loop, eq. (1)-(4): L = 0.33 H, R = 8 ohm, ...
k_e       0.25 N m/A          paper (torque constant)
lead      10 mm               a common ball-screw lead for a force axis; 2 pi/lead = 628 N/(N m)
J_rotor   2.5e-5 kg m^2       the paper's "J = 250" read as g cm^2, the only unit in which it is
                              a stepper rotor inertia; reflected through the screw: 9.87 kg
m_tool    2.5 kg              a small electric grinding spindle with its disc
k_w       2 N/mm              return spring of a passive compliant wrist (paper: passive wrist)
c         300 N s/m           wrist damper and screw friction: contact mode damping ratio ~ 0.19
k_c       50 N/mm             contact stiffness of an abrasive disc on bronze (tens of N/mm)
F_nom     20 N                nominal normal grinding force of robotic blade finishing (10-50 N)
tau_f     1/(2 pi 100 Hz)     force sensor anti-aliasing low-pass at 100 Hz, below Nyquist (500 Hz)
sigma     0.2 N               sensor noise (1 % of F_nom), white at 1 kHz, before the low-pass
dt        1 ms                the controller rate (1 kHz)
I_max     2 A                 drive current limit of a stepper of this size; anti-windup by
                              conditional integration (:func:`bench.simulation.engine.pi_step`)
v_feed    10 mm/s             feed speed along the profile
R_err     5 m                 blade-curvature mismatch: the surface departs from the programmed
                              path by (v t)^2/(2 R_err), a force ramp of ~1 N/s after 1 s
waviness  5 um at 2 mm        surface waviness: a 5 Hz disturbance of about +/- 0.25 N
horizon   1 s                 about ten closed-loop settling times of a good loop
========  ==================  ================================================================

Each parameter has a valid range (:attr:`Grinding.ranges`, shown by
``tunebench list``) of about two decades around these values.

With these values the contact mode is a lightly damped 11 Hz resonance
(``sqrt((k_w + k_c)/m)``), next to the current loop's ~20 Hz poles.

Normalisation: the controller output ``u`` is the current command in units of
``i_scale = F_nom / (k_e 2 pi/lead)`` (the current whose actuator force is the
nominal force), and force is in units of ``F_nom``. The servo reference is a
unit step (the tool touches the blade at zero force at t = 0 and must press
with F_nom), so gains, the integrals and the load scenario (a unit step at the
plant input: an extra actuator force F_nom) are comparable with the unit-gain
benchmark plants. The integral metrics use the **true** contact force; the
controller sees the filtered, noisy measurement. In the load scenario the loop
starts in equilibrium at the nominal force and the output is the deviation
from it.

Simulation: exact ZOH of the linear dynamics of the current mode (contact or
lift-off), the mode chosen from the penetration at each 1 ms sample (touching,
zero penetration, counts as contact); the
contact period (~90 ms) is much longer than a sample. The noise sequence is
drawn once per instance from its seed: every candidate of one instance sees
the same noise (common random numbers).

Stability follows the engine's sampled-data semantics (the divergence guard
and the still-growing error envelope of :func:`bench.simulation.engine.still_growing`),
except that the last tenth must exceed the one before by
:data:`NOISE_GROWTH_TOL`: with noise, the envelope of a settled loop is random.
The current limit and the lift-off bound every trajectory, so a bad loop here
is mostly a large finite cost (a bouncing tool), not a divergence.

Hand gains (:meth:`GrindingModel.hand_gains`): integral action crossing over at
a fifth of the contact resonance, ``ki = w_n/(5 G0)``, PI zero on the
resonance, ``kp = ki/w_n`` (about (0.21, 13.5)). Default PI box
``[0, 3 kp] x [0, 3 ki]``; its ITSE optimum is near (0.1, 14), inside.

Uncertainty (``instance(rng)``): the stepper's L, R and KH as in
:data:`plants.stepper.SPREAD`, and relative half-widths :data:`SPREAD` on the
contact stiffness (disc wear and material, +/- 30 %), mass (+/- 10 %), wrist
damping (+/- 20 %) and wrist stiffness (+/- 10 %); a new noise seed.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from bench.model.contracts import NonlinearInstance, Plant, Range
from bench.simulation.dynamics import jit, zoh
from bench.model.lti import controllable_form
from plants.stepper import SPREAD as STEPPER_SPREAD
from plants.stepper import Stepper

SPREAD = {"k_c": 0.30, "m_tool": 0.10, "c": 0.20, "k_w": 0.10}
NOMINAL_NOISE_SEED = 20150407  # the paper's simulation date
DT = 1e-3
HORIZON = 1.0
BOX_FACTOR = 3.0  # default PI box: [0, 3 kp_hand] x [0, 3 ki_hand] (holds the ITSE optimum inside)
# state layout: [current loop (2), tool position x, tool velocity v, filtered force f]
IX, IV, IF = 2, 3, 4
# Sensor noise makes the window maxima of a settled loop random, so the engine's envelope test
# asks the last tenth to exceed the one before by this much.
NOISE_GROWTH_TOL = 0.10
NX = 5  # a compile-time constant: numba unrolls the 5x5 update (2x faster than a runtime size)


@dataclass(frozen=True)
class Grinding(Plant):
    """Robotic grinding force servo of the seed paper: stepper current loop, wrist, unilateral contact."""

    name = "grinding"
    # on the contact-mode linearisation: the contact stiffness varies +/-30 % (disc wear, blade material) and the
    # 11 Hz contact resonance is lightly damped; the drive's current limit is in the model already (a saturation)
    default_constraints = {"Ms": 1.4}

    F_nom: float = 20.0
    k_e: float = 0.25
    lead: float = 0.010
    J_rotor: float = 2.5e-5
    m_tool: float = 2.5
    k_w: float = 2000.0
    c: float = 300.0
    k_c: float = 5.0e4
    f_sensor: float = 100.0
    sigma: float = 0.2
    I_max: float = 2.0
    v_feed: float = 0.010
    R_err: float = 5.0
    wave_amp: float = 5e-6
    wave_len: float = 0.002

    # physically sensible values of each parameter, about two decades around the paper's machine
    ranges = {
        "F_nom": Range(float, 0.1, 1e4),  # N
        "k_e": Range(float, 1e-3, 100.0),  # N m/A
        "lead": Range(float, 1e-4, 1.0),  # m
        "J_rotor": Range(float, 1e-8, 1e-1),  # kg m^2
        "m_tool": Range(float, 1e-2, 1e3),  # kg
        "k_w": Range(float, 0.0, 1e7),  # N/m
        "c": Range(float, 0.0, 1e6),  # N s/m
        "k_c": Range(float, 1e2, 1e8),  # N/m
        "f_sensor": Range(float, 1.0, 1e4),  # Hz
        "sigma": Range(float, 0.0, 1e3),  # N
        "I_max": Range(float, 1e-3, 1e3),  # A
        "v_feed": Range(float, 0.0, 10.0),  # m/s
        "R_err": Range(float, 1e-3, 1e6),  # m
        "wave_amp": Range(float, 0.0, 1e-2),  # m
        "wave_len": Range(float, 1e-5, 10.0),  # m
    }

    @property
    def force_per_amp(self) -> float:
        """Actuator force per ampere, ``k_e 2 pi / lead`` (N/A)."""
        return self.k_e * 2.0 * math.pi / self.lead

    def instance(self, rng: np.random.Generator | None = None) -> NonlinearInstance:
        """The nominal machine, or one with perturbed L, R, KH, k_c, mass, damping, wrist stiffness and noise."""
        stepper = Stepper()
        values = {k: getattr(self, k) for k in SPREAD}
        current = {k: getattr(stepper, k) for k in STEPPER_SPREAD}
        seed = NOMINAL_NOISE_SEED
        if rng is not None:
            values = {k: v * (1.0 + SPREAD[k] * rng.uniform(-1.0, 1.0)) for k, v in values.items()}
            current = {k: v * (1.0 + STEPPER_SPREAD[k] * rng.uniform(-1.0, 1.0)) for k, v in current.items()}
            seed = int(rng.integers(2**63 - 1))
        model = GrindingModel.build(self, stepper.polynomials(**current), noise_seed=seed, **values)
        nominal = model if rng is None else self.instance().model
        kp, ki = nominal.hand_gains()
        return NonlinearInstance(
            spec=self.spec, horizon=HORIZON, dt=DT, bounds=(np.zeros(2), np.array([BOX_FACTOR * kp, BOX_FACTOR * ki])),
            hand_gains=(kp, ki), time_scale=nominal.time_scale, u_limit=model.u_limit, model=model,
        )  # fmt: skip


@jit
def grinding_output(x, i, k, data):
    """The true contact force and the filtered, noisy measurement, both in units of F_nom."""
    _, _, surface, _, kc_n, inv_f = data
    pen = x[IX, i] - surface[k]
    return (kc_n * pen if pen >= 0.0 else 0.0), x[IF, i] * inv_f


@jit
def grinding_update(x, i, u, d, k, data, x_next):
    """Exact ZOH over one sample of the mode the penetration selects (touching, zero penetration, is contact)."""
    Phi, Gam, surface, noise, _, _ = data
    s = surface[k]
    nk = noise[k]
    u_in = u + d
    mode = 0 if x[IX, i] - s >= 0.0 else 1  # index, not array aliasing: no reference counting in the loop
    for a in range(NX):
        v = Gam[mode, a, 0] * u_in + Gam[mode, a, 1] * s + Gam[mode, a, 2] * nk
        for b in range(NX):
            v += Phi[mode, a, b] * x[b, i]
        x_next[a, i] = v


@dataclass(frozen=True, eq=False)
class GrindingModel:
    """One machine: continuous matrices of both contact modes, surface and noise (a :class:`bench.NonlinearModel`).

    ``A_contact, A_free`` (5, 5) and ``B`` (5, 3) act on the state described
    in the module docstring with inputs ``(u, s, n)``: normalised current
    command, surface position (m) and sensor noise (N). The engine runs the
    loop around :func:`grinding_output` and :func:`grinding_update`.
    """

    output = staticmethod(grinding_output)
    update = staticmethod(grinding_update)
    rate = None
    growth_tolerance = NOISE_GROWTH_TOL

    A_contact: np.ndarray
    A_free: np.ndarray
    B_contact: np.ndarray
    B_free: np.ndarray
    c_current: np.ndarray
    k_c: float
    F_nom: float
    u_limit: float
    u_eq: float
    x_eq: np.ndarray
    sigma: float
    noise_seed: int
    surface_params: tuple[float, float, float, float]  # v_feed, R_err, wave_amp, wave_len
    _cache: dict = field(default_factory=dict, repr=False)

    @classmethod
    def build(cls, p: Grinding, current_tf, *, noise_seed: int, k_c, m_tool, c, k_w) -> GrindingModel:
        """Assemble the matrices from the plant parameters and the current loop's transfer function."""
        Ai, Bi, Ci = controllable_form(*current_tf)
        m = m_tool + p.J_rotor * (2.0 * math.pi / p.lead) ** 2
        i_scale = p.F_nom / p.force_per_amp
        tau_f = 1.0 / (2.0 * math.pi * p.f_sensor)
        A = np.zeros((5, 5))
        B = np.zeros((5, 3))
        A[:2, :2] = Ai
        B[:2, 0] = Bi[:, 0] * i_scale  # i_ref = u i_scale
        A[IX, IV] = 1.0
        A[IV, :2] = p.force_per_amp * Ci[0] / m
        A[IV, IX] = -k_w / m
        A[IV, IV] = -c / m
        A[IF, IF] = -1.0 / tau_f
        B[IF, 2] = 1.0 / tau_f
        A_free, B_free = A.copy(), B.copy()
        A[IV, IX] -= k_c / m  # contact: F_c = k_c (x - s)
        B[IV, 1] = k_c / m
        A[IF, IX] = k_c / tau_f
        B[IF, 1] = -k_c / tau_f
        # equilibrium at the nominal force with s = 0, for the load scenario
        x_pos = p.F_nom / k_c
        i_eq = (k_w * x_pos + p.F_nom) / p.force_per_amp
        x_eq = np.zeros(5)
        x_eq[:2] = -np.linalg.solve(Ai, Bi[:, 0]) * i_eq
        x_eq[IX], x_eq[IF] = x_pos, p.F_nom
        return cls(A_contact=A, A_free=A_free, B_contact=B, B_free=B_free, c_current=Ci[0].copy(), k_c=k_c,
                   F_nom=p.F_nom, u_limit=p.I_max / i_scale, u_eq=i_eq / i_scale, x_eq=x_eq, sigma=p.sigma, noise_seed=noise_seed,
                   surface_params=(p.v_feed, p.R_err, p.wave_amp, p.wave_len))  # fmt: skip

    def hand_gains(self) -> tuple[float, float]:
        """Integral action crossing over at a fifth of the contact resonance, PI zero on the resonance.

        ``ki = w_n / (5 G0)`` with ``G0`` the static contact gain from ``u`` to
        ``F/F_nom`` and ``w_n`` the modulus of the contact-mode resonant poles;
        ``kp = ki / w_n``. The usual cautious choice for a stiff, lightly damped contact.
        """
        poles = np.linalg.eigvals(self.A_contact)
        w_n = float(np.abs(poles[np.argmin(np.abs(poles.real))]))
        static = -self.C_force @ np.linalg.solve(self.A_contact, self.B_contact[:, 0])
        ki = w_n / (5.0 * float(static))
        return ki / w_n, ki

    @property
    def C_force(self) -> np.ndarray:
        """Output row of the contact force in units of F_nom (contact mode, surface at 0)."""
        c = np.zeros(NX)
        c[IX] = self.k_c / self.F_nom
        return c

    def linearised(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(A, B, C)`` of the contact mode from the current command ``u`` to the measured force / F_nom.

        The frequency constraints of :mod:`bench.tuning.constraints` use it: the loop
        the PI closes while the tool presses on the blade, without the current
        limit, the lift-off and the 1 kHz sampling (a hold lags by half a sample,
        about 2 degrees at the 11 Hz contact resonance).
        """
        c = np.zeros((1, NX))
        c[0, IF] = 1.0 / self.F_nom
        return self.A_contact.copy(), self.B_contact[:, [0]].copy(), c

    @property
    def time_scale(self) -> float:
        """The slowest time constant of the linear contact-mode dynamics (s)."""
        return float(1.0 / np.min(np.abs(np.linalg.eigvals(self.A_contact).real)))

    def surface(self, t: np.ndarray) -> np.ndarray:
        """Surface position under the tool (m): curvature mismatch plus waviness."""
        v, R, a, lam = self.surface_params
        return (v * t) ** 2 / (2.0 * R) + a * np.sin(2.0 * math.pi * v * t / lam)

    def noise(self, n_samples: int) -> np.ndarray:
        """The instance's sensor noise sequence (N), the same on every call."""
        return self.sigma * np.random.default_rng(self.noise_seed).standard_normal(n_samples)

    def discretised(self, dt: float):
        """ZOH matrices ``(Phi_contact, Gamma_contact, Phi_free, Gamma_free)`` at sample time ``dt`` (cached)."""
        if dt not in self._cache:
            self._cache[dt] = (*zoh_inputs(self.A_contact, self.B_contact, dt), *zoh_inputs(self.A_free, self.B_free, dt))
        return self._cache[dt]

    def grid_data(self, t: np.ndarray, dt: float) -> tuple:
        """``(Phi, Gamma, surface, noise, k_c/F_nom, 1/F_nom)`` on the grid ``t``: both modes' ZOH stacked, mode 0 contact."""
        Pc, Gc, Pf, Gf = self.discretised(dt)
        return (
            np.stack([Pc, Pf]),
            np.stack([Gc, Gf]),
            self.surface(t),
            self.noise(len(t)),
            self.k_c / self.F_nom,
            1.0 / self.F_nom,
        )

    def start(self, r: float, d: float) -> tuple[np.ndarray, float, float]:
        """Servo: at rest, touching the blade at zero force. Load (``r = 0``): in equilibrium at the nominal force."""
        if r == 0.0:
            return self.x_eq, self.u_eq, 1.0
        return np.zeros(NX), 0.0, 0.0


def zoh_inputs(A, B, dt):
    """ZOH ``(Phi, Gamma)`` of ``x' = A x + B u`` for several inputs: Gamma has one column per input."""
    columns = [zoh(A, B[:, [j]], dt) for j in range(B.shape[1])]
    return columns[0][0], np.ascontiguousarray(np.column_stack([gamma for _, gamma in columns]))
