"""Does the policy look? The look diagnostics of look.csv drawn over training, per method.

Rows: the pooled features' spread across states, the mean action's spread in units of the
policy's std, the critic's explained variance, the linear probe's R^2 of the true state; one
column per task; one line per method (and variant) with its mean +- s.e. over seeds at each
evaluated checkpoint, in the test condition (the train condition where a run has no test rows).
The spreads are on log axes (they start near 1e-3 and a policy that looks grows them by orders of
magnitude); the open-loop threshold is drawn on the action row, so a line under it reads as
"the action is the same in every state" at a glance.
"""

from __future__ import annotations

import numpy as np
import pandas as pd
import seaborn as sns
from matplotlib.figure import Figure
from matplotlib.lines import Line2D

from m3l.catalog import TASK_TITLES, TASKS
from m3l.evaluation.look import BLIND_CRITIC_EV, OPEN_LOOP_ACTION_SPREAD
from m3l.figures.results import STYLE, _empty, _line_names, _line_styles, _ordered

ROWS: dict[str, tuple[str, bool, float | None]] = {
    "feature_spread": ("feature spread\n(of their size)", True, None),
    "action_spread": ("action spread\n(of the policy's std)", True, OPEN_LOOP_ACTION_SPREAD),
    "value_ev": ("critic's explained\nvariance", False, BLIND_CRITIC_EV),
    "probe_r2": ("probe R² of\nthe true state", False, None),
}
"""look.csv column -> (axis label, log scale, threshold line or None)."""


def _condition_rows(looks: pd.DataFrame) -> pd.DataFrame:
    test = looks[looks["condition"] == "test"]
    return test if len(test) else looks


def _draw(ax, sub: pd.DataFrame, column: str, lines: list[str], colours: dict, log: bool) -> None:
    for line in lines:
        rows = sub[sub["_line"] == line].dropna(subset=[column])
        if rows.empty:
            continue
        values = rows[column].abs() if log else rows[column]  # a log axis shows the size
        stats = values.groupby(rows["checkpoint_step"]).agg(["mean", "std", "count"])
        se = (stats["std"] / np.sqrt(stats["count"])).fillna(0.0)
        ax.plot(stats.index, stats["mean"], color=colours[line], marker="o", markersize=3)
        ax.fill_between(stats.index, stats["mean"] - se, stats["mean"] + se, color=colours[line],
                        alpha=0.2, linewidth=0)
    if log and (sub[column].abs() > 0).any():
        ax.set_yscale("log")


def plot_look(looks: pd.DataFrame) -> Figure:
    """The four look diagnostics against the checkpoint's env steps (see the module docstring)."""
    with sns.axes_style(STYLE):
        if looks is None or looks.empty:
            return _empty(Figure(figsize=(4.0, 3.2), layout="constrained"),
                          "no look diagnostics (evaluations made before they existed)")
        data = _condition_rows(looks)
        data = data.assign(_line=_line_names(data))
        tasks = _ordered(data["task"].unique(), TASKS)
        lines, colours, labels = _line_styles(data["_line"])
        fig = Figure(figsize=(3.8 * len(tasks), 2.1 * len(ROWS) + 0.6), layout="constrained")
        axes = np.atleast_2d(fig.subplots(len(ROWS), len(tasks), squeeze=False, sharex="col"))
        for row, (column, (label, log, threshold)) in enumerate(ROWS.items()):
            for col, task in enumerate(tasks):
                ax = axes[row, col]
                _draw(ax, data[data["task"] == task], column, lines, colours, log)
                if threshold is not None:
                    ax.axhline(threshold, color="0.4", linestyle=":", linewidth=1)
                if row == 0:
                    ax.set_title(TASK_TITLES.get(task, task))
                if row == len(ROWS) - 1:
                    ax.set_xlabel("env steps of the checkpoint")
                if col == 0:
                    ax.set_ylabel(label)
        fig.legend(handles=[Line2D([], [], color=colours[k], label=labels[k], linewidth=2) for k in lines],
                   loc="outside lower center", ncols=min(len(lines), 5), frameon=False)
    return fig


__all__ = ["ROWS", "plot_look"]
