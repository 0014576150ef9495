"""The paper's result figures (Figs. 5-7) drawn from the tidy tables of :mod:`m3l.tables`.

Each function takes a frame and returns a ``matplotlib.figure.Figure`` built without pyplot, so
nothing leaks between figures in long scripts and no display is needed. Every figure draws
whatever tasks and methods the frame has, in the paper's order and with one colour per method
shared by all figures; a smoke run with one task and two methods still renders.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import pandas as pd
import seaborn as sns
from matplotlib.figure import Figure
from matplotlib.ticker import EngFormatter
from matplotlib.lines import Line2D
from matplotlib.patches import Patch

from m3l.atomic import atomic_save_figure
from m3l.catalog import MAIN_FRAME_STACK, TASK_TITLES, TASKS
from m3l.methods import METHODS

METHOD_ORDER: tuple[str, ...] = tuple(METHODS)
METHOD_LABELS: dict[str, str] = {
    "m3l": "M3L",
    "m3l_vision_policy": "M3L (vision policy)",
    "sequential": "Sequential",
    "vision_only": "Vision only",
    "end_to_end": "End-to-end",
}
METHOD_PALETTE: dict[str, tuple[float, float, float]] = dict(
    zip(METHOD_ORDER, sns.color_palette("colorblind", len(METHOD_ORDER))))
METRIC_LABELS: dict[str, str] = {
    "success": "Success rate",
    "return": "Return",
    "length": "Episode length",
    "success_rate": "Success rate",
    "ep_return_mean": "Episode return",
}
UNKNOWN_COLOUR = (0.5, 0.5, 0.5)
STYLE = "whitegrid"
# A rate's axis is always its whole range: autoscaling an all-zero curve gives +-0.04, which
# reads as noise around a level instead of "nothing learned". Curves get a margin so a line at 0
# or 1 is not hidden by the spine; bars get headroom above 1 for their value labels.
RATE_CURVE_YLIM = (-0.02, 1.02)
RATE_BAR_YLIM = (0.0, 1.12)
RATE_METRICS = ("success", "success_rate")
NOT_AVAILABLE = "n/a"


def method_label(method: str) -> str:
    return METHOD_LABELS.get(method, method)


def method_colour(method: str) -> tuple[float, float, float]:
    return METHOD_PALETTE.get(method, UNKNOWN_COLOUR)


def _ordered(present: Sequence[str], order: Sequence[str]) -> list[str]:
    present = set(present)
    return [x for x in order if x in present] + sorted(present - set(order))


def _require(df: pd.DataFrame, columns: Sequence[str], what: str) -> None:
    missing = [c for c in columns if c not in df.columns]
    if missing:
        raise ValueError(f"{what}: missing column(s) {', '.join(map(repr, missing))}")


def _main_setting(df: pd.DataFrame) -> pd.DataFrame:
    """Figs. 5 and 6 use 4 stacked frames; drop other values if a sweep was mixed in."""
    if "frame_stack" in df and df["frame_stack"].nunique() > 1:
        return df[df["frame_stack"] == MAIN_FRAME_STACK]
    return df


def _task_axes(fig: Figure, tasks: Sequence[str], sharey: bool):
    axes = fig.subplots(1, len(tasks), squeeze=False, sharey=sharey)[0]
    for ax, task in zip(axes, tasks):
        ax.set_title(TASK_TITLES.get(task, task))
    return axes


def _empty(fig: Figure, message: str) -> Figure:
    ax = fig.subplots()
    ax.text(0.5, 0.5, message, ha="center", va="center", transform=ax.transAxes)
    ax.set_axis_off()
    return fig


def _rate_axis(ax, ylim: tuple[float, float] = RATE_CURVE_YLIM) -> None:
    ax.set_ylim(*ylim)
    ax.set_yticks(np.linspace(0.0, 1.0, 6))


def _method_legend(fig: Figure, methods: Sequence[str], lines: bool = False, *,
                   colours: dict | None = None, labels: dict | None = None) -> None:
    colours = colours or {m: method_colour(m) for m in methods}
    labels = labels or {m: method_label(m) for m in methods}

    def handle(m):
        if lines:
            return Line2D([], [], color=colours[m], label=labels[m], linewidth=2)
        return Patch(color=colours[m], label=labels[m])
    handles = [handle(m) for m in methods]
    fig.legend(handles=handles, loc="lower center", bbox_to_anchor=(0.5, 1.0),
               ncol=len(handles), frameon=False)


def _line_names(data: pd.DataFrame) -> pd.Series:
    """``method / variant`` for a row of a variant, the method alone for a row without one."""
    variant = data["variant"].fillna("") if "variant" in data else pd.Series("", index=data.index)
    return data["method"] + np.where(variant != "", " / " + variant.astype(str), "")


def _line_styles(names) -> tuple[list[str], dict, dict]:
    """Order (the paper's method order, then by name), colours and labels of ``_line_names``."""
    rank = {m: i for i, m in enumerate(METHOD_ORDER)}
    lines = sorted(set(names), key=lambda k: (rank.get(k.split(" / ")[0], len(rank)), k))
    palette = sns.color_palette("tab10", len(lines))
    colours = {k: method_colour(k) if k in METHOD_ORDER else palette[i] for i, k in enumerate(lines)}
    labels = {k: method_label(k) if k in METHOD_ORDER else k for k in lines}
    return lines, colours, labels


def _several_variants(data: pd.DataFrame, ident: Sequence[str]) -> bool:
    """Whether rows of one ``ident`` (a task x method bar or curve) come from several variants."""
    if "variant" not in data or not data["variant"].notna().any():
        return False
    return bool(data.drop_duplicates([*ident, "variant"]).duplicated(list(ident)).any())


def _method_series(data: pd.DataFrame) -> tuple[pd.DataFrame, list[str], dict, dict]:
    """One bar or line per method, or per method and variant where a spec's variants would
    otherwise share one (``method`` then holds ``method / variant``): the frame, the series'
    order, colours and labels."""
    if not _several_variants(data, ("task", "method")):
        methods = _ordered(data["method"].unique(), METHOD_ORDER)
        return (data, methods, {m: method_colour(m) for m in methods},
                {m: method_label(m) for m in methods})
    data = data.assign(method=_line_names(data))
    return (data, *_line_styles(data["method"]))


def plot_generalization(summary: pd.DataFrame, *, condition: str = "test",
                        metric: str = "success") -> Figure:
    """Fig. 5: one panel per task, one bar per method (and variant, where a spec's variants
    share a method), mean +- s.e. over seeds.

    Reads ``summarize`` output: task, method, [variant], condition, ``<metric>_mean``, ``<metric>_se``.
    Every bar carries its value, so a zero is read as a zero and not as a bar left out; a method
    without a result in a task keeps its slot there, marked n/a.
    """
    mean_col, se_col = f"{metric}_mean", f"{metric}_se"
    _require(summary, ("task", "method", "condition", mean_col, se_col), "plot_generalization")
    data = _main_setting(summary[summary["condition"] == condition])
    data, methods, colours, labels = _method_series(data)
    if data.duplicated(["task", "method"]).any():
        raise ValueError("plot_generalization: several rows per task x method; "
                         "filter the frame to one experiment first")
    with sns.axes_style(STYLE):
        fig = Figure(figsize=(3.4 * max(1, data["task"].nunique()), 3.4), layout="constrained")
        if data.empty:
            return _empty(fig, f"no {condition}-condition results")
        tasks = _ordered(data["task"].unique(), TASKS)
        for ax, task in zip(_task_axes(fig, tasks, sharey=True), tasks):
            _bars(ax, data[data["task"] == task], methods, mean_col, se_col,
                  "{:.2f}" if metric in RATE_METRICS else "{:.3g}", colours, labels)
        axes = fig.axes
        axes[0].set_ylabel(f"{METRIC_LABELS.get(metric, metric)} ({condition})")
        if metric in RATE_METRICS:
            _rate_axis(axes[0], RATE_BAR_YLIM)
        _method_legend(fig, methods, colours=colours, labels=labels)
    return fig


def _bars(ax, sub: pd.DataFrame, methods: Sequence[str], mean_col: str, se_col: str,
          fmt: str, colours: dict, labels: dict) -> None:
    sub = sub.set_index("method").reindex(methods).rename_axis("method").reset_index()
    present = sub[sub[mean_col].notna()]
    if len(present):
        sns.barplot(data=present, x="method", y=mean_col, hue="method", order=methods,
                    hue_order=methods, palette={m: colours[m] for m in methods},
                    errorbar=None, legend=False, saturation=1.0, ax=ax)
    mean, se = sub[mean_col].to_numpy(float), sub[se_col].to_numpy(float)
    has_se = np.isfinite(se) & np.isfinite(mean)  # one seed: no error bar rather than a zero one
    ax.errorbar(np.arange(len(methods))[has_se], mean[has_se],
                yerr=se[has_se], fmt="none", ecolor="black", capsize=3, linewidth=1)
    for x, (m, e) in enumerate(zip(mean, se)):
        if not np.isfinite(m):
            ax.annotate(NOT_AVAILABLE, (x, 0), xytext=(0, 2), textcoords="offset points", ha="center",
                        va="bottom", fontsize=7, color="dimgray")
            continue
        below = m < 0  # a negative return: its label goes under the bar
        tip = m + (np.nan_to_num(e) * (-1 if below else 1))
        ax.annotate(fmt.format(m), (x, tip), xytext=(0, -2 if below else 2), textcoords="offset points",
                    ha="center", va="top" if below else "bottom", fontsize=7)
    ax.set_xticks(np.arange(len(methods)), [labels[m] for m in methods], rotation=35,
                  ha="right")
    ax.set_xlabel("")
    ax.set_ylabel("")


def _curve_columns(curves: pd.DataFrame, what: str, extra: Sequence[str] = ()) -> None:
    _require(curves, ("task", "method", "metric", "env_steps", "mean", "se", *extra), what)


def _draw_curves(ax, data: pd.DataFrame, hue: str, order: Sequence, colours: dict,
                 labels: dict) -> None:
    """Mean lines with +- s.e. bands, one per value of ``hue``."""
    data = data.assign(_hue=data[hue].map(labels))
    sns.lineplot(data=data, x="env_steps", y="mean", hue="_hue",
                 hue_order=[labels[k] for k in order],
                 palette={labels[k]: colours[k] for k in order}, errorbar=None, legend=False,
                 ax=ax)
    for key, curve in data.groupby(hue, sort=False):
        se = curve["se"].fillna(0).to_numpy(float)
        mean = curve["mean"].to_numpy(float)
        ax.fill_between(curve["env_steps"].to_numpy(float), mean - se, mean + se,
                        color=colours[key], alpha=0.2, linewidth=0)
    ax.set_xlabel("Environment steps")
    ax.xaxis.set_major_formatter(EngFormatter(sep=""))  # 20k, 3M: full numbers collide at panel width
    ax.set_ylabel("")


def plot_baselines(curves: pd.DataFrame, *, metric: str = "success_rate") -> Figure:
    """Fig. 6: training curves per task, one line per method (and variant, where a spec's
    variants share a method), mean +- s.e. bands over seeds.

    Reads ``learning_curves`` output: task, method, [variant], metric, env_steps, mean, se. A success axis
    spans 0-1 whatever the curves do; a panel lacking some method's curve names it as n/a.
    """
    _curve_columns(curves, "plot_baselines")
    data = _main_setting(curves[curves["metric"] == metric])
    with sns.axes_style(STYLE):
        fig = Figure(figsize=(3.6 * max(1, data["task"].nunique()), 3.2), layout="constrained")
        if data.empty:
            return _empty(fig, f"no {metric} curves")
        tasks = _ordered(data["task"].unique(), TASKS)
        data, everyone, colours, labels = _method_series(data)
        for ax, task in zip(_task_axes(fig, tasks, sharey=metric in RATE_METRICS), tasks):
            sub = data[data["task"] == task]
            methods = [m for m in everyone if m in set(sub["method"])]
            _draw_curves(ax, sub, "method", methods, {m: colours[m] for m in methods},
                         {m: labels[m] for m in methods})
            missing = [labels[m] for m in everyone if m not in methods]
            if missing:
                ax.text(0.02, 0.98, f"{NOT_AVAILABLE}: {', '.join(missing)}", transform=ax.transAxes,
                        ha="left", va="top", fontsize=7, color="dimgray",
                        bbox={"facecolor": "white", "edgecolor": "none", "alpha": 0.8})
            if metric in RATE_METRICS:
                _rate_axis(ax)
        fig.axes[0].set_ylabel(METRIC_LABELS.get(metric, metric))
        _method_legend(fig, everyone, lines=True, colours=colours, labels=labels)
    return fig


def plot_learning_curves(curves: pd.DataFrame) -> Figure:
    """The first plot to look at: training success rate and episode return against env steps.

    One column per task, rows success rate and return, one line per method (and variant, when a
    spec sweeps one) with +- s.e. bands over seeds. Unlike ``baselines`` it needs no evaluation,
    so it can be drawn from a run that is still training.
    """
    _curve_columns(curves, "plot_learning_curves")
    metrics = [m for m in ("success_rate", "ep_return_mean") if (curves["metric"] == m).any()]
    with sns.axes_style(STYLE):
        if not metrics:
            return _empty(Figure(figsize=(4.0, 3.2), layout="constrained"), "no training curves")
        tasks = _ordered(curves["task"].unique(), TASKS)
        fig = Figure(figsize=(3.8 * len(tasks), 2.6 * len(metrics) + 0.5), layout="constrained")
        axes = np.atleast_2d(fig.subplots(len(metrics), len(tasks), squeeze=False))
        data = curves.assign(_line=_line_names(curves))
        lines, colours, labels = _line_styles(data["_line"])
        for row, metric in enumerate(metrics):
            for col, task in enumerate(tasks):
                ax = axes[row, col]
                sub = data[(data["metric"] == metric) & (data["task"] == task)]
                present = [k for k in lines if k in set(sub["_line"])]
                if present:
                    _draw_curves(ax, sub, "_line", present, colours, labels)
                if metric in RATE_METRICS:
                    _rate_axis(ax)  # a rate: never an axis around 0 that invents negative rates
                if row == 0:
                    ax.set_title(TASK_TITLES.get(task, task))
                if col == 0:
                    ax.set_ylabel(METRIC_LABELS.get(metric, metric))
        fig.legend(handles=[Line2D([], [], color=colours[k], label=labels[k], linewidth=2) for k in lines],
                   loc="outside lower center", ncols=min(len(lines), 5), frameon=False)
    return fig


def plot_frame_stack(curves: pd.DataFrame, *, task: str = "insertion", method: str = "m3l",
                     metric: str = "success_rate") -> Figure:
    """Fig. 7: M3L's training curve on insertion for each number of stacked frames k.

    Reads ``learning_curves`` output with a ``frame_stack`` column. Where several variants of a
    spec share a k (a sweep of something else), each gets its own line, ``k frames / variant``.
    """
    _curve_columns(curves, "plot_frame_stack", extra=("frame_stack",))
    data = curves[(curves["metric"] == metric) & (curves["task"] == task)
                  & (curves["method"] == method)].dropna(subset=["frame_stack"])
    with sns.axes_style(STYLE):
        fig = Figure(figsize=(4.0, 3.2), layout="constrained")
        if data.empty:
            return _empty(fig, f"no frame-stack curves for {method} on {task}")
        ks = sorted(int(k) for k in data["frame_stack"].unique())
        data = data.assign(frame_stack=data["frame_stack"].astype(int))
        labels = {k: f"{k} frame{'s' if k != 1 else ''}" for k in ks}
        hue = "frame_stack"
        if _several_variants(data, ("frame_stack",)):
            hue, variant = "_line", data["variant"].fillna("").astype(str)
            data = data.assign(_line=data["frame_stack"].map(labels)
                               + np.where(variant != "", " / " + variant, ""))
            rank = {labels[k]: i for i, k in enumerate(ks)}
            ks = sorted(data["_line"].unique(), key=lambda k: (rank[k.split(" / ")[0]], k))
            labels = {k: k for k in ks}
        colours = dict(zip(ks, sns.color_palette("viridis", len(ks))))
        ax = fig.subplots()
        _draw_curves(ax, data, hue, ks, colours, labels)
        ax.set_title(f"{method_label(method)}, {TASK_TITLES.get(task, task)}")
        ax.set_ylabel(METRIC_LABELS.get(metric, metric))
        if metric in RATE_METRICS:
            _rate_axis(ax)
        ax.legend(handles=[Line2D([], [], color=colours[k], label=labels[k], linewidth=2)
                           for k in ks],
                  title="Frame stack", frameon=False)
    return fig


def save_pdf(fig: Figure, path: str | os.PathLike) -> Path:
    """Save as PDF atomically and without a creation date, so reruns give identical bytes
    and an interrupted write never leaves a truncated figure behind."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    atomic_save_figure(fig, path, format="pdf", bbox_inches="tight", metadata={"CreationDate": None})
    return path


def save_png(fig: Figure, path: str | os.PathLike, dpi: int = 150) -> Path:
    """PNG beside the PDF for the figures people open in a browser or a README (atomic too)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    atomic_save_figure(fig, path, format="png", dpi=dpi, bbox_inches="tight")
    return path
