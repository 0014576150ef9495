"""Door and hand runs start quietly: the libraries' import notices are dropped, real warnings kept."""

from __future__ import annotations

import os
import subprocess
import sys

SCRIPT = """
import logging, gymnasium as gym, m3l.envs
env = gym.make("m3l/Door-v0", state_type="touch", pad_resolution=8); env.reset(seed=0); env.close()
env = gym.make("m3l/HandRotate-v0", state_type="touch"); env.reset(seed=0); env.close()
logging.getLogger("robosuite_logs").warning("a real robosuite warning")
import warnings; warnings.warn("a real python warning")
"""


def test_import_notices_are_silenced_and_real_warnings_are_not():
    env = {**os.environ, "MUJOCO_GL": "egl"}
    out = subprocess.run([sys.executable, "-c", SCRIPT], capture_output=True, text=True, env=env, timeout=300)
    assert out.returncode == 0, out.stderr
    for notice in ("private macro file", "robosuite_models", "mink-based", "Loading controller configuration",
                   "AdroitHandRelocateDense"):
        assert notice not in out.stderr, out.stderr
    assert "a real robosuite warning" in out.stderr
    assert "a real python warning" in out.stderr


def test_without_the_filter_the_notices_do_appear():
    """Guards the test above: robosuite really prints them when m3l.envs is not imported first."""
    script = "import robosuite"
    out = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=300)
    assert "No private macro file found!" in out.stderr
