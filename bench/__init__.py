"""tunebench: benchmark PI controller tuning methods over plant suites and seeds.

Everything a plugin needs is importable from here::

    from bench import Plant, PlantInstance, Problem, Range, Tuner, propose
    from bench import Dynamics, NonlinearInstance, jit  # a nonlinear plant's toolkit

The names load on first use (PEP 562), so ``import bench`` stays cheap: the
simulation engine and its numba kernels are compiled only when a name that
needs them, such as :class:`Problem`, is first looked up.

Examples
--------
>>> import bench
>>> bench.Tuner.__module__, bench.check_tuner.__module__
('bench.model.contracts', 'bench.tuning.conformance')
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

__version__ = "0.1.0"

# public name -> the module that defines it
_EXPORTS = {
    "Plant": "bench.model.contracts",
    "PlantInstance": "bench.model.contracts",
    "LTIInstance": "bench.model.contracts",
    "NonlinearInstance": "bench.model.contracts",
    "NonlinearModel": "bench.model.contracts",
    "Tuner": "bench.model.contracts",
    "TuneResult": "bench.model.contracts",
    "Controller": "bench.model.contracts",
    "GainSchedule": "bench.model.contracts",
    "Range": "bench.model.contracts",
    "OneOf": "bench.model.contracts",
    "Pair": "bench.model.contracts",
    "Dynamics": "bench.simulation.dynamics",
    "jit": "bench.simulation.dynamics",
    "Problem": "bench.tuning.problem",
    "Evaluation": "bench.tuning.problem",
    "NotApplicable": "bench.model.errors",
    "UsageError": "bench.model.errors",
    "BudgetExceeded": "bench.model.errors",
    "propose": "bench.tuning.candidates",
    "budgeted": "bench.tuning.candidates",
    "to_box": "bench.tuning.candidates",
    "BudgetSpent": "bench.tuning.candidates",
    "check_tuner": "bench.tuning.conformance",
    "tuner_checks": "bench.tuning.conformance",
    "check_plant": "bench.tuning.conformance",
    "plant_checks": "bench.tuning.conformance",
    "parametrize_with_checks": "bench.tuning.conformance",
}

__all__ = [*_EXPORTS, "__version__"]

if TYPE_CHECKING:  # pragma: no cover
    from bench.tuning.candidates import BudgetSpent, budgeted, propose, to_box
    from bench.tuning.conformance import check_plant, check_tuner, parametrize_with_checks, plant_checks, tuner_checks
    from bench.model.contracts import (
        Controller,
        GainSchedule,
        LTIInstance,
        NonlinearInstance,
        NonlinearModel,
        OneOf,
        Pair,
        Plant,
        PlantInstance,
        Range,
        Tuner,
        TuneResult,
    )
    from bench.simulation.dynamics import Dynamics, jit
    from bench.model.errors import BudgetExceeded, NotApplicable, UsageError
    from bench.tuning.problem import Evaluation, Problem


def __getattr__(name: str) -> Any:
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module 'bench' has no attribute {name!r}")
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value  # later look-ups skip this function
    return value


def __dir__() -> list[str]:
    return sorted({*globals(), *_EXPORTS})
