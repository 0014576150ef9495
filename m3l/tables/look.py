"""The look diagnostics of every evaluated checkpoint as tidy tables: ``look.csv`` (one row per
run x checkpoint x condition, what the look figure draws over training) and their mean +- s.e.
over seeds, which the report merges into ``summary.csv`` and the claims read.

The numbers come from each run's ``eval.json`` (``look``, written by m3l.evaluation.evaluate). An
evaluation made before the diagnostics existed has none: its run contributes no row, and every
later consumer reads a missing row as "not measured", never as open-loop.
"""

from __future__ import annotations

import json
import os
from collections.abc import Mapping
from pathlib import Path

import numpy as np
import pandas as pd

from m3l.evaluation.look import LOOK_FIELDS, OPEN_LOOP_ACTION_SPREAD
from m3l.tables.aggregate import group_keys, mean_se_over_seeds, sort_rows

LOOK_METRICS: tuple[str, ...] = tuple(f for f in LOOK_FIELDS if f != "states")
"""The per-checkpoint numbers summarised over seeds (``<name>_mean`` / ``_se``)."""

ID_COLUMNS: tuple[str, ...] = ("task", "method", "seed", "checkpoint_step", "condition")


def load_looks(files: Mapping[str | os.PathLike, Mapping]) -> pd.DataFrame:
    """``{eval.json: identity}`` -> one row per run x checkpoint x condition (``ID_COLUMNS``, the
    identity's extra keys such as variant and frame_stack, then ``LOOK_FIELDS`` and ``open_loop``).
    A file without ``look`` adds nothing; a missing file is an error naming it."""
    rows = []
    for path, identity in files.items():
        path = Path(path)
        if not path.is_file():
            raise FileNotFoundError(f"no such file: {path}")
        prov = json.loads(path.read_text())
        for entry in prov.get("look") or []:
            row = {"task": prov["task"], "method": prov["method"], "seed": int(prov["seed"]),
                   **{k: v for k, v in identity.items() if v is not None},
                   "checkpoint_step": int(entry["checkpoint_step"]), "condition": entry["condition"]}
            row.update({k: np.nan if entry.get(k) is None else float(entry[k]) for k in LOOK_FIELDS})
            rows.append(row)
    columns = [*ID_COLUMNS, *LOOK_FIELDS, "open_loop"]
    if not rows:
        return pd.DataFrame(columns=columns)
    df = pd.DataFrame(rows)
    df["open_loop"] = df["action_spread"] < OPEN_LOOP_ACTION_SPREAD  # NaN compares False
    df["states"] = df["states"].astype("int64")
    extra = [c for c in df.columns if c not in columns]
    return sort_rows(df[[*ID_COLUMNS[:2], *extra, *ID_COLUMNS[2:], *LOOK_FIELDS, "open_loop"]])


def summarize_looks(looks: pd.DataFrame) -> pd.DataFrame:
    """Per task x method (x variant) x condition: each seed's mean over its evaluated checkpoints,
    then mean +- s.e. over seeds (the paper's nesting, as for success), and ``open_loop_seeds``:
    how many seeds' mean action spread is below the open-loop threshold."""
    if looks.empty:
        return pd.DataFrame(columns=["task", "method", "condition", "open_loop_seeds",
                                     *[f"{m}_{s}" for m in LOOK_METRICS for s in ("mean", "se")]])
    keys = group_keys(looks)
    per_seed = looks.groupby([*keys, "seed"], sort=False, dropna=False)[list(LOOK_METRICS)].mean().reset_index()
    out = mean_se_over_seeds(per_seed, keys, LOOK_METRICS).drop(columns="n_seeds")
    per_seed["open_loop"] = per_seed["action_spread"] < OPEN_LOOP_ACTION_SPREAD
    counts = per_seed.groupby(keys, sort=False, dropna=False)["open_loop"].sum().rename("open_loop_seeds")
    return out.merge(counts.reset_index(), on=keys, how="left")


def with_looks(summary: pd.DataFrame, looks: pd.DataFrame) -> pd.DataFrame:
    """``summary`` (m3l.tables.aggregate.summarize) with the look columns of its rows appended;
    rows without diagnostics get NaN there."""
    look_summary = summarize_looks(looks)
    keys = [k for k in group_keys(summary) if k in look_summary]
    if look_summary.empty:
        return summary.assign(**{c: np.nan for c in look_summary.columns if c not in keys})
    return summary.merge(look_summary, on=keys, how="left")


__all__ = ["ID_COLUMNS", "LOOK_METRICS", "load_looks", "summarize_looks", "with_looks"]
