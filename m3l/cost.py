"""What a spec costs before it is launched: runs, env steps, wall time, CPU- and GPU-hours.

The model of one run is PPO's alternation, with no overlap between its two phases:

    rollout  = total_steps / (n_envs * env_steps_per_s[task, obs] * env_scaling)
             + (total_steps / n_envs) * inference_s[device]      (one policy call per vector step)
    update   = total_steps * n_epochs / update_samples_per_s[device]
    wall     = rollout + update;   CPU-hours = wall * cpus;   GPU-hours = wall * gpus

Constants are per process and come from the benchmarks in ``benchmarks/`` (each entry of
:data:`THROUGHPUT` names its script, machine and date). The GPU update rate is the one figure that
has not been measured in this project yet (no GPU was available): it is marked ``assumed`` and
the estimate says so. Replace any constant with the figure your nodes give:

    python benchmarks/update_throughput.py --device cuda --batch 512 --bf16     # samples/s
    python -m m3l.run SPEC --dry-run --throughput update_gpu=5200

The update constants are for the paper's model (dim 256, depth 4, decoder 3); other model sizes
scale roughly with the parameter count, which the estimate applies as a first-order correction.

What is left to pay depends on what is already on disk, so this module also judges each run
directory (:func:`run_state`: todo, partial, done or stale). The same verdict is what
``--dry-run`` prints and what :mod:`m3l.report` checks before it aggregates, so that no stage
reports, counts or aggregates a run trained from another config than the spec's.
"""

from __future__ import annotations

import argparse
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

from m3l.checkpoint import latest_valid_checkpoint
from m3l.config import ModelConfig, RunConfig, SlurmConfig
from m3l.launch import cpus_for
from m3l.methods import get_method
from m3l.train import is_done, stored_config_differences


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

THROUGHPUT: dict[str, Constant] = {
    # env steps/s of ONE env process (random actions, 64x64 render): what each SubprocVecEnv worker
    # runs at; GPU nodes render through EGL on the GPU, so these are conservative there.
    "env_insertion_vision_and_touch": Constant(101.6, "steps/s", _ENV_SRC + " (32x32 pads)"),
    "env_insertion_vision": Constant(101.6, "steps/s", _ENV_SRC + " (32x32 pads; touch still simulated)"),
    "env_insertion_touch": Constant(170.6, "steps/s", _ENV_SRC + " (32x32 pads)"),
    # door: robosuite's Panda + OSC controller at 20 Hz; physics + pads cost more than insertion
    "env_door_vision_and_touch": Constant(18.7, "steps/s", _DOOR_SRC + " (32x32 pads)"),
    "env_door_vision": Constant(18.7, "steps/s", _DOOR_SRC + " (32x32 pads, as vision+touch: same physics)"),
    "env_hand_vision_and_touch": Constant(169.9, "steps/s", _HAND_SRC),
    "env_hand_vision": Constant(174.1, "steps/s", _HAND_SRC),
    # Parallel efficiency of n_envs worker processes on n_envs dedicated cores (memory bandwidth,
    # the main process's pipe traffic). Assumed; measure with train_log.csv's rollout_fps.
    "env_scaling": Constant(0.8, "fraction", "assumed (no multi-core node measured yet)", False),
    # One minibatch update (CNNs + MAE + PPO, fwd+bwd+Adam) at the paper's model size.
    "update_cpu": Constant(9.1, "samples/s", _UPD_SRC + ": 7.0 s per 64-sample update "
                           "(2 threads, load 2)"),
    "update_gpu": Constant(3000.0, "samples/s", "ASSUMED for one H100-class GPU, bf16, batch 512 "
                           "(not measured: no GPU here); run benchmarks/update_throughput.py "
                           "--device cuda --batch 512 --bf16 and pass --throughput update_gpu=...",
                           False),
    # Policy forward on one vector step (n_envs observations), unmasked encoder.
    "inference_cpu": Constant(0.08, "s/step", "assumed from update_cpu (forward ~1/3 of fwd+bwd, "
                              "batch n_envs)", False),
    "inference_gpu": Constant(0.004, "s/step", "assumed (kernel-launch bound at batch 8)", False),
}


# --- what is on disk ----------------------------------------------------------------------------

@dataclass(frozen=True)
class RunState:
    """A run directory as the spec's config sees it; ``str()`` is the dry-run's state column."""

    status: Literal["todo", "partial", "done", "stale"]
    steps: int = 0  # env steps already trained and kept (newest valid checkpoint; total when done)
    total: int = 0
    differs: tuple[str, ...] = ()  # stale: the dotted fields where the stored config differs

    def __str__(self) -> str:
        if self.status == "stale":
            return f"stale (differs: {', '.join(self.differs)})"
        if self.status == "partial":
            return f"partial ({self.steps}/{self.total} steps)"
        return self.status


def run_state(cfg: RunConfig, run_dir: str | Path, *, count_steps: bool = True) -> RunState:
    """What training ``cfg`` into ``run_dir`` would do: refuse it (stale), skip it (done), resume it
    (partial, from the steps of the newest checkpoint that loads and belongs to this config, as
    the trainer picks it) or start it (todo). ``count_steps=False`` skips reading checkpoints
    for callers that only need to know whether the run may be used at all."""
    total = cfg.train.total_steps
    differs = stored_config_differences(cfg, run_dir)
    if differs:
        return RunState("stale", total=total, differs=tuple(differs))
    if is_done(run_dir):
        return RunState("done", steps=total, total=total)
    if count_steps:
        found = latest_valid_checkpoint(run_dir, cfg.config_hash())
        if found is not None:
            return RunState("partial", steps=int(found[1]["num_timesteps"]), total=total)
    return RunState("todo", total=total)


def parse_overrides(items: list[str] | None) -> dict[str, float]:
    """``["update_gpu=5200", ...]`` -> {name: value}; unknown names are errors."""
    out: dict[str, float] = {}
    for item in items or []:
        name, sep, value = item.partition("=")
        if not sep or name not in THROUGHPUT:
            raise ValueError(f"--throughput {item!r}: expected NAME=VALUE with NAME in {sorted(THROUGHPUT)}")
        out[name] = float(value)
    return out


def add_cost_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--throughput", action="append", metavar="NAME=VALUE",
                        help="replace a throughput constant of the --dry-run cost estimate "
                             "(see m3l/cost.py for names and sources); repeatable")


def _model_scale(cfg: RunConfig) -> float:
    """Cost of this model's update relative to the paper's, from width^2 * depth (a rough proxy)."""
    def work(m: Any) -> float:
        return (m.dim ** 2 * (m.depth + 1) + m.decoder_dim ** 2 * m.decoder_depth
                + m.dim * m.mlp_dim * (m.depth + 1) / 2 + m.decoder_dim * m.decoder_mlp_dim * m.decoder_depth / 2)

    return work(cfg.model) / work(ModelConfig())


@dataclass(frozen=True)
class RunCost:
    run_id: str
    env_steps: int
    cpus: int
    gpus: int
    rollout_h: float
    update_h: float
    assumed: tuple[str, ...]  # constants used that were not measured (and not overridden)
    measured: tuple[str, ...]  # measured constants used

    @property
    def wall_h(self) -> float:
        return self.rollout_h + self.update_h

    @property
    def cpu_h(self) -> float:
        return self.wall_h * self.cpus

    @property
    def gpu_h(self) -> float:
        return self.wall_h * self.gpus


def run_cost(cfg: RunConfig, slurm: SlurmConfig, overrides: dict[str, float] | None = None,
             steps_done: int = 0) -> RunCost:
    """Estimated cost of one run on a node with the resources of ``slurm``; a resumed run pays only
    for the ``total_steps - steps_done`` env steps it has left."""
    overrides = overrides or {}
    used: list[str] = []

    def const(name: str) -> float:
        used.append(name)
        return overrides.get(name, THROUGHPUT[name].value)

    t = cfg.train
    steps = max(t.total_steps - steps_done, 0)
    obs = get_method(cfg.method).state_type
    key = f"env_{cfg.task}_{obs}"
    if key not in THROUGHPUT:  # a task without a benchmark (e.g. a test task): insertion's rate
        key = f"env_insertion_{obs}"
    device = "gpu" if slurm.gpus and t.device != "cpu" else "cpu"
    env_rate = t.n_envs * const(key) * (const("env_scaling") if t.n_envs > 1 else 1.0)
    rollout_s = steps / env_rate + (steps / t.n_envs) * const(f"inference_{device}")
    update_s = steps * t.n_epochs / const(f"update_{device}") * _model_scale(cfg)
    assumed = tuple(sorted({n for n in used if n not in overrides and not THROUGHPUT[n].measured}))
    measured = tuple(sorted({n for n in used if n not in overrides and THROUGHPUT[n].measured}))
    return RunCost(cfg.run_id, steps, cpus_for(cfg, slurm), slurm.gpus if device == "gpu" else 0,
                   rollout_s / 3600, update_s / 3600, assumed, measured)


def format_estimate(runs: list[RunConfig], slurm: SlurmConfig, overrides: dict[str, float] | None = None,
                    done: set[str] | None = None, states: Mapping[str, RunState] | None = None) -> str:
    """The cost block that ``--dry-run`` prints. Runs that ``done`` names, or whose ``states``
    (run id -> :func:`run_state`) say done, are listed but not counted; a partial run counts only
    the steps it has left; a stale one counts in full, since it can only be trained afresh."""
    states = dict(states or {})
    for run_id in done or ():
        states[run_id] = RunState("done")
    costs = [run_cost(cfg, slurm, overrides, states[cfg.run_id].steps
                      if cfg.run_id in states and states[cfg.run_id].status == "partial" else 0)
             for cfg in runs]
    finished = {r for r, st in states.items() if st.status == "done"}
    todo = [c for c in costs if c.run_id not in finished]
    steps = sum(c.env_steps for c in todo)
    cpu_h, gpu_h = sum(c.cpu_h for c in todo), sum(c.gpu_h for c in todo)
    longest = max((c.wall_h for c in todo), default=0.0)
    counts = {kind: sum(1 for c in costs if c.run_id in states and states[c.run_id].status == kind)
              for kind in ("done", "partial", "stale")}
    extra = "".join(f", {counts[k]} {label}" for k, label in
                    (("partial", "partial: only the steps left"), ("stale", "stale: in full")) if counts[k])
    lines = [
        f"cost: {len(todo)} run(s) to train ({len(costs) - len(todo)} done{extra}), {steps:,} env steps",
        (f"cost: ~{cpu_h:,.1f} CPU-hours, ~{gpu_h:,.1f} GPU-hours; longest run ~{longest:.1f} h wall "
         f"(per run: {todo[0].cpus if todo else 0} CPU, {todo[0].gpus if todo else 0} GPU)"),
    ]
    if todo and slurm.time_min < longest * 60:
        lines.append(f"cost: each run needs ~{int(longest * 60 / slurm.time_min) + 1} allocations of "
                     f"slurm.time_min={slurm.time_min}; it checkpoints and requeues between them")
    for name in sorted({n for c in todo for n in c.assumed}):
        c = THROUGHPUT[name]
        lines.append(f"cost: ASSUMED {name} = {c.value:g} {c.unit} ({c.source})")
    for name, value in sorted((overrides or {}).items()):
        lines.append(f"cost: given {name} = {value:g} {THROUGHPUT[name].unit} (--throughput)")
    measured = sorted({n for c in todo for n in c.measured})
    if measured:
        lines.append("cost: measured " + ", ".join(
            f"{n} = {THROUGHPUT[n].value:g} {THROUGHPUT[n].unit}" for n in measured) + " (sources: m3l/cost.py)")
    return "\n".join(lines)
