"""Experiment specs: what to run (tasks x methods x seeds) and with which hyper-parameters.

Defaults are the paper's (Table 1) completed by the release's (REFERENCE 2.1). A spec is resolved
into one :class:`RunConfig` per run; that resolved config is what a run directory is bound to,
so it holds only what changes training. Evaluation and cluster settings belong in their own
sub-models of :class:`Spec` (a later ``eval:`` / ``slurm:`` block) and never enter RunConfig.

Precedence, lowest first: schema defaults < built-in per-task defaults (door's 4800-step rollout,
hand's n = 16 representation steps) < the spec's ``train``/``model``/``env`` keys it sets
explicitly < the spec's ``task_overrides[task]`` < the run's ``variants[name]``.

``variants`` adds a swept axis to the grid (the frame-stack ablation: ``k1: {train:
{frame_stack: 1}}``): every task x method x variant x seed is a run, in
``results/<experiment>/<task>/<method>/<variant>/seed<k>``. Without variants nothing changes
(run ids, directories and config hashes are those of a variant-free spec).

``include: base.yaml`` (or a list) merges other spec files under this one, paths relative to the
including file: mappings merge key by key, everything else (lists included) is replaced, and
``null`` resets a key to its default.

The ``eval:`` block (:class:`m3l.evaluate.EvalConfig`) and the ``report:`` block
(:class:`m3l.report.ReportConfig`) configure evaluation and the report step.
"""

from __future__ import annotations

import copy
import hashlib
import json
import re
from pathlib import Path
from typing import Annotated, Any, Literal

import yaml
from pydantic import BaseModel, BeforeValidator, ConfigDict, Field, ValidationError, model_validator

from m3l.envfactory import TASK_TABLE
from m3l.evaluate import EvalConfig
from m3l.launch import SlurmConfig
from m3l.methods import METHODS
from m3l.report import ReportConfig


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
    frame_stack: PosInt = 4
    total_steps: PosInt = 3_000_000
    checkpoint_every: PosInt = 100_000
    micro_batch: PosInt | None = Field(
        128, description="gradient-accumulation chunk (same math, bounded activation memory); None = whole minibatch"
    )
    tactile_dtype: Literal["float32", "float16"] = "float32"
    device: str = "auto"
    amp: Literal["none", "bf16"] = "none"
    torch_threads: PosInt | None = None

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
    pad_resolution: Literal[8, 32] | None = Field(None, description="None: the env's default (32)")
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

    @property
    def run_id(self) -> str:
        middle = f"{self.variant}/" if self.variant else ""
        return f"{self.task}/{self.method}/{middle}seed{self.seed}"

    def run_dir(self, results_root: str | Path = "results") -> Path:
        return Path(results_root) / self.experiment / self.run_id

    def to_dict(self) -> dict[str, Any]:
        # A variant-free run dumps (and hashes) exactly as before variants existed.
        return self.model_dump(mode="json", exclude={"variant"} if self.variant is None else None)

    def config_hash(self) -> str:
        return config_hash(self.to_dict())


def config_hash(cfg: dict[str, Any]) -> str:
    return hashlib.sha256(json.dumps(cfg, sort_keys=True).encode()).hexdigest()[:16]


class Spec(Strict):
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
                         **sections)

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


class _Loader(yaml.SafeLoader):
    pass


# YAML 1.1 (PyYAML) reads 1e-4 and 3e6 as strings; every config writer expects numbers.
_Loader.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(r"^[-+]?(?:[0-9][0-9_]*)(?:\.[0-9_]*)?[eE][-+]?[0-9]+$"),
    list("-+0123456789"),
)


def load_yaml(path: str | Path) -> Any:
    with open(path) as f:
        return yaml.load(f, Loader=_Loader)


def parse_spec(data: Any, source: str = "spec") -> Spec:
    if not isinstance(data, dict):
        raise SpecError(f"{source}: a spec must be a mapping, got {type(data).__name__}")
    try:
        return Spec.model_validate(data)
    except ValidationError as err:
        raise SpecError(f"{source}: {_messages_top(err)}") from None


def _messages_top(err: ValidationError) -> str:
    parts = []
    for e in err.errors():
        loc = ".".join(str(x) for x in e["loc"])
        msg = e["msg"].removeprefix("Value error, ")
        parts.append(f"{loc}: {msg}" if loc else msg)
    return "; ".join(parts)


def _merge(base: Any, over: Any) -> Any:
    """``over`` on top of ``base``: mappings merge recursively, anything else replaces."""
    if isinstance(base, dict) and isinstance(over, dict):
        out = dict(base)
        for key, value in over.items():
            out[key] = _merge(base[key], value) if key in base else value
        return out
    return over


def _drop_nulls(data: Any) -> Any:
    """``key: null`` in an including file means "back to the default": drop it after merging."""
    if isinstance(data, dict):
        return {k: _drop_nulls(v) for k, v in data.items() if v is not None}
    return data


def load_with_includes(path: str | Path, _chain: tuple[Path, ...] = ()) -> Any:
    """The YAML at ``path`` with its ``include:`` files merged underneath (recursively)."""
    path = Path(path)
    if not path.is_file():
        via = f" (included from {_chain[-1]})" if _chain else ""
        raise SpecError(f"spec file {path} does not exist{via}")
    if path.resolve() in _chain:
        raise SpecError(f"{path}: include cycle {' -> '.join(map(str, (*_chain, path.resolve())))}")
    try:
        data = load_yaml(path)
    except yaml.YAMLError as err:
        raise SpecError(f"{path}: not valid YAML: {err}") from None
    if not isinstance(data, dict) or "include" not in data:
        return data
    includes = data.pop("include")
    includes = [includes] if isinstance(includes, str) else includes
    if not isinstance(includes, list) or not all(isinstance(i, str) for i in includes):
        raise SpecError(f"{path}: include must be a file name or a list of them, got {includes!r}")
    merged: Any = {}
    for name in includes:
        base = load_with_includes(path.parent / name, (*_chain, path.resolve()))
        if not isinstance(base, dict):
            raise SpecError(f"{path.parent / name}: an included spec must be a mapping")
        merged = _merge(merged, base)
    return _merge(merged, data)


def load_spec(path: str | Path) -> Spec:
    return parse_spec(_drop_nulls(load_with_includes(path)), str(path))


def diff_configs(old: Any, new: Any, prefix: str = "") -> list[str]:
    """Dotted paths where two resolved configs differ (missing keys count as differences)."""
    if isinstance(old, dict) and isinstance(new, dict):
        out = []
        for key in sorted(set(old) | set(new), key=str):
            path = f"{prefix}.{key}" if prefix else str(key)
            if key not in old or key not in new:
                out.append(path)
            else:
                out += diff_configs(old[key], new[key], path)
        return out
    return [] if old == new else [prefix or "<root>"]
