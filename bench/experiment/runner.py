"""Run an experiment: every tuner x plant x objective x seed, in parallel through joblib.

Each case is one flat record (nevergrad's experiment style): its key, the
tuner's parameters, the tuned controller, every metric of it, the evaluations,
wall time, status and message. A tuner that raises becomes an ``error`` row,
never a lost run. Each finished case is written at once, atomically, to
``cases/`` in the run folder, so an interrupted run keeps what it finished and
``--resume`` runs only the missing cases; the final tables are assembled from
those files in the experiment's own order, so they do not depend on which
worker finished first.
"""

from __future__ import annotations

import contextlib
import functools
import hashlib
import json
import math
import os
import shlex
import sys
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from bench.model import atomic

from bench.experiment import provenance, run_folder, seeding
from bench.experiment.config import Experiment, default_case_timeout
from bench.tuning.constraints import describe
from bench.model.contracts import Controller
from bench.model.controllers import CONTROLLER_PARAMS
from bench.model.errors import NotRepresentable, RunAborted, UsageError, shown_path
from bench.tuning.run_tuner import traceback_tail
from bench.loop.margins import MARGINS, margin_record
from bench.loop.metrics import METRICS, evaluate_controller
from bench.tuning.problem import OBJECTIVES, Problem, problem_for
from bench.model.registry import lookup, make_plant, make_tuner
from bench.experiment.run_folder import CASES_DIR, QUARANTINE_DIR, load_case
from bench.tuning.run_tuner import failed, run_tuner
from bench.tuning.front import FrontResult, tune_front
from bench.experiment import tradeoff
from bench.experiment.tradeoff import is_study

# the key columns of every row; a case on a family other than its tuner's own adds its ``controller`` (Case.key)
KEY = ("tuner", "plant", "objective", "seed")
# a parameter within this fraction of the box width from a face counts as on the boundary
BOUNDARY_TOLERANCE = 1e-3
# columns that legitimately differ between two runs of the same experiment
TIMING_COLUMNS = ("wall_time_s", "sim_time_s")
# experiment fields that say how to run, not what: a resumed run may change them
EXECUTION_FIELDS = {"n_jobs", "case_timeout"}
# the table of a run's fronts (its multi-objective cases'): one row per (case, point)
FRONT_FILE = "front.parquet"
# the parameter columns of runs.parquet: the union of every controller family's, in order
CONTROLLER_COLUMNS = tuple(dict.fromkeys(p for params in CONTROLLER_PARAMS.values() for p in params))


@dataclass(frozen=True)
class Case:
    """The key of one benchmark case.

    ``controller`` is the family tuned when it is not the tuner's own; None, the
    tuner's own family, leaves the key (its file name, its random stream) what it
    was before the controller family became an axis.
    """

    tuner: str
    plant: str
    objective: str
    seed: int
    controller: str | None = None

    @property
    def key(self) -> dict:
        """The case's key as stored with its row: ``controller`` only for a family other than the tuner's own."""
        return {k: v for k, v in asdict(self).items() if not (k == "controller" and v is None)}

    @property
    def file_name(self) -> str:
        """A stable file name for the case's stored row (its history is the ``.npy`` of the same stem)."""
        text = json.dumps(self.key, sort_keys=True)
        return hashlib.sha1(text.encode()).hexdigest()[:16] + ".json"


def expected_row_values(exp: Experiment) -> dict:
    """The values every stored row of ``exp`` must hold (a hand-edited case that differs is quarantined), and whether
    its cost is robust (see :func:`bench.experiment.run_folder.row_problem`)."""
    return {"budget": exp.budget, "scenario": exp.scenario, "robust": exp.robust is not None}


def cases(exp: Experiment) -> list[Case]:
    """All cases of a resolved experiment, in the order of its tables (each tuner's families in the config's order)."""
    families = {entry.name: case_families(exp, entry.name) for entry in exp.tuners}
    return [
        Case(entry.name, plant, objective, seed, controller)
        for objective in exp.objective_names
        for plant in exp.plants
        for entry in exp.tuners
        for controller in families[entry.name]
        for seed in exp.seed_numbers()
    ]


def own_family(tuner: str) -> str:
    """The family ``tuner`` tunes when none is asked for (:attr:`~bench.model.contracts.Tuner.controller`)."""
    return lookup("tuner", tuner).controller


def case_families(exp: Experiment, tuner: str) -> list[str | None]:
    """The ``controller`` of each case of ``tuner`` on a block: None for its own family, else the family's name."""
    if exp.controllers is None:
        return [None]
    own = own_family(tuner)
    return [None if family == own else family for family in exp.controllers]


def untunable(tuner, family: str) -> str | None:
    """Why ``tuner`` (a Tuner or its class) cannot tune ``family``, or None when it can (:meth:`~bench.model.contracts.Tuner.tunes`)."""
    if tuner.tunes(family):
        return None
    return f"{tuner.name} tunes {', '.join(dict.fromkeys([tuner.controller, *(tuner.families or ())]))}, not {family}"


def _at_zero(values: np.ndarray, bounds) -> np.ndarray:
    """Which parameters lie (within tolerance) on a lower bound of 0: a term switched off."""
    lo, hi = bounds
    return (lo == 0.0) & (values <= lo + BOUNDARY_TOLERANCE * (hi - lo))


def on_boundary(values: np.ndarray, bounds) -> bool:
    """True when a parameter lies on (within tolerance of) a face of the box other than a lower bound of 0.

    A gain at a lower bound of 0 (``kp = 0``: no proportional action; ``kd = 0``:
    no derivative) is a controller without that term, a structure the search
    chose (:func:`zero_terms`), not an edge that a wider box would move.
    """
    lo, hi = bounds
    tol = BOUNDARY_TOLERANCE * (hi - lo)
    return bool(np.any((values <= lo + tol) & ~_at_zero(values, bounds)) or np.any(values >= hi - tol))


def zero_terms(values: np.ndarray, bounds, names) -> str:
    """The names of the parameters at a lower bound of 0 (within tolerance), comma-joined; "" for none."""
    return ",".join(name for name, zero in zip(names, _at_zero(values, bounds)) if zero)


def run_case(case: Case, exp: Experiment) -> tuple[dict, np.ndarray]:
    """Tune and assess one case; returns its record and best-so-far history. Never raises."""
    row = case_row(case, exp)
    try:
        plant = make_plant(case.plant)
        inst = exp.block_instance(case.plant, case.seed)
        tuner = make_tuner(case.tuner, **tuner_entry(case, exp).params)
        robust = exp.robust_cost()
        instances = exp.robust_instances(case.plant, case.seed)

        study = case.objective if is_study(case.objective) else None

        def new_problem(budget: int) -> Problem:
            return problem_for(tuner, inst, objective="itse" if study else case.objective, budget=budget,
                               scenario=exp.scenario, constraints=exp.constraints_for(case.plant), robust=robust,
                               instances=instances, controller=case.controller)  # fmt: skip

        if study:
            problem = tradeoff.study_problem(tuner, inst, study, budget=exp.budget, scenario=exp.scenario,
                                             constraints=exp.constraints_for(case.plant), robust=robust, instances=instances,
                                             controller=case.controller)  # fmt: skip
        else:
            problem = new_problem(exp.budget)
        box = problem.bounds  # the runner's own copy: the result is checked against it, not against the tuner's view
        reason = untunable(tuner, problem.controller)
        if reason is not None:  # the row a rule whose premise fails gives
            result = failed(problem, "not-applicable", reason)
        else:
            warm_kernels(inst, problem.controller, exp.scenario)  # keep numba's first-call loading out of the timing
            rng = seeding.tuner_rng(exp.root_seed, case.seed, case.plant, case.objective, case.tuner, case.controller)
            if study:
                scale = tradeoff.fixed_normalisation(inst, study, problem.controller, scenario=exp.scenario, robust=robust,
                                                     instances=instances, constraints=problem.constraints)  # fmt: skip
                result, front_columns = study_result(tune_front(tuner, problem, rng), problem, scale)
            else:
                result = run_tuner(tuner, problem, rng)
    except (Exception, SystemExit, KeyboardInterrupt) as exc:  # noqa: BLE001 - a case that cannot even be set up is an error row
        row.update(error_record(f"{type(exc).__name__}: {exc}", traceback_tail(exc), case.controller or ""))
        return row, np.empty(0)
    row.update(controller_record(result.controller, problem.controller))
    if result.controller is not None:
        try:
            metrics = evaluate_controller(inst, result.controller, scenario=exp.scenario) | margin_record(inst, result.controller)
            row.update(constraint_record(new_problem(1), result.controller))
        except NotRepresentable as exc:  # beyond double precision: neither stable nor unstable, an error row saying so
            metrics = dict.fromkeys(METRICS, math.inf) | {"stable": False} | dict.fromkeys(MARGINS)
            row.update(infeasible_record(problem))
            if result.status == "ok":  # a tuner's own error (its best candidate kept) says more than this one
                result.status, result.message = "error", str(exc)
        row["on_boundary"] = on_boundary(np.asarray(result.controller.values), box)
        row["zero_terms"] = zero_terms(np.asarray(result.controller.values), box, CONTROLLER_PARAMS[problem.controller])
        if study:
            row["robust_cost"] = None  # the judge's robust cost is that of a scalar objective; a study's cost is its front's
        if exp.robustness_samples and not study:
            row.update(robustness_record(plant, result.controller, exp, case))
    else:
        metrics = dict.fromkeys(METRICS, math.inf) | {"stable": False} | dict.fromkeys(MARGINS)
        row["on_boundary"], row["zero_terms"] = False, ""
        row.update(infeasible_record(problem))
    row.update(metrics)
    # the cost the tuners minimised: the block instance's objective, or with a robust cost the aggregate over the K
    row["cost"] = math.inf if study else metrics[case.objective.upper()] if robust is None else _robust_cost(row)
    if study and reason is None:
        row.update(front_columns)  # its cost: the front's
    row.update(n_evals=result.n_evals, wall_time_s=result.wall_time_s, sim_time_s=result.sim_time_s,
               status=result.status, message=result.message, traceback=result.traceback)  # fmt: skip
    return row, result.history


def _robust_cost(row: dict) -> float:
    """The robust cost of a row: its tuned controller's aggregate, ``inf`` without a controller."""
    value = row.get("robust_cost")
    return math.inf if value is None else float(value)


def study_result(found: FrontResult, problem: Problem, scale) -> tuple:
    """The result a row of a multi-objective case reports, and its study columns (:mod:`bench.experiment.tradeoff`).

    The controller is the front's knee point (the problem's best scalarised
    candidate when no point is feasible); the history is the anytime cost of
    the archive; the columns are ``hypervolume``, ``cost`` and ``front`` (the
    front as JSON text, which :func:`assemble` moves to ``front.parquet``).
    """
    result = found.result
    result.wall_time_s = sum(run.wall_time_s for run in found.runs)
    knee = tradeoff.knee(found.front, scale)
    if knee is not None:
        result.controller = Controller(problem.controller, tuple(float(v) for v in found.front.X[knee]))
    result.history = tradeoff.anytime_cost(found.archive, scale)
    volume, cost = tradeoff.front_cost(found.front.F, scale)
    columns = {"hypervolume": volume, "cost": cost,
               "front": tradeoff.front_text(found.front, problem.controller, problem.criteria, knee)}  # fmt: skip
    return result, columns


def tuner_entry(case: Case, exp: Experiment):
    """The experiment's entry (name and parameters) of the case's tuner."""
    return next(e for e in exp.tuners if e.name == case.tuner)


def case_row(case: Case, exp: Experiment) -> dict:
    """The columns every row of ``case`` has, failed or not: key, scenario, tuner parameters, budget, provenance."""
    row: dict = {
        **{k: getattr(case, k) for k in KEY},
        "scenario": exp.scenario,
        "tuner_params": "{}",
        "budget": exp.budget,
        "constraints": "",
        **provenance.row_stamp(),
    }
    with contextlib.suppress(Exception):
        params = make_tuner(case.tuner, **tuner_entry(case, exp).params).get_params()
        row["tuner_params"] = json.dumps(params, sort_keys=True, default=str)
    with contextlib.suppress(Exception):  # an error row too says what its case was asked to meet
        row["constraints"] = describe(exp.constraints_for(case.plant))
    return row


def controller_record(controller, kind: str) -> dict:
    """The controller columns: its family and every parameter of every family (NaN where unused)."""
    record = {"controller": kind, **dict.fromkeys(CONTROLLER_COLUMNS, math.nan)}
    if controller is not None:
        record.update(controller.as_dict())
    return record


@functools.cache
def row_columns() -> frozenset[str]:
    """The columns every row this code writes has, whatever its status (a stored row without one is unusable).

    Those of :func:`case_row` and of :func:`error_record` (a row with a controller has the same ones, filled), but
    not the provenance columns, which a case stored before rows carried them lacks (:func:`assemble` writes them
    "unknown")."""
    return frozenset({*KEY, "scenario", "tuner_params", "budget", "constraints", *error_record("")})


def error_record(message: str, traceback: str = "", kind: str = "") -> dict:
    """The columns of a case that failed before its tuner ran (``traceback``: the last frames of the exception's).

    ``kind``: the family of a case on a family other than its tuner's own (part of its key), else empty.
    """
    return {**controller_record(None, kind), "cost": math.inf, **dict.fromkeys(METRICS, math.inf), **dict.fromkeys(MARGINS),
            "stable": False, "on_boundary": False, "zero_terms": "", "n_evals": 0, "wall_time_s": 0.0, "sim_time_s": 0.0,
            "status": "error", "message": message, "traceback": traceback, **infeasible_record(None)}  # fmt: skip


def constraint_record(judge: Problem, controller) -> dict:
    """The feasibility columns of a tuned controller, judged afresh on the case's problem (a rule is judged as it is).

    ``feasible``: stable and every constraint holding; ``violation``: the sum of
    the normalised violations; ``active_constraints``: those holding within
    :data:`~bench.tuning.constraints.ACTIVE_TOLERANCE` of their bound; ``constraint_values``:
    JSON ``{"Ms<=1.4": value, ...}``; ``robust_cost``: the aggregated cost of a robust problem.
    """
    ev = judge.evaluate_full(np.asarray(controller.values)[None])
    values = {str(c): float(v) for c, v in zip(judge.constraints, ev.values[0])}
    return {"constraints": describe(judge.constraints), "feasible": bool(ev.feasible[0]),
            "violation": float(ev.total_violation[0]),
            "active_constraints": ",".join(c.metric for c, v in zip(judge.constraints, ev.values[0]) if c.active(float(v))),
            "constraint_values": json.dumps(values), "robust_cost": float(ev.cost[0]) if judge.robust else None}  # fmt: skip


def infeasible_record(problem: Problem | None) -> dict:
    """The feasibility columns of a case without a controller (``problem`` None: its ``constraints`` are
    :func:`case_row`'s)."""
    given = {"constraints": describe(problem.constraints)} if problem is not None else {}
    return given | {"feasible": False, "violation": math.inf, "active_constraints": "", "constraint_values": "{}",
                    "robust_cost": None}  # fmt: skip


def robustness_record(plant, controller, exp: Experiment, case: Case) -> dict:
    """Mean and worst cost of the tuned controller over M perturbed instances of the plant."""
    rng = seeding.robustness_rng(exp.root_seed, case.seed, case.plant)
    column = OBJECTIVES[case.objective]
    from bench.simulation.engine import simulate

    costs = np.array([
        simulate(plant.instance(rng), [controller.values], controller=controller.kind, scenario=exp.scenario).integrals[0, column]
        for _ in range(exp.robustness_samples)
    ])  # fmt: skip
    return {"cost_mean_perturbed": float(np.mean(costs)), "cost_worst_perturbed": float(np.max(costs))}


# --------------------------------------------------------------------------- the run folder


def experiment_digest(exp: Experiment) -> str:
    """SHA-256 of what the experiment asks for (not how it runs): the identity of a run folder's cases.

    Constraints and a robust cost are part of it; left at their defaults they are
    left out, so an unconstrained experiment keeps the digest it always had.
    """
    from bench.experiment.config import DIGEST_OPTIONAL

    data = exp.model_dump(mode="json", exclude=EXECUTION_FIELDS)
    data = {k: v for k, v in data.items() if not (k in DIGEST_OPTIONAL and v == DIGEST_OPTIONAL[k])}
    text = json.dumps(data, sort_keys=True)
    return hashlib.sha256(text.encode()).hexdigest()


def assemble(exp: Experiment, out: Path, *, quarantine: bool = True) -> tuple[pd.DataFrame, pd.DataFrame, pd.DataFrame | None]:
    """runs, history and front tables from the stored cases, in the experiment's order.

    The front table (None without a multi-objective study) has one row per
    (case, point of its front): the case key, the point's number, gains,
    criteria and whether it is the knee; its ``front`` text leaves the row.
    ``quarantine``: move an unusable case to ``quarantine/`` and leave it out
    (a run, which runs it again); otherwise (the report's rebuild of the
    tables) it stays where it is, a UsageError naming it.
    """
    rows, hist, fronts = [], [], []
    for case in cases(exp):
        stored = load_case(out / CASES_DIR, case) if quarantine else stored_case(out, case)
        if stored is None:
            raise UsageError(
                f"{shown_path(out)}: the case {case} is not stored; finish the run with --resume {shlex.quote(str(out))}"
            )
        row, history = stored
        text = row.pop("front", None)
        if text is not None:
            fronts += tradeoff.front_rows({k: row[k] for k in KEY}, text)
        rows.append(dict.fromkeys(provenance.ROW_COLUMNS, "unknown") | row)  # a case stored before rows carried them
        if len(history):
            hist.append(pd.DataFrame({**{k: row[k] for k in KEY}, "scenario": row["scenario"], "controller": row.get("controller", ""),
                                      "eval": np.arange(1, len(history) + 1), "best": history}))  # fmt: skip
    runs = pd.DataFrame(rows)
    if hist:
        history = pd.concat(hist, ignore_index=True)
    else:
        history = pd.DataFrame({**{k: pd.Series(dtype=runs[k].dtype) for k in KEY}, "scenario": pd.Series(dtype=str),
                                "controller": pd.Series(dtype=str), "eval": pd.Series(dtype="int64"),
                                "best": pd.Series(dtype=float)})  # fmt: skip
    if not any(map(is_study, exp.objective_names)):
        return runs, history, None
    front = pd.DataFrame(fronts, columns=list(dict.fromkeys([*KEY, "controller", "point", "knee", *CONTROLLER_COLUMNS,
                                                               *(k for r in fronts for k in r)])))  # fmt: skip
    return runs, history, front.astype({"seed": "int64", "point": "int64", "knee": bool})


def stored_case(out: Path, case: Case) -> tuple[dict, np.ndarray] | None:
    """The stored result of a case, read without moving anything: an unusable one is a UsageError naming it."""
    try:
        return run_folder.read_case(out / CASES_DIR, case)
    except run_folder.UnusableCase as exc:
        raise UsageError(f"{exc}; finish the run with --resume {shlex.quote(str(out))}: it moves the case to "
                         f"{run_folder.QUARANTINE_DIR}/ and runs it again") from None  # fmt: skip


def write_tables(out: Path, runs: pd.DataFrame, history: pd.DataFrame, front: pd.DataFrame | None) -> None:
    """``runs.parquet``, ``history.parquet`` and, for a run with a multi-objective study, ``front.parquet``."""
    provenance.to_parquet(runs, out / "runs.parquet")
    provenance.to_parquet(history, out / "history.parquet")
    if front is not None:
        provenance.to_parquet(front, out / FRONT_FILE)


def prepare_folder(out: Path, exp: Experiment, *, force: bool, resume: bool, grow: bool = False, code=None,
                   allow_code_change: bool = False, resumable: bool = True) -> None:  # fmt: skip
    """Start, replace (``force``) or reopen (``resume``) the run folder ``out``, whose lock is held.

    Never overwrites an existing folder silently, never deletes one that is not
    a run folder, and never resumes cases of an experiment other than ``exp``:
    a difference is refused naming the first differing field. With ``grow``,
    ``exp`` may append tuners, plants or seeds to the stored experiment
    (:mod:`bench.experiment.growing`); the stored cases stay as they are. ``code``: the
    fingerprints of the code that computed the cases (a new folder's marker). ``resumable``: the command can
    ``--resume`` a run folder (a refusal suggests it).
    """
    from bench.experiment import growing

    config = out / "config.toml"
    if resume:
        stored, marker = growing.stored_experiment(out, "--resume")
        if grow:
            growing.check_extension(stored, exp, out)
        else:
            diff = growing.first_difference(stored, exp)
            if diff is not None:
                raise UsageError(f"--resume {shown_path(out)}: the experiment stored there differs from the one asked for "
                                 f"({growing.difference_text(diff, 'stored', 'asked')})")  # fmt: skip
        code = provenance.check_code(run_folder.marker_code(marker), out, allow_code_change)
        if (out / CASES_DIR).is_symlink():  # a run writes only into real folders: the link would go, its cases unread
            raise UsageError(f"--resume {shown_path(out)}: {CASES_DIR}/ is a symbolic link (to {os.readlink(out / CASES_DIR)}); "
                             "a run reads and writes its cases only in a real folder: put that folder in its place")  # fmt: skip
        atomic.folder(out / CASES_DIR)
        run_folder.remove_temporaries(out)
        digest, old = experiment_digest(exp), experiment_digest(stored)
        if digest != old:  # grown: the marker first, which accepts the old experiment too until config.toml is replaced
            run_folder.write_marker(out, digest, code, previous=old)
            atomic.write_text(config, exp.to_toml())
            run_folder.write_marker(out, digest, code)
        elif code != run_folder.marker_code(marker) or "previous_sha256" in marker:
            run_folder.write_marker(out, digest, code)  # config.toml stays as it is
        return
    if run_folder.unstarted(out):  # a run stopped while it marked the folder: begun again
        run_folder.remove_temporaries(out)
    elif run_folder.entries(out):
        if not force and not (out / run_folder.MARKER).is_file():
            raise UsageError(f"output folder {shown_path(out)} exists and is not empty, and is not a tunebench run folder; "
                             "choose another --out")  # fmt: skip
        if not force:
            hint = "use --resume to finish it or --force to replace it" if resumable else "use --force to replace it"
            raise UsageError(f"output folder {shown_path(out)} exists and is not empty (a tunebench run folder); {hint}")
        run_folder.clear(out)
    atomic.folder(out / CASES_DIR)
    run_folder.write_marker(out, experiment_digest(exp), [provenance.code_fingerprint()] if code is None else code)
    atomic.write_text(config, exp.to_toml())


@contextlib.contextmanager
def says_how_to_resume(out: Path, during: str = ""):
    """An interrupt or a pool that gives up in the block says that the finished cases are kept, and how to resume."""
    hint = f"finished cases are kept. Resume with: tunebench run {shlex.quote(str(out / 'config.toml'))} --resume {shlex.quote(str(out))}"
    try:
        yield
    except KeyboardInterrupt as exc:
        print(f"tunebench: interrupted{during}; {hint}", file=sys.stderr)
        exc.reported = True  # type: ignore[attr-defined]  # the command line then says no more
        raise
    except RunAborted as exc:
        raise RunAborted(f"{exc}; {hint}") from None


def finish_tables(exp: Experiment, out: Path, computed: dict | None = None) -> None:
    """The reference costs of every block, then ``runs.parquet`` and ``history.parquet`` from the stored cases.

    ``computed``: references the case pool computed ahead of the cases (slot -> reference).
    """
    from bench.experiment.reference import run_references

    run_references(exp, out, computed)  # the fixed targets of the report: cached, so a resumed run reuses them
    write_tables(out, *assemble(exp, out))


def restore_tables(out: Path) -> bool:
    """Rebuild ``runs.parquet`` and ``history.parquet`` (and ``front.parquet``) from ``cases/`` when one is missing or damaged.

    A table that is readable but not that of the folder's experiment (another
    run's, or one left by an interrupted extension) counts as damaged, and so
    does one without a column its stored rows have; a ``config.toml`` edited after
    the run started is refused (:func:`folder_experiment`). Returns True when it
    rebuilt them; when the stored cases cannot (no marker, a case missing) the
    damaged file's UsageError stands.
    """
    exp = folder_experiment(out, "report")  # an edited config.toml is refused: the cases cannot rebuild its tables
    try:
        check_tables(out, exp)
        return False
    except UsageError as damaged:
        if exp is None or not (out / CASES_DIR).is_dir():
            raise
        try:
            tables = assemble(exp, out, quarantine=False)
        except UsageError as exc:
            raise UsageError(f"{damaged}; the stored cases cannot rebuild it: {exc}") from None
        write_tables(out, *tables)
        written = "runs.parquet and history.parquet" if tables[2] is None else f"runs.parquet, history.parquet and {FRONT_FILE}"
        print(f"tunebench: {damaged}; rebuilt {written} from {out / CASES_DIR}", file=sys.stderr)
        return True


def folder_experiment(out: Path, what: str) -> Experiment | None:
    """The experiment of run folder ``out`` (None for a folder without a marker); a UsageError starting with ``what``
    when its ``config.toml`` was edited after the run started."""
    if not (out / run_folder.MARKER).is_file():
        return None
    from bench.experiment.growing import stored_experiment

    return stored_experiment(out, what)[0]


def check_tables(out: Path, exp: Experiment | None) -> None:
    """A UsageError naming the first of ``out``'s tables that is missing, damaged, or not the table of ``exp``'s
    stored cases (``exp`` None: only readable)."""
    runs = run_folder.read_table(out / "runs.parquet", run_folder.RUNS_COLUMNS)
    history = run_folder.read_table(out / "history.parquet", run_folder.HISTORY_COLUMNS)
    if any(map(is_study, runs["objective"].unique())) and not (out / FRONT_FILE).is_file():
        raise UsageError(f"{out / FRONT_FILE}: missing")
    stale = None if exp is None else table_problem(exp, out, runs, history)
    if stale is not None:
        raise UsageError(f"{out / 'runs.parquet'}: {stale}")


def table_problem(exp: Experiment, out: Path, runs: pd.DataFrame, history: pd.DataFrame) -> str | None:
    """Why readable ``runs`` and ``history`` tables are not the tables of ``exp``'s stored cases (None: they are).

    Their rows must be the experiment's cases, one each (not those of an
    interrupted extension, nor another run's), with the budget and scenario it
    fixes and every column a stored case's row has; the history only of those cases.
    """
    try:
        expected = cases(exp)
    except UsageError:  # a tuner's plugin gone (its own family unknown): the cases cannot be listed, only read
        return None
    own = {entry.name: own_family(entry.name) for entry in exp.tuners} if exp.controllers else {}

    def family(tuner, controller):  # a row names the family it tuned; its case, only one other than the tuner's own
        return None if not exp.controllers or not controller or controller == own.get(tuner) else controller

    controllers = runs["controller"].tolist() if "controller" in runs else [None] * len(runs)
    keys = set(zip(*(runs[k].tolist() for k in KEY), map(family, runs["tuner"].tolist(), controllers)))
    if len(runs) != len(expected) or keys != {(*(getattr(c, k) for k in KEY), c.controller) for c in expected}:
        return f"its {len(runs)} rows are not the {len(expected)} cases of the folder's experiment"
    for column, value in expected_row_values(exp).items():
        if column in runs and not (runs[column] == value).all():
            return f"its rows were run with another {column} than the folder's experiment's, {value!r}"
    if not set(zip(*(history[k].tolist() for k in KEY))) <= {k[: len(KEY)] for k in keys}:
        return "history.parquet holds cases that are not the folder's experiment's"
    by = [k for k in (*KEY, "scenario", "controller") if k in runs and k in history]  # a table of older code may lack one
    if "n_evals" in runs and history_lengths(history, by) != history_lengths(runs, by):
        return "history.parquet does not hold one row per evaluation of each of its cases (another run's history?)"
    stored = None
    for c in expected:  # the first usable stored row (this check moves no file)
        with contextlib.suppress(run_folder.UnusableCase):
            if (stored := run_folder.read_case(out / CASES_DIR, c)) is not None:
                break
    missing = [] if stored is None else [k for k in stored[0] if k != "front" and k not in runs]
    return f"not a tunebench table of this run (no column {missing[0]!r})" if missing else None


def history_lengths(table: pd.DataFrame, by: list[str]) -> dict:
    """Per case (its values of the columns ``by``) with a history, its length: the rows of a history table, or a
    runs table's ``n_evals``."""
    if "n_evals" in table:
        return {key: n for key, n in zip(table[by].itertuples(index=False, name=None), table["n_evals"].tolist()) if n > 0}
    return dict(table.groupby(by, sort=False, dropna=False).size().items())


def warm_up(exp: Experiment) -> None:
    """Compile (or load from numba's cache) every kernel once in this process, before the workers start.

    A plant plugin that raises here is left to its cases, which record the error as their rows.
    """
    kinds = set(exp.controllers or ()) or {make_tuner(e.name, **e.params).controller for e in exp.tuners}
    for spec in exp.plants:
        for kind in kinds:
            with contextlib.suppress(Exception):  # an engine fault too: it then shows in every case's error row
                warm_kernels(exp.instance(spec), kind, exp.scenario)


def warm_kernels(inst, kind: str, scenario: str) -> None:
    """A ten-sample simulation and the hand gains' margins: loads the kernels (and the fuzzy tables) a case will use.

    In the run's own process, before the case servers fork from it, so that no case compiles a kernel within its
    timeout (the peak sensitivities' take seconds to compile).
    """
    from bench.loop.sensitivity import FIXED_FAMILIES
    from bench.simulation.engine import simulate

    x = np.array([list(inst.hand_gains) + [1.0] * (len(CONTROLLER_PARAMS[kind]) - 2)])
    simulate(inst, x, controller=kind, horizon=10 * inst.dt, scenario=scenario)
    # the peaks' and the stability test's kernels, of the family whose margins the case reports (a PI's otherwise)
    margin_record(inst, Controller(kind, x[0]) if kind in FIXED_FAMILIES else Controller("pi", inst.hand_gains))


def missing_cases(exp: Experiment, cases_dir: Path, *, retry_errors: bool = False) -> list[Case]:
    """The cases of ``exp`` to run: those not stored in ``cases_dir`` (a damaged case file is quarantined and run
    again) and, with ``retry_errors``, those stored with status ``error``, whose files are moved to quarantine with
    the run's tables."""
    todo, retried = [], []
    for case in cases(exp):
        stored = load_case(cases_dir, case, expected_row_values(exp))
        if stored is None:
            todo.append(case)
        elif retry_errors and stored[0]["status"] == "error":
            todo.append(case)
            retried.append(case)
    if retried:
        files = [cases_dir / c.file_name for c in retried]
        # the tables too, which hold the old rows: until the run writes them again, a report rebuilds them from cases/
        tables = [cases_dir.parent / name for name in run_folder.RETRIED_TABLES]
        run_folder.set_aside(cases_dir.parent, [p for f in files for p in (f, f.with_suffix(".npy"))] + tables)
        print(f"tunebench: {len(retried)} error case(s) run again; their files are in {cases_dir.parent / QUARANTINE_DIR}",
              file=sys.stderr)  # fmt: skip
    return todo


def run_experiment(
    exp: Experiment,
    out: Path,
    *,
    quiet: bool = False,
    force: bool = False,
    resume: bool = False,
    grow: bool = False,
    allow_code_change: bool = False,
    retry_errors: bool = False,
    backend: str = "loky",
    scheduler: str | None = None,
) -> Path:
    """Run every missing case of ``exp`` into ``out``, then write the tables (the report is the caller's: ``tunebench run`` builds it).

    ``grow`` (with ``resume``): ``exp`` extends the stored experiment by tuners,
    plants or seeds (see :func:`prepare_folder`). ``allow_code_change``: resume
    even though the code fingerprint differs from the one that started the run.
    ``retry_errors`` (with ``resume``): the stored cases whose status is ``error``
    are moved to ``quarantine/`` and run again.

    Each case runs in a supervised child process (:mod:`bench.experiment.execution`), on a
    loky pool of at most this machine's cores or on Dask.
    """
    from tqdm import tqdm

    from bench.experiment import execution

    execution.check_backend(backend, scheduler)
    if exp.case_timeout is None:
        exp = exp.model_copy(
            update={"case_timeout": default_case_timeout(exp.budget * exp.robust_samples, exp.robustness_samples)}
        )
    # a local pool or LocalCluster gains nothing beyond the cores; a scheduler's workers are its own
    n_jobs = exp.n_jobs if backend == "dask" and scheduler else execution.local_jobs(exp.n_jobs, quiet=quiet)
    with contextlib.ExitStack() as lock:  # the writer's lock, from before the folder is touched to the tables
        with contextlib.ExitStack() as stack:
            # a Dask scheduler that cannot be reached is bad input: found before the run folder is touched
            client = stack.enter_context(execution.dask_client(n_jobs, scheduler)) if backend == "dask" else None
            lock.enter_context(run_folder.locked(Path(out), create=not resume))
            prepare_folder(out, exp, force=force, resume=resume, grow=grow, allow_code_change=allow_code_change)
            cases_dir = (out / CASES_DIR).absolute()  # workers store here, whatever a plugin does to their working directory
            todo = missing_cases(exp, cases_dir, retry_errors=resume and retry_errors)
            warm_up(exp)
            start = time.perf_counter()
            bar = stack.enter_context(tqdm(total=len(todo), unit="case", disable=quiet or not sys.stderr.isatty(),
                                           dynamic_ncols=True))  # fmt: skip
            computed = {}  # references computed in the case pool, ahead of the cases (loky only)
            with says_how_to_resume(out):
                try:
                    if client is None:
                        from bench.experiment.reference import missing

                        refs = []
                        with contextlib.suppress(
                            Exception
                        ):  # a plant that cannot build its instances fails after its cases, as before
                            refs = missing(exp, out)
                        computed = execution.run_local(todo, exp, cases_dir, n_jobs, bar.update, refs)
                    else:
                        execution.run_dask(todo, exp, cases_dir, client, bar.update)
                    execution.close_case_server()  # the one of this process (--n-jobs 1)
                except KeyboardInterrupt:
                    bar.close()  # before the message
                    raise
        with says_how_to_resume(out, " while writing the tables"):  # every case is stored: the resume writes them
            finish_tables(exp, out, computed)
        atomic.write_text(out / "timing.json", json.dumps({"cases_run": len(todo), "wall_time_s": time.perf_counter() - start,
                                                           "n_jobs": n_jobs}))  # fmt: skip
    return out
