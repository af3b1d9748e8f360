"""Controller families: each one's name, parameter names, default search box and default gain schedule.

=========  ========================  ============================================================
family     parameters                control law
=========  ========================  ============================================================
pi         kp, ki                    u = kp e + ki/s e
pidf       kp, ki, kd, tf            C(s) = kp + ki/s + kd s/(tf s + 1) (MATLAB's parallel PIDF)
pid2       kp, ki, kd, tf, b, c      u = kp (b r - y) + ki/s (r - y) + kd s/(tf s + 1) (c r - y)
fuzzy-pi   kp, ki, ke, kec           PI with gains scheduled by the seed paper's fuzzy rule base
=========  ========================  ============================================================

The feedback part of ``pid2`` is the ``pidf`` controller: margins and sensitivity
peaks see only C(s); the setpoint weights ``b`` and ``c`` shape the servo response.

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

from bench.model.errors import shown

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


# the derivative time and the filter time constant of the default PID box reach this multiple of the box's integral time
DERIVATIVE_REACH = 1.0
# the filter time constant's lower bound: this fraction of the box's integral time, and never below the sample time
FILTER_FLOOR = 1e-3


def pid_box(instance: PlantInstance) -> tuple[np.ndarray, np.ndarray]:
    """Search box of ``(kp, ki, kd, tf)``: the plant's PI box, a derivative gain and a filter time constant.

    The PI box's corners imply an integral time ``Ti = kp_hi / ki_hi``; the
    derivative gain runs up to ``kp_hi Ti`` (a derivative time ``Td = kd/kp`` up
    to ``Ti`` at full ``kp``; Ziegler-Nichols has ``Td = Ti/4``) and the filter
    time constant from ``max(dt, Ti/1000)`` to ``Ti``.
    """
    import numpy as np

    lo, hi = instance.bounds
    ti = hi[0] / hi[1]
    return (np.concatenate([lo, [0.0, max(instance.dt, FILTER_FLOOR * ti)]]),
            np.concatenate([hi, [DERIVATIVE_REACH * hi[0] * ti, DERIVATIVE_REACH * ti]]))  # fmt: skip


def pid2_box(instance: PlantInstance) -> tuple[np.ndarray, np.ndarray]:
    """Search box of ``(kp, ki, kd, tf, b, c)``: :func:`pid_box` and setpoint weights ``b, c`` in [0, 1] (MATLAB's ``pid2``)."""
    import numpy as np

    lo, hi = pid_box(instance)
    return np.concatenate([lo, [0.0, 0.0]]), np.concatenate([hi, [1.0, 1.0]])


FAMILIES: dict[str, ControllerFamily] = {f.name: f for f in (
    ControllerFamily("pi", ("kp", "ki")),
    ControllerFamily("pidf", ("kp", "ki", "kd", "tf"), box="bench.model.controllers:pid_box"),
    ControllerFamily("pid2", ("kp", "ki", "kd", "tf", "b", "c"), box="bench.model.controllers:pid2_box"),
    ControllerFamily("fuzzy-pi", ("kp", "ki", "ke", "kec"), box="bench.loop.fuzzy:fuzzy_box", schedule="bench.loop.fuzzy:paper_schedule"),
)}  # fmt: skip
# the families with a derivative term: C(s) = kp + ki/s + kd s/(tf s + 1) in feedback
PID_FAMILIES = ("pidf", "pid2")
# family name -> parameter names: the layout of a candidate row
CONTROLLER_PARAMS: dict[str, tuple[str, ...]] = {name: f.params for name, f in FAMILIES.items()}


def family(name: str) -> ControllerFamily:
    """The family called ``name``, or a ValueError listing the valid ones."""
    found = FAMILIES.get(name)
    if found is None:
        raise ValueError(f"unknown controller {shown(name)}; valid: {', '.join(FAMILIES)}")
    return found
