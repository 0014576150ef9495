"""The in-hand task's model: the stock Shadow-hand block scene edited with ``MjSpec``.

What the edits are, and why (numbers in docs/fidelity.md#hand):

* **17 touch_grid sensors** (3x3, fov 90x90, 3 channels) on the distal, middle and proximal
  phalanges of the five fingers, the little-finger metacarpal and the palm, oriented as the
  release's (each looks into the palm side: -y for the fingers and the palm, -x for the thumb).
* **Phalanx sites 3 mm dorsal of the link axis.** The plugin only sees contacts in the hemisphere
  in front of its site; on the release's on-axis placements a fingertip poking the block with its
  end touched on that hemisphere's horizon (11-26% of distal contact steps gave an empty map).
  3 mm toward the back of the finger puts the tip in view and loses only the dorsal surface.
* **The hand collides with its meshes** (``collision="mesh"``, the default), as the release's
  does: each shipped visual mesh of the hand collides through its convex hull, and the stock
  capsules and boxes keep only the stock finger-thumb contact pairs. The release collided with
  a convex decomposition of the same meshes (301 parts) that the wheel does not ship; a hull
  fills the concave palmar side of a link (docs/fidelity.md#hand says what that changes).
  ``collision="capsules"`` keeps the stock collision geometry.
* **The release's look**: a dark hand (material ``robot0:MatViz`` rgba 0.13) on a near-white
  gradient skybox, where the stock has a light hand on green.
* **Two forearm visuals.** The policy's fast 64x64 image draws the forearm's 906-triangle hull
  (geom group 3): the 18.7k-triangle mesh is a large share of a software-rasterised frame and,
  drawn at 64x64, only aliases into speckle. The release-faithful 480x480 image and ``render()``
  draw the detailed one (group 5).
* **Goal block as a mocap body**, so it stays where reset puts it without a forward pass per frame.
* **Physics flags set explicitly** (native CCD off, multi-CCD off, impratio 0.1 as the release) so
  the contact set does not drift with MuJoCo's defaults (docs/pitfalls.md#mujoco-version-drift).
"""

from __future__ import annotations

import os
from dataclasses import dataclass

import gymnasium_robotics
import mujoco
import numpy as np
from gymnasium_robotics.envs.shadow_dexterous_hand.manipulate_block import MANIPULATE_BLOCK_XML

from m3l.catalog import CONDITIONS
from m3l.envs.common import check_choice
from m3l.envs.tactile import add_touch_grid

COLLISIONS = ("mesh", "capsules")
TEST_MASS_SCALE = 2.0  # the paper's "double the mass of the cube" (0.0709 kg -> 0.1418 kg)

# Geom groups of the two forearm visuals (MuJoCo shows groups 0-2 by default; the stock hand uses
# 0 (floor, block), 1 (visual meshes), 2 (goal block) and 4 (collision geoms)).
POLICY_VIEW_GROUP = 3  # low-poly forearm, drawn only in the fast 64x64 image
DETAIL_VIEW_GROUP = 5  # the stock 18.7k-triangle forearm: the faithful image and ``render()``

# The release's look (its fork's hand assets): hand material and skybox gradient.
HAND_RGBA = (0.13, 0.13, 0.13, 1.0)
SKYBOX_RGB = ((1.0, 1.0, 1.0), (0.95, 0.95, 0.95))

TOUCH_FOV = (90.0, 90.0)  # the release's: the whole palmar hemisphere, 60 degrees per bin
TOUCH_GRID = (3, 3)
# How far each phalanx's sensor site sits toward the back of the finger from the link axis.
SITE_DORSAL_SHIFT = 0.003


@dataclass(frozen=True)
class TactileLink:
    """One sensed link: its body, its sensor site, which way the sensor looks, its canvas slot.

    ``site_pos`` is in the link body's frame (the release's; phalanges moved dorsally).
    ``palm_axis`` is the body axis whose negative side is the palm side: "y" for the fingers, the
    palm and the metacarpal, "x" for the thumb. ``canvas`` is the (row, col) of the map's top-left
    taxel on the 32x32 map.
    """

    body: str
    site_pos: tuple[float, float, float]
    palm_axis: str
    canvas: tuple[int, int]


def _site_pos(kind: str, z: float) -> tuple[float, float, float]:
    """The release's site height on the link, moved ``SITE_DORSAL_SHIFT`` toward the back."""
    return (SITE_DORSAL_SHIFT, 0.0, z) if kind == "thumb" else (0.0, SITE_DORSAL_SHIFT, z)


def _tactile_links() -> dict[str, TactileLink]:
    """The release's 17 sensors and layout (docs/fidelity.md#hand): rows distal 8, middle 11,
    proximal 14; metacarpal and palm below; columns little, ring, middle, fore finger, thumb from
    left to right."""
    columns = {"lf": 2, "rf": 8, "mf": 14, "ff": 20, "th": 27}
    rows = {"distal": 8, "middle": 11, "proximal": 14}
    site_z = {
        "finger": {"proximal": 0.022, "middle": 0.0125, "distal": 0.017},
        "thumb": {"proximal": 0.02, "middle": 0.014, "distal": 0.02},
    }
    links = {}
    for f in ("ff", "mf", "rf", "lf", "th"):
        kind = "thumb" if f == "th" else "finger"
        for phalanx in ("distal", "middle", "proximal"):
            links[f"{f}{phalanx}"] = TactileLink(
                body=f"robot0:{f}{phalanx}",
                site_pos=_site_pos(kind, site_z[kind][phalanx]),
                palm_axis="x" if f == "th" else "y",
                canvas=(rows[phalanx], columns[f]),
            )
    links["lfmetacarpal"] = TactileLink("robot0:lfmetacarpal", (-0.016, 0.0, 0.012), "y", (17, 2))
    links["palm"] = TactileLink("robot0:palm", (0.0, 0.0, 0.05), "y", (20, 14))
    return links


TACTILE_LINKS: dict[str, TactileLink] = _tactile_links()
TACTILE_LAYOUT: dict[str, tuple[int, int]] = {k: v.canvas for k, v in TACTILE_LINKS.items()}
SENSOR_NAMES: tuple[str, ...] = tuple(f"touch:{k}" for k in TACTILE_LINKS)


def site_quat(link: TactileLink) -> np.ndarray:
    """Orientation of a link's sensor site; the sensor looks along the site's -z.

    The site's +z is the link's dorsal axis (+y fingers, +x thumb), so the sensor looks into the
    palm side. This is the minimal rotation from z, as the release's ``zaxis``, so finger sites keep
    the body's x axis (map columns run across the finger) and thumb sites keep its y axis.
    """
    if link.palm_axis == "y":  # -90 degrees about x: z -> +y
        return np.array([np.cos(-np.pi / 4), np.sin(-np.pi / 4), 0.0, 0.0])
    return np.array([np.cos(np.pi / 4), 0.0, np.sin(np.pi / 4), 0.0])  # +90 about y: z -> +x


def _add_sensors(spec: mujoco.MjSpec) -> None:
    for key, link in TACTILE_LINKS.items():
        site = f"touch:{key}"
        spec.body(link.body).add_site(
            name=site, pos=link.site_pos, quat=site_quat(link), size=[0.002] * 3, group=5
        )
        add_touch_grid(spec, site=site, name=site, size=TOUCH_GRID, fov=TOUCH_FOV)


def _collide_with_meshes(spec: mujoco.MjSpec) -> None:
    """Every visual mesh of the hand collides (by its hull) with the contact parameters of the
    stock colliders; the stock primitives stop colliding except through the explicit pairs.

    The 18.7k-triangle forearm mesh is left to the stock forearm collider, which is its hull.
    Contact dimension follows the stock link's (4 on the distal phalanges, 3 elsewhere).
    """
    mesh = mujoco.mjtGeom.mjGEOM_MESH
    template = spec.geom("robot0:C_palm0")
    for geom in spec.geoms:
        name = geom.name
        if name.startswith("robot0:C_") and geom.type != mesh:
            geom.contype = geom.conaffinity = 0
        elif name.startswith("robot0:V_") and geom.type == mesh and name != "robot0:V_forearm":
            geom.contype, geom.conaffinity = 1, 0  # the stock hand's: the block, not itself
            geom.condim = 4 if name.endswith("distal") else 3
            geom.friction = list(template.friction)
            geom.margin = template.margin
            geom.solref = list(template.solref)
            geom.solimp = list(template.solimp)


def _release_look(spec: mujoco.MjSpec) -> None:
    spec.material("robot0:MatViz").rgba = list(HAND_RGBA)
    for texture in spec.textures:
        if texture.type == mujoco.mjtTexture.mjTEXTURE_SKYBOX:
            texture.rgb1, texture.rgb2 = (list(c) for c in SKYBOX_RGB)


def _policy_forearm(spec: mujoco.MjSpec) -> None:
    """A low-poly copy of the forearm visual for the fast image; the detailed one to group 5."""
    detailed = spec.geom("robot0:V_forearm")
    detailed.group = DETAIL_VIEW_GROUP
    lowpoly = spec.body("robot0:forearm").add_geom(
        name="m3l:V_forearm_lowpoly",
        type=mujoco.mjtGeom.mjGEOM_MESH,
        meshname="robot0:forearm_cvx",
        pos=list(detailed.pos),
        material=detailed.material,
        contype=0,
        conaffinity=0,
        mass=0.0,
        group=POLICY_VIEW_GROUP,
    )
    lowpoly.alt.type = detailed.alt.type  # the stock XML poses it with euler angles
    lowpoly.alt.euler = detailed.alt.euler


def build_model(condition: str = "train", collision: str = "mesh") -> mujoco.MjModel:
    """Compile the stock block scene with the sensors, the release's look and collision, and the
    test condition's heavier block."""
    check_choice("condition", condition, CONDITIONS)
    check_choice("collision", collision, COLLISIONS)
    path = os.path.join(
        os.path.dirname(gymnasium_robotics.__file__), "envs", "assets", MANIPULATE_BLOCK_XML
    )
    spec = mujoco.MjSpec.from_file(path)
    spec.option.impratio = 0.1
    spec.option.disableflags |= mujoco.mjtDisableBit.mjDSBL_NATIVECCD
    spec.option.enableflags &= ~int(mujoco.mjtEnableBit.mjENBL_MULTICCD)

    _add_sensors(spec)
    if collision == "mesh":
        _collide_with_meshes(spec)
    _release_look(spec)
    _policy_forearm(spec)

    # Goal block: mocap instead of a free body, so it stays put without a forward pass per frame.
    spec.delete(spec.joint("target:joint"))
    spec.body("target").mocap = True

    if condition == "test":
        spec.geom("object").density *= TEST_MASS_SCALE
    return spec.compile()
