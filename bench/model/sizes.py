"""Upper bounds on what a request may ask for, checked before any work or allocation.

Every grid (simulation samples, frequency points, a tuner's batch of
candidates times the instances each is simulated on, the history of a run) is sized before it is allocated, and a
request above :data:`MEMORY_LIMIT` is a one-line :class:`~bench.model.errors.TooLarge`
naming the size asked for. Counts have fixed bounds as well, far above any
sensible experiment: they keep a typo (``seeds = 10000000``) from starting a
run that cannot finish.
"""

from __future__ import annotations

import math

from bench.model.errors import TooLarge

MEMORY_LIMIT = 2 * 2**30  # bytes, for any single grid or table
DEFAULT_BUDGET = 400  # objective evaluations per case of a run, and of tune, unless told otherwise
MAX_BUDGET = 10**6  # objective evaluations per case
MAX_SEEDS = 10**4
MAX_ROBUSTNESS_SAMPLES = 10**4
# bytes per simulation of one batch of objective evaluations (a candidate on one
# instance; K per candidate with a robust cost): the candidate, its integrals,
# cost and the engine's per-simulation state, with room for Python objects
BYTES_PER_CANDIDATE = 512
# bytes per evaluation of a run's history table (the best-so-far column and its keys)
BYTES_PER_HISTORY_ROW = 64


def human_bytes(n: float) -> str:
    """``1.46 TiB``, ``512 B``: a byte count in binary units."""
    if not math.isfinite(n):
        return f"{n} B"
    for unit in ("B", "KiB", "MiB", "GiB", "TiB", "PiB", "EiB"):
        if abs(n) < 1024 or unit == "EiB":
            return f"{n:.3g} {unit}" if unit != "B" else f"{n:.0f} B"
        n /= 1024.0
    raise AssertionError("unreachable")  # pragma: no cover


def check_memory(what: str, count: float, unit: str, bytes_each: float, hint: str = "") -> None:
    """Refuse ``count`` items of ``bytes_each`` bytes when they exceed :data:`MEMORY_LIMIT` (NaN and inf too).

    The message names the size asked for: ``a simulation grid of 4e+10 samples
    would need 1.46 TiB, above the memory limit of 2 GiB; ...``.
    """
    need = float(count) * float(bytes_each)
    if not math.isfinite(need):
        raise TooLarge(f"{what} of more than 1e308 {unit} cannot be allocated (memory limit {human_bytes(MEMORY_LIMIT)})"
                       f"{'; ' + hint if hint else ''}")  # fmt: skip
    if not need <= MEMORY_LIMIT:
        raise TooLarge(f"{what} of {float(count):.4g} {unit} would need {human_bytes(need)}, above the memory limit "
                       f"of {human_bytes(MEMORY_LIMIT)}{'; ' + hint if hint else ''}")  # fmt: skip


def check_batch(budget: int, samples: int = 1) -> None:
    """A tuner may evaluate its whole budget in one batch (grid search does), each candidate on ``samples``
    instances with a robust cost: size it first."""
    on = f" on {samples} instances each" if samples > 1 else ""
    check_memory(f"a budget of {budget} evaluations{on} in one batch: a batch", budget * samples, "simulations",
                 BYTES_PER_CANDIDATE, "use a smaller budget" + (" or fewer robust samples" if on else ""))  # fmt: skip


def check_run(n_cases: int, budget: int, samples: int = 1) -> None:
    """The run's history table holds every evaluation of every case: size it, and one batch (:func:`check_batch`), first."""
    check_batch(budget, samples)
    check_memory(f"{n_cases} cases x {budget} evaluations: a history table", n_cases * budget, "rows", BYTES_PER_HISTORY_ROW,
                 "use fewer seeds, plants or tuners, or a smaller budget")  # fmt: skip
