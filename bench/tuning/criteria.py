"""Criteria of a multi-objective problem, their values, and the scalarisation that lets a scalar tuner trade them off.

A criterion is written ``METRIC`` or ``METRIC@SCENARIO`` and every criterion is
minimised; a list is comma-separated, ``"itse,iae@load,Ms"``:

===========================  ==========================================================
criterion                    value
===========================  ==========================================================
``ise`` ... ``itse``         the integral of the error in a scenario (``@servo`` default)
``peak_u``                   max |u| over the run in a scenario (``@servo`` default)
``tv_u``                     total variation of u in a scenario (the trajectory is kept for it)
``Ms``, ``Mt``, ``Mks``      the peak sensitivities (no scenario: a property of the loop)
===========================  ==========================================================

The margins (``gain_margin``, ``phase_margin_deg``) are maximised and are not
criteria: ``Ms`` bounds both (``gm >= Ms/(Ms-1)``, ``pm >= 2 asin(1/(2 Ms))``) and is
minimised. An unstable candidate has ``inf`` in every criterion.

A scalar tuner trades the criteria off through the augmented Chebyshev
scalarisation of ParEGO (Knowles 2006), ``g(f; w) = max_j w_j f'_j + rho sum_j
w_j f'_j`` with ``rho`` = :data:`RHO`, ``f' = (f - ideal)/(nadir - ideal)`` (the span at
least a millionth of the criterion's magnitude, :class:`~bench.tuning.dominance.Normalisation`). The
ideal and nadir points come from a fixed design of the search box, not from a
run (:data:`DESIGN_POINTS` unscrambled Sobol points but the zero controller: the minimum and maximum of
each criterion over the design's non-dominated stable points and, under
constraints, over the non-dominated points that meet them, of the first
:data:`DENSE_DESIGN_POINTS` Sobol points where none of the design does), so
every tuner is scored on the same scale. :func:`weight_design` gives the weight vectors a
budget is split over.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass

import numpy as np

from bench.loop.metrics import total_variation
from bench.model.errors import UsageError, shown
from bench.simulation.engine import INTEGRALS, SCENARIOS, Simulation
from bench.tuning.constraints import FREQUENCY_PEAKS, MARGIN_METRICS, time_values
from bench.tuning.dominance import Normalisation, non_dominated

# criterion name -> column of Simulation.integrals
INTEGRAL_CRITERIA = {name.lower(): j for j, name in enumerate(INTEGRALS)}
# criteria of one scenario's response: the integrals, the peak and the total variation of u
SCENARIO_CRITERIA = (*INTEGRAL_CRITERIA, "peak_u", "tv_u")
CRITERIA = (*SCENARIO_CRITERIA, *FREQUENCY_PEAKS)
DEFAULT_SCENARIO = "servo"
# the augmentation of the Chebyshev scalarisation (ParEGO's value)
RHO = 0.05
# points of the fixed design the ideal and nadir estimates come from, and of the denser one taken when no point of
# the first meets the constraints (a bound such as peak_u <= 0.8 that leaves a corner of the box)
DESIGN_POINTS = 256
DENSE_DESIGN_POINTS = 4096
# divisions of the simplex-lattice weight design: 5 weight vectors for 2 criteria, 6 for 3, 10 for 4
LATTICE_DIVISIONS = {2: 4}
DEFAULT_DIVISIONS = 2


@dataclass(frozen=True)
class Criterion:
    """A minimised quantity: ``metric`` in ``scenario`` (None for the frequency peaks)."""

    metric: str
    scenario: str | None = None

    def __str__(self) -> str:
        return self.metric if self.scenario is None else f"{self.metric}@{self.scenario}"


def parse_criterion(text: str) -> Criterion:
    """``"iae@load"`` as a :class:`Criterion` (a one-line UsageError for anything else).

    Examples
    --------
    >>> str(parse_criterion("ITSE")), str(parse_criterion("iae@load")), str(parse_criterion("Ms"))
    ('itse@servo', 'iae@load', 'Ms')
    """
    if not isinstance(text, str):
        raise UsageError(f"a criterion is a text METRIC or METRIC@SCENARIO, got {shown(text)}")
    name, at, scenario = (part.strip() for part in text.partition("@"))
    metric = {c.lower(): c for c in CRITERIA}.get(name.lower())
    if metric is None:
        if name in MARGIN_METRICS:
            raise UsageError(f"{name} is maximised and cannot be a criterion (all are minimised); use Ms, which bounds "
                             f"the gain and phase margins")  # fmt: skip
        raise UsageError(f"unknown criterion metric {shown(name)} in {shown(text)}; valid: {', '.join(CRITERIA)}")
    if metric in FREQUENCY_PEAKS:
        if at:
            raise UsageError(f"criterion {shown(text)}: {metric} is a property of the loop and takes no scenario")
        return Criterion(metric)
    if at and scenario not in SCENARIOS:
        raise UsageError(f"unknown scenario {shown(scenario)} in criterion {shown(text)}; valid: {', '.join(SCENARIOS)}")
    return Criterion(metric, scenario if at else DEFAULT_SCENARIO)


def parse_criteria(spec: str | Iterable[str | Criterion]) -> tuple[Criterion, ...]:
    """The criteria of ``"itse,iae@load,Ms"`` (or of a sequence of such texts): at least 2, none twice.

    Examples
    --------
    >>> [str(c) for c in parse_criteria("itse, iae@load, Ms")]
    ['itse@servo', 'iae@load', 'Ms']
    >>> parse_criteria("itse,itse@servo")
    Traceback (most recent call last):
    ...
    bench.model.errors.UsageError: criterion itse@servo is given twice
    """
    items = spec.split(",") if isinstance(spec, str) else list(spec)
    out = tuple(item if isinstance(item, Criterion) else parse_criterion(item) for item in items)
    names = [str(c) for c in out]
    twice = next((n for n in names if names.count(n) > 1), None)
    if twice:
        raise UsageError(f"criterion {twice} is given twice")
    if len(out) < 2:
        raise UsageError(f"a multi-objective problem needs at least 2 criteria, got {len(out)}: {', '.join(names) or 'none'}")
    return out


def scenarios(criteria: Iterable[Criterion]) -> tuple[str, ...]:
    """The scenarios the criteria are measured in, in the order of :data:`~bench.simulation.engine.SCENARIOS`."""
    used = {c.scenario for c in criteria}
    return tuple(s for s in SCENARIOS if s in used)


def stored_scenarios(criteria: Iterable[Criterion]) -> tuple[str, ...]:
    """The scenarios whose trajectories a criterion needs (the total variation of u)."""
    return scenarios(c for c in criteria if c.metric == "tv_u")


def criteria_values(criteria: Iterable[Criterion], sims: Mapping[str, Simulation], peaks: Mapping[str, np.ndarray]) -> np.ndarray:
    """The (n, k) criteria of a batch: ``sims`` its simulation per scenario, ``peaks`` its frequency peaks.

    A candidate unstable in any of the simulations has ``inf`` in every criterion.
    """
    columns = []
    for c in criteria:
        if c.scenario is None:
            columns.append(np.asarray(peaks[c.metric], dtype=float))
            continue
        sim = sims[c.scenario]
        if c.metric in INTEGRAL_CRITERIA:
            columns.append(sim.integrals[:, INTEGRAL_CRITERIA[c.metric]].astype(float))
        elif c.metric == "peak_u":
            columns.append(time_values(sim, ["peak_u"])["peak_u"])
        else:
            if sim.u is None:
                raise ValueError(f"criterion {c} needs the control trajectory: simulate with store=True")
            with np.errstate(invalid="ignore", over="ignore"):
                columns.append(np.where(sim.stable, total_variation(sim.u), np.inf))
    F = np.column_stack(columns)
    stable = np.logical_and.reduce([sim.stable for sim in sims.values()])
    F[~stable] = np.inf
    return F


# --------------------------------------------------------------------------- scalarisation


def normalisation_from(F, non_dominated_mask) -> Normalisation:
    """Ideal and nadir over the rows of ``F`` the mask selects; 0 and 1 for a criterion that has none."""
    front = np.asarray(F, dtype=float)[non_dominated_mask]
    if not len(front):
        k = np.shape(F)[1]
        return Normalisation(np.zeros(k), np.ones(k))
    return Normalisation(front.min(axis=0), front.max(axis=0))


def front_box(F, mask) -> Normalisation:
    """The ideal and nadir of the non-dominated rows among those of ``F`` that ``mask`` selects (finite rows)."""
    F, mask = np.asarray(F, dtype=float), np.asarray(mask, dtype=bool)
    front = np.zeros(len(F), dtype=bool)
    front[mask] = non_dominated(F[mask])
    return normalisation_from(F, front)


def design(lo, hi, n: int = DESIGN_POINTS) -> np.ndarray:
    """The first ``n`` (a power of 2) unscrambled Sobol points of the box ``[lo, hi]`` but the corner ``lo``, shape (n - 1, dim)."""
    from scipy.stats import qmc

    lo, hi = np.asarray(lo, dtype=float), np.asarray(hi, dtype=float)
    unit = qmc.Sobol(len(lo), scramble=False).random_base2(int(n).bit_length() - 1)
    # the first point is the box's corner lo: on a gain box the zero controller, which does nothing
    return lo + unit[1:] * (hi - lo)


def chebyshev(F, weights, normalisation: Normalisation, rho: float = RHO) -> np.ndarray:
    """The augmented Chebyshev scalarisation ``max_j w_j f'_j + rho sum_j w_j f'_j`` of each row of ``F``.

    ``inf`` where a criterion is infinite (an unstable loop).

    Examples
    --------
    >>> unit = Normalisation(np.zeros(2), np.ones(2))
    >>> chebyshev([[0.2, 0.6], [np.inf, 0.0]], [0.5, 0.5], unit).tolist()
    [0.32, inf]
    """
    with np.errstate(invalid="ignore"):  # a zero weight times an infinite criterion: inf, not NaN
        Z = np.where(np.isinf(np.asarray(F, dtype=float)), np.inf, normalisation(F) * np.asarray(weights, dtype=float))
    return Z.max(axis=1) + rho * Z.sum(axis=1)


def simplex_lattice(k: int, divisions: int) -> np.ndarray:
    """The weight vectors of ``k`` criteria whose components are multiples of ``1/divisions`` summing to 1.

    Examples
    --------
    >>> simplex_lattice(2, 4).tolist()
    [[0.0, 1.0], [0.25, 0.75], [0.5, 0.5], [0.75, 0.25], [1.0, 0.0]]
    >>> len(simplex_lattice(3, 2)), len(simplex_lattice(3, 3))
    (6, 10)
    """

    def compositions(total: int, parts: int):
        if parts == 1:
            yield (total,)
            return
        for first in range(total + 1):
            for rest in compositions(total - first, parts - 1):
                yield (first, *rest)

    return np.array(sorted(compositions(divisions, k)), dtype=float) / divisions


def weight_design(k: int) -> np.ndarray:
    """The weight vectors a budget is split over for ``k`` criteria (:data:`LATTICE_DIVISIONS`)."""
    return simplex_lattice(k, LATTICE_DIVISIONS.get(k, DEFAULT_DIVISIONS))
