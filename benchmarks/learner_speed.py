"""End-to-end env steps/s of a CPU-scale spec, this tree's code against a baseline commit, in turns.

Each round trains one iteration (one rollout, then one ``train()``) of the spec's run in a fresh
process, first with the baseline's code and then with this tree's, so that whatever else loads
the machine falls on both alike; the figure is the ratio of their medians. The baseline is a git
commit checked out into a temporary worktree (or ``--baseline-dir``, an existing checkout). Both
sides build the learner from *this* tree's spec file, through their own ``load_spec`` /
``build_model`` / ``make_training_env``, so only the code differs. Env construction and the first
reset are outside the timed part; the rollout and the update are timed separately.

    python benchmarks/learner_speed.py --baseline 6b1291b                       # cpu_insertion M3L
    python benchmarks/learner_speed.py --baseline 6b1291b --spec experiments/cpu_door.yaml --run door/m3l/seed0
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

from _common import machine_line

ROOT = Path(__file__).resolve().parent.parent

# Runs inside the tree under test (its m3l first on sys.path); prints one JSON line.
WORKER = r"""
import json, os, sys, time
sys.path.insert(0, os.getcwd())
import torch as th
from stable_baselines3.common.logger import configure
try:
    from m3l.spec.load import load_spec
    from m3l.runs.train import build_model, make_training_env
except ImportError:  # a baseline commit from before the stage packages (m3l/spec/, m3l/runs/)
    from m3l.spec import load_spec
    from m3l.train import build_model, make_training_env
spec_path, run_id, threads = sys.argv[1], sys.argv[2], int(sys.argv[3])
cfg = next(r for r in load_spec(spec_path).runs() if r.run_id == run_id)
th.set_num_threads(threads)
env = make_training_env(cfg)
model = build_model(cfg, env)
model.set_logger(configure(None, []))
model._setup_learn(10**9, None)
callback = model._init_callback(None)
t0 = time.perf_counter()
model.collect_rollouts(model.env, callback, model.rollout_buffer, model.n_steps)
t1 = time.perf_counter()
model.train()
t2 = time.perf_counter()
steps = model.n_steps * cfg.train.n_envs
print("RESULT " + json.dumps({"steps": steps, "rollout_s": t1 - t0, "update_s": t2 - t1,
                              "rep_loss": model.train_stats.get("rep_loss")}))
env.close()
os._exit(0)  # skip interpreter teardown (EGL contexts)
"""


def run_once(tree: Path, spec: Path, run_id: str, threads: int) -> dict[str, float]:
    env = {**os.environ, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl"), "PYTHONPATH": str(tree),
           "OMP_NUM_THREADS": str(threads)}
    out = subprocess.run([sys.executable, "-c", WORKER, str(spec), run_id, str(threads)], cwd=tree, env=env,
                         capture_output=True, text=True)
    for line in out.stdout.splitlines():
        if line.startswith("RESULT "):
            return json.loads(line[7:])
    raise RuntimeError(f"worker in {tree} failed (rc {out.returncode}):\n{out.stderr[-3000:]}")


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--baseline", default="HEAD", help="git commit of the old code (checked out in a temp worktree)")
    p.add_argument("--baseline-dir", type=Path, help="an existing checkout of the old code instead of --baseline")
    p.add_argument("--spec", type=Path, default=ROOT / "experiments/cpu_insertion.yaml")
    p.add_argument("--run", default="insertion/m3l/seed0", help="run id of the spec to time")
    p.add_argument("--rounds", type=int, default=3, help="baseline/new pairs; the medians are compared")
    p.add_argument("--threads", type=int, default=1, help="torch threads in each worker (the specs use 1)")
    a = p.parse_args()
    spec = a.spec.resolve()

    with tempfile.TemporaryDirectory() as tmp:
        baseline = a.baseline_dir
        if baseline is None:
            baseline = Path(tmp) / "baseline"
            subprocess.run(["git", "-C", str(ROOT), "worktree", "add", "--detach", "-q", str(baseline), a.baseline],
                           check=True)
        try:
            results: dict[str, list[dict[str, float]]] = {"baseline": [], "new": []}
            for r in range(a.rounds):
                for name, tree in (("baseline", baseline), ("new", ROOT)):
                    res = run_once(tree.resolve(), spec, a.run, a.threads)
                    results[name].append(res)
                    print(f"round {r + 1} {name:8s}: rollout {res['rollout_s']:6.1f} s, update {res['update_s']:6.1f} s, "
                          f"{res['steps'] / (res['rollout_s'] + res['update_s']):5.1f} env steps/s", flush=True)
        finally:
            if a.baseline_dir is None:
                subprocess.run(["git", "-C", str(ROOT), "worktree", "remove", "--force", str(baseline)], check=False)

    def med(name: str, key: str) -> float:
        return statistics.median(x[key] for x in results[name])

    print(machine_line())
    print(f"spec {spec.name}, run {a.run}, {results['new'][0]['steps']} env steps per iteration, "
          f"{a.threads} torch thread(s), baseline {a.baseline_dir or a.baseline}")
    for name in ("baseline", "new"):
        steps = results[name][0]["steps"]
        total = med(name, "rollout_s") + med(name, "update_s")
        print(f"{name:8s}: rollout {med(name, 'rollout_s'):6.1f} s, update {med(name, 'update_s'):6.1f} s (medians), "
              f"end to end {steps / total:5.1f} env steps/s")
    for key, label in (("rollout_s", "rollout"), ("update_s", "update")):
        print(f"speed-up {label}: {med('baseline', key) / med('new', key):.2f}x")
    total_b = med("baseline", "rollout_s") + med("baseline", "update_s")
    total_n = med("new", "rollout_s") + med("new", "update_s")
    print(f"speed-up end to end (env steps/s, new / baseline): {total_b / total_n:.2f}x")


if __name__ == "__main__":
    main()
