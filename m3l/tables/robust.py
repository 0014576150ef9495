"""Robust statistics of the evaluation rows, rliable's conventions with seeds as the runs: IQM
and mean with stratified-bootstrap CIs per bar, and the probability of improvement.

They are computed with rliable itself (``rliable.library.get_interval_estimates`` over
``rliable.metrics.aggregate_iqm`` and ``rliable.metrics.probability_of_improvement``; pandas is
pinned below 3 so that rliable's ``arch`` dependency imports). rliable needs a runs x tasks
matrix per algorithm; probability of improvement over tasks with different seed counts (a ragged
grid, e.g. a crashed seed) falls back to :func:`probability_of_improvement_numpy`, the same
definition in numpy. rliable draws its bootstrap indices from numpy's global RNG; each call seeds
it from ``seed`` and restores it.
"""

from __future__ import annotations

import os
import warnings
from collections.abc import Callable, Collection, Iterable, Sequence
from pathlib import Path

import numpy as np
import pandas as pd
from scipy import stats

from m3l.catalog import TASKS
from m3l.methods import METHODS
from m3l.tables.aggregate import group_keys, seed_scores, sort_rows, write_csv

REFERENCE_METHOD = "m3l"


def iqm(scores: np.ndarray, axis: int | None = None) -> np.ndarray:
    """Interquartile mean: the mean of the middle 50 %, robust to one diverged seed."""
    return stats.trim_mean(scores, proportiontocut=0.25, axis=axis)


def _rliable_interval(scores: dict, func: Callable, reps: int, confidence: float,
                      rng: np.random.Generator) -> tuple[float, float, float]:
    """One rliable stratified-bootstrap estimate: (point, low, high) of the only key."""
    from rliable import library

    seed = int(rng.integers(0, 2**32 - 1))
    # rliable's StratifiedBootstrap draws its indices from numpy's *global* RNG and ignores
    # random_state, so the global state is seeded for the call and restored afterwards.
    saved = np.random.get_state()
    np.random.seed(seed)
    try:
        with warnings.catch_warnings():  # arch: "random_state is deprecated" (rliable passes it)
            warnings.simplefilter("ignore", FutureWarning)
            point, interval = library.get_interval_estimates(
                scores, func, reps=reps, confidence_interval_size=confidence,
                random_state=np.random.RandomState(seed))
    finally:
        np.random.set_state(saved)
    (key,) = scores
    low, high = np.asarray(interval[key], dtype=float).reshape(-1)[:2]
    return float(np.asarray(point[key]).reshape(-1)[0]), float(low), float(high)


def bootstrap_ci(scores: np.ndarray, statistic: Callable[..., np.ndarray] = iqm, *,
                 reps: int = 2000, confidence: float = 0.95,
                 rng: np.random.Generator | None = None) -> tuple[float, float, float]:
    """Point estimate and rliable percentile (stratified) bootstrap CI over runs (seeds).

    ``statistic`` is applied to the (runs x 1 task) score matrix, as rliable's aggregate
    functions are; with one task the stratified bootstrap resamples that task's seeds.
    ``iqm`` and the mean are computed with ``rliable.metrics.aggregate_iqm`` / ``aggregate_mean``.
    """
    from rliable import metrics

    scores = np.asarray(scores, dtype=float).reshape(-1)
    if scores.size == 0:
        return (np.nan, np.nan, np.nan)
    rng = rng if rng is not None else np.random.default_rng(0)
    known = {iqm: metrics.aggregate_iqm, _mean: metrics.aggregate_mean}
    func = known.get(statistic) or (lambda m: statistic(m.reshape(-1)))
    return _rliable_interval({"x": scores[:, None]}, lambda m: np.array([func(m)]), reps,
                             confidence, rng)


def _mean(x: np.ndarray, axis: int | None = None) -> np.ndarray:
    return np.mean(x, axis=axis)


def probability_of_improvement(x_by_task: Sequence[np.ndarray], y_by_task: Sequence[np.ndarray],
                               *, reps: int = 2000, confidence: float = 0.95,
                               rng: np.random.Generator | None = None
                               ) -> tuple[float, float, float]:
    """P(X > Y) averaged over tasks, with a stratified bootstrap CI (rliable).

    Per task this is the Mann-Whitney statistic over all seed pairs (ties count one half);
    tasks weigh equally. When every task has the same number of seeds for X (and for Y),
    rliable's ``probability_of_improvement`` and ``get_interval_estimates`` do the work; a
    ragged grid falls back to :func:`probability_of_improvement_numpy` (same definitions).
    """
    pairs = [(np.asarray(x, float), np.asarray(y, float)) for x, y in zip(x_by_task, y_by_task)]
    pairs = [(x, y) for x, y in pairs if x.size and y.size]
    if not pairs:
        return (np.nan, np.nan, np.nan)
    rng = rng if rng is not None else np.random.default_rng(0)
    if len({x.size for x, _ in pairs}) > 1 or len({y.size for _, y in pairs}) > 1:
        return probability_of_improvement_numpy(pairs, reps=reps, confidence=confidence, rng=rng)
    from rliable import metrics

    x = np.stack([x for x, _ in pairs], axis=1)  # runs x tasks
    y = np.stack([y for _, y in pairs], axis=1)
    return _rliable_interval({"x,y": [x, y]}, metrics.probability_of_improvement, reps,
                             confidence, rng)


def probability_of_improvement_numpy(pairs: Sequence[tuple[np.ndarray, np.ndarray]], *,
                                     reps: int, confidence: float,
                                     rng: np.random.Generator) -> tuple[float, float, float]:
    """rliable's definition for tasks with unequal seed counts, which its matrices cannot hold:
    each replicate resamples X's and Y's seeds independently within every task."""
    point = np.mean([_poi(x[None], y[None])[0] for x, y in pairs])
    boot = np.mean([_poi(x[rng.integers(0, x.size, (reps, x.size))],
                         y[rng.integers(0, y.size, (reps, y.size))]) for x, y in pairs], axis=0)
    alpha = (1 - confidence) / 2
    low, high = np.quantile(boot, [alpha, 1 - alpha])
    return float(point), float(low), float(high)


def _poi(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Row-wise P(X > Y) + 0.5 P(X = Y) for (reps, n_x) and (reps, n_y) samples."""
    gt = (x[:, :, None] > y[:, None, :]).mean(axis=(1, 2))
    eq = (x[:, :, None] == y[:, None, :]).mean(axis=(1, 2))
    return gt + 0.5 * eq


ROBUST_COLUMNS: tuple[str, ...] = (
    "statistic", "metric", "task", "method", "baseline", "estimate", "ci_low", "ci_high",
    "n_seeds", "n_tasks", "reps", "confidence")


def robust_stats(eval_df: pd.DataFrame, *, reps: int = 2000, confidence: float = 0.95,
                 seed: int = 0, metrics: Sequence[str] = ("success", "return"),
                 reference: str = REFERENCE_METHOD,
                 extra_pairs: Sequence[tuple[str, str]] = (("m3l_vision_policy", "vision_only"),),
                 ) -> pd.DataFrame:
    """IQM and mean with bootstrap CIs per task x method x condition, and P(improvement).

    Probability of improvement compares ``reference`` with every other method, and each
    ``extra_pairs`` (method, baseline), pooling the tasks both methods have, per condition (and
    experiment/variant/frame_stack when present). Rows are long/tidy with columns
    [experiment], [variant], condition, [frame_stack], then ``ROBUST_COLUMNS``; for "poi" rows ``task``
    lists the pooled tasks joined by "+" and ``n_seeds`` is the smallest seed count involved.
    ``seed`` fixes the bootstrap so robust.csv is reproducible.
    """
    rng = np.random.default_rng(seed)
    scores = seed_scores(eval_df)
    outer = [c for c in group_keys(scores) if c not in ("task", "method")]
    if scores.empty:
        return pd.DataFrame(columns=outer + list(ROBUST_COLUMNS))
    per_bar = _per_bar_intervals(scores, metrics, reps, confidence, rng)
    poi = _poi_rows(scores, metrics, reference, extra_pairs, reps, confidence, rng)
    out = pd.concat([f for f in (per_bar, poi) if len(f)], ignore_index=True)
    out["reps"], out["confidence"] = reps, confidence
    out = out[outer + list(ROBUST_COLUMNS)].astype({"n_seeds": int, "n_tasks": int})
    if "frame_stack" in out:
        out["frame_stack"] = out["frame_stack"].astype("Int64")
    return out


def _per_bar_intervals(scores, metrics, reps, confidence, rng) -> pd.DataFrame:
    rows = []
    for keys, group in scores.groupby(group_keys(scores), sort=False, dropna=False):
        ident = dict(zip(group_keys(scores), keys))
        for metric in metrics:
            for name, fn in (("iqm", iqm), ("mean", _mean)):
                est, low, high = bootstrap_ci(group[metric].to_numpy(), fn, reps=reps,
                                              confidence=confidence, rng=rng)
                rows.append({**ident, "statistic": name, "metric": metric, "baseline": None,
                             "estimate": est, "ci_low": low, "ci_high": high,
                             "n_seeds": len(group), "n_tasks": 1})
    return sort_rows(pd.DataFrame(rows))


def _poi_rows(scores, metrics, reference, extra_pairs, reps, confidence, rng) -> pd.DataFrame:
    outer = [c for c in group_keys(scores) if c not in ("task", "method")]
    rows = []
    for keys, group in scores.groupby(outer, sort=False, dropna=False):
        ident = dict(zip(outer, keys if isinstance(keys, tuple) else (keys,)))
        methods = set(group["method"])
        pairs = [(reference, m) for m in _ordered(methods) if m != reference] + list(extra_pairs)
        for method, baseline in pairs:
            if method not in methods or baseline not in methods:
                continue
            x_tasks = set(group.loc[group["method"] == method, "task"])
            tasks = [t for t in _ordered(set(group["task"]), TASKS) if t in x_tasks
                     and t in set(group.loc[group["method"] == baseline, "task"])]
            for metric in metrics:
                xs = [_scores_of(group, t, method, metric) for t in tasks]
                ys = [_scores_of(group, t, baseline, metric) for t in tasks]
                est, low, high = probability_of_improvement(xs, ys, reps=reps,
                                                            confidence=confidence, rng=rng)
                rows.append({**ident, "statistic": "poi", "metric": metric,
                             "task": "+".join(tasks), "method": method, "baseline": baseline,
                             "estimate": est, "ci_low": low, "ci_high": high,
                             "n_seeds": min(map(len, xs + ys)), "n_tasks": len(tasks)})
    return pd.DataFrame(rows, columns=outer + list(ROBUST_COLUMNS[:-2]))


def _scores_of(group: pd.DataFrame, task: str, method: str, metric: str) -> np.ndarray:
    sel = (group["task"] == task) & (group["method"] == method)
    return group.loc[sel, metric].to_numpy(dtype=float)


def _ordered(names: Iterable[str], order: Collection[str] = METHODS) -> list[str]:
    names = set(names)
    return [n for n in order if n in names] + sorted(names - set(order))


def write_robust(robust: pd.DataFrame, experiment: str,
                 results_root: str | os.PathLike = "results") -> Path:
    """Write ``<results_root>/<experiment>/robust.csv`` atomically."""
    return write_csv(robust, Path(results_root) / experiment / "robust.csv")
