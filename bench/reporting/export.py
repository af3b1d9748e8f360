"""Export a run folder for other benchmarking tools: IOHprofiler's data format.

IOHprofiler (IOHanalyzer, ``iohinspector``) reads a folder of JSON files, one
per *dataset*, each pointing at a space-separated ``.dat`` file that holds one
block per run: a header line ``evaluations raw_y`` and then one line per
evaluation. The mapping used here:

* a dataset is one (tuner, plant, objective, scenario); its *algorithm* is the
  tuner (with its parameters as info), its *function* is the plant under the
  objective and scenario (``function_id`` numbers them in the run's order), and
  the dimension is the number of controller parameters;
* a run is one case, its *instance* the seed + 1 (IOH numbers instances from 1);
* ``raw_y`` after evaluation ``k`` is the case's best-so-far cost, so every run
  has exactly ``n_evals`` lines and is monotone (minimisation);
* a case without history (an error before its tuner ran) and a case that is
  not applicable are left out; a case whose tuner failed (status ``error``)
  is a run that reached nothing, its ``raw_y`` the infinite cost throughout and
  its best ``x`` null, as the report counts it;
* infinite costs (unstable loops) are written as a large finite number,
  :data:`INF_STANDIN`, because the format has no infinity.
"""

from __future__ import annotations

import json
import math
import shlex
from pathlib import Path

import numpy as np

from bench.model import atomic
from bench.model.controllers import CONTROLLER_PARAMS
from bench.model.errors import OutputError, UsageError, shown_path
from bench.reporting.figures import slug

FORMATS = ("ioh",)
IOH_VERSION = "0.3.18"
INF_STANDIN = 1e300
STUDY_KEY = ["plant", "objective", "scenario"]


def finite(value: float) -> float:
    """``value`` with infinities replaced by :data:`INF_STANDIN` (the format has none)."""
    return float(np.clip(value, -INF_STANDIN, INF_STANDIN))


def function_name(plant: str, objective: str, scenario: str) -> str:
    """A file-name-safe function name: the plant spec, objective and scenario."""
    return slug(f"{plant}_{objective}_{scenario}")


def export_ioh(run_dir: Path, out: Path) -> list[Path]:
    """Write the IOHprofiler data of the run in ``run_dir`` into ``out``; returns the JSON files written.

    Parameters
    ----------
    run_dir : Path
        A finished run folder (``runs.parquet`` and ``history.parquet``).
    out : Path
        The export folder; created if missing, and it must not already hold data.
    """
    from bench.experiment.runner import check_tables, folder_experiment
    from bench.reporting.report import load_run

    exp = folder_experiment(run_dir, "export")
    try:  # a damaged, stale or foreign table is refused, not exported
        check_tables(run_dir, exp)
    except UsageError as exc:
        raise UsageError(
            f"{exc}; `tunebench report {shlex.quote(str(run_dir))}` rebuilds the tables from its stored cases when it holds every case"
        ) from None
    run = load_run(run_dir)
    if out.exists() and (not out.is_dir() or any(out.iterdir())):
        raise UsageError(f"export folder {shown_path(out)} exists and is not an empty folder")
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise OutputError(f"cannot create export folder {out}: {exc.strerror or exc}") from None
    runs, history = run.runs, run.history
    functions = {key: i for i, key in enumerate(dict.fromkeys(map(tuple, runs[STUDY_KEY].to_numpy())), start=1)}
    curves = {key: g["best"].to_numpy(float) for key, g in history.groupby(["tuner", *STUDY_KEY, "seed"], sort=False)}
    written = []
    for (tuner, *study), cases in runs.groupby(["tuner", *STUDY_KEY], sort=False):
        study = tuple(study)
        kinds = cases["controller"][cases["controller"] != ""]
        if kinds.empty:
            continue
        params = CONTROLLER_PARAMS[kinds.iloc[0]]
        name = function_name(*study)
        data_path = Path(f"data_f{functions[study]}_{name}") / f"IOHprofiler_f{functions[study]}_DIM{len(params)}.dat"
        lines, entries = [], []
        for _, case in cases.iterrows():
            curve = curves.get((tuner, *study, case["seed"]))
            if curve is None or not len(curve) or case["status"] == "not-applicable":
                continue
            failed = case["status"] == "error"
            if failed:  # a failure, as the report counts it: no target reached, and no controller to show
                curve = np.full(len(curve), math.inf)
            lines.append("evaluations raw_y")
            lines += [f"{k} {finite(y):.17g}" for k, y in enumerate(curve, start=1)]
            best = int(np.argmin(curve)) + 1
            x = [finite(case[p]) if math.isfinite(case[p]) and not failed else None for p in params]
            entries.append({"instance": int(case["seed"]) + 1, "evals": len(curve),
                            "best": {"evals": best, "x": x, "y": finite(curve[best - 1])}})  # fmt: skip
        if not entries:
            continue
        folder = out / slug(tuner)
        (folder / data_path).parent.mkdir(parents=True, exist_ok=True)
        atomic.write_text(folder / data_path, "\n".join(lines) + "\n")
        meta = {
            "version": IOH_VERSION,
            "suite": "tunebench",
            "function_id": functions[study],
            "function_name": name,
            "maximization": False,
            "algorithm": {"name": tuner, "info": str(cases["tuner_params"].iloc[0])},
            "attributes": ["evaluations", "raw_y"],
            "experiment_attributes": [{"budget": int(cases["budget"].iloc[0])}],
            "scenarios": [{"dimension": len(params), "path": data_path.as_posix(), "runs": entries}],
        }
        path = folder / f"IOHprofiler_f{functions[study]}_{name}.json"
        atomic.write_text(path, json.dumps(meta, indent=1))
        written.append(path)
    return written


def export(run_dir: Path, fmt: str, out: Path) -> list[Path]:
    """Export ``run_dir`` in format ``fmt`` (one of :data:`FORMATS`) into ``out``."""
    if fmt not in FORMATS:
        raise UsageError(f"unknown export format {fmt!r}; valid: {', '.join(FORMATS)}")
    return export_ioh(run_dir, out)
