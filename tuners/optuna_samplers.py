"""Optuna's TPE and CMA-ES samplers, one ask/tell trial per evaluation.

Each run builds an in-memory study with a sampler seeded from the run's
generator and asks for the controller parameters as floats on the search box.
The samplers are subclasses of Optuna's (:func:`lean_tpe_sampler`,
:func:`lean_cmaes_sampler`) that propose the same candidates, bit for bit, with
less work per trial.
Optuna's own logging is turned down to warnings for the run and restored
afterwards.

On a constrained problem TPE handles the constraints natively: each trial
carries the normalised violation of every constraint (``Trial.set_constraint``,
Optuna's successor of ``constraints_func``; ``inf`` for an unstable loop) and is
told its cost, from :meth:`~bench.tuning.problem.Problem.evaluate_full`. CMA-ES is
told the problem's Deb-ordered scalar.

A multi-objective tuner (``multiobjective = True``: NSGA-II, multi-objective TPE)
on a multi-objective problem runs a study with one direction per criterion and
tells each trial its criteria vector (``inf`` where unstable), the constraints
as above; on a scalar problem it minimises the single objective like the others.
"""

from __future__ import annotations

import contextlib
import functools
import math
from abc import abstractmethod
from typing import ClassVar

import numpy as np

from bench.model.contracts import Range, Tuner
from bench.model.controllers import CONTROLLER_PARAMS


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
        vector = self.multiobjective and bool(problem.criteria)
        directions = ["minimize"] * (len(problem.criteria) if vector else 1)
        with optuna_verbosity(optuna.logging.WARNING):
            study = optuna.create_study(directions=directions, sampler=self.sampler(int(rng.integers(2**32))))
            native = self.native_constraints and bool(problem.constraints)
            while problem.remaining > 0:
                trial = study.ask(space)
                params = trial.params  # a deep copy per access
                x = np.array([params[k] for k in names])
                if native or vector:
                    ev = problem.evaluate_full(x[None])
                    cost = float(ev.cost[0])
                    if native:
                        for c, v in zip(problem.constraints, ev.violation[0]):
                            trial.set_constraint(str(c), float(v) if math.isfinite(cost) else math.inf)
                    study.tell(trial, ev.vector[0].tolist() if vector and ev.vector is not None else cost)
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
        return self.sampler_class()(seed=seed, n_startup_trials=self.n_startup_trials, multivariate=self.multivariate)

    @staticmethod
    def sampler_class():
        """The TPESampler class this tuner builds: the lean one (a subclass may put Optuna's own here)."""
        return lean_tpe_sampler()

    @classmethod
    def warm(cls, instance) -> None:
        """Load (or compile) the truncated-normal kernels once per process, outside the cases' timing."""
        from tuners import tpe_kernels

        tpe_kernels.log_ndtr(np.zeros(1), None)
        tpe_kernels.erf(np.zeros(1), None)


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
        return lean_cmaes_sampler()(seed=seed, sigma0=self.sigma0, popsize=self.popsize)


@functools.cache
def lean_tpe_sampler():
    """Optuna's TPESampler with the same samples and less bookkeeping per trial (the class, made on first use).

    Optuna's TPE reads every finished trial's values, constraints and
    parameters again on every trial, in Python (about a tenth of a trial at a
    budget of 400 with one objective, a tenth to a quarter with several). This subclass reads
    a finished trial once into a :class:`TrialTable` (its values, infeasibility
    score and parameters never change again), splits the trials with array
    sorts into the same below/above lists in the same order (several
    objectives: by Optuna's own non-domination ranks and hypervolume
    tie-break) and hands Optuna's estimators the same observations, so the
    estimators, the random draws and the proposals are Optuna's own, bit for
    bit (tests compare the proposals of both); the estimators'
    truncated-normal loops run compiled (:mod:`tuners.tpe_kernels`). It takes
    Optuna's own path wherever that reasoning does not hold: pruned trials,
    other running trials (the constant liar's), a distribution other than a
    float one, a trial without every parameter; once a study holds a pruned
    trial or one without every parameter, every later trial takes Optuna's path.
    """
    import optuna
    from optuna.distributions import FloatDistribution
    from optuna.samplers._tpe.sampler import _split_complete_trials_multi_objective, default_gamma, default_gamma_multiobjective
    from optuna.study import StudyDirection
    from optuna.trial import TrialState

    from tuners import tpe_kernels

    finished = (TrialState.COMPLETE, TrialState.PRUNED)

    class LeanTPESampler(optuna.samplers.TPESampler):
        def __init__(self, **kwargs) -> None:
            super().__init__(**kwargs)
            self._tables: dict[tuple[str, ...], TrialTable] = {}  # per set of parameters (one per call when univariate)

        def _lean(self, search_space) -> bool:
            return all(type(d) is FloatDistribution for d in search_space.values())

        def _sample(self, study, trial, search_space):
            if not self._lean(search_space):
                return super()._sample(study, trial, search_space)
            # the trials Optuna's _sample reads (with the constant liar, the running ones but this one)
            liar = self._constant_liar
            trials = study._get_trials(deepcopy=False, states=finished + (TrialState.RUNNING,) * liar, use_cache=not liar)
            if liar:  # this trial is the newest running one when the trials are asked for one at a time
                last = bool(trials) and trials[-1].number == trial.number
                trials = trials[:-1] if last else [t for t in trials if t.number != trial.number]
            multi = len(study.directions) > 1
            names = tuple(search_space)
            if names not in self._tables:
                self._tables[names] = TrialTable(names)
            table = self._tables[names].read(study, trials, multi)
            if table is None:  # a trial not complete, or without every parameter (Optuna leaves it out of the estimators)
                return super()._sample(study, trial, search_space)
            if self._gamma is None:
                self._gamma = default_gamma_multiobjective if multi else default_gamma
            n_below = self._gamma(len(trials))
            # optuna.samplers._tpe.sampler._split_trials on complete trials: feasible by value (several objectives:
            # Optuna's split of them), then infeasible by score; stable sorts, as Python's sorted
            infeasible = table.score > 0
            feasible = np.flatnonzero(~infeasible)
            n_feasible = min(n_below, len(feasible))
            if multi:
                good = _split_complete_trials_multi_objective([trials[k] for k in feasible], study, n_feasible)[0]
                good_ids = {t._trial_id for t in good}
                by_value = feasible[np.argsort([table.ids[k] not in good_ids for k in feasible], kind="stable")]
            else:  # sorted(..., reverse=True) when maximising: still stable, so ties keep their order
                sign = 1.0 if study.direction == StudyDirection.MINIMIZE else -1.0
                by_value = feasible[np.argsort(sign * table.value[feasible], kind="stable")]
            by_score = np.flatnonzero(infeasible)
            by_score = by_score[np.argsort(table.score[by_score], kind="stable")]
            n_infeasible = min(max(0, n_below - n_feasible), len(by_score))
            below = np.concatenate([by_value[:n_feasible], by_score[:n_infeasible]])
            above = np.concatenate([by_value[n_feasible:], by_score[n_infeasible:]])
            with tpe_kernels.compiled():
                mpe_below = self._estimator(study, search_space, table, below, handle_below=True)
                mpe_above = self._estimator(study, search_space, table, above, handle_below=False)
                samples_below = mpe_below.sample(self._rng.rng, self._n_ei_candidates)
                acquisition = self._compute_acquisition_func(samples_below, mpe_below, mpe_above)
            ret = optuna.samplers.TPESampler._compare(samples_below, acquisition)
            for name, dist in search_space.items():
                ret[name] = dist.to_external_repr(ret[name])
            return ret

        def _compute_acquisition_func(self, samples, mpe_below, mpe_above):
            return tpe_kernels.mixture_log_pdf(mpe_below, samples) - tpe_kernels.mixture_log_pdf(mpe_above, samples)

        def _estimator(self, study, search_space, table, rows, handle_below: bool):
            """Optuna's ``_build_parzen_estimator`` on the trials at ``rows`` of the table, taken in trial order."""
            rows = rows[np.argsort(table.number[rows])]
            observations = {name: np.ascontiguousarray(table.params[rows, j]) for j, name in enumerate(search_space)}
            if handle_below and study._is_multi_objective():
                return self._parzen_estimator_cls(observations, search_space, self._parzen_estimator_parameters,
                                                  np.ones(len(rows)))  # fmt: skip
            return self._parzen_estimator_cls(observations, search_space, self._parzen_estimator_parameters)

    return LeanTPESampler


@functools.cache
def lean_cmaes_sampler():
    """Optuna's CmaEsSampler that unpickles its stored CMA-ES state once per generation, not once per trial (the class).

    Optuna stores the optimizer, pickled, in the trial that ends a generation
    and unpickles it again for every trial of the next one (a third of the
    sampler's time). This subclass keeps the object it unpickled and returns
    it while it is still the stored state: same trial, same generation (a
    ``tell`` moves the generation on, so a told object is never handed out as
    the stored one). Between trials the object only reseeds its generator and
    caches the eigendecomposition of the same covariance, which ``tell``
    computes first in any case, so the proposals are Optuna's own, bit for bit
    (a test compares them).
    """
    import optuna

    class LeanCmaEsSampler(optuna.samplers.CmaEsSampler):
        def __init__(self, **kwargs) -> None:
            super().__init__(**kwargs)
            self._restored: tuple | None = None  # (trial id, generation, optimizer)

        def _restore_optimizer(self, completed_trials):
            prefix = self._attr_key_optimizer
            for trial in reversed(completed_trials):  # the trial that stored the latest optimizer, as Optuna finds it
                if not any(key.startswith(prefix) for key in trial.system_attrs):
                    continue
                kept = self._restored
                if kept is not None and kept[0] == trial._trial_id and kept[2].generation == kept[1]:
                    return kept[2]
                optimizer = super()._restore_optimizer([trial])
                self._restored = (trial._trial_id, optimizer.generation, optimizer)
                return optimizer
            return None

    return LeanCmaEsSampler


class TrialTable:
    """The complete trials of a study a TPE sampler has seen, read once each: ids, numbers, values, infeasibility
    scores and the parameters ``names``.

    :meth:`read` brings the table up to a study's list of trials (an
    append-only list in one study; another study, or a list that is not this
    one grown, starts the table again) and returns it, or None when a trial is
    not complete or lacks one of the parameters.
    """

    def __init__(self, names: tuple[str, ...]) -> None:
        self.names = names
        self._start(None)

    def _start(self, study) -> None:
        """An empty table of ``study`` (its storage and id: trial ids restart in a new storage)."""
        self.study = study
        self.ids: list[int] = []
        self.number = np.empty(0, dtype=np.int64)
        self.value = np.empty(0)  # NaN with several objectives (Optuna's own split reads the trials' values)
        self.score = np.empty(0)  # Optuna's infeasibility score: the sum of the positive constraint values
        self.params = np.empty((0, len(self.names)))
        self.has_all_params = True  # every trial holds every parameter

    def read(self, study, trials, multi: bool) -> TrialTable | None:
        from optuna.trial import TrialState

        n, names = len(self.ids), self.names
        same_study = self.study is not None and self.study[0] is study._storage and self.study[1] == study._study_id
        if not same_study or len(trials) < n or [t._trial_id for t in trials[:n]] != self.ids:
            self._start((study._storage, study._study_id))
            n = 0
        new = trials[n:]
        if any(t.state != TrialState.COMPLETE for t in new):  # a complete trial stays complete: only new ones are checked
            return None
        if new:
            rows = [[t.params.get(name, math.nan) for name in names] for t in new]
            self.has_all_params &= all(set(names) <= t.params.keys() for t in new)
            self.ids += [t._trial_id for t in new]
            self.number = np.concatenate([self.number, [t.number for t in new]])
            self.value = np.concatenate([self.value, [math.nan if multi else t.value for t in new]])
            self.score = np.concatenate([self.score, [sum(v for v in t.constraints.values() if v > 0) for t in new]])
            self.params = np.concatenate([self.params, np.asarray(rows, dtype=float).reshape(len(new), len(names))])
        return self if self.has_all_params else None
