"""The engine's kernels in two halves of about equal compile time, for the two test workers to compile first.

From an empty numba cache (a new checkout, as on CI) each kernel is compiled on
its first call, up to a minute for the slowest. Under pytest-xdist both workers would
compile every kernel the suite calls; instead each compiles one half before its
first test (:func:`compile_half`), and finds the other worker's half in the
cache when it first needs it. With the cache warm, this only loads the kernels,
which the tests would load anyway. Each call is a public entry point with the
argument types the tests pass, so the signatures compiled here are theirs.

The halves, by the compile time of each call from an empty cache on one core
(seconds, timing each call of the two functions below in turn, with
``NUMBA_CACHE_DIR`` set to an empty folder; BENCHMARKS.md, "The test suite's
time"): the exact path (33), the peaks (6, and 1 more for PID rows) and the
PIDF's exact path (4); then the exact path's instances kernel (10), the
nonlinear loop of ``grinding`` for the fixed PI (8) and the fuzzy PI (8), the
sampled path (14) with the fuzzy PI, the delay path (10) and its instances
kernel (2), and the PIDF's delay (3) and sampled (5) paths.
"""

from __future__ import annotations

import dataclasses

import numpy as np

X = np.array([[1.0, 0.5], [2.0, 1.0]])
PIDF = np.array([[1.0, 0.5, 0.2, 0.1], [0.5, 0.3, 0.1, 0.2]])
FUZZY = np.array([[1.0, 0.5, 1.0, 1.0]])


def _instance(spec: str, seed: int | None = None):
    from bench.model.registry import make_plant

    return make_plant(spec).instance(None if seed is None else np.random.default_rng(seed))


def _exact_half() -> None:
    from bench.loop.sensitivity import peaks
    from bench.simulation import engine

    lag, fotd = _instance("ah-lag:n=2"), _instance("ah-fotd:T=1")
    engine.simulate(lag, X)
    engine.simulate(lag, X, store=True)
    engine.closed_loop_stable(lag.A, lag.B, lag.C, X[:, 0], X[:, 1])
    engine.simulate(lag, PIDF, controller="pidf")
    peaks(fotd, X)
    peaks(fotd, PIDF, "pidf")


def _sampled_half() -> None:
    from bench.simulation import engine

    lag, fotd, grinding = _instance("ah-lag:n=2"), _instance("ah-fotd:T=1"), _instance("grinding")
    limited = dataclasses.replace(lag, u_limit=1.0)
    engine.simulate_instances([_instance("ah-lag:n=2", k) for k in range(2)], X)
    engine.simulate(grinding, X)
    engine.simulate(grinding, FUZZY, controller="fuzzy-pi")
    engine.simulate(limited, X)
    engine.simulate(lag, FUZZY, controller="fuzzy-pi")
    engine.simulate(fotd, X)
    engine.simulate_instances([_instance("ah-fotd:T=1", k) for k in range(2)], X)
    engine.simulate(fotd, PIDF, controller="pidf")
    engine.simulate(limited, PIDF, controller="pidf")


HALVES = (_exact_half, _sampled_half)


def compile_half(index: int) -> None:
    """Compile (or load from the cache) half ``index`` (0 or 1) of the kernels."""
    HALVES[index]()
