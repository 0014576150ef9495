"""MUJOCO_GL has one rule in one place (docs/pitfalls.md#headless-rendering): m3l.envs sets egl
when neither a value nor a display is there, and every module that renders imports it before
mujoco, which reads the variable once, when it is imported."""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
CHECK = "import os, mujoco.gl_context as g; print(os.environ.get('MUJOCO_GL'), g._MUJOCO_GL or '-')"


def _run(code: str, **env: str) -> str:
    base = {k: v for k, v in os.environ.items() if k not in ("MUJOCO_GL", "DISPLAY")}
    base["PYTHONPATH"] = os.pathsep.join([str(REPO), str(REPO / "benchmarks")])
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=REPO,
                         env={**base, **env}, timeout=300, check=False)
    assert out.returncode == 0, out.stderr
    return out.stdout.strip()


def test_headless_import_sets_egl_before_mujoco_reads_it():
    assert _run("import m3l.envs; " + CHECK) == "egl egl"


def test_a_users_value_and_a_display_are_left_alone():
    read = "import os, m3l.envs; print(os.environ.get('MUJOCO_GL'))"
    assert _run(read, MUJOCO_GL="osmesa") == "osmesa"
    assert _run(read, MUJOCO_GL="osmesa", DISPLAY=":0") == "osmesa"
    assert _run(read, DISPLAY=":0") == "None"  # MuJoCo's own default where there is a display


@pytest.mark.parametrize("module", ["m3l.figures.insertion", "m3l.figures.hand", "m3l.figures.door",
                                    "door_throughput", "hand_throughput", "env_throughput"])
def test_rendering_modules_import_m3l_envs_before_mujoco(module):
    assert _run(f"import {module}; " + CHECK) == "egl egl"


def test_no_other_module_sets_mujoco_gl():
    sets = re.compile(r"environ(\.setdefault\(|\[)\s*[\"']MUJOCO_GL")
    found = [str(p.relative_to(REPO)) for folder in ("m3l", "benchmarks") for p in (REPO / folder).rglob("*.py")
             if sets.search(p.read_text())]
    assert found == ["m3l/envs/__init__.py"]
