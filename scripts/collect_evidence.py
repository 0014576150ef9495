"""Copy the small, citable files of an experiment into docs/evidence/<name>/ (never checkpoints).

    python scripts/collect_evidence.py experiments/cpu_insertion.yaml docs/evidence/cpu_insertion \
        --command "python -m m3l.run experiments/cpu_insertion.yaml --stage all"

Per finished run (done.json): train_log.csv, eval.csv, eval.json and config.yaml under <out>/<run_id>/; per experiment:
summary.csv, curves.csv, look.csv, robust.csv and claims.md where the report wrote them, the
learning-curve and look figures (PDF and PNG), the spec itself, the command,
and machine.json (CPU model, core count, the SIMD flags that decide CPU speed, the commit).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import shutil
import subprocess
from pathlib import Path

from m3l.figures.report import figures_dir
from m3l.runs.rundir import RunDir
from m3l.spec.load import load_spec

RUN_FILES = (RunDir.TRAIN_LOG, RunDir.EVAL_CSV, RunDir.EVAL_JSON, RunDir.CONFIG)
EXPERIMENT_FILES = ("summary.csv", "curves.csv", "look.csv", "robust.csv", "claims.md")
FIGURES = ("learning_curves", "look")  # the curves, and whether the policies look over training
FLAGS = ("avx2", "avx512f", "avx512_bf16", "amx_bf16", "amx_tile")


def machine() -> dict:
    model, flags = platform.processor(), set()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
            elif line.startswith("flags"):
                flags = set(line.split(":", 1)[1].split())
    except OSError:
        pass
    commit = subprocess.run(["git", "rev-parse", "HEAD"], check=False, capture_output=True, text=True).stdout.strip()
    return {"cpu_model": model, "cores": os.cpu_count(), "flags": {f: f in flags for f in FLAGS},
            "python": platform.python_version(), "commit_when_collected": commit}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("spec", type=Path)
    parser.add_argument("out", type=Path)
    parser.add_argument("--results-root", type=Path, default=Path("results"))
    parser.add_argument("--figures-dir", type=Path, default=None,
                        help="the --figures-dir the report was given (figures are read from DIR/<experiment>/; "
                             "default: the spec's report.figures_dir)")
    parser.add_argument("--command", required=True, help="the exact command that produced the runs")
    args = parser.parse_args(argv)

    spec = load_spec(args.spec)
    args.out.mkdir(parents=True, exist_ok=True)
    copied = []
    for cfg in spec.runs():
        run_dir = cfg.run_dir(args.results_root)
        if not RunDir(run_dir).done.is_file():  # unfinished (still training, or never started)
            continue
        for name in RUN_FILES:
            if (run_dir / name).is_file():
                dest = args.out / cfg.run_id.replace("/", "_") / name
                dest.parent.mkdir(parents=True, exist_ok=True)
                shutil.copy2(run_dir / name, dest)
                copied.append(dest)
    experiment = args.results_root / spec.experiment
    for name in EXPERIMENT_FILES:
        if (experiment / name).is_file():
            copied.append(Path(shutil.copy2(experiment / name, args.out / name)))
    figures = figures_dir(spec, args.figures_dir)
    for figure in (figures / f"{name}.{suffix}" for name in FIGURES for suffix in ("pdf", "png")):
        if figure.is_file():
            copied.append(Path(shutil.copy2(figure, args.out / figure.name)))
    copied.append(Path(shutil.copy2(args.spec, args.out / args.spec.name)))
    (args.out / "command.txt").write_text(args.command + "\n")
    (args.out / "machine.json").write_text(json.dumps(machine(), indent=2) + "\n")
    print("\n".join(str(p) for p in copied))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
