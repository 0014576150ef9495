"""What each ``model.feature_norm`` costs an update: the same learner with no norm and with each
norm, ``train()`` timed in turns in one process (the machine's load falls on all alike), at a
spec's real rollout, batch and epochs on synthetic frames.

The running norm's merge is a few vector operations; the reference norm adds one forward pass of
its 32 reference states per minibatch (no backward), ``reference_grad`` a backward pass of them
too. The figures are the ratios of the medians to no norm, printed with the CPU.

    python benchmarks/feature_norm_cost.py [SPEC] [--repeats 3] [KEY=VALUE ...]

Default spec: experiments/cpu_door_look.yaml (the door's CPU-scale learner: rollout 1200 over 2
envs, batch 120, 4 epochs).
"""

from __future__ import annotations

import argparse
import statistics
from pathlib import Path

from _common import fill_buffer, machine_line

from m3l.models.remedies import FEATURE_NORMS
from m3l.runs.measure import learner_for, time_updates
from m3l.spec.load import load_spec


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("spec", nargs="?", type=Path, default=Path("experiments/cpu_door_look.yaml"))
    parser.add_argument("overrides", nargs="*", metavar="KEY=VALUE")
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_intermixed_args(argv)
    cfg = load_spec(args.spec, args.overrides).runs()[0]
    t = cfg.train
    learners = {}
    for norm in (None, *FEATURE_NORMS):
        model = cfg.model.model_copy(update={"feature_norm": norm})
        learner = learner_for(cfg.model_copy(update={"model": model}), "cpu", rollout=t.rollout,
                              n_envs=t.n_envs, n_epochs=t.n_epochs)
        fill_buffer(learner)
        learners[norm or "none"] = learner
    times = time_updates(learners, "cpu", repeats=args.repeats)
    print(machine_line())
    for clock in ("seconds", "cpu_seconds"):  # wall, and process CPU (less of the machine's load)
        median = {name: statistics.median(getattr(u, clock)) for name, u in times.items()}
        for name, u in times.items():
            print(f"{name}: train() {median[name]:.2f} {clock} (median of {len(u.seconds)}: "
                  f"{', '.join(f'{s:.2f}' for s in getattr(u, clock))})")
        ratios = ", ".join(f"{name} {median[name] / median['none']:.3f}" for name in median if name != "none")
        print(f"{cfg.task}, rollout {t.rollout}, batch {t.batch_size}, {t.n_epochs} epochs: "
              f"train() {clock} over no norm's: {ratios}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
