"""Launchers: train a spec's runs here (``local``) or as a SLURM job array through submitit.

Nothing here schedules anything itself: SLURM does, via submitit (``--launcher slurm``) or via
Snakemake's SLURM executor plugin (``profiles/slurm``). What this module adds is what makes those
engines safe for hours-long RL runs:

* **Deterministic run directories.** A job is bound to ``RunConfig.run_dir`` and the training
  function resumes from the newest valid checkpoint there, so a requeued, preempted or
  double-spawned job (docs/pitfalls.md#double-spawned-jobs) continues instead of restarting.
* **One trainer per run directory.** :func:`m3l.runs.lock.run_lock` takes an exclusive ``flock`` on
  ``<run_dir>/.train.lock``; a second process for the same run waits briefly and then fails
  instead of appending a second copy of every log row.
* **Checkpoint on signal.** submitit sends ``USR2`` ``signal_delay_s`` seconds before the time
  limit (and on preemption). Its own handler would requeue at once, throwing away everything since
  the last periodic checkpoint; :class:`TrainJob` (with :mod:`m3l.runs.preemption`) defers the signal to the next point at which the
  learning state is complete (between an update and the next rollout), saves a checkpoint there,
  and only then lets submitit call :meth:`TrainJob.checkpoint` and requeue. If that point does not
  come within the grace period (``signal_delay_s`` minus a margin), it requeues without one: the
  periodic checkpoints are atomic, so the newest one is always a valid place to resume.
* ``scontrol requeue`` and node failures kill the job (SIGTERM, then SIGKILL): SLURM requeues it
  itself and submitit re-runs the pickled call, which resumes from the newest checkpoint.

Integration points for ``m3l.run``: :func:`add_launcher_arguments` and :func:`launch`.
"""

from __future__ import annotations

import argparse
import math
import os
import shutil
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from m3l import plugins
from m3l.files import fault_exit
from m3l.runs import cost
from m3l.runs.lock import run_lock, slurm_job_id
from m3l.runs.preemption import StopRequest
from m3l.runs.rundir import RunDir
from m3l.runs.state import run_state
from m3l.runs.train import TrainingInterrupted, train_run
from m3l.spec.schema import LoggingConfig, RunConfig, SlurmConfig, Spec, cpus_for


def parse_extra_flags(flags: Sequence[str]) -> dict[str, Any]:
    """``["--qos=high", "--exclusive", "--gres gpu:a100:1"]`` -> submitit additional_parameters."""
    out: dict[str, Any] = {}
    for flag in flags:
        if not flag.startswith("--"):
            raise ValueError(f"slurm.extra: {flag!r} is not a long sbatch flag (--name[=value])")
        body = flag[2:]
        key, sep, value = body.partition("=")
        if not sep:
            key, sep, value = body.partition(" ")
        out[key.strip()] = value.strip() if sep else True
    return out


def job_env(slurm: SlurmConfig) -> dict[str, str]:
    """Environment of a training job: headless EGL, and the first visible GPU for rendering.

    MUJOCO_EGL_DEVICE_ID indexes the devices the job can see; with SLURM's device cgroup (or
    CUDA_VISIBLE_DEVICES) a one-GPU job sees its GPU as 0. Anything in ``slurm.env`` wins.
    """
    env = {"MUJOCO_GL": "egl"}
    if slurm.gpus:
        env["MUJOCO_EGL_DEVICE_ID"] = "0"
    env.update(slurm.env)
    return env


def submitit_parameters(cfg: RunConfig, slurm: SlurmConfig, job_name: str) -> dict[str, Any]:
    """``AutoExecutor.update_parameters`` keywords (slurm_ prefixed) for one run."""
    params: dict[str, Any] = {
        "slurm_job_name": job_name,
        "slurm_time": slurm.time_min,
        "slurm_cpus_per_task": cpus_for(cfg, slurm),
        "slurm_mem": f"{round(slurm.mem_gb * 1024)}M",
        "slurm_signal_delay_s": slurm.signal_delay_s,
        "slurm_array_parallelism": slurm.array_parallelism,
        "slurm_ntasks_per_node": 1,
        "slurm_nodes": 1,
    }
    if slurm.gpus:
        params["slurm_gpus_per_node"] = slurm.gpus
    for key in ("partition", "account", "qos"):
        if getattr(slurm, key):
            params[f"slurm_{key}"] = getattr(slurm, key)
    setup = [f"export {k}={_shell_quote(v)}" for k, v in job_env(slurm).items()] + list(slurm.setup)
    params["slurm_setup"] = setup
    extra = parse_extra_flags(slurm.extra)
    if extra:
        params["slurm_additional_parameters"] = extra
    return params


def _shell_quote(value: str) -> str:
    import shlex

    return shlex.quote(value)


class TrainJob:
    """The callable submitit pickles for one run. Idempotent: every call resumes or skips.

    A requeued job (timeout, preemption, ``scontrol requeue``, node failure) re-runs this same
    call; ``train_run`` finds ``done.json`` (then returns at once) or the newest valid checkpoint.
    ``checkpoint()`` is submitit's hook: it returns the same call, since the state lives on disk.
    """

    def __init__(self, grace_s: float = 60.0, lock_wait_s: float = 120.0) -> None:
        self.grace_s = grace_s
        self.lock_wait_s = lock_wait_s

    def __call__(self, cfg_dict: dict[str, Any], run_dir: str, logging: dict[str, Any] | None = None,
                 plugin_records: list[dict[str, str]] | None = None) -> dict[str, Any]:
        """Train (or resume) the run. A damaged file or a refused write ends the job as it ends
        ``python -m m3l.run``: one ``error:`` line in the job's log (the file, the fault, the fix)
        and that command's exit code as the job's, rather than submitit's traceback."""
        try:
            return self._train(cfg_dict, run_dir, logging, plugin_records)
        except (OSError, ValueError) as err:
            code = fault_exit(err)
            if code is None:
                raise
            raise SystemExit(code) from None  # not an Exception: submitit records no result

    def _train(self, cfg_dict: dict[str, Any], run_dir: str, logging: dict[str, Any] | None,
               plugin_records: list[dict[str, str]] | None) -> dict[str, Any]:
        plugins.ensure(plugin_records or [])  # first: the run's tasks and methods are a plugin's
        cfg = RunConfig.model_validate(cfg_dict)
        sinks = LoggingConfig.model_validate(logging) if logging is not None else None
        print(f"m3l: {cfg.run_id} -> {run_dir} (job {slurm_job_id()}, "
              f"restart {os.environ.get('SLURM_RESTART_COUNT', '0')})", file=sys.stderr, flush=True)
        # The lock wait covers a double spawn whose twin is still shutting down.
        with run_lock(run_dir, wait_s=self.lock_wait_s):
            stop = StopRequest(self.grace_s)
            stop.install()
            try:
                return train_run(cfg, run_dir, progress=False, stop=stop.requested, logging=sinks)
            except TrainingInterrupted as err:  # raised after its checkpoint at the safe point
                print(f"m3l: {err}; requeuing", file=sys.stderr, flush=True)
                stop.hand_over()  # checkpoint saved: requeue now
                raise  # not reached
            except Exception:
                if stop.requested():  # e.g. an env worker killed by the same signal
                    stop.hand_over()
                raise
            finally:
                stop.uninstall()

    def checkpoint(self, *args: Any, **kwargs: Any) -> Any:
        import submitit

        return submitit.helpers.DelayedSubmission(self, *args, **kwargs)


# --- the launchers ------------------------------------------------------------------------------------

def add_launcher_arguments(parser: argparse.ArgumentParser) -> None:
    """The ``--launcher`` options of ``python -m m3l.run``."""
    group = parser.add_argument_group("launcher")
    group.add_argument("--launcher", choices=("local", "slurm"), default="local",
                       help="local: train here, one run after another; slurm: one SLURM job per "
                            "run (a job array per resource shape) through submitit")
    group.add_argument("--slurm-logs", type=Path, default=None,
                       help="submitit folder (default: RESULTS_ROOT/EXPERIMENT/slurm)")
    group.add_argument("--wait", action="store_true",
                       help="with --launcher slurm: wait for the jobs and report each run")


def allocation_checks(runs: list[RunConfig], slurm: SlurmConfig, results_root: str | Path) -> list[str]:
    """The estimate for the allocations about to be submitted (``slurm.calibration``'s figures or
    the built-ins, named), and warnings where it says that the ``slurm:`` block will not hold:
    more time-outs per run than ``max_requeues`` lets submitit requeue (the run is abandoned
    part-way), or one iteration longer than ``signal_delay_s`` (the time-limit signal then finds
    no safe point to checkpoint, and the iterations since the last periodic checkpoint are redone)."""
    states = {cfg.run_id: run_state(cfg, cfg.run_dir(results_root)) for cfg in runs}
    try:
        target = cost.slurm_target(slurm)
    except ValueError as err:  # an unreadable calibration file: submit anyway, say why no estimate
        return [f"cost: no estimate: {err}"]
    est = cost.estimate(runs, target, states=states)
    lines = cost.format_block(est).splitlines()
    grace = max(10.0, slurm.signal_delay_s - 30.0)
    for c in est.todo:
        allocations = math.ceil(c.wall_h * 60 / slurm.time_min)
        if allocations - 1 > slurm.max_requeues:
            lines.append(f"warning: {c.run_id} needs ~{allocations} allocations of slurm.time_min={slurm.time_min} "
                         f"but slurm.max_requeues={slurm.max_requeues} lets it be requeued only that often: "
                         "raise slurm.time_min or slurm.max_requeues")
            break
    slow = max(est.todo, key=lambda c: c.iteration_s, default=None)
    if slow is not None and slow.iteration_s > grace:
        lines.append(f"warning: one iteration of {slow.run_id} takes ~{slow.iteration_s:,.0f} s, more than the "
                     f"{grace:.0f} s that slurm.signal_delay_s={slurm.signal_delay_s} leaves to reach a checkpoint "
                     "after the time-limit signal: raise slurm.signal_delay_s, or lower train.checkpoint_every "
                     "to lose less when the job is requeued from its last periodic checkpoint")
    return lines


def slurm_log_folder(spec: Spec, args: argparse.Namespace) -> Path:
    root = args.slurm_logs or Path(args.results_root) / spec.experiment / "slurm"
    return Path(root).absolute()


def launch(runs: list[RunConfig], spec: Spec, args: argparse.Namespace,
           slurm: SlurmConfig | None = None) -> int:
    """Submit ``runs`` (already filtered and checked against their run dirs) as SLURM jobs.

    Resources come from ``slurm`` or else the spec's ``slurm:`` block. Finished runs are not
    submitted. Runs with equal resources go into one job array. Returns a process exit code: 0,
    or 1 when ``--wait`` saw a run fail.
    """
    import submitit


    slurm = slurm or spec.slurm
    sinks = spec.logging.model_dump(mode="json")  # the logging: block travels with each job
    if shutil.which("sbatch") is None:
        print("error: --launcher slurm needs SLURM's sbatch on PATH (run on the cluster's login node)",
              file=sys.stderr)
        return 2
    todo = [cfg for cfg in runs if not RunDir(cfg.run_dir(args.results_root)).is_done]
    for cfg in runs:
        if cfg not in todo:
            print(f"{cfg.run_id}: done, not submitted", file=sys.stderr)
    if not todo:
        return 0
    for line in allocation_checks(todo, slurm, args.results_root):
        print(line, file=sys.stderr)
    folder = slurm_log_folder(spec, args)
    groups: dict[tuple, list[RunConfig]] = {}
    for cfg in todo:
        params = submitit_parameters(cfg, slurm, f"m3l-{spec.experiment}")
        groups.setdefault(_freeze(params), []).append(cfg)
    grace = max(10.0, slurm.signal_delay_s - 30.0)  # leave submitit time to requeue
    submitted: list[tuple[RunConfig, Any]] = []
    for frozen, cfgs in groups.items():
        executor = submitit.AutoExecutor(folder=folder / "%j", cluster="slurm",
                                         slurm_max_num_timeout=slurm.max_requeues)
        executor.update_parameters(**_thaw(frozen))
        with executor.batch():
            jobs = [executor.submit(TrainJob(grace_s=grace), cfg.to_dict(),
                                    str(cfg.run_dir(args.results_root).absolute()), sinks,
                                    [p.to_dict() for p in plugins.loaded(cfg.plugins)]) for cfg in cfgs]
        submitted += list(zip(cfgs, jobs, strict=True))
    for cfg, job in submitted:
        print(f"{cfg.run_id}\tjob {job.job_id}\t{cfg.run_dir(args.results_root)}")
    print(f"submitted {len(submitted)} run(s); logs in {folder}", file=sys.stderr)
    if not args.wait:
        return 0
    return wait_for(submitted)


_TERMINAL = {"BOOT_FAIL", "CANCELLED", "COMPLETED", "DEADLINE", "FAILED", "NODE_FAIL",
             "OUT_OF_MEMORY", "PREEMPTED", "TIMEOUT", "SPECIAL_EXIT"}


def squeue_states(job_ids: Sequence[str]) -> dict[str, str] | None:
    """{job id: state} from squeue (None if squeue fails); finished jobs stay MinJobAge seconds.

    squeue rather than submitit's sacct watcher: sacct needs slurmdbd, which small clusters (and
    the test cluster) lack, and submitit's watcher then cannot tell a dead job from a running one.
    """
    import subprocess

    if not job_ids:
        return {}
    try:
        out = subprocess.run(["squeue", "-h", "--states=all", "-o", "%i|%T", "-j", ",".join(job_ids)],
                             capture_output=True, text=True, timeout=60, check=False)
    except (OSError, subprocess.TimeoutExpired):
        return None
    if out.returncode != 0 and "Invalid job id" not in out.stderr:
        return None
    states = {}
    for line in out.stdout.splitlines():
        job_id, _, state = line.strip().partition("|")
        if job_id:
            states[job_id] = state.split()[0] if state else ""
    return states


def wait_for(submitted: list[tuple[RunConfig, Any]], poll_s: float = 5.0, grace_s: float = 60.0) -> int:
    """Block until every job has ended; print each run's outcome; 1 if any failed.

    A job has ended when submitit's result file exists (success or a Python error), when SLURM
    reports it failed and its log ends with an ``error:`` line (a damaged file or a refused write:
    that line is the outcome), or when SLURM reports it finished, or no longer knows it, for
    ``grace_s`` without a result (killed: OOM, node failure, cancelled). A requeued job keeps its id and is PENDING meanwhile, so waiting goes on.
    """
    pending = {job.job_id: (cfg, job) for cfg, job in submitted}
    gone_since: dict[str, float] = {}
    failed = 0
    while pending:
        states = squeue_states(list(pending))  # None: squeue failed, judge by result files only
        for job_id, (cfg, job) in list(pending.items()):
            if job.paths.result_pickle.exists():
                del pending[job_id]
                try:
                    summary = job.result()
                    print(f"{cfg.run_id}: finished at {summary.get('env_steps')} env steps (job {job_id})",
                          file=sys.stderr)
                except Exception as err:  # noqa: BLE001 (report every run, then fail)
                    failed += 1
                    print(f"{cfg.run_id}: FAILED in job {job_id}: {type(err).__name__}: {err}", file=sys.stderr)
                continue
            if states is None:
                continue
            state = states.get(job_id)
            if state is None or state in _TERMINAL:
                first = gone_since.setdefault(job_id, time.monotonic())
                said = job_error(job.paths.stderr) if state == "FAILED" else None
                if said or time.monotonic() - first > grace_s:
                    del pending[job_id]
                    failed += 1
                    print(f"{cfg.run_id}: FAILED: job {job_id} ended ({state or 'unknown to squeue'}) "
                          + (f"with {said}" if said else f"without a result; see {job.paths.stderr}"),
                          file=sys.stderr)
            else:
                gone_since.pop(job_id, None)
        if pending:
            time.sleep(poll_s)
    return 1 if failed else 0


def job_error(log: str | os.PathLike[str]) -> str | None:
    """The ``error:`` line a job ended with (:meth:`TrainJob.__call__`), if its log has one: such
    a job leaves no result file, and waiting out the grace period would tell nothing more."""
    try:
        lines = Path(log).read_text(errors="replace").splitlines()
    except OSError:
        return None
    return next((line for line in reversed(lines) if line.startswith("error: ")), None)


def _freeze(params: dict[str, Any]) -> tuple:
    return tuple(sorted((k, tuple(v) if isinstance(v, list) else
                         tuple(sorted(v.items())) if isinstance(v, dict) else v) for k, v in params.items()))


def _thaw(frozen: tuple) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for key, value in frozen:
        if key == "slurm_additional_parameters":
            out[key] = dict(value)
        elif key == "slurm_setup":
            out[key] = list(value)
        else:
            out[key] = value
    return out
