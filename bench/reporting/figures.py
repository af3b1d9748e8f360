"""The figures of a run report.

Every function draws on a :class:`matplotlib.figure.Figure` (no pyplot: no
global figure state, no interactive backend), saves it as a PNG (which the
report embeds) and in the other requested ``formats`` (PDF, SVG) next to it,
and returns the PNG's path, or None when there is nothing to draw. Each tuner
has one fixed style (colour, marker, line style, see :func:`tuner_styles`), so
a tuner looks the same in every figure and in every run.
"""

from __future__ import annotations

import hashlib
import re
from importlib.metadata import entry_points
from pathlib import Path
from typing import NamedTuple

import matplotlib
import matplotlib.ticker
import numpy as np
import pandas as pd
from matplotlib.figure import Figure

from bench.model import atomic
from bench.model.controllers import CONTROLLER_PARAMS
from bench.reporting.summary import objective_label, quantile

matplotlib.use("Agg")

DPI = 150  # of the PNGs; PDF and SVG are vector formats
# a time axis is drawn logarithmic when the responses rise this much faster than the window
FAST_RISE = 0.02
# a positive metric is drawn on a log axis when it spans more than this ratio
LOG_SPAN = 30.0
# no creation date in the vector files, so the same run gives the same bytes
VECTOR_METADATA = {"pdf": {"CreationDate": None}, "svg": {"Date": None}}
UNITS = {"overshoot_pct": "%", "rise_time": "s", "settling_time": "s"}


# the longest slug: a file name holds one or two and takes 255 bytes; a plant spec of many parameters is longer
SLUG_LENGTH = 100


def slug(text: str) -> str:
    """A file-name-safe form of a plant spec or tuner name; over :data:`SLUG_LENGTH` characters, its start and a hash
    of the whole text."""
    safe = re.sub(r"[^A-Za-z0-9._=-]+", "_", text)
    if len(safe) <= SLUG_LENGTH:
        return safe
    return f"{safe[: SLUG_LENGTH - 17]}~{hashlib.sha256(text.encode()).hexdigest()[:16]}"


def study_slug(objective: str, scenario: str) -> str:
    """File-name prefix of a study."""
    name = slug(objective)  # a study's criteria hold commas and @
    return name if scenario == "servo" else f"{name}-{scenario}"


class Style(NamedTuple):
    """How one tuner is drawn."""

    colour: tuple
    marker: str
    linestyle: str
    hatch: str  # of a box: tells apart the boxes of two tuners with one colour


MARKERS = ("o", "s", "^", "D", "v", "P", "X")
LINESTYLES = ("-", "--", ":", "-.")
HATCHES = ("", "///", "...", "xxx")
# on a line plot, a marker every this fraction of the axes diagonal
MARK_EVERY = 0.12


def style_slots(tuners) -> list[str]:
    """The order styles are handed out in: the registered tuner names (sorted, as the registry lists them), then
    the tuners of ``tuners`` no installed plugin registers, in their given order.

    Read from the entry points, without importing any plugin.
    """
    registered = sorted({ep.name for ep in entry_points(group="tunebench.tuners")})
    return registered + [t for t in dict.fromkeys(tuners) if t not in registered]


def slot_style(i: int) -> Style:
    """The style of slot ``i``: a tab10 colour; the first ten slots solid (boxes plain), each further ten another
    line style (and box hatch).

    Markers cycle with period 7, so two slots of one colour (ten apart) also differ in marker.
    """
    tens = (i // 10) % len(LINESTYLES)
    return Style(matplotlib.colormaps["tab10"](i % 10), MARKERS[i % len(MARKERS)], LINESTYLES[tens], HATCHES[tens])


def tuner_styles(tuners) -> dict[str, Style]:
    """Tuner -> its fixed style: that of its slot in :func:`style_slots`, so it does not depend on which
    other tuners a run has."""
    slots = {t: i for i, t in enumerate(style_slots(tuners))}
    return {t: slot_style(slots[t]) for t in dict.fromkeys(tuners)}


def line_style(style: Style) -> dict:
    """Keyword arguments of ``Axes.plot`` for a tuner's line: colour, line style, sparse markers."""
    return {"color": style.colour, "ls": style.linestyle, "marker": style.marker, "markevery": MARK_EVERY,
            "ms": 4, "mfc": "none", "mew": 0.9}  # fmt: skip


def grid(n: int, *, width: float = 4.2, height: float = 3.0, **kw) -> tuple[Figure, list]:
    """A figure with ``n`` panels on a near-square grid (unused panels removed), room on the right for a legend.

    Margins are fixed rather than computed by a layout engine: on a nine-panel
    figure the constrained layout costs as much time as drawing it.
    """
    cols = int(np.ceil(np.sqrt(n)))
    rows = int(np.ceil(n / cols))
    fig = Figure(figsize=(width * cols + 2.2, height * rows + 0.9))
    axes = fig.subplots(rows, cols, squeeze=False, **kw).ravel()
    fig.subplots_adjust(left=0.7 / fig.get_figwidth(), right=1 - 2.4 / fig.get_figwidth(),
                        top=1 - 0.6 / fig.get_figheight(), bottom=1.1 / fig.get_figheight(), hspace=0.75, wspace=0.3)  # fmt: skip
    for ax in axes[n:]:
        ax.remove()
    return fig, list(axes[:n])


def save(fig: Figure, path: Path, formats=("png",)) -> Path:
    """Write ``fig`` as the PNG ``path`` and, next to it, in each other format of ``formats``; return ``path``.

    The PNG is always written: the report embeds it.
    """
    atomic.savefig(fig, path, dpi=DPI)
    for fmt in dict.fromkeys(formats):
        if fmt != "png":
            with matplotlib.rc_context({"svg.hashsalt": "tunebench"}):  # fixed element ids
                atomic.savefig(fig, Path(path).with_suffix(f".{fmt}"), dpi=DPI, metadata=VECTOR_METADATA[fmt])
    return Path(path)


def log_axis(ax, which: str = "y", minor: bool = False) -> None:
    """A log scale, by default without minor ticks (they cost more drawing time than they add)."""
    getattr(ax, f"set_{which}scale")("log")
    if not minor:
        getattr(ax, f"{which}axis").set_minor_locator(matplotlib.ticker.NullLocator())


def plot_samples(n: int, log: bool, limit: int = 2000) -> np.ndarray:
    """At most ``limit`` sample indices of a trajectory of length ``n``: log-spaced for a log time axis."""
    if n <= limit:
        return np.arange(n)
    grid = np.geomspace(1, n - 1, limit) if log else np.linspace(0, n - 1, limit)
    return np.unique(np.round(grid).astype(int))


def legend(fig: Figure, handles, labels) -> None:
    """One legend for the whole figure, outside the panels."""
    x = fig.subplotpars.right + 0.15 / fig.get_figwidth()
    fig.legend(handles, labels, loc="upper left", bbox_to_anchor=(x, fig.subplotpars.top), fontsize="small", frameon=False)


# --------------------------------------------------------------------------- step responses


def median_case(group: pd.DataFrame) -> pd.Series | None:
    """The run whose cost is the median of an ok group (the lower median; ties by seed), or None.

    None too when that run's controller is unstable: a trade-off case whose
    front is empty has a finite cost (1) but nothing stable to show.
    """
    ok = group[group["status"] == "ok"].sort_values(["cost", "seed"], kind="stable")
    if ok.empty:
        return None
    row = ok.iloc[(len(ok) - 1) // 2]
    return row if np.isfinite(row["cost"]) and bool(row.get("stable", True)) else None


def median_controllers(runs: pd.DataFrame, objective: str, scenario: str, plant: str) -> pd.DataFrame:
    """Per tuner, its median-cost run on one plant (tuners whose median run failed are left out)."""
    sub = runs[(runs["objective"] == objective) & (runs["scenario"] == scenario) & (runs["plant"] == plant)]
    rows = [r for _, g in sub.groupby("tuner", sort=False) if (r := median_case(g)) is not None]
    return pd.DataFrame(rows)


def step_response_figure(
    runs: pd.DataFrame, objective: str, scenario: str, plant: str, path: Path, styles, formats=("png",)
) -> Path | None:
    """Output and control signal of each tuner's median-cost controller on the nominal plant.

    One batched simulation per controller family: the figure re-simulates one
    controller per tuner and nothing else. None when no tuner has a stable
    median run or the plant is not registered here.
    """
    from bench.simulation.engine import simulate
    from bench.model.errors import UsageError
    from bench.model.registry import make_plant

    chosen = median_controllers(runs, objective, scenario, plant)
    if chosen.empty:
        return None
    try:
        inst = make_plant(plant).instance()
    except UsageError:  # the plant's plugin is not installed here: nothing to re-simulate
        return None
    fig = Figure(figsize=(12, 6.5))
    ax_y, ax_u = fig.subplots(2, 1, sharex=True)
    fig.subplots_adjust(left=0.07, right=0.82, top=0.94, bottom=0.09, hspace=0.08)
    rise = chosen["rise_time"].to_numpy(dtype=float)
    fast = bool(np.all(np.isfinite(rise)) and rise.max() < FAST_RISE * inst.horizon)
    for kind, g in chosen.groupby("controller", sort=False):
        X = g[list(CONTROLLER_PARAMS[kind])].to_numpy(dtype=float)
        sim = simulate(inst, X, controller=kind, store=True, scenario=scenario)
        assert sim.y is not None and sim.u is not None  # stored
        k = plot_samples(len(sim.t), fast)  # a log axis starts at k = 1, not t = 0
        for i, tuner in enumerate(g["tuner"]):
            if not (sim.stable[i] and np.isfinite(sim.y[i, k]).all()):
                # stable on its own perturbed instance, not on the nominal plant: a legend entry, no line
                ax_y.plot([], [], lw=1.2, label=f"{tuner} (nominal: unstable)",
                          **(line_style(styles[tuner]) | {"markevery": None}))  # fmt: skip
                continue
            ax_y.plot(sim.t[k], sim.y[i, k], lw=1.2, label=tuner, **line_style(styles[tuner]))
            ax_u.plot(sim.t[k], sim.u[i, k], lw=1.0, **line_style(styles[tuner]))
    ax_y.axhline(sim.r, color="k", lw=0.6, ls=":")
    ax_y.set_ylabel("output y")
    ax_u.set_ylabel("control u")
    ax_u.set_xlabel("time (s)" + (", log scale" if fast else ""))
    if fast:
        log_axis(ax_u, "x")
    what = "unit reference step" if scenario == "servo" else "unit load step at the plant input"
    ax_y.set_title(f"{plant}: median-{objective_label(objective)} controller of each tuner, {what}")
    legend(fig, *ax_y.get_legend_handles_labels())
    return save(fig, path, formats)


# --------------------------------------------------------------------------- anytime views


def convergence_figure(
    cases: pd.DataFrame, curves: np.ndarray, objective: str, scenario: str, path: Path, styles, formats=("png",)
) -> Path | None:
    """Median and inter-quartile band of the best-so-far cost vs evaluations, per tuner, per plant."""
    mask = (
        (cases["objective"] == objective) & (cases["scenario"] == scenario) & (cases["status"] != "not-applicable")
    ).to_numpy()
    sub = cases[mask]
    if sub.empty:
        return None
    plants = list(dict.fromkeys(sub["plant"]))
    fig, axes = grid(len(plants))
    handles = {}
    evals = np.arange(1, curves.shape[1] + 1)
    for ax, plant in zip(axes, plants):
        for tuner, idx in sub[sub["plant"] == plant].groupby("tuner", sort=False).groups.items():
            width = int(sub.loc[idx, "budget"].max())
            q25, med, q75 = (
                np.where(np.isfinite(q), q, np.nan) for q in quantile(curves[idx, :width], [0.25, 0.5, 0.75], axis=0)
            )
            if np.all(np.isnan(med)):
                continue
            (line,) = ax.plot(evals[:width], med, lw=1.2, **line_style(styles[tuner]))
            ax.fill_between(evals[:width], q25, q75, color=styles[tuner].colour, alpha=0.15, lw=0)
            handles[tuner] = line
        log_axis(ax, minor=True)  # a narrow range has no major tick inside
        ax.set_title(plant, fontsize="medium")
        ax.set_xlabel("evaluations")
        ax.set_ylabel(f"best {objective_label(objective)}")
    legend(fig, list(handles.values()), list(handles))
    fig.suptitle(f"Convergence: median and IQR of the best-so-far {objective_label(objective)} ({scenario})")
    return save(fig, path, formats)


def ecdf_figure(
    ecdf: pd.DataFrame, objective: str, scenario: str, path: Path, styles, fixed: bool = True, formats=("png",)
) -> Path | None:
    """Fixed-target ECDF: fraction of runs within each precision of the target, vs evaluations.

    ``fixed``: the targets are the blocks' reference costs (else the best cost any tuner of the run found).
    """
    sub = ecdf[(ecdf["objective"] == objective) & (ecdf["scenario"] == scenario)]
    if sub.empty:
        return None
    precisions = list(dict.fromkeys(sub["precision"]))
    fig, axes = grid(len(precisions), width=4.5, height=3.3, sharey=True)
    handles = {}
    for ax, precision in zip(axes, precisions):
        for tuner, g in sub[sub["precision"] == precision].groupby("tuner", sort=False):
            (line,) = ax.step(g["evals"], g["fraction"], where="post", lw=1.2, **line_style(styles[tuner]))
            handles[tuner] = line
        log_axis(ax, "x")
        ax.set_ylim(-0.02, 1.02)
        title = (
            "all targets pooled"
            if precision == "all"
            else f"within {float(precision):.0%} of the {'reference' if fixed else 'best'}"
        )
        ax.set_title(title, fontsize="medium")
        ax.set_xlabel("evaluations")
        ax.set_ylabel("fraction of runs")
    legend(fig, list(handles.values()), list(handles))
    target = "the reference cost of" if fixed else "best cost any tuner found on"
    fig.suptitle(f"Fixed-target ECDF, {objective_label(objective)} ({scenario}); target = {target} that plant and seed")
    return save(fig, path, formats)


def profile_figure(profile: pd.DataFrame, objective: str, scenario: str, path: Path, styles, formats=("png",)) -> Path | None:
    """Dolan-Moré performance profile of one study (:func:`bench.reporting.summary.performance_profile`), log tau axis.

    None with fewer than two tuners (every ratio is 1).
    """
    sub = profile[(profile["objective"] == objective) & (profile["scenario"] == scenario)]
    if sub["tuner"].nunique() < 2:
        return None
    top = float(sub["tau"].max())
    right = top * 1.5 if top > 1 else 2.0  # room to see where each profile ends
    fig = Figure(figsize=(9, 5))
    ax = fig.subplots()
    fig.subplots_adjust(left=0.09, right=0.74, top=0.9, bottom=0.12)
    for tuner, g in sub.groupby("tuner", sort=False):
        ax.step(
            [*g["tau"], right], [*g["rho"], g["rho"].iloc[-1]], where="post", lw=1.2, label=tuner, **line_style(styles[tuner])
        )
    log_axis(ax, "x", minor=True)
    ax.set_xlim(1, right)
    ax.set_ylim(-0.02, 1.02)
    ax.set_xlabel("tau: cost ratio to the best tuner's median on the plant (log scale)")
    ax.set_ylabel("share of plants with ratio <= tau")
    ax.set_title(f"Performance profile over the plants, median {objective_label(objective)} ({scenario})", fontsize="medium")
    legend(fig, *ax.get_legend_handles_labels())
    return save(fig, path, formats)


# --------------------------------------------------------------------------- distributions and ranks


def draw_boxes(ax, data: list[np.ndarray], styles: list[Style]) -> None:
    """Tukey boxplots (whiskers to the furthest point within 1.5 IQR) drawn as four collections.

    Equivalent to ``Axes.boxplot`` on finite data, at a fraction of its drawing
    time (one artist per element kind instead of several per box).
    """
    x = np.arange(1, len(data) + 1)
    stats = []
    for d in data:
        if len(d) == 0:
            stats.append((np.nan,) * 5)
            continue
        q25, med, q75 = np.quantile(d, [0.25, 0.5, 0.75])
        reach = 1.5 * (q75 - q25)
        inside = d[(d >= q25 - reach) & (d <= q75 + reach)]
        stats.append((inside.min(), q25, med, q75, inside.max()))
    lo, q25, med, q75, hi = np.array(stats).T
    ax.vlines(x, lo, hi, colors="k", lw=0.8)
    bars = ax.bar(x, q75 - q25, bottom=q25, width=0.6, color=[s.colour for s in styles], edgecolor="k", lw=0.6)
    for bar, style in zip(bars, styles):
        bar.set_hatch(style.hatch)
    ax.hlines(med, x - 0.3, x + 0.3, colors="k", lw=1.6)
    fx = [np.full(np.sum((d < low) | (d > high)), xi) for d, low, high, xi in zip(data, lo, hi, x)]
    fy = [d[(d < low) | (d > high)] for d, low, high in zip(data, lo, hi)]
    if fx and sum(map(len, fx)):
        ax.scatter(np.concatenate(fx), np.concatenate(fy), s=6, facecolors="none", edgecolors="k", lw=0.5)


def boxplot_figure(
    runs: pd.DataFrame, objective: str, scenario: str, metric: str, path: Path, styles, formats=("png",)
) -> Path | None:
    """Distribution of one metric per tuner over seeds, one panel per plant.

    Infinite values (unstable loops, failed cases) cannot be drawn: the tick
    label says how many a tuner had.
    """
    sub = runs[(runs["objective"] == objective) & (runs["scenario"] == scenario) & (runs["status"] != "not-applicable")]
    if sub.empty or metric not in sub:
        return None
    plants = list(dict.fromkeys(sub["plant"]))
    fig, axes = grid(len(plants), width=5.0, height=3.4)
    for ax, plant in zip(axes, plants):
        groups = list(sub[sub["plant"] == plant].groupby("tuner", sort=False))
        data = [np.where(g["status"] == "ok", g[metric].to_numpy(dtype=float), np.inf) for _, g in groups]
        finite = [d[np.isfinite(d)] for d in data]
        labels = [
            t + (f" ({int((~np.isfinite(d)).sum())} inf)" if (~np.isfinite(d)).any() else "") for (t, _), d in zip(groups, data)
        ]
        draw_boxes(ax, finite, [styles[t] for t, _ in groups])
        ax.set_xticks(np.arange(1, len(labels) + 1), labels, rotation=60, ha="right", fontsize="x-small")
        positive = np.concatenate(finite) if finite else np.empty(0)
        positive = positive[positive > 0]
        if len(positive) and positive.max() > LOG_SPAN * positive.min() and len(positive) == sum(map(len, finite)):
            log_axis(ax)
        ax.set_title(plant, fontsize="medium")
        unit = f" ({UNITS[metric]})" if metric in UNITS else ""
        ax.set_ylabel(metric + unit)
    fig.suptitle(f"{metric} of the tuned controllers over seeds (tuned for {objective_label(objective)}, {scenario})")
    return save(fig, path, formats)


def cd_inputs(record: dict) -> tuple[pd.Series, pd.DataFrame]:
    """Mean ranks and the significance matrix the diagram of a ``stats/verdicts.json`` record is drawn from."""
    from bench.reporting.stats import separation_matrix

    ranks = pd.Series({r["tuner"]: r["mean_rank"] for r in record["ranking"]})
    return ranks, separation_matrix(record)


def cd_figure(record: dict, path: Path, styles, formats=("png",)) -> Path | None:
    """Critical-difference diagram of one ``stats/verdicts.json`` record, None with fewer than 2 tuners or blocks.

    The bars join the tuners no decision separates: the record's ``groups``,
    not a separate mean-rank test.
    """
    import scikit_posthocs as sp

    k, n = len(record["ranking"]), record["blocks"]
    if k < 2 or n < 2:
        return None
    ranks, significance = cd_inputs(record)
    fig = Figure(figsize=(10, 1.6 + 0.28 * k), layout="constrained")
    ax = fig.subplots()
    sp.critical_difference_diagram(ranks, significance, ax=ax, alpha=record["settings"]["alpha"],
                                   color_palette={t: styles[t].colour for t in ranks.index})  # fmt: skip
    fig.suptitle(
        f"Mean ranks on {record['metric']} over {n} blocks, one per {record['block']}; bars join tuners no decision separates",
        fontsize="medium",
    )
    return save(fig, path, formats)


def fuzzy_surfaces(path: Path, formats=("png",)) -> Path | None:
    """The fuzzy PI gain surfaces, when the fuzzy module provides them (else None)."""
    try:
        from bench.loop.fuzzy import surfaces_figure
    except ImportError:
        return None
    return save(surfaces_figure(), path, formats)


# --------------------------------------------------------------------------- trade-offs


def positive_log(ax, values: np.ndarray, which: str) -> None:
    """A log axis when the positive ``values`` span more than :data:`LOG_SPAN`."""
    values = values[np.isfinite(values)]
    if len(values) and values.min() > 0 and values.max() > LOG_SPAN * values.min():
        log_axis(ax, which, minor=True)


def front_figure(surfaces: pd.DataFrame, objective: str, path: Path, styles, formats=("png",)) -> Path | None:
    """Each tuner's median attainment surface over seeds, one panel per plant and pair of criteria (a staircase each)."""
    if surfaces.empty:
        return None
    panels = list(surfaces.groupby(["plant", "x", "y"], sort=False))
    fig, axes = grid(len(panels))
    handles = {}
    for ax, ((plant, x, y), g) in zip(axes, panels):
        for tuner, points in g.groupby("tuner", sort=False):
            order = points.sort_values("x_value")
            (line,) = ax.plot(
                order["x_value"],
                order["y_value"],
                drawstyle="steps-post",
                lw=1.2,
                **(line_style(styles[tuner]) | {"markevery": 1}),
            )  # every point: a surface may be one point
            handles[tuner] = line
        positive_log(ax, g["x_value"].to_numpy(dtype=float), "x")
        positive_log(ax, g["y_value"].to_numpy(dtype=float), "y")
        ax.set_title(plant, fontsize="medium")
        ax.set_xlabel(x)
        ax.set_ylabel(y)
    legend(fig, list(handles.values()), list(handles))
    fig.suptitle(f"Median (50 %) attainment surface over seeds of each tuner's front, {objective} (lower left is better)")
    return save(fig, path, formats)


def eaf_difference_figure(diff: pd.DataFrame, path: Path, formats=("png",)) -> Path | None:
    """Where one tuner's fronts attain more than the other's: rectangles shaded by the difference, one panel per plant."""
    if diff.empty:
        return None
    from matplotlib.collections import PolyCollection
    from matplotlib.colors import to_rgba

    panels = list(diff.groupby("plant", sort=False))
    fig, axes = grid(len(panels))
    a, b, x, y = diff.iloc[0][["a", "b", "x", "y"]]
    for ax, (plant, g) in zip(axes, panels):
        lower = g[["x_lower", "y_lower"]].to_numpy(dtype=float)
        upper = g[["x_upper", "y_upper"]].to_numpy(dtype=float)
        span = np.vstack([lower, np.where(np.isfinite(upper), upper, lower)])
        right, top = span.max(axis=0) + 0.05 * np.ptp(span, axis=0)
        # one collection of rectangles per panel (tens of thousands of them: one artist each would take minutes),
        # rasterised in PDF and SVG
        (x0, y0), (x1, y1) = lower.T, np.minimum(upper, [right, top]).T
        corners = np.stack([np.column_stack(c) for c in ((x0, y0), (x1, y0), (x1, y1), (x0, y1))], axis=1)
        d = g["difference"].to_numpy(dtype=float)
        colours = np.where((d > 0)[:, None], to_rgba("tab:blue"), to_rgba("tab:red"))
        colours[:, 3] = np.minimum(1.0, np.abs(d))
        ax.add_collection(PolyCollection(list(corners), facecolors=colours, edgecolors="none", linewidths=0, rasterized=True))
        ax.set_xlim(span[:, 0].min(), right)
        ax.set_ylim(span[:, 1].min(), top)
        ax.set_title(plant, fontsize="medium")
        ax.set_xlabel(x)
        ax.set_ylabel(y)
    fig.suptitle(f"EAF difference: blue where {a} attains more often than {b}, red the reverse (darker: a larger share of seeds)")
    return save(fig, path, formats)


def knee_response_figure(knees: pd.DataFrame, path: Path, formats=("png",)) -> Path | None:
    """The output of each plant's best knee controller on the nominal plant: reference step (top) and load step (bottom)."""
    from bench.model.errors import UsageError
    from bench.model.registry import make_plant
    from bench.simulation.engine import simulate

    if knees.empty:
        return None
    fig = Figure(figsize=(4.2 * len(knees) + 0.6, 6.0))
    axes = fig.subplots(2, len(knees), squeeze=False)
    fig.subplots_adjust(left=0.5 / fig.get_figwidth(), right=0.98, top=0.9, bottom=0.1, hspace=0.35, wspace=0.3)
    for column, (_, knee) in enumerate(knees.iterrows()):
        try:
            inst = make_plant(knee["plant"]).instance()
        except UsageError:  # the plant's plugin is not installed here
            continue
        x = np.array([[knee[p] for p in CONTROLLER_PARAMS[knee["controller"]]]], dtype=float)
        for row, scenario in enumerate(("servo", "load")):
            sim = simulate(inst, x, controller=knee["controller"], store=True, scenario=scenario)
            assert sim.y is not None  # stored
            ax = axes[row, column]
            ax.plot(sim.t, sim.y[0], lw=1.2)
            ax.set_title(f"{knee['plant']}: {'reference' if scenario == 'servo' else 'load'} step", fontsize="medium")
            ax.set_xlabel("time (s)")
            ax.set_ylabel("output y")
    fig.suptitle(f"Knee controller of the best front per plant ({knees['objective'].iloc[0]}, nominal plant)")
    return save(fig, path, formats)
