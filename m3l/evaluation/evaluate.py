"""Post-training evaluation: the paper's protocol (section 6.2), one row per episode.

    python -m m3l.run SPEC --stage eval [--run task/method/seedK]   (the documented command)
    python -m m3l.evaluate SPEC [--run ...]                          (the same, standalone)
    python -m m3l.evaluate SPEC --video N [--run ...]                (MP4s instead, see below)

For every run of the spec: the last ``eval.checkpoints`` checkpoints (paper: 4, spaced 1e5 env
steps) x ``eval.episodes`` episodes (paper: 25) in every condition of ``eval.conditions`` (the
task's test condition, the generalization setting of Fig. 5, and its train condition), with
deterministic actions unless ``eval.deterministic`` is false (the paper does not say; the
choice is recorded in every row and in the provenance record).

Episodes are seeded by (eval.seed, run seed, condition, episode index) only, so every method and
every checkpoint of a seed faces the very same initial states (common random numbers): method
differences are not confounded with easier draws. Rewards are the env's raw rewards: the
evaluation env has no VecNormalize, as in the release's EvalCallback.

Outputs, written atomically into the run directory:

* ``eval.csv``: task, method, seed, checkpoint_step, condition, episode, return, success, length,
  plus frame_stack, deterministic and episode_seed;
* ``eval.json``: provenance: git commit and dirty flag, package versions, the spec hash, the
  run's resolved-config hash, the evaluation settings and the sha256 of every checkpoint used;
  and ``look``, one entry per checkpoint and condition: does the policy look at all
  (:mod:`m3l.evaluation.look`: feature and action spread across states, the critic's explained
  variance, a linear probe of the task's true state, the open-loop verdict).

``--video N`` records instead of evaluating: the first N episodes of every evaluated checkpoint
and condition as MP4 (:mod:`m3l.evaluation.video`: camera view beside the tactile maps, return and success in
the caption) into ``videos/step_<N>/<condition>_ep<k>.mp4``, and ``videos/index.csv`` last.

Exit status, as from ``python -m m3l.run SPEC --stage eval``: 0 done; 2 the spec or the command
is wrong (no such spec, unknown ``--run``, an ``eval.device`` this machine lacks); 4 a run cannot
be evaluated (not trained, unfinished, or a checkpoint that is corrupt, of the legacy format or
from another config: the message says which; a damaged file it reads); 6 a write was refused
(disk full, permission denied: the path, the free space and the fix); 130 interrupted (Ctrl-C).
"""

from __future__ import annotations

import argparse
import csv
import datetime
import hashlib
import importlib.metadata
import io
import platform
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

import m3l
from m3l.atomic import atomic_write_json, atomic_write_text
from m3l.catalog import get_task
from m3l.evaluation import video
from m3l.evaluation.look import LOOK_FIELDS, finite, is_open_loop
from m3l.evaluation.protocol import EVAL_PRECISION, EvalError, Played, Protocol
from m3l.files import DamagedFileError, command, read_json
from m3l.runs.checkpoint import EXIT_UNUSABLE
from m3l.runs.device import DeviceError, resolve_device
from m3l.runs.rundir import RunDir
from m3l.spec.load import add_spec_arguments, load_spec, select
from m3l.spec.schema import EvalConfig, RunConfig, Spec, SpecError, config_hash

EVAL_FILE, PROVENANCE_FILE = RunDir.EVAL_CSV, RunDir.EVAL_JSON
COLUMNS = ["task", "method", "seed", "checkpoint_step", "condition", "episode", "return", "success",
           "length", "frame_stack", "deterministic", "episode_seed"]
PACKAGES = ("m3l", "torch", "numpy", "mujoco", "gymnasium", "stable-baselines3", "robosuite",
            "gymnasium-robotics", "pandas", "pydantic")


EXIT_EVAL = EXIT_UNUSABLE  # one code for an unusable run or checkpoint, from every command
EXIT_INTERRUPTED = 130  # 128 + SIGINT, what a shell reports for a command ended by Ctrl-C
INTERRUPTED = ("interrupted during evaluation; no partial eval.csv or eval.json is left (each is written "
               "whole when its run is done): rerun the same command, with --skip-evaluated to skip the "
               "runs already evaluated")


# --- pieces -----------------------------------------------------------------------------------------

def sha256_file(path: str | Path) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            digest.update(chunk)
    return digest.hexdigest()


def git_state(cwd: str | Path | None = None) -> dict[str, Any]:
    """Commit and dirty flag (tracked files only) of the repository holding the m3l package."""
    where = Path(cwd) if cwd else Path(m3l.__file__).resolve().parents[1]

    def git(*args: str) -> str | None:
        try:
            return subprocess.run(["git", "-C", str(where), *args], capture_output=True, text=True,
                                  check=True, timeout=30).stdout
        except (OSError, subprocess.SubprocessError):
            return None

    commit = git("rev-parse", "HEAD")
    # Porcelain lines are "XY path": stripping the whole output would eat the first line's X.
    status = git("status", "--porcelain", "--untracked-files=no")
    changed = [line[3:] for line in status.splitlines() if line.strip()] if status else []
    return {"commit": commit.strip() if commit else None,
            "dirty": None if status is None else bool(changed), "dirty_files": changed[:50] or None}


def package_versions() -> dict[str, str | None]:
    out: dict[str, str | None] = {"python": platform.python_version()}
    for name in PACKAGES:
        try:
            out[name] = importlib.metadata.version(name)
        except importlib.metadata.PackageNotFoundError:
            out[name] = None
    return out


def spec_hash(spec: Spec) -> str:
    return config_hash(spec.model_dump(mode="json"))


# --- one run ----------------------------------------------------------------------------------------

def eval_row(cfg: RunConfig, eval_cfg: EvalConfig, played: Played) -> dict[str, Any]:
    """One row of eval.csv (:data:`COLUMNS`)."""
    return {"task": cfg.task, "method": cfg.method, "seed": cfg.seed, "checkpoint_step": played.step,
            "condition": played.condition, "episode": played.index, "return": played.episode.total,
            "success": played.episode.success, "length": played.episode.length,
            "frame_stack": cfg.train.frame_stack, "deterministic": eval_cfg.deterministic,
            "episode_seed": played.seed}


def csv_text(columns: list[str], rows: list[dict[str, Any]]) -> str:
    buffer = io.StringIO()
    writer = csv.DictWriter(buffer, columns, lineterminator="\n")
    writer.writeheader()
    writer.writerows(rows)
    return buffer.getvalue()


def look_entry(played: Played) -> dict[str, Any]:
    """One entry of eval.json's ``look`` list: where it was measured, its numbers (NaN as null)
    and the open-loop verdict (m3l.evaluation.look)."""
    numbers = {k: finite(played.look[k]) if k != "states" else played.look[k] for k in LOOK_FIELDS}
    return {"checkpoint_step": played.step, "condition": played.condition, **numbers,
            "open_loop": is_open_loop(played.look["action_spread"])}


def evaluate_run(cfg: RunConfig, run_dir: str | Path, eval_cfg: EvalConfig | None = None, *,
                 spec_digest: str | None = None, log: Any = None, look: bool = True) -> Path:
    """Evaluate one run into ``run_dir/eval.csv`` (+ ``eval.json``, with the look diagnostics of
    every checkpoint and condition unless ``look`` is false: benchmarks only); returns the csv path."""
    eval_cfg, log = eval_cfg or EvalConfig(), log or sys.stderr  # stderr as it is now (capture, redirect)
    run_dir = RunDir(run_dir)
    protocol = Protocol(cfg, run_dir, eval_cfg, log)
    started = time.time()
    rows: list[dict[str, Any]] = []
    looks: list[dict[str, Any]] = []
    with protocol:
        seconds = 0.0
        for played in protocol.play(eval_cfg.episodes, look=look):
            rows.append(eval_row(cfg, eval_cfg, played))
            seconds += played.seconds
            if played.index == eval_cfg.episodes - 1:  # the last episode of a checkpoint and condition
                recent = rows[-eval_cfg.episodes:]
                seen = ""
                if played.look is not None:
                    looks.append(look_entry(played))
                    seen = (f"; looks: features {played.look['feature_spread']:.2g}, action "
                            f"{played.look['action_spread']:.2g}, value EV {played.look['value_ev']:.2g}, "
                            f"probe R^2 {played.look['probe_r2']:.2g}")
                print(f"{cfg.run_id} step {played.step} {played.condition}: success "
                      f"{np.mean([r['success'] for r in recent]):.2f}, return "
                      f"{np.mean([r['return'] for r in recent]):.3g} ({seconds:.1f}s){seen}", file=log)
                seconds = 0.0
    used = [{"file": str(path.relative_to(run_dir.path)), "step": RunDir.step_of(path), "sha256": sha256_file(path)}
            for path in protocol.checkpoints]
    provenance = {
        "run_id": cfg.run_id, "task": cfg.task, "method": cfg.method, "seed": cfg.seed,
        "experiment": cfg.experiment, "config_hash": cfg.config_hash(), "spec_hash": spec_digest,
        "eval": eval_cfg.model_dump(mode="json"), "eval_hash": eval_cfg.config_hash(),
        # The checkpoints were trained at this precision; the evaluation forward always runs fp32.
        "train_precision": {"amp": cfg.train.amp}, "eval_precision": EVAL_PRECISION,
        "device": protocol.device, "checkpoints": used, "n_rows": len(rows),
        **({"look": looks} if look else {}), "git": git_state(), "packages": package_versions(),
        "host": platform.node(), "seconds": round(time.time() - started, 2),
        "finished_at": datetime.datetime.now(datetime.UTC).isoformat(),
    }
    atomic_write_text(run_dir.eval_csv, csv_text(COLUMNS, rows))
    atomic_write_json(run_dir.eval_json, provenance)
    return run_dir.eval_csv


# --- a spec -----------------------------------------------------------------------------------------

def evaluate_spec(spec: Spec, runs: list[RunConfig], results_root: str | Path = "results",
                  skip_existing: bool = False) -> list[Path]:
    """Evaluate ``runs`` (of ``spec``) one after another; every failure is collected and
    reported together at the end so that one missing run does not hide the others."""
    eval_cfg, digest, written, errors = spec.eval, spec_hash(spec), [], []
    resolve_device(eval_cfg.device, "eval.device")  # once, before any run is started
    for i, cfg in enumerate(runs, 1):
        run_dir = cfg.run_dir(results_root)
        if skip_existing and _up_to_date(run_dir, cfg, eval_cfg):
            print(f"[{i}/{len(runs)}] {cfg.run_id}: evaluated, skipped", file=sys.stderr)
            continue
        print(f"[{i}/{len(runs)}] evaluating {cfg.run_id}", file=sys.stderr)
        try:
            written.append(evaluate_run(cfg, run_dir, eval_cfg, spec_digest=digest))
        except EvalError as err:
            errors.append(str(err))
    if errors:
        raise EvalError("; ".join(errors))
    return written


def _up_to_date(run_dir: Path, cfg: RunConfig, eval_cfg: EvalConfig) -> bool:
    run = RunDir(run_dir)
    prov = run.eval_json
    if not (prov.exists() and run.eval_csv.exists()):
        return False
    try:
        data = read_json(prov, "it is rewritten by this evaluation")
    except DamagedFileError as err:  # provenance of a whole, atomically written file: redo it
        print(f"warning: {err}", file=sys.stderr)
        return False
    return data.get("config_hash") == cfg.config_hash() and data.get("eval_hash") == eval_cfg.config_hash()


# --- videos -------------------------------------------------------------------------------------------

def record_run_videos(cfg: RunConfig, run_dir: str | Path, eval_cfg: EvalConfig, episodes: int,
                      log: Any = None) -> Path:
    """MP4s of the first ``episodes`` evaluation episodes of each evaluated checkpoint and
    condition of one run (:mod:`m3l.evaluation.video`); returns ``videos/index.csv``, written last.

    The videos walk eval.csv's grid with its seeds and its episode loop: with deterministic actions
    video k shows the very episode that eval.csv's row k counts, with the same return and success.
    """
    if episodes < 1:
        raise ValueError(f"videos need at least one episode, got {episodes}")
    run_dir, log = RunDir(run_dir), log or sys.stderr
    n_sensors = get_task(cfg.task).num_tactile
    rows: list[dict[str, Any]] = []
    with Protocol(cfg, run_dir, eval_cfg, log) as protocol:
        for played in protocol.play(episodes, frames=True):
            step, condition, k, ep = played.step, played.condition, played.index, played.episode
            title = f"{cfg.run_id}  step {step}  {condition} #{k}"
            file = video.write_mp4(run_dir.video(step, condition, k),
                                   video.episode_frames(ep, n_sensors, title))
            rows.append({"checkpoint_step": step, "condition": condition, "episode": k,
                         "episode_seed": played.seed, "return": ep.total, "success": ep.success,
                         "length": ep.length, "frames": len(ep.images), "file": str(file.relative_to(run_dir.path))})
            print(f"{cfg.run_id} step {step} {condition} #{k}: return {ep.total:.4g}, "
                  f"success {ep.success} -> {file}", file=log)
    atomic_write_text(run_dir.video_index, csv_text(video.INDEX_COLUMNS, rows))
    return run_dir.video_index


def record_videos(spec: Spec, runs: list[RunConfig], results_root: str | Path, episodes: int) -> list[Path]:
    """:func:`record_run_videos` for each run; failures are collected, as in :func:`evaluate_spec`."""
    eval_cfg, written, errors = spec.eval, [], []
    resolve_device(eval_cfg.device, "eval.device")
    for i, cfg in enumerate(runs, 1):
        print(f"[{i}/{len(runs)}] videos of {cfg.run_id}", file=sys.stderr)
        try:
            written.append(record_run_videos(cfg, cfg.run_dir(results_root), eval_cfg, episodes))
        except EvalError as err:
            errors.append(str(err))
    if errors:
        raise EvalError("; ".join(errors))
    return written


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--skip-evaluated", action="store_true",
                        help="skip runs whose eval.json matches the current config and eval block")


def _main(argv: list[str] | None) -> int:
    parser = argparse.ArgumentParser(prog="python -m m3l.evaluate", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    add_spec_arguments(parser)
    parser.add_argument("--run", action="append", metavar="ID", help="task/method/seedK; repeatable")
    parser.add_argument("--results-root", type=Path, default=Path("results"),
                        help="where run directories live (default: results)")
    add_arguments(parser)
    parser.add_argument("--video", type=int, metavar="N", default=None,
                        help="instead of evaluating, record the first N evaluation episodes of every "
                             "checkpoint and condition as MP4 into RUN_DIR/videos/ (m3l.evaluation.video)")
    args = parser.parse_intermixed_args(argv)
    if args.video is not None and args.video < 1:
        parser.error("--video N needs N >= 1")
    try:
        if not args.spec.is_file():
            raise SpecError(f"spec file {args.spec} does not exist")
        spec = load_spec(args.spec, args.overrides)
        runs = select(spec.runs(), args.run)
        if args.video is not None:
            record_videos(spec, runs, args.results_root, args.video)
        else:
            evaluate_spec(spec, runs, args.results_root, args.skip_evaluated)
    except (SpecError, DeviceError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    except EvalError as err:
        print(f"error: {err}", file=sys.stderr)
        return EXIT_EVAL
    except KeyboardInterrupt:
        print(INTERRUPTED, file=sys.stderr)
        return EXIT_INTERRUPTED
    return 0


# The command: a damaged file or a refused write ends it with one line (m3l.files.command).
main = command(_main)


if __name__ == "__main__":
    sys.exit(main())
