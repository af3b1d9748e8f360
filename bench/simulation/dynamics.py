"""The toolkit of nonlinear plant plugins: a plant supplies its dynamics, the engine runs the loop.

A nonlinear plant supplies three things, and nothing else:

* ``output(x, i, k, data) -> (y, y_measured)`` -- the output the integrals
  and the stability verdict use (e.g. a true force) and the one the controller
  sees (e.g. a filtered, noisy sensor), of candidate ``i`` at sample ``k``;
* its dynamics, one of
  ``update(x, i, u, d, k, data, x_next)`` -- write the state at sample
  ``k + 1`` into ``x_next[:, i]``, every entry of it (a discrete-time map over one sample), or
  ``rate(x, i, u, d, k, data, dxdt)`` -- write the state derivative into
  ``dxdt[:, i]``; the engine integrates it over each sample by the classic
  fourth-order Runge-Kutta rule with ``u``, ``d`` and sample ``k``'s data held;
* its instance data: ``data`` (a tuple of numbers and arrays handed to the two
  functions unchanged), the initial state and, optionally, the equilibrium the
  load scenario starts from.

``x`` holds the state of a block of candidates, one column each (``x[:, i]``
is candidate ``i``'s); ``u`` is the controller output (after the actuator
limit), ``d`` the scenario's step disturbance, which the plant adds where its
input is (``u + d`` for an input disturbance). The two functions are compiled
with :func:`jit` (numba in nopython mode): plain loops and arithmetic on
``x``, ``data`` and scalars.

The engine (:func:`bench.simulation.engine.simulate_nonlinear`) supplies the rest, the
same for every plant: the digital controller at ``dt`` (the fixed PI and the
gain-scheduled fuzzy PI), the actuator limit with conditional-integration
anti-windup, an input delay of whole samples, the four integrals of the error
of ``y``, the stability verdict (divergence, or an error envelope that still
grows over the last tenth of the window) and, with ``store=True``, the
trajectories. The engine compiles its loop once per plant and control law
(the plant's functions are inlined into it) and keeps it in numba's on-disk cache.

:class:`Dynamics` bundles the three for a plant whose data does not depend on
the sample grid; a model whose data does (matrices discretised at ``dt``, a
noise sequence of the window's length) implements the
:class:`~bench.model.contracts.NonlinearModel` protocol itself, as
``plants/grinding.py`` does.
"""

from __future__ import annotations

import hashlib
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numba import njit

from bench.simulation.engine import zoh

__all__ = ["Dynamics", "jit", "zoh"]


def jit(fn: Callable) -> Callable:
    """Compile a plant's ``output``, ``update`` or ``rate`` function for the engine (numba, cached on disk).

    The engine inlines it into its loop. The compiled function gets an identity
    that is stable across processes and changes with its module's source, so
    the engine's loop specialised to it is found in numba's cache by every
    worker process, and recompiled when the plant's code changes.
    """
    dispatcher = njit(cache=True, inline="always")(fn)
    try:
        source = Path(fn.__code__.co_filename).read_bytes()
    except OSError:  # no source file (an interactive session): compiled per process, as numba does
        return dispatcher
    digest = hashlib.sha256(source + fn.__code__.co_code).hexdigest()[:24]
    # numba keys a function passed to another by this identity (else a random one per process)
    dispatcher._set_uuid(f"tunebench:{fn.__module__}.{fn.__qualname__}:{digest}")  # type: ignore[attr-defined]  # numba's private hook
    return dispatcher


@dataclass(frozen=True, eq=False)
class Dynamics:
    """A nonlinear plant's dynamics with grid-independent data (a :class:`~bench.model.contracts.NonlinearModel`).

    Parameters
    ----------
    output, update, rate : functions compiled with :func:`jit`
        The output function and exactly one of ``update`` (discrete) or ``rate`` (continuous).
    x0 : array_like
        The state at t = 0; its length is the number of states.
    data : tuple
        Numbers and arrays handed to ``output`` and ``update``/``rate``.
    equilibrium : (array_like, float, float), optional
        ``(x, u, y)``: the load scenario (zero reference) starts from state
        ``x`` with the controller's integral holding ``u``, and its output is
        the deviation from ``y``. Default: from ``x0`` with ``u = y = 0``, as the servo scenario.
    growth_tolerance : float
        How much the error envelope of the last tenth of the window must
        exceed the one before to call the loop unstable (0: any growth; a
        plant with measurement noise needs a margin).
    """

    output: Callable
    x0: Any
    update: Callable | None = None
    rate: Callable | None = None
    data: tuple = ()
    equilibrium: tuple[Any, float, float] | None = None
    growth_tolerance: float = 0.0

    def __post_init__(self) -> None:
        if (self.update is None) == (self.rate is None):
            raise ValueError("Dynamics needs exactly one of update (discrete) or rate (continuous)")
        object.__setattr__(self, "x0", np.array(self.x0, dtype=float).reshape(-1))
        object.__setattr__(self, "data", tuple(self.data))

    def grid_data(self, t: np.ndarray, dt: float) -> tuple:
        """The data of the plant's functions on the sample grid ``t`` (the same on every grid)."""
        return self.data

    def start(self, r: float, d: float) -> tuple[np.ndarray, float, float]:
        """``(x, u, y)`` the loop starts from: the equilibrium in the load scenario (``r = 0``) if given, else ``x0``."""
        if r == 0.0 and self.equilibrium is not None:
            x, u, y = self.equilibrium
            return np.array(x, dtype=float).reshape(-1), float(u), float(y)
        return self.x0, 0.0, 0.0
