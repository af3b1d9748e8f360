"""Build the report of a run folder from its stored files, without re-running anything.

``build_report(run_dir)`` reads ``runs.parquet``, ``history.parquet`` and
``config.toml`` and writes ``summary.csv``, ``summary.tex``, ``stats/*.csv``,
``figures/*.png``, ``report.md`` and ``report.html`` (self-contained: figures
embedded as base64 PNG). The document is assembled once as a list of blocks
and rendered to both formats, so the two always say the same thing.
"""

from __future__ import annotations

import base64
import html
import json
import math
import os
import platform
import re
import sys
import tomllib
from dataclasses import dataclass, field
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path

import numpy as np
import pandas as pd

from bench import atomic, figures, stats
from bench.errors import UsageError
from bench.run_folder import HISTORY_COLUMNS, RUNS_COLUMNS, read_table
from bench.summary import (
    GROUP,
    STUDY,
    best_so_far,
    ecdf_curves,
    first_hits,
    fixed_budget_table,
    fmt,
    latex_table,
    summary_table,
)

PACKAGES = ("numpy", "scipy", "control", "numba", "pyswarms", "optuna", "cmaes", "pandas", "pyarrow", "joblib",
            "matplotlib", "scikit-posthocs", "statsmodels")  # fmt: skip
PAPER_PLANT = "stepper"
# the seed paper's Table 2: method -> (overshoot %, rise time s, steady-state error)
PAPER_TABLE2 = {"PI (Kp=20, Ki=40)": (20.0, 0.016, 0.083), "Fuzzy-PI": (10.0, 0.010, 0.035), "PSO-PI (ITAE)": (7.0, 0.013, 0.027)}
PAPER_TUNERS = {"PI (Kp=20, Ki=40)": "hand-pi", "Fuzzy-PI": "fuzzy-pi", "PSO-PI (ITAE)": "pso"}
STEP_COLUMNS = ("overshoot_pct", "rise_time", "steady_state_error")
# boxplots besides the study's own objective (the other metrics are in summary.csv)
BOXPLOT_METRICS = ("overshoot_pct", "rise_time", "steady_state_error", "peak_u")


# --------------------------------------------------------------------------- input


@dataclass
class Run:
    """The stored files of one run folder."""

    path: Path
    runs: pd.DataFrame
    history: pd.DataFrame
    config: dict
    config_text: str

    @property
    def studies(self) -> list[tuple[str, str]]:
        """The (objective, scenario) pairs of the run, in their stored order."""
        return [tuple(s) for s in self.runs[STUDY].drop_duplicates().itertuples(index=False)]


def load_run(run_dir) -> Run:
    """Read a run folder; a missing file or an empty table is a one-line UsageError."""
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
        config = tomllib.loads(text)
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError) as exc:
        raise UsageError(f"{path / 'config.toml'}: {exc}") from None
    return Run(path, runs, history, config, text)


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

    def figure(self, path: Path | None, caption: str) -> None:
        if path is not None:
            self.blocks.append(("figure", (Path(path), caption)))

    def code(self, text: str) -> None:
        self.blocks.append(("code", text))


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


def environment() -> dict[str, str]:
    """Python, platform, CPU and the versions of the numerical packages."""
    cpu = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    info = {"python": sys.version.split()[0], "platform": platform.platform(), "CPU": cpu, "cores": str(os.cpu_count())}
    for name in PACKAGES:
        try:
            info[name] = version(name)
        except PackageNotFoundError:
            info[name] = "not installed"
    return info


def paper_pi_facts() -> dict:
    """Why the paper's PI(20, 40) row cannot come from its own model, computed from the model.

    Returns the closed-loop poles, the PI zero, the measured step metrics on the
    default window and the amplitude and time constant of the slow error mode.
    """
    import control
    import scipy.signal

    from bench.contracts import Controller
    from bench.metrics import evaluate_controller
    from bench.registry import make_plant

    inst = make_plant(PAPER_PLANT).instance()
    kp, ki = inst.hand_gains
    G = control.ss2tf(inst.ss)
    loop = control.tf([kp, ki], [1, 0]) * G
    closed = control.feedback(loop, 1)
    poles = np.sort(closed.poles().real)
    # error of a unit step: E(s) = 1 / (s (1 + L(s)))
    num, den = np.ravel(loop.num[0][0]), np.ravel(loop.den[0][0])
    r, p, _ = scipy.signal.residue(den, np.polymul([1, 0], np.polyadd(den, num)))
    slow = int(np.argmin(np.abs(p.real) + (np.abs(p) < 1e-12) * 1e300))
    metrics = evaluate_controller(inst, Controller("pi", (kp, ki)))
    return {"kp": kp, "ki": ki, "poles": poles, "zero": -ki / kp, "horizon": inst.horizon,
            "slow_pole": float(p[slow].real), "slow_amplitude": float(r[slow].real), **metrics}  # fmt: skip


def box_optimum_facts(plant: str, objective: str, n: int = 15) -> dict | None:
    """Where the objective's minimum over a plant's PI box lies, and whether enlarging the box lowers it.

    Grid search (``n`` x ``n``) over the nominal plant's box, then over boxes
    two and ten times as large. Returns None for a plant without an LTI model.

    Returns
    -------
    dict
        ``hi`` (upper corner), ``best_x`` and ``best`` (grid minimum), ``faces``
        (the box faces it lies on, e.g. ``["ki = 1000"]``), ``enlarged``
        (scale -> grid minimum over ``[lo, scale * hi]``), ``stable_grid`` (the
        loop is stable on every grid point of gains up to ten times the box).
    """
    from bench.engine import closed_loop_stable, simulate
    from bench.problems import OBJECTIVES
    from bench.registry import make_plant

    inst = make_plant(plant).instance()
    if not inst.is_lti:
        return None
    lo, hi = inst.bounds
    column = OBJECTIVES[objective]

    def grid_min(upper, m):
        kp, ki = (g.ravel() for g in np.meshgrid(np.linspace(lo[0], upper[0], m), np.linspace(lo[1], upper[1], m)))
        cost = simulate(inst, np.c_[kp, ki]).integrals[:, column]
        k = int(np.argmin(cost))
        return np.array([kp[k], ki[k]]), float(cost[k]), (kp, ki)

    best_x, best, _ = grid_min(hi, n)  # ~0.2 s on the stepper's 40,001-sample window
    faces = [f"{name} = {v:g}" for name, v, lo_i, hi_i in zip(("kp", "ki"), best_x, lo, hi) if v in (lo_i, hi_i)]
    enlarged = {scale: grid_min(scale * hi, 9)[1] for scale in (2, 10)}
    kp, ki = (g.ravel() for g in np.meshgrid(np.linspace(0, 10 * hi[0], 41)[1:], np.linspace(0, 10 * hi[1], 41)[1:]))
    stable = inst.delay == 0 and math.isinf(inst.u_limit) and bool(np.all(closed_loop_stable(inst.A, inst.B, inst.C, kp, ki)))
    return {"hi": hi, "best_x": best_x, "best": best, "faces": faces, "enlarged": enlarged, "stable_grid": stable}


# --------------------------------------------------------------------------- tables for the page


def interval(median, q25, q75) -> str:
    """``median [q25, q75]``."""
    return f"{fmt(median)} [{fmt(q25)}, {fmt(q75)}]"


def summary_display(summary: pd.DataFrame, objective: str, scenario: str) -> pd.DataFrame:
    """The summary of one study as the report shows it."""
    g = summary[(summary["objective"] == objective) & (summary["scenario"] == scenario)]
    m = objective.upper()
    rows = []
    for _, r in g.iterrows():
        if r["status"] == "not-applicable":
            rows.append({"plant": r["plant"], "tuner": r["tuner"], f"{m} median [IQR]": "not applicable"})
            continue
        rows.append({
            "plant": r["plant"], "tuner": r["tuner"],
            f"{m} median [IQR]": interval(r[f"{m}.median"], r[f"{m}.q25"], r[f"{m}.q75"]),
            f"{m} mean ± std": f"{fmt(r[f'{m}.mean'])} ± {fmt(r[f'{m}.std'])}",
            "success": f"{r['success_rate']:.0%}",
            "overshoot %": fmt(r["overshoot_pct.median"]),
            "rise s": fmt(r["rise_time.median"]),
            "settling s": fmt(r["settling_time.median"]),
            "e_ss": fmt(r["steady_state_error.median"]),
            "evals": fmt(r["mean_evals"]),
            "wall s": fmt(r["mean_wall_time_s"]),
            "on boundary": f"{r['boundary_rate']:.0%}" if np.isfinite(r["boundary_rate"]) else "--",
        })  # fmt: skip
    return pd.DataFrame(rows).fillna("")


def square(matrix: pd.DataFrame, digits: str) -> pd.DataFrame:
    """A k x k matrix with row labels as its first column, values formatted."""
    shown = matrix.map(lambda v: format(v, digits))
    for t in shown.index:
        shown.loc[t, t] = "--"
    return shown.reset_index(names="").astype(str)


def pair_matrix(c: stats.Comparison, column: str) -> pd.DataFrame:
    """A pairwise column of the Wilcoxon table as a symmetric matrix in rank order."""
    m = pd.DataFrame(np.nan, index=c.tuners, columns=c.tuners)
    for row in c.wilcoxon.itertuples(index=False):
        m.loc[row.tuner_a, row.tuner_b] = m.loc[row.tuner_b, row.tuner_a] = getattr(row, column)
    return m


# --------------------------------------------------------------------------- the report


def build_report(run_dir) -> Path:
    """Write summary, stats, figures and the report of a run folder; return the HTML report's path.

    Deterministic: the same stored files give byte-identical tables.
    """
    run = load_run(run_dir)
    out = run.path
    atomic.folder(out / "stats")
    atomic.folder(out / "figures")
    runs = run.runs

    summary = summary_table(runs)
    atomic.to_csv(summary, out / "summary.csv", index=False)
    atomic.write_text(out / "summary.tex", latex_table(summary))

    cases, curves = best_so_far(run.history, runs)
    budget_table = fixed_budget_table(cases, curves)
    budget_overall = fixed_budget_table(cases, curves, by=[*STUDY, "tuner"])
    hits = first_hits(cases, curves)
    ecdf = ecdf_curves(hits, curves.shape[1])
    atomic.to_csv(budget_table, out / "stats" / "fixed_budget.csv", index=False)
    atomic.to_csv(budget_overall, out / "stats" / "fixed_budget_overall.csv", index=False)
    atomic.to_csv(hits, out / "stats" / "fixed_target.csv", index=False)
    atomic.to_csv(ecdf, out / "stats" / "ecdf.csv", index=False)

    comparisons = stats.compare_all(runs)
    for name, table in stats.tables(comparisons).items():
        atomic.to_csv(table, out / "stats" / f"{name}.csv", index=False)

    doc = Doc()
    write_document(doc, run, summary, budget_overall, ecdf, cases, curves, comparisons)
    title = f"tunebench report: {run.config.get('name', out.name)}"
    atomic.write_text(out / "report.md", render_markdown(doc, out))
    atomic.write_text(out / "report.html", render_html(doc, title))
    return out / "report.html"


def write_document(doc, run, summary, budget_overall, ecdf, cases, curves, comparisons) -> None:
    """Fill ``doc`` with every section, drawing the figures on the way."""
    runs, out = run.runs, run.path / "figures"
    colours = figures.tuner_colours(dict.fromkeys(runs["tuner"]))
    doc.h(1, f"tunebench report: {run.config.get('name', run.path.name)}")
    section_experiment(doc, run)
    section_environment(doc, run)
    # the report shows the comparisons on each study's own objective; stats/ has every integral metric
    by_scope = {(c.objective, c.scenario, c.scope): c for c in comparisons if c.metric == c.objective.upper()}
    for objective, scenario in run.studies:
        tag = figures.study_slug(objective, scenario)
        label = f"{objective.upper()}, {scenario}"
        overall = by_scope[(objective, scenario, stats.ALL_PLANTS)]
        doc.h(2, f"Verdict ({label})")
        doc.p(stats.verdict(overall))
        plants = list(dict.fromkeys(runs.loc[(runs["objective"] == objective) & (runs["scenario"] == scenario), "plant"]))
        doc.ul(stats.verdict(by_scope[(objective, scenario, p)]) for p in plants)

        doc.h(2, f"Summary ({label})")
        doc.p("Per plant and tuner over seeds: median [inter-quartile range] and mean ± std of the objective "
              "(mean and std over the finite values; unstable or failed runs count as inf in the median and "
              "quartiles), success rate (ok and stable), medians of the step metrics, mean evaluations and wall "
              "time, and the share of runs whose gains lie on the search-box boundary. All statistics of every "
              "metric: `summary.csv`; a LaTeX table: `summary.tex`.")  # fmt: skip
        doc.table(summary_display(summary, objective, scenario))

        section_statistics(doc, overall, out / f"cd-{tag}.png", colours)
        study = runs[(runs["objective"] == objective) & (runs["scenario"] == scenario)]
        if (study["status"] != "not-applicable").any():
            section_anytime(doc, budget_overall, ecdf, cases, curves, objective, scenario, out, tag, colours)
        else:
            doc.p("No tuner was applicable to any plant of this study: there is no search to compare.")
        doc.h(2, f"Step responses ({label})")
        for plant in plants:
            doc.figure(figures.step_response_figure(runs, objective, scenario, plant, out / f"step-{tag}-{figures.slug(plant)}.png", colours),
                       f"{plant}: output and control signal of each tuner's median-{objective.upper()} controller (nominal plant).")  # fmt: skip
        doc.h(2, f"Distributions ({label})")
        for metric in (objective.upper(), *BOXPLOT_METRICS):
            doc.figure(figures.boxplot_figure(runs, objective, scenario, metric, out / f"box-{tag}-{metric}.png", colours),
                       f"{metric} over seeds per tuner and plant.")  # fmt: skip
        section_boundary(doc, summary, objective, scenario)
    section_fuzzy(doc, out)
    section_paper(doc, runs)
    section_failures(doc, runs)


def section_experiment(doc: Doc, run: Run) -> None:
    c = run.config
    tuners = [t.get("name", "?") if isinstance(t, dict) else str(t) for t in c.get("tuners", [])]
    doc.h(2, "Experiment")
    doc.ul([
        f"name: {c.get('name', '?')}",
        f"tuners ({len(tuners)}): {', '.join(tuners) or 'every registered tuner'}",
        f"plants ({len(c.get('plants', []))}): {', '.join(map(str, c.get('plants', []))) or 'the built-in suite'}",
        f"objectives: {', '.join(map(str, c.get('objectives', [])))}; scenario: {c.get('scenario', '?')}",
        f"seeds: {c.get('seeds', '?')}; budget: {c.get('budget', '?')} evaluations per case; root seed: {c.get('root_seed', '?')}",
        f"cases in runs.parquet: {len(run.runs)} ({', '.join(f'{n} {s}' for s, n in run.runs['status'].value_counts().sort_index().items())})",
    ])  # fmt: skip
    doc.p("The resolved configuration (`config.toml`; `tunebench run config.toml` reproduces the run):")
    doc.code(run.config_text)


def section_environment(doc: Doc, run: Run) -> None:
    env = environment()
    doc.h(2, "Environment")
    timing = run.path / "timing.json"  # written by the runner; optional
    took = ""
    if timing.is_file():
        t = json.loads(timing.read_text())
        took = f"; its last invocation ran {t.get('cases_run', '?')} cases in {t.get('wall_time_s', math.nan):.1f} s"
    doc.p(f"The machine that built this report; the run used n_jobs = {run.config.get('n_jobs', '?')}{took}.")
    doc.table(pd.DataFrame({"item": list(env), "value": list(env.values())}))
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


def section_statistics(doc: Doc, c: stats.Comparison, cd_path: Path, colours) -> None:
    label = f"{c.metric}, {c.scenario}"
    doc.h(2, f"Statistics over all plants ({label})")
    n = c.values.shape[0]
    text = (f"Blocks are (plant, seed) pairs: {n} blocks, {len(c.tuners)} tuners complete on all of them. An unstable "
            "loop or a failed tuner counts as cost inf: the worst rank, tied with other failures. Wilcoxon: paired "
            "differences, two failures are a tie; Holm-adjusted over all pairs. A12[row, column] is the probability "
            "that the row tuner gets the lower cost (per plant over seeds, averaged over plants); 0.56 / 0.64 / 0.71 "
            "mark small / medium / large effects. Every table, for every plant too, is in `stats/`.")  # fmt: skip
    doc.p(text)
    if c.excluded:
        doc.p("Left out of this comparison (not complete on every block): "
              + "; ".join(f"{t} ({why})" for t, why in c.excluded.items()) + ".")  # fmt: skip
    if not c.tuners:
        return
    ranks = pd.DataFrame({"tuner": c.tuners, "mean rank": [f"{c.mean_ranks[t]:.2f}" for t in c.tuners]})
    doc.table(ranks)
    if c.friedman is not None:
        k = len(c.tuners)
        doc.p(f"Friedman: chi2 = {c.friedman[0]:.2f}, {stats.pformat(c.friedman[1])} ({k} tuners, {n} blocks). "
              f"Nemenyi critical difference of mean ranks at alpha = {stats.ALPHA}: {stats.critical_difference(k, n):.2f}.")  # fmt: skip
    doc.figure(figures.cd_figure(c, cd_path, colours), f"Critical-difference diagram, {label}.")
    if len(c.tuners) >= 2:
        doc.p("Pairwise Wilcoxon signed-rank p-values, Holm-adjusted:")
        doc.table(square(pair_matrix(c, "p_holm"), ".2g"))
        doc.p("Vargha–Delaney A12 (row beats column):")
        doc.table(square(c.a12.loc[c.tuners, c.tuners], ".2f"))


def section_anytime(doc, budget_overall, ecdf, cases, curves, objective, scenario, out, tag, colours) -> None:
    doc.h(2, f"Fixed budget and fixed target ({objective.upper()}, {scenario})")
    b = budget_overall[(budget_overall["objective"] == objective) & (budget_overall["scenario"] == scenario)]
    rel = [c for c in b.columns if c.startswith("rel@")]
    doc.p("Median over all (plant, seed) runs of the best cost found so far relative to the best cost any tuner "
          "found on that plant and seed (0 = the best), at each share of the budget. Per plant, with absolute "
          "costs: `stats/fixed_budget.csv`.")  # fmt: skip
    doc.table(pd.DataFrame({"tuner": b["tuner"], "runs": b["n_runs"], **{f"excess {c[4:]}": [fmt(v) for v in b[c]] for c in rel}}))
    doc.figure(figures.ecdf_figure(ecdf, objective, scenario, out / f"ecdf-{tag}.png", colours),
               "Fraction of runs within 1 %, 5 % and 20 % of the best cost found on their plant and seed, vs evaluations.")  # fmt: skip
    doc.figure(figures.convergence_figure(cases, curves, objective, scenario, out / f"convergence-{tag}.png", colours),
               "Best-so-far cost vs evaluations: median (line) and inter-quartile range (band) over seeds.")  # fmt: skip


def section_boundary(doc: Doc, summary: pd.DataFrame, objective: str, scenario: str) -> None:
    doc.h(2, f"Search-box boundary ({objective.upper()}, {scenario})")
    g = summary[(summary["objective"] == objective) & (summary["scenario"] == scenario) & (summary["boundary_rate"] > 0)]
    if g.empty:
        doc.p("No tuned controller lies on the boundary of its search box.")
    else:
        doc.p("Plant x tuner pairs whose tuned gains lie on the search-box boundary in some runs: there the optimum "
              "found is the box's, not the plant's, and widening the box would change it.")  # fmt: skip
        doc.table(pd.DataFrame({"plant": g["plant"], "tuner": g["tuner"], "runs on the boundary": [f"{v:.0%}" for v in g["boundary_rate"]]}))
    if PAPER_PLANT in set(summary["plant"]):
        facts = box_optimum_facts(PAPER_PLANT, objective)
        if facts is not None:
            doc.p(box_optimum_sentence(facts, objective))


def box_optimum_sentence(facts: dict, objective: str) -> str:
    """What :func:`box_optimum_facts` found, in words."""
    m = objective.upper()
    kp, ki = facts["best_x"]
    text = (f"On {PAPER_PLANT} (no actuator limit) the smallest {m} on a grid over the search box is {fmt(facts['best'])} "
            f"at (kp, ki) = ({kp:.4g}, {ki:.4g})")  # fmt: skip
    text += f", on the box boundary ({', '.join(facts['faces'])}). " if facts["faces"] else ", inside the box. "
    e2, e10 = facts["enlarged"][2], facts["enlarged"][10]
    if not (e10 < e2 < facts["best"]):
        return text
    text += f"Enlarging the box keeps lowering it: {fmt(e2)} over a box twice as large, {fmt(e10)} over one ten times as large. "
    if facts["stable_grid"]:
        text += ("The loop is stable for every positive gain (checked on a grid up to ten times the box), so nothing in "
                 "the plant stops the gains from growing: the optimum is set by the box, not by the plant. ")  # fmt: skip
    return text + "Any \"PSO-PI is optimal\" claim on this plant is therefore a claim about the chosen box."


def section_fuzzy(doc: Doc, out: Path) -> None:
    path = figures.fuzzy_surfaces(out / "fuzzy-surfaces.png")
    if path is not None:
        doc.h(2, "Fuzzy PI gain surfaces")
        doc.figure(path, "Gain multipliers of the fuzzy PI over scaled error and change of error (3 = the base gain).")


def section_paper(doc: Doc, runs: pd.DataFrame) -> None:
    doc.h(2, "Paper reproduction")
    sub = runs[(runs["plant"] == PAPER_PLANT) & (runs["scenario"] == "servo") & (runs["status"] == "ok")]
    if sub.empty:
        doc.p(f"The paper's plant ({PAPER_PLANT}, servo scenario) is not in this run.")
        return
    objective = "itse" if "itse" in set(sub["objective"]) else sub["objective"].iloc[0]
    sub = sub[sub["objective"] == objective]
    rows = []
    for method, (over, rise, sse) in PAPER_TABLE2.items():
        tuner = PAPER_TUNERS[method]
        g = sub[sub["tuner"] == tuner]
        measured = [fmt(float(np.median(g[c]))) if len(g) else "not in run" for c in STEP_COLUMNS]
        gains = f"{fmt(float(np.median(g['kp'])))}, {fmt(float(np.median(g['ki'])))}" if len(g) else "--"
        rows.append({"method": method, "paper overshoot %": fmt(over), "paper rise s": fmt(rise), "paper e_ss": fmt(sse),
                     "tuner": tuner, "median kp, ki": gains, "overshoot %": measured[0], "rise s": measured[1],
                     "e_ss": measured[2]})  # fmt: skip
    doc.p(f"The seed paper's Table 2 beside the medians over seeds measured here on {PAPER_PLANT} "
          f"(tuned for {objective.upper()}; unity feedback; rise time 10-90 %; e_ss = error at the end of the window).")  # fmt: skip
    doc.table(pd.DataFrame(rows))
    f = paper_pi_facts()
    poles = ", ".join(f"{p:.4g}" for p in f["poles"])
    doc.p("Why the numbers differ:")
    doc.ul([
        f"With unity feedback, PI({f['kp']:g}, {f['ki']:g}) around the paper's own G(s) has closed-loop poles {poles}: "
        f"all real. The step response has {fmt(f['overshoot_pct'])} % overshoot and a {1e3 * f['rise_time']:.2g} ms rise time, "
        "not 20 % and 16 ms. The paper's PI row does not follow from its stated model and gains.",
        f"The PI zero at {f['zero']:.4g} nearly cancels the closed-loop pole at {f['slow_pole']:.4g}: that mode keeps an error "
        f"amplitude of {f['slow_amplitude']:.3g} decaying with a time constant of {-1 / f['slow_pole']:.2g} s, longer than the "
        f"{f['horizon']:g} s window. The error at the end of the window is {fmt(f['steady_state_error'])}; the true "
        "steady-state error of this type-1 loop is zero, so any 'steady-state error' here is a property of the window length.",
        "The paper gives neither the fuzzy scaling factors nor the PSO search box. Its PSO listing (PSO_PI.m) sets "
        "2 particles and 2 steps with positions from rand() in [0, 1], which cannot reach gains like Kp=20; its text "
        "selects ITSE (eq. 6) while its Table 2 labels the PSO row ITAE. Here every tuner works under the same budget "
        f"and box and, in this table, minimises {objective.upper()}.",
    ] + ([pso_boundary_sentence(sub)] if "pso" in set(sub["tuner"]) else []))  # fmt: skip


def pso_boundary_sentence(sub: pd.DataFrame) -> str:
    """How often PSO's gains ended on the box boundary on the paper's plant."""
    g = sub[sub["tuner"] == "pso"]
    share = float(g["on_boundary"].astype(bool).mean())
    if share == 0:
        return f"PSO's gains on {PAPER_PLANT} never ended on the search-box boundary in this run."
    return (f"In {share:.0%} of the runs PSO's gains ended on the search-box boundary (see the boundary section): "
            "there its step metrics describe the box, not an optimum of the plant.")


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
            {"tuner": t, "plant": p, "objective": o, "cases": len(s), "seeds": " ".join(map(str, sorted(s))), "message": m}
            for (t, p, o, m), s in g
        ]))  # fmt: skip
    if len(na):
        pairs = na.groupby(["tuner", "plant"], sort=False)["message"].first()
        doc.p("Not applicable (the rule's premise does not hold; not a failure):")
        doc.ul(f"{t} on {p}: {m}" for (t, p), m in pairs.items())
