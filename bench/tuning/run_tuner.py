"""Run one tuner on one problem, turning every way it can fail into a status."""

from __future__ import annotations

import contextlib
import math
import os
import time
import traceback

import numpy as np

from bench.model.contracts import Tuner, TuneResult
from bench.model.errors import NotApplicable
from bench.tuning.problem import BOX_TOLERANCE, Problem, evaluations_in_thread

# how many of a traceback's innermost frames an error row keeps
TRACEBACK_FRAMES = 5


def run_tuner(tuner: Tuner, problem: Problem, rng: np.random.Generator) -> TuneResult:
    """``tuner.tune(problem, rng)``, timed and checked.

    A tuner that raises, or proposes a controller that is non-finite, of the
    wrong family or outside the search box, gives ``status="error"`` (with the
    best candidate its problem evaluated, :func:`failed`); one that raises
    :class:`NotApplicable` before any evaluation gives ``status="not-applicable"``
    (after one, it is an error: a tuner cannot leave a comparison it has
    entered). Nothing is raised to the caller.
    """
    start = time.perf_counter()
    # what the runner set, copied before the tuner sees the problem: the result is checked against these
    bounds, budget = tuple(np.array(b) for b in problem.bounds), problem.budget
    before = evaluations_in_thread()
    try:
        with preserved_global_state():
            result = tuner.tune(problem, rng)
        result = check_result(result, problem, bounds=bounds, budget=budget, spent=evaluations_in_thread() - before)
    except NotApplicable as exc:
        spent = max(evaluations_in_thread() - before, len(problem.history))
        if spent:
            result = failed(problem, "error", f"NotApplicable after {spent} evaluation(s): {exc} (a tuner says so before "
                                              "it evaluates)", traceback_tail(exc), bounds=bounds)  # fmt: skip
        else:
            result = failed(problem, "not-applicable", str(exc))
    except (Exception, SystemExit, KeyboardInterrupt) as exc:  # noqa: BLE001 - a plugin's failure (even an exit) is an error row
        result = failed(problem, "error", f"{type(exc).__name__}: {exc}", traceback_tail(exc), bounds=bounds)
    result.wall_time_s = time.perf_counter() - start
    return result


def failed(problem: Problem, status: str, message: str, traceback: str = "", *, bounds=None) -> TuneResult:
    """A result of ``status`` with ``message``: for an error, the best candidate ``problem`` evaluated before it, so
    the work already done is kept; for ``not-applicable``, no controller.

    The candidate is kept only when it is a finite controller of the problem's family inside ``bounds`` (the box the
    runner set; default the problem's): a tuner that widened its box past the public interface, or left its
    problem's state unreadable, gets no controller. The error counts as a failure in every statistic, whatever that
    candidate's cost.
    """
    if status == "error" and problem.n_evals:
        try:
            kept = problem.result()
            controller = kept.controller
            assert controller is not None
            values = np.asarray(controller.values, dtype=float)
            valid = (controller.kind == problem.controller and np.all(np.isfinite(values))
                     and inside(values, problem.bounds if bounds is None else bounds))  # fmt: skip
        except Exception:  # noqa: BLE001 - whatever the tuner did to its problem, the error row stands
            valid = False
        if valid:
            kept.status, kept.message, kept.traceback = status, message, traceback
            kept.n_evals = len(kept.history)  # the evaluations recorded, whatever the tuner did to the counter
            return kept
    history = problem.history
    return TuneResult(
        controller=None,
        cost=math.inf,
        n_evals=len(history),  # as check_result counts: one history entry per evaluation
        history=history,
        status=status,
        message=message,
        sim_time_s=problem.sim_time_s,
        traceback=traceback,
        feasible=False,
    )


def check_result(result: TuneResult, problem: Problem, *, bounds=None, budget: int | None = None,
                 spent: int | None = None) -> TuneResult:  # fmt: skip
    """The result itself if its controller is valid for ``problem``, else an error result.

    ``bounds`` and ``budget`` are the box and budget the runner set (default
    the problem's own), so a tuner that tampered with its view cannot pass.
    ``spent``: the candidates evaluated in this thread while the tuner ran
    (:func:`~bench.tuning.problem.evaluations_in_thread`), on its problem or on a
    problem of its own; more than its problem recorded is an error.
    """
    bounds = problem.bounds if bounds is None else bounds
    budget = problem.budget if budget is None else budget

    def error(message: str) -> TuneResult:
        return failed(problem, "error", message, bounds=bounds)

    if not isinstance(result, TuneResult) or result.controller is None:
        return error(f"tune() returned {type(result).__name__}, not a TuneResult with a controller")
    values = np.asarray(result.controller.values)
    if result.controller.kind != problem.controller:
        return error(f"returned a {result.controller.kind} controller for a {problem.controller} problem")
    if not np.all(np.isfinite(values)):
        return error(f"returned non-finite parameters {values.tolist()}")
    if not inside(values, bounds):
        lo, hi = bounds
        return error(f"returned parameters {values.tolist()} outside the box {lo.tolist()}..{hi.tolist()}")
    used = len(problem.history)  # one entry per evaluation, whatever the tuner did to its counters
    spent = 0 if spent is None else spent
    if max(result.n_evals, problem.n_evals, used, spent) > budget:
        return error(f"used {max(result.n_evals, problem.n_evals, used, spent)} evaluations, budget {budget}")
    if spent > used:
        return error(f"evaluated {spent} candidates, of which its problem recorded {used} "
                     "(the others on a problem of its own, or past its counters)")  # fmt: skip
    if not result.n_evals == problem.n_evals == used:
        return error(f"claims {result.n_evals} evaluations, the problem counted {used}")
    result.n_evals = used  # the count itself, not a value equal to it (12.0, or an int subclass that converts to 0)
    return result


def inside(values: np.ndarray, bounds) -> bool:
    """True when ``values`` lie in the box, with the rounding slack of :data:`~bench.tuning.problem.BOX_TOLERANCE`."""
    lo, hi = bounds
    slack = BOX_TOLERANCE * (hi - lo)
    return bool(np.all((values >= lo - slack) & (values <= hi + slack)))


def traceback_tail(exc: BaseException, frames: int = TRACEBACK_FRAMES) -> str:
    """The innermost ``frames`` frames of ``exc``'s traceback and its last line, as Python prints them."""
    return "".join(traceback.format_exception(exc, limit=-frames, chain=False)).rstrip("\n")


@contextlib.contextmanager
def preserved_global_state():
    """Restore numpy's error state and the working directory after the block, whatever it did to them."""
    errors = np.geterr()
    cwd = os.getcwd()
    try:
        yield
    finally:
        np.seterr(**errors)
        with contextlib.suppress(OSError):
            os.chdir(cwd)
