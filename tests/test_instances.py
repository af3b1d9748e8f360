"""Plant instances check their own data when they are built: one-line UsageErrors naming the spec."""

import math

import numpy as np
import pytest

from bench import LTIInstance, NonlinearInstance, PlantInstance, UsageError
from bench.model.registry import make_plant
from tests.conftest import assert_one_line_usage_error

LAG = {"A": [[-1.0]], "B": [[1.0]], "C": [[1.0]]}
COMMON = {"spec": "lag", "horizon": 10.0, "dt": 0.01, "bounds": ([0.0, 0.0], [5.0, 5.0]), "hand_gains": (1.0, 0.5),
          "time_scale": 1.0}  # fmt: skip


def lag(**changes) -> LTIInstance:
    return LTIInstance(**(LAG | COMMON | changes))


def test_a_valid_instance_keeps_its_data_as_floats_and_arrays():
    inst = lag(delay=0.5, dt=0.01, horizon=20)
    assert inst.delay_samples == 50 and inst.horizon == 20.0 and isinstance(inst.horizon, float)
    assert inst.A.dtype == float and inst.A.shape == (1, 1) and inst.is_lti
    assert isinstance(inst, PlantInstance) and inst.hand_gains == (1.0, 0.5)
    np.testing.assert_array_equal(inst.bounds[1], [5.0, 5.0])


@pytest.mark.parametrize("changes, words", [
    ({"delay": -0.5}, "the delay must be finite and >= 0, got -0.5"),
    ({"delay": math.nan}, "the delay must be finite"),
    ({"delay": 0.505, "dt": 0.01}, "the sample time dt=0.01 must divide the delay 0.505 exactly"),
    ({"dt": 0.0}, "need finite 0 < dt < horizon, got dt=0, horizon=10"),
    ({"dt": 20.0}, "need finite 0 < dt < horizon"),
    ({"horizon": math.inf}, "need finite 0 < dt < horizon"),
    ({"time_scale": 0.0}, "time_scale must be finite and > 0, got 0"),
    ({"time_scale": math.nan}, "time_scale must be finite and > 0"),
    ({"u_limit": 0.0}, "u_limit must be > 0"),
    ({"u_limit": math.nan}, "u_limit must be > 0"),
    ({"dt": "0.01"}, "dt must be a number, got '0.01'"),
    ({"A": [[math.inf]]}, "A, B, C must be finite"),
    ({"B": [[1.0], [2.0]]}, r"A, B, C must be \(m,m\), \(m,1\), \(1,m\) for a SISO plant, got \(1, 1\), \(2, 1\), \(1, 1\)"),
    ({"A": [-1.0]}, "A, B, C must be"),
    ({"C": [["x"]]}, "A, B, C must be numeric matrices"),
    ({"bounds": ([0.0, 0.0], [5.0, 0.0])}, "the PI search box needs finite lo < hi and a finite width"),
    ({"bounds": ([0.0], [5.0])}, r"the PI search box needs 2 values per side, got \[0.0\] and \[5.0\]"),
    ({"bounds": ([-1e308, 0.0], [1e308, 1.0])}, "a finite width hi - lo"),  # a tuner scales by the width
    ({"hand_gains": (1.0, math.nan)}, "hand_gains must be two finite numbers"),
], ids=str)  # fmt: skip
def test_bad_data_is_refused_in_one_line_naming_the_spec(changes, words):
    with pytest.raises(UsageError, match=words) as caught:
        lag(**changes)
    message = str(caught.value)
    assert message.startswith("plant instance 'lag': ") and "\n" not in message


def test_the_base_is_not_an_instance_of_its_own():
    with pytest.raises(TypeError, match="build an LTIInstance or a NonlinearInstance"):
        PlantInstance(**COMMON)


def test_a_nonlinear_instance_needs_a_model_and_checks_the_common_data():
    model = make_plant("grinding").instance().model
    inst = NonlinearInstance(model=model, **COMMON)
    assert not inst.is_lti and not hasattr(inst, "A")
    with pytest.raises(UsageError, match="the model must be a NonlinearModel"):
        NonlinearInstance(model=object(), **COMMON)
    with pytest.raises(UsageError, match="must divide the delay"):
        NonlinearInstance(model=model, **(COMMON | {"delay": 0.015}))
    assert NonlinearInstance(model=model, **(COMMON | {"delay": 0.02})).delay_samples == 2


def test_with_bounds_and_replace_validate_again():
    inst = lag()
    assert inst.with_bounds([0, 0], [1, 2]).bounds[1].tolist() == [1.0, 2.0]
    with pytest.raises(ValueError, match="lo < hi"):
        inst.with_bounds([0, 3], [1, 2])
    with pytest.raises(ValueError, match="gains >= 0"):  # a box set by the user holds the gains evaluate takes
        inst.with_bounds([-1, 0], [1, 2])


def test_a_problems_own_box_needs_a_finite_width_too():
    from bench.tuning.problem import Problem

    def box(lo, hi):
        return Problem(lag(), budget=1, bounds=(lo, hi))

    assert_one_line_usage_error(box, [-1e308, 0.0], [1e308, 1.0], words=["a finite width hi - lo"])
