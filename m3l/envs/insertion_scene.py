"""The insertion scene, built once with ``mujoco.MjSpec``: gripper, pads, every peg and every hole.

All 8 peg sections x 3 handles live in one free body and all 8 holes in one static body; a reset
switches geoms on and off instead of recompiling, so the model, its data and the renderer are
built once per env (the release rebuilt all three on every reset, most of its reset time).

Geom groups: 0 = peg and hole (drawn and colliding), 1 = visual-only gripper and pad meshes,
3 = hidden collision geoms (gripper meshes, the pad box grids), 5 = inactive peg/hole geoms.
Rendering shows groups 0-2 only, so the camera never draws the thousands of pad boxes.
"""

from __future__ import annotations

import importlib.util
import math
import os
import xml.etree.ElementTree as ET
from dataclasses import dataclass

import mujoco
import numpy as np

from m3l.envs.common import check_choice
from m3l.envs.shapes import PEG_SECTIONS, hole_wall_pieces, peg_pieces, prism
from m3l.envs.tactile import add_pad_grid, add_touch_grid

GROUP_VISIBLE, GROUP_VISUAL, GROUP_COLLISION, GROUP_INACTIVE = 0, 1, 3, 5
# Collision bits: the gripper (bit 2) touches the world (bit 1) but never itself, so the 2F-85's
# interleaved linkage meshes and the two pads cannot jam each other.
WORLD_CONTYPE, WORLD_CONAFFINITY = 1, 3
GRIPPER_CONTYPE, GRIPPER_CONAFFINITY = 2, 0

# Handles (the part the fingers hold), on top of the 30 mm peg: z in [30, 60] mm.
HANDLES: dict[str, tuple[str, float]] = {
    "round17": ("cylinder", 0.01732),  # radius, m
    "square30": ("box", 0.015),  # half side, m
    "round22": ("cylinder", 0.0225),
}
PEG_HEIGHT, HANDLE_HEIGHT, WALL_HEIGHT = 0.030, 0.030, 0.026
PEG_COMPILE_MASS = 0.2663643  # kg: every section and handle at density 1000 (see _add_objects)
PEG_COMPILE_INERTIA = (1.0480e-4, 1.0127e-4, 5.259e-5)  # kg m^2, principal
PAD_WIDTH, PAD_HEIGHT = 0.022, 0.0375  # the fingertip face of the 2F-85, as the release's pads
PAD_HALF_THICKNESS = 0.003175
BASE_KP = 100.0  # position servo gain of the base slides (N/m), as the release
FINGER_GAIN = 0.31372549  # the release's finger actuator: 80 / 255, on ctrl in [0, 255]
FINGER_FORCE_RANGE = (-5.0, 80.0)
SENSOR_STANDOFF = 0.04  # the touch site sits 4 cm behind the pad face, looking at it
BASE_HEIGHT = 0.3
# tactile channel order: right finger first (docs/fidelity.md#observations)
FINGERS = ("right", "left")
DRIVER_JOINT = "right_outer_knuckle_joint"
# Each finger joint as a multiple of the driver joint: the closed four-bar linkage.
LINKAGE = {
    "right_outer_knuckle_joint": 1.0,
    "finger_joint": 1.0,
    "right_inner_knuckle_joint": 1.0,
    "left_inner_knuckle_joint": 1.0,
    "right_inner_finger_joint": -1.0,
    "left_inner_finger_joint": -1.0,
}
LINKAGE_SOLIMP = (0.9999, 0.9999, 0.001, 0.5, 2.0)  # near-rigid linkage: see _couple_linkage
HANDLE_SIDES = 32  # polygon of the cylindrical handles: 0.08 mm from a true circle, cheaper than 96

# The release's colours; the gripper's are its Menagerie materials' (docs/fidelity.md#insertion).
PEG_RGBA = HANDLE_RGBA = [0.8, 0.8, 0.1, 1.0]
WALL_RGBA = [0.5, 0.5, 0.5, 1.0]
GRIPPER_BLACK, GRIPPER_GRAY = [0.149, 0.149, 0.149, 1.0], [0.4627, 0.4627, 0.4627, 1.0]
# look -> shadow map size; 0: no shadow, reflection or MSAA pass (docs/fidelity.md#rendering)
LOOKS = {"release": 4096, "coarse_shadows": 1024, "fast": 0}
RELEASE_OFFSAMPLES = 4  # MuJoCo's default, which the release kept
CAMERA0_POS = (-0.119, -0.187, 0.274)  # the release's camera 0, the one M3L trained with
CAMERA0_XYAXES = (0.853, -0.522, 0.0, 0.353, 0.577, 0.737)


@dataclass(frozen=True)
class SceneIds:
    """Indices into the compiled model that the env touches every step."""

    base_qpos: np.ndarray  # 3 slide joints
    base_body: int
    peg_body: int
    peg_qpos: int  # free-joint qpos address
    peg_dof: int
    hole_body: int
    peg_geoms: dict[str, np.ndarray]  # section -> geom ids
    handle_geoms: dict[str, int]
    hole_geoms: dict[str, np.ndarray]
    finger_qpos: np.ndarray  # qpos addresses of the LINKAGE joints, in LINKAGE order
    finger_coef: np.ndarray
    pad_bodies: tuple[int, int]


def robosuite_gripper_xml() -> tuple[str, str]:
    """robosuite's Robotiq 2F-85 model as an XML string, and its mesh directory.

    The wheel's file declares one mesh name twice (a file that does not exist); MuJoCo's compiler
    rejects that, so the duplicate is dropped. robosuite itself is not imported (slow, noisy).
    """
    spec = importlib.util.find_spec("robosuite")
    if spec is None or not spec.submodule_search_locations:
        raise ImportError("robosuite is required for the Robotiq 2F-85 meshes: pip install robosuite==1.5.2")
    grippers = os.path.join(spec.submodule_search_locations[0], "models", "assets", "grippers")
    tree = ET.parse(os.path.join(grippers, "robotiq_gripper_85.xml"))
    asset = tree.getroot().find("asset")
    seen: set[str] = set()
    for mesh in list(asset):
        if mesh.get("name") in seen:
            asset.remove(mesh)
        seen.add(mesh.get("name"))
    for tag in ("tendon", "actuator", "sensor"):  # replaced by our own coupling and actuator
        for el in tree.getroot().findall(tag):
            tree.getroot().remove(el)
    return ET.tostring(tree.getroot(), encoding="unicode"), grippers


def _gripper_spec() -> mujoco.MjSpec:
    xml, meshdir = robosuite_gripper_xml()
    spec = mujoco.MjSpec.from_string(xml)
    spec.meshdir = meshdir
    spec.compiler.degree = False  # robosuite's joint ranges are radians
    for geom in spec.geoms:
        if geom.contype or geom.conaffinity:
            geom.group = GROUP_COLLISION
            geom.contype, geom.conaffinity = GRIPPER_CONTYPE, GRIPPER_CONAFFINITY
        elif geom.name.endswith("_visual"):  # the driver links are grey, the rest black
            geom.rgba = GRIPPER_GRAY if "outer_knuckle" in geom.name else GRIPPER_BLACK
    # The fingertip boxes become the tactile pads below; the thin "fingerpad" boxes go too.
    for side in ("left", "right"):
        for geom_name in (f"{side}_fingertip_collision", f"{side}_fingerpad_collision"):
            spec.delete(spec.geom(geom_name))
    return spec


def _add_finger_pad(spec: mujoco.MjSpec, side: str, resolution: int) -> None:
    finger = spec.body(f"{side}_inner_finger")
    tip = spec.geom(f"{side}_fingertip_visual")
    pad = finger.add_body(name=f"{side}_pad", pos=list(tip.pos))
    add_pad_grid(
        pad,
        name=f"{side}_pad_box",
        width=PAD_WIDTH,
        height=PAD_HEIGHT,
        thickness=2 * PAD_HALF_THICKNESS,
        resolution=resolution,
        z0=-PAD_HEIGHT / 2,
        friction=0.9,
        group=GROUP_COLLISION,
        contype=GRIPPER_CONTYPE,
        conaffinity=GRIPPER_CONAFFINITY,
    )
    # Look at the face from behind it: +y of the pad body points away from the other finger.
    pad.add_site(name=f"touch_{side}", pos=[0, SENSOR_STANDOFF - PAD_HALF_THICKNESS, 0], zaxis=[0, 1, 0])
    fov = (
        math.degrees(math.atan(PAD_WIDTH / 2 / SENSOR_STANDOFF)),
        math.degrees(math.atan(PAD_HEIGHT / 2 / SENSOR_STANDOFF)),
    )
    add_touch_grid(spec, site=f"touch_{side}", name=f"touch_{side}", size=(32, 32), fov=fov)


def _couple_linkage(spec: mujoco.MjSpec) -> None:
    """Close the 2F-85's four-bar linkages with joint equalities.

    robosuite couples the joints with soft tendons, which lets the fingertips tilt by ~20 degrees
    at closure; the real linkage keeps them parallel: inner knuckle = outer knuckle, inner finger =
    -outer knuckle, and both fingers mirror one driver joint.

    The equalities must be near-rigid (impedance 0.9999, LINKAGE_SOLIMP): with MuJoCo's default
    equality impedance (0.9-0.95) the grip's reaction torque opened the linkage by 0.5-1.5 mrad,
    the pads splayed outwards at their tips, and against a rigid handle only the top 2-4 taxel
    rows pressed (a band instead of the release's face-wide patch). The static violation scales
    with (1 - d) / d, so 0.9999 makes it about 1000x smaller (below 0.01 mrad).
    """
    for joint, coef in LINKAGE.items():
        if joint == DRIVER_JOINT:
            continue
        spec.add_equality(
            type=mujoco.mjtEq.mjEQ_JOINT,
            name1=joint,
            name2=DRIVER_JOINT,
            objtype=mujoco.mjtObj.mjOBJ_JOINT,
            data=[0, coef, 0, 0, 0] + [0] * 6,
            solref=[0.005, 1.0],
            solimp=list(LINKAGE_SOLIMP),
        )
    for joint in spec.joints:
        joint.damping = 0.05
        joint.armature = 0.001


def _add_base(spec: mujoco.MjSpec, gripper: mujoco.MjSpec, ranges: np.ndarray) -> None:
    base = spec.worldbody.add_body(name="gripper_base", pos=[0, 0, BASE_HEIGHT])
    base.add_geom(
        name="mount", type=mujoco.mjtGeom.mjGEOM_CYLINDER, size=[0.035, 0.01, 0], pos=[0, 0, 0.01],
        rgba=GRIPPER_BLACK, contype=0, conaffinity=0, group=GROUP_VISUAL, mass=0.5,
    )
    for axis_name, axis in zip("xyz", np.eye(3)):
        base.add_joint(
            name=f"slide_{axis_name}", type=mujoco.mjtJoint.mjJNT_SLIDE, axis=list(axis),
            damping=18.0, range=[-1, 1],
        )
    # The gripper's fingers point along its +z; flip it to point down.
    frame = base.add_frame(quat=[0, 1, 0, 0])
    frame.attach_body(gripper.body("robotiq_85_adapter_link"), "", "")
    for axis_name, (lo, hi) in zip("xyz", ranges):
        spec.add_actuator(
            name=f"act_{axis_name}", target=f"slide_{axis_name}", trntype=mujoco.mjtTrn.mjTRN_JOINT,
            gainprm=[BASE_KP] + [0] * 9, biasprm=[0, -BASE_KP, 0] + [0] * 7,
            biastype=mujoco.mjtBias.mjBIAS_AFFINE, ctrlrange=[lo, hi], ctrllimited=True,
        )
    _add_finger_drive(spec)
    for body in spec.bodies:
        if body.name not in ("world",):
            body.gravcomp = 1.0


def _add_finger_drive(spec: mujoco.MjSpec) -> None:
    """The release's finger drive, verbatim: a tendon "split" averaging the two driver joints and
    a general actuator on it, force = FINGER_GAIN ctrl - 100 length - 10 velocity, clamped.

    robosuite's 2F-85 meshes have the Menagerie model's linkage (within 0.3 mm of pad travel per
    0.1 rad over the handles' widths), so the same law is the same grip: at the fixed command the
    drive's set point is a closed hand, and the force on a handle grows by ~15 N per mm of pad
    opening (docs/fidelity.md#insertion). A driver torque of 1 gives ~8.9 N at each pad.
    """
    split = spec.add_tendon(name="split")
    for joint in (DRIVER_JOINT, "finger_joint"):  # right, left outer knuckle
        split.wrap_joint(joint, 0.5)
    spec.add_actuator(
        name="act_fingers", target="split", trntype=mujoco.mjtTrn.mjTRN_TENDON,
        gainprm=[FINGER_GAIN] + [0] * 9, biasprm=[0, -100.0, -10.0] + [0] * 7,
        biastype=mujoco.mjtBias.mjBIAS_AFFINE, ctrlrange=[0, 255], ctrllimited=True,
        forcerange=list(FINGER_FORCE_RANGE), forcelimited=True,
    )


def _add_objects(spec: mujoco.MjSpec) -> None:
    """Every peg section, handle and hole; compiled colliding so that MuJoCo's per-body collision
    bits (fixed at compile time) admit them, then switched off per geom at reset.

    The peg is two bodies: a free body without geoms that carries the selected peg's mass,
    inertia and centre of mass (set at reset), and a jointless child at its origin holding every
    peg and handle geom, massless. MuJoCo builds each body's collision bounding-volume tree once,
    in the body's inertial frame; when the geoms sat on the free body, rewriting its inertial
    frame at reset left that tree stale, and contacts were dropped (a peg sank 3 mm into the wall
    tops and the floor, and 4-20% of the pad contacts were missing). The child's inertial frame
    never changes, so its tree stays valid.
    """
    # The compiled inertia is that of all pegs and handles together (what MuJoCo computed when
    # the geoms sat on this body): the contact softness constants (body_invweight0) come from it,
    # and they are what the grasp's friction was validated with (no setConst at reset; with the
    # single peg's ~0.05 kg the soft friction let a held peg creep 3-16 mm per episode).
    peg = spec.worldbody.add_body(name="peg", pos=[0, 0, 0.1], mass=PEG_COMPILE_MASS,
                                  inertia=list(PEG_COMPILE_INERTIA), explicitinertial=True)
    peg.add_freejoint(name="peg_free")
    peg = peg.add_body(name="peg_shape", mass=0.0, inertia=[0, 0, 0], explicitinertial=True)
    hole = spec.worldbody.add_body(name="hole", pos=[0, 0, 0])
    for section in PEG_SECTIONS:
        for k, piece in enumerate(peg_pieces(section)):
            mesh = spec.add_mesh(name=f"peg_{section}_{k}", uservert=prism(piece, 0, PEG_HEIGHT).ravel().tolist())
            peg.add_geom(
                name=f"peg_{section}_{k}", type=mujoco.mjtGeom.mjGEOM_MESH, meshname=mesh.name,
                friction=[0.8, 0.005, 0.0001], rgba=PEG_RGBA, group=GROUP_VISIBLE, mass=0.0,
                contype=WORLD_CONTYPE, conaffinity=WORLD_CONAFFINITY,
            )
        for k, piece in enumerate(hole_wall_pieces(section)):
            mesh = spec.add_mesh(name=f"wall_{section}_{k}", uservert=prism(piece, 0, WALL_HEIGHT).ravel().tolist())
            hole.add_geom(
                name=f"wall_{section}_{k}", type=mujoco.mjtGeom.mjGEOM_MESH, meshname=mesh.name,
                friction=[0.3, 0.005, 0.0001], priority=1, solref=[0.007, 1.0], rgba=WALL_RGBA,
                group=GROUP_VISIBLE, contype=WORLD_CONTYPE, conaffinity=WORLD_CONAFFINITY,
            )
    for name in HANDLES:
        mesh = spec.add_mesh(name=f"handle_{name}", uservert=handle_prism(name).ravel().tolist())
        peg.add_geom(
            name=f"handle_{name}", type=mujoco.mjtGeom.mjGEOM_MESH, meshname=mesh.name,
            friction=[0.5, 0.005, 0.0001], rgba=HANDLE_RGBA, group=GROUP_VISIBLE, mass=0.0,
            contype=WORLD_CONTYPE, conaffinity=WORLD_CONAFFINITY,
        )


def handle_prism(name: str) -> np.ndarray:
    """Handle vertices (m): a polygon for the cylinders, a square prism, on top of the peg.

    Handles are meshes, not primitives, on purpose: ``touch_grid`` signs its forces by the
    order of the two geoms in a contact, and MuJoCo orders a pair by geom type. With a mesh
    handle the pad box always comes first, so pressure reads positive for every handle (with a
    cylinder primitive it read negative, with a box positive).
    """
    kind, size = HANDLES[name]
    if kind == "cylinder":
        angles = np.linspace(0, 2 * np.pi, HANDLE_SIDES, endpoint=False)
        section = 1e3 * size * np.column_stack([np.cos(angles), np.sin(angles)])
    else:
        section = 1e3 * size * np.array([[-1, -1], [1, -1], [1, 1], [-1, 1]])
    return prism(section, PEG_HEIGHT, PEG_HEIGHT + HANDLE_HEIGHT)


def _add_stage(spec: mujoco.MjSpec, look: str) -> None:
    """Floor, lights, headlight and cameras: the release's scene, or one of its cheaper looks.

    ``fast`` keeps every position, colour and camera, and drops what a software rasteriser pays
    most for: the two shadow passes, the floor's reflection pass and multisampling.
    ``coarse_shadows`` keeps every pass with 1024 x 1024 shadow maps: filling two 4096 x 4096
    depth maps is most of a 64 x 64 frame on llvmpipe, and a coarser map moves only shadow edges
    (docs/fidelity.md#rendering has the measured cost and pixel difference of each).
    """
    faithful = LOOKS[look] > 0
    spec.visual.quality.shadowsize = LOOKS[look] or LOOKS["release"]
    spec.add_texture(
        name="floor_checker", type=mujoco.mjtTexture.mjTEXTURE_2D, builtin=mujoco.mjtBuiltin.mjBUILTIN_CHECKER,
        mark=mujoco.mjtMark.mjMARK_EDGE, rgb1=[0.2, 0.3, 0.4], rgb2=[0.1, 0.2, 0.3], markrgb=[0.8, 0.8, 0.8],
        width=300, height=300,
    )
    spec.add_texture(
        name="sky", type=mujoco.mjtTexture.mjTEXTURE_SKYBOX, builtin=mujoco.mjtBuiltin.mjBUILTIN_GRADIENT,
        rgb1=[0.3, 0.5, 0.7], rgb2=[0.0, 0.0, 0.0], width=512, height=3072,
    )
    floor = spec.add_material(name="floor", texrepeat=[5, 5], texuniform=True, reflectance=0.2 if faithful else 0.0)
    floor.textures[mujoco.mjtTextureRole.mjTEXROLE_RGB] = "floor_checker"
    spec.worldbody.add_geom(
        name="floor", type=mujoco.mjtGeom.mjGEOM_PLANE, size=[0, 0, 0.05], material="floor",  # infinite
        group=GROUP_VISIBLE, contype=WORLD_CONTYPE, conaffinity=WORLD_CONAFFINITY,
    )
    # The release's spot light above the scene and directional fill light, both casting shadows
    # (MJCF's default): this sets the brightness too (docs/pitfalls.md#light-passes).
    for name, kind, pos, direction in (
        ("top", mujoco.mjtLightType.mjLIGHT_SPOT, [0, 0, 1.0], [0, 0, -1]),
        ("fill", mujoco.mjtLightType.mjLIGHT_DIRECTIONAL, [0, -0.2, 1.0], [0, 0.2, -0.8]),
    ):
        spec.worldbody.add_light(name=name, type=kind, pos=pos, dir=direction, castshadow=faithful)
    spec.visual.headlight.diffuse = [0.6, 0.6, 0.6]
    spec.visual.headlight.ambient = [0.3, 0.3, 0.3]
    spec.visual.headlight.specular = [0.0, 0.0, 0.0]
    spec.stat.center, spec.stat.extent = [0.0, 0.0, 0.05], 0.3  # sizes shadow map, clip planes
    spec.visual.rgba.haze = [0.15, 0.25, 0.35, 1.0]
    spec.visual.global_.offwidth = spec.visual.global_.offheight = 1024  # high-res figures
    spec.visual.quality.offsamples = RELEASE_OFFSAMPLES if faithful else 0
    # The policy's camera is the release's camera 0 (the first, so the default of a bare renderer
    # too). Ours from before, wider and further back, stays by name, with a figure overview.
    spec.worldbody.add_camera(name="close_oblique", fovy=45, pos=list(CAMERA0_POS), xyaxes=list(CAMERA0_XYAXES))
    spec.worldbody.add_camera(name="oblique", fovy=50, **look_at([-0.19, -0.34, 0.38], [0.01, 0.0, 0.06]))
    spec.worldbody.add_camera(name="overview", fovy=40, **look_at([-0.30, -0.42, 0.40], [0.02, 0.02, 0.07]))


def look_at(eye: list[float], target: list[float]) -> dict[str, list[float]]:
    """Camera ``pos`` and ``xyaxes`` looking from ``eye`` at ``target`` with world z up."""
    eye_, forward = np.asarray(eye, float), np.asarray(target, float) - np.asarray(eye, float)
    forward /= np.linalg.norm(forward)
    right = np.cross(forward, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right)
    up = np.cross(right, forward)
    return {"pos": eye_.tolist(), "xyaxes": [*right, *up]}


def build_spec(pad_resolution: int, action_ranges: np.ndarray, look: str = "release") -> mujoco.MjSpec:
    check_choice("look", look, LOOKS)
    spec = mujoco.MjSpec()
    spec.modelname = "m3l_insertion"
    spec.option.timestep = 0.002
    spec.option.impratio = 0.1
    # Pin the collision pipeline: MuJoCo 3.3 made native CCD the default and later releases add
    # multi-CCD; both change contact counts and taxel sums (docs/pitfalls.md#mujoco-version-drift).
    # The release ran libccd.
    spec.option.disableflags |= int(mujoco.mjtDisableBit.mjDSBL_NATIVECCD)
    spec.option.enableflags &= ~int(mujoco.mjtEnableBit.mjENBL_MULTICCD)
    spec.memory = 64 * 1024 * 1024
    spec.compiler.degree = False
    gripper = _gripper_spec()
    _couple_linkage(gripper)
    for side in FINGERS:
        _add_finger_pad(gripper, side, pad_resolution)
    _add_base(spec, gripper, action_ranges)
    for side in FINGERS:
        # A plane pairs with every box of a pad in the broadphase (2048 tests a step at 32x32);
        # the action range keeps the pads >= 3 cm above the floor, so that pair is excluded.
        spec.add_exclude(bodyname1="world", bodyname2=f"{side}_pad")
    _add_objects(spec)
    _add_stage(spec, look)
    return spec


def scene_ids(model: mujoco.MjModel) -> SceneIds:
    def geom_ids(prefix: str) -> np.ndarray:
        return np.array([i for i in range(model.ngeom) if (model.geom(i).name or "").startswith(prefix)])

    peg_body = model.body("peg").id
    return SceneIds(
        base_qpos=np.array([model.joint(f"slide_{a}").qposadr[0] for a in "xyz"]),
        base_body=model.body("gripper_base").id,
        peg_body=peg_body,
        peg_qpos=int(model.joint("peg_free").qposadr[0]),
        peg_dof=int(model.joint("peg_free").dofadr[0]),
        hole_body=model.body("hole").id,
        peg_geoms={s: geom_ids(f"peg_{s}_") for s in PEG_SECTIONS},
        handle_geoms={h: model.geom(f"handle_{h}").id for h in HANDLES},
        hole_geoms={s: geom_ids(f"wall_{s}_") for s in PEG_SECTIONS},
        finger_qpos=np.array([model.joint(j).qposadr[0] for j in LINKAGE]),
        finger_coef=np.array(list(LINKAGE.values())),
        pad_bodies=(model.body("right_pad").id, model.body("left_pad").id),
    )
