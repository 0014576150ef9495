"""Videos of evaluated policies: what a success rate cannot show (how a peg is pushed, where it slips).

This module draws and encodes; :func:`m3l.evaluation.evaluate.record_videos` (``python -m m3l.evaluate SPEC
--video N``) decides which episodes: the first N evaluation episodes of every evaluated checkpoint
and condition, into ``<run_dir>/videos/step_<N>/<condition>_ep<k>.mp4`` plus ``videos/index.csv``.
The episodes come from eval.csv's own loop (:func:`m3l.evaluation.episode.play_episode` with
``frames=True``). Neither module imports anything of the harness, so any script can record a policy.

Each frame is the policy's own 64x64 camera view (nearest-neighbour upscaled, no extra rendering:
no second GL context, and it is what the policy saw), beside the normal-force map of every tactile
sensor (colour-mapped, one shared scale per episode so frames compare), with a caption: run,
checkpoint, condition, the step, the return so far and the episode's outcome. Frame 0 is the reset
observation, so an episode of length T has T + 1 frames. Encoding goes through the ffmpeg binary
that the ``imageio-ffmpeg`` wheel ships: headless, nothing to install on the system.
"""

from __future__ import annotations

import errno
import os
import shutil
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from m3l.atomic import atomic_path, write_error
from m3l.evaluation.episode import Episode

SCALE = 4  # 64x64 camera -> 256x256; 32x32 taxels -> 128x128
CAPTION_HEIGHT = 32
FPS = 20
INDEX_COLUMNS = ["checkpoint_step", "condition", "episode", "episode_seed", "return", "success", "length",
                 "frames", "file"]


# --- drawing ----------------------------------------------------------------------------------------

_LUT: np.ndarray | None = None


def _colour_lut() -> np.ndarray:
    """256 RGB entries of matplotlib's inferno, computed once: a frame then costs one gather."""
    global _LUT
    if _LUT is None:
        from matplotlib import colormaps

        _LUT = (colormaps["inferno"](np.linspace(0.0, 1.0, 256))[:, :3] * 255).astype(np.uint8)
    return _LUT


def _upscale(a: np.ndarray, k: int) -> np.ndarray:
    return np.repeat(np.repeat(a, k, axis=0), k, axis=1)


def tactile_panel(tactile: np.ndarray | None, n_sensors: int, vmax: float, height: int) -> np.ndarray:
    """Normal force (channel 2 of each sensor's shear x, shear y, normal) per sensor, two per column.

    ``None`` (a vision-only method's env has no tactile key) draws an empty panel of the same size,
    so that every method's video has the same layout.
    """
    cell = 32 * SCALE
    rows = 2 if height >= 2 * cell else 1
    cols = max(1, -(-n_sensors // rows))
    panel = np.full((height, cols * cell, 3), 24, np.uint8)
    if tactile is None:
        return panel
    lut = _colour_lut()
    for i in range(n_sensors):
        normal = np.clip(tactile[3 * i + 2], 0.0, None) / max(vmax, 1e-6)
        index = np.clip(normal * 255.0, 0, 255).astype(np.uint8)
        r, c = i % rows, i // rows
        panel[r * cell:(r + 1) * cell, c * cell:(c + 1) * cell] = _upscale(lut[index], SCALE)
    return panel


_FONT: Any = None


def _caption(width: int, lines: Sequence[str]) -> np.ndarray:
    """Text on a dark strip through PIL (a matplotlib dependency): microseconds, not a figure."""
    global _FONT
    from PIL import Image, ImageDraw, ImageFont

    if _FONT is None:
        _FONT = ImageFont.load_default(size=11)
    strip = Image.new("RGB", (width, CAPTION_HEIGHT), (16, 16, 16))
    draw = ImageDraw.Draw(strip)
    for i, line in enumerate(lines[:2]):
        draw.text((4, 2 + 15 * i), line, fill=(235, 235, 235), font=_FONT)
    return np.asarray(strip)


def compose_frame(image: np.ndarray, tactile: np.ndarray | None, n_sensors: int, vmax: float,
                  lines: Sequence[str]) -> np.ndarray:
    """One video frame: camera | tactile maps, caption below. Width and height are multiples of
    16 (ffmpeg's macro block), so the encoder never rescales."""
    camera = _upscale(np.asarray(image, np.uint8), SCALE)
    top = np.concatenate([camera, tactile_panel(tactile, n_sensors, vmax, camera.shape[0])], axis=1)
    return np.concatenate([top, _caption(top.shape[1], lines)], axis=0)


def episode_frames(episode: Episode, n_sensors: int, title: str) -> list[np.ndarray]:
    """Every frame of ``episode``; the tactile colour scale is the episode's largest normal force."""
    vmax = 0.0
    for t in episode.tactile:
        vmax = max(vmax, float(np.max(t[2::3])) if n_sensors else 0.0)
    outcome = "SUCCESS" if episode.success else "no success"
    frames, running = [], 0.0
    for t, image in enumerate(episode.images):
        if t:
            running += episode.rewards[t - 1]
        tactile = episode.tactile[t] if episode.tactile else None
        lines = [title, f"t {t}/{len(episode.rewards)}  return {running:.4g} of {episode.total:.4g}  {outcome}"]
        frames.append(compose_frame(image, tactile, n_sensors, vmax, lines))
    return frames


# --- writing ----------------------------------------------------------------------------------------

def write_mp4(path: str | Path, frames: Iterable[np.ndarray], fps: int = FPS) -> Path:
    """H.264 MP4 through imageio-ffmpeg's bundled binary; a temp file renamed into place, so a killed
    job never leaves a truncated video under the final name."""
    import imageio.v2 as imageio

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(path, suffix=".mp4") as tmp:
        try:
            writer = imageio.get_writer(tmp, format="FFMPEG", mode="I", fps=fps, codec="libx264",
                                        pixelformat="yuv420p", macro_block_size=16, ffmpeg_log_level="error")
            try:
                for frame in frames:
                    writer.append_data(frame)
            finally:
                writer.close()
        except (OSError, RuntimeError) as err:
            if write_error(err) is None and _disk_full(tmp):
                raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(tmp)) from err
            raise
    return path


FULL_BELOW = 2**20  # bytes: less than this left when the encoder failed means the disk stopped it


def _disk_full(tmp: Path) -> bool:
    """Whether an encoder failure was the disk's: ffmpeg says "No space left on device" only on its
    own stderr, and Python sees a broken pipe or a bad exit; what is left on the file system (with
    the partial video still on it) tells the two apart, so that a full disk ends the command with
    the harness's one line (path, free space, fix) like every other write."""
    try:
        return shutil.disk_usage(tmp.parent).free < FULL_BELOW
    except OSError:
        return False


def read_mp4(path: str | Path) -> np.ndarray:
    """All frames of a video, (T, H, W, 3) uint8 (tests and notebooks)."""
    import imageio.v2 as imageio

    reader = imageio.get_reader(path, format="FFMPEG")
    try:
        return np.stack([np.asarray(f) for f in reader])
    finally:
        reader.close()
