"""The ``tunebench`` command line.

Bad input (an unknown name, a malformed spec, a non-finite number) is one line
on stderr and exit status 2, never a traceback.
"""

from __future__ import annotations

import argparse
import json
import math
import sys

from bench.errors import RunAborted, UsageError

EXIT_USAGE = 2
EXIT_ABORTED = 1


class Parser(argparse.ArgumentParser):
    """argparse with one-line errors."""

    def error(self, message: str) -> None:  # type: ignore[override]
        raise UsageError(f"{self.prog}: {message}")


def finite(text: str) -> float:
    """argparse type: a finite float."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"must be finite, got {text!r}")
    return value


def nonnegative(text: str) -> float:
    """argparse type: a finite float >= 0."""
    value = finite(text)
    if value < 0:
        raise argparse.ArgumentTypeError(f"must be >= 0, got {text!r}")
    return value


def positive(text: str) -> float:
    """argparse type: a finite float > 0."""
    value = finite(text)
    if value <= 0:
        raise argparse.ArgumentTypeError(f"must be > 0, got {text!r}")
    return value


def dumps(obj) -> str:
    """JSON with ``Infinity`` for infinite costs (Python's and pandas' readers accept it)."""
    return json.dumps(obj, sort_keys=False)


def print_record(record: dict) -> None:
    """A flat record as an aligned two-column table."""
    width = max(len(k) for k in record)
    for key, value in record.items():
        text = f"{value:.6g}" if isinstance(value, float) else str(value)
        print(f"{key:<{width}}  {text}")


# --------------------------------------------------------------------------- commands


def cmd_list(args) -> int:
    from bench import registry

    if args.json:  # names come from the plugins' metadata: no plugin is imported
        print(dumps({"plants": registry.names("plant"), "tuners": registry.names("tuner")}))
        return 0
    plants = registry.plants()
    tuners = registry.tuners()
    for title, table in (("plants", plants), ("tuners", tuners)):
        print(f"{title}:")
        width = max((len(n) for n in table), default=0)
        for name, cls in table.items():
            params = getattr(cls, "parameters", None)
            keys = f"  [{', '.join(params())}]" if params and params() else ""
            print(f"  {name:<{width}}  {cls.describe()}{keys}")
    return 0


def evaluation_record(spec: str, inst, controller, *, horizon, dt, scenario) -> dict:
    """The JSON record of ``evaluate``: plant, gains, window, every metric."""
    from bench.margins import margin_record
    from bench.metrics import evaluate_controller

    record = {"plant": spec, "kp": controller.kp, "ki": controller.ki, "scenario": scenario,
              "horizon": inst.horizon if horizon is None else horizon, "dt": inst.dt if dt is None else dt}  # fmt: skip
    record.update(evaluate_controller(inst, controller, horizon=horizon, dt=dt, scenario=scenario))
    record.update(margin_record(inst, controller))
    return record


def cmd_evaluate(args) -> int:
    from bench.contracts import Controller
    from bench.registry import make_plant

    plant = make_plant(args.plant)
    inst = plant.instance()
    if args.dt is not None and args.horizon is not None and args.dt >= args.horizon:
        raise UsageError(f"--dt ({args.dt:g}) must be smaller than --horizon ({args.horizon:g})")
    try:
        record = evaluation_record(plant.spec, inst, Controller("pi", (args.kp, args.ki)),
                                   horizon=args.horizon, dt=args.dt, scenario=args.scenario)  # fmt: skip
    except ValueError as exc:  # e.g. a dt that does not divide the plant's delay
        raise UsageError(str(exc)) from None
    if args.json:
        print(dumps(record))
    else:
        print_record(record)
    return 0


def experiment_from_args(args):
    """The experiment of ``run``: the config file (or the shipped default), then the flags."""
    from bench.config import default_experiment_data, parse_experiment, read_toml

    if args.config:
        data = read_toml(args.config)
    elif args.resume:
        data = read_toml(f"{args.resume}/config.toml")
    else:
        data = default_experiment_data()
    if args.tuners:
        given = {(t if isinstance(t, str) else t.get("name")): t for t in data.get("tuners", [])}
        data["tuners"] = [given.get(name, name) for name in split_list(args.tuners)]
    if args.plants:
        data["plants"] = split_list(args.plants)
    if args.objective:
        data["objectives"] = split_list(args.objective)
    for flag, key in (("seeds", "seeds"), ("budget", "budget"), ("n_jobs", "n_jobs"), ("scenario", "scenario"),
                      ("case_timeout", "case_timeout")):  # fmt: skip
        if getattr(args, flag) is not None:
            data[key] = getattr(args, flag)
    return parse_experiment(data).resolved()


def split_list(text: str) -> list[str]:
    """``"a,b"`` -> ``["a", "b"]``; an empty item is an error."""
    items = [item.strip() for item in text.split(",")]
    if not all(items):
        raise UsageError(f"empty item in list {text!r}")
    return items


def cmd_run(args) -> int:
    from pathlib import Path

    from bench.runner import run_experiment

    exp = experiment_from_args(args)
    if args.resume:
        out = Path(args.resume)
    elif args.out:
        out = Path(args.out)
    else:
        import datetime

        out = Path("results") / f"{exp.name}-{datetime.datetime.now().strftime('%Y%m%d-%H%M%S')}"
    run_experiment(exp, out, quiet=args.quiet, force=args.force, resume=bool(args.resume),
                   backend=args.backend, scheduler=args.scheduler)  # fmt: skip
    print_run_summary(out)
    return 0


def print_run_summary(out) -> None:
    """Median cost per tuner and plant, and where the report is."""
    import pandas as pd

    runs = pd.read_parquet(out / "runs.parquet")
    for objective, part in runs.groupby("objective", sort=False):
        cost = part["cost"].where(part["status"] != "not-applicable")
        table = part.assign(cost=cost).pivot_table(index="tuner", columns="plant", values="cost", aggfunc="median",
                                                   sort=False, dropna=False)  # fmt: skip
        print(f"median {objective.upper()} per tuner and plant ({part['seed'].nunique()} seeds):")
        with pd.option_context("display.width", 250, "display.max_columns", 50):
            print(table.to_string(float_format="{:.4g}".format, na_rep="n/a"))
    failures = runs[runs["status"] == "error"]
    if (runs["status"] == "not-applicable").any():
        print("(n/a: the tuner is not applicable to that plant)")
    if len(failures):
        print(f"{len(failures)} case(s) failed; see the report")
    print(f"report: {out / 'report.html'}")


def cmd_report(args) -> int:
    from pathlib import Path

    from bench.report import build_report

    folder = Path(args.folder)
    if not (folder / "runs.parquet").exists():
        raise UsageError(f"{folder} holds no runs.parquet: not a finished run folder")
    print(f"report: {build_report(folder)}")
    return 0


def count(text: str) -> int:
    """argparse type: an integer >= 0."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not an integer: {text!r}") from None
    if value < 0:
        raise argparse.ArgumentTypeError(f"must be >= 0, got {text!r}")
    return value


def box(text: str) -> tuple[list[float], list[float]]:
    """argparse type: ``KP_LO,KI_LO,KP_HI,KI_HI``, finite, with lo < hi."""
    parts = text.split(",")
    if len(parts) != 4:
        raise argparse.ArgumentTypeError(f"expected KP_LO,KI_LO,KP_HI,KI_HI, got {text!r}")
    values = [finite(p) for p in parts]
    lo, hi = values[:2], values[2:]
    if not all(a < b for a, b in zip(lo, hi)):
        raise argparse.ArgumentTypeError(f"need lo < hi on each axis, got lo={lo}, hi={hi}")
    return lo, hi


def json_plain(obj):
    """``json.dumps`` fallback for numpy values a tuner may leave in ``extra``."""
    return obj.tolist() if hasattr(obj, "tolist") else str(obj)


def tune_record(args) -> dict:
    """Run one tuner on the nominal plant and return the ``tune`` record.

    ``cost`` is the objective recomputed for the proposed controller by the
    metrics of ``evaluate`` (``metrics``), so the two commands always agree;
    ``kp`` and ``ki`` are the base gains of a scheduled controller.
    """
    from bench import seeding
    from bench.problems import Problem
    from bench.registry import make_plant, make_tuner
    from bench.tuning import run_tuner

    plant = make_plant(args.plant)
    tuner = make_tuner(args.tuner)
    inst = plant.instance()
    if args.box:
        inst = inst.with_bounds(*args.box)
    problem = Problem(inst, objective=args.objective, budget=args.budget, bounds=tuner.search_box(inst),
                      controller=tuner.controller, scenario=args.scenario)  # fmt: skip
    # the same stream as the case (tuner, plant, objective, seed) of a run with root seed 0
    result = run_tuner(tuner, problem, seeding.tuner_rng(0, args.seed, plant.spec, args.objective, args.tuner))
    record = {"tuner": args.tuner, "params": tuner.get_params(), "plant": plant.spec, "objective": args.objective,
              "scenario": args.scenario, "seed": args.seed, "budget": args.budget, "n_evals": result.n_evals,
              "kp": None, "ki": None, "controller": None, "cost": math.inf, "status": result.status,
              "message": result.message, "wall_time_s": result.wall_time_s, "extra": result.extra, "metrics": None}  # fmt: skip
    if result.controller is not None:
        metrics = evaluation_record(plant.spec, inst, result.controller, horizon=None, dt=None, scenario=args.scenario)
        record.update(kp=result.controller.kp, ki=result.controller.ki, controller=result.controller.as_dict(),
                      cost=metrics[args.objective.upper()], metrics=metrics)  # fmt: skip
    return record


def isolated_tune_record(args) -> dict:
    """:func:`tune_record` in a supervised child process: a crash, an exit or a timeout is an ``error`` record.

    The tuner's own output goes to stderr, so ``--json`` stays one JSON object.
    """
    from bench.config import default_case_timeout
    from bench.isolation import ChildFailure, call_in_child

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
    return {"tuner": args.tuner, "params": None, "plant": args.plant, "objective": args.objective, "scenario": args.scenario,
            "seed": args.seed, "budget": args.budget, "n_evals": 0, "kp": None, "ki": None, "controller": None,
            "cost": math.inf, "status": "error", "message": out.message, "wall_time_s": None, "extra": {},
            "metrics": None}  # fmt: skip


def cmd_tune(args) -> int:
    """Exit status 0 for ``ok`` and ``not-applicable``, 1 for a tuner error."""
    record = isolated_tune_record(args)
    if args.json:
        print(json.dumps(record, default=json_plain))
    else:
        print_record({k: v for k, v in record.items() if k not in ("params", "controller", "extra", "metrics")})
        if record["metrics"]:
            print("metrics:")
            print_record({k: v for k, v in record["metrics"].items() if k not in ("plant", "kp", "ki", "scenario")})
    return 1 if record["status"] == "error" else 0


def cmd_perf(args) -> int:
    from bench import perf

    return perf.main(json_out=args.json, quick=args.quick)


def build_parser() -> Parser:
    parser = Parser(prog="tunebench", description="Benchmark PI controller tuning methods.")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=Parser)

    p = sub.add_parser("list", help="registered plants and tuners")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=cmd_list)

    p = sub.add_parser("evaluate", help="metrics of a PI controller on a plant")
    p.add_argument("--plant", required=True, metavar="SPEC", help="NAME[:key=value,...]")
    p.add_argument("--kp", required=True, type=nonnegative)
    p.add_argument("--ki", required=True, type=nonnegative)
    p.add_argument("--horizon", type=positive)
    p.add_argument("--dt", type=positive)
    p.add_argument("--scenario", default="servo", choices=["servo", "load"])
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=cmd_evaluate)

    p = sub.add_parser("run", help="run a benchmark experiment (default: the shipped one)")
    p.add_argument("config", nargs="?", metavar="CONFIG.toml")
    p.add_argument("--tuners", metavar="A,B", help="tuner names (default: every registered tuner)")
    p.add_argument("--plants", metavar="A,B", help="plant specs (default: the built-in suite)")
    p.add_argument("--objective", metavar="NAME[,NAME]", help="ise, iae, itae or itse")
    p.add_argument("--scenario", choices=["servo", "load"])
    p.add_argument("--seeds", type=int)
    p.add_argument("--budget", type=int)
    p.add_argument("--n-jobs", dest="n_jobs", type=int)
    p.add_argument("--case-timeout", dest="case_timeout", type=positive, metavar="SECONDS",
                   help="stop a case after this long (an error row); default 60 s + 0.25 s per evaluation")  # fmt: skip
    p.add_argument("--out", metavar="DIR")
    p.add_argument("--resume", metavar="DIR", help="run only the missing cases of the run in DIR")
    p.add_argument("--force", action="store_true", help="overwrite a non-empty output folder")
    p.add_argument("--backend", choices=["loky", "dask"], default="loky", help="joblib backend (dask: pip install 'tunebench[dist]')")
    p.add_argument("--scheduler", metavar="tcp://HOST:PORT", help="a running Dask scheduler (default: a LocalCluster)")
    p.add_argument("--quiet", action="store_true")
    p.set_defaults(func=cmd_run)

    p = sub.add_parser("report", help="rebuild tables, statistics, figures and report of a run folder")
    p.add_argument("folder", metavar="DIR")
    p.set_defaults(func=cmd_report)

    p = sub.add_parser("tune", help="tune a controller for a plant with one tuner")
    p.add_argument("--tuner", required=True, metavar="NAME")
    p.add_argument("--plant", required=True, metavar="SPEC", help="NAME[:key=value,...]")
    p.add_argument("--objective", default="itse", help="ise, iae, itae or itse (default itse)")
    p.add_argument("--budget", default=400, type=count, help="objective evaluations (default 400)")
    p.add_argument("--seed", default=0, type=count)
    p.add_argument("--scenario", default="servo", choices=["servo", "load"])
    p.add_argument("--box", type=box, metavar="KP_LO,KI_LO,KP_HI,KI_HI", help="PI search box (default: the plant's)")
    p.add_argument("--case-timeout", dest="case_timeout", type=positive, metavar="SECONDS",
                   help="stop the tuner after this long (status error); default 60 s + 0.25 s per evaluation")  # fmt: skip
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=cmd_tune)

    p = sub.add_parser("perf", help="time the simulation engine against python-control")
    p.add_argument("--json", action="store_true")
    p.add_argument("--quick", action="store_true")
    p.set_defaults(func=cmd_perf)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``tunebench`` console script."""
    try:
        args = build_parser().parse_args(argv)
        return args.func(args)
    except UsageError as exc:
        message = str(exc)
        print(message if message.startswith("tunebench") else f"tunebench: error: {message}", file=sys.stderr)
        return EXIT_USAGE
    except RunAborted as exc:
        print(f"tunebench: error: {exc}", file=sys.stderr)
        return EXIT_ABORTED
    except KeyboardInterrupt:
        print("tunebench: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
