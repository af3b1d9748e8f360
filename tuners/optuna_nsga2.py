"""Optuna's NSGA-II sampler: a multi-objective genetic algorithm over the search box, one ask/tell trial per evaluation."""

from __future__ import annotations

import warnings

from bench.model.contracts import Range
from tuners.optuna_samplers import OptunaTuner


class OptunaNSGA2(OptunaTuner):
    """Optuna's NSGA-II sampler (uniform crossover, polynomial mutation), constraints as trial constraints.

    Non-dominated sorting and crowding distance over the criteria of a
    multi-objective problem, Deb's constrained domination over the normalised
    violations. The mutation is Deb's polynomial mutation (Optuna's
    ``PolynomialMutation``, a gene per child on average), which moves a gene
    near its value; Optuna's default instead redraws it uniformly over its
    range, which explores but never refines the front's thin tail towards
    Ms = 1 (``eta_mutation=None`` restores it). pymoo-nsga2 is the variant
    with simulated binary crossover. On a scalar problem it is an elitist
    genetic algorithm on the objective.

    Parameters
    ----------
    population_size : int
        Trials per generation (default 20: 20 generations at a budget of 400).
    crossover_prob : float
        Probability of a crossover for a child (else a copy of a parent, then mutated).
    eta_mutation : float or None
        Distribution index of the polynomial mutation (larger: closer to the
        parent); None: Optuna's uniform redraw.
    """

    name = "optuna-nsga2"
    multiobjective = True
    scalar = False  # made for trade-offs: the default (scalar) benchmark leaves it out
    native_constraints = True
    # uniform crossover takes two parents
    ranges = {"population_size": Range(int, 2, 10**5), "crossover_prob": Range(float, 0.0, 1.0),
              "eta_mutation": Range(float, 0.0, optional=True)}  # fmt: skip

    def __init__(self, *, population_size: int = 20, crossover_prob: float = 0.9, eta_mutation: float | None = 20.0) -> None:
        self.population_size = population_size
        self.crossover_prob = crossover_prob
        self.eta_mutation = eta_mutation

    def sampler(self, seed):
        import optuna

        with warnings.catch_warnings():  # the mutation operators are marked experimental in Optuna 5
            warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
            mutation = None if self.eta_mutation is None else optuna.samplers.nsgaii.PolynomialMutation(eta=self.eta_mutation)
            return optuna.samplers.NSGAIISampler(population_size=self.population_size, crossover_prob=self.crossover_prob,
                                                 mutation=mutation, seed=seed)  # fmt: skip
