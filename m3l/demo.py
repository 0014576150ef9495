"""The main job at its smallest default: a short insertion rollout and the observation figure.

``python -m m3l.demo`` writes ``figures/observations.pdf`` (paper Fig. 2) and prints what the
rollout saw, so a fresh install is checked end to end: physics, tactile pads, EGL rendering.
"""

from __future__ import annotations

import argparse
from pathlib import Path


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--out", type=Path, default=Path("figures"),
                        help="folder for observations.pdf (default: figures)")
    parser.add_argument("--pad-resolution", type=int, default=32, choices=(8, 32),
                        help="collision boxes per pad side (the taxel maps are 32x32 either way)")
    args = parser.parse_args(argv)

    from m3l.figures.insertion import observations

    path = observations(args.out, args.pad_resolution)
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
