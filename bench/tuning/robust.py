"""Robust cost: a candidate's cost and constraint values aggregated over K perturbed plant instances.

Config: ``robust = { samples = 8, aggregate = "mean" }`` with ``aggregate`` one of
``mean``, ``max`` (the worst case) or ``cvar:ALPHA`` (the mean of the worst
ALPHA share of the K instances, ``0 < ALPHA <= 1``: the ``floor(ALPHA K)`` worst
and the fraction left of the next one, the empirical distribution's CVaR). The K instances are drawn once
per case from the block's seed (:func:`bench.experiment.seeding.robust_rng`), so every
candidate and every tuner of a (plant, seed) block is judged on the same K
(common random numbers). A candidate counts once against the budget, whatever K.

"Worst" follows each quantity's direction: larger is worse for the cost and for
upper-bound metrics (Ms, peak_u, ...), smaller for lower-bound ones (gain and
phase margin), so ``max`` gives the smallest margin over the K instances. A loop
unstable on one instance has an infinite mean, maximum and CVaR.

A margin is averaged as a harmonic mean (of all K, or of the CVaR's tail): the
mean of its reciprocals, inverted. A margin is infinite on an instance without a
crossover (no phase crossover, say, of a PI on a lag of order two), which limits
nothing; its reciprocal is 0 (for the gain margin, ``|L|`` at the phase
crossover), so it counts as the largest margin without making the mean infinite
whatever the other instances' margins, and the aggregate never falls when one
instance's margin grows. A margin of 0 or below on an instance in the mean's
scope makes the aggregate that smallest margin.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from bench.model.errors import UsageError, shown
from bench.model.sizes import MAX_ROBUSTNESS_SAMPLES
from bench.model.spec import read_number

AGGREGATES = ("mean", "max", "cvar:ALPHA")


@dataclass(frozen=True)
class Robust:
    """K = ``samples`` perturbed instances and how a candidate's values over them are aggregated."""

    samples: int
    aggregate: str = "mean"

    def __post_init__(self) -> None:
        if (
            isinstance(self.samples, bool)
            or not isinstance(self.samples, (int, np.integer))
            or not 1 <= self.samples <= MAX_ROBUSTNESS_SAMPLES
        ):
            raise UsageError(f"robust samples must be an integer in [1, {MAX_ROBUSTNESS_SAMPLES}], got {self.samples!r}")
        _ = self.alpha  # validates the aggregate

    @property
    def alpha(self) -> float:
        """The tail fraction: 1 for the mean, 1/K for the maximum, ALPHA for ``cvar:ALPHA``."""
        a = self.aggregate
        if a == "mean":
            return 1.0
        if a == "max":
            return 1.0 / self.samples
        if isinstance(a, str) and a.startswith("cvar:"):
            try:  # no blank around the number: the text is stored and shown as written
                alpha = read_number(a[5:]) if a[5:] == a[5:].strip() else math.nan
            except ValueError:
                alpha = math.nan
            if 0.0 < alpha <= 1.0:
                return alpha
            raise UsageError(f"robust aggregate {shown(a)}: ALPHA must be a number in (0, 1]")
        raise UsageError(f"unknown robust aggregate {shown(a)}; valid: {', '.join(AGGREGATES)}")

    def reduce(self, values: np.ndarray, larger_is_worse: bool = True) -> np.ndarray:
        """Aggregate ``values`` of shape (K, n) over the instances (axis 0); NaN where a value is NaN."""
        v = np.asarray(values, dtype=float)
        if not larger_is_worse:  # a margin: the harmonic mean, through the reciprocals (larger is worse for them)
            smallest = v.min(axis=0)
            if self.aggregate == "max":
                return smallest  # exactly, not the reciprocal of a reciprocal
            with np.errstate(divide="ignore"):
                harmonic = 1.0 / self.reduce(1.0 / np.where(v > 0, v, np.inf))
            return np.where(smallest > 0, harmonic, smallest)  # NaN stays NaN: NaN > 0 is False
        if self.aggregate == "mean":
            return v.mean(axis=0)
        if self.aggregate == "max":
            return v.max(axis=0)
        worst = -np.sort(-v, axis=0)[: len(weights := self.tail_weights(len(v)))]
        tail = (weights[:, None] * worst).sum(axis=0) / weights.sum()  # every weight > 0: an infinite value is never 0 * inf
        return np.where(np.isnan(v).any(axis=0), np.nan, tail)  # a value that cannot be computed stays so

    def tail_weights(self, k: int) -> np.ndarray:
        """The CVaR's weights of the worst, second worst, ... of ``k`` values: 1 for each of the ``floor(ALPHA k)``
        worst, the fraction left for the next one (the empirical distribution's CVaR, as Rockafellar and Uryasev's
        ``min_t t + E[(v - t)+] / ALPHA``)."""
        mass = self.alpha * k
        whole = math.floor(mass + 1e-9)  # ALPHA k = 2 read as 2, not as 1.9999999999999998
        part = mass - whole
        if whole == 0:  # ALPHA k below one value: the worst alone (its weight 1, exact for any tiny ALPHA)
            return np.ones(1)
        return np.array([1.0] * whole + ([part] if part > 1e-9 else []))


def robust_from_config(value) -> Robust | None:
    """``{samples = K, aggregate = ...}`` (or None) as a :class:`Robust`."""
    if value is None:
        return None
    return Robust(samples=value["samples"], aggregate=value.get("aggregate", "mean"))


def draw_instances(plant, robust: Robust, rng: np.random.Generator, bounds=None) -> list:
    """The K perturbed instances of ``plant`` from ``rng``, each with the search box ``bounds`` if given."""
    instances = [plant.instance(rng) for _ in range(robust.samples)]
    return [inst.with_bounds(*bounds) for inst in instances] if bounds is not None else instances
