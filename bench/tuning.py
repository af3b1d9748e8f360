"""Run one tuner on one problem, turning every way it can fail into a status."""

from __future__ import annotations

import math
import time

import numpy as np

from bench.contracts import TuneResult, Tuner
from bench.errors import NotApplicable
from bench.problems import Problem



def run_tuner(tuner: Tuner, problem: Problem, rng: np.random.Generator) -> TuneResult:
    """``tuner.tune(problem, rng)``, timed and checked.

    A tuner that raises, or proposes a controller that is non-finite, of the
    wrong family or outside the search box, gives ``status="error"``; one that
    raises :class:`NotApplicable` gives ``status="not-applicable"``. Nothing is
    raised to the caller.
    """
    start = time.perf_counter()
    try:
        result = tuner.tune(problem, rng)
        result = check_result(result, problem)
    except NotApplicable as exc:
        result = failed(problem, "not-applicable", str(exc))
    except Exception as exc:  # noqa: BLE001 - a plugin's failure becomes an error row, not a crash
        result = failed(problem, "error", f"{type(exc).__name__}: {exc}")
    result.wall_time_s = time.perf_counter() - start
    return result


def failed(problem: Problem, status: str, message: str) -> TuneResult:
    """A result with no controller."""
    return TuneResult(
        controller=None,
        cost=math.inf,
        n_evals=problem.n_evals,
        history=problem.history,
        status=status,
        message=message,
        sim_time_s=problem.sim_time_s,
    )


def check_result(result: TuneResult, problem: Problem) -> TuneResult:
    """The result itself if its controller is valid for ``problem``, else an error result."""
    if not isinstance(result, TuneResult) or result.controller is None:
        return failed(problem, "error", f"tune() returned {type(result).__name__}, not a TuneResult with a controller")
    values = np.asarray(result.controller.values)
    if result.controller.kind != problem.controller:
        return failed(problem, "error", f"returned a {result.controller.kind} controller for a {problem.controller} problem")
    if not np.all(np.isfinite(values)):
        return failed(problem, "error", f"returned non-finite parameters {values.tolist()}")
    if not problem.contains(values)[0]:
        lo, hi = problem.bounds
        return failed(problem, "error", f"returned parameters {values.tolist()} outside the box {lo.tolist()}..{hi.tolist()}")
    if result.n_evals > problem.budget or problem.n_evals > problem.budget:
        return failed(problem, "error", f"used {max(result.n_evals, problem.n_evals)} evaluations, budget {problem.budget}")
    return result
