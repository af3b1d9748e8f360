"""Compiled versions of the element-by-element Python loops in Optuna's truncated-normal code, bit for bit.

Optuna's TPE evaluates ``log(Phi(a))`` (``_truncnorm._log_ndtr``) and ``erf``
(``_erf.erf`` below 2,000 elements) one element at a time in Python, a few
thousand times per trial: about a fifth of a TPE trial. The kernels here run
the same arithmetic in numba: the same branches and constants, and the C
library's ``erf``, ``erfc`` and ``log`` that Python's ``math`` module calls, so
every value is the same double (a test compares them bitwise). Elements in the
far left tail (``a <= -20``, and NaN), which Optuna sums by an asymptotic
series in Python powers, are left to Optuna's own code. :func:`compiled`
installs them in Optuna's module for the duration of a block.
"""

from __future__ import annotations

import contextlib
import math

import numpy as np
from numba import njit

SQRT2 = 2**0.5  # Optuna's constants, computed as it computes them
INV_SQRT2 = 1 / 2**0.5
# Optuna's _erf.erf switches from math.erf to its numpy polynomials at this size
ERF_POLYNOMIAL_SIZE = 2000


@njit(cache=True)
def _ndtr_single(a):
    x = a / SQRT2
    if x < -INV_SQRT2:
        return 0.5 * math.erfc(-x)
    elif x < INV_SQRT2:
        return 0.5 + 0.5 * math.erf(x)
    return 1.0 - 0.5 * math.erfc(x)


@njit(cache=True)
def _log_ndtr_kernel(a, out):
    for k in range(len(a)):
        v = a[k]
        if v > 6:
            out[k] = -_ndtr_single(-v)
        elif v > -20:
            out[k] = math.log(_ndtr_single(v))


@njit(cache=True)
def _erf_kernel(x, out):
    for k in range(len(x)):
        out[k] = math.erf(x[k])


def log_ndtr(a, python_log_ndtr):
    """``python_log_ndtr(a)`` (Optuna's ``_log_ndtr``) for a 1-D float64 array, compiled except in the far left tail."""
    a = np.asarray(a)
    if a.ndim != 1 or a.dtype != np.float64:
        return python_log_ndtr(a)
    out = np.empty(len(a))
    _log_ndtr_kernel(a, out)
    tail = ~(a > -20)
    if tail.any():
        out[tail] = python_log_ndtr(a[tail])
    return out


def erf(x, python_erf):
    """``python_erf(x)`` (Optuna's ``_erf.erf``) for a 1-D float64 array of its math.erf size, compiled."""
    x = np.asarray(x)
    if x.ndim != 1 or x.dtype != np.float64 or x.size >= ERF_POLYNOMIAL_SIZE:
        return python_erf(x)
    out = np.empty(len(x))
    _erf_kernel(x, out)
    return out


# numpy's error model: the arithmetic is numpy's, inf and NaN included
@njit(cache=True, error_model="numpy")
def _truncnorm_terms_kernel(x, mu, sigma, a, b, log_mass, log_sigma, log_c, out):
    n_x, d = x.shape
    for i in range(n_x):
        for k in range(mu.shape[0]):
            for j in range(d):
                z = (x[i, j] - mu[k, j]) / sigma[k, j]
                if a[k, j] == b[k, j]:
                    out[i, k, j] = np.nan
                elif z < a[k, j] or z > b[k, j]:
                    out[i, k, j] = -np.inf
                else:
                    out[i, k, j] = -(z * z) / 2.0 - log_c - log_mass[k, j] - log_sigma[k, j]


def mixture_log_pdf(estimator, samples: dict[str, np.ndarray]) -> np.ndarray:
    """``estimator.log_pdf(samples)`` (an Optuna ``_ParzenEstimator``) with its elementwise part compiled, bit for bit.

    For a mixture of truncated normals only (float parameters, neither log nor
    step) each (sample, kernel, parameter) term of Optuna's ``_truncnorm.logpdf``
    (standardise, the normal's log density, minus the kernel's log mass and log
    scale, NaN or -inf outside the support) is made in one compiled pass instead
    of a dozen numpy passes over the same array; the same operations in the same
    order, so the same doubles. Whatever calls a transcendental function (the
    masses, ``log``, ``exp``) and the sums stay Optuna's numpy calls. Any other
    estimator takes Optuna's own path.
    """
    from optuna.samplers._tpe import _truncnorm
    from optuna.samplers._tpe.probability_distributions import _BatchedTruncNormDistributions

    mixture = estimator._mixture_distribution
    dists = mixture.distributions
    if not dists or any(type(d) is not _BatchedTruncNormDistributions for d in dists):
        return estimator.log_pdf(samples)
    x = np.ascontiguousarray(estimator._transform(samples), dtype=float)
    mu = np.asarray([d.mu for d in dists]).T
    sigma = np.asarray([d.sigma for d in dists]).T
    a = (np.asarray([d.low for d in dists]) - mu) / sigma
    b = (np.asarray([d.high for d in dists]) - mu) / sigma
    terms = np.empty((len(x), *mu.shape))
    _truncnorm_terms_kernel(x, np.ascontiguousarray(mu), np.ascontiguousarray(sigma), np.ascontiguousarray(a),
                            np.ascontiguousarray(b), np.ascontiguousarray(_truncnorm._log_gauss_mass(a, b)),
                            np.ascontiguousarray(np.log(sigma)), _truncnorm._norm_pdf_logC, terms)  # fmt: skip
    # Optuna's _MixtureOfProductDistribution.log_pdf from here on
    weighted_log_pdf = np.zeros((len(x), len(mixture.weights)), dtype=np.float64)
    weighted_log_pdf += terms.sum(axis=-1)
    weighted_log_pdf += np.log(mixture.weights[np.newaxis])
    max_ = weighted_log_pdf.max(axis=1)
    max_[np.isneginf(max_)] = 0
    with np.errstate(divide="ignore"):
        return np.log(np.exp(weighted_log_pdf - max_[:, None]).sum(axis=1)) + max_


@contextlib.contextmanager
def compiled():
    """Optuna's truncated-normal module uses these kernels inside the block (its own functions again after it)."""
    from optuna.samplers._tpe import _truncnorm

    saved = _truncnorm._log_ndtr, _truncnorm.erf
    python_log_ndtr, python_erf = saved
    _truncnorm._log_ndtr = lambda a: log_ndtr(a, python_log_ndtr)
    _truncnorm.erf = lambda x: erf(x, python_erf)
    try:
        yield
    finally:
        _truncnorm._log_ndtr, _truncnorm.erf = saved
