"""The ``tunebench`` command line.

Bad input (an unknown name, a malformed spec, a non-finite number) is one line
on stderr and exit status 2, never a traceback.
"""

from __future__ import annotations

import argparse
import json
import math
import sys

from bench.errors import UsageError

EXIT_USAGE = 2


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

    plants = registry.plants()
    tuners = registry.tuners()
    if args.json:
        print(dumps({"plants": list(plants), "tuners": list(tuners)}))
        return 0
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
    from bench.metrics import evaluate_controller

    record = {"plant": spec, "kp": controller.kp, "ki": controller.ki, "scenario": scenario,
              "horizon": inst.horizon if horizon is None else horizon, "dt": inst.dt if dt is None else dt}  # fmt: skip
    record.update(evaluate_controller(inst, controller, horizon=horizon, dt=dt, scenario=scenario))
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


def cmd_run(args) -> int:
    """Interim ``run``: every registered plant at its hand gains."""
    from bench import registry
    from bench.contracts import Controller

    rows = []
    for name, cls in registry.plants().items():
        plant = cls()
        inst = plant.instance()
        rows.append(evaluation_record(plant.spec, inst, Controller("pi", inst.hand_gains), horizon=None, dt=None, scenario="servo"))
    import pandas as pd

    with pd.option_context("display.width", 200, "display.max_columns", 30):
        print(pd.DataFrame(rows).set_index("plant").drop(columns=["horizon", "dt"]).to_string(float_format="{:.4g}".format))
    return 0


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

    p = sub.add_parser("run", help="run the benchmark")
    p.set_defaults(func=cmd_run)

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
    except KeyboardInterrupt:
        print("tunebench: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
