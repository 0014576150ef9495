"""What the look diagnostics cost an evaluation: the same run evaluated with and without them,
in turns, in one process (the machine's load cancels out of the ratio).

    python benchmarks/look_cost.py [SPEC] [--turns 3] [--episodes 2] [KEY=VALUE ...]

Trains the spec's first run for one rollout into a temporary directory (an untrained policy plays
as long an episode as a trained one that fails: the diagnostics' work grows with the steps
played), then evaluates it ``--turns`` times each way and prints the seconds of every turn and
the median ratio. Default spec: experiments/cpu_insertion.yaml (the CPU-scale insertion model).
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

from m3l.evaluation.evaluate import evaluate_run
from m3l.runs.train import train_run
from m3l.spec.load import load_spec


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("spec", nargs="?", type=Path, default=Path("experiments/cpu_insertion.yaml"))
    parser.add_argument("overrides", nargs="*", metavar="KEY=VALUE")
    parser.add_argument("--turns", type=int, default=3)
    parser.add_argument("--episodes", type=int, default=2, help="evaluation episodes per condition")
    args = parser.parse_intermixed_args(argv)
    spec = load_spec(args.spec, args.overrides)
    cfg = spec.runs()[0]
    rollout = cfg.train.rollout
    cfg = cfg.model_copy(update={"train": cfg.train.model_copy(
        update={"total_steps": rollout, "checkpoint_every": rollout})})
    eval_cfg = spec.eval.model_copy(update={"episodes": args.episodes, "checkpoints": 1})
    seconds: dict[bool, list[float]] = {True: [], False: []}
    cpu: dict[bool, list[float]] = {True: [], False: []}  # process time: less of the machine's load
    with tempfile.TemporaryDirectory() as tmp:
        run_dir = Path(tmp) / "run"
        train_run(cfg, run_dir, progress=False)
        for turn in range(args.turns):
            for look in (False, True):
                t0, c0 = time.perf_counter(), time.process_time()
                with open(os.devnull, "w") as quiet:
                    evaluate_run(cfg, run_dir, eval_cfg, log=quiet, look=look)
                seconds[look].append(time.perf_counter() - t0)
                cpu[look].append(time.process_time() - c0)
                print(f"turn {turn} look={look}: {seconds[look][-1]:.2f} s wall, {cpu[look][-1]:.2f} s CPU",
                      file=sys.stderr)
    for name, t in (("wall", seconds), ("CPU", cpu)):
        ratio = statistics.median(a / b for a, b in zip(t[True], t[False]))
        print(f"{cfg.task}, {args.episodes} episode(s) x {len(eval_cfg.conditions)} conditions, {name}: "
              f"with look {statistics.median(t[True]):.2f} s, without {statistics.median(t[False]):.2f} s "
              f"(medians of {args.turns}), median ratio of the turns {ratio:.3f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
