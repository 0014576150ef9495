"""``python -m m3l.run SPEC.yaml``: train every run of a spec, one after another, resumably.

Rerunning the same command is always safe: finished runs (``done.json``) are skipped, unfinished
ones resume from their newest valid checkpoint, and a run directory bound to another config is
refused before anything is trained.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from m3l.spec import RunConfig, SpecError, load_spec
from m3l.train import ConfigMismatchError, is_done, prepare_run_dir, train_run


def select(runs: list[RunConfig], wanted: list[str] | None) -> list[RunConfig]:
    if not wanted:
        return runs
    ids = {r.run_id: r for r in runs}
    unknown = [w for w in wanted if w not in ids]
    if unknown:
        raise SpecError(f"--run {unknown} not in this spec; its runs are: {sorted(ids)}")
    return [ids[w] for w in wanted]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m m3l.run", description=__doc__)
    parser.add_argument("spec", type=Path)
    parser.add_argument("--run", action="append", metavar="ID", help="task/method/seedK; repeatable")
    parser.add_argument("--dry-run", action="store_true", help="list the runs and their directories")
    parser.add_argument("--results-root", type=Path, default=Path("results"))
    parser.add_argument("--no-progress", action="store_true")
    args = parser.parse_args(argv)
    try:
        runs = select(load_spec(args.spec).runs(), args.run)
    except SpecError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    if args.dry_run:
        for cfg in runs:
            state = "done" if is_done(cfg.run_dir(args.results_root)) else "todo"
            print(f"{cfg.run_id}\t{cfg.run_dir(args.results_root)}\t{state}")
        return 0
    try:  # refuse every mismatching directory before spending hours on the first runs
        for cfg in runs:
            if cfg.run_dir(args.results_root).exists():
                prepare_run_dir(cfg, cfg.run_dir(args.results_root))
    except ConfigMismatchError as err:
        print(f"error: {err}", file=sys.stderr)
        return 3
    for i, cfg in enumerate(runs, 1):
        run_dir = cfg.run_dir(args.results_root)
        if is_done(run_dir):
            print(f"[{i}/{len(runs)}] {cfg.run_id}: done, skipped", file=sys.stderr)
            continue
        print(f"[{i}/{len(runs)}] {cfg.run_id} -> {run_dir}", file=sys.stderr)
        train_run(cfg, run_dir, progress=not args.no_progress)
    return 0


if __name__ == "__main__":
    sys.exit(main())
