"""The contracts every plugin meets: plants, plant instances, controllers and tuners.

A *plant* is a family with named physical parameters (a frozen dataclass, so its
spec string ``NAME:key=value`` maps onto its fields). ``Plant.instance(rng)``
returns a :class:`PlantInstance`, the concrete model the engine simulates: the
nominal one for ``rng=None``, a perturbed one for a generator. An instance is
either an :class:`LTIInstance` (state-space matrices, delay, actuator limit)
or a :class:`NonlinearInstance` (a :class:`NonlinearModel`); both check their
data when they are built.

A *tuner* follows the scikit-learn rule: the constructor only stores its
keyword hyper-parameters, ``get_params()`` returns them, and all work happens in
``tune(problem, rng)``. Its only source of randomness is ``rng``.

Both declare the valid values of their parameters in one class attribute,
``ranges``: parameter -> :class:`Range` (a number between bounds), :class:`OneOf`
(a string from a list) or :class:`Pair` (a number or a ``(lo, hi)`` pair of them).
A plant's are checked when it is built (so a spec string is checked as it is
parsed), a tuner's by :meth:`Tuner.check_params` before any work; ``tunebench
list`` shows them.
"""

from __future__ import annotations

import dataclasses
import functools
import inspect
import math
from abc import ABC, abstractmethod
from dataclasses import dataclass, field
from functools import cached_property
from collections.abc import Callable
from typing import TYPE_CHECKING, Any, ClassVar, NoReturn, Protocol

import numpy as np

from bench.model.controllers import CONTROLLER_PARAMS
from bench.model.spec import coerce_params, fits_double, format_spec
from bench.model.errors import shown

if TYPE_CHECKING:  # pragma: no cover
    from typing import Self

    import control

    from bench.tuning.problem import Problem


@dataclass(frozen=True)
class Range:
    """The valid values of a numeric parameter: ``kind`` (int, float or bool) between ``lo`` and ``hi``.

    Bounds are inclusive unless ``lo_open`` / ``hi_open``; ``zero`` also admits 0
    below ``lo`` (a switch-off value, e.g. no filter); ``optional`` admits None
    (the tuner then picks a default). A float parameter accepts an int; bool is
    never a number. NaN and infinities are never valid.
    """

    kind: type = float
    lo: float = -math.inf
    hi: float = math.inf
    lo_open: bool = False
    hi_open: bool = False
    zero: bool = False
    optional: bool = False

    def problem(self, value: Any) -> str | None:
        """None when ``value`` is valid, else what it must be."""
        if value is None and self.optional:
            return None
        if self.kind is bool:
            return None if isinstance(value, bool) else f"must be true or false{self._or_none()}"
        kinds = (int, np.integer) if self.kind is int else (int, float, np.integer, np.floating)
        if isinstance(value, (bool, np.bool_)) or not isinstance(value, kinds):
            return f"must be {'an integer' if self.kind is int else 'a number'} {self}"
        if not fits_double(value):
            return f"must be finite (as a double), {self}"
        if self.zero and value == 0:
            return None
        below = value <= self.lo if self.lo_open else value < self.lo
        above = value >= self.hi if self.hi_open else value > self.hi
        return f"must be {self}" if below or above else None

    def _or_none(self) -> str:
        return " or None" if self.optional else ""

    def __str__(self) -> str:
        if self.kind is bool:
            return f"true or false{self._or_none()}"
        left = "(" if self.lo_open or math.isinf(self.lo) else "["
        right = ")" if self.hi_open or math.isinf(self.hi) else "]"
        text = f"in {left}{self.lo:g}, {self.hi:g}{right}".replace("inf", "∞")
        return ("0 or " if self.zero else "") + text + self._or_none()


@dataclass(frozen=True)
class OneOf:
    """A string parameter from a fixed list of choices."""

    choices: tuple[str, ...]

    def problem(self, value: Any) -> str | None:
        """None when ``value`` is one of the choices, else the choices."""
        return None if isinstance(value, str) and value in self.choices else f"must be {self}"

    def __str__(self) -> str:
        return "one of " + ", ".join(repr(c) for c in self.choices)


@dataclass(frozen=True)
class Pair:
    """A number in ``range``, or a ``(lo, hi)`` pair of such numbers with ``lo <= hi`` (e.g. a dithering range)."""

    range: Range

    def problem(self, value: Any) -> str | None:
        """None when ``value`` is a valid number or pair, else what it must be."""
        if isinstance(value, (tuple, list)):
            if len(value) == 2 and all(self.range.problem(v) is None for v in value) and value[0] <= value[1]:
                return None
            return f"must be {self}"
        return None if self.range.problem(value) is None else f"must be {self}"

    def __str__(self) -> str:
        return f"a number {self.range} or a pair [lo, hi] of them with lo <= hi"


def range_problem(ranges: dict[str, Any], key: str, value: Any) -> str | None:
    """What is wrong with ``value`` for parameter ``key`` under ``ranges`` (None: valid or undeclared)."""
    constraint = ranges.get(key)
    return None if constraint is None else constraint.problem(value)


def parameter_text(defaults: dict[str, Any], ranges: dict[str, Any]) -> str:
    """``name=default (constraint)`` for each parameter, for ``tunebench list``."""
    return ", ".join(f"{k}={v!r}" + (f" ({ranges[k]})" if k in ranges else "") for k, v in defaults.items())


def box_fault(lo: np.ndarray, hi: np.ndarray, dim: int, *, gains: bool = False) -> str | None:
    """Why ``(lo, hi)`` is not a search box of ``dim`` parameters, as words that follow "the search box"; None if it is.

    A box has ``dim`` finite values per side, ``lo < hi``, and a finite width ``hi - lo`` (tuners draw and scale by
    it); ``gains``: its values are gains a user sets, which ``evaluate`` takes only ``>= 0``.
    """
    if lo.shape != (dim,) or hi.shape != (dim,):
        return f"needs {dim} values per side, got {lo.tolist()} and {hi.tolist()}"
    with np.errstate(over="ignore"):
        finite = bool(np.all(np.isfinite(lo)) and np.all(np.isfinite(hi - lo)))
    if not (finite and np.all(lo < hi)):
        return f"needs finite lo < hi and a finite width hi - lo, got lo={lo.tolist()}, hi={hi.tolist()}"
    if gains and np.any(lo < 0):
        return f"holds gains >= 0, got lo={lo.tolist()}"
    return None


class NonlinearModel(Protocol):
    """What the engine needs of a nonlinear plant: its compiled functions and their data (see :mod:`bench.simulation.dynamics`).

    ``output`` and exactly one of ``update`` (a discrete map over one sample)
    or ``rate`` (a state derivative) are functions compiled with
    :func:`bench.simulation.dynamics.jit`; the other is None. :class:`bench.simulation.dynamics.Dynamics`
    is the ready-made implementation for data that does not depend on the grid.
    """

    output: Callable[..., tuple[float, float]]
    update: Callable[..., None] | None
    rate: Callable[..., None] | None
    growth_tolerance: float  # the still-growing envelope must exceed the one before by this fraction

    def grid_data(self, t: np.ndarray, dt: float) -> tuple:
        """The tuple handed to ``output`` and ``update``/``rate`` on the sample grid ``t``."""
        ...

    def start(self, r: float, d: float) -> tuple[np.ndarray, float, float]:
        """``(x, u, y)``: the initial state, the controller's initial integral and the output's offset."""
        ...


@dataclass(frozen=True, eq=False, kw_only=True)
class PlantInstance:
    """One concrete model, ready to simulate: what every instance carries.

    Build an :class:`LTIInstance` or a :class:`NonlinearInstance`; this base
    holds their common data and checks it when the instance is built (a
    one-line :class:`~bench.model.errors.UsageError` naming the spec and the field).

    Attributes
    ----------
    spec : str
        The spec string it came from, e.g. ``"stepper:R=9"``.
    horizon, dt : float
        Default simulation window and sample grid, in seconds (``0 < dt < horizon``, finite).
    bounds : (ndarray, ndarray)
        Default PI search box ``(lo, hi)`` for ``(kp, ki)``, finite with ``lo < hi``.
    hand_gains : (float, float)
        The plant's documented hand-tuned ``(kp, ki)``.
    time_scale : float
        A characteristic open-loop time constant in seconds, finite and positive
        (used to scale the change of error for the fuzzy PI).
    delay : float
        Input delay in seconds, ``>= 0`` and a whole number of samples of ``dt``,
        simulated exactly as a whole-sample buffer.
    u_limit : float
        Actuator limit ``|u| <= u_limit`` (``inf``: none), positive.
    """

    is_lti: ClassVar[bool]

    spec: str
    horizon: float
    dt: float
    bounds: tuple[np.ndarray, np.ndarray]
    hand_gains: tuple[float, float]
    time_scale: float
    delay: float = 0.0
    u_limit: float = math.inf

    def __post_init__(self) -> None:
        if type(self) is PlantInstance:
            raise TypeError("PlantInstance is the common base: build an LTIInstance or a NonlinearInstance")
        for name in ("horizon", "dt", "time_scale", "delay", "u_limit"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float, np.floating, np.integer)):
                self._refuse(f"{name} must be a number, got {shown(value)}")
            object.__setattr__(self, name, float(value))
        if not (math.isfinite(self.dt) and math.isfinite(self.horizon) and 0 < self.dt < self.horizon):
            self._refuse(f"need finite 0 < dt < horizon, got dt={self.dt:g}, horizon={self.horizon:g}")
        if not (math.isfinite(self.time_scale) and self.time_scale > 0):
            self._refuse(f"time_scale must be finite and > 0, got {self.time_scale:g}")
        if not (math.isfinite(self.delay) and self.delay >= 0):
            self._refuse(f"the delay must be finite and >= 0, got {self.delay:g}")
        try:
            delay_in_samples(self.delay, self.dt)
        except ValueError as exc:
            self._refuse(str(exc))
        if not self.u_limit > 0:  # inf is no limit; NaN fails too
            self._refuse(f"u_limit must be > 0 (inf: none), got {self.u_limit:g}")
        lo, hi = (np.asarray(b, dtype=float) for b in self.bounds)
        fault = box_fault(lo, hi, 2)
        if fault is not None:
            self._refuse(f"the PI search box {fault}")
        object.__setattr__(self, "bounds", (lo, hi))
        gains = tuple(self.hand_gains)
        if len(gains) != 2 or not all(isinstance(g, (int, float, np.number)) and math.isfinite(g) for g in gains):
            self._refuse(f"hand_gains must be two finite numbers (kp, ki), got {self.hand_gains!r}")
        object.__setattr__(self, "hand_gains", (float(gains[0]), float(gains[1])))

    def _refuse(self, problem: str) -> NoReturn:
        from bench.model.errors import UsageError

        raise UsageError(f"plant instance {self.spec!r}: {problem}")

    def with_bounds(self, lo, hi) -> Self:
        """The same instance with another PI search box (``ValueError`` unless finite ``0 <= lo < hi``, the gains
        ``evaluate`` takes)."""
        lo, hi = np.asarray(lo, dtype=float), np.asarray(hi, dtype=float)
        fault = box_fault(lo, hi, 2, gains=True)
        if fault is not None:
            raise ValueError(f"{self.spec}: a PI search box {fault}")
        return dataclasses.replace(self, bounds=(lo, hi))

    @property
    def delay_samples(self) -> int:
        """The input delay as a whole number of samples of the default grid."""
        return delay_in_samples(self.delay, self.dt)


@dataclass(frozen=True, eq=False, kw_only=True)
class LTIInstance(PlantInstance):
    """A strictly proper SISO LTI plant with an optional input delay and actuator limit.

    ``A, B, C`` are its continuous-time state-space matrices, of shapes
    ``(m, m)``, ``(m, 1)`` and ``(1, m)`` with ``m >= 1``, all finite (stored as float arrays).

    Examples
    --------
    >>> inst = LTIInstance(spec="1/(s+1)", A=[[-1.0]], B=[[1.0]], C=[[1.0]], horizon=10.0, dt=0.01,
    ...                    bounds=([0, 0], [5, 5]), hand_gains=(1.0, 1.0), time_scale=1.0, delay=0.5)
    >>> inst.delay_samples, inst.is_lti
    (50, True)
    >>> LTIInstance(spec="late", A=[[-1.0]], B=[[1.0]], C=[[1.0]], horizon=10.0, dt=0.03,
    ...             bounds=([0, 0], [5, 5]), hand_gains=(1.0, 1.0), time_scale=1.0, delay=0.5)
    Traceback (most recent call last):
    ...
    bench.model.errors.UsageError: plant instance 'late': the sample time dt=0.03 must divide the delay 0.5 exactly
    """

    is_lti: ClassVar[bool] = True

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray

    def __post_init__(self) -> None:
        super().__post_init__()
        try:
            A, B, C = (np.array(M, dtype=float) for M in (self.A, self.B, self.C))
        except (TypeError, ValueError):
            self._refuse("A, B, C must be numeric matrices")
        m = A.shape[0] if A.ndim == 2 else 0
        if m < 1 or A.shape != (m, m) or B.shape != (m, 1) or C.shape != (1, m):
            self._refuse(f"A, B, C must be (m,m), (m,1), (1,m) for a SISO plant, got {A.shape}, {B.shape}, {C.shape}")
        if not all(np.all(np.isfinite(M)) for M in (A, B, C)):
            self._refuse("A, B, C must be finite")
        for name, M in zip("ABC", (A, B, C)):
            object.__setattr__(self, name, M)

    @cached_property
    def ss(self) -> control.StateSpace:
        """The delay-free LTI part as a python-control state space (modelling layer only)."""
        import control

        return control.ss(self.A, self.B, self.C, np.zeros((1, 1)))


@dataclass(frozen=True, eq=False, kw_only=True)
class NonlinearInstance(PlantInstance):
    """A plant that is not LTI: the engine runs its loop around ``model``, a :class:`NonlinearModel`.

    The common data means the same as for an LTI plant: ``u_limit`` is the
    actuator limit, ``delay`` an input delay of whole samples, both applied by
    the engine (:func:`bench.simulation.engine.simulate_nonlinear`).
    """

    is_lti: ClassVar[bool] = False

    model: NonlinearModel

    def __post_init__(self) -> None:
        super().__post_init__()
        model = self.model
        functions = [callable(getattr(model, name, None)) for name in ("update", "rate")]
        if not (callable(getattr(model, "output", None)) and sum(functions) == 1
                and all(callable(getattr(model, name, None)) for name in ("grid_data", "start"))):  # fmt: skip
            self._refuse(f"the model must be a NonlinearModel (output, update or rate, grid_data, start), "
                         f"got {type(model).__name__}")  # fmt: skip
        tolerance = getattr(model, "growth_tolerance", None)
        if not (isinstance(tolerance, (int, float)) and 0 <= tolerance < math.inf):
            self._refuse(f"the model's growth_tolerance must be a finite number >= 0, got {tolerance!r}")


def delay_in_samples(delay: float, dt: float) -> int:
    """``delay / dt`` as a whole number, or a ValueError when dt does not divide the delay."""
    n = round(delay / dt)
    if abs(n * dt - delay) > 1e-9 * max(1.0, delay):
        raise ValueError(f"the sample time dt={dt:g} must divide the delay {delay:g} exactly")
    return int(n)


@dataclass(frozen=True, eq=False)
class GainSchedule:
    """Tabulated gain multipliers of a scheduled PI over scaled error and change of error.

    ``kp_table[i, j]`` is the multiplier at ``E = e_range[0] + i*step`` and
    ``EC = ec_range[0] + j*step`` on a uniform grid; a multiplier of 3 leaves the
    base gain unchanged (the tables' output universe is [0, 6]).
    """

    e_range: tuple[float, float]
    ec_range: tuple[float, float]
    kp_table: np.ndarray
    ki_table: np.ndarray


def checked_instance(method: Callable[..., Any]) -> Callable[..., PlantInstance]:
    """A plant's ``instance`` method that raises a TypeError naming the plant unless it returns a PlantInstance
    (every caller would otherwise fail later, on some attribute of what it got)."""

    @functools.wraps(method)
    def instance(self, *args: Any, **kwargs: Any) -> PlantInstance:
        inst = method(self, *args, **kwargs)
        if not isinstance(inst, PlantInstance):
            raise TypeError(f"plant {self.name!r}: instance() returned {type(inst).__name__}, not a PlantInstance "
                            "(an LTIInstance or a NonlinearInstance)")  # fmt: skip
        return inst

    instance.checked = True  # type: ignore[attr-defined]
    return instance


@dataclass(frozen=True)
class Plant(ABC):
    """A plant family; its dataclass fields are the parameters of its spec string."""

    name: ClassVar[str]
    # True for families whose parameters name the member (A&H batch): the spec shows them all
    spec_shows_defaults: ClassVar[bool] = False
    # parameter -> Range: the physically sensible values (see the module docstring)
    ranges: ClassVar[dict[str, Range]] = {}
    # metric -> bound: the constraints its hardware or its design practice imposes (bench.tuning.constraints),
    # used by an experiment with plant_constraints = true
    default_constraints: ClassVar[dict[str, float]] = {}

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            problem = range_problem(self.ranges, f.name, getattr(self, f.name))
            if f.init and problem:
                raise ValueError(f"parameter {f.name} of plant {self.name!r} {problem}, got {getattr(self, f.name)!r}")

    def __init_subclass__(cls, **kwargs: Any) -> None:
        super().__init_subclass__(**kwargs)
        own = cls.__dict__.get("instance")
        if own is not None and not getattr(own, "__isabstractmethod__", False) and not hasattr(own, "checked"):
            cls.instance = checked_instance(own)  # type: ignore[method-assign]

    @abstractmethod
    def instance(self, rng: np.random.Generator | None = None) -> PlantInstance:
        """The nominal model for ``rng=None``, else one perturbed instance drawn from ``rng``."""

    @classmethod
    def from_params(cls, raw: dict[str, str]) -> Plant:
        """Build from raw spec values, with one-line errors for bad keys and values."""
        try:
            return cls(**coerce_params(f"plant {cls.name!r}", cls, raw))
        except ValueError as exc:
            from bench.model.errors import UsageError

            raise UsageError(str(exc)) from None

    @property
    def spec(self) -> str:
        """Canonical spec string: the name plus the parameters that differ from the defaults (or all of them)."""
        changed = {
            f.name: getattr(self, f.name)
            for f in dataclasses.fields(self)
            if f.init and (self.spec_shows_defaults or getattr(self, f.name) != f.default)
        }
        return format_spec(self.name, changed)

    @classmethod
    def describe(cls) -> str:
        """One line: the first line of the class docstring."""
        return first_line(cls.__doc__)

    @classmethod
    def parameters(cls) -> dict[str, Any]:
        """The spec parameters and their defaults."""
        return {f.name: f.default for f in dataclasses.fields(cls) if f.init}

    @classmethod
    def parameters_text(cls) -> str:
        """Each parameter with its default and valid range (``tunebench list``)."""
        return parameter_text(cls.parameters(), cls.ranges)


@dataclass(frozen=True)
class Controller:
    """A tuned controller: a family of :mod:`bench.model.controllers` and its parameter values."""

    kind: str
    values: tuple[float, ...]

    def __post_init__(self) -> None:
        names = CONTROLLER_PARAMS.get(self.kind)
        if names is None:
            raise ValueError(f"unknown controller kind {self.kind!r}; valid: {', '.join(CONTROLLER_PARAMS)}")
        if len(self.values) != len(names):
            raise ValueError(f"a {self.kind} controller takes {len(names)} values {names}, got {len(self.values)}")
        object.__setattr__(self, "values", tuple(float(v) for v in self.values))

    @property
    def kp(self) -> float:
        """Proportional gain (the base gain of a scheduled controller)."""
        return self.values[0]

    @property
    def ki(self) -> float:
        """Integral gain (the base gain of a scheduled controller)."""
        return self.values[1]

    def as_dict(self) -> dict[str, float]:
        """Parameter name -> value."""
        return dict(zip(CONTROLLER_PARAMS[self.kind], self.values))


@dataclass
class TuneResult:
    """What a tuner hands back: its controller and how it got there.

    ``status`` is ``"ok"``, ``"not-applicable"`` (``message`` says why) or
    ``"error"`` (``message`` holds the exception, ``traceback`` the last frames
    of its traceback when it was raised). ``feasible`` says whether the
    controller is stable and meets the problem's constraints, whose values
    (``"Ms<=1.4" -> Ms``) are in ``constraint_values``.
    """

    controller: Controller | None
    cost: float
    n_evals: int
    history: np.ndarray
    wall_time_s: float = 0.0
    status: str = "ok"
    message: str = ""
    sim_time_s: float = 0.0
    extra: dict[str, Any] = field(default_factory=dict)
    traceback: str = ""
    feasible: bool = True
    constraint_values: dict[str, float] = field(default_factory=dict)


class Tuner(ABC):
    """Base class of tuner plugins.

    Subclasses set ``name`` (the registry key), may set ``controller`` (the
    family they tune when none is asked for, default ``"pi"``), ``families``
    (the families they can tune; None, the default: every family, through
    ``problem.dim``), ``stochastic`` (False for
    deterministic rules) and ``multiobjective`` (True for a tuner that searches a
    multi-objective problem's trade-off itself; the others take part through
    :func:`bench.tuning.front.tune_front`), take keyword-only hyper-parameters with defaults in
    ``__init__`` and store each under its own name, declare their valid values in
    ``ranges`` (parameter -> :class:`Range`, :class:`OneOf` or :class:`Pair`), and
    implement :meth:`tune`.
    """

    name: ClassVar[str]
    controller: ClassVar[str] = "pi"
    families: ClassVar[tuple[str, ...] | None] = None
    stochastic: ClassVar[bool] = True
    multiobjective: ClassVar[bool] = False
    scalar: ClassVar[bool] = True
    ranges: ClassVar[dict[str, Range | OneOf | Pair]] = {}

    @classmethod
    def init_parameters(cls) -> dict[str, inspect.Parameter]:
        """The constructor's parameters after ``self``; none for a tuner without its own ``__init__``.

        ``object.__init__`` would otherwise show as ``(*args, **kwargs)``, as in scikit-learn.

        Examples
        --------
        >>> class Fixed(Tuner):
        ...     name = "fixed"
        ...     def tune(self, problem, rng): ...
        >>> Fixed.init_parameters(), Fixed().get_params(), repr(Fixed())
        ({}, {}, 'Fixed()')
        """
        if cls.__init__ is object.__init__:
            return {}
        return {k: p for k, p in inspect.signature(cls.__init__).parameters.items() if k != "self"}

    @classmethod
    def parameters(cls) -> dict[str, Any]:
        """The constructor parameters and their defaults."""
        return {k: p.default for k, p in cls.init_parameters().items()}

    @classmethod
    def parameters_text(cls) -> str:
        """Each parameter with its default and valid values (``tunebench list``)."""
        return parameter_text(cls.parameters(), cls.ranges)

    @classmethod
    def check_params(cls, params: dict[str, Any]) -> None:
        """A one-line UsageError for the first parameter value outside its declared range."""
        from bench.model.errors import UsageError

        for key, value in params.items():
            problem = range_problem(cls.ranges, key, value)
            if problem:
                raise UsageError(f"tuner {cls.name!r}: parameter {key} {problem}, got {shown(value)}")

    @classmethod
    def default_problem(cls) -> str | None:
        """What is wrong with a constructor default under the tuner's own ``ranges`` (None: nothing)."""
        for key, value in cls.parameters().items():
            problem = None if value is inspect.Parameter.empty else range_problem(cls.ranges, key, value)
            if problem:
                return f"the default of parameter {key} {problem}, got {shown(value)}"
        return None

    def get_params(self) -> dict[str, Any]:
        """Constructor parameters and their current values (the config columns of a run)."""
        missing = [p for p in type(self).init_parameters() if not hasattr(self, p)]
        if missing:
            raise TypeError(f"tuner {self.name!r} keeps no attribute {missing[0]!r} for its constructor parameter of that "
                            "name (get_params reads each parameter back by name)")  # fmt: skip
        return {p: getattr(self, p) for p in type(self).init_parameters()}

    @classmethod
    def tunes(cls, family: str) -> bool:
        """Whether this tuner can tune controllers of ``family`` (a run gives it a ``not-applicable`` row otherwise)."""
        return family == cls.controller or cls.families is None or family in cls.families

    def search_box(self, instance: PlantInstance) -> tuple[np.ndarray, np.ndarray] | None:
        """The box this tuner searches on ``instance`` for its own family; None means the family's default box."""
        return None

    @abstractmethod
    def tune(self, problem: Problem, rng: np.random.Generator) -> TuneResult:
        """Search ``problem`` (calling ``problem.evaluate``) and return ``problem.result(...)``."""

    @classmethod  # noqa: B027 - an optional hook: doing nothing is its default
    def warm(cls, instance: PlantInstance) -> None:
        """Optional hook: fill caches for ``instance``, called once per plant in the process that runs the cases."""

    def __repr__(self) -> str:
        params = type(self).init_parameters()
        changed = [
            f"{k}={v!r}"
            for k, v in self.get_params().items()
            if params[k].default is inspect.Parameter.empty or params[k].default != v
        ]
        return f"{type(self).__name__}({', '.join(changed)})"

    @classmethod
    def describe(cls) -> str:
        """One line: the first line of the class docstring."""
        return first_line(cls.__doc__)


def first_line(doc: str | None) -> str:
    """The first non-empty line of a docstring ('' if none)."""
    for line in (doc or "").strip().splitlines():
        if line.strip():
            return line.strip()
    return ""
