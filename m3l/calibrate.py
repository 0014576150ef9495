"""``python -m m3l.calibrate SPEC``: measure, on this machine, every constant the cost estimate
uses for that spec, and write them to this machine's calibration file.

The estimate that ``m3l.run --dry-run``, the cost guard and ``m3l.runs.launch`` print is only as good
as its constants; built-in ones were measured on one reference VM or assumed (:mod:`m3l.runs.cost`).
This command measures, for the spec's runs (``--run`` to pick some, ``KEY=VALUE`` overrides as
in ``m3l.run``):

* ``env``: env steps/s of one env process, per task, observation type, pad resolution and
  episode length, with random actions and resets, as one training worker runs it;
* ``scaling``: the parallel efficiency of the spec's ``n_envs`` env processes on this machine's
  cores (``n_envs`` x the one-process rate against what the vectorised env delivers), and the time
  to build and reset them (part of a run's start-up);
* ``update``: samples/s of one minibatch update (``PPOMAE.train()`` on the run's real learner) at
  the spec's model size, batch, micro-batch, update mode and precision on ``--device``; on a
  CUDA device both fp32 and bf16, timed with CUDA events after synchronising, with the peak GPU
  memory of each;
* ``inference``: the rollout forward's latency at batch ``n_envs``;
* ``python_start``: a fresh interpreter importing the trainer (paid by every run's process).

Each constant is timed for about ``--seconds`` after a warm-up (at least one timed call, so an
update slower than the budget still counts), and stored with its spread (min-max over chunks or
calls) in ``CALIBRATION_DIR/<fingerprint>.json``, merged with what that file already holds. The
fingerprint (:mod:`m3l.runs.calibration`) names this machine; on a cluster, run this inside one
allocation of the node type the runs will use and point the spec's ``slurm.calibration`` at the
file it writes. The same measuring code serves ``benchmarks/`` (:mod:`m3l.runs.measure`).

The CUDA path has not been run in this project (no GPU machine was available to it): where no
GPU is visible, ``--device cuda`` is refused and the GPU constants stay marked as assumed.

Exit status: 0 written; 2 the spec, the command or the device is wrong (nothing is measured).
"""

from __future__ import annotations

import argparse
import statistics
import subprocess
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch as th

from m3l.envs.factory import make_env
from m3l.runs import calibration as cal_mod
from m3l.runs.calibration import Calibration, CalibrationError, Entry
from m3l.runs.device import DeviceError, resolve_device
from m3l.runs.measure import (
    PeakMemory,
    env_stepper,
    fill_buffer,
    learner_for,
    random_obs,
    rollout_forward_times,
    run_timed,
    stacked_spaces,
    time_updates,
    timer_for,
    vec_env_stepper,
)
from m3l.runs.train import make_training_env
from m3l.spec.load import add_spec_arguments, load_spec, select
from m3l.spec.schema import RunConfig, SpecError

DEFAULT_SECONDS = 5.0
KINDS = ("python_start", "env", "scaling", "update", "inference")


@dataclass
class Job:
    kind: str
    params: dict[str, Any]
    cfg: RunConfig | None
    amp: str | None = None

    @property
    def label(self) -> str:
        return cal_mod.label(self.kind, self.params)


def plan(runs: list[RunConfig], device: str, precisions: str, kinds: tuple[str, ...] = KINDS) -> list[Job]:
    """The distinct constants ``runs`` need on ``device`` (a constant shared by many runs is
    measured once). ``precisions``: ``spec`` (each run's ``train.amp``) or ``both`` (fp32 and bf16,
    the default on a GPU, so that a researcher sees what switching would give)."""
    jobs: dict[str, Job] = {}

    def add(kind: str, params: dict[str, Any], cfg: RunConfig | None, amp: str | None = None) -> None:
        if kind in kinds:
            jobs.setdefault(cal_mod.key_of(kind, params), Job(kind, params, cfg, amp))

    add("python_start", {}, None)
    for cfg in runs:
        add("env", cal_mod.env_params(cfg), cfg)
    for cfg in runs:
        add("scaling", cal_mod.scaling_params(cfg), cfg)
    for kind, params_of in (("update", cal_mod.update_params), ("inference", cal_mod.inference_params)):
        for cfg in runs:
            amps = [cfg.train.amp] if precisions == "spec" else ["none", "bf16"]
            for amp in amps:
                add(kind, params_of(cfg, device, amp), cfg, amp)
    order = {k: i for i, k in enumerate(KINDS)}
    return sorted(jobs.values(), key=lambda j: order[j.kind])


def _threads(cfg: RunConfig | None, default: int) -> None:
    th.set_num_threads(cfg.train.torch_threads if cfg is not None and cfg.train.torch_threads else default)


def measure_python_start(seconds: float) -> Entry:
    """A fresh interpreter importing the trainer and the command: every run's process pays it."""
    times = []
    start = time.perf_counter()
    while not times or time.perf_counter() - start < seconds:
        t0 = time.perf_counter()
        subprocess.run([sys.executable, "-c", "import m3l.run, m3l.runs.tracking"], check=True, capture_output=True)
        times.append(time.perf_counter() - t0)
    med, low, high, n = _summary(times)
    return _entry("python_start", {}, med, "s", low, high, n, sum(times))


def measure_env(cfg: RunConfig, seconds: float) -> Entry:
    t0 = time.perf_counter()
    env = make_env(cfg.task, cfg, seed=0)
    env.reset(seed=0)
    build = time.perf_counter() - t0
    try:
        rates = run_timed(env_stepper(env, seed=0), seconds=seconds)
    finally:
        env.close()
    return _entry("env", cal_mod.env_params(cfg), rates.rate, "steps/s", rates.low, rates.high,
                  len(rates.chunk_rates), rates.seconds, build_s=round(build, 3), steps=rates.units)


def measure_scaling(cfg: RunConfig, seconds: float, single: float) -> Entry:
    """``n_envs`` env processes as training builds them (``make_training_env``), stepped with random
    actions; the efficiency is what they deliver over ``n_envs`` x the one-process rate."""
    n = cfg.train.n_envs
    t0 = time.perf_counter()
    venv = make_training_env(cfg)
    venv.seed(0)
    venv.reset()
    build = time.perf_counter() - t0
    try:
        rates = run_timed(vec_env_stepper(venv, seed=0), seconds=seconds)
    finally:
        venv.close()
    ideal = n * single
    return _entry("scaling", cal_mod.scaling_params(cfg), rates.rate / ideal, "fraction", rates.low / ideal,
                  rates.high / ideal, len(rates.chunk_rates), rates.seconds, build_s=round(build, 3),
                  steps_per_s=round(rates.rate, 3), single_steps_per_s=round(single, 3),
                  cores=cal_mod.usable_cores())


def measure_update(cfg: RunConfig, device: th.device, amp: str, seconds: float) -> Entry:
    t0 = time.perf_counter()
    learner = learner_for(cfg, device, amp=amp)
    build = time.perf_counter() - t0
    fill_buffer(learner)
    with PeakMemory(device) as peak:
        times = time_updates({"u": learner}, device, seconds=seconds)["u"]
    batch = cfg.train.batch_size
    med, low, high, n = _summary(times.seconds)
    extra: dict[str, Any] = {"build_s": round(build, 3), "first_call_s": round(times.first_call_s, 3),
                             "s_per_update": round(med, 4), "timer": timer_for(device)().name,
                             "cpu_s_per_update": round(statistics.median(times.cpu_seconds), 4)}
    if peak.gb is not None:
        extra["peak_gpu_gb"] = round(peak.gb, 3)
    del learner
    if device.type == "cuda":
        th.cuda.empty_cache()
    return _entry("update", cal_mod.update_params(cfg, device.type, amp), batch / med, "samples/s",
                  batch / high, batch / low, n, sum(times.seconds), **extra)


def measure_inference(cfg: RunConfig, device: th.device, amp: str, seconds: float) -> Entry:
    learner = learner_for(cfg, device, amp=amp)
    obs = random_obs(stacked_spaces(cfg)[0], cfg.train.n_envs)
    times = rollout_forward_times({"p": learner.policy}, obs, device, seconds=seconds)["p"]["inference_mode"]
    med, low, high, n = _summary(times)
    return _entry("inference", cal_mod.inference_params(cfg, device.type, amp), med, "s/step", low, high, n,
                  sum(times), timer=timer_for(device)().name)


def _summary(values: list[float]) -> tuple[float, float, float, int]:
    return statistics.median(values), min(values), max(values), len(values)


def _entry(kind: str, params: dict[str, Any], value: float, unit: str, low: float, high: float, n: int,
           seconds: float, **extra: Any) -> Entry:
    return Entry(kind, params, float(value), unit, float(low), float(high), int(n), round(float(seconds), 3),
                 cal_mod.now_iso(), extra=extra)


def calibrate(runs: list[RunConfig], device: th.device, seconds: float, precisions: str,
              into: Calibration, spec_name: str = "", kinds: tuple[str, ...] = KINDS,
              say: Callable[[str], None] = lambda line: print(line, file=sys.stderr, flush=True)) -> list[Entry]:
    """Measure every constant of ``runs`` into ``into`` (saved after each one, so an interrupted
    calibration keeps what it measured), saying what it does as it goes."""
    jobs = plan(runs, device.type, precisions, kinds)
    default_threads = th.get_num_threads()
    say(f"calibrate: {len(jobs)} constant(s) for {spec_name or 'the spec'} on {cal_mod.describe(into.machine)}, "
        f"device {device}; about {seconds:g} s each after a warm-up (updates at least one call each), plus "
        "building envs and learners")
    singles: dict[str, float] = {}
    done: list[Entry] = []
    for i, job in enumerate(jobs, 1):
        say(f"[{i}/{len(jobs)}] {job.label} ...")
        _threads(job.cfg, default_threads)
        t0 = time.perf_counter()
        if job.kind == "python_start":
            entry = measure_python_start(seconds)
        elif job.kind == "env":
            entry = measure_env(job.cfg, seconds)
            singles[cal_mod.key_of("env", job.params)] = entry.value
        elif job.kind == "scaling":
            key = cal_mod.key_of("env", cal_mod.env_params(job.cfg))
            single = singles.get(key) or (into.entries[key].value if key in into.entries else None)
            if single is None:  # --only scaling without an env figure: measure that first
                single = measure_env(job.cfg, seconds).value
            entry = measure_scaling(job.cfg, seconds, single)
        elif job.kind == "update":
            entry = measure_update(job.cfg, device, job.amp, seconds)
        else:
            entry = measure_inference(job.cfg, device, job.amp, seconds)
        entry.spec = spec_name
        into.add(entry)
        into.save()
        done.append(entry)
        extra = "".join(f", {k} {v}" for k, v in entry.extra.items() if k in ("build_s", "peak_gpu_gb", "first_call_s"))
        say(f"[{i}/{len(jobs)}] {job.label} = {entry.spread()}{extra} ({time.perf_counter() - t0:.1f} s)")
    th.set_num_threads(default_threads)
    return done


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="python -m m3l.calibrate", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    add_spec_arguments(parser)
    parser.add_argument("--device", default=None,
                        help="where the update and the rollout forward are timed: cpu, cuda or cuda:N "
                             "(default: the spec's train.device on this machine; auto: CUDA when visible)")
    parser.add_argument("--seconds", type=float, default=DEFAULT_SECONDS,
                        help=f"timing budget per constant after its warm-up (default {DEFAULT_SECONDS:g})")
    parser.add_argument("--run", action="append", metavar="ID", help="only these runs' constants; repeatable")
    parser.add_argument("--precision", choices=("auto", "spec", "both"), default="auto",
                        help="updates and forwards at the spec's train.amp only, or at fp32 and bf16 "
                             "(auto: both on CUDA, the spec's on the CPU)")
    parser.add_argument("--only", default=",".join(KINDS),
                        help=f"comma-separated subset of {','.join(KINDS)} (default: all)")
    parser.add_argument("--calibration-dir", type=Path, default=cal_mod.DEFAULT_DIR,
                        help="where the file goes: DIR/<this machine's fingerprint>.json (default: calibration)")
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_intermixed_args(argv)
    kinds = tuple(k for k in args.only.split(",") if k)
    if unknown := [k for k in kinds if k not in KINDS]:
        print(f"error: --only: unknown {unknown}; choose from {list(KINDS)}", file=sys.stderr)
        return 2
    if args.seconds <= 0:
        print("error: --seconds must be positive", file=sys.stderr)
        return 2
    try:
        spec = load_spec(args.spec, args.overrides)
        runs = select(spec.runs(), args.run)
    except (SpecError, ValueError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    requested = args.device or runs[0].train.device
    try:
        device = resolve_device(requested, "--device" if args.device else "train.device")
    except DeviceError as err:
        print(f"error: {err}\nNothing was measured; without a CUDA calibration the GPU constants of the estimate "
              "stay the built-in ones, marked ASSUMED.", file=sys.stderr)
        return 2
    if device.type == "cuda":
        th.cuda.set_device(device)
    precisions = args.precision if args.precision != "auto" else ("both" if device.type == "cuda" else "spec")
    machine = cal_mod.this_machine()
    path = cal_mod.path_for(args.calibration_dir, machine)
    try:
        into = Calibration.load(path) if path.is_file() else Calibration(machine, path=path)
    except CalibrationError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    into.machine = machine  # same fingerprint; the recorded-only fields (host, MuJoCo) refreshed
    try:
        calibrate(runs, device, args.seconds, precisions, into, str(args.spec), kinds)
    except KeyboardInterrupt:
        print(f"interrupted; what was measured so far is in {path}", file=sys.stderr)
        return 130
    _say_written(path, into, args.spec, device)
    return 0


def _say_written(path: Path, into: Calibration, spec: Path, device: th.device) -> None:
    """Where the file went and how the estimate picks it up (stderr); its path on stdout."""
    print(f"calibrate: wrote {path} ({len(into.entries)} constant(s) for machine {into.fingerprint})", file=sys.stderr)
    print(f"calibrate: python -m m3l.run {spec} --dry-run uses it on this machine; for a SLURM "
          f"allocation of this node type set slurm.calibration: {path} in the spec "
          f"(or slurm.calibration={path} after the spec)", file=sys.stderr)
    if device.type != "cuda":
        print("calibrate: no CUDA device was used: GPU constants stay the built-in ones, marked ASSUMED",
              file=sys.stderr)
    print(path)


if __name__ == "__main__":
    sys.exit(main())
