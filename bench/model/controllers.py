"""Controller families: each one's name, parameter names, default search box and default gain schedule.

A candidate of a family is one row of its parameters in :attr:`ControllerFamily.params`
order; the base PI gains always come first, so ``X[:, :2]`` are ``(kp, ki)`` whatever
the family. ``tunebench evaluate --controller KIND --gains NAME=VALUE,...`` reads
these names, so a family declared here is usable from the command line.

This module sits above the engine and imports no other part of the framework at
run time: a family names its default box and schedule as ``"module:function"``,
imported only when first asked for, so the engine can take a family's defaults
without importing the module that defines them (the fuzzy rule base imports the
engine's interpolation kernel).

Examples
--------
>>> family("fuzzy-pi").params
('kp', 'ki', 'ke', 'kec')
>>> family("pi").default_schedule() is None
True
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:  # pragma: no cover
    import numpy as np

    from bench.model.contracts import GainSchedule, PlantInstance


@dataclass(frozen=True)
class ControllerFamily:
    """One controller family.

    Attributes
    ----------
    name : str
        The family's key (``Tuner.controller``, ``Controller.kind``).
    params : tuple of str
        The names of a candidate's values, in order, starting with ``"kp", "ki"``.
    box : str or None
        ``"module:function"`` giving the default search box ``(lo, hi)`` on an
        instance; None: the plant's PI box.
    schedule : str or None
        ``"module:function"`` giving the default :class:`~bench.model.contracts.GainSchedule`;
        None: fixed gains.
    """

    name: str
    params: tuple[str, ...]
    box: str | None = None
    schedule: str | None = None

    def default_box(self, instance: PlantInstance) -> tuple[np.ndarray, np.ndarray]:
        """The search box of this family on ``instance`` when a tuner names none."""
        return instance.bounds if self.box is None else _resolve(self.box)(instance)

    def default_schedule(self) -> GainSchedule | None:
        """The gain tables a candidate is simulated with when none are given (None for fixed gains)."""
        return None if self.schedule is None else _resolve(self.schedule)()


def _resolve(target: str) -> Any:
    module, _, name = target.partition(":")
    return getattr(importlib.import_module(module), name)


FAMILIES: dict[str, ControllerFamily] = {f.name: f for f in (
    ControllerFamily("pi", ("kp", "ki")),
    ControllerFamily("fuzzy-pi", ("kp", "ki", "ke", "kec"), box="bench.loop.fuzzy:fuzzy_box", schedule="bench.loop.fuzzy:paper_schedule"),
)}  # fmt: skip
# family name -> parameter names: the layout of a candidate row
CONTROLLER_PARAMS: dict[str, tuple[str, ...]] = {name: f.params for name, f in FAMILIES.items()}


def family(name: str) -> ControllerFamily:
    """The family called ``name``, or a ValueError listing the valid ones."""
    found = FAMILIES.get(name)
    if found is None:
        raise ValueError(f"unknown controller {name!r}; valid: {', '.join(FAMILIES)}")
    return found
