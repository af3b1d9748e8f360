"""Shared fixtures: small reference plants built directly from matrices."""

from __future__ import annotations

import numpy as np
import pytest

from bench.contracts import PlantInstance
from bench.lti import controllable_form


def lti_instance(num, den, *, horizon=10.0, dt=1e-3, delay=0.0, u_limit=np.inf, spec="test") -> PlantInstance:
    """A PlantInstance from a transfer function, for tests."""
    A, B, C = controllable_form(np.asarray(num, float), np.asarray(den, float))
    return PlantInstance(spec=spec, A=A, B=B, C=C, horizon=horizon, dt=dt,
                         bounds=(np.zeros(2), np.array([10.0, 10.0])), hand_gains=(1.0, 1.0),
                         time_scale=1.0, delay=delay, u_limit=u_limit)  # fmt: skip


@pytest.fixture
def stepper():
    from bench.registry import make_plant

    return make_plant("stepper").instance()
