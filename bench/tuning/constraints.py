"""Constraints on a closed loop: a metric, its direction and a bound, and their normalised violations.

A constraint is written ``METRIC<=BOUND`` or ``METRIC>=BOUND`` (``--constraint
"Ms<=1.4"``) or, in a config's ``[constraints]`` table, ``METRIC = BOUND`` in the
metric's natural direction. The metrics (:data:`METRICS`):

=================  =====  ==========================================================
metric             bound  meaning
=================  =====  ==========================================================
Ms                 upper  max |S|, S = 1/(1 + L): robustness (bound >= 1)
Mt                 upper  max |T|, T = L/(1 + L) (bound >= 1: |T(0)| = 1 with integral action)
Mks                upper  max |C S|: measurement noise to control signal
gain_margin        lower  a factor, python-control's convention (bound > 0)
phase_margin_deg   lower  degrees (bound in (0, 180))
peak_u             upper  max |u| over the run
overshoot_pct      upper  100 max(0, y_max - r)/|r| on the servo step
undershoot_pct     upper  100 max(0, -y_min)/|r| on the servo step
=================  =====  ==========================================================

The frequency metrics use the loop ``L(jw) = C(jw) G(jw) e^(-jw delay)``, the
delay exact (:mod:`bench.loop.sensitivity`, :mod:`bench.loop.margins`), and the
candidate's feedback ``C(s) = kp + ki/s + kd s/(tf s + 1)`` (:func:`linear_rows`):
a PI's, a ``pidf``'s, a ``pid2``'s without its setpoint weights. A plant without an
LTI model is refused, unless its nonlinear model offers a linearisation (a
``linearised()`` method giving ``(A, B, C)``: the grinding servo's contact-mode
model, from the current command to the measured force). A gain-scheduled PI is
judged by its linearisation at the settled point ``e = ec = 0``: the base gains
times the tables' multipliers there, divided by 3.

The time metrics come from the running maxima every engine path keeps
(``Simulation.peak_u``, ``y_max``, ``y_min``): no trajectory is stored.

The normalised violation of ``g <= b`` is ``max(0, (g - b)/|b|)``, of ``g >= b``
``max(0, (b - g)/|b|)``, up to :data:`VIOLATION_CEILING` for a finite ``g``; a
value that cannot be computed (NaN) or is infinite on the wrong side of its
bound (the Ms of an unstable loop) violates by ``inf``, and one infinite on the
right side (the gain margin of a loop whose phase never reaches -180 degrees)
by 0. A candidate is feasible when every violation is 0.
"""

from __future__ import annotations

import math
import re
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from bench.model.contracts import LTIInstance, PlantInstance, Range
from bench.model.errors import NotRepresentable, PluginError, UsageError, shown
from bench.model.spec import read_number

# a constraint whose value lies within this fraction of its bound counts as active at a solution
ACTIVE_TOLERANCE = 0.01
# a finite value's normalised violation counts up to this (a bound such as peak_u <= 1e-290 would overflow the
# Deb scalar of every stable candidate to inf, the unstable ones' score); only candidates violating by more than
# 1e100 times their bound lose their order among themselves
VIOLATION_CEILING = 1e100


@dataclass(frozen=True)
class Metric:
    """A constrainable quantity: its name, whether its bound is an upper one, its domain and its valid bounds."""

    name: str
    upper: bool
    domain: str  # "frequency" or "time"
    bounds: Range
    meaning: str

    @property
    def operator(self) -> str:
        """``<=`` for an upper bound, ``>=`` for a lower one."""
        return "<=" if self.upper else ">="


METRICS: dict[str, Metric] = {m.name: m for m in (
    Metric("Ms", True, "frequency", Range(float, 1.0), "max |S| (|S| -> 1 at high frequency, so Ms >= 1)"),
    Metric("Mt", True, "frequency", Range(float, 1.0), "max |T| (|T(0)| = 1 with integral action, so Mt >= 1)"),
    Metric("Mks", True, "frequency", Range(float, 0.0, lo_open=True), "max |C S|, noise to control"),
    Metric("gain_margin", False, "frequency", Range(float, 0.0, lo_open=True), "gain margin, a factor"),
    Metric("phase_margin_deg", False, "frequency", Range(float, 0.0, 180.0, lo_open=True, hi_open=True), "phase margin in degrees"),
    Metric("peak_u", True, "time", Range(float, 0.0, lo_open=True), "max |u| over the run"),
    Metric("overshoot_pct", True, "time", Range(float, 0.0, lo_open=True), "overshoot of the servo step, %"),
    Metric("undershoot_pct", True, "time", Range(float, 0.0, lo_open=True), "undershoot of the servo step, %"),
)}  # fmt: skip
FREQUENCY_PEAKS = ("Ms", "Mt", "Mks")
MARGIN_METRICS = ("gain_margin", "phase_margin_deg")
SERVO_ONLY = ("overshoot_pct", "undershoot_pct")


@dataclass(frozen=True)
class Constraint:
    """``metric <= bound`` (an upper-bound metric) or ``metric >= bound`` (a lower-bound one)."""

    metric: str
    bound: float

    def __post_init__(self) -> None:
        check_bound(self.metric, self.bound)
        object.__setattr__(self, "bound", float(self.bound))  # a numpy bound too is labelled and stored as a float

    @property
    def upper(self) -> bool:
        """True for ``<=``."""
        return METRICS[self.metric].upper

    def __str__(self) -> str:
        short = f"{self.bound:.15g}"  # "2", not "2.0"; where 15 digits lose some, every digit (it reads back the same)
        return f"{self.metric}{METRICS[self.metric].operator}{short if float(short) == self.bound else repr(self.bound)}"

    def excess(self, values) -> np.ndarray:
        """How far each value lies beyond the bound (negative where it holds), in the metric's units."""
        g = np.asarray(values, dtype=float)
        return (g - self.bound) if self.upper else (self.bound - g)

    def violation(self, values) -> np.ndarray:
        """Normalised violation of each value (0 where it holds, ``inf`` where the value is NaN or infinite on the
        wrong side of the bound; a finite value counts up to :data:`VIOLATION_CEILING`)."""
        excess = self.excess(values)
        with np.errstate(invalid="ignore", over="ignore"):  # a bound such as 1e-320 overflows the quotient: capped
            v = np.maximum(excess, 0.0) / abs(self.bound)
        v = np.where(np.isfinite(excess), np.minimum(v, VIOLATION_CEILING), v)
        return np.where(np.isnan(excess), np.inf, v)

    def active(self, value: float) -> bool:
        """True when ``value`` holds and lies within :data:`ACTIVE_TOLERANCE` of the bound (relative); a value
        beyond the bound, however close, is a violation and not active."""
        excess = float(self.excess(value))
        return math.isfinite(value) and -ACTIVE_TOLERANCE * abs(self.bound) <= excess <= 0.0


def check_bound(metric: str, bound) -> None:
    """A one-line UsageError for an unknown metric or a bound it cannot take."""
    if metric not in METRICS:
        raise UsageError(f"unknown constraint metric {shown(metric)}; valid: {', '.join(METRICS)}")
    m = METRICS[metric]
    if isinstance(bound, bool) or not isinstance(bound, (int, float, np.integer, np.floating)):
        raise UsageError(f"constraint {metric}: the bound must be a number, got {bound!r}")
    problem = m.bounds.problem(float(bound))
    if problem:
        raise UsageError(f"constraint {metric}{m.operator}{bound!r}: the bound {problem} ({m.meaning})")


CONSTRAINT_SYNTAX = re.compile(r"^\s*([A-Za-z_][A-Za-z0-9_]*)\s*(<=|>=|<|>|=)\s*(.*?)\s*$")


def parse_constraint(text: str) -> Constraint:
    """``"Ms<=1.4"`` as a :class:`Constraint` (a one-line UsageError for anything else).

    Examples
    --------
    >>> str(parse_constraint("phase_margin_deg >= 45"))
    'phase_margin_deg>=45'
    """
    match = CONSTRAINT_SYNTAX.match(text)
    if not match:
        raise UsageError(f"malformed constraint {shown(text)}; expected METRIC<=BOUND or METRIC>=BOUND, e.g. 'Ms<=1.4'")
    name, op, number = match.groups()
    if name not in METRICS:
        raise UsageError(f"unknown constraint metric {shown(name)} in {shown(text)}; valid: {', '.join(METRICS)}")
    m = METRICS[name]
    if op == "=":  # "==", "=" or a reversed "=>": no equality constraints
        written = "=" + number[0] if number[:1] in ("<", ">", "=") else "="
        raise UsageError(f"constraint {shown(text)}: {written!r} is not a comparison a constraint takes; write "
                         f"{name}{m.operator}BOUND")  # fmt: skip
    if op == m.operator[0]:  # "<" for "<=": the direction is right, the strict comparison is not kept
        raise UsageError(f"constraint {shown(text)}: a bound is not strict, write {name}{m.operator}BOUND")
    if op != m.operator:
        raise UsageError(f"constraint {shown(text)}: {name} takes {'an upper' if m.upper else 'a lower'} bound, "
                         f"write {name}{m.operator}BOUND")  # fmt: skip
    try:
        bound = read_number(number)
    except ValueError:
        several = " (one constraint per --constraint, or one line per metric in [constraints])" if "," in number else ""
        raise UsageError(f"constraint {shown(text)}: the bound {shown(number)} is not a number{several}") from None
    if not math.isfinite(bound):
        raise UsageError(f"constraint {shown(text)}: the bound must be finite")
    return Constraint(name, bound)


def constraint_set(items: Iterable[Constraint | str] | Mapping[str, float] = ()) -> tuple[Constraint, ...]:
    """Constraints from texts, Constraint objects or a ``metric -> bound`` table; a metric given twice is an error."""
    if isinstance(items, str):  # it would be read letter by letter
        raise UsageError(f"constraints are a metric -> bound table or a list of texts, got the text {items!r}")
    if isinstance(items, Mapping):
        items = [Constraint(_known(k), v) for k, v in items.items()]
    out = [item if isinstance(item, Constraint) else parse_constraint(item) for item in items]
    names = [c.metric for c in out]
    twice = next((n for n in names if names.count(n) > 1), None)
    if twice:
        raise UsageError(f"a constraint on {twice} is given twice")
    return tuple(out)


def _known(metric: str) -> str:
    if metric not in METRICS:
        raise UsageError(f"unknown constraint metric {shown(metric)}; valid: {', '.join(METRICS)}")
    return metric


def merged(base: Iterable[Constraint], override: Iterable[Constraint]) -> tuple[Constraint, ...]:
    """``base`` (e.g. a plant's default set) with the constraints of ``override`` replacing those on the same metric."""
    return tuple(({c.metric: c for c in base} | {c.metric: c for c in override}).values())


def default_set(plant) -> tuple[Constraint, ...]:
    """The plant's default constraint set (``Plant.default_constraints``); a set that does not parse is a PluginError
    naming the plant: the plugin's fault, not the user's (a run records its cases as error rows)."""
    table = plant.default_constraints
    try:
        return constraint_set(table)
    except (UsageError, TypeError, ValueError, AttributeError) as exc:
        raise PluginError(f"plant {plant.spec!r}: its default_constraints {table!r}: {exc}") from None


def describe(constraints: Iterable[Constraint]) -> str:
    """``"Ms<=1.4, peak_u<=2"`` (empty for none)."""
    return ", ".join(str(c) for c in constraints)


# --------------------------------------------------------------------------- where they apply


def frequency_model(inst: PlantInstance) -> LTIInstance:
    """The LTI model the frequency metrics use: the instance itself, or its nonlinear model's linearisation.

    A one-line UsageError when there is neither; a PluginError when the
    linearisation is not a valid model (the plugin's fault, not the user's).
    """
    if isinstance(inst, LTIInstance):
        return inst
    linearised = getattr(getattr(inst, "model", None), "linearised", None)
    if linearised is None:
        raise UsageError(f"plant {inst.spec} has no LTI model and no linearisation: frequency metrics "
                         f"({', '.join(FREQUENCY_PEAKS + MARGIN_METRICS)}) cannot be evaluated on it")  # fmt: skip
    A, B, C = linearised()
    try:
        return LTIInstance(spec=f"{inst.spec} (linearised)", A=A, B=B, C=C, horizon=inst.horizon, dt=inst.dt,
                           bounds=inst.bounds, hand_gains=inst.hand_gains, time_scale=inst.time_scale)  # fmt: skip
    except ValueError as exc:  # UsageError among them: the matrices are the plugin's, not the user's input
        raise PluginError(f"plant {inst.spec}: its model's linearised() is not a valid LTI model: {exc}") from None


def check_applicable(constraints: Iterable[Constraint], inst: PlantInstance, scenario: str) -> None:
    """A one-line UsageError when a constraint cannot be evaluated on ``inst`` in ``scenario``."""
    constraints = tuple(constraints)
    if any(METRICS[c.metric].domain == "frequency" for c in constraints):
        frequency_model(inst)
    servo_only = [c.metric for c in constraints if c.metric in SERVO_ONLY]
    if servo_only and scenario != "servo":
        raise UsageError(f"constraint {servo_only[0]} is defined on the servo step; the {scenario} scenario has none")


def check_each_applicable(constraints: Iterable[Constraint], inst: PlantInstance, scenario: str, plant: str,
                          origin: Callable[[str], str]) -> None:  # fmt: skip
    """:func:`check_applicable` one constraint at a time, so that the UsageError names where the failing one was set:
    ``origin(metric)`` (a config field, a flag, the plant's default set), on ``plant``."""
    for constraint in constraints:
        try:
            check_applicable((constraint,), inst, scenario)
        except UsageError as exc:
            raise UsageError(f"{origin(constraint.metric)} on plant {plant}: {exc}") from None


# --------------------------------------------------------------------------- values


def linear_pi(X: np.ndarray, controller: str, schedule) -> np.ndarray:
    """``(kp, ki)`` of each candidate's PI linearisation at ``e = ec = 0`` (a fixed PI: its own gains)."""
    X = np.atleast_2d(np.asarray(X, dtype=float))
    if controller == "pi":
        return X[:, :2]
    from bench.simulation.engine import bilinear_pair, schedule_arrays

    if schedule is None:
        from bench.loop.fuzzy import paper_schedule

        schedule = paper_schedule()
    _, (e0, de, c0, dc), Tp, Ti = schedule_arrays(schedule)
    mp, mi = bilinear_pair(Tp, Ti, e0, de, c0, dc, 0.0, 0.0)
    return X[:, :2] * np.array([mp, mi]) / 3.0


def linear_rows(X: np.ndarray, controller: str, schedule) -> np.ndarray:
    """``(kp, ki, kd, tf)`` feedback rows of each candidate's linear controller.

    A fixed family's own (:func:`bench.loop.sensitivity.feedback_rows`: a PI with
    ``kd = tf = 0``, a ``pid2`` without ``b, c``), a scheduled PI's linearisation
    at rest (:func:`linear_pi`, ``kd = tf = 0``).
    """
    from bench.loop.sensitivity import FIXED_FAMILIES, feedback_rows

    if controller in FIXED_FAMILIES:
        return feedback_rows(X, controller)
    return feedback_rows(linear_pi(X, controller, schedule))


def frequency_values(model: LTIInstance, P: np.ndarray, names: Iterable[str], kind: str = "pi", stable=None,
                     rows=None) -> dict[str, np.ndarray]:  # fmt: skip
    """The frequency metrics ``names`` of the feedback rows ``P`` on the LTI ``model`` (``inf`` peaks where unstable).

    ``P``: :func:`linear_rows` of candidates of the family ``kind``, whose
    simulation path judges their stability (:func:`bench.loop.sensitivity.is_stable`)
    unless ``stable`` gives that verdict. A loop that is unstable on ``model``
    has no margins (NaN), as in :func:`bench.loop.margins.margin_record`, even
    where a nonlinear plant's simulation stays bounded. ``rows``: a mask of the
    candidates whose margins are wanted (the others get NaN: a candidate that
    is infeasible anyway need not pay for them).
    """
    return frequency_values_each([model], P, names, kind, stable=[stable], rows=[rows])[0]


def frequency_values_each(models: Sequence[LTIInstance], P: np.ndarray, names: Iterable[str], kind: str = "pi",
                          stable=None, rows=None) -> list[dict[str, np.ndarray]]:  # fmt: skip
    """:func:`frequency_values` of the same rows ``P`` on each of ``models``, the peaks in one kernel call.

    ``stable`` and ``rows``: None, or one verdict (or None) and one mask (or None) per model.
    """
    from bench.loop.margins import margins
    from bench.loop.sensitivity import peaks_each, stability_verdict

    names, models = list(names), list(models)
    P = np.atleast_2d(np.asarray(P, dtype=float))
    stable = [None] * len(models) if stable is None else list(stable)
    rows = [None] * len(models) if rows is None else list(rows)
    if not len(stable) == len(rows) == len(models):
        raise ValueError(f"{len(stable)} stability verdicts and {len(rows)} masks for {len(models)} models")
    if any(mask is not None and np.shape(mask) != (len(P),) for mask in rows):
        raise ValueError(f"a mask of the rows whose margins are wanted has one entry per row ({len(P)})")
    verdicts = [stability_verdict(m, P, kind, v) for m, v in zip(models, stable)]
    wanted_peaks = [n for n in names if n in FREQUENCY_PEAKS]
    out = peaks_each(models, P, kind, stable=verdicts, names=wanted_peaks) if wanted_peaks else [{} for _ in models]
    wanted = [n for n in names if n in MARGIN_METRICS]
    if wanted:
        for model, stable_rows, mask, found in zip(models, verdicts, rows, out):
            values = {n: np.full(len(P), np.nan) for n in wanted}
            for i, row in enumerate(P):
                if stable_rows[i] and (mask is None or mask[i]):
                    try:
                        record = margins(model, *(float(v) for v in row), with_ms=False)
                    except NotRepresentable:
                        continue
                    for n in wanted:
                        values[n][i] = record[n]
            found.update(values)
    return out


def time_values(sim, names: Iterable[str]) -> dict[str, np.ndarray]:
    """The time metrics ``names`` of a simulation, from its running maxima; unstable candidates get ``inf``."""
    names = list(names)
    if any(getattr(sim, k, None) is None for k in ("peak_u", "y_max", "y_min")):
        raise ValueError("the simulation has no running maxima")
    maxima = {k: np.asarray(getattr(sim, k), dtype=float) for k in ("peak_u", "y_max", "y_min")}
    r = sim.r
    out = {}
    for name in names:
        if name == "peak_u":
            v = maxima["peak_u"]
        elif name == "overshoot_pct":
            v = 100.0 * np.maximum(0.0, maxima["y_max"] - r) / abs(r)
        elif name == "undershoot_pct":
            v = 100.0 * np.maximum(0.0, 0.0 - maxima["y_min"]) / abs(r)  # 0.0 - y, not -y: no "-0" for y_min = 0
        else:  # pragma: no cover - guarded by METRICS
            raise KeyError(name)
        out[name] = np.where(sim.stable, v, np.inf)
    return out
