"""The experiment schema: every config block of a spec, in one module that every stage imports.

A spec's blocks configure different stages (``train``/``model``/``env`` the run, ``eval:`` the
evaluation, ``slurm:`` the cluster job, ``report:`` tables and figures), but they are validated
together when a spec loads, so their classes live here rather than in the stages: a stage imports
this module, never the other way round, and loading a spec imports no stage.
:mod:`m3l.spec.load` loads, merges and resolves spec files into these classes. Task names come
from :mod:`m3l.catalog`, so loading a spec imports neither gymnasium nor sb3.

Only ``train``/``model``/``env`` enter a run's resolved :class:`RunConfig` (what a run directory
is bound to); ``eval``/``slurm``/``report``/``logging`` never do, so editing them never
invalidates a run.

It is one module because it is the one page that documents a spec file: every block a user may
write, with its defaults and limits, side by side in the order a spec lists them.
"""

from __future__ import annotations

import copy
import hashlib
import importlib.util
import json
import sys
from pathlib import Path
from typing import Annotated, Any, Literal

from pydantic import (
    BaseModel,
    BeforeValidator,
    ConfigDict,
    Field,
    ValidationError,
    ValidationInfo,
    field_validator,
    model_validator,
)

from m3l import plugins
from m3l.catalog import ENV_FIGURE_NAMES, EVAL_CONDITIONS, MAIN_FRAME_STACK, TASK_TABLE
from m3l.methods import METHODS


def _integral(value: Any) -> Any:
    """YAML writes 3e6 as a float; accept floats that are whole numbers for integer fields."""
    if isinstance(value, float) and value.is_integer():
        return int(value)
    return value


Int = Annotated[int, BeforeValidator(_integral)]
PosInt = Annotated[int, BeforeValidator(_integral), Field(gt=0)]
NonNegInt = Annotated[int, BeforeValidator(_integral), Field(ge=0)]


class Strict(BaseModel):
    """Unknown keys are errors and "8" is not an int: a typo must never silently use a default."""

    model_config = ConfigDict(extra="forbid", strict=True)


class TrainConfig(Strict):
    n_envs: PosInt = 8
    rollout: PosInt = Field(32768, description="N_PPO: env steps per rollout over all envs")
    batch_size: PosInt = 512
    n_epochs: PosInt = 10
    learning_rate: float = Field(1e-4, gt=0)
    lr_schedule: Literal["constant", "linear"] = Field(
        "constant", description="release: constant; linear decays to 0 at total_steps (sb3's LinearSchedule)")
    gamma: float = Field(0.99, gt=0, le=1)
    gae_lambda: float = Field(0.95, ge=0, le=1)
    clip_range: float = Field(0.2, gt=0)
    ent_coef: float = Field(0.0, ge=0)
    vf_coef: float = Field(0.5, ge=0)
    max_grad_norm: float = Field(0.5, gt=0)
    target_kl: float | None = Field(None, gt=0)
    normalize_reward: bool = True
    mask_ratio: float = Field(0.95, gt=0, lt=1)
    beta_tactile: float = Field(10.0, ge=0)
    rec_loss: Literal["all", "masked"] = Field("all", description="release: all patches; MAE paper: masked")
    update: Literal["joint", "separate"] = Field("joint", description="separate = hand's n MAE steps then PPO")
    rep_steps: PosInt = Field(16, description="n: MAE steps per minibatch when update=separate")
    frame_stack: PosInt = MAIN_FRAME_STACK
    total_steps: PosInt = 3_000_000
    checkpoint_every: PosInt = 100_000
    micro_batch: PosInt | None = Field(
        128, description="gradient-accumulation chunk (same math, bounded activation memory); None = whole minibatch"
    )
    tactile_dtype: Literal["float32", "float16"] = "float32"
    device: str = "auto"
    amp: Literal["none", "bf16"] = Field(
        "none", description="bf16: autocast the CNNs and transformers (update and rollout), "
        "CPU or GPU; fp32 weights, Adam, heads and losses. Pays only on GPUs and CPUs with "
        "AVX-512-BF16/AMX"
    )
    torch_threads: PosInt | None = None
    update_threads: PosInt | None = Field(
        None, description="torch threads during the update (PPO and MAE epochs); None = torch_threads. "
        "The env workers wait while the learner updates, so one run alone on a machine can give "
        "the update every core"
    )

    @model_validator(mode="after")
    def _consistent(self) -> TrainConfig:
        if self.rollout % self.n_envs:
            raise ValueError(f"train.rollout ({self.rollout}) must be a multiple of train.n_envs ({self.n_envs})")
        if self.batch_size > self.rollout:
            raise ValueError(f"train.batch_size ({self.batch_size}) is larger than train.rollout ({self.rollout})")
        if self.update == "separate" and self.rep_steps > self.batch_size:
            raise ValueError(f"train.rep_steps ({self.rep_steps}) is larger than train.batch_size")
        if self.checkpoint_every > self.total_steps:
            raise ValueError("train.checkpoint_every is larger than train.total_steps")
        return self


class ModelConfig(Strict):
    dim: PosInt = 256
    depth: PosInt = 4
    heads: PosInt = 4
    mlp_dim: PosInt = 512
    decoder_dim: PosInt = 256
    decoder_depth: PosInt = 3
    decoder_heads: PosInt = 4
    decoder_mlp_dim: PosInt = 1024
    policy_layers: PosInt = 1
    actor_critic_layers: Literal["shared", "separate"] = Field(
        "shared", description="release: one transformer layer shared; paper: one each"
    )
    net_arch: list[PosInt] = Field(default_factory=lambda: [256, 256])
    log_std_init: float = 0.0
    # Remedies for blind policy features at small budgets (m3l/models/remedies.py); each None is
    # the paper's network and stays out of the run's config and hash (REMEDY_KEYS).
    feature_norm: Literal["running", "reference", "reference_grad"] | None = Field(
        None, description="standardise the pooled policy features by running statistics (running) "
                          "or by a fixed set of reference states' under the current weights, without (reference) or "
                          "with (reference_grad) the gradient through them")
    conv_scale: float | None = Field(
        None, gt=0, description="a learned scale on the early-conv outputs, initialised at this value")

    @model_validator(mode="after")
    def _shapes(self) -> ModelConfig:
        for name, heads in (("dim", "heads"), ("decoder_dim", "decoder_heads")):
            width, h = getattr(self, name), getattr(self, heads)
            if width % h:
                raise ValueError(f"model.{name} ({width}) must be divisible by model.{heads} ({h})")
            if width % 4:
                raise ValueError(f"model.{name} ({width}) must be divisible by 4 (2D sin-cos embedding)")
        return self


class EnvConfig(Strict):
    pad_resolution: Literal[8, 31, 32] | None = Field(
        None, description="None: the env's default (insertion 32, door 31: the release's pads)")
    max_episode_steps: PosInt | None = None
    vec_env: Literal["subproc", "dummy"] = "subproc"
    start_method: Literal["fork", "forkserver", "spawn"] | None = None
    kwargs: dict[str, Any] = Field(default_factory=dict)


class TaskOverride(Strict):
    train: dict[str, Any] = Field(default_factory=dict)
    model: dict[str, Any] = Field(default_factory=dict)
    env: dict[str, Any] = Field(default_factory=dict)


TASK_DEFAULTS: dict[str, dict[str, dict[str, Any]]] = {
    "door": {"train": {"rollout": 4800}},  # paper Table 1: N_PPO = 4800 for door
    "hand": {"train": {"update": "separate", "rep_steps": 16}},  # paper Table 1: n = 16
}


REMEDY_KEYS: tuple[str, ...] = ("feature_norm", "conv_scale")
"""The model block's remedy options: dumped and hashed only when set."""


def format_run_id(task: str, method: str, seed: int, variant: str | None = None) -> str:
    """The one spelling of a run's id (``task/method/[variant/]seedN``), also its path under the
    experiment's results folder; messages about a run that does not exist spell it here too."""
    middle = f"{variant}/" if variant else ""
    return f"{task}/{method}/{middle}seed{seed}"


class RunConfig(Strict):
    """Everything one training run depends on; its dump is the run directory's config.yaml."""

    experiment: str
    task: str
    method: str
    seed: NonNegInt
    train: TrainConfig
    model: ModelConfig
    env: EnvConfig
    variant: str | None = None
    plugins: dict[str, str] = Field(default_factory=dict, description="plugin -> source hash (m3l.plugins)")

    @property
    def run_id(self) -> str:
        return format_run_id(self.task, self.method, self.seed, self.variant)

    def run_dir(self, results_root: str | Path = "results") -> Path:
        return Path(results_root) / self.experiment / self.run_id

    def to_dict(self) -> dict[str, Any]:
        # Fields added after runs existed dump (and hash) only when set, so a run that leaves them
        # unset keeps the directory and hash it had before they existed.
        exclude: dict[str, Any] = {}
        if self.variant is None:
            exclude["variant"] = True
        if not self.plugins:
            exclude["plugins"] = True
        if self.train.update_threads is None:
            exclude["train"] = {"update_threads"}
        unset = {k for k in REMEDY_KEYS if getattr(self.model, k) is None}
        if unset:
            exclude["model"] = unset
        return self.model_dump(mode="json", exclude=exclude or None)

    def config_hash(self) -> str:
        return config_hash(self.to_dict())


def resolve_stored(stored: dict[str, Any]) -> dict[str, Any]:
    """A stored run config through today's schema: fields added since it was written take their
    defaults (which are the old behaviour), so a new option never orphans a run directory or its
    checkpoints. A config the schema no longer accepts is returned as it is, for the caller's
    diff or hash check to report."""
    try:
        return RunConfig.model_validate(stored).to_dict()
    except ValueError:
        return stored


def config_hash(cfg: dict[str, Any]) -> str:
    return hashlib.sha256(json.dumps(cfg, sort_keys=True).encode()).hexdigest()[:16]


# --- the eval: block (m3l.evaluation.evaluate) ---------------------------------------------------------

class EvalConfig(Strict):
    """The spec's ``eval:`` block. It never enters a run's resolved config (changing it reruns
    evaluation, not training); its own hash is the evaluation jobs' rerun trigger."""

    checkpoints: PosInt = Field(4, description="evaluate the last N checkpoints of each run")
    episodes: PosInt = Field(25, description="episodes per checkpoint and condition")
    conditions: list[Literal[EVAL_CONDITIONS]] = Field(  # type: ignore[valid-type]
        default_factory=lambda: list(EVAL_CONDITIONS))
    deterministic: bool = Field(True, description="mean action (True) or sampled actions")
    seed: NonNegInt = Field(100_000, description="base of the episode seeds")
    device: str = "cpu"
    require_done: bool = Field(True, description="refuse runs whose training has not finished")

    @field_validator("conditions")
    @classmethod
    def _unique(cls, value: list[str]) -> list[str]:
        if not value or len(set(value)) != len(value):
            raise ValueError(f"eval.conditions must be non-empty without duplicates, got {value}")
        return value

    def config_hash(self) -> str:
        return config_hash(self.model_dump(mode="json"))


# --- the slurm: block (m3l.runs.launch, m3l.runs.cost) ------------------------------------------------

class SlurmConfig(Strict):
    """The spec's ``slurm:`` block: resources of one training job (one run).

    Never part of RunConfig: where a run is trained does not change what it learns, so editing
    these fields never invalidates a run directory.
    """

    partition: str | None = None
    account: str | None = None
    qos: str | None = None
    gpus: NonNegInt = Field(1, description="GPUs per run (the paper-size update needs one)")
    cpus_per_task: PosInt | None = Field(
        None, description="None: train.n_envs + 2 (one core per env process, the learner, slack)")
    mem_gb: float = Field(
        40.0, gt=0,
        description="paper size needs 26-29 GB host memory (docs/fidelity.md#rollout-buffer)")
    time_min: PosInt = Field(24 * 60, description="per allocation; longer runs requeue and resume")
    signal_delay_s: PosInt = Field(
        300, description="USR2 this long before the limit; must cover one rollout + update + save")
    max_requeues: NonNegInt = Field(
        30, description="timeouts a run may take before submitit gives up (preemptions do not count)")
    array_parallelism: PosInt = 256
    extra: list[str] = Field(default_factory=list, description='sbatch flags, e.g. "--constraint=a100"')
    setup: list[str] = Field(default_factory=list, description="shell lines run before the job")
    env: dict[str, str] = Field(default_factory=dict, description="exported in the job")
    calibration: str | None = Field(
        None, description="calibration file of one node of this kind (python -m m3l.calibrate run "
        "there), which the estimate for this allocation uses; None: the built-in constants")


def cpus_for(cfg: RunConfig, slurm: SlurmConfig) -> int:
    """CPUs of one run's job: ``slurm.cpus_per_task``, else one per env process + learner + slack."""
    return slurm.cpus_per_task or cfg.train.n_envs + 2


# --- the report: block (m3l.figures.report) ---------------------------------------------------------

class MAEFigureConfig(Strict):
    task: str | None = Field(None, description="default: the spec's first task")
    method: str = "m3l"
    seed: int | None = Field(None, description="default: the spec's first seed")
    variant: str | None = Field(None, description="default: the spec's first variant, by convention the "
                                "paper's behaviour, whose runs come first in a sweep")
    samples: PosInt = 4


class ReportConfig(Strict):
    """The spec's ``report:`` block: what the report step reads and draws, never training."""

    figures_dir: str = "figures"
    frame_stack_spec: str | None = Field(None, description="spec of the frame-stack ablation, "
                                         "relative to this spec's file")
    env_figures: list[Literal[ENV_FIGURE_NAMES]] = Field(default_factory=lambda: list(ENV_FIGURE_NAMES))  # type: ignore[valid-type]
    env_pad_resolution: Literal[8, 32] = 32
    mae: MAEFigureConfig = Field(default_factory=MAEFigureConfig)
    bootstrap_reps: PosInt = 2000
    curve_bins: PosInt = 100
    metric: Literal["success", "return"] = "success"

    def config_hash(self) -> str:
        return config_hash(self.model_dump(mode="json"))


# --- the logging: block (m3l.runs.tracking) -----------------------------------------------------

class WandbConfig(Strict):
    """Weights & Biases for every training run of the spec (``pip install wandb``)."""

    project: str
    entity: str | None = None
    group: str | None = Field(None, description="default: the experiment name")
    tags: list[str] = Field(default_factory=list)
    mode: Literal["online", "offline", "disabled"] = Field(
        "online", description="WANDB_MODE in the environment overrides it")


class LoggingConfig(Strict):
    """The spec's ``logging:`` block: where training curves go besides train_log.csv. Never part
    of RunConfig: watching a run does not change what it learns."""

    tensorboard: bool = Field(True, description="event files in each run directory")
    wandb: WandbConfig | None = Field(None, description="None: W&B is never imported")

    @field_validator("wandb")
    @classmethod
    def _wandb_installed(cls, value: WandbConfig | None) -> WandbConfig | None:
        """Fail when the spec loads, not after a run directory exists and the envs are built."""
        # sys.modules first: an imported module (or a test's stand-in) may have no __spec__
        if value is not None and sys.modules.get("wandb") is None and importlib.util.find_spec("wandb") is None:
            raise ValueError("needs the wandb package, which is not installed: pip install wandb "
                             "(or pip install -e .[wandb]), or remove the logging.wandb block")
        return value


# --- the whole spec --------------------------------------------------------------------------

class Spec(Strict):
    # First: a plugin registers the tasks and methods the fields below may name.
    plugins: dict[str, str] = Field(
        default_factory=dict, description="modules to import first: import paths or .py files relative to "
        "the spec file (docs/extending.md); stored as name -> source hash")
    experiment: Annotated[str, Field(pattern=r"^[A-Za-z0-9][A-Za-z0-9_.-]*$")]
    tasks: Annotated[list[str], Field(min_length=1)]
    methods: Annotated[list[str], Field(min_length=1)]
    seeds: list[NonNegInt] | None = None
    n_seeds: PosInt | None = None
    train: TrainConfig = Field(default_factory=TrainConfig)
    model: ModelConfig = Field(default_factory=ModelConfig)
    env: EnvConfig = Field(default_factory=EnvConfig)
    task_overrides: dict[str, TaskOverride] = Field(default_factory=dict)
    # Where the runs train (resources of one SLURM job); never part of RunConfig.
    slurm: SlurmConfig = Field(default_factory=SlurmConfig)

    variants: dict[Annotated[str, Field(pattern=r"^[A-Za-z0-9][A-Za-z0-9_.-]*$")], TaskOverride] = Field(
        default_factory=dict, description="a swept axis: name -> train/model/env overrides")
    eval: EvalConfig = Field(default_factory=EvalConfig)
    report: ReportConfig = Field(default_factory=ReportConfig)
    logging: LoggingConfig = Field(default_factory=LoggingConfig)

    @field_validator("plugins", mode="before")
    @classmethod
    def _import_plugins(cls, value: Any, info: ValidationInfo) -> dict[str, str]:
        """Import the plugins now, before the names that follow are checked against the tables."""
        if isinstance(value, str):
            value = [value]
        if not isinstance(value, list | dict):  # pydantic reports a ValueError as the field's error
            raise ValueError(f"plugins must be a list of import paths or file paths, got {value!r}")  # noqa: TRY004
        identities = plugins.load(list(value), (info.context or {}).get("spec_dir"))
        if isinstance(value, dict) and value != identities:  # a dumped spec, validated again
            raise ValueError(f"plugins changed since this spec was resolved: {value} -> {identities}")
        return identities

    @model_validator(mode="after")
    def _check(self) -> Spec:
        for field, names, known in (("tasks", self.tasks, TASK_TABLE), ("methods", self.methods, METHODS),
                                    ("task_overrides", list(self.task_overrides), TASK_TABLE)):
            for name in names:
                if name not in known:
                    raise ValueError(f"{field}: unknown {field.rstrip('s').replace('_override', '')} "
                                     f"{name!r}; known: {sorted(known)}")
            if len(set(names)) != len(names):
                raise ValueError(f"{field}: duplicate entries in {names}")
        if self.seeds is not None and self.n_seeds is not None:
            raise ValueError("give either seeds or n_seeds, not both")
        if self.seeds is not None and len(set(self.seeds)) != len(self.seeds):
            raise ValueError(f"seeds: duplicate entries in {self.seeds}")
        for name in self.variants:
            if name.startswith("seed"):
                raise ValueError(f"variants: name {name!r} may not start with 'seed' (run directories end in seed<k>)")
        mae_variant = self.report.mae.variant
        if mae_variant is not None and mae_variant not in self.variants:
            raise ValueError(f"report.mae.variant: unknown variant {mae_variant!r}; this spec has "
                             f"{sorted(self.variants) or 'no variants (leave report.mae.variant out)'}")
        for task in self.tasks:  # resolve now so that a bad override fails at load, not mid-sweep
            for variant in self.variant_list:
                self.resolve(task, self.methods[0], self.seed_list[0], variant)
        return self

    @property
    def variant_list(self) -> list[str | None]:
        return list(self.variants) or [None]

    @property
    def seed_list(self) -> list[int]:
        if self.seeds is not None:
            return list(self.seeds)
        return list(range(self.n_seeds or 1))

    def resolve(self, task: str, method: str, seed: int, variant: str | None = None) -> RunConfig:
        """The RunConfig of one run; errors name the offending spec field."""
        if variant is not None and variant not in self.variants:
            raise ValueError(f"unknown variant {variant!r}; this spec has {sorted(self.variants)}")
        sections: dict[str, dict[str, Any]] = {}
        for name, model in (("train", TrainConfig), ("model", ModelConfig), ("env", EnvConfig)):
            merged = copy.deepcopy(TASK_DEFAULTS.get(task, {}).get(name, {}))
            merged.update(getattr(self, name).model_dump(exclude_unset=True))
            override = self.task_overrides.get(task)
            if override is not None:
                merged.update(getattr(override, name))
            varied = self.variants[variant] if variant is not None else None
            if varied is not None:
                merged.update(getattr(varied, name))
            try:
                sections[name] = model.model_validate(merged).model_dump()
            except ValidationError as err:
                where = name
                if varied is not None and getattr(varied, name):
                    where = f"variants.{variant}.{name}"
                elif override and getattr(override, name):
                    where = f"task_overrides.{task}.{name}"
                raise ValueError(f"{where} (task {task}): {_messages(err, name)}") from None
        return RunConfig(experiment=self.experiment, task=task, method=method, seed=seed, variant=variant,
                         plugins=dict(self.plugins), **sections)

    def runs(self) -> list[RunConfig]:
        return [self.resolve(t, m, s, v) for t in self.tasks for m in self.methods for v in self.variant_list
                for s in self.seed_list]


def _messages(err: ValidationError, prefix: str) -> str:
    parts = []
    for e in err.errors():
        loc = ".".join(str(x) for x in (prefix, *e["loc"]))
        msg = e["msg"].removeprefix("Value error, ")
        parts.append(msg if msg.startswith(prefix + ".") else f"{loc}: {msg}")
    return "; ".join(parts)


class SpecError(ValueError):
    """A spec that cannot be run; the message names every offending field."""
