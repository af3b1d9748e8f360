"""Optuna's TPE sampler in multi-objective mode (MOTPE): the Parzen estimators split the trials by non-domination rank."""

from __future__ import annotations

from tuners.optuna_samplers import OptunaTPE


class OptunaMOTPE(OptunaTPE):
    """Optuna's multi-objective TPE sampler (MOTPE), constraints as trial constraints.

    On a multi-objective problem the "good" trials are the best
    non-domination ranks, ties broken by hypervolume contribution (Ozaki et
    al. 2020); on a scalar problem it is Optuna's TPE with this tuner's
    longer random start.

    Parameters
    ----------
    n_startup_trials : int
        Random trials before the Parzen estimators take over (default 21: the
        ``11 d - 1`` of Ozaki et al. for a PI's ``d = 2`` gains).
    multivariate : bool
        Model the parameters jointly rather than one by one.
    """

    name = "optuna-motpe"
    multiobjective = True
    scalar = False  # made for trade-offs: the default (scalar) benchmark leaves it out

    def __init__(self, *, n_startup_trials: int = 21, multivariate: bool = True) -> None:
        super().__init__(n_startup_trials=n_startup_trials, multivariate=multivariate)
