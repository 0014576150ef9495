"""The insertion policy's 64x64 frame at the fidelity reference state -> docs/insertion_camera0.png.

    python scripts/insertion_frames.py [OUT.png]

Three panels: the default (the release's camera 0 and scene), the same camera in the ``fast`` look,
and the harness's former ``oblique`` camera. Square peg, square handle, hole at (0.03, 0.02),
gripper start at (-0.05, 0.04): the state tests/test_insertion_fidelity.py measures
(docs/fidelity.md#insertion).
"""

from __future__ import annotations

import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt

from m3l.atomic import atomic_save_figure
from m3l.envs.insertion import InsertionEnv

STATE = {"peg": "square/square30", "hole": (0.03, 0.02), "start": (-0.05, 0.04)}
OUT = Path(__file__).resolve().parent.parent / "docs" / "insertion_camera0.png"


def frames() -> list[tuple[str, object]]:
    panels = []
    for look in ("release", "fast"):
        env = InsertionEnv(state_type="vision", pad_resolution=32, pegs=["square"], look=look)
        image = env.reset(seed=0, options=STATE)[0]["image"]
        panels.append((f"camera 0, look={look}", image))
        if look == "release":
            panels.append(("former 'oblique' camera", env.render_image(64, camera="oblique")))
        env.close()
    return [panels[0], panels[2], panels[1]]


def main(out: Path = OUT) -> None:
    fig, axes = plt.subplots(1, 3, figsize=(6.6, 2.5))
    for ax, (title, image) in zip(axes, frames()):
        ax.imshow(image, interpolation="nearest")
        ax.set_title(f"{title}\nmean {image.mean():.0f}, std {image.std():.0f}", fontsize=7)
        ax.axis("off")
        print(f"{title}: mean {image.mean():.1f} std {image.std():.1f}")
    fig.tight_layout()
    atomic_save_figure(fig, out, dpi=110)
    print(f"wrote {out}")


if __name__ == "__main__":
    main(Path(sys.argv[1]) if len(sys.argv) > 1 else OUT)
