#!/usr/bin/env bash
# CI's smoke DAG: experiments/smoke.yaml (+ smoke_framestack.yaml) through the whole Snakefile,
# train -> evaluate -> aggregate -> claims -> every figure, then checks the outputs:
#   * every figure of the spec exists and is a valid PDF (header %PDF-, trailer %%EOF), in
#     figures/<experiment>/ and, as its copy, at the bare path figures/<name>.pdf;
#   * results/smoke/summary.csv has a row for every task x method x condition of the spec.
#
#   bash scripts/smoke_dag.sh [OUT_DIR]
#
# OUT_DIR (default: the repository root) is Snakemake's working directory: results land in
# OUT_DIR/results/smoke*/ and figures in OUT_DIR/figures/<experiment>/ (figures/smoke/). Extra
# Snakemake arguments can be given in SNAKEMAKE_ARGS (e.g. "--forceall"). Prints the DAG's wall time.
set -euo pipefail
REPO="$(cd "$(dirname "$0")/.." && pwd)"
OUT="$(mkdir -p "${1:-$REPO}" && cd "${1:-$REPO}" && pwd)"
SPEC="${SMOKE_SPEC:-$REPO/experiments/smoke.yaml}"
export MUJOCO_GL="${MUJOCO_GL:-egl}"
cd "$REPO" && source scripts/_python.sh && cd - >/dev/null
CORES="${CORES:-2}"

start=$(date +%s)
# targets before --config: --config consumes every following key=value word
"$PYTHON" -m snakemake all -s "$REPO/Snakefile" --directory "$OUT" --cores "$CORES" --rerun-incomplete \
    --printshellcmds --show-failed-logs ${SNAKEMAKE_ARGS:-} \
    --config spec="$SPEC" results_root=results figures_dir=figures
end=$(date +%s)
echo "smoke DAG wall time: $((end - start)) s"

"$PYTHON" - "$SPEC" "$OUT" <<'PY'
import sys
from pathlib import Path

import pandas as pd

from m3l.figures import report as rp
from m3l.spec.load import load_spec

spec_path, out = Path(sys.argv[1]), Path(sys.argv[2])
spec = load_spec(spec_path)
problems = []
for name in rp.figure_names(spec):
    pdf = rp.figures_dir(spec, out / "figures") / f"{name}.pdf"  # figures/<experiment>/
    data = pdf.read_bytes() if pdf.is_file() else b""
    if not (data.startswith(b"%PDF-") and b"%%EOF" in data[-1024:]):
        problems.append(f"{pdf}: missing or not a valid PDF")
    bare = out / "figures" / f"{name}.pdf"  # the configured experiment's figure at the card's path
    if not bare.is_file() or bare.read_bytes() != data:
        problems.append(f"{bare}: missing or not a copy of {pdf}")
summary = pd.read_csv(out / "results" / spec.experiment / "summary.csv")
have = set(zip(summary["task"], summary["method"], summary["condition"]))
for task in spec.tasks:
    for method in spec.methods:
        for condition in spec.eval.conditions:
            if (task, method, condition) not in have:
                problems.append(f"summary.csv: no row for {task} x {method} x {condition}")
fs = rp.frame_stack_spec_path(spec, spec_path)
if fs is not None:
    fs_summary = pd.read_csv(out / "results" / load_spec(fs).experiment / "summary.csv")
    if fs_summary["frame_stack"].nunique() < 2:
        problems.append("frame-stack summary.csv: fewer than 2 frame-stack values")
if problems:
    print("smoke DAG check FAILED:\n  " + "\n  ".join(problems))
    sys.exit(1)
n = len(spec.tasks) * len(spec.methods) * len(spec.eval.conditions)
print(f"smoke DAG check passed: {len(rp.figure_names(spec))} figures are valid PDFs (and at their bare paths); "
      f"summary.csv has all {n} task x method x condition rows")
PY
