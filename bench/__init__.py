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
('bench.contracts', 'bench.conformance')
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

__version__ = "0.1.0"

# public name -> the module that defines it
_EXPORTS = {
    "Plant": "bench.contracts",
    "PlantInstance": "bench.contracts",
    "LTIInstance": "bench.contracts",
    "NonlinearInstance": "bench.contracts",
    "NonlinearModel": "bench.contracts",
    "Tuner": "bench.contracts",
    "TuneResult": "bench.contracts",
    "Controller": "bench.contracts",
    "GainSchedule": "bench.contracts",
    "Range": "bench.contracts",
    "OneOf": "bench.contracts",
    "Pair": "bench.contracts",
    "Dynamics": "bench.dynamics",
    "jit": "bench.dynamics",
    "Problem": "bench.problems",
    "NotApplicable": "bench.errors",
    "UsageError": "bench.errors",
    "propose": "bench.candidates",
    "budgeted": "bench.candidates",
    "to_box": "bench.candidates",
    "BudgetSpent": "bench.candidates",
    "check_tuner": "bench.conformance",
    "tuner_checks": "bench.conformance",
    "check_plant": "bench.conformance",
    "plant_checks": "bench.conformance",
    "parametrize_with_checks": "bench.conformance",
}

__all__ = [*_EXPORTS, "__version__"]

if TYPE_CHECKING:  # pragma: no cover
    from bench.candidates import BudgetSpent, budgeted, propose, to_box
    from bench.conformance import check_plant, check_tuner, parametrize_with_checks, plant_checks, tuner_checks
    from bench.contracts import (Controller, GainSchedule, LTIInstance, NonlinearInstance, NonlinearModel, OneOf, Pair, Plant,
                                 PlantInstance, Range, Tuner, TuneResult)
    from bench.dynamics import Dynamics, jit
    from bench.errors import NotApplicable, UsageError
    from bench.problems import Problem


def __getattr__(name: str) -> Any:
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module 'bench' has no attribute {name!r}")
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value  # later look-ups skip this function
    return value


def __dir__() -> list[str]:
    return sorted({*globals(), *_EXPORTS})
