import importlib.util
import os
import sys
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

import pytest
import torch

sys.path.insert(0, os.path.dirname(__file__))

from fakes import register_fake_tasks

register_fake_tasks()
torch.set_num_threads(1)  # 2 shared cores: one thread per test process is faster and fairer

TINY_MODEL = {"dim": 16, "depth": 1, "heads": 2, "mlp_dim": 32, "decoder_dim": 16, "decoder_depth": 1,
              "decoder_heads": 2, "decoder_mlp_dim": 32, "policy_layers": 1, "net_arch": [16, 16]}


@pytest.fixture
def tiny_model() -> dict:
    return dict(TINY_MODEL)


@pytest.fixture(scope="session")
def slurm_packages() -> None:
    """Debian's Slurm and MUNGE, installed (tests/slurm/install.sh) once per session, before the
    first test that asks for them: no test may pass only because another one ran first. Skips,
    with the reason, where the daemons cannot run: not Linux, no root or apt-get, M3L_SKIP_SLURM=1.
    """
    if os.environ.get("M3L_SKIP_SLURM") == "1":
        pytest.skip("M3L_SKIP_SLURM=1")
    if not sys.platform.startswith("linux"):
        pytest.skip("the SLURM checks need Linux (slurmctld/slurmd/munged)")
    from slurmcluster import install  # noqa: PLC0415

    reason = install()
    if reason is not None:
        pytest.skip(f"SLURM daemons cannot run here: {reason}")


def load_script(name: str):
    """scripts/<name>.py imported as a module: the scripts are files, not package modules."""
    path = Path(__file__).parent.parent / "scripts" / f"{name}.py"
    spec = importlib.util.spec_from_file_location(name, path)
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module  # dataclasses of a script look their module up there
    spec.loader.exec_module(module)
    return module


def door_floor_pixels(env):
    """Which pixels of the door's current agent-view frame show the floor (a segmentation render
    of the same camera and scene options): what the upright and floor-colour checks look at."""
    import mujoco  # only the door tests need it

    renderer = env._renderer
    renderer.enable_segmentation_rendering()
    try:
        renderer.update_scene(env.data, camera=env.camera, scene_option=env._scene_option)
        seg = renderer.render()
    finally:
        renderer.disable_segmentation_rendering()
    return (seg[..., 0] == env.model.geom("floor").id) & (seg[..., 1] == mujoco.mjtObj.mjOBJ_GEOM)
