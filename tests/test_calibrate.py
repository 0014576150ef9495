"""Calibration and the estimates built on it: the machine fingerprint and its files, constants keyed
by what they depend on, the two targets of ``--dry-run``, the cost guard of ``m3l.run``, the
SLURM launcher's checks, the timers (the CUDA one with stand-in events: no GPU here), and the
estimate against a measured run on this machine."""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import sys
import time
from pathlib import Path
from typing import ClassVar

import pytest
import torch
import yaml
from conftest import TINY_MODEL

from m3l import calibrate
from m3l.run import main as run_main
from m3l.runs import calibration as cal_mod
from m3l.runs import cost, launch
from m3l.runs.calibration import Calibration, Entry
from m3l.runs.measure import CudaTimer, PeakMemory, WallTimer, run_timed, timer_for
from m3l.spec.load import load_spec, parse_spec
from m3l.spec.schema import ModelConfig, SlurmConfig

REPO = Path(__file__).resolve().parents[1]
HERE = Path(__file__).resolve().parent
ENV = {**os.environ, "PYTHONPATH": str(REPO), "OMP_NUM_THREADS": "1", "MUJOCO_GL": "egl"}
MACHINE = {"cpu_model": "Test CPU @ 3GHz", "cpu_flags": ["avx2", "fma"], "cores": 4, "gpu": None,
           "gpu_memory_gb": None, "torch": "2.13.0", "cuda": None, "host": "a"}
TRAIN = {"n_envs": 2, "rollout": 64, "batch_size": 32, "n_epochs": 2, "total_steps": 256, "checkpoint_every": 128,
         "torch_threads": 1}


def fake_spec(path: Path | None = None, **train):
    data = {"experiment": "cal", "tasks": ["fake"], "methods": ["m3l"], "seeds": [0],
            "train": {**TRAIN, **train}, "model": TINY_MODEL, "env": {"vec_env": "dummy", "max_episode_steps": 20}}
    if path is not None:
        path.write_text(yaml.safe_dump(data))
    return parse_spec(data)


def entry(kind, params, value, unit, **extra) -> Entry:
    return Entry(kind, params, value, unit, 0.9 * value, 1.1 * value, 5, 1.0, "2026-01-01T00:00:00+00:00",
                 extra=extra)


def calibration_for(machine, runs, device="cpu", *, env=100.0, scaling=0.5, update=50.0, inference=0.01,
                    python_start=2.0, build=1.0) -> Calibration:
    cal = Calibration(dict(machine))
    for cfg in runs:
        cal.add(entry("env", cal_mod.env_params(cfg), env, "steps/s"))
        cal.add(entry("scaling", cal_mod.scaling_params(cfg), scaling, "fraction", build_s=build))
        cal.add(entry("update", cal_mod.update_params(cfg, device), update, "samples/s", build_s=build))
        cal.add(entry("inference", cal_mod.inference_params(cfg, device), inference, "s/step"))
    cal.add(entry("python_start", {}, python_start, "s"))
    return cal


# --- the machine and its files --------------------------------------------------------------------------

def test_the_fingerprint_follows_the_fields_that_decide_speed():
    fp = cal_mod.fingerprint(MACHINE)
    assert fp == cal_mod.fingerprint(dict(MACHINE)) and fp.startswith("test-3ghz-4c-nogpu-")
    assert cal_mod.fingerprint({**MACHINE, "host": "b"}) == fp  # recorded, not fingerprinted
    for change in ({"cores": 10}, {"torch": "2.14.0"}, {"gpu": "NVIDIA H100 80GB HBM3", "gpu_memory_gb": 85.0},
                   {"cpu_flags": ["avx2", "fma", "amx_tile"]}, {"cuda": "12.8"}):
        assert cal_mod.fingerprint({**MACHINE, **change}) != fp, change
    assert "h100" in cal_mod.fingerprint({**MACHINE, "gpu": "NVIDIA H100 80GB HBM3"})
    here = cal_mod.this_machine()
    assert set(cal_mod.FINGERPRINT_FIELDS) <= set(here) and here["cores"] >= 1 and here["torch"] == torch.__version__


def test_constants_are_keyed_by_what_they_depend_on():
    base = parse_spec({"experiment": "k", "tasks": ["insertion", "door", "hand"], "methods": ["m3l"], "seeds": [0]})
    ins, door, hand = base.runs()
    key = cal_mod.key_of
    # the update of insertion and door differs only in the action head: one figure
    assert key("update", cal_mod.update_params(ins, "cuda")) == key("update", cal_mod.update_params(door, "cuda"))
    assert key("update", cal_mod.update_params(ins, "cuda")) != key("update", cal_mod.update_params(hand, "cuda"))
    assert key("update", cal_mod.update_params(ins, "cuda", "bf16")) != key("update", cal_mod.update_params(ins, "cuda"))
    assert key("update", cal_mod.update_params(ins, "cpu")) != key("update", cal_mod.update_params(ins, "cuda"))
    small = load_spec_from({"experiment": "k", "tasks": ["insertion"], "methods": ["m3l"], "seeds": [0],
                            "model": TINY_MODEL, "env": {"pad_resolution": 8}})
    assert key("update", cal_mod.update_params(small, "cuda")) != key("update", cal_mod.update_params(ins, "cuda"))
    assert key("env", cal_mod.env_params(small)) != key("env", cal_mod.env_params(ins))  # 8x8 vs 32x32 pads
    assert key("env", cal_mod.env_params(ins)) != key("env", cal_mod.env_params(door))
    assert cal_mod.label("update", cal_mod.update_params(ins, "cuda", "bf16")).startswith("update_cuda[")
    assert "batch 512" in cal_mod.label("update", cal_mod.update_params(ins, "cuda"))
    assert "pads 8" in cal_mod.label("env", cal_mod.env_params(small))


def load_spec_from(data):
    return parse_spec(data).runs()[0]


def test_a_calibration_file_round_trips_and_merges(tmp_path):
    runs = fake_spec().runs()
    cal = calibration_for(MACHINE, runs)
    path = cal.save(cal_mod.path_for(tmp_path, MACHINE))
    assert path.name == cal_mod.fingerprint(MACHINE) + ".json"
    data = json.loads(path.read_text())
    assert data["fingerprint"] == cal_mod.fingerprint(MACHINE) and data["machine"]["cpu_model"] == MACHINE["cpu_model"]
    assert {c["kind"] for c in data["constants"]} == {"env", "scaling", "update", "inference", "python_start"}
    assert all({"name", "value", "low", "high", "n", "measured_at"} <= set(c) for c in data["constants"])
    back = Calibration.load(path)
    got = back.get("update", cal_mod.update_params(runs[0], "cpu"))
    assert got is not None and got.value == 50.0 and got.extra["build_s"] == 1.0
    back.add(entry("update", cal_mod.update_params(runs[0], "cpu"), 80.0, "samples/s"))  # a new measurement
    back.save()
    assert Calibration.load(path).get("update", cal_mod.update_params(runs[0], "cpu")).value == 80.0
    assert len(Calibration.load(path).entries) == len(cal.entries)
    (tmp_path / "broken.json").write_text("{")
    with pytest.raises(cal_mod.CalibrationError, match="broken.json"):
        Calibration.load(tmp_path / "broken.json")


def test_another_machines_calibration_is_never_used_silently(tmp_path):
    runs = fake_spec().runs()
    other = {**MACHINE, "cores": 64, "gpu": "NVIDIA H100", "gpu_memory_gb": 85.0}
    foreign = calibration_for(other, runs).save(cal_mod.path_for(tmp_path, other))
    found, notes = cal_mod.for_this_machine(tmp_path, MACHINE)
    assert found is None
    assert "no calibration for this machine" in notes[0] and "built-in constants" in notes[0]
    assert any(f"not used: {foreign}" in n and "cores 64 -> 4" in n for n in notes)
    local = cost.local_target(calibration_dir=tmp_path, machine=MACHINE)
    assert local.calibration is None
    text = cost.format_estimate(runs, local)
    assert "not used" in text and "ASSUMED inference_cpu" in text  # the built-ins, marked
    named = cost.local_target(calibration_file=foreign, machine=MACHINE)
    assert named.calibration is not None and "ANOTHER machine" in named.notes[0] and "cores 64 -> 4" in named.notes[0]
    assert f"calibration {foreign} (ANOTHER machine" in cost.format_estimate(runs, named)
    mine = calibration_for(MACHINE, runs).save(cal_mod.path_for(tmp_path, MACHINE))
    own = cost.local_target(calibration_dir=tmp_path, machine=MACHINE)
    assert own.calibration is not None
    assert own.notes == (f"calibration {mine} (this machine, updated {own.calibration.updated})",)


# --- the estimate -----------------------------------------------------------------------------------------

def test_the_estimate_uses_the_figures_measured_for_the_run():
    run = fake_spec().runs()[0]
    cal = calibration_for(MACHINE, [run], env=100.0, scaling=0.5, update=50.0, inference=0.01,
                          python_start=2.0, build=1.5)
    target = cost.Target("local", SlurmConfig(), 0, 4, cal)
    c = cost.run_cost(run, target)
    steps, t = 256, run.train
    assert c.rollout_h * 3600 == pytest.approx(steps / (2 * 100.0 * 0.5) + steps / 2 * 0.01)
    assert c.update_h * 3600 == pytest.approx(steps * t.n_epochs / 50.0)  # no model-size proxy: measured there
    assert c.startup_h * 3600 == pytest.approx(2.0 + 1.5 + 1.5)
    assert c.assumed == () and c.measured == () and {s.origin for s in c.sources} == {"calibrated"}
    assert (c.cpus, c.gpus) == (4, 0) and c.iterations == 4
    # another model size has no figure in this file: the built-in, scaled by the proxy, and said so
    bigger = run.model_copy(update={"model": ModelConfig()})
    other = cost.run_cost(bigger, target)
    assert "update_cpu" in other.measured and other.startup_h == 0
    text = cost.format_estimate([bigger], target)
    assert "built-in, measured on the reference VM, not on this target: " in text and "update_cpu = 9.1" in text
    # --throughput still wins over a calibrated figure (a built-in name: the paper model's rate)
    given = cost.run_cost(run, target, {"update_cpu": 100.0})
    assert given.update_h * 3600 == pytest.approx(steps * t.n_epochs / (100.0 / cost._model_scale(run)))
    assert [s.origin for s in given.sources if s.name == "update_cpu"] == ["given"]


def test_without_calibration_the_fallback_knows_the_cores_and_marks_the_assumptions():
    paper = parse_spec({"experiment": "paper", "tasks": ["insertion"], "methods": ["m3l"], "seeds": [0]}).runs()
    laptop = cost.Target("local", SlurmConfig(), 0, 2)
    node = cost.Target("slurm", SlurmConfig(), 1)
    here, there = cost.run_cost(paper[0], laptop), cost.run_cost(paper[0], node)
    env_h = 3e6 / (8 * cost.THROUGHPUT["env_insertion_vision_and_touch"].value * 0.8) / 3600
    assert here.rollout_h - 3e6 / 8 * cost.THROUGHPUT["inference_cpu"].value / 3600 == pytest.approx(4 * env_h)
    assert here.wall_h > 24 * 30 and there.wall_h < 24  # weeks on 2 CPU cores, hours on a GPU node
    assert {"update_gpu", "inference_gpu", "env_scaling"} <= set(there.assumed)
    text = cost.format_estimates(paper, laptop, node)
    assert "estimate for this machine (2 cores, no GPU" in text and "estimate for one SLURM allocation" in text
    assert text.index("this machine") < text.index("SLURM allocation")
    assert "ASSUMED update_gpu" in text and "x 0.25 for 8 envs on 2 cores" in text
    assert "days" in text  # ~40 days reads as such, not as 951.9 h alone


def test_dry_run_estimates_here_and_on_the_allocation(tmp_path, capsys):
    spec = tmp_path / "paper.yaml"
    spec.write_text(yaml.safe_dump({"experiment": "paper", "tasks": ["insertion"], "methods": ["m3l"], "seeds": [0]}))
    empty = tmp_path / "no_calibration"
    assert run_main([str(spec), "--dry-run", "--results-root", str(tmp_path / "r"), "--calibration-dir", str(empty)]) == 0
    err = capsys.readouterr().err
    assert err.index("cost: estimate for this machine") < err.index("cost: estimate for one SLURM allocation")
    assert "no calibration for this machine" in err and "no slurm.calibration" in err
    assert run_main([str(spec), "--dry-run", "--launcher", "slurm", "--calibration-dir", str(empty)]) == 0
    err = capsys.readouterr().err
    assert err.index("cost: estimate for one SLURM allocation") < err.index("cost: estimate for this machine")
    # a node's calibration named in the spec: the allocation's estimate uses it and names it
    runs = load_spec(spec).runs()
    node = {**MACHINE, "cores": 10, "gpu": "NVIDIA H100", "gpu_memory_gb": 85.0, "cuda": "12.8"}
    file = calibration_for(node, runs, "cuda", update=1500.0).save(tmp_path / "node.json")
    assert run_main([str(spec), "--dry-run", "--launcher", "slurm", f"slurm.calibration={file}",
                     "--calibration-dir", str(empty)]) == 0
    err = capsys.readouterr().err
    block = err.split("cost: estimate for this machine")[0]
    assert f"calibration {file} (measured on Test CPU @ 3GHz" in block and "NVIDIA H100" in block
    assert "calibrated update_cuda[" in block and "1500 samples/s" in block and "ASSUMED update_gpu" not in block
    (tmp_path / "bad.json").write_text("[]")
    assert run_main([str(spec), "--dry-run", "--calibration", str(tmp_path / "bad.json")]) == 2
    assert "bad.json: not a calibration file" in capsys.readouterr().err


# --- the cost guard ---------------------------------------------------------------------------------------

def test_the_guard_refuses_the_paper_on_this_machine_within_seconds(tmp_path):
    root = tmp_path / "results"
    start = time.monotonic()
    out = subprocess.run([sys.executable, "-m", "m3l.run", str(REPO / "experiments" / "paper.yaml"), "--results-root",
                          str(root), "--calibration-dir", str(tmp_path / "none")], env=ENV, capture_output=True,
                         text=True, timeout=120, check=False)
    took = time.monotonic() - start
    assert out.returncode == cost.EXIT_COST, out.stderr[-3000:]
    assert took < 60, took  # python start + the estimate; no env or learner is built
    assert not root.exists()
    err = out.stderr
    assert err.index("cost: estimate for this machine") < err.index("error: refusing to start")
    assert "add --yes" in err and "--launcher slurm" in err and "snakemake --profile profiles/slurm" in err
    assert "python -m m3l.calibrate" in err and "Traceback" not in err
    # the 75 runs of the paper, one after another on these cores
    hours = float(re.search(r"training the 75 run\(s\) left would take ~([\d,.]+) h", err)[1].replace(",", ""))
    assert hours > 24


def test_the_threshold_is_settable_and_yes_passes_it(tmp_path, capsys):
    spec = tmp_path / "spec.yaml"
    fake_spec(spec, total_steps=64, rollout=32, checkpoint_every=32)
    root = tmp_path / "results"
    common = [str(spec), "--results-root", str(root), "--no-progress", "--calibration-dir", str(tmp_path / "c")]
    assert run_main([*common, "--max-hours", "1e-9"]) == cost.EXIT_COST
    assert "over --max-hours 1e-09" in capsys.readouterr().err and not root.exists()
    assert run_main([*common, "--max-hours", "1e-9", "--yes"]) == 0
    err = capsys.readouterr().err
    assert "starting anyway (--yes)" in err and (root / "cal" / "fake" / "m3l" / "seed0" / "done.json").is_file()
    assert run_main(common) == 0  # a tiny spec is far under 24 h: no flag needed
    assert "cost: 0 run(s) to train (1 done)" in capsys.readouterr().err


@pytest.mark.skipif(shutil.which("snakemake") is None, reason="snakemake not installed")
def test_snakemakes_train_jobs_pass_the_guard(tmp_path):
    """A train job of the DAG runs even where this machine's estimate is over the threshold (here
    made so by a calibration that claims a glacial update), while the same run through m3l.run
    alone is refused: the DAG, not the guard, decides where its jobs run."""
    work = tmp_path / "work"
    work.mkdir()
    spec = fake_spec(tmp_path / "spec.yaml", total_steps=64, rollout=32, checkpoint_every=32)
    calibration_for(cal_mod.this_machine(), spec.runs(), update=1e-6).save(
        cal_mod.path_for(work / "calibration", cal_mod.this_machine()))
    alone = subprocess.run([sys.executable, str(HERE / "with_fakes.py"), "m3l.run", str(tmp_path / "spec.yaml"),
                            "--results-root", "results", "--no-progress"], cwd=work, env=ENV, capture_output=True,
                           text=True, timeout=300, check=False)
    assert alone.returncode == cost.EXIT_COST, alone.stderr[-3000:]
    target = "results/cal/fake/m3l/seed0/done.json"
    dag = subprocess.run(["snakemake", target, "-s", str(REPO / "Snakefile"), "--directory", str(work), "--cores", "1",
                          "--config", f"spec={tmp_path / 'spec.yaml'}", "results_root=results",
                          f"launcher={sys.executable} {HERE / 'with_fakes.py'}", f"preload={HERE / 'with_fakes.py'}"],
                         env=ENV, capture_output=True, text=True, timeout=600, check=False)
    log = (work / "results" / "logs" / "cal" / "fake" / "m3l" / "seed0" / "train.log")
    assert dag.returncode == 0, (dag.stdout + dag.stderr)[-4000:] + (log.read_text() if log.exists() else "")
    assert (work / target).is_file()
    assert "starting anyway (--yes)" in log.read_text()


# --- the SLURM launcher reads the allocation's calibration ---------------------------------------------------

def test_launch_warns_where_the_slurm_block_will_not_hold(tmp_path):
    runs = fake_spec().runs()
    slow = calibration_for(MACHINE, runs, update=0.01).save(tmp_path / "node.json")  # ~14 h per run
    slurm = SlurmConfig(gpus=0, time_min=60, max_requeues=3, signal_delay_s=60, calibration=str(slow))
    lines = launch.allocation_checks(runs, slurm, tmp_path)
    text = "\n".join(lines)
    assert f"calibration {slow} (measured on Test CPU" in text and "calibrated update_cpu[" in text
    assert "slurm.max_requeues=3" in text and "raise slurm.time_min or slurm.max_requeues" in text
    assert "more than the 30 s that slurm.signal_delay_s=60 leaves" in text
    fast = calibration_for(MACHINE, runs, update=1e4).save(tmp_path / "fast.json")
    ok = launch.allocation_checks(runs, slurm.model_copy(update={"calibration": str(fast)}), tmp_path)
    assert not [line for line in ok if line.startswith("warning")]


# --- timers and the command ------------------------------------------------------------------------------

class FakeEvent:
    log: ClassVar[list[str]] = []

    def __init__(self):
        self.at = None

    def record(self):
        FakeEvent.log.append("record")
        self.at = len(FakeEvent.log)

    def elapsed_time(self, end):
        return 250.0 * (end.at - self.at)  # milliseconds, as torch.cuda.Event reports


def test_the_cuda_timer_synchronises_and_reads_events_in_seconds():
    FakeEvent.log = []
    timer = CudaTimer("cuda:0", event=FakeEvent, synchronize=lambda: FakeEvent.log.append("sync"))
    with timer:
        FakeEvent.log.append("work")
    assert FakeEvent.log == ["sync", "record", "work", "record", "sync"]  # the work lies between synced events
    assert timer.seconds == pytest.approx(0.5) and timer.wall_seconds >= 0
    assert isinstance(timer_for("cuda:1")(), CudaTimer) and timer_for("cpu") is WallTimer
    with WallTimer() as wall:
        time.sleep(0.05)
    assert 0.04 < wall.seconds < 1.0
    with PeakMemory("cpu") as peak:
        pass
    assert peak.gb is None  # no per-block peak on the CPU


def test_rates_come_in_chunks_with_a_spread():
    calls = []

    def step():
        calls.append(1)
        time.sleep(0.001)
        return 2

    rates = run_timed(step, units=50, chunks=5)
    assert rates.units == 2 * len(calls) and len(rates.chunk_rates) == 5
    assert rates.low <= rates.rate <= rates.high
    slow = run_timed(lambda: time.sleep(0.05) or 1, seconds=0.01, chunks=3)  # slower than a chunk: one call each
    assert slow.units == 3


def test_the_plan_measures_each_constant_once():
    paper = parse_spec({"experiment": "p", "tasks": ["insertion", "door", "hand"],
                        "methods": ["m3l", "m3l_vision_policy", "sequential", "vision_only", "end_to_end"],
                        "n_seeds": 5}).runs()
    jobs = calibrate.plan(paper, "cuda", "both")
    kinds = [j.kind for j in jobs]
    # 3 tasks x 2 observation types; the update: (insertion = door, hand) x 5 methods x fp32/bf16
    assert kinds.count("env") == 6 and kinds.count("scaling") == 6 and kinds.count("python_start") == 1
    assert kinds.count("update") == 20 and kinds.count("inference") == 20
    assert kinds.count("update") == 2 * len([j for j in calibrate.plan(paper, "cuda", "spec") if j.kind == "update"])
    assert kinds == sorted(kinds, key=calibrate.KINDS.index)  # envs before the scaling that divides by them


def test_calibrate_refuses_cuda_without_a_gpu(tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    spec = tmp_path / "spec.yaml"
    fake_spec(spec)
    assert calibrate.main([str(spec), "--device", "cuda", "--calibration-dir", str(tmp_path / "cal")]) == 2
    err = capsys.readouterr().err
    assert "--device is 'cuda'" in err and "ASSUMED" in err and not (tmp_path / "cal").exists()
    assert calibrate.main([str(spec), "--only", "env,gpu"]) == 2
    assert "unknown ['gpu']" in capsys.readouterr().err


# --- the estimate against a real run ---------------------------------------------------------------------

def test_the_estimate_is_within_a_factor_2_of_a_measured_run(tmp_path):
    """Calibrate for a tiny spec on the real insertion env (8x8 pads, 2 env processes), then train
    it: the estimate from that calibration must be within 2x of the run's measured wall time (the
    whole ``python -m m3l.run`` process, start-up included)."""
    spec = tmp_path / "tiny.yaml"
    spec.write_text(yaml.safe_dump({
        "experiment": "tiny", "tasks": ["insertion"], "methods": ["m3l"], "seeds": [0],
        "train": {"n_envs": 2, "rollout": 128, "batch_size": 64, "n_epochs": 2, "total_steps": 1024,
                  "checkpoint_every": 512, "torch_threads": 1},
        # the fast look (calibration keys on it like any env kwarg): the release's shadow passes
        # would make both the calibration and the run minutes longer on a CPU rasteriser
        "model": TINY_MODEL, "env": {"pad_resolution": 8, "max_episode_steps": 50, "kwargs": {"look": "fast"}}}))
    cal_dir = tmp_path / "calibration"
    out = subprocess.run([sys.executable, "-m", "m3l.calibrate", str(spec), "--seconds", "2", "--calibration-dir",
                          str(cal_dir)], env=ENV, capture_output=True, text=True, timeout=600, check=False)
    assert out.returncode == 0, out.stderr[-3000:]
    assert "[5/5] inference_cpu[" in out.stderr  # progress, one line per constant
    path = Path(out.stdout.strip())
    assert path.parent == cal_dir and path.name == cal_mod.fingerprint(cal_mod.this_machine()) + ".json"
    data = json.loads(path.read_text())
    assert {"cpu_model", "cpu_flags", "cores", "gpu", "gpu_memory_gb", "torch", "cuda"} <= set(data["machine"])
    for c in data["constants"]:
        assert c["n"] >= 1 and c["low"] <= c["value"] <= c["high"], c
    root = tmp_path / "results"
    start = time.monotonic()
    run = subprocess.run([sys.executable, "-m", "m3l.run", str(spec), "--results-root", str(root), "--no-progress",
                          "--calibration-dir", str(cal_dir)], env=ENV, capture_output=True, text=True, timeout=600,
                         check=False)
    measured = time.monotonic() - start
    assert run.returncode == 0, run.stderr[-3000:]
    assert f"calibration {path} (this machine" in run.stderr  # the guard's estimate names its file
    est = cost.run_cost(load_spec(spec).runs()[0], cost.local_target(calibration_dir=cal_dir))
    assert {s.origin for s in est.sources} == {"calibrated"} and est.startup_h > 0
    ratio = measured / (3600 * est.wall_h)
    print(f"measured {measured:.1f} s, estimated {3600 * est.wall_h:.1f} s (rollout {3600 * est.rollout_h:.1f}, "
          f"update {3600 * est.update_h:.1f}, start-up {3600 * est.startup_h:.1f}): ratio {ratio:.2f}")
    assert 0.5 <= ratio <= 2.0
