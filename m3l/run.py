"""``python -m m3l.run SPEC.yaml``: train every run of a spec, one after another, resumably.

Rerunning the same command is always safe: finished runs (``done.json``) are skipped, unfinished
ones resume from their newest valid checkpoint, and a run directory bound to another config is
refused before anything is trained.

``--stage eval`` evaluates the (selected) runs instead (:mod:`m3l.evaluation.evaluate`: the last
``eval.checkpoints`` checkpoints x ``eval.episodes`` episodes per condition -> ``eval.csv`` and
``eval.json`` in each run directory); ``--stage all`` trains, then evaluates.

**Cost guard.** With the local launcher, training starts only after the estimate for this
machine (:mod:`m3l.runs.cost`: its cores and device, its calibration file if there is one) has been
printed, and not at all when the training left exceeds ``--max-hours`` (default 24) unless
``--yes`` is given: a paper-size spec on a laptop would otherwise start a run of weeks without a
word. The refusal comes within seconds, before any directory is made, and says how to run the
spec on a cluster instead. ``--dry-run`` prints the estimate for the launcher's target (this
machine, or the SLURM allocation with ``--launcher slurm``) and the other one where they differ.

Exit status, the same for the same error here and from ``python -m m3l.evaluate``: 0 done; 2 the
spec or the command is wrong (no such spec, unknown ``--run``, a device this machine lacks, an
unreadable calibration file, a plugin that fails to import or to build: m3l.runs.preflight); 3 a
run directory belongs to another config; 4 a run cannot be used as it stands (another trainer
holds it; it has no, unfinished or unreadable checkpoints: corrupt, legacy, another config; a
damaged file it reads, named with its line: m3l.files); 5 refused by the cost guard (nothing was
created); 6 a write was refused (disk full, permission denied: the path, the free space and the
fix, m3l.atomic); 130 interrupted (Ctrl-C): the message says from which step a rerun of the same
command resumes.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from m3l.evaluation.evaluate import (
    EXIT_EVAL,
    EXIT_INTERRUPTED,
    INTERRUPTED,
    EvalError,
    evaluate_spec,
)
from m3l.files import command
from m3l.plugins import PluginError
from m3l.runs.calibration import CalibrationError
from m3l.runs.cost import (
    EXIT_COST,
    Target,
    add_cost_arguments,
    estimate,
    format_block,
    format_estimates,
    guard,
    local_target,
    parse_overrides,
    slurm_target,
)
from m3l.runs.device import DeviceError, resolve_device
from m3l.runs.launch import add_launcher_arguments, launch
from m3l.runs.lock import RunLockedError, run_lock
from m3l.runs.preflight import check_plugin_runs
from m3l.runs.rundir import RunDir
from m3l.runs.state import run_state
from m3l.runs.train import (
    ConfigMismatchError,
    RunInterrupted,
    prepare_run_dir,
    resume_step,
    train_run,
)
from m3l.spec.load import add_spec_arguments, load_spec, select
from m3l.spec.schema import RunConfig, Spec, SpecError


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="python -m m3l.run", description=__doc__)
    add_spec_arguments(parser)
    parser.add_argument("--run", action="append", metavar="ID", help="task/method/seedK; repeatable")
    parser.add_argument("--dry-run", action="store_true",
                        help="train nothing: list each run, its directory and state (done, partial, todo, stale) "
                             "on stdout, then the estimated cost (env steps, CPU/GPU-hours, wall time) on stderr, "
                             "for this machine and for the SLURM allocation, each naming its calibration file")
    parser.add_argument("--results-root", type=Path, default=Path("results"),
                        help="where run directories live (default: results)")
    parser.add_argument("--no-progress", action="store_true",
                        help="no progress bar (the per-rollout progress lines on stderr stay)")
    parser.add_argument("--archive-stale", action="store_true",
                        help="move a run directory bound to another config aside (<dir>.stale-<time>) and "
                             "train afresh, instead of refusing (the Snakefile uses this: its params "
                             "trigger has already decided that the run must be redone)")
    add_launcher_arguments(parser)
    add_cost_arguments(parser, guard=True)
    parser.add_argument("--stage", choices=("train", "eval", "all"), default="train",
                        help="train (default), eval (evaluate trained runs), or all (train, then eval)")
    parser.add_argument("--skip-evaluated", action="store_true",
                        help="eval: skip runs whose eval.json matches the current config and eval block")
    return parser


def _main(argv: list[str] | None) -> int:
    args = build_parser().parse_intermixed_args(argv)
    try:
        spec = load_spec(args.spec, args.overrides)
        runs = select(spec.runs(), args.run)
        overrides = parse_overrides(args.throughput)
    except (SpecError, ValueError) as err:
        return _error(err, 2)
    try:
        local = local_target(spec.slurm, args.calibration_dir, args.calibration)
        cluster = slurm_target(spec.slurm) if args.dry_run or args.launcher == "slurm" else None
    except CalibrationError as err:
        return _error(err, 2)
    try:  # a plugin's task and method, tried once: a bad one fails here, before any directory
        check_plugin_runs(runs)
    except PluginError as err:
        return _error(err, 2)
    if args.dry_run:
        return _dry_run(runs, args, local, cluster, overrides)
    try:  # a device that is not here: refused before a run directory is made or a run started
        _check_devices(spec, runs, args)
    except DeviceError as err:
        return _error(err, 2)
    if args.stage == "eval":
        return _evaluate(spec, runs, args)
    if args.launcher != "slurm" and (refused := _cost_guard(runs, args, local, overrides)):
        return refused
    try:  # refuse every mismatching directory before spending hours on the first runs
        _prepare_run_dirs(runs, args)
    except ConfigMismatchError as err:
        return _error(err, 3)
    if args.launcher == "slurm":
        return launch(runs, spec, args)
    code = _train(spec, runs, args)
    return _evaluate(spec, runs, args) if code == 0 and args.stage == "all" else code


def _error(err: Exception, code: int) -> int:
    print(f"error: {err}", file=sys.stderr)
    return code


def _dry_run(runs: list[RunConfig], args: argparse.Namespace, local: Target, cluster: Target | None,
             overrides: dict[str, float]) -> int:
    """Each run's directory and state on stdout, the estimate for the launcher's target (and the
    other one) on stderr; nothing is created."""
    states = {cfg.run_id: run_state(cfg, cfg.run_dir(args.results_root)) for cfg in runs}
    for cfg in runs:
        print(f"{cfg.run_id}\t{cfg.run_dir(args.results_root)}\t{states[cfg.run_id]}")
    primary, other = (cluster, local) if args.launcher == "slurm" else (local, cluster)
    print(format_estimates(runs, primary, other, overrides, states), file=sys.stderr)
    return 0


def _check_devices(spec: Spec, runs: list[RunConfig], args: argparse.Namespace) -> None:
    """Raises DeviceError for a train or eval device this machine lacks (SLURM jobs check on their node)."""
    if args.stage != "eval" and args.launcher != "slurm":
        for cfg in runs:
            if not RunDir(cfg.run_dir(args.results_root)).is_done:
                resolve_device(cfg.train.device, "train.device")
    if args.stage == "eval" or (args.stage == "all" and args.launcher != "slurm"):
        resolve_device(spec.eval.device, "eval.device")


def _cost_guard(runs: list[RunConfig], args: argparse.Namespace, local: Target,
                overrides: dict[str, float]) -> int | None:
    """The local estimate, printed; EXIT_COST when it is over --max-hours without --yes, else None.
    Runs before any directory is made."""
    states = {cfg.run_id: run_state(cfg, cfg.run_dir(args.results_root)) for cfg in runs}
    here = estimate(runs, local, overrides, states=states)
    print(format_block(here), file=sys.stderr)
    refusal = guard(here, args.max_hours, args.yes, str(args.spec))
    if refusal:
        print(refusal, file=sys.stderr)
        return EXIT_COST
    if here.total_wall_h > args.max_hours:
        print(f"cost: over --max-hours {args.max_hours:g}; starting anyway (--yes)", file=sys.stderr)
    return None


def _prepare_run_dirs(runs: list[RunConfig], args: argparse.Namespace) -> None:
    """Raises ConfigMismatchError for an existing run directory of another config, unless
    --archive-stale moves it aside."""
    for cfg in runs:
        run_dir = cfg.run_dir(args.results_root)
        if not run_dir.exists():
            continue
        try:
            prepare_run_dir(cfg, run_dir)
        except ConfigMismatchError:
            if not args.archive_stale:
                raise
            stale = RunDir(run_dir).archived(time.strftime("%Y%m%d-%H%M%S"))
            run_dir.rename(stale)
            print(f"{cfg.run_id}: config changed, old run moved to {stale}", file=sys.stderr)


def _train(spec: Spec, runs: list[RunConfig], args: argparse.Namespace) -> int:
    """Train the runs here, one after another: 0, 4 (another trainer holds a run) or 130 (Ctrl-C)."""
    for i, cfg in enumerate(runs, 1):
        run_dir = cfg.run_dir(args.results_root)
        if RunDir(run_dir).is_done:
            print(f"[{i}/{len(runs)}] {cfg.run_id}: done, skipped", file=sys.stderr)
            continue
        print(f"[{i}/{len(runs)}] {cfg.run_id} -> {run_dir}", file=sys.stderr)
        try:  # one trainer per run dir: a second process would duplicate every log row
            with run_lock(run_dir):
                train_run(cfg, run_dir, progress=not args.no_progress, logging=spec.logging)
        except RunLockedError as err:
            return _error(err, 4)
        except KeyboardInterrupt as err:  # a traceback would bury the one thing to know: what next
            if not isinstance(err, RunInterrupted):  # before the run's loop started
                step = resume_step(run_dir, cfg)
                err = RunInterrupted(cfg.run_id, step, step)
            print(err, file=sys.stderr)
            return EXIT_INTERRUPTED
    return 0


def _evaluate(spec: Spec, runs: list[RunConfig], args: argparse.Namespace) -> int:
    try:
        evaluate_spec(spec, runs, args.results_root, skip_existing=args.skip_evaluated)
    except KeyboardInterrupt:
        print(INTERRUPTED, file=sys.stderr)
        return EXIT_INTERRUPTED
    except DeviceError as err:
        return _error(err, 2)
    except EvalError as err:
        return _error(err, EXIT_EVAL)
    return 0


# The command: a damaged file or a refused write ends it with one line (m3l.files.command).
main = command(_main)


if __name__ == "__main__":
    sys.exit(main())
