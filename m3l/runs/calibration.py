"""Calibration files: the cost model's constants as measured on one machine, and which machine.

A researcher sizes SLURM time limits and allocations from ``--dry-run``'s estimate, and the cost
guard of ``m3l.run`` refuses or starts a run from it, so its constants must be measured where the
runs will train: a figure from another CPU, or an assumed GPU rate, can be off by orders of
magnitude (a 2-core laptop takes weeks for a run that a GPU node trains in hours). Each file
therefore holds constants measured by ``python -m m3l.calibrate`` together with the machine they
were measured on, and its name is that machine's **fingerprint**: CPU model and flags, usable
cores, GPU model and memory, torch and CUDA versions. A reader applies a file of another
fingerprint only when it is named explicitly, and says so; otherwise the estimate names the
built-in constants it falls back to (:mod:`m3l.runs.cost`).

Every constant is keyed by what it depends on (:func:`env_params`, :func:`scaling_params`,
:func:`update_params`, :func:`inference_params`), so a figure measured for one spec's model,
batch, precision or pad resolution is never used for a run it does not describe: model size
enters the estimate through a figure measured at that size.

The files are machine-specific outputs (``calibration/`` is git-ignored). This module only reads
and writes them; the measurements live in :mod:`m3l.runs.measure`, the command in :mod:`m3l.calibrate`.
"""

from __future__ import annotations

import datetime
import hashlib
import json
import os
import platform
import re
import subprocess
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from m3l.atomic import atomic_write_json
from m3l.catalog import get_task
from m3l.envs.factory import env_kwargs
from m3l.methods import get_method
from m3l.spec.schema import RunConfig

FORMAT = 1
DEFAULT_DIR = Path("calibration")
# The CPU flags that decide matmul speed (fp32 FMA width, native bf16): part of the fingerprint.
CPU_FLAGS = ("avx2", "fma", "avx512f", "avx512_bf16", "amx_bf16", "amx_tile")
# What makes two machines the same machine for the cost model; everything else is recorded only.
FINGERPRINT_FIELDS = ("cpu_model", "cpu_flags", "cores", "gpu", "gpu_memory_gb", "torch", "cuda")


# --- the machine -------------------------------------------------------------------------------

def cpu_info() -> tuple[str, dict[str, bool]]:
    """(CPU model, which of :data:`CPU_FLAGS` it has), from /proc/cpuinfo where there is one."""
    model, flags = "", set()
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                key, _, value = line.partition(":")
                if key.strip() == "model name" and not model:
                    model = value.strip()
                elif key.strip() == "flags":
                    flags = set(value.split())
                    break
    except OSError:  # not Linux: the model only, flags unknown (reported as absent)
        pass
    return model or platform.processor() or platform.machine(), {f: f in flags for f in CPU_FLAGS}


def usable_cores() -> int:
    """Cores this process may run on: a SLURM job's allocation (its cpuset), not the node's count,
    since that is what the env processes of a run share."""
    try:
        return len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        return os.cpu_count() or 1


def gpu_info() -> tuple[str | None, float | None]:
    """(name, memory in GB) of the first visible CUDA device, or (None, None)."""
    import torch

    if not torch.cuda.is_available():
        return None, None
    props = torch.cuda.get_device_properties(0)
    return props.name, round(props.total_memory / 1e9, 1)


def gpu_driver() -> str | None:
    """The NVIDIA driver's version (``nvidia-smi``), or None: torch reports the CUDA runtime it was
    built with, not the driver, and a figure measured under one driver may not hold under another."""
    try:
        out = subprocess.run(["nvidia-smi", "--query-gpu=driver_version", "--format=csv,noheader"],
                             capture_output=True, text=True, timeout=30, check=True).stdout
    except (OSError, subprocess.SubprocessError):
        return None
    return out.splitlines()[0].strip() if out.strip() else None


def this_machine() -> dict[str, Any]:
    """The fingerprinted fields of this machine, then what is only recorded (host, date, MuJoCo,
    the GPU driver and cuDNN)."""
    import mujoco
    import torch

    model, flags = cpu_info()
    gpu, memory = gpu_info()
    return {
        "cpu_model": model, "cpu_flags": sorted(f for f, on in flags.items() if on),
        "cores": usable_cores(), "gpu": gpu, "gpu_memory_gb": memory,
        "torch": str(torch.__version__), "cuda": torch.version.cuda,
        "node_cores": os.cpu_count(), "host": platform.node(), "mujoco": mujoco.__version__,
        "python": platform.python_version(), "mujoco_gl": os.environ.get("MUJOCO_GL"),
        "gpu_driver": gpu_driver() if gpu else None,
        "cudnn": torch.backends.cudnn.version() if gpu else None,
    }


def _slug(text: str) -> str:
    return re.sub(r"[^a-z0-9]+", "-", text.lower()).strip("-")


def fingerprint(machine: dict[str, Any]) -> str:
    """``<cpu>-<cores>c-<gpu or cpu>-<hash>``: readable, and different whenever a fingerprinted
    field is (another torch build, another GPU, another cpuset size)."""
    fields = {k: machine.get(k) for k in FINGERPRINT_FIELDS}
    digest = hashlib.sha256(json.dumps(fields, sort_keys=True).encode()).hexdigest()[:8]
    cpu = _slug(re.sub(r"\((R|TM)\)|CPU|Processor|@", " ", str(fields["cpu_model"]), flags=re.IGNORECASE))[:28]
    gpu = _slug(str(fields["gpu"]).replace("NVIDIA", ""))[:20] if fields["gpu"] else "nogpu"
    return f"{cpu or 'cpu'}-{fields['cores']}c-{gpu}-{digest}"


def machine_differences(a: dict[str, Any], b: dict[str, Any]) -> list[str]:
    """The fingerprinted fields in which two machine records differ, as ``field a -> b``."""
    return [f"{k} {a.get(k)!r} -> {b.get(k)!r}" for k in FINGERPRINT_FIELDS if a.get(k) != b.get(k)]


def describe(machine: dict[str, Any]) -> str:
    """One line: CPU model, flags, cores, GPU, torch/CUDA (printed with every figure)."""
    gpu = f"{machine['gpu']} ({machine['gpu_memory_gb']} GB)" if machine.get("gpu") else "no GPU"
    flags = " ".join(machine.get("cpu_flags") or []) or "none of " + "/".join(CPU_FLAGS)
    cuda = f"CUDA {machine['cuda']}" if machine.get("cuda") else "CPU-only build"
    return (f"{machine['cpu_model']}; {machine['cores']} usable cores; flags {flags}; {gpu}; "
            f"torch {machine['torch']} ({cuda})")


# --- what each constant depends on --------------------------------------------------------------

def _method(cfg: RunConfig) -> dict[str, Any]:
    m = get_method(cfg.method)
    return {"state_type": m.state_type, "reconstruction": m.reconstruction,
            "policy_streams": m.policy_streams, "attention": m.attention}


def env_params(cfg: RunConfig) -> dict[str, Any]:
    """What one env process's step rate depends on: the task, its constructor kwargs (state type,
    pad resolution, placement...), the episode length (resets) and the frame stack."""
    return {"task": cfg.task, "kwargs": env_kwargs(cfg.task, cfg, "train"),
            "max_episode_steps": cfg.env.max_episode_steps, "frame_stack": cfg.train.frame_stack}


def scaling_params(cfg: RunConfig) -> dict[str, Any]:
    """The parallel efficiency of ``n_envs`` env processes depends on the env and how they run."""
    return {**env_params(cfg), "n_envs": cfg.train.n_envs, "vec_env": cfg.env.vec_env,
            "start_method": cfg.env.start_method}


def _network(cfg: RunConfig, device: str, amp: str) -> dict[str, Any]:
    return {"device": device, **_method(cfg), "num_tactile": get_task(cfg.task).num_tactile,
            "model": cfg.model.model_dump(mode="json"), "frame_stack": cfg.train.frame_stack,
            "amp": amp, "threads": cfg.train.torch_threads}


def update_params(cfg: RunConfig, device: str, amp: str | None = None) -> dict[str, Any]:
    """What one minibatch update's samples/s depends on. The action dimension is left out: it sizes
    one linear layer of the head, well under 1% of an update, so insertion (3-D) and door (6-D)
    share a figure."""
    t = cfg.train
    network = _network(cfg, device, amp or t.amp)
    if t.update_threads is not None:  # the update runs at its own thread count (PPOMAE.train)
        network["threads"] = t.update_threads
    return {**network, "batch_size": t.batch_size, "micro_batch": t.micro_batch,
            "update": t.update, "rep_steps": t.rep_steps, "tactile_dtype": t.tactile_dtype,
            "mask_ratio": t.mask_ratio, "rec_loss": t.rec_loss}


def inference_params(cfg: RunConfig, device: str, amp: str | None = None) -> dict[str, Any]:
    """What the rollout's policy forward (one call per vector step, batch ``n_envs``) depends on."""
    return {**_network(cfg, device, amp or cfg.train.amp), "n_envs": cfg.train.n_envs}


def key_of(kind: str, params: dict[str, Any]) -> str:
    return f"{kind}:{hashlib.sha256(json.dumps(params, sort_keys=True, default=str).encode()).hexdigest()[:12]}"


def label(kind: str, params: dict[str, Any]) -> str:
    """A short human name of a constant, e.g. ``update_cuda[m3l-like, dim 256x4, batch 512, bf16]``."""
    if kind == "python_start":
        return "python_start"
    if kind in ("env", "scaling"):
        kw = params["kwargs"]
        pads = kw.get("pad_resolution", "default")
        text = f"{params['task']} {kw.get('state_type')} pads {pads}"
        if params.get("max_episode_steps"):
            text += f", {params['max_episode_steps']}-step episodes"
        if kind == "scaling":
            text += f", {params['n_envs']} {params['vec_env']} envs"
        return f"{kind}[{text}]"
    if kind == "end_to_end":  # scripts/gpu_check.sh: one short training through m3l.run, timed whole
        return (f"end_to_end_{params['device']}[{params['run_id']}, {params['env_steps']:,} env steps, "
                f"{params['n_envs']} envs, {params['amp']}]")
    m = params["model"]
    streams = "all" if params["policy_streams"] == "all" else "image"
    text = (f"{params['state_type']}, policy {streams}, {'mae' if params['reconstruction'] else 'no mae'}, "
            f"{params['num_tactile']} sensor(s), dim {m['dim']}x{m['depth']}, k {params['frame_stack']}")
    if kind == "update":
        text += f", batch {params['batch_size']}" + (", separate" if params["update"] == "separate" else "")
    else:
        text += f", batch {params['n_envs']}"
    text += f", {'bf16' if params['amp'] == 'bf16' else 'fp32'}"
    return f"{kind}_{params['device']}[{text}]"


# --- the file ------------------------------------------------------------------------------------

@dataclass
class Entry:
    """One measured constant: its median and spread over ``n`` timed samples."""

    kind: str  # env | scaling | update | inference | python_start | end_to_end (recorded, not used)
    params: dict[str, Any]
    value: float  # env: steps/s of one process; scaling: fraction; update: samples/s; inference: s/call
    unit: str
    low: float
    high: float
    n: int
    seconds: float  # time spent measuring (warm-up excluded)
    measured_at: str
    spec: str = ""
    extra: dict[str, Any] = field(default_factory=dict)  # build_s, peak_gpu_gb, timer, first_call_s...

    @property
    def key(self) -> str:
        return key_of(self.kind, self.params)

    @property
    def label(self) -> str:
        return label(self.kind, self.params)

    def spread(self) -> str:
        """``101.2 steps/s (95.0-104.3, n=5)``: what a reader needs to judge the figure."""
        return f"{self.value:.4g} {self.unit} ({self.low:.4g}-{self.high:.4g}, n={self.n})"


@dataclass
class Calibration:
    machine: dict[str, Any]
    entries: dict[str, Entry] = field(default_factory=dict)
    path: Path | None = None
    created: str = ""
    updated: str = ""

    @property
    def fingerprint(self) -> str:
        return fingerprint(self.machine)

    def get(self, kind: str, params: dict[str, Any]) -> Entry | None:
        return self.entries.get(key_of(kind, params))

    def add(self, entry: Entry) -> None:
        """A new measurement replaces an older one of the same constant."""
        self.entries[entry.key] = entry

    def to_json(self) -> dict[str, Any]:
        return {"format": FORMAT, "fingerprint": self.fingerprint, "machine": self.machine,
                "created": self.created, "updated": self.updated,
                "constants": [{"name": e.label, **asdict(e)} for e in sorted(
                    self.entries.values(), key=lambda e: (e.kind, e.label))]}

    def save(self, path: str | Path | None = None) -> Path:
        path = Path(path or self.path or DEFAULT_DIR / f"{self.fingerprint}.json")
        path.parent.mkdir(parents=True, exist_ok=True)
        now = now_iso()
        self.created, self.updated, self.path = self.created or now, now, path
        atomic_write_json(path, self.to_json())
        return path

    @classmethod
    def load(cls, path: str | Path) -> Calibration:
        path = Path(path)
        try:
            data = json.loads(path.read_text())
            entries = {}
            for raw in data["constants"]:
                raw = {k: v for k, v in raw.items() if k != "name"}
                entry = Entry(**raw)
                entries[entry.key] = entry
            return cls(data["machine"], entries, path, data.get("created", ""), data.get("updated", ""))
        except (OSError, ValueError, KeyError, TypeError) as err:
            raise CalibrationError(f"{path}: not a calibration file this version reads ({err}); "
                                   "rerun python -m m3l.calibrate") from err


class CalibrationError(ValueError):
    """A calibration file that cannot be read (named with its path)."""


def now_iso() -> str:
    return datetime.datetime.now(datetime.UTC).replace(microsecond=0).isoformat()


def path_for(directory: str | Path, machine: dict[str, Any]) -> Path:
    return Path(directory) / f"{fingerprint(machine)}.json"


def for_this_machine(directory: str | Path = DEFAULT_DIR,
                     machine: dict[str, Any] | None = None) -> tuple[Calibration | None, list[str]]:
    """This machine's calibration in ``directory`` (or None) and what to tell the reader: which
    file is used, or that none matches and which files of other machines were left unused."""
    machine = machine or this_machine()
    path = path_for(directory, machine)
    if path.is_file():
        cal = Calibration.load(path)
        return cal, [f"calibration {path} (this machine, updated {cal.updated or '?'})"]
    notes = [(f"no calibration for this machine in {directory}/ (fingerprint {fingerprint(machine)}): "
              "built-in constants; run python -m m3l.calibrate SPEC here to measure them")]
    for other in sorted(Path(directory).glob("*.json")) if Path(directory).is_dir() else []:
        try:
            foreign = Calibration.load(other)
        except CalibrationError:
            continue
        why = "; ".join(machine_differences(foreign.machine, machine)) or "same fields, other file name"
        notes.append(f"not used: {other} is another machine's ({why})")
    return None, notes


def named(path: str | Path, machine: dict[str, Any] | None = None) -> tuple[Calibration, list[str]]:
    """A calibration file named explicitly (``--calibration``, ``slurm.calibration``); the note says
    whether it is this machine's or which fields of the machine it was measured on differ."""
    cal = Calibration.load(path)
    if machine is None:
        return cal, [f"calibration {path} (measured on {describe(cal.machine)}, updated {cal.updated or '?'})"]
    diffs = machine_differences(cal.machine, machine)
    where = "this machine" if not diffs else "ANOTHER machine: " + "; ".join(diffs)
    return cal, [f"calibration {path} ({where}, updated {cal.updated or '?'})"]
