"""The table of every committed run in docs/evidence/, rebuilt from the files themselves.

    python scripts/evidence_table.py           # rewrite the table in docs/evidence/README.md
    python scripts/evidence_table.py --check   # exit 1 if the README's table is out of date

A run is any directory under docs/evidence/ holding config.yaml, train_log.csv and eval.csv (as
scripts/collect_evidence.py copies them). Its row: where it lives, task, method (and variant),
env steps trained, model width, the machine (machine.json of its experiment), the first and last
training return (stochastic, rolling episode mean), the last training success rate and the
training episodes that succeeded, and the harness
evaluation's success and return per condition, and which version of its task's env it ran on. The "what it shows" column is the only
hand-written part: docs/evidence/shows.yaml maps a run's directory to one sentence. Numbers are
never typed by hand, so the table cannot drift from the evidence.

A second table has one row per experiment, task, method (and variant) and condition, from the
experiment's summary.csv (``python -m m3l.report SPEC --stage aggregate``, copied by
collect_evidence.py): the number of seeds, the evaluation's success and return as mean +- s.e.
over seeds, and the look diagnostics (m3l.evaluation.look) with the number of open-loop seeds.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

import pandas as pd
import yaml

from m3l.runs.rundir import RunDir

ROOT = Path(__file__).resolve().parent.parent
EVIDENCE = ROOT / "docs" / "evidence"
README = EVIDENCE / "README.md"
SHOWS = EVIDENCE / "shows.yaml"
BEGIN, END = "<!-- evidence-table:begin -->", "<!-- evidence-table:end -->"
SEEDS_BEGIN, SEEDS_END = "<!-- evidence-seeds:begin -->", "<!-- evidence-seeds:end -->"
# summary.csv's look columns (their _mean and _se), in the order the seeds table shows them
LOOK_COLUMNS = {"feature spread": "feature_spread", "action spread": "action_spread",
                "critic EV": "value_ev", "probe R^2": "probe_r2"}

# The commit from which each task's env gives the policy what the release gave it (its grip,
# sensors, camera and scene matched to the release's measured numbers: docs/fidelity.md). A run
# evaluated at a commit that contains it ran on that env; any other ran on the earlier one, whose
# touch and pictures were weaker, and its numbers do not carry over.
RELEASE_MATCHED_SINCE = {
    "insertion": "41343c6",  # the grip and camera (1688d9f), then the release's colours
    "door": "b7e2215",
    "hand": "7e701c0",
}


def run_dirs(root: Path = EVIDENCE) -> list[Path]:
    return sorted(p.parent for p in root.rglob(RunDir.EVAL_CSV)
                  if RunDir(p.parent).config.is_file() and RunDir(p.parent).train_log.is_file())


def machine_of(run: Path, root: Path) -> str:
    for parent in [run, *run.parents]:
        if (parent / "machine.json").is_file():
            m = json.loads((parent / "machine.json").read_text())
            amx = "AMX" if m.get("flags", {}).get("amx_tile") else "no AMX"
            return f"{m.get('cores', '?')}-core {m.get('cpu_model', '?')} ({amx})"
        if parent == root:
            break
    return "?"


def env_version(run: Path, task: str) -> str:
    """"release-matched" or "earlier", from the commit eval.json records; "?" when git cannot say
    (no eval.json, a task without an entry, or no repository history)."""
    provenance = RunDir(run).eval_json
    since = RELEASE_MATCHED_SINCE.get(task)
    if since is None or not provenance.is_file():
        return "?"
    commit = (json.loads(provenance.read_text()).get("git") or {}).get("commit")
    if not commit:
        return "?"
    answer = subprocess.run(["git", "merge-base", "--is-ancestor", since, commit], cwd=ROOT,
                            capture_output=True, check=False)
    return {0: "release-matched", 1: "earlier"}.get(answer.returncode, "?")


def training_successes(log: pd.DataFrame) -> str:
    """Successful training episodes: "k of n", exact, from the per-rollout counts of a log that has
    them; "~k" for an older log, estimated from sb3's 100-episode window, where a success counts
    1/100 in each row whose window holds it, so that each row's success rate times the episodes
    it finished (its env steps over the mean episode length) adds up to one per success (more
    while the first 100 episodes fill the window)."""
    if "successes" in log and log["episodes"].notna().all():
        return f"{log.successes.sum():,.0f} of {log.episodes.sum():,.0f}"
    if "episode_length" not in log:
        return "n/a"
    episodes = log.env_steps.diff().fillna(log.env_steps) / log.episode_length
    return f"~{(log.success_rate * episodes).sum():.0f}"


def row(run: Path, root: Path, shows: dict[str, str]) -> dict[str, str]:
    cfg = yaml.safe_load(RunDir(run).config.read_text())
    log = pd.read_csv(RunDir(run).train_log)
    ev = pd.read_csv(RunDir(run).eval_csv)
    by = ev.groupby("condition").agg(success=("success", "mean"), ret=("return", "mean"), n=("success", "size"))

    def cond(name: str) -> str:
        if name not in by.index:
            return "n/a"
        r = by.loc[name]
        return f"{r.success:.0%} of {int(r.n)}, {r.ret:.3g}"

    key = run.relative_to(root).as_posix()
    method = cfg["method"] + (f" ({cfg['variant']})" if cfg.get("variant") else "")
    return {
        "run": f"[`{key}`]({key}/)",
        "task": cfg["task"],
        "method": method,
        "env steps": f"{int(log.env_steps.iloc[-1]):,}",
        "model": f"dim {cfg['model']['dim']}, depth {cfg['model']['depth']}",
        "machine": machine_of(run, root),
        "env": env_version(run, cfg["task"]),
        "training return, first -> last": f"{log.episode_return.iloc[0]:.3g} -> {log.episode_return.iloc[-1]:.3g}",
        "training success, last": f"{log.success_rate.iloc[-1]:.0%}",
        "training successes, episodes": training_successes(log),
        "eval train: success, return": cond("train"),
        "eval test: success, return": cond("test"),
        "what it shows": shows.get(key, ""),
    }


def table(root: Path = EVIDENCE, shows_file: Path = SHOWS) -> str:
    shows = yaml.safe_load(shows_file.read_text()) if shows_file.is_file() else {}
    rows = [row(r, root, shows or {}) for r in run_dirs(root)]
    return markdown(rows) if rows else "(no committed runs)"


def mean_se(r: pd.Series, name: str, fmt: str) -> str:
    """``mean +- s.e.`` of summary.csv's ``name_mean`` / ``name_se``; one seed has no s.e."""
    mean, se = r.get(f"{name}_mean"), r.get(f"{name}_se")
    if mean is None or pd.isna(mean):
        return "n/a"
    return format(mean, fmt) + ("" if se is None or pd.isna(se) else f" ± {format(se, fmt)}")


def seeds_table(root: Path = EVIDENCE) -> str:
    rows = []
    for summary in sorted(root.rglob("summary.csv")):
        experiment = summary.parent.relative_to(root).as_posix()
        for _, r in pd.read_csv(summary).iterrows():
            variant = r.get("variant")
            open_loop = r.get("open_loop_seeds")
            rows.append({
                "experiment": f"[`{experiment}`]({experiment}/)",
                "task": r.task,
                "method": r.method + (f" ({variant})" if isinstance(variant, str) else ""),
                "condition": r.condition,
                "seeds": str(int(r.n_seeds)),
                "eval success": mean_se(r, "success", ".0%"),
                "eval return": mean_se(r, "return", ".3g"),
                **{label: mean_se(r, column, ".2g") for label, column in LOOK_COLUMNS.items()},
                "open-loop seeds": "n/a" if open_loop is None or pd.isna(open_loop) else str(int(open_loop)),
            })
    return markdown(rows) if rows else "(no aggregated experiments)"


def markdown(rows: list[dict[str, str]]) -> str:
    header = list(rows[0])
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    return "\n".join(lines + ["| " + " | ".join(r[h] for h in header) + " |" for r in rows])


def with_table(text: str, body: str, begin: str = BEGIN, end: str = END) -> str:
    if begin not in text or end not in text:
        raise SystemExit(f"{README} has no {begin} ... {end} markers: add them where the table goes")
    head, rest = text.split(begin, 1)
    _, tail = rest.split(end, 1)
    return f"{head}{begin}\n{body}\n{end}{tail}"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--check", action="store_true", help="exit 1 if the README's table is stale")
    args = parser.parse_args(argv)
    current = README.read_text()
    wanted = with_table(with_table(current, table()), seeds_table(), SEEDS_BEGIN, SEEDS_END)
    if args.check:
        if wanted != current:
            print(f"{README} is out of date: run python scripts/evidence_table.py", file=sys.stderr)
            return 1
        return 0
    README.write_text(wanted)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
