"""Experiment configuration: a TOML file validated in full before any work starts.

Example::

    name = "paper"
    plants = ["stepper", "ah-fotd:T=1"]
    objectives = ["itse"]
    seeds = 20
    budget = 400

    [[tuners]]
    name = "pso"
    params = { n_particles = 20 }

    [[tuners]]
    name = "hand-pi"

    [constraints]          # metric -> bound, in its natural direction (bench.tuning.constraints)
    Ms = 1.4

A tuner may also be given by its name alone: ``tuners = ["pso", "hand-pi"]``.
Unknown keys, wrong types and out-of-range values are one-line errors naming the
field (:class:`~bench.model.errors.UsageError`). Types are strict: ``seeds = "10"``,
``seeds = true`` or ``perturbed = "yes"`` are refused, not converted (an integer
stands for a float, as in box corners). ``plant_constraints = true`` adds each
plant's default constraint set (``Plant.default_constraints``; a ``[constraints]``
entry on the same metric wins), and ``robust = { samples = 8, aggregate = "mean" }``
makes the cost robust (:mod:`bench.tuning.robust`). ``controllers = ["pi", "pidf"]`` makes the
controller family an axis: every tuner tunes every listed family (``not-applicable`` where it
cannot, :meth:`~bench.model.contracts.Tuner.tunes`); left out, each tuner tunes its own. Counts are bounded (:mod:`bench.model.sizes`),
and the run's size is estimated against the memory limit when it is resolved.
"""

from __future__ import annotations

import math
import tomllib
from importlib import resources
from pathlib import Path
from typing import Annotated, Any, Literal

import tomli_w
from pydantic import (
    AfterValidator,
    BaseModel,
    ConfigDict,
    Field,
    StrictBool,
    StrictFloat,
    StrictInt,
    StrictStr,
    ValidationError,
    field_validator,
)

from bench.model.errors import UsageError, shown, shown_path
from bench.model.sizes import DEFAULT_BUDGET, MAX_BUDGET, MAX_ROBUSTNESS_SAMPLES, MAX_SEEDS, check_run

DEFAULT_EXPERIMENT = "default_experiment.toml"
# the experiments shipped with the package are ``NAME_experiment.toml`` here; ``tunebench run NAME`` runs one
SHIPPED_SUFFIX = "_experiment.toml"
MAX_FIRST_SEED = 10**9
# default case_timeout: a fixed allowance (process start, kernel loading) plus a generous time per evaluation
CASE_TIMEOUT_BASE_S = 60.0
MAX_CASE_TIMEOUT = 1e6  # seconds (11.6 days): beyond it the operating system's timers overflow
CASE_TIMEOUT_PER_EVAL_S = 0.25


def default_case_timeout(budget: int, robustness_samples: int = 0) -> float:
    """Seconds a case may take before it is stopped: 60 s plus 0.25 s per evaluation (budget and robustness
    samples), at most :data:`MAX_CASE_TIMEOUT` (the value a run folder's config may hold, so it resumes)."""
    return min(CASE_TIMEOUT_BASE_S + CASE_TIMEOUT_PER_EVAL_S * (budget + robustness_samples), MAX_CASE_TIMEOUT)


FIGURE_FORMATS = ("png", "pdf", "svg")
SCALAR_OBJECTIVES = ("ise", "iae", "itae", "itse")


def objective_entry(value: str | list[str]) -> str | list[str]:
    """A scalar objective's name, or a study's criteria in their canonical spelling; else ValueError."""
    if isinstance(value, str):
        if value not in SCALAR_OBJECTIVES:
            raise ValueError(f"unknown objective {shown(value)}; valid: {', '.join(SCALAR_OBJECTIVES)}, or a list of criteria")
        return value
    from bench.experiment.tradeoff import canonical_criteria

    try:
        return canonical_criteria(value)
    except UsageError as exc:
        raise ValueError(str(exc)) from None


class TunerEntry(BaseModel):
    """One tuner of an experiment: its registry name and hyper-parameters."""

    model_config = ConfigDict(extra="forbid", frozen=True)
    name: StrictStr = Field(min_length=1)
    params: dict[str, Any] = Field(default_factory=dict)

    @field_validator("params")
    @classmethod
    def _finite(cls, value: dict[str, Any]) -> dict[str, Any]:
        # a NaN would pass a type check, fail inside the tuner and could not be written to config.toml
        for key, v in value.items():
            for item in v if isinstance(v, (list, tuple)) else [v]:
                if isinstance(item, float) and not math.isfinite(item):
                    raise ValueError(f"parameter {key} must be finite, got {v!r}")
        return value


class RobustEntry(BaseModel):
    """The robust cost of an experiment: K perturbed instances per case and their aggregate."""

    model_config = ConfigDict(extra="forbid", frozen=True)
    samples: StrictInt = Field(gt=0, le=MAX_ROBUSTNESS_SAMPLES)
    aggregate: StrictStr = "mean"

    @field_validator("aggregate")
    @classmethod
    def _known_aggregate(cls, value: str) -> str:
        from bench.tuning.robust import Robust

        try:
            Robust(1, value)
        except UsageError as exc:
            raise ValueError(str(exc)) from None
        return value


# fields that, at their defaults, are left out of the experiment's digest (run folders made before they existed)
DIGEST_OPTIONAL = {"constraints": {}, "plant_constraints": False, "robust": None, "first_seed": 0, "controllers": None}


class Experiment(BaseModel):
    """Everything that defines a benchmark run; ``config.toml`` of a run folder holds it resolved."""

    model_config = ConfigDict(extra="forbid")

    name: StrictStr = Field(default="default", pattern=r"^[A-Za-z0-9_.-]+$")
    tuners: list[TunerEntry] = Field(
        default_factory=list, description="left out: every registered tuner made for scalar problems"
    )
    plants: list[StrictStr] = Field(default_factory=list, description="spec strings; left out: the built-in suite")
    objectives: list[Annotated[StrictStr | list[StrictStr], AfterValidator(objective_entry)]] = Field(
        default=["itse"], min_length=1, description="scalar objectives, or lists of criteria (one multi-objective study each)"
    )
    controllers: list[StrictStr] | None = Field(
        default=None, description="controller families every tuner tunes; left out: each tuner its own"
    )
    scenario: Literal["servo", "load"] = "servo"
    seeds: StrictInt = Field(default=20, gt=0, le=MAX_SEEDS)
    first_seed: StrictInt = Field(default=0, ge=0, le=MAX_FIRST_SEED,
                                  description="the seeds are first_seed .. first_seed + seeds - 1 (a run may hold a slice of them)")  # fmt: skip
    budget: StrictInt = Field(default=DEFAULT_BUDGET, gt=0, le=MAX_BUDGET)
    root_seed: StrictInt = Field(default=0, ge=0, lt=2**128)  # a SeedSequence's entropy is 128 bits
    n_jobs: StrictInt = Field(default=2, gt=0)
    perturbed: StrictBool = Field(
        default=True, description="a seed is a plant instance: tune each seed on its own perturbed plant"
    )
    rope: StrictFloat = Field(
        default=0.01, gt=0.0, lt=1.0, description="region of practical equivalence on the relative cost difference"
    )
    robustness_samples: StrictInt = Field(default=0, ge=0, le=MAX_ROBUSTNESS_SAMPLES,
                                          description="re-evaluate each tuned controller on M perturbed instances")  # fmt: skip
    case_timeout: float | None = Field(default=None, gt=0, le=MAX_CASE_TIMEOUT, allow_inf_nan=False,
                                       description="seconds a case may take; default from the budget")  # fmt: skip
    constraints: dict[str, StrictFloat] = Field(
        default_factory=dict, description="metric -> bound on every plant (bench.tuning.constraints)"
    )
    plant_constraints: StrictBool = Field(default=False, description="add each plant's default constraint set")
    robust: RobustEntry | None = Field(default=None, description="aggregate cost and constraints over K perturbed instances")
    boxes: dict[str, tuple[tuple[StrictFloat, StrictFloat], tuple[StrictFloat, StrictFloat]]] = Field(
        default_factory=dict, description="plant spec -> PI search box [[kp_lo, ki_lo], [kp_hi, ki_hi]]"
    )
    # an output setting, not part of what the experiment asks for: left out of model_dump, so of the run
    # folder's digest and of the resume comparison; to_toml writes it
    figure_formats: list[StrictStr] = Field(default_factory=lambda: ["png"], min_length=1, exclude=True,
                                            description="file formats of every report figure, among png, pdf, svg")  # fmt: skip

    @field_validator("tuners", "plants", "controllers", mode="before")
    @classmethod
    def _not_empty(cls, value):
        if isinstance(value, list) and not value:
            raise ValueError("an empty list; leave the key out for the default")
        return value

    @field_validator("case_timeout", mode="before")
    @classmethod
    def _timeout_is_a_number(cls, value):
        if isinstance(value, (str, bool)):
            raise ValueError(f"must be a number of seconds, got {shown(value)}")
        return value

    @field_validator("tuners", mode="before")
    @classmethod
    def _names_to_entries(cls, value):
        if isinstance(value, list):
            return [{"name": v} if isinstance(v, str) else v for v in value]
        return value

    @field_validator("objectives")
    @classmethod
    def _each_objective_once(cls, value):
        from bench.experiment.tradeoff import is_study, objective_names

        names = objective_names(value)
        twice = sorted({v for v in names if names.count(v) > 1})
        if twice:
            raise ValueError(f"objective {twice[0]!r} is listed twice")
        # a study is its set of criteria: the same ones in another order are the same trade-off
        first: dict[frozenset, str] = {}
        for name in filter(is_study, names):
            criteria = frozenset(name.split(","))
            if criteria in first:
                raise ValueError(f"study {name!r} is listed twice (as {first[criteria]!r})")
            first[criteria] = name
        return value

    @property
    def objective_names(self) -> list[str]:
        """The ``objective`` of the cases of each entry of ``objectives`` (a study's: its criteria, comma-joined)."""
        from bench.experiment.tradeoff import objective_names

        return objective_names(self.objectives)

    @field_validator("controllers")
    @classmethod
    def _known_families_once(cls, value):
        from bench.model.controllers import family

        for name in value or ():
            family(name)  # a ValueError listing the valid ones
        twice = sorted({v for v in value or () if value.count(v) > 1})
        if twice:
            raise ValueError(f"controller {twice[0]!r} is listed twice")
        return value

    @field_validator("constraints")
    @classmethod
    def _valid_constraints(cls, value):
        from bench.tuning.constraints import constraint_set

        try:
            constraint_set(value)
        except UsageError as exc:
            raise ValueError(str(exc)) from None
        return value

    @field_validator("figure_formats")
    @classmethod
    def _known_formats_once(cls, value):
        return check_figure_formats(value)

    def resolved(self) -> Experiment:
        """A copy with the defaults made explicit (every tuner, the built-in suite), names checked."""
        from bench.model import registry
        from bench.experiment.suite import DEFAULT_SUITE, canonical_specs

        tuners = self.tuners or [TunerEntry(name=n) for n, cls in registry.tuners().items() if cls.scalar]
        plants = canonical_specs(self.plants or DEFAULT_SUITE)
        for entry in tuners:
            registry.make_tuner(entry.name, **entry.params)
        if len({e.name for e in tuners}) != len(tuners):
            raise UsageError("config field 'tuners': a tuner is listed twice")
        if len(set(plants)) != len(plants):
            twice = next(p for p in plants if plants.count(p) > 1)
            raise UsageError(f"config field 'plants': plant {twice!r} is listed twice")
        boxes = {}
        for spec, (lo, hi) in self.boxes.items():
            plant = registry.make_plant(spec)
            if plant.spec not in plants:
                raise UsageError(f"config field {shown(f'boxes.{spec}')}: that plant is not in the experiment")
            if plant.spec in boxes:
                raise UsageError(f"config field {shown(f'boxes.{spec}')}: plant {plant.spec!r} has a box already")
            try:
                plant.instance().with_bounds(lo, hi)
            except ValueError as exc:
                raise UsageError(f"config field {shown(f'boxes.{spec}')}: {exc}") from None
            boxes[plant.spec] = (lo, hi)
        from bench.tuning.constraints import FREQUENCY_PEAKS, check_each_applicable, frequency_model
        from bench.tuning.criteria import parse_criteria

        # a study with a peak sensitivity among its criteria needs each plant's LTI model, as a frequency constraint does
        peaks = next((e for e in self.objectives if not isinstance(e, str)
                      and any(c.metric in FREQUENCY_PEAKS for c in parse_criteria(e))), None)  # fmt: skip
        for spec in dict.fromkeys(plants):
            try:
                constraints = self.constraints_for(spec)
            except UsageError:
                raise
            except Exception:  # noqa: BLE001 - the plugin's default set raised: each of its cases records it as an error row
                continue
            if not constraints and peaks is None:
                continue
            try:
                inst = self.instance(spec)
            except Exception:  # noqa: BLE001 - the plant plugin's own fault: each of its cases records it as an error row
                continue
            if peaks is not None:
                try:
                    frequency_model(inst)
                except UsageError as exc:
                    raise UsageError(
                        f"config field 'objectives' (or --objectives) {','.join(peaks)} on plant {spec}: {exc}"
                    ) from None
                except Exception:  # noqa: BLE001 - the plugin's linearised() failed: its cases record it as error rows
                    pass
            try:
                check_each_applicable(constraints, inst, self.scenario, spec, self.constraint_origin)
            except UsageError:
                raise
            except Exception:  # noqa: BLE001 - the plugin's linearised() failed: its cases record it as error rows
                pass
        n_families = len(self.controllers) if self.controllers else 1
        check_run(len(tuners) * len(dict.fromkeys(plants)) * len(self.objectives) * n_families * self.seeds, self.budget,
                  self.robust_samples)  # fmt: skip
        timeout = self.case_timeout or default_case_timeout(self.budget * self.robust_samples, self.robustness_samples)
        return self.model_copy(update={"tuners": tuners, "plants": list(dict.fromkeys(plants)), "boxes": boxes,
                                       "case_timeout": timeout})  # fmt: skip

    def seed_numbers(self) -> range:
        """The seeds of the experiment's cases."""
        return range(self.first_seed, self.first_seed + self.seeds)

    @property
    def robust_samples(self) -> int:
        """K, the instances each candidate is simulated on (1 without a robust cost)."""
        return 1 if self.robust is None else self.robust.samples

    def constraints_for(self, spec: str):
        """The constraints of plant ``spec``: its default set (with ``plant_constraints``) overridden by ``[constraints]``."""
        from bench.tuning.constraints import constraint_set, default_set, merged
        from bench.model.registry import make_plant

        return merged(default_set(make_plant(spec)) if self.plant_constraints else (), constraint_set(self.constraints))

    def constraint_origin(self, metric: str) -> str:
        """Where the constraint on ``metric`` comes from, as an error message names it: the experiment's own
        ``constraints`` (a config or ``--constraint``), else the plant's default set."""
        if metric in self.constraints:
            return "config field 'constraints' (or --constraint)"
        return "config field 'plant_constraints' (or --plant-constraints: the plant's default set)"

    def robust_cost(self):
        """The :class:`~bench.tuning.robust.Robust` of the experiment, or None."""
        from bench.tuning.robust import Robust

        return None if self.robust is None else Robust(self.robust.samples, self.robust.aggregate)

    def instance(self, spec: str, rng=None):
        """The plant instance of ``spec`` in this experiment: perturbed by ``rng`` if given, with its box override."""
        from bench.model.registry import make_plant

        inst = make_plant(spec).instance(rng)
        return inst.with_bounds(*self.boxes[spec]) if spec in self.boxes else inst

    def block_instance(self, spec: str, seed: int):
        """The plant instance of block (``spec``, ``seed``): perturbed from the block's stream when the run is."""
        from bench.experiment import seeding

        return self.instance(spec, seeding.plant_rng(self.root_seed, seed, spec) if self.perturbed else None)

    def robust_instances(self, spec: str, seed: int) -> list | None:
        """The K instances of the robust cost of block (``spec``, ``seed``), from the block's own stream; None without one."""
        from bench.experiment import seeding
        from bench.model.registry import make_plant
        from bench.tuning.robust import draw_instances

        robust = self.robust_cost()
        if robust is None:
            return None
        return draw_instances(make_plant(spec), robust, seeding.robust_rng(self.root_seed, seed, spec), self.boxes.get(spec))

    def to_toml(self) -> str:
        """The experiment as TOML text that :func:`load_experiment` reads back unchanged."""
        return tomli_w.dumps(self.model_dump(mode="json", exclude_none=True) | {"figure_formats": self.figure_formats})


def check_figure_formats(value: list[str]) -> list[str]:
    """``value`` if it names each of ``FIGURE_FORMATS`` at most once (and at least one), else ValueError."""
    unknown = [v for v in value if v not in FIGURE_FORMATS]
    if unknown:
        raise ValueError(f"unknown figure format {shown(unknown[0])}; choose among {', '.join(FIGURE_FORMATS)}")
    twice = sorted({v for v in value if value.count(v) > 1})
    if twice:
        raise ValueError(f"figure format {twice[0]!r} is listed twice")
    return value


def one_line(exc: ValidationError) -> str:
    """The first validation error as ``config field 'a.b': message``."""
    err = exc.errors()[0]
    where = ".".join(str(p) for p in err["loc"]) or "(top level)"
    more = f" (+{len(exc.errors()) - 1} more)" if len(exc.errors()) > 1 else ""
    message = err["msg"].removeprefix("Value error, ")  # pydantic's prefix for a validator's own ValueError
    extra = ""
    if err["type"] not in ("extra_forbidden", "missing"):
        value = err["input"]
        # a validator's message may quote a text, or a list's wrong text; a number's digits may be any message's
        if isinstance(value, str):
            texts = [value]
        elif isinstance(value, list):
            texts = [v for v in value if isinstance(v, str)]
        else:
            texts = []
        if not any(shown(t) in message for t in texts):
            extra = f" (got {shown(value)})"
    if err["type"] == "model_type":  # pydantic names the model class ("a valid dictionary or instance of RobustEntry")
        message = "Input should be a tuner name or a table" if err["loc"][0] == "tuners" else "Input should be a table"
    return f"config field {shown(where)}: {message}{extra}{more}"  # an unknown key may be thousands of characters


def parse_experiment(data: dict[str, Any]) -> Experiment:
    """Validate a dict (from TOML or flags) into an Experiment, with one-line errors."""
    try:
        return Experiment.model_validate(data)
    except ValidationError as exc:
        raise UsageError(one_line(exc)) from None


def read_toml(path: str | Path) -> dict[str, Any]:
    """A TOML file as a dict; a missing or malformed file is a one-line error (with line and column)."""
    path = Path(path)
    try:
        text = path.read_text()
    except FileNotFoundError:
        raise UsageError(f"config file not found: {shown_path(path)}") from None
    except OSError as exc:  # its text names the path again
        raise UsageError(f"cannot read config file {shown_path(path)}: {exc.strerror or type(exc).__name__}") from None
    except UnicodeDecodeError as exc:
        raise UsageError(f"cannot read config file {shown_path(path)}: {exc}") from None
    return parse_toml(text, path)


def parse_toml(text: str, path: str | Path) -> dict[str, Any]:
    """The TOML ``text`` of the file ``path`` as a dict; malformed TOML is a one-line error.

    Besides tomllib's own errors, an integer of more than Python's 4,300 digits
    (a ValueError) and nesting deeper than the interpreter's recursion limit
    are malformed input too.
    """
    try:
        return tomllib.loads(text)
    except ValueError as exc:  # tomllib.TOMLDecodeError is one
        raise UsageError(f"malformed TOML in {shown_path(path)}: {exc}") from None
    except RecursionError:
        raise UsageError(f"malformed TOML in {shown_path(path)}: nested too deeply") from None


def default_experiment_data() -> dict[str, Any]:
    """The experiment ``make bench`` runs, shipped with the package."""
    return tomllib.loads(resources.files("bench.experiment").joinpath(DEFAULT_EXPERIMENT).read_text())


def shipped_experiments() -> list[str]:
    """The names of the experiments shipped with the package (``default``, ``pid``, ``unconstrained``, ...)."""
    files = resources.files("bench.experiment").iterdir()
    return sorted(f.name.removesuffix(SHIPPED_SUFFIX) for f in files if f.name.endswith(SHIPPED_SUFFIX))


def experiment_data(config: str | Path) -> dict[str, Any]:
    """The experiment in the TOML file ``config``, or the shipped experiment of that name when no such file exists.

    Examples
    --------
    >>> experiment_data("pid")["controllers"]
    ['pi', 'pidf', 'pid2']
    """
    path, shipped = Path(config), shipped_experiments()
    if not path.exists() and str(config) in shipped:
        return tomllib.loads(resources.files("bench.experiment").joinpath(f"{config}{SHIPPED_SUFFIX}").read_text())
    if not path.exists():
        raise UsageError(f"config file not found: {shown_path(path)}; or name a shipped experiment: {', '.join(shipped)}")
    return read_toml(path)
