import os
import sys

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
