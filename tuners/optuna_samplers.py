"""Optuna's TPE and CMA-ES samplers, one ask/tell trial per evaluation.

Each run builds an in-memory study with a sampler seeded from the run's
generator and asks for the controller parameters as floats on the search box.
Optuna's own logging is turned down to warnings for the run and restored
afterwards.

On a constrained problem TPE handles the constraints natively: each trial
carries the normalised violation of every constraint (``Trial.set_constraint``,
Optuna's successor of ``constraints_func``; ``inf`` for an unstable loop) and is
told its cost, from :meth:`~bench.problems.Problem.evaluate_full`. CMA-ES is
told the problem's Deb-ordered scalar.
"""

from __future__ import annotations

import contextlib
import math
from abc import abstractmethod
from typing import ClassVar

import numpy as np

from bench.contracts import Range, Tuner
from bench.controllers import CONTROLLER_PARAMS


@contextlib.contextmanager
def optuna_verbosity(level: int):
    """Set Optuna's log verbosity for the duration of the block, then restore it."""
    import optuna

    previous = optuna.logging.get_verbosity()
    optuna.logging.set_verbosity(level)
    try:
        yield
    finally:
        optuna.logging.set_verbosity(previous)


class OptunaTuner(Tuner):
    """Base of the Optuna tuners: subclasses build the seeded sampler."""

    # True: the sampler handles constraints itself (trial constraints); False: it sees the Deb-ordered scalar
    native_constraints: ClassVar[bool] = False

    @abstractmethod
    def sampler(self, seed: int):
        """The Optuna sampler of this tuner, seeded with ``seed``."""

    def tune(self, problem, rng):
        import optuna

        names = CONTROLLER_PARAMS[problem.controller]
        lo, hi = problem.bounds
        space = {k: optuna.distributions.FloatDistribution(lo[j], hi[j]) for j, k in enumerate(names)}
        with optuna_verbosity(optuna.logging.WARNING):
            study = optuna.create_study(direction="minimize", sampler=self.sampler(int(rng.integers(2**32))))
            native = self.native_constraints and bool(problem.constraints)
            while problem.remaining > 0:
                trial = study.ask(space)
                x = np.array([trial.params[k] for k in names])
                if native:
                    ev = problem.evaluate_full(x[None])
                    cost = float(ev.cost[0])
                    for c, v in zip(problem.constraints, ev.violation[0]):
                        trial.set_constraint(str(c), float(v) if math.isfinite(cost) else math.inf)
                    study.tell(trial, cost)
                else:
                    study.tell(trial, float(problem.evaluate(x[None])[0]))
        return problem.result()


class OptunaTPE(OptunaTuner):
    """Optuna's tree-structured Parzen estimator (TPE) sampler.

    Parameters
    ----------
    n_startup_trials : int
        Random trials before the Parzen estimators take over.
    multivariate : bool
        Model the parameters jointly rather than one by one (default True: the
        PI gains interact, and one joint estimator per trial costs about 30 %
        less than two independent ones).
    """

    name = "optuna-tpe"
    native_constraints = True
    ranges = {"n_startup_trials": Range(int, 0, 10**6), "multivariate": Range(bool)}

    def __init__(self, *, n_startup_trials: int = 10, multivariate: bool = True) -> None:
        self.n_startup_trials = n_startup_trials
        self.multivariate = multivariate

    def sampler(self, seed):
        import optuna

        return optuna.samplers.TPESampler(seed=seed, n_startup_trials=self.n_startup_trials, multivariate=self.multivariate)


class OptunaCMAES(OptunaTuner):
    """Optuna's CMA-ES sampler (the ``cmaes`` package).

    Parameters
    ----------
    sigma0 : float or None
        Initial step size; None: Optuna's default.
    popsize : int or None
        Population size; None: CMA-ES's default ``4 + 3 ln(dim)``.
    """

    name = "optuna-cmaes"
    # CMA-ES needs two candidates per generation to rank them
    ranges = {"sigma0": Range(float, 0.0, lo_open=True, optional=True), "popsize": Range(int, 2, 10**4, optional=True)}

    def __init__(self, *, sigma0: float | None = None, popsize: int | None = None) -> None:
        self.sigma0 = sigma0
        self.popsize = popsize

    def sampler(self, seed):
        import optuna

        return optuna.samplers.CmaEsSampler(seed=seed, sigma0=self.sigma0, popsize=self.popsize)
