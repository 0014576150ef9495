"""An m3l plugin in one file: a visuo-tactile task and a method, registered from outside the package.

* **Task ``tactile_press``.** A flat pad above a block that sits on a spring of random stiffness.
  The pad must press the block until its normal force reaches a target (2 N) and hold it there:
  how far to press depends on the stiffness, which the camera sees only through the block's
  compression and the pad feels directly. ``train`` draws soft blocks (100-400 N/m), ``test``
  stiff ones never seen in training (400-1000 N/m), the kind of shift the paper's test
  conditions make. The tactile map is the pad's contact forces binned onto its grid of cells
  (shear x, shear y, normal, symlog), one sensor, upsampled to 32x32.
* **Method ``m3l_contrastive``.** M3L's architecture and policy, with the masked reconstruction
  replaced by a contrastive objective: two random maskings of each observation are encoded and
  pooled, and InfoNCE asks each view to pick its twin out of the batch.

Use it from a spec (``examples/press_smoke.yaml``)::

    plugins: [tactile_press.py]          # a file path, relative to the spec; or an import path
    tasks: [tactile_press]
    methods: [m3l, m3l_contrastive]

See docs/extending.md for the interfaces this file implements.
"""

from __future__ import annotations

from typing import Any, ClassVar

import gymnasium as gym
import mujoco
import numpy as np
import torch
import torch.nn.functional as F
from gymnasium import spaces
from torch import nn

from m3l.catalog import register_task
from m3l.envs.tactile import symlog
from m3l.methods import Method, register_method

TARGET_FORCE = 2.0  # N
STIFFNESS = {"train": (100.0, 400.0), "test": (400.0, 1000.0)}  # N/m
PAD_HALF, BLOCK_HALF = 0.025, 0.03  # m


def press_model(resolution: int) -> mujoco.MjModel:
    """The scene, built with MjSpec: a block on a z spring, a position-servoed pad of
    ``resolution`` x ``resolution`` collision cells, one camera. No gravity: only the spring and
    the pad act on the block."""
    spec = mujoco.MjSpec()
    spec.option.gravity = [0, 0, 0]
    spec.option.timestep = 0.002
    world = spec.worldbody
    world.add_light(pos=[0, -0.3, 0.5], dir=[0, 0.5, -1])
    world.add_geom(type=mujoco.mjtGeom.mjGEOM_PLANE, size=[0.2, 0.2, 0.01], rgba=[0.8, 0.8, 0.8, 1])
    world.add_camera(name="front", pos=[0, -0.26, 0.17], xyaxes=[1, 0, 0, 0, 0.45, 0.9], fovy=45)
    block = world.add_body(name="block", pos=[0, 0, BLOCK_HALF + 0.01])
    block.add_joint(name="block_z", type=mujoco.mjtJoint.mjJNT_SLIDE, axis=[0, 0, 1], damping=5.0,
                    range=[-0.035, 0.0], limited=mujoco.mjtLimited.mjLIMITED_TRUE)
    block.add_geom(type=mujoco.mjtGeom.mjGEOM_BOX, size=[BLOCK_HALF] * 3, mass=0.1, rgba=[0.85, 0.3, 0.2, 1])
    pad = world.add_body(name="pad", pos=[0, 0, 2 * BLOCK_HALF + 0.04])
    pad.add_joint(name="pad_z", type=mujoco.mjtJoint.mjJNT_SLIDE, axis=[0, 0, 1], damping=20.0)
    pad.add_geom(type=mujoco.mjtGeom.mjGEOM_BOX, size=[PAD_HALF, PAD_HALF, 0.01], pos=[0, 0, 0.013],
                 mass=0.05, contype=0, conaffinity=0, rgba=[0.2, 0.3, 0.8, 1])
    cell = PAD_HALF / resolution
    for i in range(resolution):
        for j in range(resolution):
            pad.add_geom(name=f"cell_{i}_{j}", type=mujoco.mjtGeom.mjGEOM_BOX, size=[cell, cell, 0.003],
                         pos=[-PAD_HALF + cell * (2 * j + 1), PAD_HALF - cell * (2 * i + 1), 0.0],
                         mass=0.0, group=3, rgba=[0.3, 0.3, 0.3, 1])
    spec.add_actuator(name="pad_servo", target="pad_z", trntype=mujoco.mjtTrn.mjTRN_JOINT,
                      gaintype=mujoco.mjtGain.mjGAIN_FIXED, gainprm=[400] + [0] * 9,
                      biastype=mujoco.mjtBias.mjBIAS_AFFINE, biasprm=[0, -400, -40] + [0] * 7)
    return spec.compile()


class TactilePressEnv(gym.Env):
    """Press a spring-mounted block to a target force; ``condition`` picks the stiffness range."""

    metadata: ClassVar[dict] = {"render_modes": []}

    def __init__(self, state_type: str = "vision_and_touch", stiffness: tuple[float, float] = STIFFNESS["train"],
                 pad_resolution: int = 8) -> None:
        self.model, self.state_type = press_model(pad_resolution), state_type
        self.data = mujoco.MjData(self.model)
        self.resolution, self.stiffness_range = pad_resolution, stiffness
        geom = lambda name: mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_GEOM, name)
        self.cells = {geom(f"cell_{i}_{j}"): (i, j) for i in range(pad_resolution) for j in range(pad_resolution)}
        self.block_joint = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_JOINT, "block_z")
        self.renderer = mujoco.Renderer(self.model, 64, 64) if "vision" in state_type else None
        keys: dict[str, spaces.Space] = {}
        if "vision" in state_type:
            keys["image"] = spaces.Box(0, 255, (64, 64, 3), np.uint8)
        if "touch" in state_type:
            keys["tactile"] = spaces.Box(-np.inf, np.inf, (3, 32, 32), np.float32)
        self.observation_space = spaces.Dict(keys)
        self.action_space = spaces.Box(-1.0, 1.0, (1,), np.float32)

    def _tactile(self) -> tuple[np.ndarray, float]:
        """(3, 32, 32) map of the cells' contact forces in the pad's frame, and the total normal force."""
        grid = np.zeros((3, self.resolution, self.resolution))
        force = np.zeros(6)
        for n in range(self.data.ncon):
            contact = self.data.contact[n]
            cell = self.cells.get(int(contact.geom1), self.cells.get(int(contact.geom2)))
            if cell is None:
                continue
            mujoco.mj_contactForce(self.model, self.data, n, force)
            world = contact.frame.reshape(3, 3).T @ force[:3]  # (normal, t1, t2) -> world x, y, z
            grid[:, cell[0], cell[1]] += (world[0], world[1], abs(world[2]))
        up = 32 // self.resolution
        return symlog(np.kron(grid, np.ones((1, up, up)))).astype(np.float32), float(grid[2].sum())

    def _obs(self) -> tuple[dict[str, np.ndarray], float]:
        tactile, force = self._tactile()
        obs = {}
        if self.renderer is not None:
            self.renderer.update_scene(self.data, camera="front")
            obs["image"] = self.renderer.render()
        if "touch" in self.state_type:
            obs["tactile"] = tactile
        return obs, force

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        mujoco.mj_resetData(self.model, self.data)
        self.k = float(self.np_random.uniform(*self.stiffness_range))
        self.model.jnt_stiffness[self.block_joint] = self.k
        self.target = 0.0
        mujoco.mj_forward(self.model, self.data)
        obs, _ = self._obs()
        return obs, {"stiffness": self.k}

    def step(self, action):
        self.target = float(np.clip(self.target + 0.004 * float(np.clip(action[0], -1, 1)), -0.08, 0.0))
        self.data.ctrl[0] = self.target
        mujoco.mj_step(self.model, self.data, nstep=10)
        obs, force = self._obs()
        error = abs(force - TARGET_FORCE) / TARGET_FORCE
        pressed = error < 0.15
        return obs, -min(error, 1.0) + 5.0 * pressed, pressed, False, {"pressed": pressed, "force": force}

    def close(self) -> None:
        if self.renderer is not None:
            self.renderer.close()
            self.renderer = None


def press_figure(size: int, pad_resolution: int) -> tuple[np.ndarray, np.ndarray, str]:
    """The task's panel pair for envs.pdf: the start, and the block pressed at its target force."""
    env = TactilePressEnv(pad_resolution=pad_resolution)
    first = env.reset(seed=0)[0]["image"]
    for _ in range(40):  # down until the force is within reach of the target, then hold
        obs, _, done, _, info = env.step(np.array([-1.0], np.float32))
        if done or info["force"] > TARGET_FORCE:
            break
    for _ in range(10):
        obs, _, done, _, info = env.step(np.array([0.0], np.float32))
    env.close()
    return first, obs["image"], f"pressed: {info['force']:.1f} N (target {TARGET_FORCE:g} N)"


gym.register("m3l_examples/TactilePress-v0", entry_point=TactilePressEnv, max_episode_steps=60)
register_task(
    "tactile_press", env_id="m3l_examples/TactilePress-v0", action_dim=1,
    observation_shapes={"image": (64, 64, 3), "tactile": (3, 32, 32)},
    conditions={c: {"stiffness": r} for c, r in STIFFNESS.items()}, success="pressed",
    env_options=("pad_resolution",), title="Tactile Press", figure=press_figure,
)


# --- the method: M3L with a contrastive objective in place of reconstruction -----------------------

class MaskedContrastive(nn.Module):
    """InfoNCE between two random maskings of each sample (keep 1 - mask_ratio of every stream's
    tokens, at least 4), encoded by the shared encoder, mean-pooled and projected."""

    def __init__(self, encoder: nn.Module, network: Any, temperature: float = 0.1) -> None:
        super().__init__()
        self.encoder, self.temperature = encoder, temperature  # the contract: keep the encoder
        self.keep = max(4, round((1 - network.mask_ratio) * 64))
        dim = encoder.dim
        self.project = nn.Sequential(nn.Linear(dim, dim), nn.GELU(), nn.Linear(dim, dim))

    def _view(self, tokens: dict[str, torch.Tensor], generator: torch.Generator | None) -> torch.Tensor:
        kept = []
        for tok in tokens.values():
            order = torch.rand(tok.shape[:2], device=tok.device, generator=generator).argsort(1)[:, : self.keep]
            kept.append(tok.gather(1, order[..., None].expand(-1, -1, tok.shape[-1])))
        return F.normalize(self.project(self.encoder(torch.cat(kept, 1)).mean(1)), dim=-1)

    def forward(self, inputs: dict[str, torch.Tensor], tokens: dict[str, torch.Tensor] | None = None,
                generator: torch.Generator | None = None) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        streams = [s for s in self.encoder.streams if s in inputs]
        if tokens is None:
            tokens = self.encoder.tokenize(inputs, streams)
        tokens = {s: tokens[s] for s in streams}
        a, b = self._view(tokens, generator), self._view(tokens, generator)
        logits = a @ b.T / self.temperature
        labels = torch.arange(len(a), device=a.device)
        loss = 0.5 * (F.cross_entropy(logits, labels) + F.cross_entropy(logits.T, labels))
        accuracy = (logits.argmax(1) == labels).float().mean()
        return loss, {"nce": loss.detach(), "nce_accuracy": accuracy}


register_method(Method("m3l_contrastive", "vision_and_touch", True, "all", "joint", objective=MaskedContrastive))
