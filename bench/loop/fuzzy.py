"""The paper's fuzzy gain scheduler: rule base, Mamdani inference, tabulated control surfaces.

Two Mamdani systems share the inputs: the scaled error ``E = ke*e`` on [-3, 3]
(sets NB..PB, triangles of half-width 1 centred at -3..3) and the scaled change
of error ``EC = kec*de/dt`` on [-1, 1] (sets N, Z, P centred at -1, 0, 1).
Their outputs ``kp`` and ``ki`` live on [0, 6] (sets VS, S, MS, M, MB, B, VB,
triangles of half-width 1 centred at 0..6). Inference is min for AND and for
implication, max for aggregation, and the centroid (computed exactly).
The outputs multiply the base gains as ``Kp = kp0*kp/3`` and ``Ki = ki0*ki/3``
(see :func:`bench.simulation.engine.pi_step`), so an output of 3 (M) leaves a gain unchanged.

The paper's rule base (its Figure 13) is not in its text; :data:`KP_RULES` and
:data:`KI_RULES` are this project's documented design (README, "The fuzzy PI").

Inputs are clipped to their universes, where the input sets form a partition
of unity, so at least one rule fires at every point and the centroid is always
defined.
"""

from __future__ import annotations

import functools
from pathlib import Path

import numpy as np
from numba import njit

from bench.model.contracts import GainSchedule, PlantInstance
from bench.simulation.engine import bilinear_pair

E_RANGE = (-3.0, 3.0)
EC_RANGE = (-1.0, 1.0)
OUT_RANGE = (0.0, 6.0)

E_SETS = ("NB", "NM", "NS", "Z", "PS", "PM", "PB")
EC_SETS = ("N", "Z", "P")
OUT_SETS = ("VS", "S", "MS", "M", "MB", "B", "VB")
# Centres of the triangles; every set has half-width 1 (e.g. NB = (-4, -3, -2)).
E_CENTRES = np.arange(-3.0, 4.0)
EC_CENTRES = np.arange(-1.0, 2.0)
OUT_CENTRES = np.arange(0.0, 7.0)

# Rule tables: row = ec set (N, Z, P), column = e set (NB .. PB), entry = output set.
KP_RULES = (
    ("VB", "B", "MB", "M", "M", "MS", "S"),
    ("VB", "B", "MB", "MS", "MB", "B", "VB"),
    ("S", "MS", "M", "M", "MB", "B", "VB"),
)
KI_RULES = (
    ("VS", "VS", "S", "B", "MB", "MS", "S"),
    ("VS", "S", "M", "VB", "M", "S", "VS"),
    ("S", "MS", "MB", "B", "S", "VS", "VS"),
)

# Resolution of the tabulated surfaces: knots every 0.01 in E and EC, so the
# rule-switching lines E = integer and EC in {-1, 0, 1} fall on the grid.
# Bilinear lookup error against direct inference over 200,000 uniform points of
# the input universes: max 0.010 (kp) and 0.039 (ki, at the cusp of the Z/Z peak,
# where ki falls with slope ~10 per unit of E), 99th percentile below 0.001.
# Tabulating takes about 1 s, once per process.
SCHEDULE_SHAPE = (601, 201)


def rule_indices(rules) -> np.ndarray:
    """Rule table of set names as an int array (3, 7) of output-set indices."""
    return np.array([[OUT_SETS.index(name) for name in row] for row in rules])


def triangles(x: np.ndarray, centres: np.ndarray) -> np.ndarray:
    """Membership of each ``x`` in unit half-width triangles at ``centres``: shape ``x.shape + (k,)``."""
    return np.maximum(0.0, 1.0 - np.abs(np.asarray(x, dtype=float)[..., None] - centres))


def rule_strengths(E, EC, rules) -> np.ndarray:
    """Firing strength of each output set (max over its rules of min(mu_e, mu_ec)): shape (n, 7)."""
    E = np.clip(np.ravel(np.asarray(E, dtype=float)), *E_RANGE)
    EC = np.clip(np.ravel(np.asarray(EC, dtype=float)), *EC_RANGE)
    mu_e = triangles(E, E_CENTRES)  # (n, 7)
    mu_ec = triangles(EC, EC_CENTRES)  # (n, 3)
    fire = np.minimum(mu_ec[:, :, None], mu_e[:, None, :])  # (n, 3, 7): rule (ec set, e set)
    strength = np.zeros((len(E), len(OUT_SETS)))
    idx = rule_indices(rules).ravel()
    fire = fire.reshape(len(E), -1)
    for k in range(len(OUT_SETS)):
        mask = idx == k
        if mask.any():
            strength[:, k] = fire[:, mask].max(axis=1)
    return strength


def centroid(strength: np.ndarray) -> np.ndarray:
    """Exact centroid of the max-aggregated, min-clipped output sets over the output universe.

    On each unit interval ``[k, k+1]`` only the sets centred at ``k`` and ``k+1``
    are non-zero, so the aggregated membership is
    ``max(min(a, 1-u), min(b, u))`` with ``u = z - k``: piecewise linear, with
    breakpoints among ``u in {1-a, b, a, 1-b, 1/2}``. Integrating it exactly
    between those breakpoints gives the centroid a fine output grid tends to,
    without the grid's cost or its discretisation error.

    Parameters
    ----------
    strength : ndarray, shape (n, 7)
        Firing strength of each output set, in [0, 1].

    Returns
    -------
    ndarray, shape (n,)
    """
    a = strength[:, :-1, None]  # left set of each unit interval, (n, 6, 1)
    b = strength[:, 1:, None]  # right set
    edges = np.broadcast_to(np.array([0.0, 1.0, 0.5]), a.shape[:2] + (3,))
    u = np.sort(np.clip(np.concatenate([edges, 1 - a, b, a, 1 - b], axis=2), 0.0, 1.0), axis=2)
    f = np.maximum(np.minimum(a, 1 - u), np.minimum(b, u))  # linear between consecutive u
    z = u + OUT_CENTRES[:-1, None]
    du = np.diff(u, axis=2)
    f0, f1, z0, z1 = f[..., :-1], f[..., 1:], z[..., :-1], z[..., 1:]
    area = (du * (f0 + f1) / 2).sum(axis=(1, 2))
    moment = (du * (z0 * (2 * f0 + f1) + z1 * (f0 + 2 * f1)) / 6).sum(axis=(1, 2))
    return moment / area


def infer(E, EC) -> tuple[np.ndarray, np.ndarray]:
    """Defuzzified ``(kp, ki)`` on [0, 6] at scaled inputs ``E``, ``EC`` (clipped to their universes).

    Examples
    --------
    >>> kp, ki = infer([0.0], [0.0])  # only Z/Z fires: kp = MS, ki = VB clipped at 6
    >>> round(float(kp[0]), 4), round(float(ki[0]), 4)
    (2.0, 5.6667)
    """
    E, EC = np.broadcast_arrays(np.asarray(E, dtype=float), np.asarray(EC, dtype=float))
    kp = centroid(rule_strengths(E, EC, KP_RULES))
    ki = centroid(rule_strengths(E, EC, KI_RULES))
    return kp.reshape(E.shape), ki.reshape(E.shape)


def tabulate(n_e: int, n_ec: int) -> GainSchedule:
    """The two control surfaces on a uniform ``n_e`` x ``n_ec`` grid over the input universes."""
    if n_e < 2 or n_ec < 2:
        raise ValueError(f"a table needs at least 2 x 2 knots, got {n_e} x {n_ec}")
    E, EC = np.meshgrid(np.linspace(*E_RANGE, n_e), np.linspace(*EC_RANGE, n_ec), indexing="ij")
    kp, ki = infer(E, EC)
    for table in (kp, ki):
        table.setflags(write=False)
    return GainSchedule(e_range=E_RANGE, ec_range=EC_RANGE, kp_table=kp, ki_table=ki)


@functools.cache
def paper_schedule() -> GainSchedule:
    """The paper's fuzzy rule base tabulated at :data:`SCHEDULE_SHAPE` (computed once per process)."""
    return tabulate(*SCHEDULE_SHAPE)


def scheduled_multipliers(schedule: GainSchedule, E, EC) -> tuple[np.ndarray, np.ndarray]:
    """The gain multipliers ``(kp, ki)`` read from ``schedule`` at ``(E, EC)`` by the engine's own bilinear kernel."""
    from bench.simulation.engine import schedule_arrays

    _, geometry, Tp, Ti = schedule_arrays(schedule)
    E, EC = (np.ravel(a) for a in np.broadcast_arrays(np.asarray(E, float), np.asarray(EC, float)))
    kp, ki = np.empty(len(E)), np.empty(len(E))
    _lookup_kernel(Tp, Ti, np.asarray(geometry, dtype=float), E, EC, kp, ki)
    return kp, ki


@njit(cache=True)
def _lookup_kernel(Tp, Ti, geometry, E, EC, kp, ki):
    e0, de, c0, dc = geometry
    for n in range(len(E)):
        kp[n], ki[n] = bilinear_pair(Tp, Ti, e0, de, c0, dc, E[n], EC[n])


def default_scaling(instance: PlantInstance, amplitude: float = 1.0) -> tuple[float, float]:
    """Default input scaling ``(ke, kec)`` from the reference amplitude and the plant's time scale.

    ``ke = 3/amplitude`` maps an error of one full reference step onto the edge
    of the error universe (PB/NB). ``kec = time_scale/amplitude`` maps a rate of
    change of one reference step per open-loop time constant onto the edge of
    the change-of-error universe (P/N); faster transients saturate there.
    """
    if not amplitude > 0:
        raise ValueError(f"the reference amplitude must be > 0, got {amplitude}")
    return E_RANGE[1] / amplitude, EC_RANGE[1] * instance.time_scale / amplitude


# The fuzzy PI's search box: base gains over the plant's PI box, input scaling
# from 0 (that input ignored) up to this multiple of the default scaling.
SCALING_SPAN = 10.0


def fuzzy_box(instance: PlantInstance) -> tuple[np.ndarray, np.ndarray]:
    """Search box of ``(kp0, ki0, ke, kec)``: base gains whose scheduled gains stay in the PI box.

    The multipliers reach ``max(table)/3`` (17/9 for both tables), so the base
    gains' upper bounds are the PI box's divided by that reach: the scheduled
    ``Kp(t)``, ``Ki(t)`` never leave the plant's PI box, and a fuzzy tuner
    competes on the same gain range as the fixed-gain tuners. The input scaling
    runs from 0 (that input ignored) to ``SCALING_SPAN`` times its default.
    """
    lo, hi = instance.bounds
    schedule = paper_schedule()
    reach = np.array([schedule.kp_table.max(), schedule.ki_table.max()]) / 3.0
    ke, kec = default_scaling(instance)
    return np.concatenate([lo, [0.0, 0.0]]), np.concatenate([hi / reach, [SCALING_SPAN * ke, SCALING_SPAN * kec]])


def plot_surfaces(path, schedule: GainSchedule | None = None) -> Path:
    """Draw the kp and ki control surfaces (as the paper's Figures 11-12) into a PNG at ``path``."""
    from bench.model.atomic import savefig

    return savefig(surfaces_figure(schedule), Path(path), dpi=110)


def surfaces_figure(schedule: GainSchedule | None = None):
    """The kp and ki control surfaces (as the paper's Figures 11-12) as a matplotlib Figure."""
    from matplotlib.figure import Figure  # no pyplot: no global backend or figure state

    schedule = paper_schedule() if schedule is None else schedule
    n_e, n_ec = schedule.kp_table.shape
    E, EC = np.meshgrid(np.linspace(*schedule.e_range, n_e), np.linspace(*schedule.ec_range, n_ec), indexing="ij")
    fig = Figure(figsize=(11, 4.5), layout="constrained")
    for k, (label, table) in enumerate((("kp", schedule.kp_table), ("ki", schedule.ki_table))):
        ax = fig.add_subplot(1, 2, k + 1, projection="3d")
        # rasterized: in a PDF or SVG the thousands of facets stay one image, the axes and labels vector
        ax.plot_surface(E, EC, table, cmap="viridis", rstride=10, cstride=5, linewidth=0.15, edgecolor="0.3", rasterized=True)
        ax.set_xlabel("E = ke·e")
        ax.set_ylabel("EC = kec·de/dt")
        ax.set_zlabel(label)
        ax.set_zlim(*OUT_RANGE)
        ax.set_title(f"{label} surface (output 3 = base gain)")
        ax.view_init(elev=28, azim=-125)
    return fig
