"""scripts/gpu_check.sh: refused where there is no CUDA, and its whole sequence with --cpu.

The GPU path cannot run here; ``--cpu`` runs the same commands at tiny sizes (calibrate, train
through ``m3l.run``, report), so what breaks there breaks here first. Both run in temp dirs and
must leave nothing behind but the calibration file.
"""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch

REPO = Path(__file__).resolve().parents[1]
SCRIPT = REPO / "scripts" / "gpu_check.sh"
sys.path.insert(0, str(REPO / "scripts"))

import gpu_check


def run_check(tmp_path: Path, *args: str, timeout: int = 600) -> tuple[subprocess.CompletedProcess, Path, Path]:
    temp, cal = tmp_path / "tmp", tmp_path / "cal"
    temp.mkdir()
    env = {**os.environ, "TMPDIR": str(temp), "PYTHON": sys.executable, "MUJOCO_GL": "egl"}
    proc = subprocess.run(["bash", str(SCRIPT), *args, "--calibration-dir", str(cal)], capture_output=True,
                          text=True, timeout=timeout, env=env, cwd=tmp_path, check=False)
    return proc, temp, cal


@pytest.mark.skipif(torch.cuda.is_available(), reason="this machine has CUDA: the refusal cannot happen")
def test_without_cuda_it_refuses_in_one_line_before_creating_anything(tmp_path):
    results = sorted((REPO / "results").iterdir())
    proc, temp, cal = run_check(tmp_path, timeout=120)
    assert proc.returncode == 3, proc.stdout + proc.stderr
    assert proc.stdout == "" and len(proc.stderr.strip().splitlines()) == 1, proc.stderr
    assert "no CUDA device" in proc.stderr and "--cpu" in proc.stderr
    assert not cal.exists() and not list(temp.iterdir())
    assert sorted((REPO / "results").iterdir()) == results


def test_cpu_check_calibrates_trains_reports_and_cleans_up(tmp_path):
    from m3l.runs import cost
    from m3l.runs.calibration import Calibration
    from m3l.spec.load import load_spec

    results = sorted((REPO / "results").iterdir())
    t0 = time.perf_counter()
    proc, temp, cal = run_check(tmp_path, "--cpu")
    wall = time.perf_counter() - t0
    out = proc.stdout + proc.stderr
    assert proc.returncode == 0, out[-6000:]
    # nothing left behind: the run, the children's temp files; the repository's results untouched
    assert not list(temp.iterdir()), list(temp.iterdir())
    assert sorted((REPO / "results").iterdir()) == results
    (path,) = cal.glob("*.json")
    assert f"calibration file: {path}" in out
    data = Calibration.load(path)
    kinds = {e.kind for e in data.entries.values()}
    assert kinds == {"python_start", "env", "scaling", "update", "inference", "end_to_end"}, kinds
    (e2e,) = [e for e in data.entries.values() if e.kind == "end_to_end"]
    assert e2e.params["env_steps"] == 2 * gpu_check.CPU_ROLLOUT and 0 < e2e.extra["wall_s"] < wall
    assert e2e.extra["estimate_s"] > 0 and e2e.extra["estimate_sources"] == ["calibrated"]
    # the cost model reads the file as slurm.calibration: every constant of the run is from it
    spec = load_spec(REPO / "experiments" / "paper.yaml", gpu_check.CPU_OVERRIDES)
    target = cost.slurm_target(spec.slurm.model_copy(update={"calibration": str(path)}))
    (run,) = spec.runs()
    origins = {s.name: s.origin for s in cost.run_cost(run, target).sources}
    assert set(origins.values()) == {"calibrated"} and len(origins) == 4, origins
    # the report: the measured table, the estimates side by side, where the file goes
    assert "end_to_end_cpu[insertion/m3l/seed0" in out and "python_start" in out
    constants = next(line for line in out.splitlines() if line.startswith("constants"))
    assert constants.split()[-1] == "calibrated" and "assumed" in constants, constants
    assert f"slurm.calibration: {path}" in out


def test_a_gpu_calibration_of_the_paper_is_every_constant_its_cluster_estimate_reads(tmp_path):
    """The GPU path cannot run here, so its join is checked on a file made as m3l.calibrate makes
    it on a GPU node (its plan: every constant of the paper, fp32 and bf16): the report finds each
    one, and the cluster estimate of all 75 runs through slurm.calibration uses no built-in."""
    from m3l.calibrate import plan
    from m3l.runs.calibration import Calibration, Entry, now_iso
    from m3l.spec.load import load_spec

    spec = load_spec(REPO / "experiments" / "paper.yaml")
    runs = spec.runs()
    machine = {"cpu_model": "Test CPU", "cpu_flags": ["avx2"], "cores": 16, "gpu": "NVIDIA H100 80GB HBM3",
               "gpu_memory_gb": 85.0, "torch": "2.13.0", "cuda": "12.8", "node_cores": 16}
    cal = Calibration(machine, path=tmp_path / "h100.json")
    values = {"python_start": 3.0, "env": 50.0, "scaling": 0.9, "update": 4000.0, "inference": 0.003}
    for job in plan(runs, "cuda", "both"):
        v = values[job.kind]
        cal.add(Entry(job.kind, job.params, v, "unit", v, v, 1, 1.0, now_iso(),
                      extra={"build_s": 1.0, "steps_per_s": 360.0, "peak_gpu_gb": 12.0}))
    path = cal.save()
    rows = gpu_check.measured_rows(Calibration.load(path), runs, "cuda")
    assert rows and not [r for r in rows if r[1] == "not measured"], rows
    assert {r[0] for r in rows} >= {"update_cuda [10 network(s), bf16]", "update_cuda [10 network(s), fp32]"}
    estimate = gpu_check.estimate_rows(runs, spec.slurm, path)
    assert estimate[-1] == ("constants", "assumed, built-in", "calibrated"), estimate
    (gpu_hours,) = [r for r in estimate if r[0] == "all 75 run(s): GPU-hours"]
    assert gpu_hours[1] != gpu_hours[2]
