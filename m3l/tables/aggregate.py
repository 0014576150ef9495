"""From per-episode evaluation rows and training logs to the numbers the paper reports: reading
the runs' files into tidy frames, and the paper's statistic over them.

Everything after loading is a pure function of tidy pandas frames, so the statistics can be
tested on synthetic data and rerun on real results without touching checkpoints or simulators.
The robust statistics (rliable) are in :mod:`m3l.tables.robust`, learning curves and their areas
in :mod:`m3l.tables.curves`; both group and order rows as this module does.

The paper's statistic (Fig. 5) is nested: each seed is first reduced to one number (its mean over
the last 4 checkpoints x 25 episodes), and only then are seeds averaged, with the standard error
over seeds. Seeds are the independent replicates; episodes of one seed are not, so pooling them
flat would both weight seeds unequally (a seed with more rows counts more) and understate the
error.
"""

from __future__ import annotations

import io
import os
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path

import numpy as np
import pandas as pd

from m3l.atomic import atomic_write_text
from m3l.catalog import CONDITIONS, TASKS
from m3l.files import DamagedFileError, validated_csv_text
from m3l.methods import METHODS  # its order is the methods' order in every table
from m3l.runs.rundir import RunDir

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
# ``variant`` is the spec's variant name (run dirs <task>/<method>/<variant>/seed<k>): eval.csv
# and train_log.csv do not record it, so m3l.figures.report passes it per file; a variant-free spec's
# tables have no such column.
OPTIONAL_ID_COLUMNS: tuple[str, ...] = ("experiment", "frame_stack", "variant")
# Per-episode quantities summarised over seeds; the output columns are <name>_mean/_se.
EVAL_METRICS: tuple[str, ...] = ("success", "return", "length")

RUN_ID_COLUMNS: tuple[str, ...] = ("task", "method", "seed")
# The columns of m3l.runs.train's train_log.csv that the curves read (its columns are pinned).
TRAIN_LOG_COLUMNS: tuple[str, ...] = ("env_steps", "episode_return", "success_rate")
# curves.csv and auc.csv, whose files exist too, call the training return ep_return_mean.
CURVE_NAMES: dict[str, str] = {"episode_return": "ep_return_mean"}

# ---------------------------------------------------------------------------------------------
# loading


def load_eval(
    paths: Iterable[str | os.PathLike] | Mapping[str | os.PathLike, Mapping] | str | os.PathLike,
) -> pd.DataFrame:
    """Concatenate per-episode ``eval.csv`` files, failing loudly on anything malformed.

    A directory stands for its ``eval.csv``. A ``{path: identity}`` mapping adds what the rows
    do not say to every row of that file, e.g. ``{"variant": "near"}`` (an identity value of None
    adds nothing); it must agree with any column the file already has. Schema errors name the
    offending file, because with 75+ runs "column missing" alone is useless. Duplicate episodes
    (the same file listed twice, or a rerun appended to an old file) raise instead of silently
    double-weighting a seed; runs of different variants are different runs.
    """
    if isinstance(paths, Mapping):
        items = [(f, dict(ident)) for p, ident in paths.items() for f in _as_files([p], RunDir.EVAL_CSV)]
    else:
        items = [(f, {}) for f in _as_files(paths, RunDir.EVAL_CSV)]
    frames = [_read_eval_file(f, ident) for f, ident in items]
    df = pd.concat(frames, ignore_index=True)
    df = _harmonise_optional_ids(df)
    key = _present(df, ("experiment",)) + ["task", "method", "seed", "checkpoint_step",
                                          "condition", "episode"] + _present(df, ("frame_stack",
                                                                                  "variant"))
    dup = df.duplicated(key, keep=False)
    if dup.any():
        example = df.loc[dup, key].iloc[0].to_dict()
        raise ValueError(f"duplicate evaluation episodes ({int(dup.sum())} rows), e.g. {example}")
    return df


EVAL_FIX = "rerun the evaluation of that run (python -m m3l.evaluate SPEC --run ID): it rewrites eval.csv whole"
LOG_FIX = "repair or delete that row (the trainer only appends whole rows)"


def _read_csv(path: Path, required: dict[str, str], *, append_only: bool, fix: str) -> pd.DataFrame:
    """``path`` validated row by row (:mod:`m3l.files`), then parsed by pandas."""
    text = validated_csv_text(path, required, append_only=append_only, fix=fix)
    if not text:  # an append-only log killed before its header reached the disk
        raise DamagedFileError(path, None, "empty file (a run killed before its first row)", fix)
    return pd.read_csv(io.StringIO(text))


def _read_eval_file(path: Path, explicit: dict | None = None) -> pd.DataFrame:
    df = _read_csv(path, EVAL_COLUMNS, append_only=False, fix=EVAL_FIX)
    require_columns(df, EVAL_COLUMNS, path)
    df = df.copy()
    for key, value in (explicit or {}).items():
        if value is None:
            continue
        if key in df and not (df[key].astype(str) == str(value)).all():
            raise ValueError(f"{path}: column {key!r} disagrees with the run's {key} {value!r}")
        df[key] = value
    for col, kind in EVAL_COLUMNS.items():
        df[col] = _coerce(df[col], kind, col, path)
    bad = ~df["condition"].isin(CONDITIONS)
    if bad.any():
        raise ValueError(f"{path}: condition must be one of {CONDITIONS}, "
                         f"got {sorted(df.loc[bad, 'condition'].unique())}")
    if "frame_stack" in df:
        df["frame_stack"] = _coerce(df["frame_stack"], "int", "frame_stack", path)
    if "variant" in df:
        df["variant"] = _names(df["variant"])
    return df


def _names(col: pd.Series) -> pd.Series:
    """Variant names as strings, a missing one left missing (not the string "nan")."""
    return col.astype(object).where(col.isna(), col.astype(str))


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
    """Files that lack ``frame_stack`` (or ``variant``) get <NA>, kept as its own group, never
    guessed."""
    if "frame_stack" in df:
        df["frame_stack"] = df["frame_stack"].astype("Int64")
    return df


def load_train_logs(
    runs: Iterable[str | os.PathLike] | Mapping[str | os.PathLike, Mapping] | str | os.PathLike,
) -> pd.DataFrame:
    """Stack ``train_log.csv`` files, tagging each row with the run it came from.

    A run's identity (task, method, seed, optionally frame_stack/experiment/variant) comes from
    the mapping value when ``runs`` is a ``{path: identity}`` mapping (the report passes the
    spec's), else from columns already in the CSV. Directory names are never parsed: they are
    layouts that may change.
    Loss columns are dropped; only ``TRAIN_LOG_COLUMNS`` are kept, under the curves' names
    (``CURVE_NAMES``).
    """
    if isinstance(runs, Mapping):
        items = [(f, dict(ident)) for p, ident in runs.items()
                 for f in _as_files([p], RunDir.TRAIN_LOG)]
    else:
        items = [(f, {}) for f in _as_files(runs, RunDir.TRAIN_LOG)]
    frames = [_read_train_log(f, ident) for f, ident in items]
    return _harmonise_optional_ids(pd.concat(frames, ignore_index=True))


def _read_train_log(path: Path, explicit: dict) -> pd.DataFrame:
    df = _read_csv(path, dict.fromkeys(TRAIN_LOG_COLUMNS, "float"), append_only=True, fix=LOG_FIX)
    require_columns(df, TRAIN_LOG_COLUMNS, path)
    ident = {**_identity_from_columns(df, path), **explicit}
    missing = [k for k in RUN_ID_COLUMNS if k not in ident]
    if missing:
        raise ValueError(f"{path}: cannot tell the run's {', '.join(missing)}: give them as "
                         "columns or in a {path: identity} mapping")
    out = df[list(TRAIN_LOG_COLUMNS)].astype(float).rename(columns=CURVE_NAMES)
    for key in (*OPTIONAL_ID_COLUMNS, *RUN_ID_COLUMNS):
        if ident.get(key) is not None:
            out.insert(0, key, ident[key])
    out["seed"] = out["seed"].astype("int64")
    out["task"] = out["task"].astype(str)
    out["method"] = out["method"].astype(str)
    if "frame_stack" in out:
        out["frame_stack"] = out["frame_stack"].astype("int64")
    if "variant" in out:
        out["variant"] = _names(out["variant"])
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


def require_columns(df: pd.DataFrame, columns: Iterable[str], where: object) -> None:
    missing = [c for c in columns if c not in df.columns]
    if missing:
        raise ValueError(f"{where}: missing column(s) {', '.join(map(repr, missing))}")


def _present(df: pd.DataFrame, columns: Iterable[str]) -> list[str]:
    return [c for c in columns if c in df.columns]


# ---------------------------------------------------------------------------------------------
# the paper's statistic: mean +- s.e. over seeds of per-seed means


def group_keys(df: pd.DataFrame, *, condition: bool = True) -> list[str]:
    """The columns that identify one bar (or curve) of a figure, in display order."""
    keys = _present(df, ("experiment",)) + ["task", "method"] + _present(df, ("variant",))
    if condition:
        keys.append("condition")
    return keys + _present(df, ("frame_stack",))


def seed_scores(eval_df: pd.DataFrame) -> pd.DataFrame:
    """One row per seed: its mean over all its checkpoints x episodes (the inner average)."""
    require_columns(eval_df, EVAL_COLUMNS, "evaluation frame")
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
    return sort_rows(out[ordered].reset_index())


def summarize(eval_df: pd.DataFrame) -> pd.DataFrame:
    """The paper's Fig. 5 numbers for each task x method (x variant) x condition (x frame_stack).

    Output columns: [experiment], task, method, [variant], condition, [frame_stack], n_seeds,
    n_checkpoints (fewest of any seed), n_episodes (all seeds), then success/return/length
    ``_mean`` and ``_se``. ``n_checkpoints`` is reported so that a seed evaluated on fewer than
    the 4 last checkpoints is visible in the table rather than silently averaged.
    """
    per_seed = seed_scores(eval_df)
    keys = group_keys(eval_df)
    out = mean_se_over_seeds(per_seed, keys, EVAL_METRICS)
    counts = per_seed.groupby(keys, sort=False, dropna=False).agg(
        n_checkpoints=("n_checkpoints", "min"), n_episodes=("n_episodes", "sum")).reset_index()
    out = out.merge(sort_rows(counts), on=keys, how="left")
    front = keys + ["n_seeds", "n_checkpoints", "n_episodes"]
    return out[front + [c for c in out.columns if c not in front]]


def write_summary(summary: pd.DataFrame, experiment: str,
                  results_root: str | os.PathLike = "results") -> Path:
    """Write ``<results_root>/<experiment>/summary.csv`` atomically (Snakemake-safe)."""
    return write_csv(summary, Path(results_root) / experiment / "summary.csv")


def write_csv(df: pd.DataFrame, path: Path) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_text(path, df.to_csv(index=False))
    return path


def sort_rows(df: pd.DataFrame) -> pd.DataFrame:
    """Tasks and methods in the paper's order (unknown names last, as they came), variants by
    name (a row without one last).

    Also gives ``frame_stack`` back its nullable integer type, which groupby keys and row dicts
    turn into floats.
    """
    if "frame_stack" in df:
        df = df.assign(frame_stack=df["frame_stack"].astype("Int64"))
    def rank(order):
        return lambda s: s.map({v: i for i, v in enumerate(order)}).fillna(len(order))
    by = [c for c in ("experiment", "task", "method", "variant", "condition", "frame_stack") if c in df]
    keyfuncs = {"task": rank(TASKS), "method": rank(METHODS), "condition": rank(CONDITIONS)}
    df = df.sort_values(by=by, key=lambda s: keyfuncs.get(s.name, lambda x: x)(s), kind="stable")
    return df.reset_index(drop=True)
