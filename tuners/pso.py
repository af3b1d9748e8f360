"""Particle swarm optimisation of the controller parameters with pyswarms' ``GlobalBestPSO``.

``pso`` uses the seed paper's coefficients (inertia w=0.3, c1=c2=0.8);
``pso-standard`` the Clerc-Kennedy constriction values (w=0.7298,
c1=c2=1.49618), to isolate the effect of the paper's choice.

pyswarms 1.3.0 has two global side effects that this module contains:

* it draws every random number from numpy's *global* generator, so each run
  seeds it from the run's generator and restores the previous state afterwards;
* building an optimiser (and importing the package) configures logging from the
  YAML file named by the ``LOG_CFG`` environment variable, and without one it
  reconfigures the root logger and writes ``./report.log``. This module points
  ``LOG_CFG`` (unless already set) at a configuration that changes nothing.

The swarm flies in the unit cube and each particle is mapped onto the search
box (:mod:`bench.tuning.candidates`), so the velocity clamp is a fraction of the box
width in every direction; positions leaving the cube are handled by pyswarms'
boundary strategy (``"nearest"``: put back on the boundary), so every evaluated
candidate lies in the box. The whole swarm is one batch of
``problem.evaluate``; the run makes ``budget // n_particles`` iterations.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from bench.tuning.candidates import finite_scores, to_box
from bench.model.contracts import OneOf, Range, Tuner

LOG_CONFIG = Path(__file__).with_name("pyswarms_logging.yaml")


def global_best_pso():
    """pyswarms' ``GlobalBestPSO``, imported with its logging neutralised."""
    os.environ.setdefault("LOG_CFG", str(LOG_CONFIG))
    from pyswarms.single.global_best import GlobalBestPSO

    return GlobalBestPSO


class PSOTuner(Tuner):
    """Global-best PSO (pyswarms) with the seed paper's coefficients w=0.3, c1=c2=0.8.

    Parameters
    ----------
    n_particles : int
        Swarm size (reduced to the budget when the budget is smaller). The seed
        paper gives none that could be used (its listing has a swarm of 2); the
        default 40 is the standard PSO's (SPSO 2011, Zambrano-Bigiarini, Clerc
        and Rojas 2013). With the paper's low inertia a swarm of 20 converged
        prematurely: on the constrained default bench (Ms <= 1.4, 20 seeds) it
        ended up to 61 times above the better of the two swarms on the A&H
        plants and missed every feasible point on 5 % of the instances of three
        of them; the swarm of 40 stayed within 24 % there, and was feasible on
        every instance (BENCHMARKS.md, "PSO swarm size").
    w, c1, c2 : float
        Inertia, cognitive and social coefficients.
    velocity_clamp : float or None
        Largest speed per iteration as a fraction of the box width; None lets
        pyswarms run unclamped (its initial velocities are then U(0, 1)).
    boundary : str
        pyswarms boundary strategy for particles leaving the box.
    """

    name = "pso"
    ranges = {
        "n_particles": Range(int, 1, 10**6),
        "w": Range(float, 0.0, 2.0),
        "c1": Range(float, 0.0, 4.0),
        "c2": Range(float, 0.0, 4.0),
        "velocity_clamp": Range(float, 0.0, 1.0, lo_open=True, optional=True),  # a fraction of the box width
        "boundary": OneOf(("nearest", "random", "shrink", "reflective", "intermediate", "periodic")),  # pyswarms'
    }

    def __init__(self, *, n_particles: int = 40, w: float = 0.3, c1: float = 0.8, c2: float = 0.8,
                 velocity_clamp: float | None = 0.5, boundary: str = "nearest") -> None:  # fmt: skip
        self.n_particles = n_particles
        self.w = w
        self.c1 = c1
        self.c2 = c2
        self.velocity_clamp = velocity_clamp
        self.boundary = boundary

    def tune(self, problem, rng):
        n = max(1, min(int(self.n_particles), problem.remaining))
        iterations = problem.remaining // n
        clamp = None if self.velocity_clamp is None else (-float(self.velocity_clamp), float(self.velocity_clamp))
        unit = (np.zeros(problem.dim), np.ones(problem.dim))
        init_pos = rng.uniform(size=(n, problem.dim))
        saved = np.random.get_state()
        np.random.seed(int(rng.integers(2**32)))  # pyswarms draws velocities from the global generator
        try:
            swarm = global_best_pso()(
                n_particles=n,
                dimensions=problem.dim,
                options={"w": self.w, "c1": self.c1, "c2": self.c2},
                bounds=unit,
                bh_strategy=self.boundary,
                velocity_clamp=clamp,
                init_pos=init_pos,
            )
            swarm.optimize(lambda Z: finite_scores(problem.evaluate(to_box(problem, Z))), iters=iterations, verbose=False)
        finally:
            np.random.set_state(saved)
        return problem.result(n_particles=n, iterations=iterations)


class StandardPSOTuner(PSOTuner):
    """Global-best PSO (pyswarms) with Clerc-Kennedy constriction, w=0.7298, c1=c2=1.49618."""

    name = "pso-standard"

    def __init__(self, *, n_particles: int = 40, w: float = 0.7298, c1: float = 1.49618, c2: float = 1.49618,
                 velocity_clamp: float | None = 0.5, boundary: str = "nearest") -> None:  # fmt: skip
        super().__init__(n_particles=n_particles, w=w, c1=c1, c2=c2, velocity_clamp=velocity_clamp, boundary=boundary)
