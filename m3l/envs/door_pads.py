"""The door's touch sensors: the release's tactile pads on robosuite's Robotiq 2F-85 fingertips.

Each inner fingertip carries a pad body: a grid of ``resolution`` x ``resolution`` small collision
boxes (the release's 31 x 31 by default) that tiles the fingertip's inner face, and one
``touch_grid`` sensor (32 x 32 x 3 whatever the box grid) that looks back through the pad from a
site behind it. The numbers are the release's (docs/fidelity.md#door-pads):

* boxes: together 22 mm across x 37.5 mm along the finger x 8 mm thick (half-sizes 0.355 x 4.0 x
  0.605 mm at 31 x 31), friction 0.7, solimp (0.95, 0.99, 0.001), solref (0.004, 1), priority 1;
* pad body: the release's Menagerie-style layout, boxes centred 2.6 mm in front of the pad body's
  origin (face at -6.6 mm), 37.5 mm up from it;
* site: at (0, 40, 20) mm in the pad body, z axis along the finger's +y (away from the handle), so
  the sensor looks along -z through the pad from 46.6 mm behind its face; fov 14 x 23 deg.

The field of view is what makes the sensor see its pad: at 46.6 mm the face's sides lie at
atan(11 / 46.6) = 13.3 deg, inside the 14 deg half-width, its ends at 20.6 and 23.2 deg (only the
box row at the palm end falls outside 23 deg). The previous pad (3 mm thick, site 42 mm from
the face, fov fitted to the face exactly) put the contacts of the firm right-pad grip, which sit
on the boxes' outer edges, on the fov's border, where the sensor dropped two thirds of them.

The pads touch only what is not the gripper: a pad's boxes never collide with the gripper's own
links or with the other pad. Closing past the handle otherwise drives one pad through the other
finger's colliders and the sensor reads 1e4-1e5 N (the release's largest over random episodes:
136 N); the stock fingertip colliders still stop the fingers against each other.
"""

from __future__ import annotations

import math

import mujoco
from robosuite.models.grippers import GRIPPER_MAPPING, Robotiq85Gripper

from m3l.envs.tactile import add_pad_grid, add_touch_grid

RELEASE_PAD_RESOLUTION = 31  # boxes per side of the release's door pads
PAD_FRICTION = 0.7
PAD_SOLIMP = (0.95, 0.99, 0.001, 0.5, 2.0)  # MuJoCo fills width and power so
PAD_SOLREF = (0.004, 1.0)
TOUCH_FOV = (14.0, 23.0)  # deg, across x along the finger
TOUCH_GRID = (32, 32)


class Robotiq85TactileGripper(Robotiq85Gripper):
    """robosuite's Robotiq 2F-85 with the release's tactile pad on each inner fingertip.

    The pad is added to the compiled model (``attach_tactile_pads``) rather than to robosuite's XML
    tree because its resolution is an env option and the touch_grid plugin is only reliably
    configured through MjSpec. Its face sticks out 2 mm beyond the fingertip's inner face, so the
    handle is gripped through the pad; the rest of its 8 mm lies inside the fingertip, and the stock
    thin "fingerpad" collision box, which sits inside the pad, is taken out of collisions.
    """

    PAD_WIDTH = 0.022  # across the finger (finger x)
    PAD_HEIGHT = 0.0375  # along the finger (finger z)
    PAD_HALF_THICKNESS = 0.004
    BOX_CENTRE_Y = -0.0026  # boxes' centre plane in the pad body (the release's pad layout)
    PAD_PROTRUSION = 0.002  # of the pad's face beyond the fingertip's inner face
    FACE_Y = -0.0220203 - 0.003175  # fingertip box centre y minus its half thickness
    FACE_Z0 = 0.03242 - 0.01875  # bottom edge of the fingertip box
    SITE_POS = (0.0, 0.04, 0.020)  # touch site in the pad body (the release's)
    SIDES = ("right", "left")  # the order of the tactile channels
    # The gripper's links a pad must never collide with (pads are children of the inner fingers).
    LINKS = ("outer_knuckle", "inner_finger", "inner_knuckle")

    def attach_tactile_pads(self, spec: mujoco.MjSpec, resolution: int) -> tuple[str, ...]:
        """Add pad boxes, a visual pad, a touch site and a touch_grid per finger; return sensors."""
        sensors = [self._add_pad(spec, side, resolution) for side in self.SIDES]
        self._exclude_gripper_contacts(spec)
        return tuple(sensors)

    def pad_body(self, side: str) -> str:
        return self.naming_prefix + f"{side}_tactile_pad"

    def _add_pad(self, spec: mujoco.MjSpec, side: str, resolution: int) -> str:
        finger = spec.body(self.naming_prefix + f"{side}_inner_finger")
        stock_pad = spec.geom(self.naming_prefix + f"{side}_fingerpad_collision")
        stock_pad.contype, stock_pad.conaffinity = 0, 0
        face_y = self.BOX_CENTRE_Y - self.PAD_HALF_THICKNESS  # in the pad body
        origin_y = self.FACE_Y - self.PAD_PROTRUSION - face_y  # in the finger
        pad = finger.add_body(name=self.pad_body(side), pos=[0.0, origin_y, self.FACE_Z0])
        add_pad_grid(
            pad,
            name=self.naming_prefix + f"{side}_taxel",
            width=self.PAD_WIDTH,
            height=self.PAD_HEIGHT,
            thickness=2 * self.PAD_HALF_THICKNESS,
            resolution=resolution,
            y=self.BOX_CENTRE_Y,
            friction=PAD_FRICTION,
            solimp=PAD_SOLIMP,
            solref=PAD_SOLREF,
        )
        pad.add_geom(  # what the camera sees: the face of the pad, just proud of the fingertip
            name=self.naming_prefix + f"{side}_tactile_pad_visual",
            type=mujoco.mjtGeom.mjGEOM_BOX,
            size=[self.PAD_WIDTH / 2, self.PAD_PROTRUSION / 2, self.PAD_HEIGHT / 2],
            pos=[0.0, face_y + self.PAD_PROTRUSION / 2, self.PAD_HEIGHT / 2],
            contype=0,
            conaffinity=0,
            group=1,
            mass=0.0,
            rgba=[0.15, 0.15, 0.15, 1.0],
        )
        site = self.naming_prefix + f"{side}_touch"
        # zaxis = finger +y (away from the handle): the sensor looks along -z, through the pad.
        pad.add_site(
            name=site,
            pos=list(self.SITE_POS),
            quat=[math.sqrt(0.5), -math.sqrt(0.5), 0.0, 0.0],
            size=[0.001, 0.001, 0.001],
            group=5,
        )
        add_touch_grid(spec, site=site, name=site, size=TOUCH_GRID, fov=TOUCH_FOV)
        return site

    def _exclude_gripper_contacts(self, spec: mujoco.MjSpec) -> None:
        links = [self.naming_prefix + f"{s}_{link}" for s in self.SIDES for link in self.LINKS]
        for side in self.SIDES:
            for link in links:
                spec.add_exclude(bodyname1=self.pad_body(side), bodyname2=link)
        spec.add_exclude(bodyname1=self.pad_body("right"), bodyname2=self.pad_body("left"))


# robosuite builds grippers by name from this table (what its ``register_gripper`` fills).
GRIPPER_MAPPING.setdefault(Robotiq85TactileGripper.__name__, Robotiq85TactileGripper)
