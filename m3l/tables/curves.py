"""Learning curves from the training logs on a common step grid, and the normalised area under
them (sample efficiency), each as mean +- s.e. over seeds the way the paper's statistic is."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import pandas as pd

from m3l.tables.aggregate import (
    RUN_ID_COLUMNS,
    group_keys,
    mean_se_over_seeds,
    require_columns,
    sort_rows,
)

CURVE_METRICS: tuple[str, ...] = ("success_rate", "ep_return_mean")


def _run_keys(df: pd.DataFrame) -> list[str]:
    return group_keys(df, condition=False) + ["seed"]


def _long_curves(train_df: pd.DataFrame, metrics: Sequence[str]) -> pd.DataFrame:
    """Melt to one (run, metric, env_steps, value) row each; NaNs (no episode yet) dropped.

    Repeated steps (a resumed run re-logging) keep the last value.
    """
    require_columns(train_df, ("env_steps", *metrics, *RUN_ID_COLUMNS), "training-log frame")
    keys = _run_keys(train_df)
    long = train_df.melt(id_vars=keys + ["env_steps"], value_vars=list(metrics),
                         var_name="metric", value_name="value").dropna(subset=["value"])
    long = long.drop_duplicates(keys + ["metric", "env_steps"], keep="last")
    return long.sort_values(keys + ["metric", "env_steps"], kind="stable")


def learning_curves(train_df: pd.DataFrame, bins: int | Sequence[float] = 100, *,
                    metrics: Sequence[str] = CURVE_METRICS) -> pd.DataFrame:
    """Mean +- s.e. over seeds of training curves resampled onto a common step grid.

    Seeds log at different env_steps, so each seed is linearly interpolated onto one grid per
    task (``bins`` points spanning all that task's runs, or explicit steps). A seed contributes
    only inside its own logged range: no extrapolation, so a shorter run lowers ``n_seeds`` at
    the tail instead of inventing data. Output columns: [experiment], task, method,
    [variant], [frame_stack], metric, env_steps, mean, se, n_seeds.
    """
    long = _long_curves(train_df, metrics)
    keys = _run_keys(train_df)
    grids = _step_grids(long, bins)
    resampled = pd.concat(
        [_interp_run(run, grids[ident[keys.index("task")]], dict(zip(keys + ["metric"], ident)))
         for ident, run in long.groupby(keys + ["metric"], sort=False, dropna=False)],
        ignore_index=True)
    resampled = resampled.dropna(subset=["value"])
    curve_keys = [k for k in keys if k != "seed"] + ["metric", "env_steps"]
    out = mean_se_over_seeds(resampled, curve_keys, ["value"])
    out = out.rename(columns={"value_mean": "mean", "value_se": "se"})
    return _sort_curves(out[curve_keys + ["mean", "se", "n_seeds"]], curve_keys)


def _sort_curves(out: pd.DataFrame, curve_keys: list[str]) -> pd.DataFrame:
    ordered = sort_rows(out)
    # sort_rows orders identities; keep each curve's steps ascending within it.
    ident = [k for k in curve_keys if k not in ("env_steps",)]
    ordered["_rank"] = ordered.groupby(ident, sort=False, dropna=False).ngroup()
    return ordered.sort_values(["_rank", "env_steps"], kind="stable").drop(columns="_rank")\
        .reset_index(drop=True)


def _step_grids(long: pd.DataFrame, bins: int | Sequence[float]) -> dict[str, np.ndarray]:
    if not np.isscalar(bins):
        grid = np.asarray(bins, dtype=float)
        return {t: grid for t in long["task"].unique()}
    span = long.groupby("task")["env_steps"].agg(["min", "max"])
    return {t: np.linspace(lo, hi, int(bins)) for t, (lo, hi) in span.iterrows()}


def _interp_run(run: pd.DataFrame, grid: np.ndarray, ident: dict) -> pd.DataFrame:
    steps, values = run["env_steps"].to_numpy(float), run["value"].to_numpy(float)
    inside = (grid >= steps[0]) & (grid <= steps[-1])
    value = np.where(inside, np.interp(grid, steps, values), np.nan)
    return pd.DataFrame({**ident, "env_steps": grid, "value": value})


def area_under_curve(train_df: pd.DataFrame, *, metrics: Sequence[str] = ("success_rate",),
                     step_range: tuple[float, float] | None = None) -> pd.DataFrame:
    """Per-seed normalised area under the learning curve: the mean level over a step span.

    Dividing by the span makes it read in the metric's own units (an AUC of 0.6 on success rate
    means "60 % success on average during training"). Runs of one task are integrated over the
    same span, by default the steps every run of that task covers (latest start to earliest
    end), so a longer run is not credited for steps others never took. Output columns:
    [experiment], task, method, [variant], [frame_stack], seed, metric, auc, step_lo, step_hi.
    """
    long = _long_curves(train_df, metrics)
    keys = _run_keys(train_df)
    if step_range is None:
        ends = (long.groupby(keys, dropna=False)["env_steps"].agg(["min", "max"])
                .groupby(level="task").agg({"min": "max", "max": "min"}))
        spans = {t: (lo, hi) for t, (lo, hi) in ends.iterrows()}
    else:
        spans = {t: tuple(step_range) for t in long["task"].unique()}
    rows = [{**dict(zip(keys + ["metric"], ident)),
             **_normalised_area(run, *spans[ident[keys.index("task")]])}
            for ident, run in long.groupby(keys + ["metric"], sort=False, dropna=False)]
    out = pd.DataFrame(rows)
    return sort_rows(out[keys + ["metric", "auc", "step_lo", "step_hi"]])


def _normalised_area(run: pd.DataFrame, lo: float, hi: float) -> dict:
    steps, values = run["env_steps"].to_numpy(float), run["value"].to_numpy(float)
    if not hi > lo or lo < steps[0] or hi > steps[-1]:
        return {"auc": np.nan, "step_lo": lo, "step_hi": hi}
    inner = (steps > lo) & (steps < hi)
    xs = np.concatenate([[lo], steps[inner], [hi]])
    ys = np.interp(xs, steps, values)
    area = np.sum(np.diff(xs) * (ys[1:] + ys[:-1]) / 2)  # trapezoid rule
    return {"auc": float(area / (hi - lo)), "step_lo": lo, "step_hi": hi}


def summarize_auc(auc: pd.DataFrame) -> pd.DataFrame:
    """Mean +- s.e. over seeds of per-seed AUCs: columns [experiment], task, method,
    [variant], [frame_stack], metric, n_seeds, auc_mean, auc_se."""
    keys = [k for k in _run_keys(auc) if k != "seed"] + ["metric"]
    return mean_se_over_seeds(auc, keys, ["auc"])
