"""What a spec costs before it is launched: runs, env steps, wall time, CPU- and GPU-hours.

The model of one run is PPO's alternation, with no overlap between its two phases:

    rollout  = total_steps / (n_envs * env_steps_per_s[env] * scaling[env, n_envs])
             + (total_steps / n_envs) * inference_s[network, device]   (one policy call per vector step)
    update   = total_steps * n_epochs / update_samples_per_s[network, batch, precision, device]
    start-up = python start + env processes built and reset + learner built   (once per process)
    wall     = rollout + update + start-up;   CPU-hours = wall * cpus;   GPU-hours = wall * gpus

An estimate is made for a **target**: this machine (its cores, its CUDA device if any: what
``m3l.run`` with the local launcher will use) or one SLURM allocation (the spec's ``slurm:``
block). Its constants come from a calibration file (:mod:`m3l.runs.calibration`, written by
``python -m m3l.calibrate``), where each one was measured for exactly the run it describes
(task, observation, pads; model size, batch, precision, device; ``n_envs`` on those cores).
For this machine the file of its own fingerprint is used when there is one; for a SLURM
allocation, the file that ``slurm.calibration`` names (measured on one node of that kind).
Every estimate names the file it used, or says that it falls back to the built-in constants of
:data:`THROUGHPUT`, which were measured on one reference VM on one day or are assumed (the GPU
update rate, the inference latencies, the multi-core scaling: no GPU or multi-core node was
available when they were written); assumed ones are printed as ASSUMED wherever they appear.
Without a calibration the update of another model size is the paper model's rate scaled by a
width^2 x depth proxy, and start-up is not counted. ``--throughput NAME=VALUE`` replaces a
built-in (and the calibrated figure it stands for).

What is left to pay depends on what is already on disk: each run directory's
:func:`m3l.runs.state.run_state` (todo, partial, done or stale) decides what an estimate counts.

:func:`guard` is the cost guard of ``m3l.run`` with the local launcher: a spec whose remaining
training on this machine would take longer than ``--max-hours`` (24 by default) is refused
before anything is made, unless ``--yes`` says it is meant; Snakemake's train jobs pass
``--yes`` (their scheduler has already decided where they run), and submitit's jobs do not go
through ``m3l.run`` at all.

It is one module because the formula above, its built-in constants and the printed estimate name
the same constants and must change together.
"""

from __future__ import annotations

import argparse
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

from m3l.methods import get_method
from m3l.runs import calibration as cal_mod
from m3l.runs.calibration import Calibration, Entry
from m3l.runs.state import RunState
from m3l.spec.schema import ModelConfig, RunConfig, SlurmConfig, cpus_for


@dataclass(frozen=True)
class Constant:
    value: float
    unit: str
    source: str
    measured: bool = True


_ENV_SRC = "benchmarks/env_throughput.py, idle 2-core Debian VM, Mesa llvmpipe EGL, 2026-12-12"
_HAND_SRC = "benchmarks/hand_throughput.py, idle 2-core Debian VM, Mesa llvmpipe EGL, 2026-12-12"
_DOOR_SRC = "benchmarks/door_throughput.py, idle 2-core Debian VM, Mesa llvmpipe EGL, 2026-12-12"
_UPD_SRC = "benchmarks/update_throughput.py --batch 64, 2-core Debian VM, 2026-12-12"

# The built-in constants: the fallback when no calibration describes a run (see the module doc).
THROUGHPUT: dict[str, Constant] = {
    # env steps/s of ONE env process (random actions, 64x64 render): what each SubprocVecEnv worker
    # runs at; GPU nodes render through EGL on the GPU, so these are conservative there.
    # insertion: the release's scene (the spot light's shadow pass, reflection, 4x MSAA; the
    # default since 2026-12-20) made a step 0.09-0.17x as fast as 69f2c0b's plain frame in two
    # rounds of alternating processes (benchmarks/env_throughput.py, AMD EPYC, loaded): x 0.13.
    # The fill light's shadow pass (the release's brightness, docs/fidelity.md#rendering) made a
    # vision+touch step 1.70x the CPU time in turns in one process: x 1/1.70. The idle 101.6
    # steps/s scaled by both, not measured idle. Touch alone renders nothing: unchanged.
    "env_insertion_vision_and_touch": Constant(7.8, "steps/s", _ENV_SRC + " (32x32 pads), x 0.13 / 1.70 (release scene)"),
    "env_insertion_vision": Constant(7.8, "steps/s", _ENV_SRC + " (32x32 pads; touch still simulated), x 0.13 / 1.70"),
    "env_insertion_touch": Constant(170.6, "steps/s", _ENV_SRC + " (32x32 pads)"),
    # door: robosuite's Panda + OSC controller at 20 Hz; physics + pads cost more than insertion
    # 18.7 steps/s measured idle before the door took the release's 4x multisampling; scaled by
    # the CPU time per step of that change measured in one run (68.1 -> 99.1 ms), not remeasured.
    "env_door_vision_and_touch": Constant(12.9, "steps/s", _DOOR_SRC + " (32x32 pads), x0.69 for MSAA"),
    "env_door_vision": Constant(12.9, "steps/s", _DOOR_SRC + " (as vision+touch: same physics), x0.69 for MSAA"),
    # hand: the release's 480x480 picture (the default since 2026-12-20) costs 6.1-6.2x the step
    # of the direct 64x64 path measured idle on 2026-12-12 (169.9 / 174.1 steps/s); the ratio was
    # measured in one run against that code (benchmarks/hand_throughput.py --baseline-dir, AMD
    # EPYC, load 10), so these are scaled, not measured idle.
    "env_hand_vision_and_touch": Constant(27.7, "steps/s", _HAND_SRC + ", x 0.163 (480x480 image)"),
    "env_hand_vision": Constant(28.0, "steps/s", _HAND_SRC + ", x 0.161 (480x480 image)"),
    # Parallel efficiency of n_envs worker processes on n_envs dedicated cores (memory bandwidth,
    # the main process's pipe traffic); with fewer cores than envs it is further multiplied by
    # cores / n_envs. Assumed; python -m m3l.calibrate measures it.
    "env_scaling": Constant(0.8, "fraction", "assumed (no multi-core node measured yet)", False),
    # One minibatch update (CNNs + MAE + PPO, fwd+bwd+Adam) at the paper's model size.
    "update_cpu": Constant(9.1, "samples/s", _UPD_SRC + ": 7.0 s per 64-sample update "
                           "(2 threads, load 2)"),
    "update_gpu": Constant(3000.0, "samples/s", "ASSUMED for one H100-class GPU, bf16, batch 512 "
                           "(not measured: no GPU here); run bash scripts/gpu_check.sh (or python -m m3l.calibrate "
                           "SPEC --device cuda) on a GPU node, or pass --throughput update_gpu=...",
                           False),
    # Policy forward on one vector step (n_envs observations), unmasked encoder.
    "inference_cpu": Constant(0.08, "s/step", "assumed from update_cpu (forward ~1/3 of fwd+bwd, "
                              "batch n_envs)", False),
    "inference_gpu": Constant(0.004, "s/step", "assumed (kernel-launch bound at batch 8)", False),
}
DEFAULT_MAX_HOURS = 24.0
EXIT_COST = 5  # m3l.run: refused by the cost guard


def parse_overrides(items: list[str] | None) -> dict[str, float]:
    """``["update_gpu=5200", ...]`` -> {name: value}; unknown names are errors."""
    out: dict[str, float] = {}
    for item in items or []:
        name, sep, value = item.partition("=")
        if not sep or name not in THROUGHPUT:
            raise ValueError(f"--throughput {item!r}: expected NAME=VALUE with NAME in {sorted(THROUGHPUT)}")
        out[name] = float(value)
    return out


def add_cost_arguments(parser: argparse.ArgumentParser, guard: bool = False) -> None:
    """The estimate's options (``--throughput``, ``--calibration``, ``--calibration-dir``) and,
    with ``guard``, the cost guard's (``--max-hours``, ``--yes``)."""
    group = parser.add_argument_group("cost estimate")
    group.add_argument("--throughput", action="append", metavar="NAME=VALUE",
                       help="replace a constant of the cost estimate (built-in names: see m3l/runs/cost.py); "
                            "repeatable")
    group.add_argument("--calibration", type=Path, default=None, metavar="FILE",
                       help="the calibration file for this machine's estimate (default: "
                            "CALIBRATION_DIR/<this machine's fingerprint>.json; another machine's file "
                            "is used only when named here, and the estimate says so)")
    group.add_argument("--calibration-dir", type=Path, default=cal_mod.DEFAULT_DIR, metavar="DIR",
                       help="where python -m m3l.calibrate wrote its files (default: calibration)")
    if guard:
        group.add_argument("--max-hours", type=float, default=DEFAULT_MAX_HOURS, metavar="H",
                           help="local launcher: refuse to start when the estimated training left on "
                                f"this machine exceeds H hours (default {DEFAULT_MAX_HOURS:g})")
        group.add_argument("--yes", action="store_true",
                           help="train even when the estimate exceeds --max-hours (Snakemake's train "
                                "jobs pass it: their scheduler has already decided where they run)")


def _model_scale(cfg: RunConfig) -> float:
    """Cost of this model's update relative to the paper's, from width^2 * depth (a rough proxy,
    used only without a calibration measured at the run's model size)."""
    def work(m: Any) -> float:
        return (m.dim ** 2 * (m.depth + 1) + m.decoder_dim ** 2 * m.decoder_depth
                + m.dim * m.mlp_dim * (m.depth + 1) / 2 + m.decoder_dim * m.decoder_mlp_dim * m.decoder_depth / 2)

    return work(cfg.model) / work(ModelConfig())


# --- where the runs would train ------------------------------------------------------------------

@dataclass(frozen=True)
class Target:
    """Where a spec's runs would train, and the calibration (if any) that describes it.

    ``local``: this machine, one run after another, on ``cores`` cores and its CUDA device when
    one is visible (``gpus`` 1). ``slurm``: one allocation per run, as the ``slurm`` block asks.
    """

    kind: Literal["local", "slurm"]
    slurm: SlurmConfig
    gpus: int
    cores: int | None = None  # local only: this machine's usable cores
    calibration: Calibration | None = None
    notes: tuple[str, ...] = ()

    def device(self, cfg: RunConfig) -> str:
        return "cuda" if self.gpus and cfg.train.device != "cpu" else "cpu"

    def cpus(self, cfg: RunConfig) -> int:
        return self.cores if self.kind == "local" and self.cores else cpus_for(cfg, self.slurm)

    def describe(self) -> str:
        if self.kind == "local":
            gpu = "its CUDA device" if self.gpus else "no GPU"
            return f"this machine ({self.cores} cores, {gpu}; runs one after another)"
        return f"one SLURM allocation per run ({self.slurm.gpus} GPU, slurm.cpus_per_task or n_envs + 2 CPUs)"


def local_target(slurm: SlurmConfig | None = None, calibration_dir: str | Path = cal_mod.DEFAULT_DIR,
                 calibration_file: str | Path | None = None, machine: dict[str, Any] | None = None) -> Target:
    """This machine: its fingerprint's calibration in ``calibration_dir``, or ``calibration_file``
    (noted as another machine's when its fingerprint differs)."""
    machine = machine or cal_mod.this_machine()
    if calibration_file is not None:
        cal, notes = cal_mod.named(calibration_file, machine)
    else:
        cal, notes = cal_mod.for_this_machine(calibration_dir, machine)
    return Target("local", slurm or SlurmConfig(), 1 if machine.get("gpu") else 0, machine["cores"], cal,
                  tuple(notes))


def slurm_target(slurm: SlurmConfig) -> Target:
    """One allocation of ``slurm``: its ``calibration`` file (a node of that kind), else built-ins."""
    if not slurm.calibration:
        return Target("slurm", slurm, slurm.gpus, notes=(
            ("no slurm.calibration: built-in constants; calibrate one node of this kind "
             "(bash scripts/gpu_check.sh, or python -m m3l.calibrate SPEC --device cuda, inside an allocation) "
             "and set slurm.calibration"),))
    cal, notes = cal_mod.named(slurm.calibration)
    notes = list(notes)
    if slurm.gpus and not cal.machine.get("gpu"):
        notes.append(f"{slurm.calibration} was measured without a GPU, the allocation asks for {slurm.gpus}: "
                     "its GPU constants are the built-in ones")
    return Target("slurm", slurm, slurm.gpus, calibration=cal, notes=tuple(notes))


# --- one run ------------------------------------------------------------------------------------

@dataclass(frozen=True)
class Source:
    """Where one constant of an estimate came from."""

    name: str  # the calibration label, or the built-in name
    value: float
    unit: str
    origin: Literal["calibrated", "given", "built-in", "assumed"]
    detail: str = ""  # calibrated: the spread; built-in/assumed: the source text
    correction: str = ""  # a factor applied to a built-in for this run (cores, model size)


@dataclass(frozen=True)
class RunCost:
    run_id: str
    env_steps: int
    cpus: int
    gpus: int
    rollout_h: float
    update_h: float
    assumed: tuple[str, ...]  # built-in constants used that were not measured (and not overridden)
    measured: tuple[str, ...]  # built-in measured constants used (measured on the reference VM)
    startup_h: float = 0.0
    sources: tuple[Source, ...] = ()
    iterations: int = 0  # rollouts left

    @property
    def wall_h(self) -> float:
        return self.rollout_h + self.update_h + self.startup_h

    @property
    def cpu_h(self) -> float:
        return self.wall_h * self.cpus

    @property
    def gpu_h(self) -> float:
        return self.wall_h * self.gpus

    @property
    def iteration_s(self) -> float:
        """One rollout + update: what must fit into slurm.signal_delay_s for a safe checkpoint."""
        return 3600 * (self.rollout_h + self.update_h) / max(self.iterations, 1)


# The envs' cheaper pictures (``env.kwargs``) as a factor on the built-in steps/s of the default
# picture (every method renders): measured in turns in one process against the default
# (README, Benchmarks), the lower figure where two rounds differed. A calibration measures the
# run's own options; a given --throughput is taken as that run's rate.
RENDER_SPEEDUPS: dict[str, dict[tuple[tuple[str, Any], ...], float]] = {
    "insertion": {(("look", "fast"),): 7.0, (("look", "coarse_shadows"),): 2.6},
    "hand": {(("image_mode", "fast"),): 6.1},
    "door": {(("meshes", "low_poly"),): 2.2, (("antialias", False),): 1.6,
             (("antialias", False), ("meshes", "low_poly")): 2.8},
}


def _render_speedup(cfg: RunConfig) -> tuple[float, str]:
    """The factor of the run's picture options and the line that says so ("" for the default)."""
    table = RENDER_SPEEDUPS.get(cfg.task, {})
    names = {name for options in table for name, _ in options}
    chosen = tuple(sorted(((k, v) for k, v in (cfg.env.kwargs or {}).items() if k in names), key=lambda kv: kv[0]))
    factor = table.get(chosen, 1.0)
    options = ", ".join(f"{k}={v}" for k, v in chosen)
    return factor, (f"x {factor:g} for {options} (README, Benchmarks)" if factor != 1.0 else "")


def _env_builtin(cfg: RunConfig) -> str:
    key = f"env_{cfg.task}_{get_method(cfg.method).state_type}"
    # a task without a benchmark (e.g. a test task): insertion's rate
    return key if key in THROUGHPUT else f"env_insertion_{get_method(cfg.method).state_type}"


def run_cost(cfg: RunConfig, where: SlurmConfig | Target, overrides: dict[str, float] | None = None,
             steps_done: int = 0) -> RunCost:
    """Estimated cost of one run on ``where`` (a :class:`Target`, or a bare SlurmConfig: that
    allocation with the built-in constants); a resumed run pays only for the
    ``total_steps - steps_done`` env steps it has left (and its start-up again)."""
    target = where if isinstance(where, Target) else Target("slurm", where, where.gpus)
    overrides = overrides or {}
    cal = target.calibration
    device = target.device(cfg)
    legacy = "gpu" if device == "cuda" else "cpu"
    sources: list[Source] = []
    found: dict[str, Entry | None] = {}

    def const(kind: str, params: dict[str, Any] | None, builtin: str, correction: float = 1.0,
              why: str = "") -> float:
        if builtin in overrides:
            sources.append(Source(builtin, overrides[builtin], THROUGHPUT[builtin].unit, "given"))
            return overrides[builtin] * correction
        entry = cal.get(kind, params) if cal is not None and params is not None else None
        found[kind] = entry
        if entry is not None:
            sources.append(Source(entry.label, entry.value, entry.unit, "calibrated", entry.spread()))
            return entry.value
        c = THROUGHPUT[builtin]
        sources.append(Source(builtin, c.value, c.unit, "built-in" if c.measured else "assumed", c.source, why))
        return c.value * correction

    t = cfg.train
    steps = max(t.total_steps - steps_done, 0)
    env_key = _env_builtin(cfg)
    speedup = _render_speedup(cfg) if env_key not in overrides else (1.0, "")  # given: the run's own
    env_rate = t.n_envs * const("env", cal_mod.env_params(cfg), env_key, *speedup)
    if t.n_envs > 1 or (cal is not None and cal.get("scaling", cal_mod.scaling_params(cfg))):
        cores = target.cpus(cfg)
        share = min(1.0, cores / t.n_envs)
        env_rate *= const("scaling", cal_mod.scaling_params(cfg), "env_scaling", share,
                          f"x {share:.2g} for {t.n_envs} envs on {cores} cores" if share < 1 else "")
    scale = _model_scale(cfg)
    size = f"x {scale:.3g}: paper-model rate scaled to this model's size (a proxy)" if scale != 1 else ""
    inference_s = const("inference", cal_mod.inference_params(cfg, device), f"inference_{legacy}")
    update_rate = const("update", cal_mod.update_params(cfg, device), f"update_{legacy}", 1 / scale, size)
    rollout_s = steps / env_rate + (steps / t.n_envs) * inference_s
    update_s = steps * t.n_epochs / update_rate
    startup_s = 0.0
    if cal is not None and steps:
        parts = [cal.get("python_start", {}), found.get("scaling") or cal.get("scaling", cal_mod.scaling_params(cfg)),
                 found.get("update")]
        if all(parts):
            startup_s = parts[0].value + parts[1].extra.get("build_s", 0.0) + parts[2].extra.get("build_s", 0.0)
    builtins = {s.name for s in sources if s.origin in ("built-in", "assumed")}
    assumed = tuple(sorted(n for n in builtins if not THROUGHPUT[n].measured))
    measured = tuple(sorted(n for n in builtins if THROUGHPUT[n].measured))
    return RunCost(cfg.run_id, steps, target.cpus(cfg), target.gpus if device == "cuda" else 0,
                   rollout_s / 3600, update_s / 3600, assumed, measured, startup_s / 3600, tuple(sources),
                   math.ceil(steps / t.rollout))


# --- all runs -------------------------------------------------------------------------------------

@dataclass
class Estimate:
    target: Target
    costs: list[RunCost]
    todo: list[RunCost]
    counts: dict[str, int]
    overrides: dict[str, float] = field(default_factory=dict)

    @property
    def longest_h(self) -> float:
        return max((c.wall_h for c in self.todo), default=0.0)

    @property
    def total_wall_h(self) -> float:
        """Wall time of every run left, one after another (what the local launcher does)."""
        return sum(c.wall_h for c in self.todo)


def estimate(runs: list[RunConfig], where: SlurmConfig | Target, overrides: dict[str, float] | None = None,
             done: set[str] | None = None, states: Mapping[str, RunState] | None = None) -> Estimate:
    """The cost of ``runs`` on ``where``. Runs that ``done`` names, or whose ``states`` (run id ->
    :func:`m3l.runs.state.run_state`) say done, are listed but not counted; a partial run counts only the steps
    it has left; a stale one counts in full, since it can only be trained afresh."""
    target = where if isinstance(where, Target) else Target("slurm", where, where.gpus)
    states = dict(states or {})
    for run_id in done or ():
        states[run_id] = RunState("done")
    costs = [run_cost(cfg, target, overrides, states[cfg.run_id].steps
                      if cfg.run_id in states and states[cfg.run_id].status == "partial" else 0)
             for cfg in runs]
    finished = {r for r, st in states.items() if st.status == "done"}
    counts = {kind: sum(1 for c in costs if c.run_id in states and states[c.run_id].status == kind)
              for kind in ("done", "partial", "stale")}
    return Estimate(target, costs, [c for c in costs if c.run_id not in finished], counts, dict(overrides or {}))


def _hours(h: float) -> str:
    """1.2 h, 35 days, 4.5 min, 18 s: a tiny spec's estimate must not read as 0.0 h."""
    if h < 1 / 60:
        return f"{h * 3600:.0f} s"
    if h < 1:
        return f"{h * 60:.1f} min"
    return f"{h:,.1f} h" + (f" ({h / 24:,.0f} days)" if h >= 48 else "")


def format_block(est: Estimate) -> str:
    """The cost lines of one target: totals, then where every constant came from."""
    todo, target = est.todo, est.target
    steps = sum(c.env_steps for c in todo)
    cpu_h, gpu_h = sum(c.cpu_h for c in todo), sum(c.gpu_h for c in todo)
    extra = "".join(f", {est.counts[k]} {label}" for k, label in
                    (("partial", "partial: only the steps left"), ("stale", "stale: in full")) if est.counts[k])
    lines = [
        f"cost: estimate for {target.describe()}",
        f"cost: {len(todo)} run(s) to train ({len(est.costs) - len(todo)} done{extra}), {steps:,} env steps",
        (f"cost: ~{cpu_h:,.1f} CPU-hours, ~{gpu_h:,.1f} GPU-hours; longest run ~{_hours(est.longest_h)} wall "
         f"(per run: {todo[0].cpus if todo else 0} CPU, {todo[0].gpus if todo else 0} GPU)"),
    ]
    if target.kind == "local" and len(todo) > 1:
        lines.append(f"cost: ~{_hours(est.total_wall_h)} wall for all {len(todo)} runs one after another here")
    slurm = target.slurm
    if target.kind == "slurm" and todo and slurm.time_min < est.longest_h * 60:
        lines.append(f"cost: each run needs ~{int(est.longest_h * 60 / slurm.time_min) + 1} allocations of "
                     f"slurm.time_min={slurm.time_min}; it checkpoints and requeues between them")
    if todo and not any(c.startup_h for c in todo):
        why = ("no calibration" if target.calibration is None else
               "the calibration lacks python_start, or these runs' scaling or update")
        lines.append(f"cost: start-up (imports, env processes, learner) not counted: {why}")
    lines += [f"cost: {note}" for note in target.notes]
    sources: dict[tuple[str, str], Source] = {}
    for c in todo:
        for s in c.sources:
            sources.setdefault((s.origin, s.name), s)
    for s in sorted((s for s in sources.values() if s.origin == "calibrated"), key=lambda s: s.name):
        lines.append(f"cost: calibrated {s.name} = {s.detail}")
    for s in sorted((s for s in sources.values() if s.origin == "assumed"), key=lambda s: s.name):
        fix = f", {s.correction}" if s.correction else ""
        lines.append(f"cost: ASSUMED {s.name} = {s.value:g} {s.unit}{fix} ({s.detail})")
    for name, value in sorted(est.overrides.items()):
        lines.append(f"cost: given {name} = {value:g} {THROUGHPUT[name].unit} (--throughput)")
    measured = sorted((s for s in sources.values() if s.origin == "built-in"), key=lambda s: s.name)
    if measured:
        lines.append("cost: built-in, measured on the reference VM, not on this target: " + ", ".join(
            f"{s.name} = {s.value:g} {s.unit}" + (f" ({s.correction})" if s.correction else "")
            for s in measured) + " (sources: m3l/runs/cost.py)")
    return "\n".join(lines)


def format_estimate(runs: list[RunConfig], where: SlurmConfig | Target, overrides: dict[str, float] | None = None,
                    done: set[str] | None = None, states: Mapping[str, RunState] | None = None) -> str:
    """The cost block of one target (a bare SlurmConfig: that allocation, built-in constants)."""
    return format_block(estimate(runs, where, overrides, done, states))


def format_estimates(runs: list[RunConfig], primary: Target, other: Target | None,
                     overrides: dict[str, float] | None = None,
                     states: Mapping[str, RunState] | None = None) -> str:
    """``--dry-run``'s cost: the launcher's target, then the other one where its figures differ
    (a spec sized for a GPU node, run on a laptop: both the hours here and those there)."""
    first = estimate(runs, primary, overrides, states=states)
    text = format_block(first)
    if other is not None:
        second = estimate(runs, other, overrides, states=states)
        same = all(math.isclose(a.wall_h, b.wall_h, rel_tol=0.01) and (a.cpus, a.gpus) == (b.cpus, b.gpus)
                   for a, b in zip(first.todo, second.todo, strict=True))
        if not same:
            text += "\n" + format_block(second)
    return text


def guard(est: Estimate, max_hours: float, yes: bool, spec_path: str) -> str | None:
    """The cost guard's refusal (None: go ahead): the training left on this machine exceeds
    ``max_hours`` and ``--yes`` was not given. The message says how to run it anyway and how to
    run it on a cluster instead."""
    if yes or est.total_wall_h <= max_hours:
        return None
    n = len(est.todo)
    return (f"error: refusing to start: training the {n} run(s) left would take ~{_hours(est.total_wall_h)} "
            f"on this machine, over --max-hours {max_hours:g}. Nothing was created.\n"
            f"  to train here anyway: add --yes (or raise --max-hours)\n"
            f"  to run it on a SLURM cluster instead (one job per run): python -m m3l.run {spec_path} "
            f"--launcher slurm (see its estimate first: --launcher slurm --dry-run), or "
            f"snakemake --profile profiles/slurm all --config spec={spec_path}\n"
            f"  calibrate one cluster node first so that the estimate is measured there: "
            f"python -m m3l.calibrate {spec_path} --device cuda, then set slurm.calibration "
            f"(README, 'Cost before you launch')")
