"""Build the report of a run folder from its stored files, without re-running anything.

``build_report(run_dir)`` reads ``runs.parquet``, ``history.parquet`` and
``config.toml`` and writes ``summary.csv``, ``summary.tex``, ``stats/*.csv``,
``stats/verdicts.json``, ``figures/*.png`` (and ``*.pdf``, ``*.svg`` when the config's
``figure_formats`` asks), ``report.md`` and ``report.html`` (self-contained: figures
embedded as base64 PNG), and ``report-files.json``: the files of ``stats/`` and
``figures/`` it wrote. A file the previous report recorded and this one did not
write is removed; no other file there is touched. The document is assembled once as a list of blocks
and rendered to both formats, so the two always say the same thing. The
verdicts, the statistics tables and the critical-difference diagram are all
rendered from the records read back from ``stats/verdicts.json``, so none of
them can disagree with it.
"""

from __future__ import annotations

import base64
import concurrent.futures
import contextlib
import ctypes
import html
import json
import math
import multiprocessing
import os
import re
import shlex
import signal
import traceback
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

from bench.model import atomic

from bench.reporting import figures, paper, stats, tradeoffs
from bench.reporting.entrants import RICHER_FAMILIES, entrant_table, family_gains, with_entrants
from bench.model.errors import RunAborted, UsageError, shortened
from bench.experiment.config import parse_toml
from bench.experiment.provenance import environment
from bench.experiment.pareto import reference_point
from bench.experiment.reference import BEAT_TOLERANCE
from bench.experiment.tradeoff import is_study
from bench.experiment import run_folder
from bench.experiment.run_folder import HISTORY_COLUMNS, RUNS_COLUMNS, read_table
from bench.tuning.candidates import CLIPPED
from bench.reporting.summary import (
    is_constrained,
    STUDY,
    best_so_far,
    feasibility_table,
    ecdf_auc,
    ecdf_curves,
    first_hits,
    has_target,
    TARGET_PRECISIONS,
    fixed_budget_table,
    fmt,
    latex_table,
    objective_label,
    objective_metric,
    performance_profile,
    reference_gaps,
    summary_table,
)

# boxplots besides the study's own objective (the other metrics are in summary.csv)
BOXPLOT_METRICS = ("overshoot_pct", "rise_time", "steady_state_error", "peak_u")
# processes drawing the report's figures beside the statistics (a figure takes 0.2 to 2 s, the statistics several)
MAX_FIGURE_WORKERS = 4
# the longest message or traceback line of a failed case the report writes out whole (runs.parquet has every one)
MESSAGE_SHOWN_LENGTH = 500


# --------------------------------------------------------------------------- input


@dataclass
class Run:
    """The stored files of one run folder."""

    path: Path
    runs: pd.DataFrame
    history: pd.DataFrame
    config: dict
    config_text: str
    references: pd.DataFrame | None = None  # references.parquet; None in a folder from before it existed
    entrants: pd.DataFrame | None = None  # each stored (tuner, family) and its label in ``runs`` (bench.reporting.entrants)
    fronts: pd.DataFrame | None = None  # front.parquet: the fronts of the multi-objective studies; None without one

    @property
    def rope(self) -> float:
        """The experiment's region of practical equivalence (a run folder written before it existed: the default)."""
        return float(self.config.get("rope", stats.ROPE))

    @property
    def figure_formats(self) -> list[str]:
        """The formats every figure is written in (``config.toml``'s ``figure_formats``; before it existed: PNG)."""
        from bench.experiment.config import check_figure_formats

        value = self.config.get("figure_formats", ["png"])
        try:
            if not (isinstance(value, list) and value and all(isinstance(v, str) for v in value)):
                raise ValueError("expected a non-empty list of format names")
            return check_figure_formats(value)
        except ValueError as exc:
            raise UsageError(f"{self.path / 'config.toml'}: figure_formats: {exc}") from None

    @property
    def studies(self) -> list[tuple[str, str]]:
        """The (objective, scenario) pairs of the run, in their stored order."""
        return [tuple(s) for s in self.runs[STUDY].drop_duplicates().itertuples(index=False)]


def load_run(run_dir) -> Run:
    """Read a run folder; a missing file or an empty table is a one-line UsageError.

    The ``tuner`` column of both tables holds entrant labels (:func:`~bench.reporting.entrants.with_entrants`).
    """
    path = Path(run_dir)
    for name in ("runs.parquet", "history.parquet", "config.toml"):
        if not (path / name).is_file():
            raise UsageError(f"{path}: not a run folder (no {name})")
    runs = read_table(path / "runs.parquet", RUNS_COLUMNS)
    if runs.empty:
        raise UsageError(f"{path / 'runs.parquet'} has no rows")
    history = read_table(path / "history.parquet", HISTORY_COLUMNS)
    try:
        text = (path / "config.toml").read_text()
    except (OSError, UnicodeDecodeError) as exc:
        raise UsageError(f"{path / 'config.toml'}: {exc}") from None
    config = parse_toml(text, path / "config.toml")
    from bench.experiment.reference import load_references

    entrants = entrant_table(runs)
    fronts = load_fronts(path, entrants)
    references = load_references(path, strict=True, runs=runs)
    return Run(path, with_entrants(runs), with_entrants(history), config, text, references, entrants, fronts)


def load_fronts(path: Path, entrants: pd.DataFrame) -> pd.DataFrame | None:
    """``front.parquet`` with entrant labels as ``runs`` has them; None without one, a UsageError when it is damaged."""
    from bench.experiment.runner import FRONT_FILE, KEY

    if not (path / FRONT_FILE).is_file():
        return None
    try:
        fronts = pd.read_parquet(path / FRONT_FILE)
    except Exception as exc:  # noqa: BLE001 - pyarrow raises many kinds for a damaged file
        raise UsageError(
            f"{path / FRONT_FILE}: unreadable ({str(exc).splitlines()[0] if str(exc) else type(exc).__name__})"
        ) from None
    missing = [c for c in (*KEY, "controller", "point", "knee") if c not in fronts]
    if missing:
        raise UsageError(f"{path / FRONT_FILE}: not a tunebench table (no column {missing[0]!r})")
    label = dict(zip(zip(entrants["tuner"], entrants["family"]), entrants["entrant"]))
    return fronts.assign(tuner=[label.get(k, k[0]) for k in zip(fronts["tuner"], fronts["controller"])])


# --------------------------------------------------------------------------- document


@dataclass
class Doc:
    """A report as a list of blocks: ``(kind, payload)`` with kind in h1..h3, p, ul, table, figure, code."""

    blocks: list = field(default_factory=list)

    def h(self, level: int, text: str) -> None:
        self.blocks.append((f"h{level}", text))

    def p(self, text: str) -> None:
        self.blocks.append(("p", text))

    def ul(self, items) -> None:
        self.blocks.append(("ul", list(items)))

    def table(self, frame: pd.DataFrame) -> None:
        self.blocks.append(("table", frame.astype(str)))

    def figure(self, path, caption: str) -> None:
        """A figure: its path, None (no figure: nothing is shown) or a future of either (:class:`FigureJobs`)."""
        if path is not None:
            self.blocks.append(("figure", (path, caption)))

    def code(self, text: str) -> None:
        self.blocks.append(("code", text))

    def resolve(self) -> None:
        """Wait for the figures still being drawn; drop those that came to nothing."""
        blocks = []
        for kind, payload in self.blocks:
            if kind == "figure" and isinstance(payload[0], concurrent.futures.Future):
                path = payload[0].result()
                if path is None:
                    continue
                payload = (path, payload[1])
            blocks.append((kind, (Path(payload[0]), payload[1]) if kind == "figure" else payload))
        self.blocks = blocks


class FigureJobs:
    """Figures drawn by worker processes (forked) while this process computes the rest of the report.

    :meth:`draw` returns a future of the figure function's result (its path or
    None); asking for the same figure (function and output path) again returns
    the first future, so :func:`build_report` can start the figures that need
    only the runs before the statistics, and the document asks for them where
    they belong. With one worker the figure is drawn here, at once. ``folder``: the
    folder reported, named by the error of a worker that was killed.
    """

    def __init__(self, workers: int, folder: Path | None = None) -> None:
        self._pool, self._folder = None, folder
        if workers > 1:
            self._pool = concurrent.futures.ProcessPoolExecutor(workers, mp_context=multiprocessing.get_context("fork"),
                                                                initializer=_die_with, initargs=(os.getpid(),))  # fmt: skip
        self._jobs: dict[tuple[str, str], concurrent.futures.Future] = {}
        self.written: set[Path] = set()  # the files the workers wrote (complete once closed)

    def draw(self, fn, *args, **kwargs) -> concurrent.futures.Future:
        key = (fn.__name__, next(str(a) for a in args if isinstance(a, Path)))
        if key not in self._jobs:
            if self._pool is not None:
                try:
                    submitted = self._pool.submit(_draw_recording, fn, *args, **kwargs)
                except concurrent.futures.process.BrokenProcessPool as exc:  # a worker was killed since the last one
                    raise worker_died(exc, self._folder) from None
                self._jobs[key] = self._relay(submitted)
            else:  # drawn here: the caller's atomic.recording sees what it writes
                done: concurrent.futures.Future = concurrent.futures.Future()
                self._jobs[key] = done
                done.set_result(fn(*args, **kwargs))
        return self._jobs[key]

    def _relay(self, drawn: concurrent.futures.Future) -> concurrent.futures.Future:
        """A future of the figure function's result, the files it wrote kept in :attr:`written`."""
        result: concurrent.futures.Future = concurrent.futures.Future()

        def relay(f: concurrent.futures.Future) -> None:
            if f.cancelled():
                result.cancel()
            elif isinstance(f.exception(), concurrent.futures.process.BrokenProcessPool):  # a worker was killed
                result.set_exception(worker_died(f.exception(), self._folder))
            elif f.exception() is not None:  # the worker itself failed
                result.set_exception(f.exception())
            else:
                value, written, failure = f.result()
                self.written |= written  # what it wrote before a failure too
                if failure is None:
                    result.set_result(value)
                else:
                    result.set_exception(failure)

        drawn.add_done_callback(relay)
        return result

    def close(self) -> None:
        if self._pool is not None:
            self._pool.shutdown(wait=True, cancel_futures=True)


def worker_died(exc: BaseException | None, folder: Path | None) -> RunAborted:
    """The one-line error of a report of ``folder`` whose figure worker was killed (by the OOM killer, say)."""
    again = f"`tunebench report {shlex.quote(str(folder))}`" if folder is not None else "the report again"
    return RunAborted(f"a figure worker of the report died ({exc}); what the report wrote is recorded: {again} "
                      "draws the rest")  # fmt: skip


PR_SET_PDEATHSIG = 1  # Linux prctl(2): the signal a process gets when its parent ends


def _die_with(parent: int) -> None:
    """Have this figure worker killed when the report's process ends (Linux): a worker of a killed report would
    otherwise wait for work forever."""
    with contextlib.suppress(OSError, AttributeError):
        ctypes.CDLL(None, use_errno=True).prctl(PR_SET_PDEATHSIG, signal.SIGKILL)
    if os.getppid() != parent:  # it died before the request took effect
        os._exit(1)


def _draw_recording(fn, *args, **kwargs) -> tuple:
    """``fn(*args, **kwargs)`` in a figure worker: its result, the files it wrote, and the exception it raised (or None)."""
    with atomic.recording() as written:
        try:
            return fn(*args, **kwargs), written, None
        except Exception as exc:  # noqa: BLE001 - raised again in the report's process, with what was written kept
            exc.add_note("".join(traceback.format_exception(exc)).rstrip())  # the worker's traceback
            return None, written, exc


def figure_workers() -> int:
    """Worker processes for the report's figures: the cores, up to :data:`MAX_FIGURE_WORKERS` (1: none)."""
    return max(
        1, min(MAX_FIGURE_WORKERS, len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1)
    )


def render_markdown(doc: Doc, base: Path) -> str:
    """The document as GitHub-flavoured Markdown; figures as links relative to ``base``."""
    out = []
    for kind, payload in doc.blocks:
        if kind.startswith("h"):
            out.append("#" * int(kind[1]) + " " + payload)
        elif kind == "p":
            out.append(payload)
        elif kind == "ul":
            out.append("\n".join(f"- {item}" for item in payload))
        elif kind == "table":
            cell = lambda v: str(v).replace("|", "\\|")  # noqa: E731
            lines = ["| " + " | ".join(cell(c) for c in payload.columns) + " |", "|" + "---|" * len(payload.columns)]
            lines += ["| " + " | ".join(cell(v) for v in row) + " |" for row in payload.itertuples(index=False)]
            out.append("\n".join(lines))
        elif kind == "figure":
            path, caption = payload
            out.append(f"![{caption}]({path.relative_to(base).as_posix()})\n\n*{caption}*")
        elif kind == "code":
            out.append(f"```\n{payload.rstrip()}\n```")
    return "\n\n".join(out) + "\n"


CSS = """
body { font-family: system-ui, sans-serif; max-width: 70rem; margin: 2rem auto; padding: 0 1rem; color: #222; line-height: 1.45; }
h1, h2, h3 { line-height: 1.2; } h2 { border-bottom: 1px solid #ccc; padding-bottom: .2rem; margin-top: 2.2rem; }
table { border-collapse: collapse; margin: .8rem 0; font-size: .85rem; display: block; overflow-x: auto; }
th, td { border: 1px solid #ddd; padding: .2rem .5rem; text-align: right; white-space: nowrap; }
th { background: #f3f3f3; } td:first-child, td:nth-child(2) { text-align: left; }
figure { margin: 1rem 0; } img { max-width: 100%; } figcaption { font-size: .85rem; color: #555; }
pre { background: #f6f6f6; padding: .6rem; overflow-x: auto; font-size: .8rem; } code { background: #f3f3f3; padding: 0 .2rem; }
"""


def inline_html(text: str) -> str:
    """Escape text; backticks become <code>."""
    return re.sub(r"`([^`]+)`", r"<code>\1</code>", html.escape(text))


def render_html(doc: Doc, title: str) -> str:
    """The document as one self-contained HTML page (figures embedded)."""
    out = [f"<!DOCTYPE html>\n<html lang='en'><head><meta charset='utf-8'><title>{html.escape(title)}</title>",
           f"<style>{CSS}</style></head><body>"]  # fmt: skip
    for kind, payload in doc.blocks:
        if kind.startswith("h"):
            out.append(f"<{kind}>{inline_html(payload)}</{kind}>")
        elif kind == "p":
            out.append(f"<p>{inline_html(payload)}</p>")
        elif kind == "ul":
            out.append("<ul>" + "".join(f"<li>{inline_html(i)}</li>" for i in payload) + "</ul>")
        elif kind == "table":
            head = "".join(f"<th>{html.escape(str(c))}</th>" for c in payload.columns)
            body = "".join("<tr>" + "".join(f"<td>{html.escape(str(v))}</td>" for v in row) + "</tr>"
                           for row in payload.itertuples(index=False))  # fmt: skip
            out.append(f"<table><thead><tr>{head}</tr></thead><tbody>{body}</tbody></table>")
        elif kind == "figure":
            path, caption = payload
            data = base64.b64encode(path.read_bytes()).decode("ascii")
            out.append(f"<figure><img src='data:image/png;base64,{data}' alt='{html.escape(caption)}'>"
                       f"<figcaption>{inline_html(caption)}</figcaption></figure>")  # fmt: skip
        elif kind == "code":
            out.append(f"<pre>{html.escape(payload)}</pre>")
    out.append("</body></html>\n")
    return "\n".join(out)


# --------------------------------------------------------------------------- facts


# --------------------------------------------------------------------------- tables for the page


def interval(median, q25, q75) -> str:
    """``median [q25, q75]``."""
    return f"{fmt(median)} [{fmt(q25)}, {fmt(q75)}]"


def summary_display(summary: pd.DataFrame, objective: str, scenario: str, constrained: bool = False) -> pd.DataFrame:
    """The summary of one study as the report shows it (``constrained``: with the share of feasible runs)."""
    g = summary[(summary["objective"] == objective) & (summary["scenario"] == scenario)]
    m = objective_metric(objective)
    rows = []
    for _, r in g.iterrows():
        if r["status"] == "not-applicable":
            rows.append({"plant": r["plant"], "tuner": r["tuner"], f"{m} median [IQR]": "not applicable"})
            continue
        rows.append({
            "plant": r["plant"], "tuner": r["tuner"],
            f"{m} median [IQR]": interval(r[f"{m}.median"], r[f"{m}.q25"], r[f"{m}.q75"]),
            # mean and std are over the finite values: with none there is nothing to show
            f"{m} mean ± std": f"{fmt(r[f'{m}.mean'])} ± {fmt(r[f'{m}.std'])}" if np.isfinite(r[f"{m}.mean"]) else "--",
            "success": f"{r['success_rate']:.0%}",
            **({"feasible": f"{r['feasible_rate']:.0%}"} if constrained else {}),
            "never stable": str(int(r["n_never_stable"])),
            "overshoot %": fmt(r["overshoot_pct.median"]),
            "rise s": fmt(r["rise_time.median"]),
            "settling s": fmt(r["settling_time.median"]),
            "e_ss": fmt(r["steady_state_error.median"]),
            "evals": fmt(r["mean_evals"]),
            "wall s": fmt(r["mean_wall_time_s"]),
            "on boundary": f"{r['boundary_rate']:.0%}" if np.isfinite(r["boundary_rate"]) else "--",
        })  # fmt: skip
        if pd.notna(r.get("robust_cost.median", np.nan)):
            rows[-1][f"robust {m} median [IQR]"] = interval(r["robust_cost.median"], r["robust_cost.q25"], r["robust_cost.q75"])
    return pd.DataFrame(rows).fillna("")


def cost_label(run: Run, objective: str) -> str:
    """What a case's cost is called: its objective's metric (``ITSE``), ``robust ITSE`` with a robust cost."""
    m = objective_metric(objective)
    return f"robust {m}" if robust_phrase(run.config) and not is_study(objective) else m


def robust_phrase(config: dict) -> str:
    """How a robust run aggregates, e.g. "the mean over the block's 8 perturbed instances"; "" without a robust cost."""
    robust = config.get("robust")
    if not isinstance(robust, dict):
        return ""
    aggregate = str(robust.get("aggregate", "mean"))
    alpha = aggregate.partition(":")[2]
    what = {"mean": "the mean", "max": "the worst"}.get(
        aggregate, f"the CVaR at alpha = {alpha} (the mean of the worst share alpha)"
    )
    return f"{what} over the block's {robust.get('samples', '?')} perturbed instances"


def square(matrix: pd.DataFrame, digits) -> pd.DataFrame:
    """A k x k matrix with row labels as its first column, values formatted (``digits``: a format spec, a function, or
    None: as they are)."""
    text = digits if callable(digits) else (lambda v: format(v, digits))
    shown = matrix.map(lambda v: str(v) if digits is None or isinstance(v, str) else text(v))
    for t in shown.index:
        shown.loc[t, t] = "--"
    return shown.reset_index(names="").astype(str)


# --------------------------------------------------------------------------- the report


def write_verdicts(path: Path, records: list[dict]) -> list[dict]:
    """Write ``stats/verdicts.json`` and return the records read back: what every view is rendered from."""
    atomic.write_text(path, json.dumps(records, indent=1, allow_nan=False) + "\n")
    return json.loads(path.read_text())


def build_report(run_dir) -> Path:
    """Write summary, stats, figures and the report of a run folder; return the HTML report's path.

    Deterministic: the same stored files give byte-identical tables.
    """
    run = load_run(run_dir)
    out = run.path
    atomic.folder(out / "stats")
    atomic.folder(out / "figures")
    with run_folder.recorded_report(out) as elsewhere:
        jobs = FigureJobs(figure_workers(), out)
        try:
            return _build_report(run, jobs)
        finally:
            jobs.close()
            elsewhere |= jobs.written


def _build_report(run: Run, jobs: FigureJobs) -> Path:
    out, runs = run.path, run.runs
    # the figures that need only the stored runs: drawn while the statistics are computed
    if has_fuzzy(runs):
        jobs.draw(figures.fuzzy_surfaces, out / "figures" / "fuzzy-surfaces.png", run.figure_formats)
    for objective, scenario in run.studies:
        for fn, args, _ in runs_figures(run, objective, scenario):
            jobs.draw(fn, *args)

    summary = summary_table(runs)
    atomic.to_csv(summary, out / "summary.csv", index=False)
    constrained = [(o, s) for o, s in run.studies if is_constrained(runs[(runs["objective"] == o) & (runs["scenario"] == s)])]
    atomic.write_text(out / "summary.tex", latex_table(summary, constrained))

    cases, curves = best_so_far(run.history, runs)
    budget_table = fixed_budget_table(cases, curves, references=run.references)
    budget_overall = fixed_budget_table(cases, curves, by=[*STUDY, "tuner"], references=run.references)
    hits = first_hits(cases, curves, references=run.references)
    ecdf = ecdf_curves(hits, curves.shape[1])
    atomic.to_csv(budget_table, out / "stats" / "fixed_budget.csv", index=False)
    atomic.to_csv(budget_overall, out / "stats" / "fixed_budget_overall.csv", index=False)
    atomic.to_csv(hits, out / "stats" / "fixed_target.csv", index=False)
    atomic.to_csv(ecdf, out / "stats" / "ecdf.csv", index=False)
    auc = ecdf_auc(hits, curves.shape[1])
    ratios, profile = performance_profile(runs)
    atomic.to_csv(auc, out / "stats" / "ecdf_auc.csv", index=False)
    atomic.to_csv(ratios, out / "stats" / "performance_ratios.csv", index=False)
    atomic.to_csv(profile, out / "stats" / "performance_profile.csv", index=False)
    if run.references is not None:
        atomic.to_csv(run.references, out / "stats" / "references.csv", index=False)
        atomic.to_csv(reference_gaps(runs, run.references, BEAT_TOLERANCE), out / "stats" / "reference_gaps.csv", index=False)

    records = write_verdicts(out / "stats" / "verdicts.json", stats.verdicts(stats.compare_all(runs, rope=run.rope)))
    for name, table in stats.tables(records).items():
        atomic.to_csv(table, out / "stats" / f"{name}.csv", index=False)
    gains = family_gains(runs, run.entrants, records)
    if len(gains):
        atomic.to_csv(gains, out / "stats" / "family_gains.csv", index=False)

    doc = Doc()
    write_document(doc, run, summary, budget_overall, ecdf, cases, curves, records, {"auc": auc, "profile": profile}, jobs,
                   gains)  # fmt: skip
    doc.resolve()
    title = f"tunebench report: {run.config.get('name', out.name)}"
    atomic.write_text(out / "report.md", render_markdown(doc, out))
    atomic.write_text(out / "report.html", render_html(doc, title))
    return out / "report.html"


def runs_figures(run: Run, objective: str, scenario: str) -> list[tuple]:
    """``(function, arguments, caption)`` of a study's figures that need only the runs: step responses, then distributions."""
    runs, out, formats = run.runs, run.path / "figures", run.figure_formats
    styles = figures.tuner_styles(dict.fromkeys(runs["tuner"]))
    tag = figures.study_slug(objective, scenario)
    study = runs[(runs["objective"] == objective) & (runs["scenario"] == scenario)]
    plants = dict.fromkeys(study["plant"])
    # the figures draw each run's own values: under constraints say that an infeasible controller is among them
    own = (" A controller that breaks a constraint is drawn with its own values, where the tables count its cost as "
           "inf.") if is_constrained(study) else ""  # fmt: skip
    median = (" The median is over the runs' own costs, feasible or not, so its run can differ from the one at the "
              "tables' median.") if is_constrained(study) else ""  # fmt: skip
    steps = [(figures.step_response_figure, (runs, objective, scenario, plant, out / f"step-{tag}-{figures.slug(plant)}.png", styles, formats),
              f"{plant}: output and control signal of each tuner's median-{cost_label(run, objective)} controller (nominal plant).{own}{median}")
             for plant in plants]  # fmt: skip
    boxes = [(figures.boxplot_figure, (runs, objective, scenario, metric, out / f"box-{tag}-{metric}.png", styles, formats),
              f"{metric} over seeds per tuner and plant.{own}") for metric in (objective_metric(objective), *BOXPLOT_METRICS)]  # fmt: skip
    return steps + boxes


def write_document(doc, run, summary, budget_overall, ecdf, cases, curves, records, anytime, jobs: FigureJobs | None = None,
                   gains: pd.DataFrame | None = None) -> None:  # fmt: skip
    """Fill ``doc`` with every section; its figures are drawn by ``jobs`` (default: here, on the way).

    ``anytime``: the tables of :func:`~bench.reporting.summary.ecdf_auc` (``"auc"``) and of the performance profile (``"profile"``);
    ``gains``: :func:`~bench.reporting.entrants.family_gains` (None: the run compares no families).
    """
    runs, out, formats = run.runs, run.path / "figures", run.figure_formats
    styles = figures.tuner_styles(dict.fromkeys(runs["tuner"]))
    jobs = jobs or FigureJobs(1)
    doc.h(1, f"tunebench report: {run.config.get('name', run.path.name)}")
    section_experiment(doc, run)
    section_environment(doc, run)
    # the report shows the comparisons on each study's own objective; stats/ has every integral metric
    by_scope = {(e["objective"], e["scenario"], e["scope"]): e for e in records if e["metric"] == e["objective"].upper()}
    for objective, scenario in run.studies:
        tag = figures.study_slug(objective, scenario)
        label = f"{objective_label(objective)}, {scenario}"
        overall = by_scope[(objective, scenario, stats.ALL_PLANTS)]
        doc.h(2, f"Verdict ({label})")
        if robust_phrase(run.config) and not is_study(objective):
            doc.p(f"The cost is robust: here and in every ranking below, {objective.upper()} means the controller's "
                  f"{objective.upper()} as {robust_phrase(run.config)}; the summary's other columns are on the block's "
                  "own instance.")  # fmt: skip
        doc.p(stats.verdict(overall))
        study = runs[(runs["objective"] == objective) & (runs["scenario"] == scenario)]
        plants = list(dict.fromkeys(study["plant"]))
        doc.ul(stats.verdict(by_scope[(objective, scenario, p)]) for p in plants)

        doc.h(2, f"Summary ({label})")
        doc.p("Per plant and tuner over seeds: median [inter-quartile range] and mean ± std of the objective "
              "(mean and std over the finite values, -- when there is none; unstable or failed runs, and under constraints runs that break "
              "one, count as inf in the median and quartiles), success rate (ok and stable), under constraints the feasible "
              "share (ok, stable and every constraint holding), the runs that never found a stable controller, medians "
              "of the step metrics, mean evaluations and wall "
              "time, and the share of runs whose gains lie on the search-box boundary (a gain at 0 aside: see the boundary "
              "section). All statistics of every "
              "metric: `summary.csv`; a LaTeX table: `summary.tex`.")  # fmt: skip
        if robust_phrase(run.config) and not is_study(objective):
            doc.p(f"The cost is robust: the statistics, the verdict, the reference gaps and the fixed targets rank each "
                  f"case by its controller's {objective.upper()} as {robust_phrase(run.config)} (column `robust "
                  f"{objective.upper()} median [IQR]`, the `robust_cost` of `runs.parquet`), and its success by its "
                  "stability on each of them; the other columns are on the block's own instance.")  # fmt: skip
        doc.table(summary_display(summary, objective, scenario, is_constrained(study)))

        section_statistics(doc, overall, out / f"cd-{tag}.png", styles, formats, jobs)
        if gains is not None:
            section_families(doc, gains, objective, scenario)
        if is_study(objective):
            section_tradeoffs(doc, run, objective, scenario, out, tag, styles, jobs)
        if (study["status"] != "not-applicable").any():
            if not is_study(objective):
                section_reference(doc, run, objective, scenario)
            section_anytime(doc, budget_overall, ecdf, cases, curves, objective, scenario, out, tag, styles,
                            fixed_targets=run.references is not None, formats=formats, anytime=anytime, jobs=jobs)  # fmt: skip
        else:
            doc.p("No tuner was applicable to any plant of this study: there is no search to compare.")
        steps_and_boxes = runs_figures(run, objective, scenario)
        doc.h(2, f"Step responses ({label})")
        for fn, args, caption in steps_and_boxes[: len(plants)]:
            doc.figure(jobs.draw(fn, *args), caption)
        doc.h(2, f"Distributions ({label})")
        for fn, args, caption in steps_and_boxes[len(plants) :]:
            doc.figure(jobs.draw(fn, *args), caption)
        section_boundary(doc, summary, study, objective, scenario)
        section_constraints(doc, runs, objective, scenario)
    if has_fuzzy(runs):
        section_fuzzy(doc, out, formats, jobs)
    section_paper(doc, runs)
    section_failures(doc, runs)


def section_study_targets(doc: Doc, run: Run, objective: str, scenario: str) -> None:
    """Which of a study's blocks have no fixed target (:func:`~bench.reporting.summary.has_target`): per plant, those
    without any (a reference of inf, 0, or so near 1 that even the 1 % target is 1 or more; a reference that could
    not be computed is not counted), and per precision, how many others lose that one."""
    if run.references is None:
        return
    refs = run.references[(run.references["objective"] == objective) & (run.references["scenario"] == scenario)]
    cost = refs["cost"].astype(float).to_numpy()
    some = has_target(cost, True, min(TARGET_PRECISIONS))
    none = refs[~np.isnan(cost) & ~some].groupby("plant", sort=False).size()
    if len(none):
        doc.p("Blocks without a fixed target (no stable fixed PI of the grid meets the constraints, or the grid's front "
              "reaches the ideal or has no volume): " + "; ".join(f"{p} ({n})" for p, n in none.items()) + ".")  # fmt: skip
    lost = {p: int((some & ~has_target(cost, True, p)).sum()) for p in TARGET_PRECISIONS}
    if any(lost.values()):
        doc.p("A study's cost is at most 1, what an empty front has, so a block has no target of 1 or more: "
              + ", ".join(f"{n} block(s) have no {p * 100:g} % target" for p, n in lost.items() if n) + ".")  # fmt: skip


def section_tradeoffs(doc, run: Run, objective, scenario, out, tag, styles, jobs: FigureJobs) -> None:
    """A multi-objective study: how its cost is defined, the fronts' attainment surfaces, the EAF difference, the knees."""
    from bench.experiment.reference import GRID

    label = objective_label(objective)
    k = len(tradeoffs.criteria(objective))
    doc.h(2, f"Trade-offs ({label}, {scenario})")
    doc.p(f"The cost of a case is 1 - HV/{float(np.prod(reference_point(k))):.4g}: HV is the hypervolume of its front (the "
          "non-dominated feasible points of everything it evaluated) in a space normalised per plant instance, criteria, "
          "controller family and constraints by the ideal and nadir points of a fixed design of the family's box (they "
          "bound its stable front and, under constraints, its feasible front, a denser design's where none of its "
          "points is feasible; the same for every "
          f"tuner; criteria below the ideal count as the ideal), up to the reference point {reference_point(k)[0]:.3g} in "
          "each criterion. 0 is the best, 1 a front that adds no volume; the statistics above compare it as any cost, "
          "and its history is the cost of the front found so far. The gains and metrics of a row are those of its front's "
          "knee point (nearest the ideal in the normalised space). The reference of a block (the fixed targets below) is "
          f"the cost of the front of the feasible points of a {GRID} x {GRID} grid of fixed PIs over the plant's PI box "
          "(under the block's constraints, if any). Fronts "
          "per case and point: `front.parquet`.")  # fmt: skip
    section_study_targets(doc, run, objective, scenario)
    if run.fronts is None:
        return
    stats_dir = run.path / "stats"
    surfaces = tradeoffs.attainment_table(run.runs, run.fronts, objective)
    atomic.to_csv(surfaces, stats_dir / f"attainment-{tag}.csv", index=False)
    doc.figure(jobs.draw(figures.front_figure, surfaces, objective, out / f"fronts-{tag}.png", styles, run.figure_formats),
               "Each tuner's 50 % attainment surface over the seeds (the points at least half of its runs' fronts attain), "
               f"per plant and pair of criteria, in the criteria's units. Points: `stats/attainment-{tag}.csv`.")  # fmt: skip
    best = tradeoffs.best_tuners(run.runs, objective)
    if k == 2 and len(best) == 2:
        diff = tradeoffs.eaf_difference_table(run.runs, run.fronts, objective, *best)
        atomic.to_csv(diff, stats_dir / f"eaf-difference-{tag}.csv", index=False)
        doc.figure(jobs.draw(figures.eaf_difference_figure, diff, out / f"eaf-difference-{tag}.png", run.figure_formats),
                   f"Empirical attainment function of {best[0]} minus that of {best[1]} (the two tuners of the lowest median "
                   f"cost) over the seeds, per plant. Rectangles: `stats/eaf-difference-{tag}.csv`.")  # fmt: skip
    knees = tradeoffs.knee_table(run.runs, run.fronts, objective)
    atomic.to_csv(knees, stats_dir / f"knees-{tag}.csv", index=False)
    if not knees.empty:
        doc.p(f"The knee point of the best front per plant (the case of the lowest cost); table: `stats/knees-{tag}.csv`.")
        doc.table(knees.drop(columns=["objective"]).map(lambda v: fmt(v) if isinstance(v, float) else str(v)))
        doc.figure(jobs.draw(figures.knee_response_figure, knees, out / f"knee-{tag}.png", run.figure_formats),
                   "Output of each plant's best knee controller for a unit reference step and a unit load step at the plant "
                   "input (nominal plant).")  # fmt: skip


def section_experiment(doc: Doc, run: Run) -> None:
    c = run.config
    tuners = [t.get("name", "?") if isinstance(t, dict) else str(t) for t in c.get("tuners", [])]
    doc.h(2, "Experiment")
    doc.ul([
        f"name: {c.get('name', '?')}",
        f"tuners ({len(tuners)}): {', '.join(tuners) or 'every registered tuner'}",
        f"plants ({len(c.get('plants', []))}): {', '.join(map(str, c.get('plants', []))) or 'the built-in suite'}",
        f"objectives: {', '.join(map(str, c.get('objectives', [])))}; scenario: {c.get('scenario', '?')}",
        f"seeds: {c.get('seeds', '?')}{seed_numbers_text(c)}; budget: {c.get('budget', '?')} evaluations per case; root seed: {c.get('root_seed', '?')}",
        *([f"robust cost: each candidate's cost and constraint values are {robust_phrase(c)} (the same K for every tuner "
           "of the block)"] if robust_phrase(c) else []),
        f"cases in runs.parquet: {len(run.runs)} ({', '.join(f'{n} {s}' for s, n in run.runs['status'].value_counts().sort_index().items())})",
    ])  # fmt: skip
    doc.p("The resolved configuration (`config.toml`; `tunebench run config.toml` reproduces the run):")
    doc.code(run.config_text)


def seed_numbers_text(config: dict) -> str:
    """`` (numbers 5 to 9)`` for a run whose seeds do not start at 0, else ''."""
    first, n = config.get("first_seed", 0), config.get("seeds")
    return f" (numbers {first} to {first + n - 1})" if first and isinstance(n, int) else ""


def section_environment(doc: Doc, run: Run) -> None:
    env = environment()
    doc.h(2, "Environment")
    took = last_invocation(run.path / "timing.json")
    doc.p(f"The machine that built this report; the run used n_jobs = {run.config.get('n_jobs', '?')}{took}.")
    doc.table(pd.DataFrame({"item": list(env), "value": list(env.values())}))
    section_code(doc, run.runs)
    runs = run.runs[run.runs["status"] == "ok"]
    if len(runs):
        order = list(dict.fromkeys(run.runs["tuner"]))
        g = runs.groupby("tuner", sort=False)[["sim_time_s", "wall_time_s"]].sum()
        g = g.loc[[t for t in order if t in g.index]]
        doc.p("Share of each tuner's wall time spent simulating (the rest is the tuner's own work):")
        doc.table(pd.DataFrame({
            "tuner": g.index, "wall time s": [fmt(v) for v in g["wall_time_s"]],
            "simulation s": [fmt(v) for v in g["sim_time_s"]],
            "simulation share": [f"{s / w:.0%}" if w > 0 else "--" for s, w in zip(g["sim_time_s"], g["wall_time_s"])],
        }))  # fmt: skip


def last_invocation(timing: Path) -> str:
    """``"; its last invocation ran N cases in T s"`` from the runner's ``timing.json``; empty when the folder has
    none, or a file of that name that is not the runner's (the file is optional, and a copied folder may hold one)."""
    try:
        t = json.loads(timing.read_text())
        cases, wall = t["cases_run"], t["wall_time_s"]
    except (OSError, UnicodeDecodeError, ValueError, RecursionError, LookupError, TypeError):
        return ""
    counted = isinstance(cases, int) and not isinstance(cases, bool) and cases >= 0
    timed = isinstance(wall, (int, float)) and not isinstance(wall, bool) and 0 <= wall < math.inf
    return f"; its last invocation ran {cases} cases in {wall:.1f} s" if counted and timed else ""


def section_code(doc: Doc, runs: pd.DataFrame) -> None:
    """Which code computed the cases: one line, or a table when a resumed or merged run mixes versions."""
    columns = ["tunebench_version", "code_fingerprint"]
    if not set(columns) <= set(runs.columns):
        return
    counts = runs.groupby(columns, sort=False, dropna=False).size()
    if len(counts) == 1:
        ver, code = counts.index[0]
        doc.p(f"Every case was computed by tunebench {ver}, code `{code}`.")
        return
    doc.p(f"The cases were computed by {len(counts)} versions of the code (the run was resumed, extended or merged "
          "with --allow-code-change):")  # fmt: skip
    doc.table(pd.DataFrame({"tunebench": [v for v, _ in counts.index], "code fingerprint": [c for _, c in counts.index],
                            "cases": list(counts)}))  # fmt: skip


def section_statistics(doc: Doc, e: dict, cd_path: Path, styles, formats, jobs: FigureJobs | None = None) -> None:
    label = f"{objective_label(e['objective']) if e['metric'] == e['objective'].upper() else e['metric']}, {e['scenario']}"
    st = e["settings"]
    rule = stats.constraint_rule(e)
    doc.h(2, f"Statistics over all plants ({label})")
    doc.p(f"Blocks are the plants: each (plant, tuner) contributes one value, the median cost over the plant's "
          f"instances (a seed is a perturbed plant instance; per plant, the blocks are its instances). {e['blocks']} "
          f"blocks, {len(e['ranking'])} tuners complete on all of them. An unstable loop or a failed tuner counts as "
          f"cost inf: the worst rank, tied with other failures{'; ' + rule if rule else ''}; costs within {st['tie_tolerance']:g} relative are ties. "
          "Pairs are compared on the relative cost difference d = (a - b) / max(|a|, |b|) per block (±1 when only one "
          "failed). Friedman test, then for every pair the Wilcoxon signed-rank test with Holm's correction over all "
          f"pairs, and the Bayesian signed-rank test with a region of practical equivalence of ±{100 * st['rope']:g} % "
          f"on d. Decision from the row's side: equivalent when P(rope) >= {st['equivalence_probability']:g}; better "
          f"(worse) when the Holm p < {st['alpha']:g}, the signed ranks favour the row (the column) and the median d "
          "lies beyond the ROPE on that side; else undecided (and on a single block every pair is undecided). "
          "A12[row, column] is the probability that the row tuner "
          "gets the lower cost (per plant over instances, averaged over plants); 0.56 / 0.64 / 0.71 mark small / "
          "medium / large effects. Every value, for every plant and metric too, is in `stats/verdicts.json` and "
          "`stats/pairs.csv`.")  # fmt: skip
    if e["excluded"]:
        doc.p("Left out of this comparison (not complete on every block): "
              + "; ".join(f"{t} ({why})" for t, why in e["excluded"].items()) + ".")  # fmt: skip
    if not e["ranking"]:
        return
    table = pd.DataFrame({
        "tuner": [r["tuner"] for r in e["ranking"]], "mean rank": [f"{r['mean_rank']:.2f}" for r in e["ranking"]],
        "median of the plant medians": [fmt(math.inf if r["median_cost"] is None else r["median_cost"]) for r in e["ranking"]],
        "plants with the lowest median": [r["n_first"] for r in e["ranking"]],
        "plants with median inf": [r["n_failed"] for r in e["ranking"]],
    })  # fmt: skip
    if rule:
        table["feasible runs"] = [f"{r['n_feasible']} of {r['n_runs']}" for r in e["ranking"]]
    doc.table(table)
    o = e["omnibus"]
    if o["p"] is not None:
        doc.p(f"Friedman: {stats.friedman_text(o)} ({len(e['ranking'])} tuners, {e['blocks']} blocks).")
    doc.figure((jobs or FigureJobs(1)).draw(figures.cd_figure, e, cd_path, styles, formats), f"Critical-difference diagram, {label}: mean ranks over the plants; "
               "bars join the tuners no decision separates (the groups of `stats/verdicts.json`).")  # fmt: skip
    if len(e["ranking"]) >= 2:
        doc.p("Groups no decision separates: " + "; ".join("{" + ", ".join(g) + "}" for g in e["groups"]) + ".")
        doc.p("Decisions (row against column):")
        doc.table(square(stats.decision_matrix(e), None))
        doc.p("Wilcoxon signed-rank p-values, Holm-adjusted over all pairs:")
        doc.table(square(stats.decision_matrix(e, "p_adj"), ".2g"))
        doc.p("P(rope) of the Bayesian signed-rank test:")
        doc.table(square(stats.decision_matrix(e, "p_rope"), ".2f"))
        doc.p("Vargha–Delaney A12 (row beats column):")
        doc.table(square(stats.decision_matrix(e, "a12"), stats.a12_text))
        split = stats.disagreements(e)
        if split:
            doc.p("Mean rank and win count point different ways for: " + "; ".join(
                f"{p['a']} (better mean rank) and {p['b']} (wins {p['losses']} of {p['n']} plants to {p['wins']})" for p in split) + ".")  # fmt: skip


def section_families(doc: Doc, gains: pd.DataFrame, objective: str, scenario: str) -> None:
    """Whether the extra parameters pay: each tuner's cost on a richer family against its cost on pi, per plant."""
    g = gains[(gains["objective"] == objective) & (gains["scenario"] == scenario)]
    if g.empty:
        return
    m = objective_metric(objective)
    doc.h(2, f"Controller families ({objective_label(objective)}, {scenario})")
    doc.p(f"Do the extra parameters of {' and '.join(RICHER_FAMILIES)} pay? For each tuner run on several families: the "
          f"median over the paired instances (same plant and seed) of its {m} on the richer family over its {m} on pi "
          "(below 1: the extra parameters pay; a failure costs inf, and an instance where both failed has no ratio), "
          "and the Wilcoxon test of that pair, over every instance, in the scope's "
          "comparison above (p Holm-adjusted over all pairs of the scope; decision from the richer family's side; A12: "
          "the probability that it beats pi). Table: `stats/family_gains.csv`.")  # fmt: skip
    if is_study(objective):
        doc.p("In a trade-off study each family's cost is normalised on its own family's scale (the front of its own "
              "box's design), so a ratio compares two differently normalised costs, not the two fronts: a richer "
              "family whose front dominates the PI's may still show a ratio above 1. Compare the fronts themselves "
              "(`front.parquet`) before reading a ratio as a verdict on the extra parameters.")  # fmt: skip
    doc.table(pd.DataFrame({"tuner": g["tuner"], "family": g["family"], "plant": g["plant"], "instances with a ratio": g["n"],
                            f"{m} ratio to pi": [fmt(v) for v in g["ratio"]], "A12": [fmt(v) for v in g["a12"]],
                            "p (Holm)": ["--" if np.isnan(v) else f"{v:.2g}" for v in g["p_adj"]],
                            "decision": g["decision"]}))  # fmt: skip


def section_anytime(doc, budget_overall, ecdf, cases, curves, objective, scenario, out, tag, styles, fixed_targets=False,
                    formats=("png",), anytime=None, jobs: FigureJobs | None = None) -> None:  # fmt: skip
    jobs = jobs or FigureJobs(1)
    doc.h(2, f"Fixed budget and fixed target ({objective_label(objective)}, {scenario})")
    b = budget_overall[(budget_overall["objective"] == objective) & (budget_overall["scenario"] == scenario)]
    rel = [c for c in b.columns if c.startswith("rel@")]
    against = "the block's reference cost (0 = the reference; below 0 = better than it)" if fixed_targets else \
        "the best cost any tuner found on that plant and seed (0 = the best)"  # fmt: skip
    doc.p(f"Median over all (plant, seed) runs of the best cost found so far relative to {against}, at each share of "
          "the budget. The excess is a fraction: 0.01 is 1 % above"
          + (", where the reference gaps above are in %" if fixed_targets and not is_study(objective) else "")
          + ". Per plant, with absolute costs: `stats/fixed_budget.csv`.")  # fmt: skip
    if not fixed_targets:
        doc.p("This run folder has no `references.parquet`, so the targets are the best costs of this run: they move when "
              "a tuner is added or removed. `tunebench run --resume DIR` computes the fixed references.")  # fmt: skip
    doc.table(
        pd.DataFrame({"tuner": b["tuner"], "runs": b["n_runs"], **{f"excess {c[4:]}": [fmt(v) for v in b[c]] for c in rel}})
    )
    target = "the reference cost of" if fixed_targets else "the best cost found on"
    doc.figure(jobs.draw(figures.ecdf_figure, ecdf, objective, scenario, out / f"ecdf-{tag}.png", styles, fixed=fixed_targets, formats=formats),
               f"Fraction of runs within 1 %, 5 % and 20 % of {target} their plant and seed, vs evaluations.")  # fmt: skip
    if anytime is not None:
        section_anytime_areas(doc, anytime, objective, scenario, out, tag, styles, formats, curves.shape[1], jobs)
    doc.figure(jobs.draw(figures.convergence_figure, cases, curves, objective, scenario, out / f"convergence-{tag}.png", styles, formats),
               "Best-so-far cost vs evaluations: median (line) and inter-quartile range (band) over seeds.")  # fmt: skip


def section_anytime_areas(
    doc, anytime, objective, scenario, out, tag, styles, formats, width, jobs: FigureJobs | None = None
) -> None:
    """The area under the pooled fixed-target ECDF per tuner and plant, and the performance profile over the plants."""
    auc = anytime["auc"]
    auc = auc[(auc["objective"] == objective) & (auc["scenario"] == scenario) & (auc["precision"] == "all")]
    if len(auc):
        plants = [p for p in dict.fromkeys(auc["plant"]) if p != "all"]
        cells = auc.set_index(["tuner", "plant"])["auc"]
        doc.p(f"Area under the fixed-target ECDF of all targets pooled (IOHanalyzer's AUC): the mean over evaluations 1 "
              f"to {width} of the share of targets reached, on a linear budget axis; 1 = every target at the first "
              "evaluation, 0 = none within the budget. Per precision: `stats/ecdf_auc.csv`.")  # fmt: skip
        doc.table(pd.DataFrame([{"tuner": t, "all plants": f"{cells[(t, 'all')]:.3f}",
                                 **{p: f"{cells[(t, p)]:.3f}" if (t, p) in cells else "n/a" for p in plants}}
                                for t in dict.fromkeys(auc["tuner"])]))  # fmt: skip
    doc.figure((jobs or FigureJobs(1)).draw(figures.profile_figure, anytime["profile"], objective, scenario, out / f"profile-{tag}.png", styles, formats),
               f"Dolan–Moré performance profile: share of plants on which a tuner's median {objective_label(objective)} is within "
               "a factor tau of the best tuner's median there (an inapplicable or failed tuner never is). Ratios: "
               "`stats/performance_ratios.csv`; profile: `stats/performance_profile.csv`.")  # fmt: skip


def section_reference(doc: Doc, run: Run, objective: str, scenario: str) -> None:
    """The reference costs of a study, each tuner's gap to them, and which tuners beat them."""
    if run.references is None:
        return
    from bench.experiment.reference import N_EVALS, POLISH_EVALS, PROCEDURE_VERSION

    m = objective_label(objective)
    doc.h(2, f"Reference costs ({m}, {scenario})")
    constrained = is_constrained(run.runs)
    meets = " that meets the block's constraints" if constrained else ""
    polish = f", then a COBYLA polish from the best point of at most {POLISH_EVALS} more" if constrained else ""
    over = f" ({robust_phrase(run.config)}, the tuners' robust cost)" if robust_phrase(run.config) else ""
    doc.p(f"Every block (plant instance, objective, scenario) has a reference cost: the lowest {m}{over} of a fixed PI inside "
          f"the plant's PI box{meets}, found by a deterministic search of {N_EVALS} grid evaluations (a dense grid, then "
          f"zooming grids around its best minima{polish}; procedure version {PROCEDURE_VERSION}) that no tuner takes part in, so it does "
          "not change when tuners are added or removed. Fixed-target targets and excesses are relative to it. Table: "
          "median over seeds of each tuner's gap to the reference in % (0 = the reference; inf = half or more of the "
          f"runs failed{' or broke a constraint' if constrained else ''}) and how many runs beat it. Per block: `references.parquet`; per tuner and plant: "
          "`stats/reference_gaps.csv`.")  # fmt: skip
    budget = run.config.get("budget")
    if isinstance(budget, int) and 20 * budget > N_EVALS:
        doc.p(f"The tuners' budget here ({budget}) is more than a twentieth of the reference's {N_EVALS} evaluations. "
              "The reference search does not need more: it converges on the box's best fixed PI (it agrees with an "
              "independent optimiser to about 1e-8 relative), so its targets hold for any budget.")  # fmt: skip
    gaps = reference_gaps(run.runs, run.references, BEAT_TOLERANCE)
    gaps = gaps[(gaps["objective"] == objective) & (gaps["scenario"] == scenario)]
    if gaps.empty:
        return
    plants = list(dict.fromkeys(gaps["plant"]))
    refs = gaps.groupby("plant", sort=False)["reference.median"].first()
    rows = [{"tuner": f"reference {m} (median)", **{p: fmt(refs[p]) for p in plants}, "runs beating the reference": ""}]
    for tuner, g in gaps.groupby("tuner", sort=False):
        cells = dict(zip(g["plant"], g["gap_pct.median"]))
        rows.append({"tuner": tuner, **{p: fmt(cells[p]) if p in cells else "n/a" for p in plants},
                     "runs beating the reference": str(int(g["n_beat_reference"].sum()))})  # fmt: skip
    doc.table(pd.DataFrame(rows))
    doc.p(beats_reference_sentence(gaps, run.runs.groupby("tuner")["controller"].first()))
    refs = run.references[(run.references["objective"] == objective) & (run.references["scenario"] == scenario)]
    failed, unstable = refs[refs["cost"].isna()], refs[np.isinf(refs["cost"])]
    edge = refs[refs["on_boundary"].astype(bool)].groupby("plant", sort=False).size()
    if len(edge):
        total = refs.groupby("plant", sort=False).size()
        doc.p("The reference gains lie on the boundary of the PI box on " + ", ".join(f"{p} ({n} of {total[p]} blocks)" for p, n in edge.items())
              + ": there the reference is the box's optimum, and a larger box would lower it.")  # fmt: skip
    bound = set(run.runs.loc[run.runs["constraints"].fillna("") != "", "plant"]) if constrained else set()
    for under in (False, True):  # a plant's blocks without a stable PI, or without one that meets its constraints
        blocks = unstable[unstable["plant"].isin(bound) == under]
        if len(blocks):
            doc.p(f"The reference search found no fixed PI in the box that is stable{' and meets its constraints' * under} "
                  f"on {len(blocks)} block(s) ({', '.join(dict.fromkeys(blocks['plant']))}): they have no target.")  # fmt: skip
    if len(failed):
        doc.p(f"The reference could not be computed on {len(failed)} block(s), which have no target: "
              + "; ".join(f"{p}: {shortened(m, MESSAGE_SHOWN_LENGTH)}" for p, m in failed.groupby("plant", sort=False)["message"].first().items()) + ".")  # fmt: skip


def beats_reference_sentence(gaps: pd.DataFrame, controllers: pd.Series) -> str:
    """Which tuners beat the reference (by more than the tolerance), with their controller family, where and by how much."""
    beat = gaps[gaps["n_beat_reference"] > 0]
    if beat.empty:
        return f"No tuner beats the reference on any block (by more than a relative {BEAT_TOLERANCE:g})."
    parts = []
    for tuner, g in beat.groupby("tuner", sort=False):
        kind = "a fixed PI" if controllers.get(tuner) == "pi" else f"a {controllers.get(tuner)} controller"
        parts.append(f"{tuner} ({kind}) in {int(g['n_beat_reference'].sum())} run(s) (on {', '.join(g['plant'])}; "
                     f"by up to {fmt(-float(g['best_gap_pct'].min()))} %)")  # fmt: skip
    return ("Beating the reference (a cost below it by more than a relative " f"{BEAT_TOLERANCE:g}): " + "; ".join(parts)
            + ". A scheduled controller or a PID family can do better than every fixed PI in the box; "
            "a fixed PI inside the box that does means the reference search missed the optimum there.")  # fmt: skip


def section_boundary(doc: Doc, summary: pd.DataFrame, runs: pd.DataFrame, objective: str, scenario: str) -> None:
    """The tuners whose gains end on the search box, and where the paper plant's box sets its optimum (``runs``: the
    study's)."""
    doc.h(2, f"Search-box boundary ({objective_label(objective)}, {scenario})")
    g = summary[(summary["objective"] == objective) & (summary["scenario"] == scenario)]
    zero = g["zero_term_rate"] if "zero_term_rate" in g else pd.Series(np.nan, index=g.index)  # a folder from before the column
    shown = (g["boundary_rate"] > 0) | (zero > 0)
    g, zero = g[shown], zero[shown]
    if g.empty:
        doc.p("No tuned controller lies on the boundary of its search box.")
    else:
        said = (
            runs["message"].fillna("").str.contains(CLIPPED, regex=False) if "message" in runs else pd.Series(False, runs.index)
        )
        rules = sorted(set(runs.loc[said, "tuner"]) & set(g.loc[g["boundary_rate"] > 0, "tuner"]))
        clipped = (f" The boundary gains of {', '.join(rules)} are a rule's own gains clipped into the box (each such "
                   "case's message says so), not an optimum found.") if rules else ""  # fmt: skip
        doc.p("Plant x tuner pairs whose tuned gains lie on the search-box boundary, or have a gain at 0, in some runs. "
              "On the boundary the optimum found is the box's, not the plant's, and widening the box would change it. "
              "A gain at its lower bound of 0 is counted apart: that is a controller without the term (kp = 0: integral "
              "action alone; kd = 0: no derivative), a structure rather than an edge of the box." + clipped)  # fmt: skip
        doc.table(
            pd.DataFrame(
                {
                    "plant": g["plant"],
                    "tuner": g["tuner"],
                    "runs on the boundary": [f"{v:.0%}" for v in g["boundary_rate"]],
                    "runs with a gain at 0": ["--" if pd.isna(v) else f"{v:.0%}" for v in zero],
                }
            )
        )
    if paper.PAPER_PLANT in set(summary["plant"]) and not is_study(objective):
        facts = paper.box_optimum_facts(paper.PAPER_PLANT, objective)
        constrained = paper.constrained_box_sentence(runs)
        if facts is not None:
            doc.p(paper.box_optimum_sentence(facts, objective, constrained is not None)
                  + ("" if constrained is None else " " + constrained))  # fmt: skip


def section_constraints(doc: Doc, runs: pd.DataFrame, objective: str, scenario: str) -> None:
    """Feasibility rate per tuner and plant, the constraints active at the solutions, and the rules that break them."""
    from bench.tuning.constraints import ACTIVE_TOLERANCE

    table = feasibility_table(runs[(runs["objective"] == objective) & (runs["scenario"] == scenario)])
    if table.empty:
        return
    doc.h(2, f"Constraints ({objective_label(objective)}, {scenario})")
    doc.p("Each tuned controller is judged afresh against its plant's constraints (`feasible`: stable and every constraint "
          f"holding). Active: the share of feasible solutions at which a constraint lies within {ACTIVE_TOLERANCE:.0%} of its "
          "bound; on the box: the share on the search-box boundary. A solution that is interior or on an active constraint "
          "describes the plant, not the box. A controller that breaks a constraint has not solved the problem: the "
          "summary, the verdict, the reference gaps and the fixed targets count its cost as inf, and the reference is "
          "the best fixed PI that meets the constraints.")  # fmt: skip
    study = runs[(runs["objective"] == objective) & (runs["scenario"] == scenario)]
    if "robust_cost" in study and study["robust_cost"].notna().any():
        doc.p("The cost is robust, and so are the constraints: each holds on the aggregate of its metric over the block's "
              "perturbed instances, as the tuners were asked, so a feasible controller may break it on some of those "
              "instances and on the block's own.")  # fmt: skip
    doc.table(pd.DataFrame({"plant": table["plant"], "tuner": table["tuner"], "constraints": table["constraints"],
                            "feasible": [f"{v:.0%}" for v in table["feasible_rate"]], "active": table["active"],
                            "on the box": ["--" if pd.isna(v) else f"{v:.0%}" for v in table["boundary_rate"]]}))  # fmt: skip
    rules = rule_tuners(study)
    broken = table[table["tuner"].isin(rules) & (table["feasible_rate"] < 1)]
    if len(broken):
        doc.p("Rules (tuners that propose a controller without searching: at most one evaluation) are evaluated as they "
              "are, never adjusted to the constraints (only clipped into the search box where a rule's gains fall outside "
              "it); these break them: "
              + "; ".join(f"{t} on {p} ({1 - r:.0%} of runs infeasible)" for t, p, r in zip(broken["tuner"], broken["plant"], broken["feasible_rate"])) + ".")  # fmt: skip


def rule_tuners(runs: pd.DataFrame) -> set[str]:
    """The tuners whose ok runs never evaluated more than one candidate in ``runs`` (rules and hand gains, not
    searches; a tuner without an ok run is none: an error can come at its first evaluation)."""
    ok = runs[runs["status"] == "ok"]
    return set(ok.groupby("tuner")["n_evals"].max().loc[lambda n: n <= 1].index)


def has_fuzzy(runs: pd.DataFrame) -> bool:
    """Whether a fuzzy PI was tuned in ``runs``: the report shows its gain surfaces only then."""
    return "controller" in runs and bool(((runs["controller"] == "fuzzy-pi") & (runs["status"] == "ok")).any())


def section_fuzzy(doc: Doc, out: Path, formats, jobs: FigureJobs | None = None) -> None:
    path = (jobs or FigureJobs(1)).draw(figures.fuzzy_surfaces, out / "fuzzy-surfaces.png", formats).result()
    if path is not None:
        doc.h(2, "Fuzzy PI gain surfaces")
        doc.figure(path, "Gain multipliers of the fuzzy PI over scaled error and change of error (3 = the base gain).")


def section_paper(doc: Doc, runs: pd.DataFrame) -> None:
    doc.h(2, "Paper reproduction")
    found = paper.reproduction(runs)
    if isinstance(found, str):
        doc.p(found)
        return
    intro, table, reasons = found
    doc.p(intro)
    doc.table(table)
    doc.p("Why the numbers differ:")
    doc.ul(reasons)


def section_failures(doc: Doc, runs: pd.DataFrame) -> None:
    doc.h(2, "Failures")
    err = runs[runs["status"] == "error"]
    na = runs[runs["status"] == "not-applicable"]
    if err.empty:
        doc.p("No case ended in an error.")
    else:
        g = err.groupby(["tuner", "plant", "objective", "message"], sort=False)["seed"]
        doc.p(f"{len(err)} case(s) ended in an error; they count as failures (cost inf) in every statistic.")
        doc.table(pd.DataFrame([
            {"tuner": t, "plant": p, "objective": o, "cases": len(s), "seeds": " ".join(map(str, sorted(s))),
             "message": shortened(m, MESSAGE_SHOWN_LENGTH)}
            for (t, p, o, m), s in g
        ]))  # fmt: skip
        # the innermost frames of each distinct failure, once (rows stored before the column existed have none)
        tracebacks = err.assign(traceback=err.get("traceback", pd.Series("", index=err.index)).fillna(""))
        for (t, p, o, m), frames in tracebacks.groupby(["tuner", "plant", "objective", "message"], sort=False)["traceback"]:
            frame = next((text for text in frames if text), "")
            if frame:
                doc.p(f"{t} on {p} ({o}), {shortened(m, MESSAGE_SHOWN_LENGTH)}; where it was raised:")
                doc.code("\n".join(shortened(line, MESSAGE_SHOWN_LENGTH) for line in frame.splitlines()))
    if len(na):
        pairs = na.groupby(["tuner", "plant"], sort=False)["message"].first()
        doc.p("Not applicable (the rule's premise does not hold; not a failure):")
        doc.ul(f"{t} on {p}: {shortened(m, MESSAGE_SHOWN_LENGTH)}" for (t, p), m in pairs.items())
