"""The Python half of ``scripts/gpu_check.sh``: the node's versions, and the report at the end.

``require-cuda`` exits non-zero with one line where torch sees no CUDA device (before the shell
script creates anything); ``cpu-overrides`` prints the tiny sizes of ``--cpu``; ``versions``
prints the node; ``report`` prints what the check
measured, records the end-to-end training time in the calibration file, and prints the cost of
the spec's runs from that file next to the built-in constants.

The calibrated estimate is made exactly as the cost model makes it for a cluster job: a SLURM
target whose ``slurm.calibration`` names the file (:func:`m3l.runs.cost.slurm_target`), so what
this prints is what ``python -m m3l.run SPEC --launcher slurm --dry-run slurm.calibration=FILE``
will say.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import warnings
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


# --cpu: the paper's spec at tiny sizes (one insertion x M3L run, the tests' model, 8x8 pads), so
# that the whole sequence runs in minutes on two cores; rollouts of 32 env steps.
CPU_ROLLOUT = 32
CPU_OVERRIDES = [
    "tasks=[insertion]", "methods=[m3l]", "n_seeds=1", "train.device=cpu", "slurm.gpus=0",
    "train.torch_threads=1", "train.n_envs=2", f"train.rollout={CPU_ROLLOUT}", "train.batch_size=16",
    "train.n_epochs=1", "env.pad_resolution=8", "env.max_episode_steps=20", "model.dim=16", "model.depth=1",
    "model.heads=2", "model.mlp_dim=32", "model.decoder_dim=16", "model.decoder_depth=1", "model.decoder_heads=2",
    "model.decoder_mlp_dim=32", "model.policy_layers=1", "model.net_arch=[16,16]",
]


def require_cuda() -> int:
    warnings.simplefilter("ignore")  # torch's "CUDA initialization" warning is not the one line
    import torch

    if torch.cuda.is_available():
        return 0
    build = f"a CUDA {torch.version.cuda} build" if torch.version.cuda else "a CPU-only build"
    print(f"gpu_check: no CUDA device visible (torch {torch.__version__}, {build}); run it on a GPU node, "
          "or with --cpu for the tiny check on the CPU. Nothing was created.", file=sys.stderr)
    return 1


def table(rows: list[tuple[str, ...]], header: tuple[str, ...]) -> str:
    """A plain-text table: columns padded to their widest cell, the first left-aligned."""
    cells = [header, *rows]
    widths = [max(len(str(r[i])) for r in cells) for i in range(len(header))]
    lines = ["  ".join(str(c).ljust(w) if i == 0 else str(c).rjust(w)
                       for i, (c, w) in enumerate(zip(r, widths, strict=True))) for r in cells]
    lines.insert(1, "  ".join("-" * w for w in widths))
    return "\n".join(lines)


def versions() -> int:
    import mujoco
    import torch

    from m3l.runs import calibration as cal_mod

    m = cal_mod.this_machine()
    gpu = "none (CPU check)"
    if m["gpu"]:
        cap = ".".join(map(str, torch.cuda.get_device_capability(0)))
        gpu = f"{m['gpu']}, {m['gpu_memory_gb']} GB, compute capability {cap}"
    rows = [("GPU", gpu), ("NVIDIA driver", m.get("gpu_driver") or "-"),
            ("torch", m["torch"]), ("CUDA (torch's build)", m["cuda"] or "CPU-only build"),
            ("cuDNN", str(m.get("cudnn") or "-")),
            ("bf16 on the GPU", str(torch.cuda.is_bf16_supported()) if m["gpu"] else "-"),
            ("CPU", f"{m['cpu_model']} ({' '.join(m['cpu_flags']) or 'no AVX2/AVX-512/AMX'})"),
            ("cores", f"{m['cores']} usable of {m['node_cores']} on the node"),
            ("MuJoCo", f"{mujoco.__version__}, MUJOCO_GL={m['mujoco_gl']}"),
            ("fingerprint", cal_mod.fingerprint(m))]
    print(table(rows, ("what", "this node")))
    return 0


def measured_rows(cal: Any, runs: list[Any], device: str) -> list[tuple[str, ...]]:
    """One row per env and scaling constant; updates and forwards summarised per precision (the
    median over the spec's networks and their range), since the paper has twenty of each."""
    from m3l.calibrate import plan

    rows: list[tuple[str, ...]] = []
    grouped: dict[tuple[str, str], list[Any]] = {}
    for job in plan(runs, device, "both" if device == "cuda" else "spec"):
        entry = cal.get(job.kind, job.params)
        if entry is None:
            rows.append((job.label, "not measured", ""))
        elif job.kind in ("update", "inference"):
            grouped.setdefault((job.kind, job.params["amp"]), []).append(entry)
        else:
            extra = f"{entry.extra['steps_per_s']:.4g} steps/s in all" if job.kind == "scaling" else ""
            rows.append((job.label, entry.spread(), extra))
    for (kind, amp), entries in grouped.items():
        values = [e.value for e in entries]
        memory = [e.extra["peak_gpu_gb"] for e in entries if "peak_gpu_gb" in e.extra]
        extra = f"peak GPU memory {max(memory):.3g} GB" if memory else ""
        rows.append((f"{kind}_{device} [{len(entries)} network(s), {'bf16' if amp == 'bf16' else 'fp32'}]",
                     f"{statistics.median(values):.4g} {entries[0].unit} ({min(values):.4g}-{max(values):.4g})",
                     extra))
    return rows


def _hours(h: float) -> str:
    return f"{h * 60:.1f} min" if h < 1 else f"{h:,.1f} h"


def estimate_rows(runs: list[Any], slurm: Any, cal_path: Path) -> list[tuple[str, ...]]:
    """Each task's first run, the longest run and the whole spec: built-in against calibrated."""
    from m3l.runs import cost

    builtin = cost.estimate(runs, cost.slurm_target(slurm.model_copy(update={"calibration": None})))
    calibrated = cost.estimate(runs, cost.slurm_target(slurm.model_copy(update={"calibration": str(cal_path)})))
    rows: list[tuple[str, ...]] = []
    seen: set[str] = set()
    for b, c in zip(builtin.costs, calibrated.costs, strict=True):
        task = b.run_id.split("/")[0]
        if task not in seen:
            seen.add(task)
            rows.append((f"one run: {b.run_id} ({b.env_steps:,} env steps)", _hours(b.wall_h), _hours(c.wall_h)))
    rows += [("longest run", _hours(builtin.longest_h), _hours(calibrated.longest_h)),
             (f"all {len(runs)} run(s): GPU-hours", f"{sum(x.gpu_h for x in builtin.todo):,.0f}",
              f"{sum(x.gpu_h for x in calibrated.todo):,.0f}"),
             (f"all {len(runs)} run(s): CPU-hours", f"{sum(x.cpu_h for x in builtin.todo):,.0f}",
              f"{sum(x.cpu_h for x in calibrated.todo):,.0f}")]
    origins = [{s.origin for c in est.todo for s in c.sources} for est in (builtin, calibrated)]
    rows.append(("constants", ", ".join(sorted(origins[0])), ", ".join(sorted(origins[1]))))
    return rows


def record_end_to_end(cal: Any, cfg: Any, run_root: Path, wall: float, spec: str) -> tuple[str, ...]:
    """The trained run's time against its own estimate from the file, kept in the file (a kind the
    estimate does not read: the record of what this node did end to end)."""
    import json

    from m3l.runs import calibration as cal_mod
    from m3l.runs import cost
    from m3l.runs.rundir import RunDir

    done_path = RunDir(cfg.run_dir(run_root)).done
    if not done_path.is_file():
        raise SystemExit(f"gpu_check: {cfg.run_id} did not finish: no {done_path}")
    steps = json.loads(done_path.read_text())["env_steps"]
    est = cost.run_cost(cfg, cost.local_target(calibration_file=cal.path))
    device = "cuda" if est.gpus else "cpu"
    params = {"run_id": cfg.run_id, "device": device, "env_steps": steps, "n_envs": cfg.train.n_envs,
              "amp": cfg.train.amp, "config_hash": cfg.config_hash()}
    estimate_s = est.wall_h * 3600
    cal.add(cal_mod.Entry("end_to_end", params, steps / wall, "env steps/s", steps / wall, steps / wall, 1,
                          round(wall, 3), cal_mod.now_iso(), spec, extra={
                              "wall_s": round(wall, 3), "estimate_s": round(estimate_s, 3),
                              "estimate_sources": sorted({s.origin for s in est.sources})}))
    cal.save()
    return (cal_mod.label("end_to_end", params), f"{wall:.1f} s wall, {steps / wall:.4g} env steps/s",
            f"estimate {estimate_s:.1f} s ({wall / estimate_s:.2f}x)")


def report(args: argparse.Namespace) -> int:
    from m3l.runs.calibration import Calibration
    from m3l.spec.load import load_spec, select

    spec = load_spec(args.spec, args.overrides)
    runs = spec.runs()
    (trained,) = select(load_spec(args.spec, args.train).runs(), [args.run])
    cal = Calibration.load(args.calibration)
    device = "cuda" if cal.machine.get("gpu") and trained.train.device != "cpu" else "cpu"
    rows = measured_rows(cal, runs, device)
    rows.append(record_end_to_end(cal, trained, args.run_dir, args.wall, str(args.spec)))
    print(f"measured on this node ({cal.path}):")
    print(table(rows, ("constant", "value (range)", "")))
    print(f"\nestimate of {args.spec} ({spec.experiment}) for one SLURM allocation per run "
          f"({spec.slurm.gpus} GPU):")
    print(table(estimate_rows(runs, spec.slurm, cal.path), ("", "built-in constants", "this calibration")))
    print(f"\nthe cost model reads it: slurm.calibration: {cal.path} in the spec (or slurm.calibration="
          f"{cal.path} after it on the command line); python -m m3l.run here finds it by its fingerprint")
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="scripts/gpu_check.py", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)
    sub.add_parser("require-cuda")
    sub.add_parser("cpu-overrides")
    sub.add_parser("versions")
    rep = sub.add_parser("report")
    rep.add_argument("--calibration", type=Path, required=True)
    rep.add_argument("--spec", type=Path, required=True)
    rep.add_argument("--run", required=True, help="the run that was trained")
    rep.add_argument("--run-dir", type=Path, required=True, help="the results root it was trained into")
    rep.add_argument("--wall", type=float, required=True, help="its wall time in seconds")
    rep.add_argument("--train", nargs="*", default=[], help="the overrides it was trained with")
    rep.add_argument("overrides", nargs="*", help="the overrides of the estimated spec")
    args = parser.parse_args(argv)
    if args.command == "require-cuda":
        return require_cuda()
    if args.command == "cpu-overrides":
        print("\n".join(CPU_OVERRIDES))
        return 0
    if args.command == "versions":
        return versions()
    return report(args)


if __name__ == "__main__":
    sys.exit(main())
