"""The ``tunebench`` command line.

Bad input (an unknown name, a malformed spec, a non-finite number, an empty
value, a size beyond the limits of :mod:`bench.model.sizes`) is one line on stderr and
exit status 2, never a traceback. A closed pipe on stdout (``tunebench list |
head -1``) ends the command quietly.
"""

from __future__ import annotations

import argparse
import contextlib
import errno
import json
import math
import os
import re
import shlex
import signal
import sys
import traceback
import warnings

from bench.model.errors import SHOWN_LENGTH, NotRepresentable, RunAborted, UsageError, digit_count, shortened, shown, shown_path
from bench.model.sizes import DEFAULT_BUDGET, MAX_BUDGET, check_batch
from bench.model.spec import PLAIN_INTEGER, PLAIN_NUMBER, read_number

EXIT_USAGE = 2
EXIT_ABORTED = 1
EXIT_PLUGIN_ERROR = 1  # a tuner or plant plugin raised
EXIT_BROKEN_PIPE = 128 + signal.SIGPIPE  # what a shell reports for a process ended by SIGPIPE


class Parser(argparse.ArgumentParser):
    """argparse with one-line errors."""

    def error(self, message: str) -> None:  # type: ignore[override]
        flag = re.fullmatch(r"argument (--[\w-]+)(?:/\S+)?: expected one argument", message)
        if flag:  # argparse takes a value such as "-1,0,2,2" for a flag
            message += f" (a value that starts with '-' is written {flag.group(1)}=VALUE)"
        raise UsageError(f"{self.prog}: {message}")

    def _check_value(self, action, value) -> None:
        """argparse's check of a ``choices`` flag, quoting a long value by its start and length."""
        if action.choices is not None and value not in action.choices:
            listed = ", ".join(map(repr, action.choices))
            raise argparse.ArgumentError(action, f"invalid choice: {shown(value)} (choose from {listed})")


def finite(text: str) -> float:
    """argparse type: a finite float."""
    try:
        value = read_number(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {shown(text)}") from None
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"must be finite, got {shown(text)}")
    return value


def nonnegative(text: str) -> float:
    """argparse type: a finite float >= 0."""
    value = finite(text)
    if value < 0:
        raise argparse.ArgumentTypeError(f"must be >= 0, got {shown(text)}")
    return value


def timeout_seconds(text: str) -> float:
    """argparse type: a case timeout, > 0 and at most :data:`bench.experiment.config.MAX_CASE_TIMEOUT` seconds."""
    from bench.experiment.config import MAX_CASE_TIMEOUT

    value = positive(text)
    if value > MAX_CASE_TIMEOUT:
        raise argparse.ArgumentTypeError(f"must be at most {MAX_CASE_TIMEOUT:g} s, got {shown(text)}")
    return value


def positive(text: str) -> float:
    """argparse type: a finite float > 0."""
    value = finite(text)
    if value <= 0:
        raise argparse.ArgumentTypeError(f"must be > 0, got {shown(text)}")
    return value


def dumps(obj) -> str:
    """JSON with ``Infinity`` for infinite costs (Python's and pandas' readers accept it)."""
    return json.dumps(obj, sort_keys=False)


def print_record(record: dict, exact=()) -> None:
    """A flat record as an aligned two-column table; the floats of the keys in ``exact`` (found gains, to be typed
    back into ``evaluate``) with every digit, the others to 6 significant digits."""
    width = max(len(k) for k in record)
    for key, value in record.items():
        text = (repr(value) if key in exact else f"{value:.6g}") if isinstance(value, float) else str(value)
        print(f"{key:<{width}}  {text}")


# --------------------------------------------------------------------------- commands


def cmd_list(args) -> int:
    """Names and one-line descriptions from the plugins' metadata (nothing imported); ``--verbose`` imports each."""
    from bench.model import registry

    if args.json:  # names come from the plugins' metadata: no plugin is imported
        print(dumps({"plants": registry.names("plant"), "tuners": registry.names("tuner")}))
        return 0
    for kind, title in (("plant", "plants"), ("tuner", "tuners")):
        if args.verbose:
            rows = []
            for name, cls in {"plant": registry.plants, "tuner": registry.tuners}[kind]().items():
                text = getattr(cls, "parameters_text", None)
                rows.append((name, cls.describe() + (f"  [{text()}]" if text and text() else "")))
        else:
            rows = [(name, metadata_line(kind, name)) for name in registry.names(kind)]
        print(f"{title}:")
        width = max((len(n) for n, _ in rows), default=0)
        for name, text in rows:
            print(f"  {name:<{width}}  {text}")
    if not args.verbose:
        print("(tunebench list --verbose: each plugin's parameters, defaults and valid ranges)")
    return 0


def metadata_line(kind: str, name: str) -> str:
    """What ``list`` says of plugin ``name`` without importing it: its description, or why it has none."""
    from bench.model import registry

    if not registry.locatable(kind, name):
        return f"(its module {registry.source(kind, name).split(':')[0]} is not installed: it cannot be used)"
    return registry.description(kind, name) or "(no description in its metadata; see list --verbose)"


def evaluation_record(spec: str, inst, controller, *, horizon, dt, scenario, constraints=(), robust=None, instances=None,
                      objectives=(), judged_as_run: bool = False) -> dict:  # fmt: skip
    """The JSON record of ``evaluate``: plant, controller family and its parameters by name, window, every metric.

    With ``constraints``, also ``feasible`` and ``constraints``: a list of
    ``{"constraint", "value", "holds", "active"}``, judged on the instance's own window (``constraints_window``: its
    horizon and dt). With a ``robust`` cost and its K ``instances``, the constraints are judged on the aggregate over
    them, and ``robust`` holds ``samples``, ``aggregate`` and the aggregated ``cost`` of each of ``objectives``.
    ``judged_as_run``: ``feasible`` and ``constraints`` even without constraints, as a run's row has them.
    """
    from bench.loop.margins import margin_record
    from bench.loop.metrics import evaluate_controller

    record = {"plant": spec, "controller": controller.kind, **controller.as_dict(), "scenario": scenario,
              "horizon": inst.horizon if horizon is None else horizon, "dt": inst.dt if dt is None else dt}  # fmt: skip
    record.update(evaluate_controller(inst, controller, horizon=horizon, dt=dt, scenario=scenario))
    record.update(margin_record(inst, controller))
    if constraints or robust is not None or judged_as_run:
        record.update(constraint_report(inst, controller, scenario, constraints, robust=robust, instances=instances))
    if robust is not None:
        costs = {o: float(judged(inst, controller, scenario, (), robust=robust, instances=instances, objective=o)[1].cost[0])
                 for o in objectives}  # fmt: skip
        record["robust"] = {"samples": robust.samples, "aggregate": robust.aggregate, "cost": costs}
    return record


def constraint_report(inst, controller, scenario: str, constraints, *, robust=None, instances=None) -> dict:
    """``feasible`` and each constraint's value (None: a margin of an unstable loop), whether it holds and whether it
    is active (holds within :data:`~bench.tuning.constraints.ACTIVE_TOLERANCE` of its bound), for one controller on
    ``inst`` (on the aggregate over ``instances`` with a ``robust`` cost)."""
    judge, ev = judged(inst, controller, scenario, constraints, robust=robust, instances=instances)
    return {"feasible": bool(ev.feasible[0]), "constraints_window": {"horizon": inst.horizon, "dt": inst.dt},
            "constraints": [{"constraint": str(c), "value": None if math.isnan(v) else float(v), "holds": bool(x == 0.0),
                             "active": bool(x == 0.0 and c.active(float(v)))}
                            for c, v, x in zip(judge.constraints, ev.values[0], ev.violation[0])]}  # fmt: skip


def judged(inst, controller, scenario: str, constraints, *, robust=None, instances=None, objective: str = "itse") -> tuple:
    """``(problem, evaluation)`` of one controller on a one-candidate problem of ``inst`` (robust over ``instances``)."""
    import numpy as np

    from bench.model.controllers import family
    from bench.tuning.problem import Problem

    x = np.asarray(controller.values, dtype=float)
    lo, hi = family(controller.kind).default_box(inst)
    # a given controller is judged wherever it lies: the search box only bounds what tuners may propose
    judge = Problem(inst, objective=objective, budget=1, controller=controller.kind, scenario=scenario,
                    constraints=constraints, bounds=(np.minimum(lo, x), np.maximum(hi, x)), robust=robust,
                    instances=instances)  # fmt: skip
    return judge, judge.evaluate_full([x])


def constraints_from_args(args, plant) -> tuple:
    """``--constraint`` items (repeatable), on top of the plant's default set with ``--plant-constraints``."""
    from bench.tuning.constraints import constraint_set, default_set, merged

    given = constraint_set(args.constraint or ())
    return merged(default_set(plant) if args.plant_constraints else (), given)


def check_constraint_flags(args, constraints, inst) -> None:
    """Each of ``constraints`` applies to ``inst`` in ``args.scenario``: else a one-line error naming the flag that set
    the failing one (``--constraint``, or ``--plant-constraints`` for the plant's default set)."""
    from bench.tuning.constraints import check_each_applicable, constraint_set

    mine = {c.metric for c in constraint_set(args.constraint or ())}
    check_each_applicable(constraints, inst, args.scenario, inst.spec,
                          lambda m: "--constraint" if m in mine else "--plant-constraints (the plant's default set)")  # fmt: skip


def print_evaluation(record: dict) -> None:
    """The ``evaluate``/``tune`` metrics as two columns, each constraint as ``value  holds|holds (active)|VIOLATED``.

    A margin of an unstable loop has no value: ``n/a``.
    """
    print_record({k: v for k, v in record.items() if k not in ("constraints", "constraints_window", "block", "robust")})
    block, robust = record.get("block"), record.get("robust")
    if block is not None:
        on = (f"its robust cost's instance {block['instance']}" if block["instance"] is not None
              else "its perturbed instance" if block["perturbed"] else "the nominal instance")  # fmt: skip
        print(f"(block seed {block['seed']} of experiment {block['experiment']!r}: {on})")
    if robust is not None:
        over = f"{robust['aggregate']} over {robust['samples']} instances"
        for objective, cost in robust["cost"].items():
            print(f"robust {objective.upper()} ({over})  {cost:.6g}")
        if record.get("constraints"):
            print(f"(the constraints below: each value the {over})")
    for item in record.get("constraints", ()):
        value = "n/a" if item["value"] is None else f"{item['value']:.6g}"
        verdict = ("holds (active)" if item["active"] else "holds") if item["holds"] else "VIOLATED"
        print(f"{item['constraint']:<24}  {value}  {verdict}")
    window = record.get("constraints_window")
    if window and (window["horizon"], window["dt"]) != (record.get("horizon"), record.get("dt")):
        print(
            f"(the constraints are judged on the plant's own window, horizon {window['horizon']:g} s and dt "
            f"{window['dt']:g} s, as in a run; the metrics above on the one asked for)"
        )


def controller_names(kind: str) -> tuple[str, ...]:
    """The parameter names of controller family ``kind`` (a one-line error for an unknown one)."""
    from bench.model.controllers import CONTROLLER_PARAMS

    if kind not in CONTROLLER_PARAMS:
        raise UsageError(f"unknown controller {shown(kind)}; valid: {', '.join(CONTROLLER_PARAMS)}")
    return CONTROLLER_PARAMS[kind]


def parse_controller(kind: str, gains: str):
    """``--controller KIND --gains NAME=VALUE,...`` as a :class:`~bench.model.contracts.Controller`.

    The names are the family's in :data:`bench.model.controllers.CONTROLLER_PARAMS`, each
    given once, every one of them; values are finite and >= 0. A family added there
    is parsed without any change here.

    Examples
    --------
    >>> parse_controller("fuzzy-pi", "kp=20,ki=40,ke=3,kec=0.008").as_dict()
    {'kp': 20.0, 'ki': 40.0, 'ke': 3.0, 'kec': 0.008}
    """
    from bench.model.contracts import Controller

    names = controller_names(kind)
    values: dict[str, float] = {}
    for item in gains.split(","):
        name, sep, text = (part.strip() for part in item.partition("="))
        if not sep or not name or not text:
            raise UsageError(f"malformed item {shown(item.strip())} in --gains {shown(gains)}; expected NAME=VALUE,...")
        if name not in names:
            raise UsageError(f"unknown gain {shown(name)} for controller {kind!r}; valid: {', '.join(names)}")
        if name in values:
            raise UsageError(f"gain {name!r} given twice in --gains {shown(gains)}")
        try:
            values[name] = nonnegative(text)
        except argparse.ArgumentTypeError as exc:
            raise UsageError(f"--gains {name}: {exc}") from None
    missing = [name for name in names if name not in values]
    if missing:
        raise UsageError(f"controller {kind!r} needs {', '.join(names)}; --gains lacks {', '.join(missing)}")
    return Controller(kind, tuple(values[name] for name in names))


def controller_from_args(args):
    """The controller of ``evaluate``: ``--kp/--ki`` (a PI) or ``--controller KIND --gains ...``."""
    from bench.model.contracts import Controller

    shorthand = [flag for flag, value in (("--kp", args.kp), ("--ki", args.ki)) if value is not None]
    if args.gains is not None:
        if shorthand:
            raise UsageError(f"give {' and '.join(shorthand)} or --gains, not both")
        return parse_controller(args.controller, args.gains)
    if args.controller != "pi":
        names = ",".join(f"{name}=..." for name in controller_names(args.controller))
        raise UsageError(f"--controller {args.controller} needs --gains {names} (--kp/--ki are the PI shorthand)")
    if len(shorthand) < 2:
        lacking = "--ki" if shorthand == ["--kp"] else "--kp" if shorthand else "--kp and --ki"
        raise UsageError(f"a PI needs --kp and --ki (or --gains kp=...,ki=...): {lacking} missing")
    return Controller("pi", (args.kp, args.ki))


def cmd_evaluate(args) -> int:
    controller = controller_from_args(args)
    check_block_flags(args)
    if args.dt is not None and args.horizon is not None and args.dt >= args.horizon:
        raise UsageError(f"--dt ({args.dt:g}) must be smaller than --horizon ({args.horizon:g})")
    plant = one_plant(args.plant)
    exp = None if args.experiment is None else block_experiment(args.experiment, plant.spec, args.seed, args.instance)
    if exp is None:
        args.scenario = args.scenario or "servo"
    scenario = args.scenario if exp is None else exp.scenario
    robust = instances = None
    what = f"plant {plant.spec}'s default_constraints"
    try:
        if exp is None:
            constraints = constraints_from_args(args, plant)  # the user's typos first
            what = f"plant {plant.spec}'s instance"
            inst = plant.instance()
        else:
            constraints = exp.constraints_for(plant.spec)
            what = f"plant {plant.spec}'s instances of block (seed {args.seed})"
            inst, robust, instances = block_instances(exp, plant.spec, args.seed, args.instance)
        what = f"the constraints on plant {plant.spec}"  # a frequency constraint's linearisation
        if exp is None:
            check_constraint_flags(args, constraints, inst)
        else:
            from bench.tuning.constraints import check_each_applicable

            check_each_applicable(constraints, inst, scenario, plant.spec, exp.constraint_origin)
    except UsageError:
        raise
    except Exception as exc:  # noqa: BLE001 - the plant plugin's fault, whatever else it raised
        return plugin_failure(what, exc)
    try:
        record = evaluation_record(plant.spec, inst, controller, horizon=args.horizon, dt=args.dt, scenario=scenario,
                                   constraints=constraints, robust=robust, instances=instances,
                                   objectives=() if exp is None else scalar_objectives(exp), judged_as_run=exp is not None)  # fmt: skip
        if exp is not None:
            record["block"] = {"experiment": exp.name, "seed": args.seed, "instance": args.instance,
                               "perturbed": exp.perturbed}  # fmt: skip
    except UsageError:
        raise
    except ValueError as exc:  # e.g. a dt that does not divide the plant's delay
        raise UsageError(str(exc)) from None
    except Exception as exc:  # noqa: BLE001 - a plant plugin's model (or the engine): the traceback says which
        return plugin_failure(f"evaluating on plant {plant.spec}", exc)
    if args.json:
        print(dumps(record))
    else:
        print_evaluation(record)
    return 0


def check_block_flags(args) -> None:
    """``evaluate``'s ``--experiment``, ``--seed`` and ``--instance`` go together, and without the flags whose settings
    the experiment fixes."""
    if args.experiment is None:
        if args.seed is not None or args.instance is not None:
            raise UsageError(f"{'--seed' if args.seed is not None else '--instance'} picks a block of an experiment: "
                             "give it with --experiment CONFIG|NAME|DIR")  # fmt: skip
        return
    if args.seed is None:
        raise UsageError("--experiment evaluates on a block of that experiment: give the block's --seed N")
    given = [flag for flag, value in (("--constraint", args.constraint), ("--plant-constraints", args.plant_constraints),
                                      ("--scenario", args.scenario), ("--horizon", args.horizon), ("--dt", args.dt))
             if value not in (None, False)]  # fmt: skip
    if given:
        raise UsageError(f"--experiment judges the controller as its runs do (their scenario, constraints, horizon and "
                         f"dt): leave out {given[0]}")  # fmt: skip


def block_experiment(source: str, spec: str, seed: int, instance: int | None):
    """The experiment of ``evaluate --experiment``: a config file, a shipped experiment or a run folder; its plants
    hold ``spec``, its seeds ``seed``, and its robust cost (when ``instance`` is given) that many instances."""
    exp = experiment_of(source, "--experiment")
    check_among(exp, "--plant", spec, exp.plants, "plants")
    check_among(exp, "--seed", seed, list(exp.seed_numbers()), "seeds")
    robust = exp.robust_cost()
    if instance is not None and robust is None:
        raise UsageError(f"--instance {instance}: experiment {exp.name!r} has no robust cost, whose instances it numbers")
    if instance is not None and instance >= robust.samples:
        raise UsageError(
            f"--instance {instance}: the robust cost of experiment {exp.name!r} has instances 0-{robust.samples - 1}"
        )
    return exp


def experiment_of(source: str, what: str):
    """The resolved experiment of a config file, a shipped experiment's name or a run folder (whose ``config.toml`` must
    still describe its cases); ``what`` starts its one-line errors."""
    from pathlib import Path

    from bench.experiment import run_folder
    from bench.experiment.config import experiment_data, parse_experiment
    from bench.experiment.growing import stored_experiment

    if not source.strip():  # Path("") is the current folder
        raise UsageError(f"{what}: an empty name; give a run folder, a config file or the name of a shipped experiment")
    folder = Path(source)
    if not folder.is_dir():
        return parse_experiment(experiment_data(source)).resolved()
    if (folder / run_folder.MARKER).is_file():
        return stored_experiment(folder, what)[0]
    raise UsageError(f"{what} {source} is not a tunebench run folder (no {run_folder.MARKER}); give a run folder, a "
                     "config file or the name of a shipped experiment")  # fmt: skip


def check_among(exp, flag: str, given, known: list, what: str) -> None:
    """A one-line error when the value ``given`` of ``flag`` is not among the experiment's ``known`` ones (its ``what``)."""
    if given not in known:
        listed = f"{known[0]}-{known[-1]}" if flag == "--seed" else ", ".join(map(str, known))  # the seeds are a range
        if isinstance(given, int) and not -(10**SHOWN_LENGTH) < given < 10**SHOWN_LENGTH:
            given = f"(an integer {digit_count(given)})"
        elif isinstance(given, str):
            given = shortened(given, SHOWN_LENGTH)  # written as typed, as a command line: unquoted
        raise UsageError(f"{flag} {given} is not among the {what} of experiment {exp.name!r}: {listed}")


def block_instances(exp, spec: str, seed: int, instance: int | None) -> tuple:
    """``(inst, robust, instances)`` of ``evaluate --experiment``: the block's instance and, with a robust cost, its
    aggregation and K instances; with ``instance``, that one of the K alone (judged as a plain instance)."""
    robust, instances = exp.robust_cost(), exp.robust_instances(spec, seed)
    if instance is not None:
        return instances[instance], None, None
    return exp.block_instance(spec, seed), robust, instances


def scalar_objectives(exp) -> list[str]:
    """The scalar objectives of an experiment (its studies' criteria are not costs)."""
    return [o for o in exp.objectives if isinstance(o, str)]


def plugin_failure(what: str, exc: Exception) -> int:
    """The traceback of an exception a plugin raised, then one line; the exit status of a plugin error."""
    traceback.print_exc()
    print(f"tunebench: error: {what} raised {type(exc).__name__}: {exc}", file=sys.stderr)
    return EXIT_PLUGIN_ERROR


def experiment_from_args(args):
    """The experiment of ``run``: the config file or shipped experiment (default: the shipped default), then the flags."""
    from bench.experiment.config import default_experiment_data, experiment_data, parse_experiment, read_toml

    if args.config:
        data = experiment_data(args.config)
    elif args.resume:
        data = read_toml(f"{args.resume}/config.toml")
    else:
        data = default_experiment_data()
    if args.tuners is not None:
        table = data.get("tuners", [])
        if isinstance(table, list) and all(isinstance(t, str) or (isinstance(t, dict) and isinstance(t.get("name"), str))
                                           for t in table):  # fmt: skip
            given = {(t if isinstance(t, str) else t["name"]): t for t in table}
            data["tuners"] = [given.get(name, name) for name in split_list(args.tuners, "--tuners")]
        # anything else is the config's error, which parse_experiment reports
    boxes = data.get("boxes")
    if args.plants is not None:
        data["plants"] = split_specs(args.plants)
    if args.objective is not None:
        data["objectives"] = split_list(args.objective, "--objective")
    if args.objectives:
        scalar = split_list(args.objective, "--objective") if args.objective is not None else []
        data["objectives"] = scalar + [study_from_args(text, "--objectives").split(",") for text in args.objectives]
    if args.controller is not None:
        data["controllers"] = controller_list(args.controller, "--controller")
    if args.constraint:
        from bench.tuning.constraints import constraint_set

        given = {c.metric: c.bound for c in constraint_set(args.constraint)}
        table = data.get("constraints", {})
        if isinstance(table, dict):  # anything else is the config's error, which parse_experiment reports
            data["constraints"] = table | given
    if args.plant_constraints is not None:
        data["plant_constraints"] = args.plant_constraints
    for flag, key in (("seeds", "seeds"), ("first_seed", "first_seed"), ("budget", "budget"), ("n_jobs", "n_jobs"),
                      ("scenario", "scenario"), ("case_timeout", "case_timeout")):  # fmt: skip
        if getattr(args, flag) is not None:
            data[key] = getattr(args, flag)
    if growing_run(args):
        from bench.experiment.growing import extended_data

        data = extended_data(data, tuners=split_list(args.add_tuners, "--add-tuners") if args.add_tuners is not None else [],
                             plants=split_specs(args.add_plants, "--add-plants") if args.add_plants is not None else [],
                             seeds=args.add_seeds or 0,
                             controllers=controller_list(args.add_controllers, "--add-controllers") if args.add_controllers else [],
                             where=f"the experiment of {args.config}" if args.config else "the run")  # fmt: skip
    if args.plants is not None and isinstance(boxes, dict):
        # the config's boxes of the plants left out go with them; an added plant keeps the box the config gives it
        data["boxes"] = boxes_of(data["plants"], boxes)
    return parse_experiment(data).resolved()


def one_plant(spec: str):
    """The plant of ``--plant``; a batch of plants (``ah-batch``) is a one-line error saying where it belongs."""
    from bench.experiment.suite import BATCHES
    from bench.model.registry import make_plant

    if spec.strip() in BATCHES:
        raise UsageError(f"--plant {spec.strip()} is {BATCHES[spec.strip()]}: a run takes it (--plants, or a config's "
                         "plants); give one plant here, such as ah-fotd:T=1")  # fmt: skip
    return make_plant(spec)


def boxes_of(plants: list[str], boxes: dict) -> dict:
    """The entries of a config's ``boxes`` for ``plants`` (batches expanded), and every entry when a spec does not
    parse (``parse_experiment`` names it)."""
    from bench.experiment.suite import canonical_specs

    try:
        kept = set(canonical_specs(plants))
        return {key: box for key, box in boxes.items() if kept.intersection(canonical_specs([key]))}
    except UsageError:
        return boxes


def controller_list(given: list[str], flag: str) -> list[str]:
    """The families of a repeatable ``flag`` whose values may be comma lists, each checked (one-line error naming ``flag``)."""
    families = [item for text in given for item in split_list(text, flag)]
    for name in families:
        try:
            controller_names(name)
        except UsageError as exc:
            raise UsageError(f"{flag}: {exc}") from None
    twice = next((f for f in families if families.count(f) > 1), None)
    if twice is not None:
        raise UsageError(f"{flag}: {twice} is given twice")
    return families


def growing_run(args) -> bool:
    """Whether ``run`` was asked to extend the run it resumes (``--add-tuners/--add-plants/--add-seeds/--add-controllers``)."""
    given = [f for f, v in (("--add-tuners", args.add_tuners), ("--add-plants", args.add_plants),
                            ("--add-seeds", args.add_seeds), ("--add-controllers", args.add_controllers)) if v is not None]  # fmt: skip
    if given and not args.resume:
        raise UsageError(f"{given[0]} extends a finished or interrupted run: give it with --resume DIR")
    return bool(given)


def split_list(text: str, flag: str) -> list[str]:
    """``"a,b"`` -> ``["a", "b"]``; an empty list or item is an error naming ``flag``."""
    if not text.strip():
        raise UsageError(f"{flag} is empty; give at least one name (or leave the flag out for the default)")
    items = [item.strip() for item in text.split(",")]
    if not all(items):
        raise UsageError(f"{flag}: empty item in list {text!r}")
    return items


def split_specs(text: str, flag: str = "--plants") -> list[str]:
    """Plant specs separated by commas, where a spec's own parameters are comma-separated too.

    A comma starts a new spec only before a token that begins with a plant name:
    one with no ``=`` before its first ``:``. So ``stepper:TH=0.001,R=9,ah-fotd:T=1``
    is ``["stepper:TH=0.001,R=9", "ah-fotd:T=1"]``.
    """
    specs: list[str] = []
    for token in split_list(text, flag):
        name = token.partition(":")[0]
        if "=" not in name:
            specs.append(token)
        elif specs and ":" in specs[-1]:
            specs[-1] += "," + token
        else:
            where = f"after {specs[-1]!r}, which has no ':'" if specs else "before any plant name"
            raise UsageError(f"{flag}: parameter {shown(token)} {where}; expected NAME[:key=value,...][,NAME...]")
    return specs


def check_run_flags(args) -> None:
    """Every combination of ``run``'s flags, checked before the experiment is parsed or any folder touched."""
    from pathlib import Path

    from bench.experiment.execution import check_backend

    if args.resume and args.force:
        raise UsageError(f"--resume {args.resume} continues that run; it cannot go with --force")
    if args.retry_errors and not args.resume:
        raise UsageError("--retry-errors runs a run's error cases again: give it with --resume DIR")
    if args.resume and args.out and Path(args.out).resolve() != Path(args.resume).resolve():
        raise UsageError(f"--resume {args.resume} continues the run in that folder; it cannot go with --out {args.out}")
    check_backend(args.backend, args.scheduler)


def cmd_run(args) -> int:
    from pathlib import Path

    from bench.experiment.runner import run_experiment

    check_run_flags(args)
    exp = experiment_from_args(args)
    if args.resume:
        out = Path(args.resume)
    elif args.out:
        out = Path(args.out)
    else:
        import datetime

        out = Path("results") / f"{exp.name}-{datetime.datetime.now().strftime('%Y%m%d-%H%M%S')}"
    run_experiment(exp, out, quiet=args.quiet, force=args.force, resume=bool(args.resume), grow=growing_run(args),
                   allow_code_change=args.allow_code_change, retry_errors=args.retry_errors, backend=args.backend,
                   scheduler=args.scheduler)  # fmt: skip
    write_report(out)
    print_run_summary(out)
    return 0


def cmd_merge(args) -> int:
    from pathlib import Path

    from bench.experiment.growing import merge

    out, missing = merge(Path(args.a), Path(args.b), Path(args.out), force=args.force,
                         allow_code_change=args.allow_code_change)  # fmt: skip
    if missing:
        print(
            f"merged into {out}; it lacks {missing} case(s) neither run holds: run them with tunebench run --resume {shlex.quote(str(out))}"
        )
        return 0
    write_report(out)
    print_run_summary(out)
    return 0


def print_run_summary(out) -> None:
    """Median cost per tuner and plant, and where the report is."""
    import pandas as pd

    from bench.experiment.tradeoff import is_study
    from bench.reporting.entrants import with_entrants
    from bench.reporting.summary import feasible_mask, is_constrained, ranked_cost

    runs = with_entrants(pd.read_parquet(out / "runs.parquet"))
    for objective, part in runs.groupby("objective", sort=False):
        table = part.assign(cost=ranked_cost(part)).pivot_table(index="tuner", columns="plant", values="cost", aggfunc="median",
                                                   sort=False, dropna=False)  # fmt: skip
        what = f"cost (1 - HV/prod(r)) of the trade-off {objective}" if is_study(objective) else objective.upper()
        if "robust_cost" in part and part["robust_cost"].notna().any():
            what = f"robust {what} (over each block's perturbed instances)"
        broken = "; a controller that breaks a constraint counts as inf" if is_constrained(part) else ""
        seeds = part["seed"].nunique()
        print(f"median {what} per tuner and plant ({seeds} seed{'' if seeds == 1 else 's'}{broken}):")
        with pd.option_context("display.width", 250, "display.max_columns", 50):
            print(table.to_string(float_format="{:.4g}".format, na_rep="n/a"))
        applicable = part[part["status"] != "not-applicable"]
        if is_constrained(part) and len(applicable):
            rate = applicable.assign(feasible=feasible_mask(applicable)).pivot_table(
                index="tuner", columns="plant", values="feasible", aggfunc="mean", sort=False)  # fmt: skip
            print("feasible share per tuner and plant (constraints met):")
            with pd.option_context("display.width", 250, "display.max_columns", 50):
                shown = rate.reindex(index=table.index, columns=table.columns)  # an n/a entrant keeps its row
                print(shown.to_string(float_format="{:.0%}".format, na_rep="n/a"))
    failures = runs[runs["status"] == "error"]
    if (runs["status"] == "not-applicable").any():
        print("(n/a: the tuner, or the controller family it was asked to tune, is not applicable to that plant)")
    if len(failures):
        print(f"{len(failures)} case(s) failed; see the report")
    print(f"report: {out / 'report.html'}")


def cmd_report(args) -> int:
    from pathlib import Path

    from bench.experiment import run_folder

    folder = Path(args.folder)
    if not (folder / "runs.parquet").exists() and not (folder / run_folder.MARKER).is_file():
        raise UsageError(f"{shown_path(folder)} holds no runs.parquet: not a finished run folder")
    print(f"report: {write_report(folder, restore=True)}")
    return 0


def write_report(folder, *, restore: bool = False):
    """Build the report of a finished run folder under its writer's lock; returns the report's path.

    With ``restore``, damaged or missing tables are first rebuilt from the stored cases.
    """
    from pathlib import Path

    from bench.experiment import run_folder
    from bench.reporting.report import build_report
    from bench.experiment.runner import restore_tables

    with run_folder.locked(folder, create=False):
        run_folder.check_report_may_write(folder)
        # a killed report's: no other writer is live
        run_folder.remove_temporaries(folder, run=(Path(folder) / run_folder.MARKER).is_file())
        if restore:
            restore_tables(folder)
        return build_report(folder)


def integer(text: str) -> int:
    """argparse type: an integer written plainly (``4_0`` is refused); its range is checked where it is used."""
    try:
        return read_number(text, int)
    except ValueError:
        too_long = unreadable_integer(text)
        raise argparse.ArgumentTypeError(too_long or f"not an integer: {shown(text)}") from None


def unreadable_integer(text: str) -> str | None:
    """What is wrong with ``text`` when it is an integer of more digits than Python reads (the number as written is the
    error, not spelt out again); None otherwise."""
    if PLAIN_INTEGER.fullmatch(text) and len(digits := text.strip().lstrip("+-")) > sys.get_int_max_str_digits():
        return f"an integer of {len(digits)} digits, beyond the {sys.get_int_max_str_digits()} Python reads"
    return None


def count(text: str, lo: int = 0, hi: int | None = None) -> int:
    """argparse type: an integer in ``[lo, hi]`` (default >= 0)."""
    value = integer(text)
    if value < lo:
        raise argparse.ArgumentTypeError(f"must be >= {lo}, got {shown(value)}")
    if hi is not None and value > hi:
        raise argparse.ArgumentTypeError(f"must be <= {hi}, got {shown(value)}")
    return value


def budget_count(text: str) -> int:
    """argparse type: an evaluation budget, 1 to :data:`bench.model.sizes.MAX_BUDGET`."""
    return count(text, 1, MAX_BUDGET)


def nonempty(text: str) -> str:
    """argparse type: a non-blank string (an empty ``--out ''`` would silently mean the default)."""
    if not text.strip():
        raise argparse.ArgumentTypeError("must not be empty")
    return text


def box(text: str) -> tuple[list[float], list[float]]:
    """argparse type: ``KP_LO,KI_LO,KP_HI,KI_HI``, finite gains >= 0 (as ``evaluate`` takes them), with lo < hi."""
    parts = text.split(",")
    if len(parts) != 4:
        raise argparse.ArgumentTypeError(f"expected KP_LO,KI_LO,KP_HI,KI_HI, got {shown(text)}")
    import numpy as np

    from bench.model.contracts import box_fault

    values = [nonnegative(p) for p in parts]
    lo, hi = values[:2], values[2:]
    fault = box_fault(np.array(lo), np.array(hi), 2, gains=True)
    if fault is not None:
        raise argparse.ArgumentTypeError(f"the search box {fault}")
    return lo, hi


def tuner_param(text: str) -> tuple[str, object]:
    """argparse type: ``NAME=VALUE``, the value read as a TOML value (``20``, ``0.5``, ``true``, ``"nearest"``) as a
    config's ``params`` table has it, else as a plainly written number (``.5``), else as the bare word (``nearest``);
    ``none`` is None, for a parameter whose range admits it. A number with ``_`` (``2_0``) is refused."""
    import tomllib

    name, eq, value = text.partition("=")
    name, value = name.strip(), value.strip()
    if not eq or not name.isidentifier() or not value or "\n" in value:
        raise argparse.ArgumentTypeError(f"expected NAME=VALUE, got {shown(text)}")
    if value.lower() in ("none", "true", "false"):
        return name, {"none": None, "true": True, "false": False}[value.lower()]
    if "_" in value and PLAIN_NUMBER.fullmatch(value.replace("_", "")):  # TOML reads 2_0 as 20; a flag is written plainly
        raise argparse.ArgumentTypeError(f"{name}: not a number: {value!r}")
    with contextlib.suppress(ValueError, RecursionError):  # malformed TOML (tomllib.TOMLDecodeError), 4,300 digits, deep nesting
        table = tomllib.loads(f"v = {value}")
        if list(table) == ["v"]:
            return name, table["v"]
    if (too_long := unreadable_integer(value)) is not None:  # int() refuses it, and float() would make it inf
        raise argparse.ArgumentTypeError(f"{name}: {too_long}")
    for number in (int, float):
        with contextlib.suppress(ValueError):
            return name, read_number(value, number)
    return name, value


def tuner_params(items) -> dict:
    """The ``--param`` items as a dict; a name given twice is a one-line error."""
    params: dict = {}
    for name, value in items or ():
        if name in params:
            raise UsageError(f"--param: {name} is given twice")
        params[name] = value
    return params


def json_plain(obj):
    """``json.dumps`` fallback for numpy values a tuner may leave in ``extra``."""
    return obj.tolist() if hasattr(obj, "tolist") else str(obj)


def tune_record(args) -> dict:
    """Run one tuner on the nominal plant and return the ``tune`` record.

    ``cost`` is the objective recomputed for the proposed controller by the
    metrics of ``evaluate`` (``metrics``), so the two commands always agree;
    ``kp`` and ``ki`` are the base gains of a scheduled controller.
    """
    from bench.experiment import seeding
    from bench.experiment.runner import untunable
    from bench.tuning.problem import problem_for
    from bench.model.registry import make_tuner
    from bench.tuning.run_tuner import run_tuner

    plant = one_plant(args.plant)
    tuner = make_tuner(args.tuner, **tuner_params(args.param))
    families = [tuner.controller] if args.controller is None else controller_list([args.controller], "--controller")
    if len(families) > 1:
        raise UsageError(f"--controller: tune tunes one family, got {', '.join(families)}")
    family = families[0]
    reason = untunable(tuner, family)
    if reason is not None:
        raise UsageError(f"--controller {family}: {reason}")
    other = None if family == tuner.controller else family
    check_batch(args.budget)
    constraints = constraints_from_args(args, plant)
    inst = plant.instance()
    if args.box:
        inst = inst.with_bounds(*args.box)
    check_constraint_flags(args, constraints, inst)
    study = study_from_args(args.objectives, "--objectives") if args.objectives else None
    objective = study or args.objective
    # the same stream as the case (tuner, plant, objective, seed, controller) of a run with root seed 0
    rng = seeding.tuner_rng(0, args.seed, plant.spec, objective, args.tuner, other)
    if study:
        from bench.experiment.runner import study_result
        from bench.experiment.tradeoff import fixed_normalisation, study_problem
        from bench.tuning.front import tune_front

        problem = study_problem(tuner, inst, study, budget=args.budget, scenario=args.scenario, constraints=constraints,
                                controller=other)  # fmt: skip
        # the family's box, not the tuner's own: every tuner is scored on one scale
        scale = fixed_normalisation(inst, study, problem.controller, scenario=args.scenario, constraints=constraints)
        result, front = study_result(tune_front(tuner, problem, rng), problem, scale)
    else:
        problem = problem_for(tuner, inst, objective=args.objective, budget=args.budget, scenario=args.scenario,
                              constraints=constraints, controller=other)  # fmt: skip
        result = run_tuner(tuner, problem, rng)
    record = {"tuner": args.tuner, "params": tuner.get_params(), "plant": plant.spec, "objective": objective,
              "scenario": args.scenario, "seed": args.seed, "budget": args.budget, "n_evals": result.n_evals,
              "kp": None, "ki": None, "family": None, "controller": None, "cost": math.inf, "status": result.status,
              "message": result.message, "traceback": result.traceback, "wall_time_s": result.wall_time_s,
              "extra": result.extra, "metrics": None}  # fmt: skip
    if constraints:
        record["feasible"] = False
    if result.controller is not None:
        record.update(kp=result.controller.kp, ki=result.controller.ki, family=result.controller.kind,
                      controller=result.controller.as_dict())  # fmt: skip
        try:
            metrics = evaluation_record(plant.spec, inst, result.controller, horizon=None, dt=None,
                                        scenario=args.scenario, constraints=constraints)  # fmt: skip
        except NotRepresentable as exc:  # gains of a --box far beyond any plant's: the tuner's work is kept, and why
            record.update(status="error", message=str(exc), traceback="")
        else:
            if constraints:
                record["feasible"] = metrics["feasible"]
            record.update(cost=metrics[args.objective.upper()] if not study else front["cost"], metrics=metrics)
    if study:
        points = json.loads(front["front"])
        record.update(cost=front["cost"], hypervolume=front["hypervolume"], knee=points["knee"],
                      front=[{"gains": dict(zip(points["params"], x)), "criteria": dict(zip(points["criteria"], f))}
                             for x, f in zip(points["X"], points["F"])])  # fmt: skip
    return record


def study_from_args(text: str, flag: str) -> str:
    """The study (its canonical criteria, comma-joined) of a flag's ``itse,iae@load,Ms``; a one-line error naming ``flag``."""
    from bench.experiment.tradeoff import study_name

    try:
        return study_name(text)
    except UsageError as exc:
        raise UsageError(f"{flag}: {exc}") from None


def isolated_tune_record(args) -> dict:
    """:func:`tune_record` in a supervised child process: a crash, an exit or a timeout is an ``error`` record.

    The tuner's own output goes to stderr, so ``--json`` stays one JSON object.
    """
    from bench.experiment.config import default_case_timeout
    from bench.experiment.isolation import ChildFailure, call_in_child

    def child() -> bytes:
        try:
            return json.dumps({"record": tune_record(args)}, default=json_plain).encode()
        except UsageError as exc:  # bad input stays a one-line usage error
            return json.dumps({"usage_error": str(exc)}).encode()

    out = call_in_child(child, timeout=args.case_timeout or default_case_timeout(args.budget))
    if not isinstance(out, ChildFailure):
        answer = json.loads(out)
        if "usage_error" in answer:
            raise UsageError(answer["usage_error"])
        return answer["record"]
    return {"tuner": args.tuner, "params": None, "plant": args.plant, "objective": args.objectives or args.objective, "scenario": args.scenario,
            "seed": args.seed, "budget": args.budget, "n_evals": 0, "kp": None, "ki": None, "family": None, "controller": None,
            "cost": math.inf, "status": "error", "message": out.message, "traceback": out.traceback, "wall_time_s": None,
            "extra": {}, "metrics": None}  # fmt: skip


def cmd_tune(args) -> int:
    """Exit status 0 for ``ok`` and ``not-applicable``, 1 for a tuner error."""
    from bench.tuning.problem import check_objective

    if args.objective is not None:
        check_objective(args.objective)  # a wrong name is refused first, with --objectives too
        if args.objectives is not None:
            raise UsageError("--objective and --objectives: give one (the study's criteria name its objectives)")
    args.objective = args.objective or "itse"
    record = isolated_tune_record(args)
    if args.json:
        print(json.dumps(record, default=json_plain))
    else:
        print_record(tune_text(record), exact=record["controller"] or ())
        if record["traceback"]:
            print(record["traceback"])
        if "front" in record:
            knee = f"knee: point {record['knee']}" if record["front"] else "no feasible point"
            print(f"front ({len(record['front'])} points; {knee}):")
            for i, point in enumerate(record["front"]):
                gains = (f"{k}={v!r}" for k, v in point["gains"].items())  # every digit, as the controller's above
                print(f"  {i:3d}  " + "  ".join([*gains, *(f"{k}={v:.6g}" for k, v in point["criteria"].items())]))
        if record["metrics"]:
            print("metrics:")
            shown = ("plant", "scenario", "controller", *record["controller"])  # already in the record above
            print_evaluation({k: v for k, v in record["metrics"].items() if k not in shown and k != "feasible"})
    return EXIT_PLUGIN_ERROR if record["status"] == "error" else 0


TUNE_TEXT_HEAD = ("tuner", "plant", "objective", "scenario", "seed", "budget", "n_evals")


def tune_text(record: dict) -> dict:
    """The flat part of a ``tune`` record as the text output shows it: the case, the controller's family and every one
    of its parameters (family ``none`` without a controller), then the outcome."""
    controller = record["controller"] or {}
    # kp, ki: in the controller; the family: its name
    nested = ("kp", "ki", "family", "params", "controller", "extra", "metrics", "traceback", "front")
    return {**{k: record[k] for k in TUNE_TEXT_HEAD}, "controller": record["family"] or "none",
            **controller, **{k: v for k, v in record.items() if k not in (*TUNE_TEXT_HEAD, *nested)}}  # fmt: skip


def cmd_case(args) -> int:
    """Run one case of an experiment again, as its run ran it; in a run folder, say whether it reproduces the stored row.

    Exit status 0 whatever the comparison says (a row that differs is a finding, not bad input), 1 for an error row.
    """
    from pathlib import Path

    from bench.experiment import run_folder
    from bench.experiment.execution import close_case_server, supervised_case
    from bench.experiment.growing import result_differences

    from bench.experiment.runner import tuner_entry
    from bench.model.controllers import CONTROLLER_PARAMS
    from bench.model.registry import make_tuner

    exp = experiment_of(args.source, "case")
    case = one_case(exp, args)
    make_tuner(case.tuner, **tuner_entry(case, exp).params)  # a tuner no longer installed is one line, not an error row
    try:
        row, history = supervised_case(case, exp)
    finally:
        close_case_server()
    record = {"case": case.key, "row": row}
    folder = Path(args.source)
    if (folder / run_folder.MARKER).is_file():
        try:
            stored = run_folder.read_case(folder / run_folder.CASES_DIR, case)
        except ValueError as exc:  # an unusable stored case: named, and left where it is
            record.update(stored="unusable", message=str(exc))
        else:
            differences = None if stored is None else result_differences(stored, (row, history))
            record["stored"] = "absent" if differences is None else "different" if differences else "same"
            if differences:
                record["differences"] = differences
    if args.json:
        print(dumps(record))
    else:
        gains = CONTROLLER_PARAMS.get(str(row.get("controller")), ("kp", "ki"))  # the case family's parameters, every digit
        shown = ("tuner", "plant", "objective", "seed", "controller", *gains, "cost", "feasible", "status", "message")
        print_record({k: row[k] for k in shown if k in row}, exact=gains)
        if "stored" in record:
            print({"same": "stored row: reproduced (every column but timing and provenance, and the history)",
                   "absent": "stored row: none (the run has not finished this case)",
                   "unusable": f"stored row: unusable ({record.get('message')})",
                   "different": f"stored row: DIFFERS in {', '.join(record.get('differences', []))}"}[record["stored"]])  # fmt: skip
    return EXIT_PLUGIN_ERROR if row.get("status") == "error" else 0


def one_case(exp, args):
    """The case of ``exp`` that ``--tuner``, ``--plant``, ``--seed`` and (when the experiment has several)
    ``--objective`` and ``--controller`` name; a one-line error naming what does not match."""
    from bench.experiment.runner import cases, own_family

    spec = one_plant(args.plant).spec
    every = cases(exp)
    chosen = [c for c in every if c.tuner == args.tuner and c.plant == spec and c.seed == args.seed
              and (args.objective is None or c.objective == args.objective)
              and (args.controller is None or (c.controller or own_family(c.tuner)) == args.controller)]  # fmt: skip
    if len(chosen) == 1:
        return chosen[0]
    if chosen:  # several objectives or families
        objectives = sorted({c.objective for c in chosen})
        flag, values = (
            ("--objective", objectives)
            if len(objectives) > 1
            else ("--controller", sorted({c.controller or own_family(c.tuner) for c in chosen}))
        )
        raise UsageError(f"experiment {exp.name!r} has {len(chosen)} such cases: give {flag} ({', '.join(values)})")
    families = sorted({c.controller or own_family(c.tuner) for c in every})
    for flag, given, known, what in (("--tuner", args.tuner, [e.name for e in exp.tuners], "tuners"),
                                     ("--plant", spec, exp.plants, "plants"),
                                     ("--seed", args.seed, list(exp.seed_numbers()), "seeds"),
                                     ("--objective", args.objective, exp.objective_names, "objectives"),
                                     ("--controller", args.controller, families, "controller families")):  # fmt: skip
        if given is not None:
            check_among(exp, flag, given, known, what)
    raise UsageError(f"experiment {exp.name!r} has no case of tuner {args.tuner} on {spec} with these settings")


def cmd_export(args) -> int:
    from pathlib import Path

    from bench.reporting.export import export

    written = export(Path(args.folder), args.format, Path(args.out))
    print(f"{len(written)} dataset(s) written to {args.out}")
    return 0


def reference_record(args) -> dict:
    """The ``reference`` record: the block's reference fixed PI, from the user cache or computed now."""
    from bench.experiment import seeding
    from bench.tuning.problem import check_objective
    from bench.experiment.reference import PROCEDURE_VERSION, instance_key, reference_for
    from bench.tuning.constraints import describe

    check_objective(args.objective)
    plant = one_plant(args.plant)
    # --seed N: the perturbed instance of seed N in a run with root seed 0
    constraints = constraints_from_args(args, plant)
    inst = plant.instance(None if args.seed is None else seeding.plant_rng(0, args.seed, plant.spec))
    if args.box:  # a run's [boxes] entry for the plant
        inst = inst.with_bounds(*args.box)
    check_constraint_flags(args, constraints, inst)
    ref, cached = reference_for(inst, args.objective, args.scenario, constraints)
    return {"plant": plant.spec, "instance": "nominal" if args.seed is None else f"seed {args.seed}",
            "objective": args.objective, "scenario": args.scenario, "constraints": describe(constraints),
            "kp": ref.kp, "ki": ref.ki, "cost": ref.cost,
            "n_evals": ref.n_evals, "procedure": PROCEDURE_VERSION, "cached": cached,
            "key": instance_key(inst, args.objective, args.scenario, constraints),
            "box": [inst.bounds[0].tolist(), inst.bounds[1].tolist()]}  # fmt: skip


def cmd_reference(args) -> int:
    try:
        record = reference_record(args)
    except UsageError:
        raise
    except Exception as exc:  # noqa: BLE001 - a plant plugin's instance or model (or the engine): the traceback says which
        return plugin_failure(f"the reference on plant {args.plant}", exc)
    if args.json:
        print(dumps(record))
    else:
        print_record({k: v for k, v in record.items() if k != "box"}, exact=("kp", "ki"))
    return 0


def cmd_perf(args) -> int:
    from bench import perf

    return perf.main(json_out=args.json, quick=args.quick)


def add_constraint_flags(p) -> None:
    """``--constraint`` (repeatable) and ``--plant-constraints`` of ``evaluate``, ``tune`` and ``reference``."""
    p.add_argument("--constraint", action="append", metavar="METRIC<=BOUND",
                   help="e.g. 'Ms<=1.4' or 'phase_margin_deg>=45' (repeatable); metrics: Ms, Mt, Mks, gain_margin, "
                        "phase_margin_deg, peak_u, overshoot_pct, undershoot_pct")  # fmt: skip
    p.add_argument(
        "--plant-constraints",
        dest="plant_constraints",
        action="store_true",
        help="add the plant's default constraint set (a --constraint on the same metric wins)",
    )


def build_parser() -> Parser:
    parser = Parser(prog="tunebench", description="Benchmark PI controller tuning methods.")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=Parser)

    p = sub.add_parser("list", help="registered plants and tuners")
    p.add_argument("--json", action="store_true")
    p.add_argument("--verbose", action="store_true", help="import each plugin: its parameters, defaults and valid ranges")
    p.set_defaults(func=cmd_list)

    p = sub.add_parser("evaluate", help="metrics of a controller on a plant")
    p.add_argument("--plant", required=True, metavar="SPEC", help="NAME[:key=value,...]")
    p.add_argument("--controller", default="pi", metavar="KIND", help="controller family: pi (default), pidf, pid2, fuzzy-pi")
    p.add_argument("--gains", metavar="NAME=VALUE,...", help="the family's parameters, e.g. kp=20,ki=40,ke=3,kec=0.008")
    p.add_argument("--kp", type=nonnegative, help="PI shorthand: --kp KP --ki KI")
    p.add_argument("--ki", type=nonnegative)
    p.add_argument("--horizon", type=positive)
    p.add_argument("--dt", type=positive)
    p.add_argument("--scenario", choices=["servo", "load"], help="servo (default) or load")
    add_constraint_flags(p)
    p.add_argument("--experiment", metavar="CONFIG.toml|NAME|DIR",
                   help="judge the controller on a block of this experiment (a config, a shipped experiment or a run "
                        "folder) as its runs do: the block's instance, its constraints and scenario, its robust cost")  # fmt: skip
    p.add_argument("--seed", type=count, help="the block's seed (with --experiment)")
    p.add_argument("--instance", type=count, metavar="K",
                   help="the K-th of the robust cost's instances (0-based) instead of the block's own")  # fmt: skip
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=cmd_evaluate)

    p = sub.add_parser("run", help="run a benchmark experiment (default: the shipped one)")
    p.add_argument("config", nargs="?", metavar="CONFIG.toml|NAME",
                   help="an experiment file, or the name of a shipped one: default, unconstrained, pid, tradeoffs, tradeoffs3")  # fmt: skip
    p.add_argument("--tuners", metavar="A,B", help="tuner names (default: every registered tuner made for scalar problems)")
    p.add_argument("--plants", metavar="A,B", help="plant specs (default: the built-in suite)")
    p.add_argument("--objective", metavar="NAME[,NAME]", help="ise, iae, itae or itse")
    p.add_argument("--objectives", action="append", metavar="CRITERION,CRITERION[,...]",
                   help="a multi-objective study, e.g. itse,iae@load,Ms (repeatable; with them, the objectives are these "
                        "studies and the --objective names)")  # fmt: skip
    p.add_argument("--controller", action="append", metavar="FAMILY[,FAMILY]",
                   help="controller families every tuner tunes (repeatable; replaces the config's controllers; "
                        "default: each tuner its own)")  # fmt: skip
    p.add_argument("--scenario", choices=["servo", "load"])
    p.add_argument("--constraint", action="append", metavar="METRIC<=BOUND",
                   help="a constraint on every plant, e.g. 'Ms<=1.4' (repeatable; replaces the config's on that metric)")  # fmt: skip
    p.add_argument("--plant-constraints", dest="plant_constraints", action=argparse.BooleanOptionalAction, default=None,
                   help="add each plant's default constraint set (default: the config's plant_constraints)")  # fmt: skip
    p.add_argument("--seeds", type=integer)
    p.add_argument("--first-seed", dest="first_seed", type=integer, metavar="N",
                   help="the seeds are N .. N+seeds-1 (default 0): a slice of the seeds, to merge later")  # fmt: skip
    p.add_argument("--budget", type=integer)
    p.add_argument("--n-jobs", dest="n_jobs", type=integer)
    p.add_argument("--case-timeout", dest="case_timeout", type=timeout_seconds, metavar="SECONDS",
                   help="stop a case after this long (an error row); default 60 s + 0.25 s per evaluation")  # fmt: skip
    p.add_argument("--out", metavar="DIR", type=nonempty)
    p.add_argument("--resume", metavar="DIR", type=nonempty, help="run only the missing cases of the run in DIR")
    p.add_argument("--force", action="store_true", help="overwrite a non-empty output folder")
    p.add_argument("--add-tuners", dest="add_tuners", metavar="A,B", help="with --resume: add these tuners to the run")
    p.add_argument("--add-plants", dest="add_plants", metavar="A,B", help="with --resume: add these plant specs to the run")
    p.add_argument("--add-seeds", dest="add_seeds", type=lambda t: count(t, 1), metavar="N",
                   help="with --resume: add N seeds after the run's last one")  # fmt: skip
    p.add_argument("--add-controllers", dest="add_controllers", action="append", metavar="FAMILY[,FAMILY]",
                   help="with --resume: add these controller families to the run")  # fmt: skip
    p.add_argument("--allow-code-change", dest="allow_code_change", action="store_true",
                   help="resume although the code fingerprint changed since the run started")  # fmt: skip
    p.add_argument("--retry-errors", dest="retry_errors", action="store_true",
                   help="with --resume: run the cases whose status is error again (their files kept in quarantine/)")  # fmt: skip
    p.add_argument(
        "--backend", choices=["loky", "dask"], default="loky", help="joblib backend (dask: pip install 'tunebench[dist]')"
    )
    p.add_argument("--scheduler", metavar="tcp://HOST:PORT", help="a running Dask scheduler (default: a LocalCluster)")
    p.add_argument("--quiet", action="store_true", help="no progress bar and no notes (warnings and errors still print)")
    p.set_defaults(func=cmd_run)

    p = sub.add_parser("report", help="rebuild tables, statistics, figures and report of a run folder")
    p.add_argument("folder", metavar="DIR", type=nonempty)
    p.set_defaults(func=cmd_report)

    p = sub.add_parser("merge", help="merge two run folders of the same settings (e.g. two slices of the seeds)")
    p.add_argument("a", metavar="A", type=nonempty)
    p.add_argument("b", metavar="B", type=nonempty)
    p.add_argument("--out", required=True, metavar="DIR", type=nonempty)
    p.add_argument("--force", action="store_true", help="overwrite the run folder DIR")
    p.add_argument("--allow-code-change", dest="allow_code_change", action="store_true",
                   help="merge runs whose cases were computed by different code")  # fmt: skip
    p.set_defaults(func=cmd_merge)

    p = sub.add_parser("export", help="write a run folder's data for another tool (IOHprofiler)")
    p.add_argument("folder", metavar="DIR", type=nonempty)
    p.add_argument("--format", required=True, choices=["ioh"])
    p.add_argument("out", metavar="OUT", type=nonempty)
    p.set_defaults(func=cmd_export)

    p = sub.add_parser("tune", help="tune a controller for a plant with one tuner")
    p.add_argument("--tuner", required=True, metavar="NAME")
    p.add_argument("--param", action="append", type=tuner_param, metavar="NAME=VALUE",
                   help="a tuner hyper-parameter, as in a config's params (repeatable), e.g. n_particles=20")  # fmt: skip
    p.add_argument("--plant", required=True, metavar="SPEC", help="NAME[:key=value,...]")
    p.add_argument("--objective", help="ise, iae, itae or itse (default itse)")
    p.add_argument("--objectives", metavar="CRITERION,CRITERION[,...]", type=nonempty,
                   help="a multi-objective problem instead, e.g. itse,iae@load,Ms: prints the front and its hypervolume")  # fmt: skip
    p.add_argument("--budget", default=DEFAULT_BUDGET, type=budget_count,
                   help=f"objective evaluations (default {DEFAULT_BUDGET}, at most {MAX_BUDGET})")  # fmt: skip
    p.add_argument("--seed", default=0, type=count)
    p.add_argument("--scenario", default="servo", choices=["servo", "load"])
    p.add_argument("--controller", metavar="FAMILY", help="the controller family to tune (default: the tuner's own)")
    p.add_argument("--box", type=box, metavar="KP_LO,KI_LO,KP_HI,KI_HI", help="PI search box (default: the plant's)")
    add_constraint_flags(p)
    p.add_argument("--case-timeout", dest="case_timeout", type=timeout_seconds, metavar="SECONDS",
                   help="stop the tuner after this long (status error); default 60 s + 0.25 s per evaluation")  # fmt: skip
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=cmd_tune)

    p = sub.add_parser(
        "case", help="run one case of an experiment again, as its run did; in a run folder, compare it with the stored row"
    )
    p.add_argument("source", metavar="DIR|CONFIG.toml|NAME", help="a run folder, a config file or a shipped experiment")
    p.add_argument("--tuner", required=True)
    p.add_argument("--plant", required=True, metavar="SPEC")
    p.add_argument("--seed", required=True, type=count)
    p.add_argument("--objective", help="the case's objective, when the experiment has several")
    p.add_argument("--controller", metavar="FAMILY", help="the family tuned, when the experiment tunes several")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=cmd_case)

    p = sub.add_parser("reference", help="the reference cost of a plant instance: the best (feasible) fixed PI in its box")
    p.add_argument("--plant", required=True, metavar="SPEC", help="NAME[:key=value,...]")
    p.add_argument("--objective", default="itse", help="ise, iae, itae or itse (default itse)")
    p.add_argument("--scenario", default="servo", choices=["servo", "load"])
    p.add_argument(
        "--seed", type=count, help="the perturbed instance of seed N (root seed 0), as a run has it (default: nominal)"
    )
    p.add_argument("--box", type=box, metavar="KP_LO,KI_LO,KP_HI,KI_HI", help="PI box (default: the plant's)")
    add_constraint_flags(p)
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=cmd_reference)

    p = sub.add_parser("perf", help="time the simulation engine against python-control")
    p.add_argument("--json", action="store_true")
    p.add_argument("--quick", action="store_true")
    p.set_defaults(func=cmd_perf)
    return parser


def plugin_warning_lines(fallback):
    """A ``warnings.formatwarning`` that shows a plugin's warning as one line and leaves any other to ``fallback``.

    A plugin's warning is about the plugin, so the framework's source line it would quote says nothing.
    """
    from bench.model.errors import PluginWarning

    def formatwarning(message, category, filename, lineno, line=None) -> str:
        if issubclass(category, PluginWarning):
            return f"tunebench: warning: {message}\n"
        return fallback(message, category, filename, lineno, line)

    return formatwarning


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``tunebench`` console script."""
    previous = warnings.formatwarning
    warnings.formatwarning = plugin_warning_lines(previous)
    try:
        return run_command(argv)
    finally:
        warnings.formatwarning = previous


def run_command(argv: list[str] | None) -> int:
    """Parse ``argv`` and run its command; an error is one line and an exit status (:func:`main`)."""
    try:
        args = build_parser().parse_args(argv)
        code = args.func(args)
        sys.stdout.flush()  # here, so that a closed pipe or a full disk is caught below rather than at interpreter exit
        return code
    except UsageError as exc:
        message = str(exc)
        print(message if message.startswith("tunebench") else f"tunebench: error: {message}", file=sys.stderr)
        return EXIT_USAGE
    except RunAborted as exc:
        print(f"tunebench: error: {exc}", file=sys.stderr)
        return EXIT_ABORTED
    except KeyboardInterrupt as exc:
        if not getattr(exc, "reported", False):  # a run's own line already said so, with how to resume
            print("tunebench: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:
        # the reader went away (`tunebench list | head -1`): stop quietly, and keep the interpreter's
        # final flush of stdout from raising again
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return EXIT_BROKEN_PIPE
    except OSError as exc:
        if exc.errno == errno.ENAMETOOLONG:  # a path given on the command line or in a config (the names the code
            # builds are bounded: cases by hash, figures and exports by figures.slug)
            named = f": {shown_path(exc.filename)}" if exc.filename is not None else ""
            print(f"tunebench: error: {exc.strerror}{named}", file=sys.stderr)
            return EXIT_USAGE
        if exc.errno != errno.ENOSPC:
            raise
        print(f"tunebench: error: cannot write the output: {exc.strerror}", file=sys.stderr)
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())  # the unflushed rest goes nowhere, quietly
        return EXIT_USAGE


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
