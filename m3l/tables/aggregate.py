"""From per-episode evaluation rows and training logs to the numbers the paper reports.

Everything here is a pure function of tidy pandas frames, so the statistics can be tested on
synthetic data and rerun on real results without touching checkpoints or simulators.

The paper's statistic (Fig. 5) is nested: each seed is first reduced to one number (its mean over
the last 4 checkpoints x 25 episodes), and only then are seeds averaged, with the standard error
over seeds. Seeds are the independent replicates; episodes of one seed are not, so pooling them
flat would both weight seeds unequally (a seed with more rows counts more) and understate the
error. The robust statistics follow rliable's conventions (IQM, stratified-bootstrap CIs,
probability of improvement) with seeds as the runs, computed with rliable itself
(``rliable.library.get_interval_estimates`` over ``rliable.metrics.aggregate_iqm`` and
``rliable.metrics.probability_of_improvement``; pandas is pinned below 3 so that rliable's
``arch`` dependency imports). rliable needs a runs x tasks matrix per algorithm; probability of
improvement over tasks with different seed counts (a ragged grid, e.g. a crashed seed) falls
back to :func:`probability_of_improvement_numpy`, the same definition in numpy. rliable draws
its bootstrap indices from numpy's global RNG; each call seeds it from ``seed`` and restores it.
"""

from __future__ import annotations

import json
import os
import warnings
from collections.abc import Callable, Collection, Iterable, Mapping, Sequence
from pathlib import Path

import numpy as np
import pandas as pd
from scipy import stats

from m3l.atomic import atomic_write_text
from m3l.catalog import CONDITIONS, TASKS
from m3l.methods import METHODS  # its order is the methods' order in every table

REFERENCE_METHOD = "m3l"

EVAL_COLUMNS: dict[str, str] = {
    "task": "str",
    "method": "str",
    "seed": "int",
    "checkpoint_step": "int",
    "condition": "str",
    "episode": "int",
    "return": "float",
    "success": "bool",
    "length": "int",
}
OPTIONAL_ID_COLUMNS: tuple[str, ...] = ("experiment", "frame_stack")
# Per-episode quantities summarised over seeds; the output columns are <name>_mean/_se.
EVAL_METRICS: tuple[str, ...] = ("success", "return", "length")

RUN_ID_COLUMNS: tuple[str, ...] = ("task", "method", "seed")
# The columns of m3l.runs.train's train_log.csv that the curves read (its columns are pinned).
TRAIN_LOG_COLUMNS: tuple[str, ...] = ("env_steps", "episode_return", "success_rate")
# curves.csv and auc.csv, whose files exist too, call the training return ep_return_mean.
CURVE_NAMES: dict[str, str] = {"episode_return": "ep_return_mean"}
CURVE_METRICS: tuple[str, ...] = ("success_rate", "ep_return_mean")
# Files in a run directory that may carry its identity (task, method, seed, frame_stack).
RUN_META_FILES: tuple[str, ...] = ("run.json", "spec.json", "config.json")

# ---------------------------------------------------------------------------------------------
# loading


def load_eval(paths: Iterable[str | os.PathLike] | str | os.PathLike) -> pd.DataFrame:
    """Concatenate per-episode ``eval.csv`` files, failing loudly on anything malformed.

    A directory stands for its ``eval.csv``. Schema errors name the offending file, because with
    75+ runs "column missing" alone is useless. Duplicate episodes (the same file listed twice, or
    a rerun appended to an old file) raise instead of silently double-weighting a seed.
    """
    files = _as_files(paths, "eval.csv")
    frames = [_read_eval_file(f) for f in files]
    df = pd.concat(frames, ignore_index=True)
    df = _harmonise_optional_ids(df)
    key = _present(df, ("experiment",)) + ["task", "method", "seed", "checkpoint_step",
                                          "condition", "episode"] + _present(df, ("frame_stack",))
    dup = df.duplicated(key, keep=False)
    if dup.any():
        example = df.loc[dup, key].iloc[0].to_dict()
        raise ValueError(f"duplicate evaluation episodes ({int(dup.sum())} rows), e.g. {example}")
    return df


def _read_csv(path: Path) -> pd.DataFrame:
    try:
        return pd.read_csv(path)
    except pd.errors.EmptyDataError as err:  # a run killed before writing its header
        raise ValueError(f"{path}: empty file") from err


def _read_eval_file(path: Path) -> pd.DataFrame:
    df = _read_csv(path)
    _require_columns(df, EVAL_COLUMNS, path)
    df = df.copy()
    for col, kind in EVAL_COLUMNS.items():
        df[col] = _coerce(df[col], kind, col, path)
    bad = ~df["condition"].isin(CONDITIONS)
    if bad.any():
        raise ValueError(f"{path}: condition must be one of {CONDITIONS}, "
                         f"got {sorted(df.loc[bad, 'condition'].unique())}")
    if "frame_stack" in df:
        df["frame_stack"] = _coerce(df["frame_stack"], "int", "frame_stack", path)
    return df


def _coerce(col: pd.Series, kind: str, name: str, path: Path) -> pd.Series:
    try:
        if kind == "str":
            return col.astype(str)
        if kind == "float":
            return col.astype(float)
        if kind == "int":
            return col.astype("int64")
        if kind == "bool":
            return _to_bool(col)
    except (ValueError, TypeError) as err:
        raise ValueError(f"{path}: column {name!r} is not {kind}: {err}") from err
    raise AssertionError(kind)


def _to_bool(col: pd.Series) -> pd.Series:
    if col.dtype == bool:
        return col
    mapping = {"true": True, "false": False, "1": True, "0": False, "1.0": True, "0.0": False}
    mapped = col.astype(str).str.strip().str.lower().map(mapping)
    if mapped.isna().any():
        raise ValueError(f"values {sorted(col[mapped.isna()].astype(str).unique())[:5]}")
    return mapped.astype(bool)


def _harmonise_optional_ids(df: pd.DataFrame) -> pd.DataFrame:
    """Files that lack ``frame_stack`` get <NA>, kept as its own group, never guessed."""
    if "frame_stack" in df:
        df["frame_stack"] = df["frame_stack"].astype("Int64")
    return df


def load_train_logs(
    runs: Iterable[str | os.PathLike] | Mapping[str | os.PathLike, Mapping] | str | os.PathLike,
) -> pd.DataFrame:
    """Stack ``train_log.csv`` files, tagging each row with the run it came from.

    A run's identity (task, method, seed, optionally frame_stack/experiment) comes, in order of
    precedence, from the mapping value when ``runs`` is a ``{path: identity}`` mapping, then from
    a metadata file next to the log (``RUN_META_FILES``), then from columns already in the CSV.
    Directory names are never parsed: they are hashes and layouts that may change.
    Loss columns are dropped; only ``TRAIN_LOG_COLUMNS`` are kept, under the curves' names
    (``CURVE_NAMES``).
    """
    if isinstance(runs, Mapping):
        items = [(f, dict(ident)) for p, ident in runs.items()
                 for f in _as_files([p], "train_log.csv")]
    else:
        items = [(f, {}) for f in _as_files(runs, "train_log.csv")]
    frames = [_read_train_log(f, ident) for f, ident in items]
    return _harmonise_optional_ids(pd.concat(frames, ignore_index=True))


def _read_train_log(path: Path, explicit: dict) -> pd.DataFrame:
    df = _read_csv(path)
    _require_columns(df, TRAIN_LOG_COLUMNS, path)
    ident = {**_identity_from_columns(df, path), **_identity_from_meta(path.parent), **explicit}
    missing = [k for k in RUN_ID_COLUMNS if k not in ident]
    if missing:
        raise ValueError(f"{path}: cannot tell the run's {', '.join(missing)}: give them in a "
                         f"{'/'.join(RUN_META_FILES)} next to it, as columns, or in a mapping")
    out = df[list(TRAIN_LOG_COLUMNS)].astype(float).rename(columns=CURVE_NAMES)
    for key in (*OPTIONAL_ID_COLUMNS, *RUN_ID_COLUMNS):
        if key in ident:
            out.insert(0, key, ident[key])
    out["seed"] = out["seed"].astype("int64")
    out["task"] = out["task"].astype(str)
    out["method"] = out["method"].astype(str)
    if "frame_stack" in out:
        out["frame_stack"] = out["frame_stack"].astype("int64")
    return out


def _identity_from_columns(df: pd.DataFrame, path: Path) -> dict:
    ident = {}
    for key in (*RUN_ID_COLUMNS, *OPTIONAL_ID_COLUMNS):
        if key in df:
            values = df[key].unique()
            if len(values) != 1:
                raise ValueError(f"{path}: column {key!r} holds several runs: {values[:5]}")
            ident[key] = values[0]
    return ident


def _identity_from_meta(run_dir: Path) -> dict:
    for name in RUN_META_FILES:
        meta = run_dir / name
        if meta.is_file():
            with open(meta) as fh:
                data = json.load(fh)
            return {k: data[k] for k in (*RUN_ID_COLUMNS, *OPTIONAL_ID_COLUMNS) if k in data}
    return {}


def _as_files(paths, default_name: str) -> list[Path]:
    if isinstance(paths, (str, os.PathLike)):
        paths = [paths]
    files = []
    for p in map(Path, paths):
        f = p / default_name if p.is_dir() else p
        if not f.is_file():
            raise FileNotFoundError(f"no such file: {f}")
        files.append(f)
    if not files:
        raise ValueError(f"no {default_name} files given")
    return files


def _require_columns(df: pd.DataFrame, columns: Iterable[str], where: object) -> None:
    missing = [c for c in columns if c not in df.columns]
    if missing:
        raise ValueError(f"{where}: missing column(s) {', '.join(map(repr, missing))}")


def _present(df: pd.DataFrame, columns: Iterable[str]) -> list[str]:
    return [c for c in columns if c in df.columns]


# ---------------------------------------------------------------------------------------------
# the paper's statistic: mean +- s.e. over seeds of per-seed means


def group_keys(df: pd.DataFrame, *, condition: bool = True) -> list[str]:
    """The columns that identify one bar (or curve) of a figure, in display order."""
    keys = _present(df, ("experiment",)) + ["task", "method"]
    if condition:
        keys.append("condition")
    return keys + _present(df, ("frame_stack",))


def seed_scores(eval_df: pd.DataFrame) -> pd.DataFrame:
    """One row per seed: its mean over all its checkpoints x episodes (the inner average)."""
    _require_columns(eval_df, EVAL_COLUMNS, "evaluation frame")
    keys = group_keys(eval_df) + ["seed"]
    grouped = eval_df.astype({"success": float}).groupby(keys, sort=False, dropna=False)
    out = grouped[list(EVAL_METRICS)].mean()
    out["n_checkpoints"] = grouped["checkpoint_step"].nunique()
    out["n_episodes"] = grouped.size()
    return out.reset_index()


def mean_se_over_seeds(per_seed: pd.DataFrame, keys: Sequence[str],
                       values: Sequence[str]) -> pd.DataFrame:
    """Mean, standard error (ddof=1, NaN for one seed) and n_seeds of per-seed values.

    The outer average of the paper's statistic; shared by evaluation scores and curve AUCs so
    both are computed the same way.
    """
    grouped = per_seed.groupby(list(keys), sort=False, dropna=False)
    mean = grouped[list(values)].mean().add_suffix("_mean")
    # std(ddof=1) of a single value is NaN in pandas (no warning), which is what we want.
    se = (grouped[list(values)].std(ddof=1)
          .div(np.sqrt(grouped[list(values)].count())).add_suffix("_se"))
    out = pd.concat([grouped.size().rename("n_seeds"), mean, se], axis=1)
    ordered = ["n_seeds"] + [f"{v}_{s}" for v in values for s in ("mean", "se")]
    return _sort_rows(out[ordered].reset_index())


def summarize(eval_df: pd.DataFrame) -> pd.DataFrame:
    """The paper's Fig. 5 numbers for each task x method x condition (x frame_stack).

    Output columns: [experiment], task, method, condition, [frame_stack], n_seeds,
    n_checkpoints (fewest of any seed), n_episodes (all seeds), then success/return/length
    ``_mean`` and ``_se``. ``n_checkpoints`` is reported so that a seed evaluated on fewer than
    the 4 last checkpoints is visible in the table rather than silently averaged.
    """
    per_seed = seed_scores(eval_df)
    keys = group_keys(eval_df)
    out = mean_se_over_seeds(per_seed, keys, EVAL_METRICS)
    counts = per_seed.groupby(keys, sort=False, dropna=False).agg(
        n_checkpoints=("n_checkpoints", "min"), n_episodes=("n_episodes", "sum")).reset_index()
    out = out.merge(_sort_rows(counts), on=keys, how="left")
    front = keys + ["n_seeds", "n_checkpoints", "n_episodes"]
    return out[front + [c for c in out.columns if c not in front]]


def write_summary(summary: pd.DataFrame, experiment: str,
                  results_root: str | os.PathLike = "results") -> Path:
    """Write ``<results_root>/<experiment>/summary.csv`` atomically (Snakemake-safe)."""
    return _write_csv(summary, Path(results_root) / experiment / "summary.csv")


def _write_csv(df: pd.DataFrame, path: Path) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_text(path, df.to_csv(index=False))
    return path


def _sort_rows(df: pd.DataFrame) -> pd.DataFrame:
    """Tasks and methods in the paper's order (unknown names last, as they came).

    Also gives ``frame_stack`` back its nullable integer type, which groupby keys and row dicts
    turn into floats.
    """
    if "frame_stack" in df:
        df = df.assign(frame_stack=df["frame_stack"].astype("Int64"))
    def rank(order):
        return lambda s: s.map({v: i for i, v in enumerate(order)}).fillna(len(order))
    by = [c for c in ("experiment", "task", "method", "condition", "frame_stack") if c in df]
    keyfuncs = {"task": rank(TASKS), "method": rank(METHODS), "condition": rank(CONDITIONS)}
    df = df.sort_values(by=by, key=lambda s: keyfuncs.get(s.name, lambda x: x)(s), kind="stable")
    return df.reset_index(drop=True)


# ---------------------------------------------------------------------------------------------
# robust statistics (rliable conventions, seeds as runs)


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
    experiment/frame_stack when present). Rows are long/tidy with columns
    [experiment], condition, [frame_stack], then ``ROBUST_COLUMNS``; for "poi" rows ``task``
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
    return _sort_rows(pd.DataFrame(rows))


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
    return _write_csv(robust, Path(results_root) / experiment / "robust.csv")


# ---------------------------------------------------------------------------------------------
# learning curves and sample efficiency


def _run_keys(df: pd.DataFrame) -> list[str]:
    return group_keys(df, condition=False) + ["seed"]


def _long_curves(train_df: pd.DataFrame, metrics: Sequence[str]) -> pd.DataFrame:
    """Melt to one (run, metric, env_steps, value) row each; NaNs (no episode yet) dropped.

    Repeated steps (a resumed run re-logging) keep the last value.
    """
    _require_columns(train_df, ("env_steps", *metrics, *RUN_ID_COLUMNS), "training-log frame")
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
    [frame_stack], metric, env_steps, mean, se, n_seeds.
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
    ordered = _sort_rows(out)
    # _sort_rows orders identities; keep each curve's steps ascending within it.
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
    [experiment], task, method, [frame_stack], seed, metric, auc, step_lo, step_hi.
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
    return _sort_rows(out[keys + ["metric", "auc", "step_lo", "step_hi"]])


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
    [frame_stack], metric, n_seeds, auc_mean, auc_se."""
    keys = [k for k in _run_keys(auc) if k != "seed"] + ["metric"]
    return mean_se_over_seeds(auc, keys, ["auc"])
