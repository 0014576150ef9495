"""The paper's qualitative claims, checked against our numbers with one explicit rule.

Verdict rule for "A beats B" (documented again at the top of claims.md):

1. *inconclusive* if A or B has no row (a method/task/frame-stack value that was not run), or
   either has fewer than 2 seeds (no standard error, so no notion of noise).
2. Let d = mean_A - mean_B and s = sqrt(se_A^2 + se_B^2), the standard error of the difference
   of two independent seed means. |d| <= s is *inconclusive* (within one pooled s.e.).
3. Otherwise d > s is *supported* and d < -s is *not supported*, unless robust intervals are
   available for both (IQM 95 % stratified-bootstrap CIs from ``robust.csv``) and they overlap,
   which downgrades the verdict to *inconclusive*. The s.e. test is the paper's own yardstick
   (its bars are mean +- s.e. over 5 seeds); the CI test keeps one lucky seed from deciding.

4. A success-rate comparison of two policies that are both open-loop (their deterministic action
   varies across states by less than ``OPEN_LOOP_ACTION_SPREAD`` of the policy's std, summary.csv's
   look columns, m3l.evaluation.look) is *inconclusive* whatever the numbers: neither policy acts
   on what it sees, so the difference comes from aim, not sight. Not measured is not open-loop.

Claims over several comparisons (every task; every representation method) are *supported* when
all parts are, *not supported* when any part is, and *inconclusive* otherwise. Each part is
also listed, so a partial reproduction is visible.

A spec's variants are different settings, so the claims never pool them: where the tables hold
several variants (outside the frame-stack values that claim (e) compares), each claim is checked
within each variant, with ids such as ``a[near]`` and ``a[near].insertion``.
"""

from __future__ import annotations

import dataclasses
import math
import os
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import pandas as pd

from m3l.atomic import atomic_write_text
from m3l.catalog import MAIN_FRAME_STACK, TASKS
from m3l.evaluation.look import OPEN_LOOP_ACTION_SPREAD, is_open_loop
from m3l.tables.curves import summarize_auc

SUPPORTED = "supported"
NOT_SUPPORTED = "not supported"
INCONCLUSIVE = "inconclusive"

REPRESENTATION_METHODS: tuple[str, ...] = ("m3l", "m3l_vision_policy", "sequential", "vision_only")
# Differences this small are float noise (identical seeds give s.e. 0, not exactly 0 diff).
TOLERANCE = 1e-9

RULE = (
    "A claim 'A beats B' is *supported* when mean_A - mean_B exceeds the pooled standard error "
    "sqrt(se_A^2 + se_B^2) over seeds and, where robust.csv has IQM 95% bootstrap CIs for both, "
    "those CIs do not overlap; *not supported* when the difference is below minus the pooled s.e. "
    "(with the same CI condition); *inconclusive* otherwise, including when a method, task or "
    "frame-stack value is missing or has fewer than 2 seeds, and when both policies of a "
    "success comparison are open-loop (their mean action varies across states by less than "
    f"{OPEN_LOOP_ACTION_SPREAD} of the policy's std: the difference is aim, not sight). A claim "
    "over several comparisons is supported when all its parts are, not supported when any part "
    "is, inconclusive otherwise."
)


@dataclass(frozen=True)
class Estimate:
    """One side of a comparison: a mean +- s.e. over seeds and, optionally, an IQM CI."""

    label: str
    mean: float
    se: float
    n_seeds: int
    ci: tuple[float, float] | None = None

    def __str__(self) -> str:
        text = f"{self.label} {_fmt(self.mean)} ± {_fmt(self.se)} (n={self.n_seeds})"
        if self.ci is not None:
            text += f", IQM CI [{_fmt(self.ci[0])}, {_fmt(self.ci[1])}]"
        return text


@dataclass
class Claim:
    """A checked claim: what was compared, on which statistic, the numbers and the verdict."""

    id: str
    statement: str
    statistic: str
    verdict: str
    numbers: str
    parts: list[Claim] = field(default_factory=list)


# ---------------------------------------------------------------------------------------------
# the comparison rule


def compare(a: Estimate | None, b: Estimate | None,
            names: tuple[str, str] = ("A", "B")) -> tuple[str, str]:
    """Verdict and a one-line account of the numbers for "a beats b" (see module rule).

    ``names`` label a side that is missing (an absent Estimate carries no label).
    """
    if a is None or b is None:
        missing = " and ".join(n for n, e in zip(names, (a, b)) if e is None)
        present = "; ".join(str(e) for e in (a, b) if e is not None)
        return INCONCLUSIVE, f"no data for {missing}{'; have ' + present if present else ''}"
    diff = a.mean - b.mean
    pooled = math.sqrt(a.se ** 2 + b.se ** 2)
    numbers = f"{a} vs {b}; diff {diff:+.3g}, pooled s.e. {_fmt(pooled)}"
    if min(a.n_seeds, b.n_seeds) < 2 or math.isnan(pooled):
        return INCONCLUSIVE, numbers + " (fewer than 2 seeds)"
    if abs(diff) <= max(pooled, TOLERANCE):
        return INCONCLUSIVE, numbers + " (within pooled s.e.)"
    if a.ci is not None and b.ci is not None and _overlap(a.ci, b.ci):
        return INCONCLUSIVE, numbers + " (IQM CIs overlap)"
    return (SUPPORTED if diff > 0 else NOT_SUPPORTED), numbers


def combine(verdicts: Iterable[str]) -> str:
    """All parts supported -> supported; any part not supported -> not supported."""
    verdicts = list(verdicts)
    if verdicts and all(v == SUPPORTED for v in verdicts):
        return SUPPORTED
    if any(v == NOT_SUPPORTED for v in verdicts):
        return NOT_SUPPORTED
    return INCONCLUSIVE


def _overlap(x: tuple[float, float], y: tuple[float, float]) -> bool:
    return x[0] <= y[1] and y[0] <= x[1]


def _fmt(x: float) -> str:
    return "nan" if x is None or (isinstance(x, float) and math.isnan(x)) else f"{x:.3g}"


# ---------------------------------------------------------------------------------------------
# looking up estimates


def _main_setting(df: pd.DataFrame | None) -> pd.DataFrame | None:
    """Rows of the main experiments' setting when a frame-stack sweep was mixed in."""
    if df is None or "frame_stack" not in df or df["frame_stack"].nunique() <= 1:
        return df
    return df[df["frame_stack"] == MAIN_FRAME_STACK]


def _select(df: pd.DataFrame | None, **where) -> pd.DataFrame:
    if df is None:
        return pd.DataFrame()
    mask = pd.Series(True, index=df.index)
    for col, value in where.items():
        if col not in df:
            return df.iloc[0:0]
        mask &= df[col] == value
    return df[mask]


def _estimate(table: pd.DataFrame | None, value: str, label: str,
              robust: pd.DataFrame | None = None, robust_where: dict | None = None,
              **where) -> Estimate | None:
    """The single row of ``table`` matching ``where`` as an Estimate, or None if absent."""
    rows = _select(table, **where)
    if len(rows) == 0:
        return None
    if len(rows) > 1:
        raise ValueError(f"several rows match {where}; filter experiment/frame_stack first")
    row = rows.iloc[0]
    ci = None
    if robust is not None and robust_where is not None:
        r = _select(robust, statistic="iqm", **robust_where)
        if len(r) == 1:
            ci = (float(r["ci_low"].iloc[0]), float(r["ci_high"].iloc[0]))
    return Estimate(label, float(row[f"{value}_mean"]), float(row[f"{value}_se"]),
                    int(row["n_seeds"]), ci)


def _poi_text(robust: pd.DataFrame | None, method: str, baseline: str, condition: str,
              metric: str = "success") -> str:
    rows = _select(robust, statistic="poi", method=method, baseline=baseline,
                   condition=condition, metric=metric)
    if len(rows) != 1:
        return ""
    r = rows.iloc[0]
    return (f"; P({method} > {baseline}) = {_fmt(r['estimate'])} "
            f"[{_fmt(r['ci_low'])}, {_fmt(r['ci_high'])}] over {r['task']}")


# ---------------------------------------------------------------------------------------------
# the claims


def _action_spread(summary: pd.DataFrame | None, **where) -> float:
    """A method's mean action spread (summary.csv's look columns); NaN where not measured."""
    rows = _select(summary, **where)
    if len(rows) != 1 or "action_spread_mean" not in rows:
        return math.nan
    return float(rows["action_spread_mean"].iloc[0])


def open_loop_guard(verdict: str, numbers: str, spreads: tuple[float, float]) -> tuple[str, str]:
    """Rule 4: a success difference between two open-loop policies (m3l.evaluation.look) is no
    finding, so a supported or not-supported verdict becomes inconclusive. Unmeasured spreads
    (NaN, evaluations older than the diagnostics) leave the verdict as it is."""
    if not all(is_open_loop(x) for x in spreads):
        return verdict, numbers
    note = (f" (both open-loop: mean-action spread {_fmt(spreads[0])} and {_fmt(spreads[1])} of the "
            f"policy's std, below {OPEN_LOOP_ACTION_SPREAD}; not a finding)")
    return (INCONCLUSIVE if verdict in (SUPPORTED, NOT_SUPPORTED) else verdict), numbers + note


def _eval_comparison(cid, summary, robust, method, baseline, task, condition, metric) -> Claim:
    def est(m):
        return _estimate(summary, metric, m, robust,
                         {"task": task, "method": m, "condition": condition, "metric": metric},
                         task=task, method=m, condition=condition)
    verdict, numbers = compare(est(method), est(baseline), (method, baseline))
    spreads = tuple(_action_spread(summary, task=task, method=m, condition=condition) for m in (method, baseline))
    verdict, numbers = open_loop_guard(verdict, numbers, spreads)
    return Claim(id=f"{cid}.{task}", statement=f"{method} > {baseline} on {task}",
                 statistic=f"{condition} {metric}", verdict=verdict, numbers=numbers)


def _across_tasks(cid, statement, summary, robust, method, baseline, tasks, condition,
                  metric="success", show_poi=True) -> Claim:
    parts = [_eval_comparison(cid, summary, robust, method, baseline, t, condition, metric)
             for t in tasks]
    return Claim(id=cid, statement=statement,
                 statistic=f"{condition}-condition {metric} rate, mean ± s.e. over seeds of "
                           "per-seed means (checkpoints x episodes)",
                 verdict=combine(p.verdict for p in parts),
                 numbers=f"{sum(p.verdict == SUPPORTED for p in parts)}/{len(parts)} tasks "
                         "supported" + (_poi_text(robust, method, baseline, condition, metric)
                                        if show_poi else ""),
                 parts=parts)


def _sample_efficiency(auc_summary, tasks, metric) -> Claim:
    parts = []
    for task in tasks:
        base = _estimate(auc_summary, "auc", "end_to_end", task=task, method="end_to_end",
                         metric=metric)
        for method in REPRESENTATION_METHODS:
            mine = _estimate(auc_summary, "auc", method, task=task, method=method, metric=metric)
            verdict, numbers = compare(mine, base, (method, "end_to_end"))
            parts.append(Claim(id=f"d.{task}.{method}",
                               statement=f"{method} > end_to_end on {task}",
                               statistic=f"AUC of {metric}", verdict=verdict, numbers=numbers))
    return Claim(id="d", statement="Representation-learning methods (m3l, m3l_vision_policy, "
                 "sequential, vision_only) are more sample-efficient than end_to_end",
                 statistic=f"normalised area under the {metric} learning curve (mean level over "
                           "the common step span), mean ± s.e. over seeds",
                 verdict=combine(p.verdict for p in parts),
                 numbers=f"{sum(p.verdict == SUPPORTED for p in parts)}/{len(parts)} "
                         "comparisons supported (the paper says 'typically')", parts=parts)


def _frame_stack_claims(auc_summary, summary, task, metric) -> list[Claim]:
    """Claim (e), within each variant when several variants share a k (a sweep of something
    else); the frame-stack ablation's own variants are its k values and stay one claim."""
    by_auc = _select(auc_summary, task=task, method="m3l", metric=metric)
    table = by_auc if "frame_stack" in by_auc and len(by_auc) else \
        _select(summary, task=task, method="m3l", condition="train")
    shared = ("frame_stack" in table and "variant" in table
              and table.drop_duplicates(["frame_stack", "variant"]).duplicated("frame_stack").any())
    if not shared:
        return [_frame_stack(auc_summary, summary, task, metric)]
    return [_tagged(_frame_stack(_of_variant(auc_summary, v), _of_variant(summary, v), task, metric), v)
            for v in _variants(table)]


def _variants(*tables: pd.DataFrame | None) -> list[str | None]:
    """The variants in ``tables`` (as ordered there), or [None] for none or one: nothing to split."""
    names: list[str] = []
    for table in tables:
        if table is not None and "variant" in table:
            names += [v for v in pd.unique(table["variant"].dropna()) if v not in names]
    return names if len(names) > 1 else [None]


def _of_variant(table: pd.DataFrame | None, variant: str | None) -> pd.DataFrame | None:
    if variant is None or table is None or "variant" not in table:
        return table
    return table[table["variant"] == variant]


def _tagged(claim: Claim, variant: str | None) -> Claim:
    """``claim`` as checked within ``variant``: ids a[v], a[v].door; the statement names it."""
    if variant is None:
        return claim
    head, dot, rest = claim.id.partition(".")
    return dataclasses.replace(claim, id=f"{head}[{variant}]{dot}{rest}",
                               statement=f"{claim.statement} (variant {variant})",
                               parts=[_tagged(p, variant) for p in claim.parts])


def _frame_stack(auc_summary, summary, task, metric, stacked=4, single=1) -> Claim:
    statement = f"{stacked} stacked frames beat {single} for M3L on {task}"
    by_auc = _select(auc_summary, task=task, method="m3l", metric=metric)
    if "frame_stack" in by_auc and len(by_auc):
        def est(k):
            return _estimate(by_auc, "auc", f"k={k}", frame_stack=k)
        statistic = f"AUC of {metric}, mean ± s.e. over seeds"
    else:
        by_success = _select(summary, task=task, method="m3l", condition="train")
        def est(k):
            return _estimate(by_success, "success", f"k={k}", frame_stack=k)
        statistic = "train-condition final success rate, mean ± s.e. over seeds"
    verdict, numbers = compare(est(stacked), est(single), (f"k={stacked}", f"k={single}"))
    return Claim(id="e", statement=statement, statistic=statistic, verdict=verdict,
                 numbers=numbers)


def check_claims(summary: pd.DataFrame | None, robust: pd.DataFrame | None = None,
                 auc: pd.DataFrame | None = None, *,
                 frame_stack_auc: pd.DataFrame | None = None,
                 frame_stack_summary: pd.DataFrame | None = None,
                 tasks: Sequence[str] = TASKS, auc_metric: str = "success_rate") -> list[Claim]:
    """Check claims (a)-(e) of the paper's section 6.

    ``summary``/``robust`` are the outputs of ``summarize``/``robust_stats`` for the main
    (generalization) experiment; ``auc`` is ``area_under_curve`` per seed (or its
    ``summarize_auc``) for the baselines' training runs. The frame-stack claim reads
    ``frame_stack_auc`` / ``frame_stack_summary`` (the ablation's runs, with a ``frame_stack``
    column), defaulting to ``auc`` / ``summary``. Missing inputs give inconclusive claims, never
    errors, so a smoke run still produces a claims table.
    """
    auc_summary = _as_auc_summary(auc)
    fs_auc = _as_auc_summary(frame_stack_auc) if frame_stack_auc is not None else auc_summary
    fs_summary = frame_stack_summary if frame_stack_summary is not None else summary
    summary, robust, auc_summary = map(_main_setting, (summary, robust, auc_summary))
    found = []
    for v in _variants(summary, robust, auc_summary):
        s, r, a = (_of_variant(t, v) for t in (summary, robust, auc_summary))
        found += [_tagged(c, v) for c in (
            _across_tasks("a", "M3L generalizes better than vision_only on every task", s,
                          r, "m3l", "vision_only", tasks, "test"),
            _across_tasks("b", "M3L (vision policy) generalizes better than vision_only", s,
                          r, "m3l_vision_policy", "vision_only", tasks, "test"),
            _across_tasks("c", "Sequential trails M3L on door", s, r, "m3l",
                          "sequential", ("door",), "test", show_poi=False),
            _sample_efficiency(a, tasks, auc_metric))]
    return found + _frame_stack_claims(fs_auc, fs_summary, "insertion", auc_metric)


def _as_auc_summary(auc: pd.DataFrame | None) -> pd.DataFrame | None:
    """Accept per-seed AUCs (an ``auc`` column) or their summary (``auc_mean``)."""
    if auc is None or "auc_mean" in auc:
        return auc
    return summarize_auc(auc)


# ---------------------------------------------------------------------------------------------
# claims.md


def flatten(claims: Iterable[Claim]) -> list[Claim]:
    """Each claim followed by its parts, the row order of claims.md."""
    return [row for c in claims for row in (c, *flatten(c.parts))]


def write_claims_md(claims: Sequence[Claim], path: str | os.PathLike) -> Path:
    """Write the claims as a markdown table, headed by the verdict rule."""
    lines = ["# Claims of the paper (section 6) checked against our results", "",
             f"Rule: {RULE}", "",
             "| id | claim | statistic | numbers | verdict |",
             "|---|---|---|---|---|"]
    top = {id(c) for c in claims}  # in bold; a part's id has a dot, a variant's name may too
    for c in flatten(claims):
        cells = (c.id, c.statement, c.statistic, c.numbers, f"**{c.verdict}**"
                 if id(c) in top else c.verdict)
        lines.append("| " + " | ".join(_cell(x) for x in cells) + " |")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_text(path, "\n".join(lines) + "\n")
    return path


def _cell(text: str) -> str:
    return str(text).replace("|", "\\|").replace("\n", " ")
